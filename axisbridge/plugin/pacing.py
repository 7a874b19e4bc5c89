"""Pacing by absolute deadlines.

A :class:`Pacer` waits until ``t0 + offset / speed`` on the event loop's
monotonic clock, never ``sleep(dt)``: a late frame does not push the next one
later, so the mean rate stays exact. When the pacer falls further behind than
``max_lag`` seconds (a suspended laptop, a stalled disk) it re-anchors ``t0``
instead of bursting the backlog, and counts it in :attr:`Pacer.resyncs`.

:func:`aligned_start` anchors pacers of the same period on one process-wide
grid, so several replays (one per actor, say) wake the event loop together
once per frame instead of once per actor per frame: on a 2-core VM every
wake-up from idle costs about 0.1 ms of CPU.
"""

from __future__ import annotations

import asyncio
import math
import time

__all__ = ["Pacer", "aligned_start"]

_GRID: dict[float, float] = {}


class Pacer:
    """Wait for ``t0 + offset / speed`` (seconds, monotonic).

    Args:
        speed: playback speed; 2.0 plays twice as fast.
        max_lag: seconds behind schedule after which the schedule is re-anchored.
    """

    def __init__(self, speed: float = 1.0, max_lag: float = 0.5) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be positive, got {speed!r}")
        self.speed = float(speed)
        self.max_lag = float(max_lag)
        self.t0: float | None = None
        self.resyncs = 0
        self._shift = 0.0

    @staticmethod
    def now() -> float:
        """The monotonic clock the deadlines use (seconds)."""
        return time.monotonic()

    def start(self, t0: float | None = None) -> None:
        """Anchor the schedule: offset 0 is ``t0`` (default: now)."""
        self.t0 = self.now() if t0 is None else t0
        self._shift = 0.0

    def deadline(self, offset: float) -> float:
        """Monotonic time at which ``offset`` (seconds on the media timeline) is due."""
        if self.t0 is None:
            self.start()
        assert self.t0 is not None
        return self.t0 + (offset - self._shift) / self.speed

    async def wait(self, offset: float) -> float:
        """Sleep until ``offset`` is due; returns how late (seconds, >= 0) it was reached."""
        due = self.deadline(offset)
        delay = due - self.now()
        if delay > 0:
            await asyncio.sleep(delay)
            return max(0.0, self.now() - due)
        late = -delay
        if late > self.max_lag:
            # re-anchor so that ``offset`` is due now; the rest follows at the right rate
            self.t0 = self.now()
            self._shift = offset
            self.resyncs += 1
        return late


def aligned_start(period: float, now: float | None = None) -> float:
    """The first instant at or after ``now`` on the process-wide grid of ``period`` seconds (monotonic).

    The first call for a period anchors its grid at ``now``; later calls
    return the next grid point, at most one period ahead, so pacers started
    with it share their deadlines and their timers fire in one event-loop
    iteration.
    """
    t = Pacer.now() if now is None else now
    if not period > 0:
        return t
    key = round(period, 9)
    anchor = _GRID.setdefault(key, t)
    k = math.ceil((t - anchor) / period - 1e-9)
    return anchor + max(0, k) * period
