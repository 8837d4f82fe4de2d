"""Target updates: TorchRL's ``SoftUpdate`` with one fused Polyak step over every tensor."""

from __future__ import annotations

import torch
from torch import Tensor
from torchrl.objectives import SoftUpdate

from cc_torchrl.objectives.common import cache_entry

__all__ = ["ForeachSoftUpdate"]


class ForeachSoftUpdate(SoftUpdate):
    """:class:`~torchrl.objectives.SoftUpdate` whose step is one ``torch._foreach_lerp_``.

    TorchRL's updater finds the targets (``target_*_params``) and their sources and lerps
    them tensordict by tensordict, rebuilding detached views at every step. This one keeps
    the same discovery, arguments and state, but gathers the tensors once into two flat lists
    and moves all of them in a single fused call: ``target <- target + tau (source - target)``.
    The lists are kept in the loss's TorchRL cache, so they are gathered anew whenever the
    loss erases it.

    Create it after the loss has been moved to its device (as with TorchRL's updaters).

    Examples:
        >>> import torch
        >>> from torchrl.data import Bounded
        >>> from cc_torchrl.modules import make_deterministic_actor, make_qvalue
        >>> from cc_torchrl.objectives import TD3Loss
        >>> spec = Bounded(-torch.ones(1), torch.ones(1), (1,))
        >>> loss = TD3Loss(make_deterministic_actor(2, spec, hidden_sizes=(4,)),
        ...                make_qvalue(2, 1, hidden_sizes=(4,)), action_spec=spec)
        >>> updater = ForeachSoftUpdate(loss, tau=0.005)
        >>> updater.step()
    """

    def init_(self) -> None:  # noqa: D102 (TargetNetUpdater's)
        super().init_()
        # the targets TorchRL's init_ kept (those distinct from their sources), by key
        self._selected = tuple(key if isinstance(key, tuple) else (key,) for key in self._targets.keys(True, True))
        self._cache_name = "foreach_soft_update " + repr(self._selected)

    def _tensor_lists(self) -> tuple[list[Tensor], list[Tensor]]:
        """The source and target tensors, gathered once, as an entry of the loss's TorchRL cache.

        Whatever erases that cache (``.to()``; for the cc_torchrl losses also
        ``load_state_dict``, which ``assign=True`` makes replace the tensors) makes the next
        step gather them anew from the loss.
        """
        return cache_entry(self.loss_module, self._cache_name, self._gather)

    def _gather(self) -> tuple[list[Tensor], list[Tensor]]:
        loss, sources, targets = self.loss_module, [], []
        for name, *leaf in self._selected:
            targets.append(getattr(loss, name).get(tuple(leaf)))
            sources.append(getattr(loss, name.removeprefix("target_")).get(tuple(leaf)))
        return sources, targets

    @torch.no_grad()
    def step(self) -> None:  # noqa: D102 (SoftUpdate.step)
        if not self.initialized:
            raise RuntimeError(f"{type(self).__name__} must be initialized (init_()) before step().")
        sources, targets = self._tensor_lists()
        torch._foreach_lerp_(targets, sources, 1 - self.eps)
