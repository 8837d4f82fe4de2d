"""The run's progress on the console: a bar on a terminal, plain periodic lines elsewhere.

On a terminal the bar is the only moving line: log records written while it runs (a health warning)
go through tqdm (:func:`tqdm.contrib.logging.logging_redirect_tqdm`), above it, instead of breaking
it; its one throughput figure is tqdm's frames/s. Elsewhere (a log file, a pipe, a batch job) there is
no bar and no terminal control code: a plain log line about every 10% of the run.
"""

from __future__ import annotations

import logging
import sys
import time

from tqdm.auto import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

__all__ = ["Progress"]

log = logging.getLogger("cc_torchrl")


class Progress:
    """A tqdm bar on a terminal; plain periodic lines (about every 10%) elsewhere."""

    def __init__(self, total: int, initial: int) -> None:
        self.total = total
        self.interactive = sys.stderr.isatty()
        self.bar = tqdm(total=total, initial=initial, unit="frame", disable=not self.interactive, dynamic_ncols=True)
        self._redirect = None
        if self.interactive:
            self._redirect = logging_redirect_tqdm(loggers=[logging.getLogger()], tqdm_class=tqdm)
            self._redirect.__enter__()
        self.next_line = initial + max(total // 10, 1)
        self.start, self.start_frames = time.perf_counter(), initial

    def update(self, frames: int, n: int, last_return: float | None) -> None:
        text = "n/a" if last_return is None else f"{last_return:.1f}"
        if self.interactive:  # the evaluation first, so that the bar's refresh shows this batch's
            self.bar.set_postfix_str(f"eval {text}", refresh=False)
            self.bar.update(n)
        elif frames >= self.next_line or frames >= self.total:
            fps = (frames - self.start_frames) / max(time.perf_counter() - self.start, 1e-9)
            log.info("frames %d/%d  fps %.0f  last eval return %s", frames, self.total, fps, text)
            self.next_line += max(self.total // 10, 1)

    def close(self) -> None:
        self.bar.close()
        if self._redirect is not None:
            self._redirect.__exit__(None, None, None)
            self._redirect = None
