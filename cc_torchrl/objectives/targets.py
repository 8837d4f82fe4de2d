"""Target updates: TorchRL's ``SoftUpdate`` with one fused Polyak step over every tensor."""

from __future__ import annotations

import torch
from torch import Tensor
from torchrl.objectives import SoftUpdate

__all__ = ["ForeachSoftUpdate"]


class ForeachSoftUpdate(SoftUpdate):
    """:class:`~torchrl.objectives.SoftUpdate` whose step is one ``torch._foreach_lerp_``.

    TorchRL's updater finds the targets (``target_*_params``) and their sources and lerps
    them tensordict by tensordict, rebuilding detached views at every step. This one keeps
    the same discovery, arguments and state, but gathers the tensors once into two flat lists
    and moves all of them in a single fused call: ``target <- target + tau (source - target)``.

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

    def _tensor_lists(self) -> tuple[list[Tensor], list[Tensor]]:
        # the loss counts the times its tensors may have been replaced (``.to()``,
        # ``load_state_dict(assign=True)``: every erase of its caches); the lists follow
        generation = self.loss_module.__dict__.get("_tensor_generation")
        held = self.__dict__.get("_tensor_lists_cache")
        if held is not None and held[0] == generation:
            return held[1]
        self.__dict__.pop("_sources_val", None)  # TorchRL's own views of the tensors, as stale
        self.__dict__.pop("_targets_val", None)
        sources, targets = [], []
        for key, source in self._sources.items():
            target = self._targets.get(f"target_{key}")
            for leaf, value in source.items(True, True):
                sources.append(value)
                targets.append(target.get(leaf))
        self.__dict__["_tensor_lists_cache"] = (generation, (sources, targets))
        return sources, targets

    @torch.no_grad()
    def step(self) -> None:  # noqa: D102 (SoftUpdate.step)
        if not self.initialized:
            raise RuntimeError(f"{type(self).__name__} must be initialized (init_()) before step().")
        sources, targets = self._tensor_lists()
        torch._foreach_lerp_(targets, sources, 1 - self.eps)
