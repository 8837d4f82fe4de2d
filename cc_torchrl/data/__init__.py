"""Replay-buffer factory: TorchRL's uniform or prioritized buffers over a lazy storage; the collector factory."""

from __future__ import annotations

from pathlib import Path

import torch
from torchrl.data import (
    LazyMemmapStorage,
    LazyTensorStorage,
    TensorDictPrioritizedReplayBuffer,
    TensorDictReplayBuffer,
)

from cc_torchrl.data.collectors import COLLECTOR_KINDS, MULTIPROCESS_COLLECTORS, make_collector, shutdown_collector
from cc_torchrl.data.nstep import NStepTransitions

__all__ = [
    "make_replay_buffer", "anneal_priority_beta", "NStepTransitions", "REPLAY_KINDS", "STORAGE_KINDS",
    "make_collector", "shutdown_collector", "COLLECTOR_KINDS", "MULTIPROCESS_COLLECTORS",
]

#: Replay buffers ``replay.name`` can name.
REPLAY_KINDS = ("uniform", "prioritized")
#: Storages ``replay.storage`` can name.
STORAGE_KINDS = ("memory", "memmap")


def make_replay_buffer(
    kind: str = "uniform",
    *,
    size: int,
    batch_size: int,
    storage: str = "memory",
    alpha: float = 0.6,
    beta: float = 0.4,
    eps: float = 1e-6,
    device: str | torch.device = "cpu",
    scratch_dir: str | Path | None = None,
    priority_key: str = "td_error",
    seed: int | None = None,
) -> TensorDictReplayBuffer:
    """A TorchRL replay buffer.

    Args:
        kind: ``"uniform"`` (:class:`~torchrl.data.TensorDictReplayBuffer`) or
            ``"prioritized"`` (:class:`~torchrl.data.TensorDictPrioritizedReplayBuffer`,
            proportional, which writes ``priority_weight`` into each sample).

    Keyword Args:
        size: capacity in transitions.
        batch_size: transitions per :meth:`~torchrl.data.ReplayBuffer.sample`.
        storage: ``"memory"`` (:class:`~torchrl.data.LazyTensorStorage`) or ``"memmap"``
            (:class:`~torchrl.data.LazyMemmapStorage` under ``scratch_dir``).
        alpha: prioritization exponent (prioritized).
        beta: importance-weight exponent (prioritized).
        eps: added to every priority (prioritized).
        device: storage device.
        scratch_dir: where a memory-mapped storage keeps its files.
        priority_key: the key the losses write their TD error under.
        seed: seeds the prioritized sampler's own :class:`torch.Generator` (TorchRL's CPU
            sampler otherwise draws from numpy's global generator, which nothing seeds); the
            uniform sampler draws from torch's global generator, seeded with the run.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> rb = make_replay_buffer("prioritized", size=100, batch_size=4)
        >>> rb.extend(TensorDict({"x": torch.arange(10.0)}, [10]))
        tensor([0, 1, 2, 3, 4, 5, 6, 7, 8, 9])
        >>> sorted(rb.sample().keys())
        ['index', 'priority_weight', 'x']
        >>> def draws(seed):
        ...     rb = make_replay_buffer("prioritized", size=100, batch_size=4, seed=seed)
        ...     _ = rb.extend(TensorDict({"x": torch.arange(10.0)}, [10]))
        ...     return rb.sample()["x"].tolist()
        >>> draws(0) == draws(0)
        True
    """
    if kind not in REPLAY_KINDS:
        raise ValueError(f"replay.name={kind!r} is not supported; expected one of {list(REPLAY_KINDS)}.")
    if storage not in STORAGE_KINDS:
        raise ValueError(f"replay.storage={storage!r} is not supported; expected one of {list(STORAGE_KINDS)}.")
    if storage == "memory":
        store = LazyTensorStorage(size, device=device)
    else:
        store = LazyMemmapStorage(size, device=device, scratch_dir=scratch_dir)
    if kind == "uniform":
        return TensorDictReplayBuffer(storage=store, batch_size=batch_size)
    generator = None if seed is None else torch.Generator().manual_seed(seed)
    return TensorDictPrioritizedReplayBuffer(
        alpha=alpha, beta=beta, eps=eps, storage=store, batch_size=batch_size, priority_key=priority_key,
        generator=generator,
    )


def anneal_priority_beta(buffer: TensorDictReplayBuffer, start: float, end: float, progress: float) -> None:
    """Set a prioritized buffer's ``beta`` linearly between ``start`` and ``end``.

    ``progress`` runs from 0 (start of training) to 1 (end); a uniform buffer is left alone.
    """
    sampler = buffer.sampler
    if hasattr(sampler, "beta"):
        sampler.beta = start + (end - start) * min(max(progress, 0.0), 1.0)
