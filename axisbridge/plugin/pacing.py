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

On Linux the wait is a ``timerfd`` armed for the deadline on
``CLOCK_MONOTONIC`` (the clock of :func:`time.monotonic` and the event loop)
and watched by the loop (:meth:`Pacer.close` releases it): asyncio's own timers wake
through ``epoll``'s millisecond timeout, rounded up, so a frame left 0 to
1 ms late; the timer wakes the loop within microseconds of the deadline.
Elsewhere it is :func:`asyncio.sleep`.
"""

from __future__ import annotations

import asyncio
import ctypes
import math
import os
import sys
import time

__all__ = ["Pacer", "aligned_start"]


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


_TFD_FLAGS = getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)  # TFD_NONBLOCK | TFD_CLOEXEC are defined as these
_TFD_TIMER_ABSTIME = 1


def _libc_timerfd() -> ctypes.CDLL | None:
    """libc with ``timerfd_create`` / ``timerfd_settime`` (Linux), else None."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.timerfd_create.argtypes = (ctypes.c_int, ctypes.c_int)
        libc.timerfd_settime.argtypes = (ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Itimerspec), ctypes.c_void_p)
    except (OSError, AttributeError):
        return None
    return libc


_LIBC = _libc_timerfd()


class _FdTimer:
    """A timerfd on CLOCK_MONOTONIC watched by one event loop: :meth:`wait_until` re-arms it for each deadline."""

    def __init__(self, libc: ctypes.CDLL, loop: asyncio.AbstractEventLoop) -> None:
        fd = libc.timerfd_create(time.CLOCK_MONOTONIC, _TFD_FLAGS)
        if fd < 0:
            raise OSError(ctypes.get_errno(), "timerfd_create failed")
        self.fd, self.loop = fd, loop
        self._libc = libc
        self._spec = _Itimerspec()
        self._fired: asyncio.Future[None] | None = None
        try:
            loop.add_reader(fd, self._on_readable)
        except BaseException:
            os.close(fd)
            raise

    def _on_readable(self) -> None:
        try:
            os.read(self.fd, 8)  # the expiry count; reading it disarms the readiness
        except BlockingIOError:
            return
        if self._fired is not None and not self._fired.done():
            self._fired.set_result(None)

    async def wait_until(self, deadline: float) -> None:
        """Return at ``deadline`` (seconds, CLOCK_MONOTONIC); one already past returns at the next loop iteration."""
        ns = max(1, round(deadline * 1e9))
        self._spec.it_value.tv_sec, self._spec.it_value.tv_nsec = divmod(ns, 1_000_000_000)
        self._fired = fired = self.loop.create_future()
        if self._libc.timerfd_settime(self.fd, _TFD_TIMER_ABSTIME, ctypes.byref(self._spec), None) < 0:
            raise OSError(ctypes.get_errno(), "timerfd_settime failed")
        await fired

    def close(self) -> None:
        if self.fd >= 0:
            if not self.loop.is_closed():
                self.loop.remove_reader(self.fd)
            os.close(self.fd)
            self.fd = -1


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
        self._timer: _FdTimer | None = None

    @staticmethod
    def now() -> float:
        """The monotonic clock the deadlines use (seconds)."""
        return time.monotonic()

    def start(self, t0: float | None = None) -> None:
        """Anchor the schedule: offset 0 is ``t0`` (default: now)."""
        self.t0 = self.now() if t0 is None else t0
        self._shift = 0.0

    async def _sleep_until(self, due: float) -> None:
        loop = asyncio.get_running_loop()
        timer = self._timer
        if timer is not None and timer.loop is not loop:  # a pacer reused on another loop
            self.close()
            timer = None
        if timer is None and _LIBC is not None:
            try:
                timer = self._timer = _FdTimer(_LIBC, loop)
            except (OSError, NotImplementedError):  # out of descriptors; a loop without add_reader
                timer = None
        if timer is None:
            await asyncio.sleep(max(0.0, due - self.now()))
        else:
            await timer.wait_until(due)

    def close(self) -> None:
        """Release the pacer's timer (a file descriptor on Linux); the pacer still works afterwards."""
        if self._timer is not None:
            self._timer.close()
            self._timer = None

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
            await self._sleep_until(due)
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
