"""The one-line live status for a terminal.

``demo 120.0 fps | zmq+tcp 2 subs 0 dropped | osc 0 dropped | replay streaming``

A sensor source shows its calibration instead of ``waiting`` / ``streaming``:
``sensors+udp://0.0.0.0:7010 calibrating (pose 2 of 5)``, then ``... tracking``.

Redrawn in place with ``\\r`` at most ``max_rate`` times a second, and only
when the stream is a TTY: piped or redirected output stays clean.
"""

from __future__ import annotations

import shutil
import sys
import time
from collections.abc import Mapping
from typing import Any, TextIO

from axisbridge.cli.calibration import calibration_state

__all__ = ["render_status", "StatusLine"]


def render_status(status: Mapping[str, Any]) -> str:
    """One line from a :meth:`axisbridge.hub.hub.Hub.status` dict: fps per actor, subscribers and drops per sink, source
    states (a source with a ``calibration`` in its stats: its calibration state, after any state but waiting and streaming)."""
    parts: list[str] = []
    fps = status.get("fps", {})
    parts.append(", ".join(f"{a} {v:.1f} fps" for a, v in fps.items()) if fps else "no actors yet")
    sinks = status.get("sinks", {})
    for name, n in status.get("dropped", {}).items():
        info = sinks.get(name, {})
        bits = [name]
        subs = info.get("subscribers")
        if subs is not None:
            bits.append(f"{subs} sub{'s' if subs != 1 else ''}")
        bits.append(f"{n} dropped")
        if info.get("errors"):
            bits.append(f"{info['errors']} errors")
        parts.append(" ".join(bits))
    source_stats = status.get("source_stats", {})
    for name, state in status.get("sources", {}).items():
        progress = source_stats.get(name, {}).get("calibration")
        if isinstance(progress, Mapping):
            text = calibration_state(progress)
            parts.append(f"{name} {text}" if state in ("waiting", "streaming") else f"{name} {state}, {text}")
        else:
            parts.append(f"{name} {state}")
    return " | ".join(parts)


class StatusLine:
    """Draws :func:`render_status` lines in place on a TTY.

    Args:
        stream: where to draw (stderr by default, so stdout stays for data).
        max_rate: most redraws per second.
        enabled: None = only if ``stream.isatty()``.
    """

    def __init__(self, stream: TextIO | None = None, max_rate: float = 4.0, enabled: bool | None = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled = enabled
        self.min_gap = 1.0 / max_rate if max_rate > 0 else 0.0
        self._last = -1e18
        self._width = 0
        self.drawn = 0

    def update(self, status: Mapping[str, Any]) -> None:
        """Redraw if enabled and the last redraw is at least ``1 / max_rate`` s old."""
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < self.min_gap:
            return
        self._last = now
        cols = shutil.get_terminal_size((100, 20)).columns
        line = render_status(status)[: max(10, cols - 1)]
        pad = " " * max(0, self._width - len(line))
        self.stream.write("\r" + line + pad)
        self.stream.flush()
        self._width = len(line)
        self.drawn += 1

    def message(self, text: str) -> None:
        """Print one line of its own (``text``) on the stream: over the live line when one is drawn, which is
        drawn again at the next :meth:`update`."""
        if self.enabled and self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self._width = 0
            self._last = -1e18
        self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End the line so the shell prompt starts on a fresh one."""
        if self.enabled and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0
