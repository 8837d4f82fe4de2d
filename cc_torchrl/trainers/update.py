"""One gradient step: sample, losses, backward, optimizers, policy delay, priorities, targets."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import CudaGraphModule
from torchrl.data import TensorDictReplayBuffer
from torchrl.objectives.utils import TargetNetUpdater

from cc_torchrl.algorithms import AlgorithmSpec, spec_of
from cc_torchrl.objectives.common import ActorCriticLoss, check_positive_int

__all__ = ["UpdateStep", "NonFiniteError"]


def _clear_grads(groups: list[list[torch.Tensor]]) -> None:
    """``optimizer.zero_grad(set_to_none=True)`` for parameter lists, without its per-call overhead."""
    for params in groups:
        for p in params:
            p.grad = None


def _all_finite(loss: torch.Tensor, grads: list[torch.Tensor]) -> torch.Tensor:
    """Whether ``loss`` and every gradient are finite, as a 0-d bool tensor (no sync).

    The check :class:`torch.amp.GradScaler` makes before its optimizer steps, with a scale
    of one: one pass over the gradients, where a total norm takes two. The flag starts at
    ``0 * loss``: zero for a finite loss, NaN otherwise.
    """
    found = (loss * 0).float()
    if grads:
        torch._amp_foreach_non_finite_check_and_unscale_(grads, found, torch.ones((), device=loss.device))
    return found == 0


class NonFiniteError(RuntimeError):
    """A NaN or Inf loss or gradient; no update is applied from it.

    The update step fills ``term`` (``loss_qvalue``, ``loss_actor``, ...), ``kind`` (``loss`` or
    ``gradient``), ``value`` and ``update``; the training loop adds ``frame`` and the last good
    ``checkpoint``. An update step with ``cudagraphs=True`` finds the fault at its next
    :meth:`UpdateStep.check_finite`, with the optimizers having skipped the faulty steps on the
    device: ``value`` is then ``None`` and ``since`` the first update the check covers.
    """

    def __init__(self, term: str, kind: str, value: float | None, update: int, since: int | None = None) -> None:
        super().__init__(term, kind, value, update, since)
        self.term, self.kind, self.value, self.update, self.since = term, kind, value, update, since
        self.frame: int | None = None
        self.checkpoint: str | None = None

    def __str__(self) -> str:
        what = f"non-finite {self.term}" if self.kind == "loss" else f"non-finite gradient of {self.term}"
        if self.value is not None:
            what += f" ({self.value})" if self.kind == "loss" else f" (norm {self.value})"
        updates = (f"update {self.update}" if self.since is None or self.since == self.update
                   else f"updates {self.since}-{self.update}")
        where = f"at {updates}" if self.frame is None else f"at frame {self.frame} ({updates})"
        applied = ("the run stopped without applying this update" if self.since is None else
                   "the optimizers skipped every non-finite step and the run stopped")
        kept = (f"the last checkpoint, {self.checkpoint}, is intact" if self.checkpoint
                else "no checkpoint had been written yet")
        return (
            f"{what} {where}: {applied}; {kept}. This usually means a NaN or "
            "Inf reward or observation from the environment, or diverging critics: check the environment's "
            "outputs, try a smaller optim.lr or env.reward_scale, optim.max_grad_norm, or "
            "env.normalize_observations=true."
        )


class UpdateStep:
    """One update of an off-policy actor-critic, as the loss's algorithm spec declares it.

    Each call samples a batch, steps the critics on the loss's ``value_loss``, writes the TD errors
    back to a prioritized buffer, and every ``policy_delay`` calls steps the actor (with the
    losses the spec's ``actor_terms`` add: SAC's temperature) and moves the targets. TD3's
    delayed policy update is ``policy_delay=2``: the actor and the targets move only on actor
    steps.

    With ``sequential=True`` (an algorithm of several pairs: SD3) a call runs the reference's
    schedule: pair 1 on one batch, then pair 2 on a fresh batch, each pass moving its own
    targets.

    A NaN or Inf in any loss or gradient raises :class:`NonFiniteError`, naming the loss term,
    before that optimizer steps: no update is applied from a non-finite value.

    With ``cudagraphs=True`` each of the update's passes (critics only; critics, actor and
    temperature) is one function free of host synchronization, and on a CUDA device each is
    captured in a CUDA graph (tensordict's :class:`~tensordict.nn.CudaGraphModule`) and replayed
    on the following calls; the sampling, the priorities and the target update run outside it.
    The non-finite check then runs on the device: the fused Adam optimizers (required) skip a
    step whose loss or gradients are not finite, through the ``found_inf`` flag
    ``torch.amp.GradScaler`` uses, and :meth:`check_finite` -- one host synchronization,
    called by the training loop after each collector batch -- raises the :class:`NonFiniteError`.
    On the CPU the same functions run uncaptured.

    Args:
        loss: the loss module.
        optimizers: ``{"critic": ..., "actor": ..., "alpha": ...}`` (``alpha`` optional).
        target_updater: TorchRL's ``SoftUpdate`` / ``HardUpdate`` (or ``PairSoftUpdate``).

    Keyword Args:
        policy_delay: critic updates per actor update.
        max_grad_norm: clip each network's gradient norm to this; ``None`` for no clipping.
        sequential: the pair-by-pair schedule of an algorithm with several pairs (SD3).
        compile: run the loss's ``value_loss`` and ``actor_loss`` through ``torch.compile``.
        cudagraphs: the capturable update above (every optimizer a fused Adam).
        algorithm: the algorithm's spec; by default the registered one of the loss's class.

    Examples:
        >>> import torch
        >>> from torchrl.data import Bounded
        >>> from torchrl.objectives import SoftUpdate
        >>> from cc_torchrl.data import make_replay_buffer
        >>> from cc_torchrl.modules import make_deterministic_actor, make_qvalue
        >>> from cc_torchrl.objectives import TD3Loss
        >>> from tensordict import TensorDict
        >>> action_spec = Bounded(-torch.ones(1), torch.ones(1), (1,))
        >>> loss = TD3Loss(make_deterministic_actor(2, action_spec, hidden_sizes=(8,)),
        ...                make_qvalue(2, 1, hidden_sizes=(8,)), action_spec=action_spec)
        >>> optimizers = {"critic": torch.optim.Adam(loss.qvalue_network_params.parameters()),
        ...               "actor": torch.optim.Adam(loss.actor_network_params.parameters())}
        >>> step = UpdateStep(loss, optimizers, SoftUpdate(loss, tau=0.005), policy_delay=2)
        >>> rb = make_replay_buffer(size=100, batch_size=8)
        >>> _ = rb.extend(TensorDict({
        ...     "observation": torch.randn(32, 2), "action": action_spec.rand((32,)),
        ...     ("next", "observation"): torch.randn(32, 2), ("next", "reward"): torch.randn(32, 1),
        ...     ("next", "done"): torch.zeros(32, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(32, 1, dtype=torch.bool)}, [32]))
        >>> metrics = step(rb)
        >>> "loss_actor" in metrics.keys(), "loss_actor" in step(rb).keys()
        (False, True)
    """

    def __init__(
        self,
        loss: ActorCriticLoss,
        optimizers: dict[str, torch.optim.Optimizer],
        target_updater: TargetNetUpdater,
        *,
        policy_delay: int = 1,
        max_grad_norm: float | None = None,
        sequential: bool = False,
        compile: bool = False,
        cudagraphs: bool = False,
        algorithm: AlgorithmSpec | None = None,
    ) -> None:
        check_positive_int("UpdateStep: policy_delay", policy_delay)
        if max_grad_norm is not None and not max_grad_norm > 0:
            raise ValueError(f"UpdateStep: max_grad_norm={max_grad_norm!r} is not supported; expected None or > 0.")
        self.algorithm = spec_of(loss) if algorithm is None else algorithm
        if sequential and self.algorithm.pairs < 2:
            raise ValueError(
                f"UpdateStep: sequential=True is the pair-by-pair schedule; {type(loss).__name__} has no pairs."
            )
        self.loss = loss
        self.optimizers = optimizers
        self.target_updater = target_updater
        self.policy_delay = policy_delay
        self.max_grad_norm = max_grad_norm
        self.sequential = sequential
        self.num_updates = 0
        self._value_loss, self._actor_loss = loss.value_loss, loss.actor_loss
        if compile:
            # two functions of their own: TorchRL wraps both methods in one function, and
            # torch.compile keeps its graphs per code object

            def value_loss(batch, **kwargs):
                return loss.value_loss(batch, **kwargs)

            def actor_loss(batch, **kwargs):
                return loss.actor_loss(batch, **kwargs)

            self._value_loss, self._actor_loss = torch.compile(value_loss), torch.compile(actor_loss)
        self.cudagraphs = cudagraphs
        #: the call of each pass that captures it on CUDA; the calls before run eagerly (and compile)
        self.graph_warmup = 5 if compile else 2
        self._graphs: dict[tuple[int | None, bool], object] = {}
        self._flags: dict[str, torch.Tensor] = {}  # term -> [loss non-finite, loss or gradient non-finite]
        self._checked = 0  # the updates the last check_finite covered
        if cudagraphs:
            for name, opt in optimizers.items():
                if not all(group.get("fused") for group in opt.param_groups):
                    raise ValueError(
                        f"UpdateStep: cudagraphs=True needs fused Adam optimizers (torch.optim.Adam(..., fused=True)), "
                        f"which skip a non-finite step on the device; the {name!r} optimizer is "
                        f"{type(opt).__name__} without fused=True."
                    )
            self._make_capturable()

    def state_dict(self) -> dict:
        """Optimizer states, the update counter and the target updater's progress."""
        return {
            "num_updates": self.num_updates,
            "optimizers": {k: opt.state_dict() for k, opt in self.optimizers.items()},
            "target_updater": self.target_updater.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` saved."""
        self.num_updates = state["num_updates"]
        for key, opt in self.optimizers.items():
            opt.load_state_dict(state["optimizers"][key])
        self.target_updater.load_state_dict(state["target_updater"])
        self._checked = self.num_updates
        if self.cudagraphs:  # the saved groups may come from a run without it
            self._make_capturable()

    def _make_capturable(self) -> None:
        """Mark every optimizer group capturable (a fused Adam's steps are the same either way)."""
        for opt in self.optimizers.values():
            for group in opt.param_groups:
                group["capturable"] = True

    def _optimize(self, *terms: tuple[str, torch.Tensor, str]) -> None:
        """Zero, backward, check, clip, step, for one or more ``(optimizer, loss, term)``.

        Terms optimized together (SAC's actor and temperature, whose losses share no
        parameter) take one backward pass of their sum. A non-finite loss or gradient raises
        :class:`NonFiniteError` before any of their ``optimizer.step()``, with the gradients
        cleared, so neither the parameters nor the optimizers' moments move.
        """
        groups = [[p for group in self.optimizers[name].param_groups for p in group["params"]] for name, _, _ in terms]
        _clear_grads(groups)
        total = terms[0][1] if len(terms) == 1 else sum(loss for _, loss, _ in terms)
        total.backward()
        all_finite = None
        for (_, loss, term), params in zip(terms, groups, strict=True):
            grads = [p.grad for p in params if p.grad is not None]
            if self.max_grad_norm is not None:
                grad_norm = torch.nn.utils.get_total_norm(grads) if grads else torch.zeros((), device=loss.device)
                finite = torch.isfinite(loss.detach()) & torch.isfinite(grad_norm)
            else:
                finite = _all_finite(loss.detach(), grads)
            if self.cudagraphs:  # recorded on the device, for check_finite
                flag = self._flag(term, loss.device)
                flag.logical_or_(torch.stack([~torch.isfinite(loss.detach()), ~finite]))
                all_finite = finite if all_finite is None else all_finite & finite
            elif not bool(finite):  # one sync per optimizer
                _clear_grads(groups)
                if not torch.isfinite(loss.detach()):
                    raise NonFiniteError(term, "loss", float(loss.detach()), self.num_updates)
                raise NonFiniteError(term, "gradient", float(torch.nn.utils.get_total_norm(grads)), self.num_updates)
            if self.max_grad_norm is not None:
                torch.nn.utils.clip_grads_with_norm_(params, self.max_grad_norm, grad_norm)
        if all_finite is not None:  # a fused Adam skips the step (and keeps its step count) where this is one
            skip = (~all_finite).float()
            for name, _, _ in terms:
                self.optimizers[name].found_inf = skip
        for name, _, _ in terms:
            self.optimizers[name].step()

    def _flag(self, term: str, device: torch.device) -> torch.Tensor:
        """The device-side record of ``term``'s non-finite steps since the last :meth:`check_finite`."""
        flag = self._flags.get(term)
        if flag is None:
            flag = self._flags[term] = torch.zeros(2, dtype=torch.bool, device=device)
        return flag

    def check_finite(self) -> None:
        """Raise :class:`NonFiniteError` for any non-finite loss or gradient since the last check.

        Only for ``cudagraphs=True`` (otherwise every call has checked already): one host
        synchronization, however many updates it covers. The optimizers skipped the faulty
        steps, so no update was applied from a non-finite value.
        """
        since, self._checked = self._checked + 1, self.num_updates
        if not self._flags:
            return
        flags = torch.stack(list(self._flags.values())).cpu()
        if not bool(flags.any()):
            return
        for flag in self._flags.values():
            flag.zero_()
        term, (loss_bad, _) = next((t, f) for t, f in zip(self._flags, flags.tolist(), strict=True) if f[1])
        raise NonFiniteError(term, "loss" if loss_bad else "gradient", None, self.num_updates, since=since)

    def _steps(self, batch: TensorDictBase, pair: int | None, actor_step: bool) -> dict:
        """The losses and optimizer steps of one pass: what a CUDA graph captures."""
        kwargs = {} if pair is None else {"pair": pair}
        loss_qvalue, metrics = self._value_loss(batch, **kwargs)
        suffix = "" if pair is None else f" (pair {pair + 1})"
        self._optimize(("critic", loss_qvalue, self._critic_key + suffix))
        metrics = {k: v for k, v in metrics.items() if v.ndim == 0}
        metrics[self._critic_key] = loss_qvalue.detach()
        if actor_step:
            loss_actor, actor_metrics = self._actor_loss(batch, **kwargs)
            extra, extra_metrics = self.algorithm.actor_terms(self.loss, actor_metrics, batch, self.optimizers)
            self._optimize(("actor", loss_actor, "loss_actor" + suffix), *extra)
            metrics.update(extra_metrics, **{k: v for k, v in actor_metrics.items() if v.ndim == 0},
                           loss_actor=loss_actor.detach())
        return metrics

    def _captured(self, pair: int | None, actor_step: bool):
        """The pass ``(pair, actor_step)`` as a function of the batch returning a tensordict, captured on CUDA."""
        key = (pair, actor_step)
        if key not in self._graphs:
            priority_key = self.loss.tensor_keys.priority

            def steps(batch: TensorDictBase) -> TensorDict:
                out = TensorDict(self._steps(batch, pair, actor_step), [])
                if "priority_weight" in batch.keys():  # the TD errors the loss wrote, for the buffer
                    # a skipped step's NaN would poison the sum tree before check_finite stops the run
                    out.set(priority_key, torch.nan_to_num(batch.get(priority_key), nan=0.0, posinf=0.0))
                return out

            device = next(self.loss.parameters()).device
            if device.type == "cuda":
                steps = CudaGraphModule(steps, warmup=self.graph_warmup, in_keys=[], out_keys=[], device=device)
            self._graphs[key] = steps
        return self._graphs[key]

    def _pass(self, buffer: TensorDictReplayBuffer, batch: TensorDictBase, pair: int | None, actor_step: bool) -> dict:
        if self.cudagraphs:
            out = self._captured(pair, actor_step)(batch)
            priority_key = self.loss.tensor_keys.priority
            if priority_key in out.keys():
                batch.set(priority_key, out.get(priority_key))
            metrics = {k: v for k, v in out.items() if k != priority_key}
        else:
            metrics = self._steps(batch, pair, actor_step)
        if "priority_weight" in batch.keys():  # sampled from a prioritized buffer
            buffer.update_tensordict_priority(batch)
        if actor_step and self._pairwise_targets:
            self.target_updater.step(pair=pair)
        return metrics

    @property
    def _critic_key(self) -> str:
        return self.algorithm.critic_loss_key

    @property
    def _pairwise_targets(self) -> bool:
        """Whether the target updater moves one pair at a time (each pass its own pair's)."""
        return self.algorithm.pairs > 1 and isinstance(self.target_updater, self.algorithm.target_updater)

    def __call__(self, buffer: TensorDictReplayBuffer) -> TensorDict:
        """Run one update on batches sampled from ``buffer``; returns detached scalar metrics."""
        self.num_updates += 1
        actor_step = self.num_updates % self.policy_delay == 0
        if self.sequential:
            metrics = {}
            for pair in (0, 1):
                for key, value in self._pass(buffer, buffer.sample(), pair, actor_step).items():
                    metrics[key] = metrics[key] + value if key.startswith("loss_") and key in metrics else value
        else:
            metrics = self._pass(buffer, buffer.sample(), None, actor_step)
        if actor_step and not self._pairwise_targets:
            self.target_updater.step()
        return TensorDict(metrics, [])
