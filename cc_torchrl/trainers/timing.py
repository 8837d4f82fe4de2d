"""Where a run's wall time goes: the seconds of each step of the training loop.

The loop times each of its steps (``collect``, ``store``, ``update``, ``report``,
``evaluate``, ``checkpoint``) with one :class:`PhaseClock`. What it measures reaches the user
three ways:

* every ``logger.every`` frames, each step's share of the wall time since the last report
  (``time/<step>_share``), so that a curve shows where a run slows down;
* each segment of ``summary.json`` holds its steps' seconds (``phase_seconds``), and the summary
  their sum over the segments;
* the run's last log line gives the shares of the whole run.

``collect`` is the time the learner waits for the collector's next batch: with the ``sync``
collector, the stepping of the environments and the acting policy; with the workers of
``multi_sync``, ``async`` and ``ray``, only what is not hidden behind the learner's updates.
What no step covers (the collector's start, the loop itself) is the wall time minus their sum.
"""

from __future__ import annotations

import time

__all__ = ["PHASES", "PhaseClock", "shares_text"]

#: The steps of the loop that the clock times, in the loop's order.
PHASES = ("collect", "store", "update", "report", "evaluate", "checkpoint")


class PhaseClock:
    """Seconds spent in each step of the loop: in all, and in the window since the last report.

    ``with clock("update"): ...`` adds the block's wall time to ``update``. Steps do not nest.

    Examples:
        >>> clock = PhaseClock()
        >>> with clock("update"):
        ...     pass
        >>> list(clock.seconds)
        ['update']
        >>> shares = clock.window_shares()
        >>> 0 <= shares["update"] <= 1
        True
        >>> clock.window_shares()["update"]   # a new window
        0.0
    """

    def __init__(self) -> None:
        #: seconds of each step since the clock started
        self.seconds: dict[str, float] = {}
        self._window_base: dict[str, float] = {}  # ``seconds`` when the window started
        self._window_start = time.perf_counter()
        self._phase: str | None = None
        self._entered = 0.0

    def __call__(self, phase: str) -> PhaseClock:
        if phase not in PHASES:
            raise ValueError(f"phase={phase!r} is not a step of the loop; expected one of {list(PHASES)}.")
        self._phase = phase
        return self

    def __enter__(self) -> None:
        self._entered = time.perf_counter()

    def __exit__(self, *exc) -> None:
        elapsed = time.perf_counter() - self._entered
        self.seconds[self._phase] = self.seconds.get(self._phase, 0.0) + elapsed

    def window_shares(self) -> dict[str, float]:
        """Each timed step's share of the wall time since the last call (or the start); starts a new window."""
        now = time.perf_counter()
        wall = max(now - self._window_start, 1e-9)
        base = self._window_base
        shares = {phase: (seconds - base.get(phase, 0.0)) / wall for phase, seconds in self.seconds.items()}
        self._window_base, self._window_start = dict(self.seconds), now
        return shares


def shares_text(seconds: dict[str, float], wall: float) -> str:
    """``update 81%, collect 15%, ..., other 1%``: each step's share of ``wall``, largest first.

    Examples:
        >>> shares_text({"collect": 1.0, "update": 8.0}, 10.0)
        'update 80%, collect 10%, other 10%'
    """
    if wall <= 0:
        return "n/a"
    parts = sorted(seconds.items(), key=lambda item: -item[1])
    other = max(wall - sum(seconds.values()), 0.0)
    return ", ".join(f"{phase} {value / wall:.0%}" for phase, value in [*parts, ("other", other)])
