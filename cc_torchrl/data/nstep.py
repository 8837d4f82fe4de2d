"""n-step transitions: TorchRL's ``MultiStep``, with each transition's termination taken from the end of its window."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data.postprocs import MultiStep

__all__ = ["NStepTransitions"]


class NStepTransitions(MultiStep):
    """Turn a collector's batch into n-step transitions (the collector's ``postproc``).

    TorchRL's ``MultiStep`` (``torchrl.data.postprocs``) replaces each transition's reward by
    the discounted sum of the next ``n_steps`` rewards (fewer where the trajectory or the batch
    ends), its next observation by the one after them, and writes ``steps_to_next_obs``, which
    the losses' value estimators read to discount the bootstrap by ``gamma ** steps``. It keeps
    each transition's own termination flag, though: a window that runs into a terminal state
    would then bootstrap from it. This transform also takes ``("next", "terminated")`` from the
    last step of each window, so that such a transition's target is its discounted rewards alone.

    Examples:
        >>> from tensordict import TensorDict
        >>> flags = torch.tensor([False, False, True, False]).unsqueeze(-1)
        >>> batch = TensorDict({"observation": torch.arange(4.0).unsqueeze(-1), "next": {
        ...     "observation": torch.arange(1.0, 5.0).unsqueeze(-1), "reward": torch.ones(4, 1),
        ...     "done": flags, "terminated": flags, "truncated": torch.zeros(4, 1, dtype=torch.bool)}}, [4])
        >>> out = NStepTransitions(gamma=0.5, n_steps=2)(batch)
        >>> out["next", "reward"].squeeze(-1), out["steps_to_next_obs"]
        (tensor([1.5000, 1.5000, 1.0000, 1.0000]), tensor([2, 2, 1, 1]))
        >>> out["next", "terminated"].squeeze(-1)
        tensor([False,  True,  True, False])
    """

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``MultiStep``'s n-step transitions of a batch (time its last dimension), terminations from each window's end."""
        terminated = tensordict.get(("next", "terminated")).clone()
        out = super().forward(tensordict)
        steps = out.get("steps_to_next_obs")  # [*batch], time the last dimension
        time = torch.arange(steps.shape[-1], device=steps.device).expand_as(steps)
        last = (time + steps - 1).reshape(*steps.shape, *([1] * (terminated.dim() - steps.dim())))
        out.set(("next", "terminated"), terminated.gather(steps.dim() - 1, last.expand_as(terminated)))
        return out
