"""SAC with automatic temperature (Haarnoja et al., 2018)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import (
    ProbabilisticTensorDictSequential,
    TensorDictModule,
    composite_lp_aggregate,
    dispatch,
)
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.data.tensor_specs import Composite, TensorSpec

from cc_torchrl.objectives import functional as F
from cc_torchrl.objectives.common import ActorCriticLoss, cache_entry, reject_deprecated
from cc_torchrl.objectives.engine import StochasticActor

#: What ``forward`` does with the scalar entries (``alpha``, ``entropy``) under ``reduction="none"``.
SCALAR_OUTPUT_MODES = ("exclude", "non_tensor")


def _spec_numel(spec: TensorSpec, container_shape: torch.Size) -> int:
    """The number of action entries per sample in ``spec`` (summed over a composite's leaves)."""
    if isinstance(spec, Composite):
        return sum(_spec_numel(sub, container_shape) for sub in spec.values() if sub is not None)
    return spec.shape[len(container_shape) :].numel()

__all__ = ["SACLoss"]


class SACLoss(ActorCriticLoss):
    r"""Soft Actor-Critic loss with twin critics and a learned temperature.

    With :math:`\tilde a' \sim \pi(\cdot|s')` and :math:`\tilde a \sim \pi(\cdot|s)` drawn by
    reparameterization:

    .. math::

        y = r + \gamma (1 - \mathrm{term}) \big(\min_i Q_i^-(s', \tilde a')
            - \alpha \log \pi(\tilde a'|s')\big), \qquad L_Q = \sum_i (Q_i(s, a) - y)^2

        L_\pi = \alpha \log \pi(\tilde a|s) - \min_i Q_i(s, \tilde a), \qquad
        L_\alpha = -\log\alpha \, (\log \pi(\tilde a|s) + \bar{\mathcal H}).

    .. warning::
        In place of ``torchrl.objectives.SACLoss``: ``loss_function`` defaults to ``"l2"``
        here (the paper's squared error) and to ``"smooth_l1"`` in TorchRL, so with both
        defaults the critic losses logged on the same data are about ``|Q - y|`` times apart
        once the TD errors exceed 1. With the same ``loss_function`` they agree to float
        rounding; pass ``loss_function="smooth_l1"`` for TorchRL's. Built by TorchRL's
        trainer configs (``loss=cc_sac``), the loss takes TorchRL's default.

    Args:
        actor_network: a probabilistic actor (for instance a tanh-normal
            :class:`~torchrl.modules.ProbabilisticActor`, or one with a composite distribution
            over several action heads) whose distribution is sampled by reparameterization.
        qvalue_network: one critic (expanded to ``num_qvalue_nets`` independent re-initialisations) or a list
            of ``num_qvalue_nets`` critics.
        value_network: TorchRL's SAC v1 state-value network. Only ``None`` (SAC v2, the
            version of the paper this loss implements) is supported; anything else is refused.

    Keyword Args:
        action_spec: the action spec, bounded or not; used for ``target_entropy="auto"`` when
            given, else the actor's ``spec`` is used.
        num_qvalue_nets: number of critics. Defaults to ``2``.
        loss_function: critic distance. Defaults to ``"l2"`` as in the paper; TorchRL's
            ``SACLoss`` defaults to ``"smooth_l1"``.
        alpha_init: initial temperature, ``> 0``. Defaults to ``1.0``.
        min_alpha: lower clamp of the temperature, or ``None``.
        max_alpha: upper clamp of the temperature, or ``None``.
        fixed_alpha: keep the temperature at ``alpha_init``. Defaults to ``False``.
        target_entropy: ``"auto"`` (``-dim(A)``, the paper's heuristic) or a number. ``"auto"``
            is resolved on first use, with the action key then set.
        delay_actor: keep a target actor for the next-state samples. Defaults to ``False``
            (the paper samples ``a'`` from the current policy).
        delay_qvalue: keep target critics. Defaults to ``True``.
        delay_value: TorchRL's target value network switch; without a value network (SAC v2)
            it has no effect, as in TorchRL.
        gamma: refused, as by TorchRL: the discount is set by :meth:`make_value_estimator`.
        priority_key: refused, as by TorchRL: rename the priority with ``set_keys(priority=...)``.
        separate_losses: train parameters the critics share with the actor by the actor loss
            only. Defaults to ``False``.
        reduction: ``"mean"`` (default; also ``None``), ``"sum"`` or ``"none"``.
        skip_done_states: as TorchRL: the next-state action and its log-probability are zero
            where ``("next", "done")`` is set (only ``terminated`` stops bootstrapping).
        deactivate_vmap: loop over the critics instead of ``torch.vmap`` on the generic path.
        use_prioritized_weights: weight the losses by ``priority_weight`` when present.
        scalar_output_mode: with ``reduction="none"``, ``"exclude"`` leaves ``alpha`` and
            ``entropy`` out of ``forward``'s output, ``"non_tensor"`` adds them as non-tensor
            entries; ``None`` warns and excludes them, as TorchRL does.

    ``forward`` returns TorchRL's entries: ``loss_actor``, ``loss_qvalue``, ``loss_alpha``,
    ``alpha`` and ``entropy`` (``-log pi`` averaged over the batch). :meth:`value_loss`'s
    metadata holds TorchRL's ``td_error`` (``max_i |Q_i(s, a) - y|``, the priority written),
    ``target_value`` and ``next_state_value`` (one value per sample) and the critic
    diagnostics; :meth:`actor_loss`'s holds TorchRL's ``log_prob`` and adds ``entropy`` and
    ``log_std_mean`` (the actor's mean log standard deviation, when its distribution exposes
    ``scale``).

    .. note::
        Deviations from the paper: none in the loss. As in TorchRL, ``loss_alpha`` takes the
        log-temperature (the paper's code does the same; its text writes ``alpha``), and
        the importance weights of prioritized replay, when present, weight all three losses.

    Examples:
        >>> import torch
        >>> from cc_torchrl.modules import make_tanh_normal_actor, make_qvalue
        >>> from cc_torchrl.objectives import SACLoss
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> spec = Bounded(-torch.ones(2), torch.ones(2), (2,))
        >>> loss = SACLoss(make_tanh_normal_actor(3, spec, hidden_sizes=(16,)),
        ...                make_qvalue(3, 2, hidden_sizes=(16,)), action_spec=spec)
        >>> data = TensorDict({
        ...     "observation": torch.randn(4, 3), "action": spec.rand((4,)),
        ...     ("next", "observation"): torch.randn(4, 3),
        ...     ("next", "reward"): torch.randn(4, 1),
        ...     ("next", "done"): torch.zeros(4, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(4, 1, dtype=torch.bool),
        ... }, [4])
        >>> out = loss(data)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_actor', 'loss_alpha', 'loss_qvalue']
        >>> float(loss.target_entropy)
        -2.0

    References:
        Haarnoja et al., "Soft Actor-Critic Algorithms and Applications", arXiv:1812.05905, 2018.
    """

    @dataclass
    class _AcceptedKeys(ActorCriticLoss._AcceptedKeys):
        """The tensordict keys SAC reads or writes; rename any with ``set_keys``.

        Attributes:
            value: the state-value key the value estimator reads the soft next-state value
                from (TorchRL's name).
            log_prob: the log-probability key of the actor's samples; set from the actor's
                ``log_prob_keys`` at construction, as in TorchRL.
        """

        value: NestedKey = "state_value"
        log_prob: NestedKey | None = None

        def __post_init__(self):
            if self.log_prob is None:
                self.log_prob = "sample_log_prob" if composite_lp_aggregate(nowarn=True) else "action_log_prob"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    value_estimator_key = "value"
    out_keys = ["loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"]

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        qvalue_network: TensorDictModule | Sequence[TensorDictModule],
        value_network: TensorDictModule | None = None,
        *,
        num_qvalue_nets: int = 2,
        loss_function: str = "l2",
        alpha_init: float = 1.0,
        min_alpha: float | None = None,
        max_alpha: float | None = None,
        action_spec: TensorSpec | None = None,
        fixed_alpha: bool = False,
        target_entropy: str | float = "auto",
        delay_actor: bool = False,
        delay_qvalue: bool = True,
        delay_value: bool = True,
        gamma: float | None = None,
        priority_key: str | None = None,
        separate_losses: bool = False,
        reduction: str | None = None,
        skip_done_states: bool = False,
        deactivate_vmap: bool = False,
        use_prioritized_weights: str | bool = "auto",
        scalar_output_mode: str | None = None,
    ) -> None:
        owner = type(self).__name__
        if value_network is not None:
            raise ValueError(
                f"{owner}: value_network={type(value_network).__name__} is not supported; expected None. This "
                "loss is SAC v2 (no state-value network, Haarnoja et al. 2018b); TorchRL's SACLoss still offers v1."
            )
        reject_deprecated(owner, gamma=gamma, priority_key=priority_key)
        if scalar_output_mode is not None and scalar_output_mode not in SCALAR_OUTPUT_MODES:
            raise ValueError(
                f"{owner}: scalar_output_mode={scalar_output_mode!r} is not supported; expected None or one of "
                f"{list(SCALAR_OUTPUT_MODES)}."
            )
        if not (isinstance(alpha_init, (int, float)) and math.isfinite(alpha_init) and alpha_init > 0):
            raise ValueError(f"{owner}: alpha_init={alpha_init!r} is not supported; expected a finite number > 0.")
        for name, value in (("min_alpha", min_alpha), ("max_alpha", max_alpha)):
            if value is not None and not value > 0:
                raise ValueError(f"{owner}: {name}={value!r} is not supported; expected None or a number > 0.")
        if min_alpha is not None and max_alpha is not None and min_alpha > max_alpha:
            raise ValueError(f"{owner}: min_alpha={min_alpha!r} is above max_alpha={max_alpha!r}.")
        if not (target_entropy == "auto" or isinstance(target_entropy, (int, float))):
            raise ValueError(f"{owner}: target_entropy={target_entropy!r} is not supported; expected 'auto' or a number.")
        super().__init__(
            actor_network,
            qvalue_network,
            num_actor_nets=None,
            num_qvalue_nets=num_qvalue_nets,
            bounds=None,
            action_spec=action_spec,
            loss_function=loss_function,
            delay_actor=delay_actor,
            delay_qvalue=delay_qvalue,
            separate_losses=separate_losses,
            reduction=reduction,
            use_prioritized_weights=use_prioritized_weights,
            deactivate_vmap=deactivate_vmap,
        )
        self.delay_value = delay_value
        self.skip_done_states = skip_done_states
        if self.reduction == "none" and scalar_output_mode is None:
            warnings.warn(
                f"{owner} with reduction='none' leaves the scalars alpha and entropy out of forward's output; "
                "pass scalar_output_mode='exclude' to silence this, or 'non_tensor' to keep them.",
                UserWarning,
                stacklevel=2,
            )
            scalar_output_mode = "exclude"
        self.scalar_output_mode = scalar_output_mode
        device = self.action_low.device
        self.fixed_alpha = fixed_alpha
        self.min_log_alpha = -math.inf if min_alpha is None else math.log(min_alpha)
        self.max_log_alpha = math.inf if max_alpha is None else math.log(max_alpha)
        log_alpha = torch.tensor(math.log(alpha_init), device=device)
        if fixed_alpha:
            self.register_buffer("log_alpha", log_alpha)
        else:
            self.log_alpha = torch.nn.Parameter(log_alpha)
        self._target_entropy_arg = target_entropy
        if target_entropy != "auto":
            self.register_buffer("_target_entropy", torch.tensor(float(target_entropy), device=device))
        # the keys the actor samples and scores under, as TorchRL's SACLoss takes them
        log_prob_keys = list(getattr(actor_network, "log_prob_keys", None) or [])
        sample_keys = list(getattr(actor_network, "dist_sample_keys", None) or [])
        if len(log_prob_keys) == 1 and len(sample_keys) == 1:
            self.set_keys(log_prob=log_prob_keys[0], action=sample_keys[0])
        elif len(log_prob_keys) > 1:
            self.set_keys(log_prob=log_prob_keys, action=sample_keys)

    @property
    def target_entropy(self) -> Tensor:
        """The entropy target of the temperature loss; ``"auto"`` is resolved (once) on first use.

        ``-dim(A)`` of the action spec (``action_spec``, else the actor's ``spec``) under the
        action key at that time, summed over the heads of a composite action.
        """
        value = self._buffers.get("_target_entropy")
        if value is not None:
            return value
        owner = type(self).__name__
        spec = self._action_spec if self._action_spec is not None else getattr(self.actor_network, "spec", None)
        if spec is None:
            raise ValueError(
                f"{owner}: target_entropy='auto' needs the action dimension, and neither action_spec nor the "
                "actor's spec gives it; expected an action_spec or a target_entropy number."
            )
        action_key = self.tensor_keys.action
        if not isinstance(spec, Composite):
            spec = Composite({action_key: spec})
        nested = isinstance(action_key, tuple) and len(action_key) > 1
        container_shape = spec[action_key[:-1]].shape if nested else spec.shape
        leaf = spec.get(action_key, None)
        if leaf is None:
            raise ValueError(
                f"{owner}: target_entropy='auto': the action spec has no entry under the action key "
                f"{action_key!r}; expected an action_spec holding it, or a target_entropy number."
            )
        target = -float(_spec_numel(leaf, container_shape))
        self.register_buffer("_target_entropy", torch.tensor(target, device=self.action_low.device))
        return self._buffers["_target_entropy"]

    def state_dict(self, *args, **kwargs):
        """``nn.Module.state_dict``, with ``target_entropy="auto"`` resolved first, so that it is saved."""
        self.target_entropy  # noqa: B018
        return super().state_dict(*args, **kwargs)

    def load_state_dict(self, state_dict, *args, **kwargs):
        """``nn.Module.load_state_dict``, with ``target_entropy="auto"`` resolved first, so that it loads."""
        self.target_entropy  # noqa: B018
        return super().load_state_dict(state_dict, *args, **kwargs)

    @property
    def alpha(self) -> Tensor:
        """The temperature ``exp(log_alpha)``, clamped to ``[min_alpha, max_alpha]``, detached."""
        with torch.no_grad():
            self.log_alpha.clamp_(self.min_log_alpha, self.max_log_alpha)
            return self.log_alpha.exp()

    _alpha = alpha  # TorchRL's name

    @property
    def actor_engine(self) -> StochasticActor:
        """The actor, as :class:`~cc_torchrl.objectives.engine.StochasticActor` samples it."""
        def build():
            ref = next(iter(self.actor_network_params.values(True, True)))
            return StochasticActor(self.actor_network, action_key=self.tensor_keys.action, device=ref.device, dtype=ref.dtype)

        return cache_entry(self, "actor_engine", build)

    def _mask_done(self, tensordict: TensorDictBase, action, log_prob: Tensor):
        """``skip_done_states``: zero action and log-probability where ``("next", done)`` is set."""
        done = tensordict.get(("next", self.tensor_keys.done), None)
        if done is None:
            return action, log_prob
        done = done.reshape(log_prob.shape)
        keep = ~done
        if isinstance(action, TensorDictBase):
            action = action.apply(lambda x: x * keep.reshape(*keep.shape, *([1] * (x.dim() - keep.dim()))))
        else:
            action = action * keep.reshape(*keep.shape, *([1] * (action.dim() - keep.dim())))
        return action, log_prob * keep

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict[str, Tensor]]:
        """``alpha log pi(a~|s) - min_i Q_i(s, a~)``, the critics and alpha held fixed.

        Returns:
            ``(loss, metadata)``; metadata holds ``log_prob`` (per sample, detached),
            ``entropy`` and ``log_std_mean``.
        """
        action, log_prob, scale = self.actor_engine.sample(tensordict, self._prepared("actor"))
        q = self.critic_engine.q(tensordict, self._prepared("frozen_critic"), action=action)
        loss = self._reduce(self.alpha * log_prob - q.amin(0), tensordict)
        metadata = {"log_prob": log_prob.detach(), "entropy": -log_prob.detach().mean()}
        if scale is not None:
            metadata["log_std_mean"] = scale.detach().log().mean()
        return loss, metadata

    def value_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict[str, Tensor]]:
        """Regression of every critic onto the soft clipped double-Q target.

        Writes ``max_i |Q_i(s, a) - y|`` under the priority key.

        Returns:
            ``(loss, metadata)``; metadata holds ``td_error``, ``target_value`` and
            ``next_state_value`` per sample and the critic diagnostics.
        """
        with torch.no_grad():
            next_td = self._next_inputs(tensordict)
            next_action, next_log_prob, _ = self.actor_engine.sample(next_td, self._prepared("target_actor"))
            if self.skip_done_states:
                next_action, next_log_prob = self._mask_done(tensordict, next_action, next_log_prob)
            next_q = self.critic_engine.q(next_td, self._prepared("target_critic"), action=next_action)
            next_value = F.sac_soft_value(next_q.amin(0), next_log_prob, self.alpha)
            target = self._bellman_target(tensordict, next_value)
        pred = self.critic_engine.q(tensordict, self._prepared("critic"), detach_inputs=True)
        loss, td_error, _ = self._critic_loss(tensordict, pred, target)
        metadata = self._critic_diagnostics(pred, target, td_error)
        metadata.update(td_error=td_error, target_value=target, next_state_value=next_value)
        return loss, metadata

    def alpha_loss(
        self, log_prob: Tensor, tensordict: TensorDictBase | None = None
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Temperature loss ``-log(alpha) (log pi(a~|s) + target_entropy)``.

        Args:
            log_prob: log-probabilities of fresh policy samples (from :meth:`actor_loss`'s
                metadata); treated as constants.
            tensordict: the batch, for the importance weights and masks; optional.

        Returns:
            ``(loss, metadata)``; metadata holds ``alpha``. With ``fixed_alpha`` the loss is
            computed but has no parameter to move.
        """
        per_sample = F.temperature_loss(self.log_alpha, log_prob, self.target_entropy)
        if tensordict is None:
            loss = self._reduce_loss(per_sample)
        else:
            loss = self._reduce(per_sample, tensordict)
        # read, not clamped in place: the actor's graph may still hold log_alpha for its backward
        # (UpdateStep runs one backward for both losses)
        with torch.no_grad():
            alpha = self.log_alpha.clamp(self.min_log_alpha, self.max_log_alpha).exp()
        return loss, {"alpha": alpha}

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The three SAC losses and their diagnostics.

        Args:
            tensordict: a batch of transitions.

        Returns:
            A tensordict with TorchRL's entries: ``loss_actor``, ``loss_qvalue``, ``loss_alpha``,
            and (unless ``reduction="none"`` excludes them) ``alpha`` and ``entropy``.
        """
        loss_qvalue, _ = self.value_loss(tensordict)
        loss_actor, actor_meta = self.actor_loss(tensordict)
        loss_alpha, alpha_meta = self.alpha_loss(actor_meta["log_prob"], tensordict)
        losses = {"loss_actor": loss_actor, "loss_qvalue": loss_qvalue, "loss_alpha": loss_alpha}
        scalars = {"alpha": alpha_meta["alpha"], "entropy": actor_meta["entropy"]}
        if self.reduction != "none":
            return TensorDict({**losses, **scalars}, [])
        out = TensorDict(losses, tensordict.batch_size)
        if self.scalar_output_mode == "non_tensor":
            for key, value in scalars.items():
                out.set_non_tensor(key, value)
        return out
