"""Collector factory: TorchRL's collectors by name, one process or several, synchronous or not."""

from __future__ import annotations

from collections.abc import Callable

from torchrl.collectors import Collector, MultiAsyncCollector, MultiSyncCollector
from torchrl.envs import EnvBase
from torchrl.weight_update import SharedMemWeightSyncScheme

__all__ = ["COLLECTOR_KINDS", "MULTIPROCESS_COLLECTORS", "make_collector"]

#: Collectors ``collector.name`` can name: ``sync`` steps the environment in this process, between
#: updates; ``multi_sync`` steps one copy per worker process and gathers one batch from all of
#: them; ``async`` lets every worker collect its own batches while this process learns.
COLLECTOR_KINDS = ("sync", "multi_sync", "async")
#: The kinds whose environments run in worker processes.
MULTIPROCESS_COLLECTORS = frozenset({"multi_sync", "async"})


def make_collector(kind: str, make_env: Callable[[], EnvBase], policy, *, num_workers: int = 1,
                   env: EnvBase | None = None, **kwargs):
    """A TorchRL collector of ``kind`` (one of :data:`COLLECTOR_KINDS`).

    Args:
        kind: ``sync`` (:class:`~torchrl.collectors.Collector`), ``multi_sync``
            (:class:`~torchrl.collectors.MultiSyncCollector`: each batch holds
            ``frames_per_batch / num_workers`` frames of every worker) or ``async``
            (:class:`~torchrl.collectors.MultiAsyncCollector`: each batch is ``frames_per_batch``
            frames of one worker, which goes on collecting while the batch is used). The workers
            keep their own copy of the policy weights and see new ones only at
            ``update_policy_weights_()`` (TorchRL's atomic shared-memory scheme), so that what
            they act with is one version of the weights, as old as the caller's schedule says.
        make_env: builds one worker's environment (called in the worker).
        policy: the acting policy.

    Keyword Args:
        num_workers: worker processes (``multi_sync`` and ``async``).
        env: the environment a ``sync`` collector steps (default: ``make_env()``).
        **kwargs: the collector's own arguments (``frames_per_batch``, ``total_frames``, ...).

    Raises:
        ValueError: an unknown ``kind`` or a ``num_workers`` below 1.

    Examples:
        >>> from torchrl.envs import GymEnv
        >>> collector = make_collector("sync", lambda: GymEnv("Pendulum-v1"), None, frames_per_batch=10,
        ...                            total_frames=20)
        >>> [batch.numel() for batch in collector]
        [10, 10]
        >>> make_collector("async2", lambda: GymEnv("Pendulum-v1"), None, frames_per_batch=10)
        Traceback (most recent call last):
        ...
        ValueError: kind='async2' is not a collector; expected one of ['sync', 'multi_sync', 'async'].
    """
    if kind not in COLLECTOR_KINDS:
        raise ValueError(f"kind={kind!r} is not a collector; expected one of {list(COLLECTOR_KINDS)}.")
    if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 1:
        raise ValueError(f"num_workers={num_workers!r} is not supported; expected an integer >= 1.")
    if kind == "sync":
        return Collector(env if env is not None else make_env(), policy, **kwargs)
    collector_class = MultiSyncCollector if kind == "multi_sync" else MultiAsyncCollector
    kwargs.setdefault("weight_sync_schemes", {"policy": SharedMemWeightSyncScheme(atomic=True)})
    return collector_class([make_env] * num_workers, policy, **kwargs)
