"""Signals: SIGTERM and SIGINT stop a run between updates, with a final checkpoint."""

from __future__ import annotations

import contextlib
import signal
import threading

__all__ = ["TrainingInterrupted", "StopSignals", "workers_ignore_stop_signals"]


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
    """While active, SIGTERM and SIGINT only set ``signum``; the loop stops between updates.

    A second SIGINT raises ``KeyboardInterrupt`` at once (Ctrl-C twice: stop without waiting).
    Signal handlers can only be installed from the main thread; elsewhere this does nothing.
    """

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict = {}

    def _handle(self, signum, frame) -> None:
        if signum == signal.SIGINT and self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


@contextlib.contextmanager
def workers_ignore_stop_signals():
    """Start worker processes with SIGINT and SIGTERM ignored (an ignored signal stays ignored
    across fork and exec), so that Ctrl-C, which reaches the whole process group, stops the
    main process between batches instead of killing the workers under it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, signal.SIG_IGN) for sig in StopSignals.SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
