"""The msgpack payloads of the ZeroMQ topics and of MCAP recordings (CONTRACT.md "ZeroMQ").

Every payload is a msgpack map with string keys, always in this order::

    v, actor, seq, frame, t, stamp_ns, <topic fields...>, pub_ns

The hub encodes each message once as a *body*: the complete map except its
final ``pub_ns`` entry, whose slot the map header already counts. A sink
completes it just before sending with :func:`finish`, which appends
``b"\\xa6pub_ns\\xcf" + pub_ns`` (a msgpack uint64, 8 bytes big-endian), so
finishing costs one bytes concatenation. :func:`body_of` strips it again.

Encoding is deterministic: the same inputs give the same bytes, and a
payload decoded with :func:`decode` and re-encoded from the objects built by
:func:`skeleton_from_payload` / :func:`frame_from_payloads` gives the same
body byte for byte. Number arrays (``values``, ``X`` ``V`` ``Q`` ``A`` ``W``)
are msgpack ``bin`` of little-endian float32, row-major; the skeleton's
``offsets`` and ``end_sites`` and calc ``contact`` are msgpack arrays of
float64, as the contract lists them. Ints use msgpack's smallest encoding,
floats are float64.

``bvh/`` and ``calc/`` bodies carry ``epoch`` first after the common keys:
the stream's continuity counter, which changes at every break
(docs/protocol.md "Breaks").

Units and axes: ``values`` exactly a BVH MOTION line (cm, degrees);
``X`` m and ``V`` m/s in N-E-D (origin = hip at the first frame); ``Q``
(s, x, y, z) in global BVH axes; ``A`` g (gravity included) and ``W`` rad/s
in the sensor module axes; ``t`` seconds on the source's timeline;
``stamp_ns`` / ``pub_ns`` ``time.time_ns()``.
"""

from __future__ import annotations

import math
import struct
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from axisbridge.errors import ProtocolError, SkeletonMismatchError
from axisbridge.limits import MAX_CHANNELS_PER_JOINT, MAX_JOINTS
from axisbridge.model.calc import DEFAULT_CALC_FRAME_TIME, CalcData
from axisbridge.model.frame import Frame, FrameExtras
from axisbridge.model.skeleton import Skeleton

__all__ = [
    "VERSION",
    "PUB_NS_KEY",
    "PUB_NS_SUFFIX_SIZE",
    "encode_skeleton",
    "encode_bvh",
    "encode_calc",
    "encode_frames",
    "encode_status",
    "finish",
    "body_of",
    "pub_ns_of",
    "decode",
    "SkeletonInfo",
    "skeleton_from_payload",
    "frame_from_payloads",
    "topic_kind",
    "topic_actor",
]

VERSION = 1
"""Payload version, the ``v`` field."""

PUB_NS_KEY = b"\xa6pub_ns\xcf"
"""msgpack of the key ``"pub_ns"`` followed by the uint64 marker; 8 big-endian bytes follow."""

MAX_EPOCH = 2**32 - 1
"""The largest ``epoch`` a payload may carry (a stream breaks far fewer times)."""

PUB_NS_SUFFIX_SIZE = len(PUB_NS_KEY) + 8
"""Bytes :func:`finish` appends (16)."""

_PUB_NS = struct.Struct(">Q")
_COMMON_KEYS = ("v", "actor", "seq", "frame", "t", "stamp_ns")
_RESERVED = frozenset(_COMMON_KEYS + ("pub_ns",))
_VEC3_KEYS = ("X", "V", "A", "W")


def _map_header(n: int) -> bytes:
    if n <= 15:
        return bytes((0x80 | n,))
    if n <= 0xFFFF:
        return b"\xde" + struct.pack(">H", n)
    return b"\xdf" + struct.pack(">I", n)


def _body(actor: str, seq: int, frame: int, t: float, stamp_ns: int, fields: Sequence[tuple[str, Any]]) -> bytes:
    """Map header (counting the pub_ns entry), the common keys, ``fields``, no pub_ns.

    One ``packb`` call for everything after ``actor``: the keys and values
    packed as one flat msgpack array are, byte for byte, the entries of the
    map, so the array's own header is dropped. The map header plus ``v`` and
    ``actor`` come from a per-(actor, entry count) cache.
    """
    head = _head(actor, len(fields) + 6)
    flat: list[Any] = ["seq", int(seq), "frame", int(frame), "t", float(t), "stamp_ns", int(stamp_ns)]
    for key, value in fields:
        flat.append(key)
        flat.append(value)
    packed = _PACKER.pack(flat)
    skip = 1 if len(flat) <= 15 else (3 if len(flat) <= 0xFFFF else 5)
    body: bytes = head + packed[skip:]
    return body


def _head(actor: str, entries: int) -> bytes:
    """Map header (``entries`` + the pub_ns entry), then ``v`` and ``actor``: cached per (actor, entries)."""
    head = _HEAD_CACHE.get((actor, entries))
    if head is None:
        actor = str(actor)
        head = _map_header(entries + 1) + _PACKER.pack("v") + _PACKER.pack(VERSION) + _PACKER.pack("actor") + _PACKER.pack(actor)
        if len(_HEAD_CACHE) > 4096:
            _HEAD_CACHE.clear()
        _HEAD_CACHE[(actor, entries)] = head
    return head


_HEAD_CACHE: dict[tuple[str, int], bytes] = {}


_PACKER = msgpack.Packer(use_bin_type=True, autoreset=True)


# ---------------------------------------------------------------- encoders
def encode_skeleton(
    actor: str,
    skeleton: Skeleton,
    calc_bones: Sequence[str],
    seq: int,
    frame: int,
    t: float,
    stamp_ns: int,
    frame_time: float = 0.0,
) -> bytes:
    """Body of ``skeleton/<actor>``: hierarchy, offsets (cm), channels, end sites, calc order.

    ``frame_time`` is the source's seconds per frame (0.0 when unknown).
    """
    fields = (
        ("joints", list(skeleton.joints)),
        ("parents", list(skeleton.parents)),
        ("offsets", skeleton.offsets.tolist()),
        ("channels", [list(c) for c in skeleton.channels]),
        ("end_sites", {k: np.asarray(v, dtype=np.float64).tolist() for k, v in skeleton.end_sites.items()}),
        ("frame_time", float(frame_time)),
        ("calc_bones", [str(b) for b in calc_bones]),
        ("rotation_order", skeleton.rotation_order),
    )
    return _body(actor, seq, frame, t, stamp_ns, fields)


def encode_bvh(frame: Frame, seq: int) -> bytes:
    """Body of ``bvh/<actor>``: ``values`` = the BVH MOTION line as float32 (cm, degrees)."""
    if frame.values is None:
        raise ValueError(f"frame {frame.frame} of {frame.actor!r} has no BVH values to encode")
    values = np.asarray(frame.values)
    tails, width = _bvh_tails([values.reshape(-1)])
    return b"".join((_head(frame.actor, _BVH_ENTRIES), _middle(frame, seq), tails[:width]))


def encode_calc(frame: Frame, seq: int) -> bytes:
    """Body of ``calc/<actor>`` from the one-frame ``frame.calc`` (the last frame if it holds more)."""
    calc = frame.calc
    if calc is None:
        raise ValueError(f"frame {frame.frame} of {frame.actor!r} has no calc data to encode")
    tails, width = _calc_tails([calc.frame(-1)], len(calc.bones))
    return b"".join((_head(frame.actor, _CALC_ENTRIES), _middle(frame, seq), tails[:width]))


def encode_frames(frames: Sequence[Frame], seqs: Sequence[tuple[int, int]]) -> list[tuple[bytes, bytes]]:
    """``(encode_bvh(frame, seq_bvh), encode_calc(frame, seq_calc))`` of every frame, byte for byte.

    For a batch (one frame per actor of a tick) the float32 conversion runs
    once per field over the whole batch, into one buffer of every frame's
    array entries; frames that do not fit one array (different channel or
    bone counts, multi-frame calc) are encoded one by one.
    """
    n = len(frames)
    calcs = [f.calc for f in frames]
    values = [f.values for f in frames]
    if (
        n < 2
        or any(c is None or c.X.shape[0] != 1 for c in calcs)
        or any(not isinstance(v, np.ndarray) or v.ndim != 1 for v in values)
        or len({v.shape[0] for v in values}) != 1  # type: ignore[union-attr]
        or len({len(c.bones) for c in calcs}) != 1  # type: ignore[union-attr]
    ):
        return [(encode_bvh(f, sb), encode_calc(f, sc)) for f, (sb, sc) in zip(frames, seqs)]
    bvh_tails, bvh_width = _bvh_tails(values)  # type: ignore[arg-type]
    calc_tails, calc_width = _calc_tails(calcs, len(calcs[0].bones))  # type: ignore[arg-type, union-attr]
    out = []
    join = b"".join
    for k, (frame, (seq_bvh, seq_calc)) in enumerate(zip(frames, seqs)):
        middle = _middle(frame, seq_bvh)
        bvh = join((_head(frame.actor, _BVH_ENTRIES), middle, bvh_tails[k * bvh_width : (k + 1) * bvh_width]))
        if seq_calc != seq_bvh:
            middle = _middle(frame, seq_calc)
        out.append((bvh, join((_head(frame.actor, _CALC_ENTRIES), middle, calc_tails[k * calc_width : (k + 1) * calc_width]))))
    return out


# A bvh or calc body is three pieces: the head (map header, v, actor: cached per actor), the middle (seq, frame, t,
# stamp_ns, epoch: one pack per frame) and the tail (the arrays and their keys: a fixed layout per channel or bone
# count, so a batch's tails are one byte buffer, filled by one float32 conversion per field).

#: the calc body's arrays in payload order, with their widths
_CALC_ARRAYS = (("X", 3), ("V", 3), ("Q", 4), ("A", 3), ("W", 3))
_BVH_ENTRIES = 8  # common keys (6), epoch, values (pub_ns follows)
_CALC_ENTRIES = 8 + len(_CALC_ARRAYS) + 1  # common keys, epoch, bones, the arrays, contact
_CONTACT_WIDTH = 2


def _middle(frame: Frame, seq: int) -> bytes:
    """The entries ``seq``, ``frame``, ``t``, ``stamp_ns`` and ``epoch`` of a bvh or calc body."""
    packed: bytes = _PACKER.pack(
        ["seq", int(seq), "frame", int(frame.frame), "t", float(frame.t), "stamp_ns", int(frame.stamp_ns), "epoch", int(frame.epoch)]
    )
    return packed[1:]  # a flat array of 10 items: its 1-byte header dropped, the entries stay


def _bin_header(size: int) -> bytes:
    """msgpack's ``bin`` header for ``size`` bytes (as the packer writes it)."""
    packed: bytes = _PACKER.pack(bytes(size))
    return packed[: len(packed) - size]


class _Tail:
    """The fixed layout of a body's array entries: a template of keys and headers, and where each array's bytes go.

    ``arrays`` lists (key, row shape, dtype) in payload order; ``prefix`` are the
    bytes before the first one (``bones`` for calc). A float64 list (calc
    ``contact``) is packed as msgpack packs Python floats: an array header,
    then per item ``0xcb`` and 8 big-endian bytes.
    """

    def __init__(self, prefix: bytes, arrays: Sequence[tuple[str, tuple[int, ...], str]]) -> None:
        parts = [prefix]
        size = len(prefix)
        self.slots: list[tuple[int, tuple[int, ...], tuple[int, ...], str]] = []  # offset, row shape, row strides, dtype
        for key, shape, dtype in arrays:
            count = int(np.prod(shape))
            if dtype == ">f8":  # a list of float64
                head = _PACKER.pack(key) + _PACKER.pack([0.0] * count)[: -9 * count]
                strides: tuple[int, ...] = (9,)
                body = b"\xcb" + bytes(8)
                parts += [head, body * count]
                self.slots.append((size + len(head) + 1, shape, strides, dtype))
                size += len(head) + 9 * count
            else:
                nbytes = 4 * count
                head = _PACKER.pack(key) + _bin_header(nbytes)
                strides = tuple(int(4 * np.prod(shape[d + 1 :])) for d in range(len(shape)))
                parts += [head, bytes(nbytes)]
                self.slots.append((size + len(head), shape, strides, dtype))
                size += len(head) + nbytes
        self.template = np.frombuffer(b"".join(parts), dtype=np.uint8)
        self.width = size

    def fill(self, fields: Sequence[Sequence[np.ndarray]]) -> memoryview:
        """Every frame's tail, concatenated (frame k at ``k * width``), in a buffer the next fill of this thread reuses.

        ``fields[i]`` holds array i of each frame: of its row shape (stacked)
        or with one leading frame axis (concatenated); converted as ``astype`` would.
        """
        n = len(fields[0])
        cache: dict[tuple[_Tail, int], tuple[memoryview, list[np.ndarray]]] = _LOCAL.__dict__.setdefault("tails", {})
        work = cache.get((self, n))
        if work is None:
            buf = np.empty((n, self.width), dtype=np.uint8)
            buf[:] = self.template  # the keys and headers, never overwritten: the fills write the arrays' bytes only
            views = [
                np.ndarray((n, *shape), dtype=dtype, buffer=buf, offset=offset, strides=(self.width, *strides))
                for offset, shape, strides, dtype in self.slots
            ]
            if len(cache) > 64:
                cache.clear()
            work = cache[(self, n)] = (buf.reshape(-1).data, views)
        out, views = work
        for view, rows in zip(views, fields):
            if n == 1:
                view[...] = rows[0]
            elif rows[0].ndim == view.ndim - 1:  # rows without a frame axis: one flat concatenation
                view[...] = np.concatenate(rows).reshape(view.shape)
            else:
                np.concatenate(rows, axis=0, out=view, casting="same_kind")
        return out


_LOCAL = threading.local()  # per thread: the tail buffers (a sink thread may encode while the hub's loop does)
_TAILS: dict[tuple[str, int], _Tail] = {}


def _tail(kind: str, size: int) -> _Tail:
    """The tail layout of ``bvh`` bodies of ``size`` channels or ``calc`` bodies of ``size`` bones (cached)."""
    tail = _TAILS.get((kind, size))
    if tail is None:
        if kind == "bvh":
            tail = _Tail(b"", [("values", (size,), "<f4")])
        else:
            arrays = [(key, (size, width), "<f4") for key, width in _CALC_ARRAYS]
            tail = _Tail(_PACKER.pack("bones") + _PACKER.pack(size), [*arrays, ("contact", (_CONTACT_WIDTH,), ">f8")])
        if len(_TAILS) > 256:
            _TAILS.clear()
        _TAILS[(kind, size)] = tail
    return tail


def _bvh_tails(values: Sequence[np.ndarray]) -> tuple[memoryview, int]:
    """The ``values`` entries of frames of equal channel counts, concatenated, and the bytes of one."""
    tail = _tail("bvh", values[0].shape[0])
    return tail.fill([values]), tail.width


def _calc_tails(calcs: Sequence[CalcData], bones: int) -> tuple[memoryview, int]:
    """The ``bones`` ... ``contact`` entries of one-frame calcs of ``bones`` bones, concatenated, and the bytes of one."""
    tail = _tail("calc", bones)
    fields = [[getattr(c, key) for c in calcs] for key, _width in _CALC_ARRAYS]
    return tail.fill([*fields, [c.contact for c in calcs]]), tail.width


def encode_status(
    seq: int,
    stamp_ns: int,
    fps: Mapping[str, float],
    dropped: Mapping[str, int],
    sources: Mapping[str, str],
    extra: Mapping[str, Any] | None = None,
) -> bytes:
    """Body of ``status``: ``fps`` {actor: Hz}, ``dropped`` {sink: count}, ``sources`` {name: state}.

    ``actor`` is ``""``, ``frame`` equals ``seq`` and ``t`` is ``stamp_ns`` in
    seconds (the hub's wall clock). ``extra`` keys follow in sorted order; they
    must not reuse the common keys.
    """
    fields: list[tuple[str, Any]] = [
        ("fps", {str(k): float(v) for k, v in fps.items()}),
        ("dropped", {str(k): int(v) for k, v in dropped.items()}),
        ("sources", {str(k): str(v) for k, v in sources.items()}),
    ]
    if extra:
        clash = sorted(_RESERVED.intersection(extra).union({"fps", "dropped", "sources"}.intersection(extra)))
        if clash:
            raise ValueError(f"status extra keys {clash} clash with the payload's own keys")
        fields += [(str(k), extra[k]) for k in sorted(extra)]
    return _body("", seq, seq, stamp_ns * 1e-9, stamp_ns, fields)


# ------------------------------------------------------------- pub_ns slot
def finish(body: bytes, pub_ns: int) -> bytes:
    """The complete payload: ``body`` plus its last entry ``pub_ns`` (msgpack uint64)."""
    return body + PUB_NS_KEY + _PUB_NS.pack(pub_ns)


def body_of(payload: bytes) -> bytes:
    """Inverse of :func:`finish`: the payload without its ``pub_ns`` entry."""
    if len(payload) < PUB_NS_SUFFIX_SIZE or payload[-PUB_NS_SUFFIX_SIZE:-8] != PUB_NS_KEY:
        raise ProtocolError("payload does not end with a uint64 pub_ns entry", offset=max(0, len(payload) - PUB_NS_SUFFIX_SIZE))
    return payload[:-PUB_NS_SUFFIX_SIZE]


def pub_ns_of(payload: bytes) -> int:
    """The ``pub_ns`` of a finished payload without decoding the rest."""
    body_of(payload)
    return int(_PUB_NS.unpack_from(payload, len(payload) - 8)[0])


# ----------------------------------------------------------------- decoding
# Every field of a payload from the wire may hold any msgpack type: the readers below check the type (and range)
# of each field they use and raise ProtocolError naming the field, so that no decoded payload can make a caller
# fail with TypeError / ValueError / OverflowError / AttributeError later.


def _where(d: Mapping[str, Any], key: str) -> str:
    actor = d.get("actor")
    return f"field {key!r}" + (f" of actor {actor!r}" if isinstance(actor, str) and actor else "")


def _integer(d: Mapping[str, Any], key: str, low: int | None = None, high: int | None = None) -> int:
    """``d[key]`` as an int (not a bool) within ``low..high``; ProtocolError otherwise (KeyError when absent)."""
    value = d[key]
    if type(value) is not int:
        raise ProtocolError(f"{_where(d, key)}: expected an int, got {type(value).__name__}")
    if (low is not None and value < low) or (high is not None and value > high):
        raise ProtocolError(f"{_where(d, key)}: {value} is outside {low}..{high}")
    return value


def _number(d: Mapping[str, Any], key: str, low: float | None = None) -> float:
    """``d[key]`` (int or float, not a bool) as a finite float, at least ``low``; ProtocolError otherwise."""
    value = d[key]
    if type(value) not in (int, float):
        raise ProtocolError(f"{_where(d, key)}: expected a number, got {type(value).__name__}")
    number = float(value)  # msgpack ints fit a double's range
    if not math.isfinite(number) or (low is not None and number < low):
        raise ProtocolError(f"{_where(d, key)}: {value!r} is not a finite number" + ("" if low is None else f" >= {low}"))
    return number


def _strings(d: Mapping[str, Any], key: str, limit: int) -> tuple[str, ...]:
    """``d[key]``, a list of at most ``limit`` strings, as a tuple."""
    value = d[key]
    if not isinstance(value, list) or len(value) > limit or not all(type(v) is str for v in value):
        what = f"a list of {len(value)} items" if isinstance(value, list) else type(value).__name__
        raise ProtocolError(f"{_where(d, key)}: expected a list of at most {limit} strings, got {what}")
    return tuple(value)


def _floats(value: Any, width: int, where: str) -> np.ndarray:
    """A msgpack list of ``width`` numbers (a vector) as float64; ProtocolError unless all are finite."""
    if not isinstance(value, list) or len(value) != width or not all(type(v) in (int, float) for v in value):
        raise ProtocolError(f"{where}: expected a list of {width} numbers")
    if not all(math.isfinite(v) for v in value):
        raise ProtocolError(f"{where}: holds a non-finite number")
    return np.array(value, dtype=np.float64)


_COMMON_INTS = (("seq", 0, None), ("frame", None, None), ("stamp_ns", 0, None), ("pub_ns", 0, None))


def _array(d: dict[str, Any], key: str, width: int, rows: int | None) -> None:
    raw = d.get(key)
    if raw is None:
        return
    if not isinstance(raw, (bytes, bytearray)):
        raise ProtocolError(f"field {key!r}: expected bin float32 data, got {type(raw).__name__}")
    if len(raw) % 4 or (width and len(raw) % (4 * width)):
        raise ProtocolError(f"field {key!r}: {len(raw)} bytes is not a whole number of float32 rows of {width or 1}")
    arr = np.frombuffer(raw, dtype="<f4")
    if width:
        arr = arr.reshape(-1, width)
        if rows is not None and arr.shape[0] != rows:
            raise ProtocolError(f"field {key!r}: {arr.shape[0]} rows, but bones = {rows}")
    d[key] = arr


def decode(payload: bytes) -> dict[str, Any]:
    """Decode a finished payload to a dict (decode a body as ``decode(finish(body, 0))``).

    ``bin`` arrays become read-only float32 numpy arrays: ``values`` (C,),
    ``X`` ``V`` ``A`` ``W`` (n, 3), ``Q`` (n, 4); ``offsets`` becomes a
    float64 (J, 3) array. Other fields keep their msgpack types. The common
    fields, when present, have their contract types (``actor`` str, ``seq``
    ``frame`` ``stamp_ns`` ``pub_ns`` int, ``t`` a finite number) and a
    calc ``bones`` is an int of at most :data:`~axisbridge.limits.MAX_JOINTS`.
    Raises :class:`~axisbridge.errors.ProtocolError` for anything that is
    not an axisbridge payload.
    """
    try:
        d = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as err:  # msgpack raises several unrelated types (ExtraData, ValueError, TypeError...)
        raise ProtocolError(f"payload is not valid msgpack ({type(err).__name__}: {err})") from None
    if not isinstance(d, dict):
        raise ProtocolError(f"payload is a msgpack {type(d).__name__}, expected a map")
    if d.get("v") != VERSION:
        raise ProtocolError(f"payload version {d.get('v')!r} is not {VERSION}")
    if "actor" in d and type(d["actor"]) is not str:
        raise ProtocolError(f"field 'actor': expected a string, got {type(d['actor']).__name__}")
    for key, low, high in _COMMON_INTS:
        if key in d:
            _integer(d, key, low, high)
    if "t" in d:
        _number(d, "t")
    rows = _integer(d, "bones", 0, MAX_JOINTS) if "bones" in d else None
    _array(d, "values", 0, None)
    for key in _VEC3_KEYS:
        _array(d, key, 3, rows)
    _array(d, "Q", 4, rows)
    if "offsets" in d:
        off = d["offsets"]
        if isinstance(off, (bytes, bytearray)):
            if len(off) % 12:
                raise ProtocolError(f"field 'offsets': {len(off)} bytes is not a whole number of float32 [x, y, z] rows")
            d["offsets"] = np.frombuffer(off, dtype="<f4").reshape(-1, 3).astype(np.float64)
        elif not isinstance(off, list) or len(off) > MAX_JOINTS:
            raise ProtocolError(f"field 'offsets': expected a list of at most {MAX_JOINTS} [x, y, z], got {type(off).__name__}")
        else:
            d["offsets"] = np.array([_floats(row, 3, f"field 'offsets' row {k}") for k, row in enumerate(off)], dtype=np.float64).reshape(
                -1, 3
            )
    return d


def topic_kind(topic: str) -> str:
    """``"bvh"`` for ``"bvh/actor"``, ``"status"`` for ``"status"``."""
    return topic.split("/", 1)[0]


def topic_actor(topic: str) -> str:
    """``"actor"`` for ``"bvh/actor"``; ``""`` for ``"status"``."""
    return topic.split("/", 1)[1] if "/" in topic else ""


# ---------------------------------------------------------- back to objects
@dataclass(frozen=True, eq=False)
class SkeletonInfo:
    """What a ``skeleton/<actor>`` message carries besides its header."""

    skeleton: Skeleton
    calc_bones: tuple[str, ...]
    frame_time: float

    def same_as(self, other: SkeletonInfo | None) -> bool:
        return (
            other is not None
            and self.skeleton == other.skeleton
            and self.calc_bones == other.calc_bones
            and self.frame_time == other.frame_time
        )


def skeleton_from_payload(d: Mapping[str, Any]) -> SkeletonInfo:
    """Rebuild the skeleton of a decoded ``skeleton/`` payload (named after its actor).

    Raises :class:`~axisbridge.errors.ProtocolError` naming the field for any
    field that is missing, of another type than the contract's, or larger
    than :data:`~axisbridge.limits.MAX_JOINTS` joints.
    """
    try:
        joints = _strings(d, "joints", MAX_JOINTS)
        if not joints:
            raise ProtocolError(f"{_where(d, 'joints')}: the skeleton has no joints")
        parents = d["parents"]
        if not isinstance(parents, list) or len(parents) != len(joints) or not all(type(p) is int for p in parents):
            raise ProtocolError(f"{_where(d, 'parents')}: expected a list of {len(joints)} ints")
        offsets = d["offsets"]
        if not isinstance(offsets, np.ndarray) or not np.isfinite(offsets).all():
            raise ProtocolError(f"{_where(d, 'offsets')}: expected finite [[x, y, z]] (cm)")
        channels = d["channels"]
        if (
            not isinstance(channels, list)
            or len(channels) != len(joints)
            or not all(isinstance(c, list) and len(c) <= MAX_CHANNELS_PER_JOINT and all(type(n) is str for n in c) for c in channels)
        ):
            raise ProtocolError(f"{_where(d, 'channels')}: expected {len(joints)} lists of at most {MAX_CHANNELS_PER_JOINT} channel names")
        ends = d.get("end_sites") or {}
        if not isinstance(ends, dict) or len(ends) > len(joints):
            raise ProtocolError(f"{_where(d, 'end_sites')}: expected a map of at most {len(joints)} joint -> [x, y, z]")
        end_sites = {}
        for k, v in ends.items():
            if type(k) is not str:
                raise ProtocolError(f"{_where(d, 'end_sites')}: a joint name is a {type(k).__name__}, not a string")
            end_sites[k] = _floats(v, 3, f"{_where(d, 'end_sites')} {k!r}")
        calc_bones = _strings(d, "calc_bones", MAX_JOINTS) if d.get("calc_bones") is not None else ()
        frame_time = _number(d, "frame_time", 0.0) if d.get("frame_time") is not None else 0.0
        actor = d.get("actor", "")
        skeleton = Skeleton(
            joints, tuple(parents), offsets, tuple(tuple(c) for c in channels), end_sites, actor if type(actor) is str else ""
        )
        return SkeletonInfo(skeleton, calc_bones, frame_time)
    except KeyError as err:
        raise ProtocolError(f"skeleton payload has no field {err.args[0]!r}") from None
    except SkeletonMismatchError as err:
        raise ProtocolError(f"skeleton payload of {d.get('actor')!r}: {err}") from None


def _finite64(arr: np.ndarray, d: Mapping[str, Any], key: str) -> np.ndarray:
    """A decoded float32 array as float64; ProtocolError if it holds a NaN or an infinity (checked first: a signalling
    NaN from the wire would make the cast warn)."""
    if not np.isfinite(arr).all():
        raise ProtocolError(f"{_where(d, key)}: holds a value that is not a finite number")
    return arr.astype(np.float64)


def _calc_from_payload(d: Mapping[str, Any], info: SkeletonInfo) -> CalcData:
    """The one-frame calc of a decoded ``calc/`` payload.

    ``bones`` is checked before any name is made: it must be the length of the
    skeleton's ``calc_bones`` (those names) or at most its joint count (names
    ``bone01`` ...).
    """
    n = _integer(d, "bones", 0)
    if len(info.calc_bones) == n:
        bones = info.calc_bones
    elif n <= info.skeleton.n_joints:
        bones = tuple(f"bone{i + 1:02d}" for i in range(n))
    else:
        raise ProtocolError(
            f"{_where(d, 'bones')}: {n} bones, but the skeleton has {len(info.calc_bones)} calc bones and {info.skeleton.n_joints} joints"
        )
    raw = []
    for key, width in _CALC_ARRAYS:
        arr = d[key]
        if not isinstance(arr, np.ndarray) or arr.shape != (n, width):
            raise ProtocolError(f"{_where(d, key)}: expected {n} x {width} float32 values (decode the payload first)")
        raw.append(arr)
    if not np.isfinite(np.concatenate(raw, axis=1)).all():  # one check for all five
        for (key, _width), arr in zip(_CALC_ARRAYS, raw):
            _finite64(arr, d, key)  # names the first field that is not finite
    x, v, q, a, w = (arr.astype(np.float64)[None] for arr in raw)
    contact = d.get("contact")
    contact_values = np.zeros(2) if contact is None or contact == [] else _floats(contact, 2, "field 'contact'")
    ft = info.frame_time if info.frame_time > 0 else DEFAULT_CALC_FRAME_TIME
    actor = d.get("actor", "")
    return CalcData(bones, x, v, q, a, w, contact_values.reshape(1, 2), ft, name=actor if type(actor) is str else "")


def frame_from_payloads(
    info: SkeletonInfo,
    bvh: Mapping[str, Any] | None = None,
    calc: Mapping[str, Any] | None = None,
    stamp_ns: int | None = None,
    raw: FrameExtras | None = None,
) -> Frame:
    """A :class:`Frame` from decoded ``bvh/`` and/or ``calc/`` payloads of one source frame.

    The frame carries the payloads' ``actor``, ``frame``, ``t`` and (unless
    ``stamp_ns`` is given) ``stamp_ns``, so encoding it again gives the same
    bodies. Raises :class:`~axisbridge.errors.ProtocolError` naming the field
    for a missing field, one of another type than the contract's, or a NaN or
    infinite value.
    """

    head = bvh if bvh is not None else calc
    if head is None:
        raise ValueError("frame_from_payloads needs a bvh or a calc payload")
    try:
        values = None
        if bvh is not None:
            raw_values = bvh["values"]
            if not isinstance(raw_values, np.ndarray) or raw_values.ndim != 1:
                raise ProtocolError(f"{_where(bvh, 'values')}: expected float32 values (decode the payload first)")
            values = _finite64(raw_values, bvh, "values")
            if values.shape[0] != info.skeleton.n_channels:
                raise ProtocolError(
                    f"bvh/{bvh.get('actor')} frame {bvh.get('frame')}: {values.shape[0]} values, skeleton has {info.skeleton.n_channels} channels"
                )
        calc_data = _calc_from_payload(calc, info) if calc is not None else None
        actor = head["actor"]
        if type(actor) is not str:
            raise ProtocolError(f"field 'actor': expected a string, got {type(actor).__name__}")
        return Frame(
            actor,
            info.skeleton,
            _integer(head, "frame"),
            _number(head, "t"),
            _integer(head, "stamp_ns", 0) if stamp_ns is None else stamp_ns,
            values,
            calc_data,
            raw,
            info.frame_time,
            _integer(head, "epoch", 0, MAX_EPOCH) if "epoch" in head else 0,
        )
    except KeyError as err:
        raise ProtocolError(f"payload has no field {err.args[0]!r}") from None
    except SkeletonMismatchError as err:
        raise ProtocolError(f"calc payload does not fit: {err}") from None
