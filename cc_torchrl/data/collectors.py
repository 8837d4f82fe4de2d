"""Collector factory: TorchRL's collectors by name, one process or several, synchronous or not."""

from __future__ import annotations

import importlib.util
import inspect
import os
import warnings
from collections.abc import Callable

import torch
from torchrl.collectors import Collector, MultiAsyncCollector, MultiSyncCollector
from torchrl.envs import EnvBase
from torchrl.weight_update import SharedMemWeightSyncScheme

__all__ = ["COLLECTOR_KINDS", "MULTIPROCESS_COLLECTORS", "make_collector", "shutdown_collector"]

#: Collectors ``collector.name`` can name: ``sync`` steps the environment in this process, between
#: updates; ``multi_sync`` steps one copy per worker process and gathers one batch from all of
#: them; ``async`` lets every worker collect its own batches while this process learns; ``ray`` does
#: what ``async`` does with its workers as Ray actors (TorchRL's ``RayCollector``), here or on a cluster.
COLLECTOR_KINDS = ("sync", "multi_sync", "async", "ray")
#: The kinds whose environments run in worker processes.
MULTIPROCESS_COLLECTORS = frozenset({"multi_sync", "async"})


def make_collector(kind: str, make_env: Callable[[], EnvBase], policy, *, num_workers: int = 1,
                   env: EnvBase | None = None, ray_address: str | None = None, **kwargs):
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
            ``ray`` (TorchRL's ``torchrl.collectors.distributed.RayCollector``, asynchronous: each batch is
            ``frames_per_batch`` frames of one Ray actor running a
            :class:`~torchrl.collectors.Collector`) needs the ``ray`` extra; its actors too see new
            weights only at ``update_policy_weights_()``, which puts them in Ray's object store once
            and sends every actor a reference (no process group to set up).
        make_env: builds one worker's environment (called in the worker).
        policy: the acting policy.

    Keyword Args:
        num_workers: worker processes (``multi_sync`` and ``async``), or Ray actors (``ray``).
        env: the environment a ``sync`` collector steps (default: ``make_env()``).
        ray_address: ``ray``: the Ray cluster to join (``ray.init(address=...)``: ``"auto"``,
            ``"ray://<head>:10001"``); ``None`` joins the cluster that the ``RAY_ADDRESS``
            environment variable names, as ``ray.init`` does, and without it starts a local Ray
            instance for the collector (or uses the one this process already started), which it
            shuts down with the collector.
        **kwargs: the collector's own arguments (``frames_per_batch``, ``total_frames``, ...); for
            ``ray``, those ``RayCollector`` does not take go to every actor's ``Collector``.

    Raises:
        ValueError: an unknown ``kind`` or a ``num_workers`` below 1.
        ImportError: ``ray`` without Ray installed.

    Examples:
        >>> from torchrl.envs import GymEnv
        >>> collector = make_collector("sync", lambda: GymEnv("Pendulum-v1"), None, frames_per_batch=10,
        ...                            total_frames=20)
        >>> [batch.numel() for batch in collector]
        [10, 10]
        >>> make_collector("async2", lambda: GymEnv("Pendulum-v1"), None, frames_per_batch=10)
        Traceback (most recent call last):
        ...
        ValueError: kind='async2' is not a collector; expected one of ['sync', 'multi_sync', 'async', 'ray'].
    """
    if kind not in COLLECTOR_KINDS:
        raise ValueError(f"kind={kind!r} is not a collector; expected one of {list(COLLECTOR_KINDS)}.")
    if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 1:
        raise ValueError(f"num_workers={num_workers!r} is not supported; expected an integer >= 1.")
    if kind == "sync":
        return Collector(env if env is not None else make_env(), policy, **kwargs)
    if kind == "ray":
        return _ray_collector(make_env, policy, num_workers=num_workers, address=ray_address, **kwargs)
    collector_class = MultiSyncCollector if kind == "multi_sync" else MultiAsyncCollector
    kwargs.setdefault("weight_sync_schemes", {"policy": SharedMemWeightSyncScheme(atomic=True)})
    return collector_class([make_env] * num_workers, policy, **kwargs)


def shutdown_collector(collector, *, timeout: float | None = None) -> None:
    """Shut ``collector`` down, then the weight-sync schemes it was given.

    TorchRL's multi-process collectors leave their schemes to the garbage collector, whose
    ``__del__`` puts a "stop" on a multiprocessing queue, which starts that queue's feeder thread.
    When that happens while the interpreter exits (the collector kept alive until then, by a
    traceback for one), the new thread never starts and the process never exits. Shutting the
    schemes down here, while the interpreter runs, leaves their ``__del__`` nothing to do.

    Args:
        collector: a collector :func:`make_collector` built.
        timeout: ``multi_sync`` and ``async``: seconds the workers get to exit before they are
            terminated, then killed (TorchRL's default: 10).
    """
    if isinstance(collector, (MultiSyncCollector, MultiAsyncCollector)):
        collector.shutdown(**({} if timeout is None else {"timeout": timeout}))
    else:
        collector.shutdown()
    # TorchRL keeps the schemes a collector was given in this attribute (a test pins it)
    for scheme in (getattr(collector, "_weight_sync_schemes", None) or {}).values():
        scheme.shutdown()


def _ray_collector(make_env: Callable[[], EnvBase], policy, *, num_workers: int, address: str | None, **kwargs):
    """TorchRL's ``RayCollector``: ``num_workers`` actors, one CPU each, weights through Ray's object store."""
    if importlib.util.find_spec("ray") is None:
        raise ImportError("kind='ray' needs Ray, which is not installed; expected pip install \"cc_torchrl[ray]\" "
                          "(or another kind: sync, multi_sync, async).")
    from torchrl.collectors.distributed import RayCollector

    own = set(inspect.signature(RayCollector).parameters)
    collector_kwargs = {key: kwargs.pop(key) for key in list(kwargs) if key not in own}
    device = kwargs.get("device")
    remote = {"num_cpus": 1}
    if device is not None and torch.device(device).type == "cuda":
        remote["num_gpus"] = 1 / num_workers  # the actors share the GPU the learner uses
    # a local instance: no dashboard (its start is most of Ray's), as many CPUs as actors if there are
    # fewer cores; the actors' output stays in Ray's session logs, their errors reach the learner
    init = {"include_dashboard": False, "log_to_driver": False, "logging_level": "warning"}
    # Ray's own convention: with no address given, RAY_ADDRESS names the cluster to join (ray.init
    # would join it anyway, and then refuse the num_cpus meant for a local instance)
    address = address if address is not None else (os.environ.get("RAY_ADDRESS") or None)
    init.update({"address": address} if address is not None
                else {"num_cpus": max(os.cpu_count() or 1, num_workers)})
    with warnings.catch_warnings():
        # init_random_frames is split over the actors (the total is as asked, whichever acts first)
        warnings.filterwarnings("ignore", "async distributed data collection with init_random_frames")
        return RayCollector([make_env] * num_workers, policy, sync=False, ray_init_config=init,
                            remote_configs=remote, collector_kwargs=collector_kwargs,
                            weight_updater=_object_store_weights(), **kwargs)


def _object_store_weights():
    """A constructor of TorchRL's ``RayWeightUpdater`` bound to the collector it is given to.

    TorchRL's default for ``RayCollector`` (``RayWeightSyncScheme``) sets up a Gloo process group
    between the learner and every actor at the first push; the legacy updater needs none: each push
    is one ``ray.put`` of the weights and one call per actor, which Ray runs before the actor's next
    batch.
    """
    from torchrl.collectors.weight_update import RayWeightUpdater

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # TorchRL's legacy updaters warn when subclassed

        class ObjectStoreWeights(RayWeightUpdater):
            def __init__(self):
                super().__init__(policy_weights=None, remote_collectors=[])

            def register_collector(self, collector):
                super().register_collector(collector)
                self.policy_weights, self.remote_collectors = collector.policy_weights, collector.remote_collectors
                self._batches_since_weight_update = [0] * len(self.remote_collectors)

            def _sync_weights_with_worker(self, worker_id: int, server_weights):
                self.remote_collectors[worker_id].update_policy_weights_.remote(policy_or_weights=server_weights)
                self._batches_since_weight_update[worker_id] = 0

    return ObjectStoreWeights
