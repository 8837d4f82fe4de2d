"""DDPG (Lillicrap et al., 2016)."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, dispatch
from torch import Tensor
from torchrl.data.tensor_specs import TensorSpec

from cc_torchrl.objectives.common import ActorCriticLoss, action_bounds, reject_deprecated

__all__ = ["DDPGLoss"]


class DDPGLoss(ActorCriticLoss):
    r"""Deep Deterministic Policy Gradient loss.

    One critic and a deterministic actor, each with a target copy:

    .. math::

        y = r + \gamma (1 - \mathrm{term})\, Q^-(s', \pi^-(s')), \qquad
        L_Q = (Q(s, a) - y)^2, \qquad L_\pi = -Q(s, \pi(s)).

    .. warning::
        In place of ``torchrl.objectives.DDPGLoss``: ``delay_actor`` defaults to ``True``
        here (the paper's target actor) and to ``False`` in TorchRL; pass
        ``delay_actor=False`` for TorchRL's. ``loss_function`` is ``"l2"`` in both. Built by
        TorchRL's trainer configs (``loss=cc_ddpg``), the loss takes TorchRL's defaults.

    Args:
        actor_network: deterministic actor writing the action under the ``action`` key.
        value_network: critic reading the observation and action and writing
            ``state_action_value``.

    Keyword Args:
        loss_function: critic distance, ``"l2"`` (default, the paper), ``"l1"`` or
            ``"smooth_l1"``.
        delay_actor: keep a target actor. Defaults to ``True`` as in the paper; TorchRL's
            ``DDPGLoss`` defaults to ``False``.
        delay_value: keep a target critic. Defaults to ``True``.
        separate_losses: train parameters the critic shares with the actor by the actor loss
            only. Defaults to ``False``.
        gamma: refused, as by TorchRL: the discount is set by :meth:`make_value_estimator`.
        reduction: ``"mean"`` (default; also ``None``), ``"sum"`` or ``"none"``.
        use_prioritized_weights: weight the losses by ``priority_weight`` when present
            (``"auto"``, default, or ``True``), or never (``False``).
        action_spec: optional; DDPG does not need the action bounds.

    ``forward`` returns TorchRL's entries: ``loss_actor``, ``loss_value``, ``pred_value`` and
    ``target_value`` (one value per sample), ``pred_value_max`` and ``target_value_max``.
    :meth:`value_loss`'s metadata holds TorchRL's entries -- those four and ``td_error``
    (``(Q(s, a) - y)^2`` per sample) -- and ``next_state_value``; it and :meth:`actor_loss`'s
    add the detached diagnostics ``q_mean``, ``q_max``, ``q_min``, ``target_mean``,
    ``td_error_mean``, ``state_action_value_actor``. ``forward`` and :meth:`value_loss` write ``|Q - y|`` into
    the input under the priority key.

    .. note::
        Deviations from the paper: none in the loss. TorchRL's loss writes the *squared* TD
        error as priority; this one writes its absolute value, as prioritized replay
        (Schaul et al., 2016) defines it. The paper's L2 weight decay on the critic belongs to
        the optimizer.

    Examples:
        >>> import torch
        >>> from cc_torchrl.modules import make_deterministic_actor, make_qvalue
        >>> from cc_torchrl.objectives import DDPGLoss
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> spec = Bounded(-torch.ones(2), torch.ones(2), (2,))
        >>> actor = make_deterministic_actor(3, spec, hidden_sizes=(16,))
        >>> critic = make_qvalue(3, 2, hidden_sizes=(16,))
        >>> loss = DDPGLoss(actor, critic)
        >>> data = TensorDict({
        ...     "observation": torch.randn(4, 3), "action": spec.rand((4,)),
        ...     ("next", "observation"): torch.randn(4, 3),
        ...     ("next", "reward"): torch.randn(4, 1),
        ...     ("next", "done"): torch.zeros(4, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(4, 1, dtype=torch.bool),
        ... }, [4])
        >>> out = loss(data)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_actor', 'loss_value']
        >>> data["td_error"].shape
        torch.Size([4])

    References:
        Lillicrap et al., "Continuous control with deep reinforcement learning", ICLR 2016.
    """

    critic_name = "value_network"
    stacked_critic = False
    out_keys = ["loss_actor", "loss_value", "pred_value", "target_value", "pred_value_max", "target_value_max"]

    def __init__(
        self,
        actor_network: TensorDictModule,
        value_network: TensorDictModule,
        *,
        loss_function: str = "l2",
        delay_actor: bool = True,
        delay_value: bool = True,
        gamma: float | None = None,
        separate_losses: bool = False,
        reduction: str | None = None,
        use_prioritized_weights: str | bool = "auto",
        action_spec: TensorSpec | None = None,
    ) -> None:
        owner = type(self).__name__
        reject_deprecated(owner, gamma=gamma)
        if action_spec is not None:  # not needed by DDPG; checked so that a wrong one is not silently kept
            action_bounds(action_spec, "action", owner)
        super().__init__(
            actor_network,
            value_network,
            num_actor_nets=None,
            num_qvalue_nets=1,
            bounds=None,
            action_spec=action_spec,
            loss_function=loss_function,
            delay_actor=delay_actor,
            delay_qvalue=delay_value,
            separate_losses=separate_losses,
            reduction=reduction,
            use_prioritized_weights=use_prioritized_weights,
        )
        self.delay_value = delay_value

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict[str, Tensor]]:
        """Deterministic policy gradient: ``-Q(s, pi(s))``, the critic held fixed.

        Returns:
            ``(loss, metadata)``; metadata holds ``state_action_value_actor``.
        """
        action = self.actor_engine.act(tensordict, self._prepared("actor"))
        q = self.critic_engine.q(tensordict, self._prepared("frozen_critic"), action=action)[0]
        loss = self._reduce(-q, tensordict)
        return loss, {"state_action_value_actor": q.detach().mean()}

    def value_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict[str, Tensor]]:
        """Critic regression onto ``r + gamma (1 - term) Q^-(s', pi^-(s'))``.

        Writes ``|Q(s, a) - y|`` under the priority key.

        Returns:
            ``(loss, metadata)``; metadata holds ``td_error``, ``pred_value``, ``target_value``
            and ``next_state_value`` per sample, ``pred_value_max``, ``target_value_max`` and
            the critic diagnostics.
        """
        with torch.no_grad():
            next_td = self._next_inputs(tensordict)
            next_action = self.actor_engine.act(next_td, self._prepared("target_actor"))
            next_value = self.critic_engine.q(next_td, self._prepared("target_critic"), action=next_action)[0]
            target = self._bellman_target(tensordict, next_value)
        pred = self.critic_engine.q(tensordict, self._prepared("critic"), detach_inputs=True)
        loss, td_error, squared = self._critic_loss(tensordict, pred, target)
        metadata = self._critic_diagnostics(pred, target, td_error)
        metadata.update(
            td_error=squared[0],
            pred_value=pred[0].detach(),
            target_value=target,
            next_state_value=next_value,
            pred_value_max=metadata["q_max"],  # one critic: its largest Q(s, a)
            target_value_max=target.max(),
        )
        return loss, metadata

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Both DDPG losses and their diagnostics.

        Args:
            tensordict: a batch of transitions with the actor's and critic's inputs, the
                action, and ``("next", reward | terminated | <observation keys>)``.

        Returns:
            A tensordict with TorchRL's entries: ``loss_actor``, ``loss_value``, ``pred_value``,
            ``target_value``, ``pred_value_max`` and ``target_value_max``.
        """
        loss_value, value_meta = self.value_loss(tensordict)
        loss_actor, _ = self.actor_loss(tensordict)
        entries = ("pred_value", "target_value", "pred_value_max", "target_value_max")
        return TensorDict(
            {"loss_actor": loss_actor, "loss_value": loss_value, **{key: value_meta[key] for key in entries}}, []
        )
