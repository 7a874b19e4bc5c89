"""The WebSocket messages of the live view: what the page receives (it sends nothing).

Three kinds, all built on the hub's loop from the hub's own frames and status:

* ``skeleton`` (JSON text): ``{"type": "skeleton", "actor", "bones": [names in calc order],
  "parents": [index of each bone's parent bone, -1 for a root]}``; sent when an
  actor appears or its skeleton changes, and to every page when it connects.
* ``status`` (JSON text): ``{"type": "status", "fps": {actor: Hz}, "dropped":
  {sink: n}, "sources": {name: state}, "sinks", "source_stats", "ingest_dropped",
  "breaks", "view": {the view's own counters}}``: the hub's ``status`` payload
  (CONTRACT.md "ZeroMQ") with the common keys left out and every non-finite
  number as null (JSON has none).
* ``frames`` (binary): the latest frame of every actor, at most ``rate`` times a
  second. Little-endian: ``u32`` the length ``H`` of a JSON header (a multiple
  of 4, padded with spaces), the header ``{"type": "frames", "actors": [{"actor",
  "frame", "t", "epoch", "bones": n}, ...]}``, then for each listed actor in
  order ``6 n`` float32: ``X`` (n x 3, m, N-E-D, row-major), ``|V|`` (n, m/s),
  ``|A|`` (n, g, gravity included: a still bone reads about 1) and ``|W|`` (n, rad/s). Every float32 block starts 4-byte
  aligned, so the page reads it with one ``Float32Array``.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from axisbridge.model.calc import CalcData
from axisbridge.model.skeleton import Skeleton

__all__ = ["bone_parents", "skeleton_message", "status_message", "frames_message", "FLOATS_PER_BONE", "STATUS_KEYS"]

FLOATS_PER_BONE = 6
"""float32 values per bone in a ``frames`` message: X (3), |V|, |A|, |W|."""

STATUS_KEYS = ("fps", "dropped", "sources", "sinks", "source_stats", "ingest_dropped", "breaks")
"""The keys of the hub's status passed on to the page (the payload's common keys are left out)."""

MAX_STATUS_BYTES = 256 * 1024
"""A status text longer than this keeps only ``fps``, ``dropped`` and ``sources`` (a huge upstream status stays small)."""

MAX_STATUS_VALUES = 20_000
"""Values (numbers, strings, lists, maps) read of a status; past it the status keeps only ``fps``, ``dropped`` and ``sources``."""

_SMALL_KEYS = ("fps", "dropped", "sources")

_MAX_DEPTH = 8
"""Nesting kept in a status value; deeper values become null."""


def bone_parents(bones: Sequence[str], skeleton: Skeleton) -> list[int]:
    """Each calc bone's parent among ``bones``: the nearest skeleton ancestor that is a calc bone, -1 if none.

    A bone that is not a joint of ``skeleton`` gets -1 (it is drawn as a point).
    """
    where = {name: k for k, name in enumerate(bones)}
    joint = {name: k for k, name in enumerate(skeleton.joints)}
    out: list[int] = []
    for name in bones:
        j = joint.get(name, -1)
        parent = -1
        if j >= 0:
            p = skeleton.parents[j]
            while p >= 0:
                k = where.get(skeleton.joints[p])
                if k is not None:
                    parent = k
                    break
                p = skeleton.parents[p]
        out.append(parent)
    return out


def skeleton_message(actor: str, bones: Sequence[str], skeleton: Skeleton) -> str:
    """The ``skeleton`` text of ``actor``: its calc bones and their parents."""
    return json.dumps({"type": "skeleton", "actor": actor, "bones": list(bones), "parents": bone_parents(bones, skeleton)})


class _TooBig(Exception):
    """A status value holds more than :data:`MAX_STATUS_VALUES` values."""


def _plain(value: Any, budget: list[int], depth: int = 0) -> Any:
    """``value`` as JSON-safe data: non-finite numbers and anything unknown as None, keys as strings.

    ``budget[0]`` counts down one per value; :class:`_TooBig` past zero (an upstream status
    costs the loop a bounded time, whatever its size).
    """
    budget[0] -= 1
    if budget[0] < 0:
        raise _TooBig
    if depth > _MAX_DEPTH:
        return None
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _plain(v, budget, depth + 1) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v, budget, depth + 1) for v in value]
    return None


def _plain_keys(status: Mapping[str, Any], keys: Sequence[str]) -> dict[str, Any]:
    """``status``'s ``keys`` (those present) as JSON-safe data, within one budget of :data:`MAX_STATUS_VALUES` values."""
    budget = [MAX_STATUS_VALUES]
    return {k: _plain(status[k], budget) for k in keys if k in status}


def status_message(status: Mapping[str, Any], view: Mapping[str, Any]) -> str:
    """The ``status`` text from a decoded hub ``status`` payload and the view's own counters."""
    view_plain = _plain(view, [MAX_STATUS_VALUES])
    try:
        body = {"type": "status", **_plain_keys(status, STATUS_KEYS), "view": view_plain}
        text = json.dumps(body, separators=(",", ":"), allow_nan=False)
        if len(text) <= MAX_STATUS_BYTES:
            return text
    except _TooBig:
        pass
    try:
        small = {"type": "status", **_plain_keys(status, _SMALL_KEYS), "view": view_plain}
    except _TooBig:
        small = {"type": "status", "view": view_plain}
    small["truncated"] = True
    text = json.dumps(small, separators=(",", ":"), allow_nan=False)
    if len(text) > MAX_STATUS_BYTES:
        text = json.dumps({"type": "status", "view": view_plain, "truncated": True}, separators=(",", ":"), allow_nan=False)
    return text


def _magnitudes(vectors: np.ndarray) -> np.ndarray:
    out: np.ndarray = np.sqrt(np.einsum("ij,ij->i", vectors, vectors))
    return out


def frames_message(frames: Sequence[tuple[str, int, float, int, CalcData]]) -> bytes:
    """The binary ``frames`` message of ``(actor, frame, t, epoch, calc)`` (calc: one frame, its row 0)."""
    head: list[dict[str, Any]] = []
    blocks: list[bytes] = []
    for actor, frame, t, epoch, calc in frames:
        n = len(calc.bones)
        speeds = np.stack([_magnitudes(calc.V[0]), _magnitudes(calc.A[0]), _magnitudes(calc.W[0])])
        blocks.append(np.asarray(calc.X[0], dtype="<f4").tobytes() + speeds.astype("<f4").tobytes())
        head.append({"actor": actor, "frame": int(frame), "t": float(t) if math.isfinite(t) else None, "epoch": int(epoch), "bones": n})
    header = json.dumps({"type": "frames", "actors": head}, separators=(",", ":")).encode()
    header += b" " * (-len(header) % 4)
    return struct.pack("<I", len(header)) + header + b"".join(blocks)
