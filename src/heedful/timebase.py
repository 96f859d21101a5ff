"""Time steps from source timestamps, with repeated or backward timestamps repaired.

The loop never assumes an fps: ``dt`` is the difference of consecutive timestamps in seconds. A
timestamp that does not move forward is replaced by the previous one plus the median of the
recent positive steps (1/30 s before any is known), and the repair is recorded in ``repairs``
(bounded), so no ``dt <= 0`` ever reaches the tracker.
"""

from __future__ import annotations

import statistics
from collections import deque

import numpy as np


class TimeBase:
    def __init__(self, fallback_dt: float = 1.0 / 30, max_repairs: int = 1000) -> None:
        self.fallback_dt = fallback_dt
        self.last_t: float | None = None
        self._steps: deque[float] = deque(maxlen=31)
        self.repairs: list[dict] = []
        self.repair_count = 0
        self._max_repairs = max_repairs

    @property
    def mean_dt(self) -> float:
        # statistics.median: np.median's value, without converting the deque (called every frame)
        return float(statistics.median(self._steps)) if self._steps else self.fallback_dt

    def advance(self, t: float, index: int = -1) -> tuple[float, float | None]:
        """The repaired time of this frame and the step from the previous one (None on the first)."""
        t = float(t)
        if self.last_t is None:
            if not np.isfinite(t):
                self._record(index, t, 0.0, "not finite")
                t = 0.0
            self.last_t = t
            return t, None
        if not np.isfinite(t) or t <= self.last_t:
            fixed = self.last_t + self.mean_dt
            if not fixed > self.last_t:  # the step is below float resolution at this time
                fixed = float(np.nextafter(self.last_t, np.inf))
            reason = "not finite" if not np.isfinite(t) else ("repeated" if t == self.last_t else "backward")
            self._record(index, t, fixed, reason)
            t = fixed
        else:
            self._steps.append(t - self.last_t)
        dt = t - self.last_t
        self.last_t = t
        return t, dt

    def _record(self, index: int, raw_t: float, repaired_t: float, reason: str) -> None:
        self.repair_count += 1
        if len(self.repairs) < self._max_repairs:
            self.repairs.append({"index": index, "raw_t": raw_t, "repaired_t": repaired_t, "reason": reason})


HOLD_FRAME = "frame"  # hold_s: up to a frame period, for the runs expected to land within it


def hold_window(hold_s: float, period_s: float) -> float:
    """How long a frame waits for results (``hold_s``, docs/streaming.md "Holding a frame"): the
    hold, at most one frame period (the source's mean, when known), so that a held frame is out
    before the next one arrives and no result lands before its module is free again. An infinite
    hold (``"frame"``) is the frame period, and no hold while the period is not known yet."""
    if np.isfinite(period_s) and period_s > 0:
        return min(hold_s, period_s)
    return hold_s if np.isfinite(hold_s) else 0.0


def waits_for(hold_s: float, window_s: float, estimate_s: float) -> bool:
    """Whether a frame held ``hold_s`` (:func:`check_hold`'s seconds; ``inf``: a frame) waits for a
    run it just started, whose cost estimate is ``estimate_s``, given its ``window_s``
    (:func:`hold_window`): never without a window; held for a frame, only a run its estimate lands
    within the window; a fixed hold, any run (waited out up to the hold, landed or not). The live
    loop and the simulator both ask this (runtime/live.py, runtime/replay.py)."""
    if window_s <= 0:
        return False
    return bool(np.isfinite(hold_s) or estimate_s <= window_s)


def check_hold(hold_s: float | str) -> float:
    """``hold_s`` as seconds >= 0, ``"frame"`` (or ``inf``) as ``inf``: up to a frame period, for the
    runs expected to land within it; else a ValueError naming it (every driver that holds a frame)."""
    if hold_s == HOLD_FRAME:
        return float("inf")
    if not (isinstance(hold_s, int | float) and not isinstance(hold_s, bool) and hold_s >= 0):
        raise ValueError(
            f"hold_s must be a number of seconds >= 0 (e.g. 0.03) or {HOLD_FRAME!r}, got {hold_s!r}"
        )
    return float(hold_s)
