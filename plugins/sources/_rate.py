"""The frame rate of a stream whose wire carries frame numbers but no time (Axis Neuron's broadcast).

:class:`RateMeter` takes (arrival time, frame number) pairs of one avatar and,
once they span :data:`RATE_WINDOW_S`, fits the arrival time against the frame
number by least squares (bursty TCP reads and jitter average out; a frame
number that jumps over lost frames stays on the line). The measured rate is
snapped to the nearest common capture rate (:data:`COMMON_RATES_HZ`) when
within :data:`SNAP_TOLERANCE`, else kept as measured.
"""

from __future__ import annotations

import numpy as np

__all__ = ["RateMeter", "COMMON_RATES_HZ", "RATE_WINDOW_S", "SNAP_TOLERANCE", "snap_rate"]

COMMON_RATES_HZ = (50.0, 60.0, 90.0, 96.0, 100.0, 120.0, 180.0, 200.0, 240.0)
"""Capture rates a measured rate snaps to (Hz)."""

SNAP_TOLERANCE = 0.03
"""Relative distance from a common rate within which a measured rate snaps to it."""

RATE_WINDOW_S = 1.0
"""Seconds of arrivals the rate is measured over."""

_MAX_SAMPLES = 4096


def snap_rate(hz: float) -> tuple[float, bool]:
    """(rate, snapped): the nearest common rate within :data:`SNAP_TOLERANCE` of ``hz`` (True), else ``hz`` (False)."""
    nearest = min(COMMON_RATES_HZ, key=lambda r: abs(r - hz))
    if abs(nearest - hz) <= SNAP_TOLERANCE * nearest:
        return nearest, True
    return hz, False


class RateMeter:
    """Measures frames per second from arrival times (ns) and frame numbers of one stream."""

    def __init__(self, window_s: float = RATE_WINDOW_S) -> None:
        self.window_s = float(window_s)
        self._stamps: list[int] = []
        self._frames: list[int] = []

    def add(self, stamp_ns: int, frame: int) -> float | None:
        """Take one arrival; the measured rate (Hz) once the arrivals span the window, else None.

        A frame number that does not increase restarts the measurement (the
        sender restarted its counter).
        """
        if self._frames and frame <= self._frames[-1]:
            self.reset()
        if len(self._stamps) >= _MAX_SAMPLES:
            del self._stamps[::2], self._frames[::2]  # keep the span, halve the density
        self._stamps.append(stamp_ns)
        self._frames.append(frame)
        if (stamp_ns - self._stamps[0]) * 1e-9 < self.window_s or self._frames[-1] - self._frames[0] < 2:
            return None
        n = np.asarray(self._frames, dtype=np.float64)
        s = np.asarray(self._stamps, dtype=np.float64) * 1e-9
        n -= n.mean()
        s -= s.mean()
        slope = float(n @ s) / float(n @ n)  # seconds per frame number
        return 1.0 / slope if slope > 0 else None

    def reset(self) -> None:
        self._stamps.clear()
        self._frames.clear()
