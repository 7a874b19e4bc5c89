"""Stage times of every frame along the hub's path (``axisbridge serve --profile``).

Each frame the hub takes from a source gets one row of wall-clock marks
(``time.time_ns()``, the clock of ``stamp_ns`` and ``pub_ns``, so a
subscriber on the same machine can extend the chain), written as the frame
passes:

========== ===================================================================
``due``     when a paced source's frame was due (``Frame.due_ns``: a replay's
            deadline); 0 for a source that is not paced
``stamp``   the frame's ``stamp_ns``: the source received or produced it
``ingest``  the hub took it from the source (``Hub._source_pass``)
``dequeue`` the pipeline task took its batch from the ingest queue
``fill``    the pipeline filled its BVH values and calc
``encode``  its messages were encoded (bodies without ``pub_ns``)
sink *k*    sink *k*'s publish of it returned (an inline sink such as ZeroMQ
            in the pipeline step; a queued sink in its own task)
========== ===================================================================

:meth:`StageProfile.summary` reports the time between consecutive marks, one
stage each (``wake-up`` = stamp - due, ``to hub`` = ingest - stamp, ``queue``,
``pipeline``, ``encode``, then per sink ``encode -> sent``) and per sink the
hub's whole part, ``stamp -> sent`` (``ingest -> sent`` when ``stamp`` is not a
live stamp, as in a replayed recording), as p50 / p99 / max in microseconds.
Rows live in a ring of :data:`CAPACITY` frames; a mark costs one
``time_ns()`` call and one array store.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["CAPACITY", "StageProfile", "format_summary"]

CAPACITY = 1 << 16
"""Frames whose marks are kept (about 9 minutes of one actor at 120 Hz; 6 columns of int64 plus 1 a sink: 4 MB with 2 sinks)."""

DUE, STAMP, INGEST, DEQUEUE, FILL, ENCODE = range(6)
_FIXED = ("due", "stamp", "ingest", "dequeue", "fill", "encode")
_STAGES = (
    ("wake-up", DUE, STAMP),
    ("to hub", STAMP, INGEST),
    ("queue", INGEST, DEQUEUE),
    ("pipeline", DEQUEUE, FILL),
    ("encode", FILL, ENCODE),
)
_LIVE_NS = 1_000_000_000
"""A stage longer than this (1 s) compares marks of different timelines (a recording's own stamps): not counted."""


class StageProfile:
    """Per-frame marks in a ring of ``capacity`` rows; columns: the fixed marks, then one per sink (``sinks``)."""

    def __init__(self, sinks: Sequence[str], capacity: int = CAPACITY) -> None:
        self.sinks = tuple(sinks)
        self.capacity = int(capacity)
        self.marks = np.zeros((self.capacity, len(_FIXED) + len(self.sinks)), dtype=np.int64)
        self.rows = 0  # rows begun so far; row r lives at r % capacity
        self._reported = 0

    def begin(self, due_ns: int, stamp_ns: int) -> int:
        """A new row for a frame the hub takes now; returns its index for :meth:`mark`."""
        r = self.rows % self.capacity
        self.rows += 1
        row = self.marks[r]
        row[:] = 0
        row[DUE] = due_ns
        row[STAMP] = stamp_ns
        row[INGEST] = time.time_ns()
        return r

    def mark(self, row: int, column: int, ns: int | None = None) -> None:
        """Set ``column`` of ``row`` to ``ns`` (default: now); a negative row (not profiled) is ignored."""
        if row >= 0:
            self.marks[row, column] = time.time_ns() if ns is None else ns

    def mark_many(self, rows: Sequence[int], column: int) -> None:
        """Set ``column`` of every row in ``rows`` to now (one batch's mark)."""
        now = time.time_ns()
        for r in rows:
            if r >= 0:
                self.marks[r, column] = now

    def sink_column(self, k: int) -> int:
        """The column of the ``k``-th sink's mark."""
        return len(_FIXED) + k

    def _window(self, since: int) -> np.ndarray:
        """Rows begun at or after row count ``since`` (at most the ring's capacity), oldest first."""
        n = min(self.rows - since, self.capacity)
        if n <= 0:
            return self.marks[:0]
        rows: np.ndarray = self.marks[np.arange(self.rows - n, self.rows) % self.capacity]
        return rows

    def summary(self, since: int = 0) -> dict[str, Any]:
        """``{"frames": n, "stages_us": {stage: {"n", "p50", "p99", "max"}}}`` over rows begun since ``since``.

        A stage counts only the rows where both its marks are set and it lasts
        0 to 1 s. Keys in path order: the fixed stages, ``<sink>`` (encode ->
        that sink's publish returned), then ``stamp -> <sink>`` (the hub's
        whole part for that sink).
        """
        m = self._window(since)
        stages: dict[str, dict[str, float]] = {}

        def add(name: str, d: np.ndarray) -> None:
            d = d[(d >= 0) & (d < _LIVE_NS)]
            if d.size:
                p50, p99 = np.percentile(d, (50, 99)) / 1e3
                stages[name] = {
                    "n": int(d.size),
                    "p50": round(float(p50), 1),
                    "p99": round(float(p99), 1),
                    "max": round(float(d.max()) / 1e3, 1),
                }

        def span(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            d: np.ndarray = (b - a)[(a > 0) & (b > 0)]
            return d

        for name, a, b in _STAGES:
            add(name, span(m[:, a], m[:, b]))
        for k, sink in enumerate(self.sinks):
            add(sink, span(m[:, ENCODE], m[:, self.sink_column(k)]))
        to_hub = m[:, INGEST] - m[:, STAMP]
        start = np.where((m[:, STAMP] > 0) & (to_hub >= 0) & (to_hub < _LIVE_NS), m[:, STAMP], m[:, INGEST])
        for k, sink in enumerate(self.sinks):
            add(f"stamp -> {sink}", span(start, m[:, self.sink_column(k)]))
        return {"frames": int(m.shape[0]), "stages_us": stages}

    def report(self) -> dict[str, Any]:
        """:meth:`summary` of the rows begun since the last report (the status tick's window)."""
        since, self._reported = self._reported, self.rows
        return self.summary(since)


def format_summary(summary: dict[str, Any]) -> list[str]:
    """The lines of a stage table: ``stage  frames  p50  p99  max`` (microseconds)."""
    stages = summary.get("stages_us", {})
    if not stages:
        return ["no frame went through the hub"]
    width = max(len(s) for s in stages)
    lines = [f"{'stage':<{width}}  {'frames':>7}  {'p50 us':>8}  {'p99 us':>8}  {'max us':>8}"]
    for name, s in stages.items():
        lines.append(f"{name:<{width}}  {s['n']:>7d}  {s['p50']:>8.1f}  {s['p99']:>8.1f}  {s['max']:>8.1f}")
    return lines
