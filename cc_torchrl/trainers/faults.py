"""Faults from outside the losses, each as one error whose message is one line: bad data from the
environment, an environment that raises, a collector worker that dies, an output directory that
cannot be written.

The training loop raises these; ``cc-train`` reports each as one line and exits 3
(:class:`NonFiniteDataError`), 4 (:class:`EnvCrashError`, :class:`WorkerDiedError`) or 5
(:class:`OutputError`). ``WorkerWatch`` is the thread that notices a dead worker;
:mod:`cc_torchrl.trainers.fault_translation` turns the exceptions that reach the loop into these.
"""

from __future__ import annotations

import json
import os
import signal
import threading
from pathlib import Path

import gymnasium as gym
import torch
from tensordict import TensorDictBase

from cc_torchrl._words import one_line

__all__ = ["NonFiniteDataError", "EnvCrashError", "WorkerDiedError", "RayActorDied", "OutputError", "find_non_finite",
           "env_call", "WorkerEnvGuard", "worker_env_error"]


def _kept(checkpoint: str | None, emergency: bool) -> str:
    if checkpoint is None:
        return "no checkpoint had been written yet"
    if emergency:
        return f"a checkpoint of the progress so far was written to {checkpoint}"
    return f"the last checkpoint, {checkpoint}, is intact"


class NonFiniteDataError(RuntimeError):
    """A NaN or Inf in a collected observation or reward; raised before the batch reaches the buffer."""

    def __init__(self, env: str, key: str, value: float, frame: int, checkpoint: str | None) -> None:
        super().__init__(env, key, value, frame, checkpoint)
        self.env, self.key, self.value, self.frame, self.checkpoint = env, key, value, frame, checkpoint

    def __str__(self) -> str:
        return (
            f"non-finite {self.key} ({self.value}) from env.name={self.env!r} at frame {self.frame}: the run stopped "
            f"before storing its batch; {_kept(self.checkpoint, False)} and holds only finite data. Fix the "
            "environment, then run again with resume=true to continue from it."
        )


class EnvCrashError(RuntimeError):
    """The environment raised in one of its calls; ``checkpoint`` holds the progress before that batch."""

    def __init__(self, env: str, call: str, error: BaseException | str, frame: int, checkpoint: str | None,
                 emergency: bool) -> None:
        super().__init__(env, call, error, frame, checkpoint, emergency)
        self.env, self.call, self.error, self.frame = env, call, error, frame
        self.checkpoint, self.emergency = checkpoint, emergency

    def __str__(self) -> str:
        # a worker's exception reaches the main process as its record: "Type: message"
        cause = self.error if isinstance(self.error, str) else f"{type(self.error).__name__}: {one_line(self.error)}"
        return (
            f"env.name={self.env!r} raised in {self.call} after frame {self.frame} "
            f"({cause[:300]}); {_kept(self.checkpoint, self.emergency)}. "
            "Fix the environment, then run again with resume=true to continue."
        )


class WorkerDiedError(RuntimeError):
    """A collector worker process ended while the run still needed it."""

    def __init__(self, worker: int, workers: int, pid: int | None, exitcode: int | None, frame: int,
                 checkpoint: str | None, emergency: bool) -> None:
        super().__init__(worker, workers, pid, exitcode, frame, checkpoint, emergency)
        self.worker, self.workers, self.pid, self.exitcode, self.frame = worker, workers, pid, exitcode, frame
        self.checkpoint, self.emergency = checkpoint, emergency

    def __str__(self) -> str:
        if self.exitcode is not None and self.exitcode < 0:
            how = f"was killed by {signal.Signals(-self.exitcode).name}"
        else:
            how = f"exited with status {self.exitcode}"
        return (
            f"collector worker {self.worker} of {self.workers} (pid {self.pid}) {how} after frame {self.frame} "
            f"(the out-of-memory killer, or an environment that crashed its process); "
            f"{_kept(self.checkpoint, self.emergency)}. Run again with resume=true to continue."
        )


class RayActorDied(WorkerDiedError):
    """A collector=ray actor died (its process ended, or its node left the cluster); exit status 4."""

    def __str__(self) -> str:
        which = f"{self.worker} of {self.workers}" if self.worker is not None else f"of {self.workers}"
        pid = f" (pid {self.pid})" if self.pid is not None else ""
        return (
            f"Ray collector actor {which}{pid} died after frame {self.frame} (the out-of-memory killer, a crash "
            f"of its process or the loss of its node; Ray's session logs have its output); "
            f"{_kept(self.checkpoint, self.emergency)}. Run again with resume=true to continue."
        )


class OutputError(OSError):
    """Something of the run could not be written (a full disk, a read-only or vanished directory)."""

    def __init__(self, what: str, error: OSError, checkpoint: str | None) -> None:
        super().__init__(what, error, checkpoint)
        self.what, self.error, self.checkpoint = what, error, checkpoint

    def __str__(self) -> str:
        reason = self.error.strerror or one_line(self.error)
        where = f" ({self.error.filename})" if self.error.filename else ""
        return (
            f"could not write {self.what}{where}: {reason}; everything written before is kept and "
            f"{_kept(self.checkpoint, False)}. Free space or choose another hydra.run.dir, then run again with "
            "resume=true to continue from the checkpoint."
        )


def find_non_finite(td: TensorDictBase) -> tuple[str, int, float] | None:
    """``(key, row, value)`` of the earliest NaN or Inf among the floating-point entries of a flat batch.

    Examples:
        >>> from tensordict import TensorDict
        >>> reward = torch.tensor([[0.0], [1.0], [float("nan")]])
        >>> td = TensorDict({"observation": torch.zeros(3, 2), "next": {"reward": reward}}, [3])
        >>> find_non_finite(td)
        ('next.reward', 2, nan)
        >>> find_non_finite(td.exclude(("next", "reward"))) is None
        True
    """
    first = None
    for key, value in td.items(True, True):
        if not value.is_floating_point():
            continue
        bad = ~torch.isfinite(value.reshape(value.shape[0], -1)).all(-1)
        if bool(bad.any()):
            row = int(bad.nonzero()[0, 0])
            if first is None or row < first[1]:  # the earliest: an action follows its observation
                flat = value[row].reshape(-1)
                name = key if isinstance(key, str) else ".".join(key)
                first = (name, row, float(flat[~torch.isfinite(flat)][0]))
    return first


def env_call(error: BaseException) -> str | None:
    """The environment method an exception came from (``"step()"``, ``"reset()"``), from its traceback.

    The innermost frame of a ``step`` or ``reset`` method of a gymnasium environment that is not
    a wrapper: the user's environment itself.
    """
    found, tb = None, error.__traceback__
    while tb is not None:
        frame = tb.tb_frame
        owner = frame.f_locals.get("self")
        if frame.f_code.co_name in ("step", "reset") and isinstance(owner, gym.Env) \
                and not isinstance(owner, gym.Wrapper):
            found = f"{type(owner).__name__}.{frame.f_code.co_name}()"
        tb = tb.tb_next
    return found


class WorkerEnvGuard:
    """A collector worker's environment factory: an exception in the environment's step or reset is
    recorded (the call and the error, one JSON file in ``record_dir``) and ends the worker quietly.

    The main process then names the call from the record (:func:`worker_env_error`) instead of
    the worker's traceback on the console.
    """

    def __init__(self, factory, record_dir: str | Path) -> None:
        self.factory, self.record_dir = factory, Path(record_dir)

    def __call__(self):
        env = self.factory()
        for name in ("_step", "_reset"):
            setattr(env, name, self._guarded(getattr(env, name)))
        return env

    def _guarded(self, method):
        record_dir = self.record_dir

        def call(*args, **kwargs):
            try:
                return method(*args, **kwargs)
            except Exception as err:  # noqa: BLE001 - the environment's own exceptions
                record = {"call": env_call(err) or "a collector worker", "error": f"{type(err).__name__}: "
                          f"{one_line(err)}"}
                record_dir.mkdir(parents=True, exist_ok=True)
                (record_dir / f"worker-{os.getpid()}.json").write_text(json.dumps(record))
                os._exit(1)  # quietly: the main process reports it, in one line

        return call


def worker_env_error(record_dir: str | Path) -> tuple[str, str] | None:
    """``(call, "Type: message")`` recorded by a worker's :class:`WorkerEnvGuard`, or ``None``."""
    records = sorted(Path(record_dir).glob("worker-*.json")) if Path(record_dir).is_dir() else []
    for path in records:
        try:
            record = json.loads(path.read_text())
            return str(record["call"]), str(record["error"])
        except (OSError, ValueError, KeyError):
            continue
    return None


class WorkerWatch:
    """Watch a multi-process collector's workers from a thread; a worker that ends is noticed within
    ``interval`` seconds.

    The main thread marks where it may be interrupted (:meth:`blocking`: waiting on the
    collector); a death noticed there raises :class:`WorkerDied` in the main thread at once (through
    SIGUSR1, which ends a blocked wait), and anywhere else at the next :meth:`check`.
    """

    class WorkerDied(Exception):
        def __init__(self, worker: int, pid: int | None, exitcode: int | None) -> None:
            super().__init__(worker, pid, exitcode)
            self.worker, self.pid, self.exitcode = worker, pid, exitcode

    def __init__(self, procs, interval: float = 0.5) -> None:
        self.procs, self.interval = list(procs), interval
        self.dead: WorkerWatch.WorkerDied | None = None
        self._blocking = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, daemon=True, name="cc-train worker watch")
        self._main = threading.main_thread().ident
        self._previous = None

    def _watch(self) -> None:
        while not self._stop.wait(self.interval):
            for i, proc in enumerate(self.procs):
                if not proc.is_alive():
                    self.dead = self.WorkerDied(i, proc.pid, proc.exitcode)
                    if self._blocking:
                        signal.pthread_kill(self._main, signal.SIGUSR1)
                    return

    def _handle(self, signum, frame) -> None:
        if self._blocking and self.dead is not None:
            self._blocking = False
            raise self.dead

    def check(self) -> None:
        """Raise :class:`WorkerDied` if a worker was seen dead."""
        if self.dead is not None:
            raise self.dead

    def poll(self) -> None:
        """:meth:`check`, after a look at the workers now (not only at the thread's last look)."""
        for i, proc in enumerate(self.procs):
            if self.dead is None and not proc.is_alive():
                self.dead = self.WorkerDied(i, proc.pid, proc.exitcode)
        self.check()

    def blocking(self):
        """A context for the main thread's waits on the collector: a death seen meanwhile raises at once."""
        watch = self

        class _Blocking:
            def __enter__(self):
                watch.check()
                watch._blocking = True
                watch.check()

            def __exit__(self, *exc):
                watch._blocking = False

        return _Blocking()

    def __enter__(self) -> WorkerWatch:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGUSR1, self._handle)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._blocking = False
        if self._previous is not None:
            signal.signal(signal.SIGUSR1, self._previous)
