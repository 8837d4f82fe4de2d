"""Signals: SIGTERM and SIGINT stop a run between updates, with a final checkpoint.

A signal is never lost: ``cc-train`` installs the handlers before it imports the pipeline, so a
signal during start-up is kept and the loop stops at its first check; while the collector's
worker processes start, the signals are blocked in the starting thread, not ignored, so one that
arrives then waits for the handler instead of vanishing (:func:`hold_stop_signals`); while Ray
starts, which installs handlers of its own, the run's stay in place (:func:`keep_stop_handlers`).
A second signal ends the process at once (:meth:`StopSignals.force`). A console script's process ends
without the interpreter's own tear-down once its command is over (:func:`end_after`).
"""

from __future__ import annotations

import atexit
import contextlib
import logging
import multiprocessing
import os
import signal
import sys
import threading
from collections.abc import Callable
from typing import NoReturn

__all__ = ["TrainingInterrupted", "StopSignals", "hold_stop_signals", "keep_stop_handlers", "exit_on_signal",
           "end_after"]

log = logging.getLogger("cc_torchrl")


class TrainingInterrupted(Exception):
    """SIGTERM or SIGINT stopped the run after a final checkpoint; ``resume=true`` continues it."""

    def __init__(self, signum: int, frames: int, checkpoint: str | None) -> None:
        super().__init__(signum, frames, checkpoint)
        self.signum, self.frames, self.checkpoint = signum, frames, checkpoint

    def __str__(self) -> str:
        name = signal.Signals(self.signum).name
        return (
            f"stopped by {name} at frame {self.frames}; checkpoint written to {self.checkpoint}; "
            "run again with resume=true (and the same hydra.run.dir) to continue."
        )


class StopSignals:
    """While active, SIGTERM and SIGINT only set ``signum``; the loop stops between updates. On leaving, the
    handlers from before are put back, except where another was installed meanwhile.

    A second signal, of either kind, ends the process at once (:meth:`force`). Entering an active
    instance again is a no-op, and :meth:`current` returns the active one: ``cc-train`` enters one
    before it imports the pipeline, and the loop enters it again. Signal handlers can only be
    installed from the main thread; elsewhere this does nothing.

    Examples:
        >>> with StopSignals() as stop:
        ...     os.kill(os.getpid(), signal.SIGTERM)
        ...     stop.signum == signal.SIGTERM, StopSignals.current() is stop
        (True, True)
        >>> StopSignals.current() is stop
        False
    """

    SIGNALS = (signal.SIGTERM, signal.SIGINT)
    _active: StopSignals | None = None

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict = {}
        self._depth = 0

    @classmethod
    def current(cls) -> StopSignals:
        """The active instance, or a new one."""
        return cls._active if cls._active is not None else cls()

    def _handle(self, signum, frame) -> None:
        if self.signum is not None:
            self.force(signum)
        self.signum = signum

    @staticmethod
    def force(signum: int) -> None:
        """End the process now: kill the processes it started and theirs (the collector's workers, a local
        Ray instance's daemons and their agents), then exit with 128 + ``signum`` (130 for SIGINT, 143 for
        SIGTERM) without waiting for anything. Nothing is left half-written under its own name: checkpoints
        and outputs are written under temporary names and renamed."""
        name = signal.Signals(signum).name
        print(f"cc-train: second signal ({name}): exiting now, without waiting; the newest complete checkpoint "
              "is intact (resume=true continues from it).", file=sys.stderr, flush=True)
        for child in multiprocessing.active_children():  # (all there is to kill where there is no /proc)
            child.kill()
        for pid in _descendants():
            with contextlib.suppress(OSError):  # (one that ended meanwhile)
                os.kill(pid, signal.SIGKILL)
        _flush_outputs()
        os._exit(128 + signum)

    def __enter__(self) -> StopSignals:
        self._depth += 1
        if self._depth == 1 and threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
            StopSignals._active = self
        return self

    def __exit__(self, *exc) -> None:
        self._depth -= 1
        if self._depth:
            return
        for sig, handler in self._previous.items():
            if signal.getsignal(sig) == self._handle:  # not one installed since (exit_on_signal's)
                signal.signal(sig, handler)
        self._previous.clear()
        if StopSignals._active is self:
            StopSignals._active = None


def _descendants() -> list[int]:
    """The processes this one started and theirs, all of them at once (a local Ray instance's agents are its
    raylet's children, and outlive it), read from ``/proc``; none where there is no ``/proc``."""
    children: dict[int, list[int]] = {}
    with contextlib.suppress(OSError):
        for entry in os.listdir("/proc"):
            if entry.isdigit():
                try:
                    with open(f"/proc/{entry}/stat") as stat:  # pid (name) state ppid ...
                        ppid = int(stat.read().rsplit(")", 1)[1].split()[1])
                except (OSError, ValueError, IndexError):  # a process that ended meanwhile
                    continue
                children.setdefault(ppid, []).append(int(entry))
    found, todo = [], [os.getpid()]
    while todo:
        for pid in children.get(todo.pop(), ()):
            found.append(pid)
            todo.append(pid)
    return found


def _flush_outputs() -> None:
    """What the log handlers and the console hold, written out before an ``os._exit`` (which flushes nothing)."""
    for stream in (*logging.getLogger().handlers, sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()


#: whether :func:`exit_on_signal` has run: the command's status is decided
_status_decided = False


def exit_on_signal(status: int) -> None:
    """The command is over, its files written and its exit status decided: from here to the process's end,
    SIGTERM and SIGINT end it at once with that ``status``.

    What follows still takes a moment: the exit handlers (multiprocessing's join of its workers, Ray's
    shutdown), and, in a process that does not end by :func:`end_after`, the interpreter's tear-down of torch
    and TorchRL, a second or two. Without this, a signal in that window (a scheduler's SIGTERM as the run
    finishes) would kill the process with the signal's default action, and its status (143, 130) would say
    the run was cut short when it was not.
    """
    if threading.current_thread() is not threading.main_thread():
        return

    def handler(signum, frame) -> None:
        _flush_outputs()
        os._exit(status)

    for sig in StopSignals.SIGNALS:
        signal.signal(sig, handler)
    global _status_decided
    _status_decided = True


def end_after(main: Callable[[], int | None]) -> NoReturn:
    """A console script's whole process: ``main()`` decides the exit status (its return value, or its
    ``sys.exit``), then the process ends as Python's exit would, less the interpreter's tear-down.

    What Python's exit does before its tear-down is done here, in its order and by its own functions: the
    threads' exit callbacks (concurrent.futures' and joblib's executors) and the join of every thread that is
    not a daemon (``threading._shutdown``), then the exit handlers (``atexit``: multiprocessing's join of its
    workers, ``logging.shutdown``, Ray's shutdown), then the console is flushed. What is skipped is the tear-down
    of every module and object after them, 1.5 s once torch and TorchRL are imported (0.12 s is left;
    ``python -m benchmarks.process_exit``), at the end of every command and of every stop. Nothing the
    pipeline writes is left to a finalizer: checkpoints and outputs are whole when written, the CSV and
    TensorBoard loggers write each value out as it is logged. An exception other than ``SystemExit`` takes
    Python's own way out (its traceback, status 1), as does a Python without these two functions.
    """
    try:
        status = main()
    except SystemExit as done:
        status = done.code
    shutdown, exit_handlers = getattr(threading, "_shutdown", None), getattr(atexit, "_run_exitfuncs", None)
    if shutdown is None or exit_handlers is None:
        sys.exit(status)
    if status is not None and not isinstance(status, int):  # sys.exit("message"): as Python reports it
        print(status, file=sys.stderr)
        status = 1
    shutdown()
    exit_handlers()  # (each handler's error is printed, and the next one runs, as at Python's exit)
    _flush_outputs()
    os._exit(status or 0)


@atexit.register  # at import, before torch's and the collectors' own: so it runs after them, the last exit handler
def _ignore_stop_signals_at_the_end() -> None:
    """After the last exit handler, Python puts the default action back on every signal it handled, and a
    SIGTERM in the interpreter's final tear-down would end a finished command with -15. Once
    :func:`exit_on_signal` has decided the status, the last exit handler ignores SIGTERM and SIGINT instead
    (Python leaves an ignored signal ignored): the process exits a moment later with that status."""
    if _status_decided and threading.current_thread() is threading.main_thread():
        for sig in StopSignals.SIGNALS:
            signal.signal(sig, signal.SIG_IGN)


@contextlib.contextmanager
def hold_stop_signals():
    """Hold SIGINT and SIGTERM back, blocked, while processes start: worker processes (a blocked
    signal stays blocked across fork and exec, so that Ctrl-C, which reaches the whole process
    group, stops the main process between batches instead of killing the workers under it).
    The signals are blocked, not ignored:
    one that arrives meanwhile is kept (delivered when they are unblocked, or at once on another
    thread), so it still stops the run."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, StopSignals.SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


@contextlib.contextmanager
def keep_stop_handlers():
    """Keep the SIGTERM and SIGINT handlers in place while a library starts that installs its own
    (``ray.init`` installs one that exits the process, and its node one that shuts Ray down and exits
    with 1): while active, ``signal.signal`` for either signal installs nothing and returns the handler
    in place; on leaving, the handlers from before are installed again, should one have come by
    another path (a reference to ``signal.signal`` taken earlier, a C library's ``sigaction``).
    Other signals pass through.

    Unlike :func:`hold_stop_signals`, nothing is blocked: the processes the library starts meanwhile
    (Ray's daemons) inherit the signal mask, and with SIGTERM blocked they would not answer their own
    graceful shutdown (Ray then waits a second for each before it kills it). Only the main thread can
    install signal handlers, so the only ``signal.signal`` calls this changes are those the main
    thread makes inside the block: the library's. Elsewhere this does nothing.

    Examples:
        >>> with StopSignals() as stop:
        ...     with keep_stop_handlers():
        ...         previous = signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a library's own handler
        ...         os.kill(os.getpid(), signal.SIGTERM)
        ...     previous == stop._handle, stop.signum == signal.SIGTERM
        (True, True)
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    install = signal.signal
    kept = {sig: signal.getsignal(sig) for sig in StopSignals.SIGNALS}

    def keeping(signum, handler):
        return signal.getsignal(signum) if signum in kept else install(signum, handler)

    signal.signal = keeping
    try:
        yield
    finally:
        signal.signal = install
        for sig, handler in kept.items():  # also over a C library's own sigaction, which getsignal does not see
            if handler is not None:  # (None: a handler Python did not install, which it cannot put back)
                signal.signal(sig, handler)
