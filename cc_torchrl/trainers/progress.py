"""The run's progress on the console: a bar on a terminal, plain periodic lines elsewhere."""

from __future__ import annotations

import logging
import sys
import time

from tqdm.auto import tqdm

__all__ = ["Progress"]

log = logging.getLogger("cc_torchrl")


class Progress:
    """A tqdm bar on a terminal; plain periodic lines (about every 10%) elsewhere."""

    def __init__(self, total: int, initial: int) -> None:
        self.total = total
        self.interactive = sys.stderr.isatty()
        self.bar = tqdm(total=total, initial=initial, unit="frame", disable=not self.interactive, dynamic_ncols=True)
        self.next_line = initial + max(total // 10, 1)
        self.start, self.start_frames = time.perf_counter(), initial

    def update(self, frames: int, n: int, last_return: float | None) -> None:
        fps = (frames - self.start_frames) / max(time.perf_counter() - self.start, 1e-9)
        text = "n/a" if last_return is None else f"{last_return:.1f}"
        if self.interactive:
            self.bar.update(n)
            self.bar.set_postfix_str(f"fps {fps:.0f}  eval {text}", refresh=False)
        elif frames >= self.next_line or frames >= self.total:
            log.info("frames %d/%d  fps %.0f  last eval return %s", frames, self.total, fps, text)
            self.next_line += max(self.total // 10, 1)

    def close(self) -> None:
        self.bar.close()
