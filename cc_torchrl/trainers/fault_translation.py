"""The exceptions of the collector, of its workers and of the environments, translated at the loop's boundary
into the run's one-line faults (:mod:`cc_torchrl.trainers.faults`), each after a checkpoint of the progress.

:class:`CollectorFaults` is that boundary: the loop makes its collector inside :meth:`~CollectorFaults.starting`,
takes each batch inside :meth:`~CollectorFaults.collecting`, evaluates inside
:meth:`~CollectorFaults.evaluating` and runs its steps inside :meth:`~CollectorFaults.running` (where a dead
worker is noticed). The translation reads the exception's type and traceback and the collector's own state (its
worker processes and their exit codes, the records of :class:`~cc_torchrl.trainers.faults.WorkerEnvGuard`, the
Ray actors' ids); it reads an exception's text only where nothing else carries the fact: a Ray actor's pid
(:data:`RAY_PID`) and the frames of a traceback that Ray sends as text (:func:`env_error_in`). Both patterns are
pinned by tests against the messages Ray itself builds.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Callable, Iterator
from pathlib import Path

from cc_torchrl.trainers.faults import (EnvCrashError, OutputError, RayActorDied, WorkerDiedError, WorkerWatch,
                                        env_call, worker_env_error)

__all__ = ["CollectorFaults", "env_error_in", "RAY_PID", "WORKER_EXIT_WAIT_S"]

#: the pid line of the message of Ray's ``ActorDiedError`` (``\tpid: 1234``): Ray keeps the pid nowhere else
RAY_PID = re.compile(r"\bpid: (\d+)")
#: seconds a worker that closed its connection while starting is given to exit, for its exit status
WORKER_EXIT_WAIT_S = 5.0


def env_error_in(text: str) -> tuple[str, str] | None:
    """``(call, "Type: message")`` of an environment's ``step`` or ``reset`` that raised, from the
    traceback a Ray error carries as text (its frames are gone); ``None`` if none of its frames is one.

    Examples:
        >>> env_error_in('Traceback (most recent call last):\\n  File "/home/me/envs.py", line 9, in step\\n'
        ...              '    raise RuntimeError("boom")\\nRuntimeError: boom\\n')
        ('step()', 'RuntimeError: boom')
        >>> env_error_in("ray.exceptions.RayActorError: The actor died unexpectedly") is None
        True
    """
    first = text.split("During handling of the above exception")[0]
    calls = re.findall(r'File "([^"]+)", line \d+, in (step|reset)\n', first)
    if not calls:
        return None
    own = [call for path, call in calls if "site-packages" not in path]  # the user's environment, not a wrapper
    lines = [line for line in first.splitlines() if re.match(r"[A-Za-z_][\w.]*(: |$)", line)]
    return f"{(own or [calls[-1][1]])[-1]}()", (lines[-1] if lines else "an exception")


def _starting_collector(err: BaseException):
    """TorchRL's multi-process collector whose start raised ``err`` because a worker closed its connection
    before it reported ready (``Worker i failed to initialize ...``, raised from the ``EOFError``), and that
    worker's index; ``None`` for any other exception."""
    if not isinstance(err, RuntimeError) or not isinstance(err.__cause__, EOFError):
        return None
    tb, found = err.__traceback__, None
    while tb is not None:  # the collector's own frame: its worker processes and the worker it waited for
        local = tb.tb_frame.f_locals
        if isinstance(getattr(local.get("self"), "procs", None), list) and isinstance(local.get("i"), int):
            found = (local["self"], local["i"])
        tb = tb.tb_next
    return found


class CollectorFaults:
    """The loop's boundary with its collector and environments: each context translates what crosses it.

    Args:
        env: ``env.name``, as the errors name it.
        collector: ``collector.name``.
        num_workers: ``collector.num_workers``.
        record_dir: where the workers' :class:`~cc_torchrl.trainers.faults.WorkerEnvGuard` record what their
            environment raised.
        checkpoint: writes a checkpoint of the progress since the last one, if there is any; returns
            ``(path, written now)``.
        frames: the frames collected so far.
    """

    def __init__(self, env: str, collector: str, num_workers: int, record_dir: Path, *,
                 checkpoint: Callable[[], tuple[str | None, bool]], frames: Callable[[], int], multi: bool) -> None:
        self.env, self.num_workers, self.record_dir = env, num_workers, Path(record_dir)
        self.checkpoint, self.frames = checkpoint, frames
        self.multi = multi  # the environments run in worker processes
        self.ray = collector == "ray"  # Ray actors collect, here or on a cluster
        self.ray_actors: list[str] = []  # the actors' ids, to name the one that dies
        self.watch = WorkerWatch(())

    def attach(self, collector) -> WorkerWatch:
        """The collector the loop made: its workers are watched, its Ray actors' ids kept (the collector forgets
        an actor when it dies)."""
        self.watch = WorkerWatch(getattr(collector, "procs", ()) if self.multi else ())
        if self.ray:
            self.ray_actors = [actor._ray_actor_id.hex() for actor in collector.remote_collectors]
        return self.watch

    # -- the boundaries ------------------------------------------------------------------------

    @contextlib.contextmanager
    def starting(self) -> Iterator[None]:
        """Making the collector (the environments' first reset runs here)."""
        try:
            yield
        except Exception as err:  # noqa: BLE001 - the environment's and the workers' exceptions surface here
            self._ray_failure(err)
            self._failed_start(err)
            call = env_call(err)
            if call is None:
                raise
            path, now = self.checkpoint()
            raise EnvCrashError(self.env, call, err, self.frames(), path, now) from err

    @contextlib.contextmanager
    def collecting(self) -> Iterator[None]:
        """Taking the next batch from the collector."""
        try:
            yield
        except WorkerWatch.WorkerDied:
            raise
        except Exception as err:  # noqa: BLE001 - the environment's own exceptions surface here
            self._ray_failure(err)  # a Ray actor died or raised: one line, after a checkpoint
            call = env_call(err)
            if call is None and not self.multi:
                raise
            recorded = worker_env_error(self.record_dir) if self.multi else None
            if self.multi and recorded is None:
                self.watch.poll()  # a worker that died with it is reported as such
            path, now = self.checkpoint()
            if recorded is not None:  # a worker's environment raised: its call, from its record
                call, err = recorded
            raise EnvCrashError(self.env, call or "a collector worker", err, self.frames(), path, now) from None

    @contextlib.contextmanager
    def evaluating(self) -> Iterator[None]:
        """An evaluation: an environment that raises ends the run."""
        try:
            yield
        except OutputError:
            raise
        except Exception as err:  # noqa: BLE001
            call = env_call(err)
            if call is None:
                raise
            path, now = self.checkpoint()
            raise EnvCrashError(self.env, f"{call} (evaluation)", err, self.frames(), path, now) from err

    @contextlib.contextmanager
    def running(self) -> Iterator[None]:
        """The loop's steps: a collector worker noticed dead (:class:`~cc_torchrl.trainers.faults.WorkerWatch`)."""
        try:
            yield
        except WorkerWatch.WorkerDied as died:
            self._worker_died(died.worker, died.pid, died.exitcode)

    # -- the translations ----------------------------------------------------------------------

    def _worker_died(self, worker: int, pid: int | None, exitcode: int | None) -> None:
        """A worker process ended: what its environment raised (its record), or how it ended."""
        path, now = self.checkpoint()
        recorded = worker_env_error(self.record_dir)
        if recorded is not None:  # the worker's environment raised: name its call
            raise EnvCrashError(self.env, recorded[0], recorded[1], self.frames(), path, now) from None
        raise WorkerDiedError(worker + 1, self.num_workers, pid, exitcode, self.frames(), path, now) from None

    def _failed_start(self, err: Exception) -> None:
        """A worker that ended while the collector started (TorchRL: ``Worker i failed to initialize``): as a dead
        worker, named by the collector's own record of its processes; the others are stopped."""
        found = _starting_collector(err) if self.multi else None
        if found is None:
            return
        collector, index = found
        procs = list(collector.procs)
        if index >= len(procs):
            return
        procs[index].join(WORKER_EXIT_WAIT_S)  # it closed its connection as it exited: its exit status
        for proc in procs:  # the run ends on the dead one
            if proc.is_alive():
                proc.kill()
                proc.join(WORKER_EXIT_WAIT_S)
        self._worker_died(index, procs[index].pid, procs[index].exitcode)

    def _ray_failure(self, err: Exception) -> None:
        """A Ray actor's death as :class:`~cc_torchrl.trainers.faults.RayActorDied`, its exception as an
        :class:`~cc_torchrl.trainers.faults.EnvCrashError`."""
        if not self.ray:
            return
        from ray.exceptions import RayActorError, RayTaskError  # collector=ray: Ray is installed

        if not isinstance(err, (RayActorError, RayTaskError)):
            return
        path, now = self.checkpoint()
        raised = env_error_in(str(err))  # Ray may end the actor when the environment raises in it
        if raised is not None:
            raise EnvCrashError(self.env, f"{raised[0]} in a Ray collector actor", raised[1], self.frames(), path,
                                now) from None
        if isinstance(err, RayActorError):
            worker = self.ray_actors.index(err.actor_id) + 1 if err.actor_id in self.ray_actors else None
            pid = RAY_PID.search(str(err))
            raise RayActorDied(worker, self.num_workers, int(pid[1]) if pid else None, None, self.frames(), path,
                               now) from None
        cause = err.cause if isinstance(getattr(err, "cause", None), BaseException) else err
        raise EnvCrashError(self.env, env_call(cause) or "a Ray collector actor", cause, self.frames(), path,
                            now) from None
