"""SD3: TD3 with a softmax value operator (Pan, Cai & Huang, NeurIPS 2020)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, dispatch
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.data.tensor_specs import TensorSpec

from cc_torchrl.objectives import functional as F
from cc_torchrl.objectives.common import (
    ActorCriticLoss,
    check_non_negative,
    check_positive_int,
    reject_deprecated,
    resolve_bounds,
)
from cc_torchrl.objectives.targets import ForeachSoftUpdate

__all__ = ["SD3Loss", "SD3Policy", "PairSoftUpdate", "SD3_BETA"]

#: The per-task inverse temperature ``beta`` of the SD3 paper (reference hyperparameters),
#: keyed by the gymnasium id with its version suffix and by the bare task name.
SD3_BETA: dict[str, float] = {
    "Ant": 0.001,
    "HalfCheetah": 0.005,
    "Hopper": 0.05,
    "Walker2d": 0.1,
    "Humanoid": 0.05,
    "Swimmer": 500.0,
    "BipedalWalker": 0.05,
    "LunarLanderContinuous": 0.5,
}


def sd3_beta(env_name: str) -> float:
    """The paper's ``beta`` for a gymnasium id (any version suffix) or bare task name.

    Examples:
        >>> sd3_beta("Hopper-v5"), sd3_beta("LunarLanderContinuous-v3"), sd3_beta("Walker2d")
        (0.05, 0.5, 0.1)
    """
    task = env_name.rsplit("-v", 1)[0] if "-v" in env_name else env_name
    if task not in SD3_BETA:
        raise KeyError(f"env_name={env_name!r} has no beta in the SD3 table; known tasks: {sorted(SD3_BETA)}.")
    return SD3_BETA[task]


class SD3Loss(ActorCriticLoss):
    r"""Softmax Deep Double Deterministic policy gradients loss.

    Two deterministic actors :math:`\pi_1, \pi_2` and two critics, each with a target copy.
    The target of critic :math:`i` scores :math:`K` smoothed candidates around
    :math:`\mu = \pi_i^-(s')` with both target critics and averages them with softmax
    weights:

    .. math::

        a'_k = \mathrm{clip}(\mu + \mathrm{clip}(\epsilon_k, -c, c), low, high), \quad
        q_k = \min_j Q_j^-(s', a'_k)

        w_k = \exp(\beta (q_k - \max_j q_j)) \,[/\, p(\epsilon_k)], \quad
        y_i = r + \gamma (1 - \mathrm{term}) \frac{\sum_k w_k q_k}{\sum_k w_k}

        L_Q = \sum_i (Q_i(s, a) - y_i)^2, \qquad L_\pi = -\sum_i Q_i(s, \pi_i(s)).

    Both pairs are computed at once, vectorized over the pair dimension; all ``2 x 2 x K``
    candidate scores come from one batched critic call. For the paper's sequential schedule,
    pass ``pair=0`` (then ``pair=1`` on a fresh batch) to :meth:`value_loss` and
    :meth:`actor_loss`, and move that pair's targets with :class:`PairSoftUpdate`.

    Args:
        actor_network: one actor (expanded to two independent re-initialisations) or a list
            of two.
        qvalue_network: one critic (expanded to two independent re-initialisations) or a list
            of two.

    Keyword Args:
        action_spec: the bounded action spec. Give this or ``bounds``, not both.
        bounds: ``(low, high)`` of the actions in place of ``action_spec``, as :class:`TD3Loss`.
        num_samples: ``K``, candidates per target. Defaults to ``50``.
        beta: inverse temperature of the softmax, ``>= 0``; see :data:`SD3_BETA` for the
            paper's per-task values. Defaults to ``0.05`` (Hopper's).
        policy_noise: ``sigma`` in action units. Defaults to ``0.2``.
        noise_clip: ``c`` in action units. Defaults to ``0.5``.
        importance_sampling: divide each weight by the density of its unclipped noise.
            Defaults to ``False`` (the paper's setting).
        loss_function: critic distance. Defaults to ``"l2"`` (the paper's); TorchRL's
            ``TD3Loss``, whose surface this loss follows, and the ``loss=cc_sd3`` option of
            TorchRL's trainer configs default to ``"smooth_l1"``.
        delay_actor: keep target actors. Defaults to ``True``.
        delay_qvalue: keep target critics. Defaults to ``True``.
        gamma: refused, as by :class:`TD3Loss`.
        priority_key: refused, as by :class:`TD3Loss`.
        separate_losses: train parameters the critics share with the actors by the actor loss
            only. Defaults to ``False``.
        reduction: ``"mean"`` (default; also ``None``), ``"sum"`` or ``"none"``.
        deactivate_vmap: loop over the pairs instead of ``torch.vmap`` on the generic path.
        use_prioritized_weights: weight the losses by ``priority_weight`` when present.

    ``forward`` returns the entries of :class:`TD3Loss`: ``loss_actor`` (both actors'
    losses summed), ``loss_qvalue`` (both critics' losses summed), ``pred_value``,
    ``state_action_value_actor``, and ``target_value`` and ``next_state_value`` of shape
    ``[2, *batch]`` (critic 1's and critic 2's). :meth:`value_loss`'s metadata holds the
    entries of TorchRL's ``TD3Loss.value_loss``, one row per critic (``td_error``,
    ``(Q_i(s, a) - y_i)^2``, ``pred_value``, ``target_value``, ``next_state_value``: ``[2,
    *batch]``), the detached diagnostics of TD3 and ``effective_samples``, the mean Kish
    effective number of samples of the softmax weights.

    .. note::
        Deviations from the reference implementation:

        * By default both pairs are updated at once on one batch. The reference trains pair 1
          on one minibatch and then pair 2 on a fresh one, so that critic 2's target already
          sees the target critic 1 that pass 1 moved. ``pair=`` gives that schedule.
        * The priority written is ``max_i |Q_i(s, a) - y_i|`` (the reference has no
          prioritized replay).

    Examples:
        >>> import torch
        >>> from cc_torchrl.modules import make_deterministic_actor, make_qvalue
        >>> from cc_torchrl.objectives import SD3Loss
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> spec = Bounded(-torch.ones(2), torch.ones(2), (2,))
        >>> loss = SD3Loss(make_deterministic_actor(3, spec, hidden_sizes=(16,)),
        ...                make_qvalue(3, 2, hidden_sizes=(16,)), action_spec=spec,
        ...                num_samples=10, beta=0.1)
        >>> data = TensorDict({
        ...     "observation": torch.randn(4, 3), "action": spec.rand((4,)),
        ...     ("next", "observation"): torch.randn(4, 3),
        ...     ("next", "reward"): torch.randn(4, 1),
        ...     ("next", "done"): torch.zeros(4, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(4, 1, dtype=torch.bool),
        ... }, [4])
        >>> out = loss(data)
        >>> out["target_value"].shape
        torch.Size([2, 4])

    References:
        Pan, Cai & Huang, "Softmax Deep Double Deterministic Policy Gradients", NeurIPS 2020.
    """

    #: ``forward``'s entries, in TorchRL's order (``out_keys`` may narrow them with ``select_out_keys``).
    FORWARD_KEYS = ("loss_actor", "loss_qvalue", "pred_value", "state_action_value_actor", "next_state_value", "target_value")
    out_keys = list(FORWARD_KEYS)
    _schedulable_buffers = frozenset({"policy_noise", "noise_clip"})
    NUM_PAIRS = 2

    def __init__(
        self,
        actor_network: TensorDictModule | Sequence[TensorDictModule],
        qvalue_network: TensorDictModule | Sequence[TensorDictModule],
        *,
        action_spec: TensorSpec | None = None,
        bounds: tuple | None = None,
        num_samples: int = 50,
        beta: float = 0.05,
        policy_noise: float | Tensor = 0.2,
        noise_clip: float | Tensor = 0.5,
        importance_sampling: bool = False,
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
        check_positive_int(f"{owner}: num_samples", num_samples)
        check_non_negative(f"{owner}: beta", beta)
        check_non_negative(f"{owner}: policy_noise", policy_noise)
        check_non_negative(f"{owner}: noise_clip", noise_clip)
        super().__init__(
            actor_network,
            qvalue_network,
            num_actor_nets=self.NUM_PAIRS,
            num_qvalue_nets=self.NUM_PAIRS,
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
        self.num_samples = num_samples
        self.beta = float(beta)
        self.importance_sampling = importance_sampling
        self._register_action_buffer("policy_noise", policy_noise)
        self._register_action_buffer("noise_clip", noise_clip)

    @staticmethod
    def _pairs(params: TensorDictBase, pair: int | None) -> TensorDictBase:
        """``params`` of both pairs (``pair=None``: the collection itself) or of pair ``pair`` only."""
        if pair is None:
            return params
        if pair not in (0, 1):
            raise ValueError(f"pair={pair!r} is not supported; expected None, 0 or 1.")
        return params[pair : pair + 1]

    def _pair_params(self, role: str, pair: int | None):
        """What the engine of ``role`` runs on for both pairs (the kept prepared form) or for pair ``pair``."""
        if pair is None:
            return self._prepared(role)
        return self._pairs(getattr(self, self._ROLES[role][1]), pair)

    def actions(self, tensordict: TensorDictBase, *, target: bool = False, pair: int | None = None) -> Tensor:
        """Both actors' actions, ``[P, *batch, A]`` (``P = 2``, or 1 with ``pair``)."""
        return self.actor_engine.act(tensordict, self._pair_params("target_actor" if target else "actor", pair))

    def actor_loss(self, tensordict: TensorDictBase, pair: int | None = None) -> tuple[Tensor, dict[str, Tensor]]:
        """``-sum_i Q_i(s, pi_i(s))``: each actor against its own critic, the critics fixed.

        Args:
            tensordict: a batch of transitions.
            pair: ``None`` for both actors, ``0`` or ``1`` for one (the sequential schedule).

        Returns:
            ``(loss, metadata)``; metadata holds ``state_action_value_actor``.
        """
        action = self.actions(tensordict, pair=pair)
        critic = self._pair_params("frozen_critic", pair)
        q = self.critic_engine.q(tensordict, critic, paired=True, action=action, leading=1)
        loss = self._reduce(-q.sum(0), tensordict)
        return loss, {"state_action_value_actor": q.detach().mean()}

    def value_loss(self, tensordict: TensorDictBase, pair: int | None = None) -> tuple[Tensor, dict[str, Tensor]]:
        """Regression of critic ``i`` onto the softmax target of actor ``i``'s candidates.

        Writes ``max_i |Q_i(s, a) - y_i|`` under the priority key.

        Args:
            tensordict: a batch of transitions.
            pair: ``None`` for both critics, ``0`` or ``1`` for one (the sequential schedule).

        Returns:
            ``(loss, metadata)``; metadata holds ``td_error``, ``pred_value``,
            ``target_value`` and ``next_state_value`` (``[P, *batch]``), ``effective_samples``
            and the critic diagnostics.
        """
        with torch.no_grad():
            next_td = self._next_inputs(tensordict)
            mu = self.actions(next_td, target=True, pair=pair)  # [P, *B, A]
            candidates, noise = F.smoothed_candidates(
                mu, self.num_samples, self.policy_noise, self.noise_clip, self.action_low, self.action_high
            )  # [P, *B, K, A]
            # one call: both target critics score every pair's K candidates -> [2, P, *B, K]
            scores = self.critic_engine.q(next_td, self._prepared("target_critic"), action=candidates, leading=1)
            q = scores.amin(0)
            log_density = F.gaussian_log_density(noise, self.policy_noise) if self.importance_sampling else None
            weights = F.softmax_weights(q, self.beta, log_density)
            next_value = (weights * q).sum(-1)  # [P, *B]
            target = self._bellman_target(tensordict, next_value)
        # critic i on (s, a): [P, *B]
        pred = self.critic_engine.q(tensordict, self._pair_params("critic", pair), detach_inputs=True)
        loss, td_error, squared = self._critic_loss(tensordict, pred, target)
        metadata = self._critic_diagnostics(pred, target, td_error)
        metadata.update(
            td_error=squared,
            pred_value=pred.detach(),
            target_value=target,
            next_state_value=next_value,
            effective_samples=F.effective_sample_size(weights).mean(),
        )
        return loss, metadata

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Both pairs' losses, computed at once, and their diagnostics.

        Args:
            tensordict: a batch of transitions.

        Returns:
            A tensordict with the entries of the class's ``out_keys``.
        """
        loss_qvalue, value_meta = self.value_loss(tensordict)
        loss_actor, actor_meta = self.actor_loss(tensordict)
        entries = {"loss_actor": loss_actor, "loss_qvalue": loss_qvalue, **value_meta, **actor_meta}
        return TensorDict({key: entries[key] for key in self.FORWARD_KEYS}, [])

    def _q_rule_action(self, tensordict: TensorDictBase, actor_params: TensorDictBase, critic_params: TensorDictBase) -> Tensor:
        """:class:`SD3Policy`'s action: ``pi_1(s)`` where ``Q_1(s, pi_1(s)) >= Q_2(s, pi_2(s))``, else ``pi_2(s)``.

        The loss's own parameters run in their kept prepared forms; others (a policy's that no
        longer shares them) are read at each call.
        """
        actor = self._prepared("actor") if actor_params is self.actor_network_params else actor_params
        critic = self._prepared("frozen_critic") if critic_params is self.critic_params else critic_params.data
        actions = self.actor_engine.act(tensordict, actor)  # [2, *B, A]
        q = self.critic_engine.q(tensordict, critic, paired=True, action=actions, leading=1)  # [2, *B]
        return torch.where((q[0] >= q[1]).unsqueeze(-1), actions[0], actions[1])


class SD3Policy(TensorDictModuleBase):
    """Acts by the SD3 rule: ``pi_1(s)`` if ``Q_1(s, pi_1(s)) >= Q_2(s, pi_2(s))``, else ``pi_2(s)``.

    It reads the loss's live parameters, so it always acts with the networks being trained.
    Wrap it with :class:`~torchrl.modules.AdditiveGaussianModule` (in a
    :class:`~tensordict.nn.TensorDictSequential`) for exploration.

    Args:
        loss: the :class:`SD3Loss` whose actors and critics to use.

    Examples:
        >>> import torch
        >>> from cc_torchrl.modules import make_deterministic_actor, make_qvalue
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> spec = Bounded(-torch.ones(2), torch.ones(2), (2,))
        >>> loss = SD3Loss(make_deterministic_actor(3, spec, hidden_sizes=(16,)),
        ...                make_qvalue(3, 2, hidden_sizes=(16,)), action_spec=spec)
        >>> policy = SD3Policy(loss)
        >>> policy(TensorDict({"observation": torch.randn(5, 3)}, [5]))["action"].shape
        torch.Size([5, 2])
    """

    def __init__(self, loss: SD3Loss) -> None:
        super().__init__()
        # the loss's function, not the loss as a submodule (a second owner of its parameters)
        self._act = loss._q_rule_action
        # registered (and shared with the loss), so that collectors see and sync the weights
        self.actor_params = loss.actor_network_params
        self.critic_params = loss.critic_params
        self.in_keys = list(loss.actor_network.in_keys)
        self.out_keys = [loss.tensor_keys.action]

    @property
    def loss(self) -> SD3Loss:
        """The loss whose actors and critics the policy uses."""
        return self._act.__self__

    @property
    def action_key(self) -> NestedKey:
        """The key the action is written under."""
        return self.loss.tensor_keys.action

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the chosen action into ``tensordict``."""
        tensordict.set(self.action_key, self._act(tensordict, self.actor_params, self.critic_params))
        return tensordict


class PairSoftUpdate(ForeachSoftUpdate):
    """A soft target update that can move one SD3 pair's targets only.

    ``step()`` moves every target; ``step(pair=i)`` moves actor ``i``'s and critic ``i``'s
    targets only, as the reference's sequential schedule does after each pass. (Every SD3
    parameter carries the pair dimension in front.)

    Examples:
        >>> import torch
        >>> from cc_torchrl.modules import make_deterministic_actor, make_qvalue
        >>> from torchrl.data import Bounded
        >>> spec = Bounded(-torch.ones(2), torch.ones(2), (2,))
        >>> loss = SD3Loss(make_deterministic_actor(3, spec, hidden_sizes=(16,)),
        ...                make_qvalue(3, 2, hidden_sizes=(16,)), action_spec=spec)
        >>> updater = PairSoftUpdate(loss, tau=0.005)
        >>> updater.step(pair=0)
    """

    @torch.no_grad()
    def step(self, pair: int | None = None) -> None:  # noqa: D102
        if pair is None:
            return super().step()
        if pair not in (0, 1):
            raise ValueError(f"pair={pair!r} is not supported; expected None, 0 or 1.")
        sources, targets = self._tensor_lists()
        torch._foreach_lerp_([t[pair] for t in targets], [s[pair] for s in sources], 1 - self.eps)
