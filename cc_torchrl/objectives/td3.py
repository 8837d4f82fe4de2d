"""TD3 (Fujimoto, van Hoof & Meger, 2018)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, dispatch
from torch import Tensor
from torchrl.data.tensor_specs import TensorSpec

from cc_torchrl.objectives import functional as F
from cc_torchrl.objectives.common import ActorCriticLoss, check_non_negative, reject_deprecated, resolve_bounds

__all__ = ["TD3Loss"]


class TD3Loss(ActorCriticLoss):
    r"""Twin Delayed DDPG loss: clipped double-Q, target policy smoothing, delayed actor.

    .. math::

        a' = \mathrm{clip}(\pi^-(s') + \mathrm{clip}(\epsilon, -c, c), low, high),
        \quad \epsilon \sim \mathcal{N}(0, \sigma^2)

        y = r + \gamma (1 - \mathrm{term}) \min_i Q_i^-(s', a'), \qquad
        L_Q = \sum_i (Q_i(s, a) - y)^2, \qquad L_\pi = -Q_1(s, \pi(s)).

    Delayed policy updates belong to the training loop: call :meth:`value_loss` every step
    and :meth:`actor_loss` (and the target update) every ``d`` steps. :meth:`value_loss`
    writes the priority itself, so delayed updates and prioritized replay go together.

    .. warning::
        In place of ``torchrl.objectives.TD3Loss``: ``loss_function`` defaults to ``"l2"``
        here (the paper's squared error) and to ``"smooth_l1"`` in TorchRL, so with both
        defaults the critic losses logged on the same data are about ``|Q - y|`` times apart
        once the TD errors exceed 1. With the same ``loss_function`` they agree to float
        rounding; pass ``loss_function="smooth_l1"`` for TorchRL's. Built by TorchRL's
        trainer configs (``loss=cc_td3``), the loss takes TorchRL's default.

    Args:
        actor_network: deterministic actor writing the action under the ``action`` key.
        qvalue_network: one critic (expanded to ``num_qvalue_nets`` independent re-initialisations) or a list
            of ``num_qvalue_nets`` critics.

    Keyword Args:
        action_spec: the bounded action spec; its per-dimension bounds clip the smoothed
            target action. Give this or ``bounds``, not both.
        bounds: ``(low, high)`` of the actions (numbers or per-dimension tensors), in place
            of ``action_spec``, as TorchRL's ``TD3Loss`` takes them.
        num_qvalue_nets: number of critics. Defaults to ``2``.
        policy_noise: ``sigma``, standard deviation of the target smoothing noise, in action
            units (a scalar or one value per action dimension). Defaults to ``0.2``.
        noise_clip: ``c``, clip of the smoothing noise, in action units. Defaults to ``0.5``.
        loss_function: critic distance. Defaults to ``"l2"`` as in the paper; TorchRL's
            ``TD3Loss`` defaults to ``"smooth_l1"``.
        delay_actor: keep a target actor. Defaults to ``True``.
        delay_qvalue: keep target critics. Defaults to ``True``.
        gamma: refused, as by TorchRL: the discount is set by :meth:`make_value_estimator`.
        priority_key: refused, as by TorchRL: rename the priority with ``set_keys(priority=...)``.
        separate_losses: train parameters the critics share with the actor by the actor loss
            only. Defaults to ``False``.
        reduction: ``"mean"`` (default; also ``None``), ``"sum"`` or ``"none"``.
        deactivate_vmap: loop over the critics instead of ``torch.vmap`` on the generic path.
        use_prioritized_weights: weight the losses by ``priority_weight`` when present.

    ``forward`` returns TorchRL's entries: ``loss_actor``, ``loss_qvalue``, ``pred_value``
    (``[num_qvalue_nets, *batch]``), ``state_action_value_actor`` (the mean of
    ``Q_1(s, pi(s))``), ``next_state_value`` and ``target_value`` (one value per sample).
    :meth:`value_loss`'s metadata holds TorchRL's entries -- ``td_error`` (``(Q_i(s, a) - y)^2``,
    ``[num_qvalue_nets, *batch]``, which TorchRL's ``TD3Trainer`` reads), ``pred_value``,
    ``target_value``, ``next_state_value`` -- and the detached diagnostics ``q_mean``,
    ``q_max``, ``q_min``, ``q_gap`` (mean spread of the ensemble), ``target_mean`` and
    ``td_error_mean``.

    .. note::
        Deviations from the paper: none in the loss. The priority written is
        ``max_i |Q_i(s, a) - y|``; TorchRL writes the squared error, and only from ``forward``.

    Examples:
        >>> import torch
        >>> from cc_torchrl.modules import make_deterministic_actor, make_qvalue
        >>> from cc_torchrl.objectives import TD3Loss
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> spec = Bounded(-torch.ones(2), torch.ones(2), (2,))
        >>> loss = TD3Loss(make_deterministic_actor(3, spec, hidden_sizes=(16,)),
        ...                make_qvalue(3, 2, hidden_sizes=(16,)), action_spec=spec)
        >>> data = TensorDict({
        ...     "observation": torch.randn(4, 3), "action": spec.rand((4,)),
        ...     ("next", "observation"): torch.randn(4, 3),
        ...     ("next", "reward"): torch.randn(4, 1),
        ...     ("next", "done"): torch.zeros(4, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(4, 1, dtype=torch.bool),
        ... }, [4])
        >>> loss_qvalue, meta = loss.value_loss(data)   # every step
        >>> loss_actor, _ = loss.actor_loss(data)       # every d steps
        >>> meta["target_value"].shape
        torch.Size([4])

    References:
        Fujimoto, van Hoof & Meger, "Addressing Function Approximation Error in Actor-Critic
        Methods", ICML 2018.
    """

    #: ``forward``'s entries, in TorchRL's order (``out_keys`` may narrow them with ``select_out_keys``).
    FORWARD_KEYS = ("loss_actor", "loss_qvalue", "pred_value", "state_action_value_actor", "next_state_value", "target_value")
    out_keys = list(FORWARD_KEYS)
    _schedulable_buffers = frozenset({"policy_noise", "noise_clip"})

    def __init__(
        self,
        actor_network: TensorDictModule,
        qvalue_network: TensorDictModule | Sequence[TensorDictModule],
        *,
        action_spec: TensorSpec | None = None,
        bounds: tuple | None = None,
        num_qvalue_nets: int = 2,
        policy_noise: float | Tensor = 0.2,
        noise_clip: float | Tensor = 0.5,
        loss_function: str = "l2",
        delay_actor: bool = True,
        delay_qvalue: bool = True,
        gamma: float | None = None,
        priority_key: str | None = None,
        separate_losses: bool = False,
        reduction: str | None = None,
        deactivate_vmap: bool = False,
        use_prioritized_weights: str | bool = "auto",
    ) -> None:
        owner = type(self).__name__
        reject_deprecated(owner, gamma=gamma, priority_key=priority_key)
        check_non_negative(f"{owner}: policy_noise", policy_noise)
        check_non_negative(f"{owner}: noise_clip", noise_clip)
        super().__init__(
            actor_network,
            qvalue_network,
            num_actor_nets=None,
            num_qvalue_nets=num_qvalue_nets,
            bounds=resolve_bounds(action_spec, bounds, self.default_keys.action, owner),
            action_spec=action_spec,
            loss_function=loss_function,
            delay_actor=delay_actor,
            delay_qvalue=delay_qvalue,
            separate_losses=separate_losses,
            reduction=reduction,
            use_prioritized_weights=use_prioritized_weights,
            deactivate_vmap=deactivate_vmap,
        )
        self._register_action_buffer("policy_noise", policy_noise)
        self._register_action_buffer("noise_clip", noise_clip)

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict[str, Tensor]]:
        """``-Q_1(s, pi(s))``, the critics held fixed.

        Returns:
            ``(loss, metadata)``; metadata holds ``state_action_value_actor``.
        """
        action = self.actor_engine.act(tensordict, self._prepared("actor"))
        q = self.critic_engine.member(tensordict, self._prepared("frozen_critic"), 0, action=action)
        loss = self._reduce(-q, tensordict)
        return loss, {"state_action_value_actor": q.detach().mean()}

    def value_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict[str, Tensor]]:
        """Regression of every critic onto the clipped double-Q target of smoothed actions.

        Writes ``max_i |Q_i(s, a) - y|`` under the priority key.

        Returns:
            ``(loss, metadata)``; metadata holds ``td_error`` and ``pred_value`` per critic and
            sample, ``target_value`` and ``next_state_value`` per sample, and the critic
            diagnostics.
        """
        with torch.no_grad():
            next_td = self._next_inputs(tensordict)
            mu = self.actor_engine.act(next_td, self._prepared("target_actor"))
            noise = torch.randn_like(mu) * self.policy_noise
            next_action = F.smoothed_target_action(mu, noise, self.noise_clip, self.action_low, self.action_high)
            next_q = self.critic_engine.q(next_td, self._prepared("target_critic"), action=next_action)
            next_value = next_q.amin(0)
            target = self._bellman_target(tensordict, next_value)
        pred = self.critic_engine.q(tensordict, self._prepared("critic"), detach_inputs=True)
        loss, td_error, squared = self._critic_loss(tensordict, pred, target)
        metadata = self._critic_diagnostics(pred, target, td_error)
        metadata.update(td_error=squared, pred_value=pred.detach(), target_value=target, next_state_value=next_value)
        return loss, metadata

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Both TD3 losses (the actor's computed every call) and their diagnostics.

        Args:
            tensordict: a batch of transitions.

        Returns:
            A tensordict with TorchRL's entries (the class's ``out_keys``).
        """
        loss_qvalue, value_meta = self.value_loss(tensordict)
        loss_actor, actor_meta = self.actor_loss(tensordict)
        entries = {"loss_actor": loss_actor, "loss_qvalue": loss_qvalue, **value_meta, **actor_meta}
        return TensorDict({key: entries[key] for key in self.FORWARD_KEYS}, [])
