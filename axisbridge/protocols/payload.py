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

import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import msgpack
import numpy as np

from axisbridge.errors import ProtocolError, SkeletonMismatchError
from axisbridge.skeleton import Skeleton
from axisbridge.take import DEFAULT_CALC_FRAME_TIME, CalcData

if TYPE_CHECKING:
    from axisbridge.hub.frame import Frame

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


_F32 = np.dtype("<f4")


def _f32(array: np.ndarray | Sequence[float]) -> bytes:
    """Little-endian float32, row-major."""
    if isinstance(array, np.ndarray):
        return array.astype(_F32).tobytes()  # tobytes() is row-major whatever the layout
    return np.asarray(array, dtype=_F32).tobytes()


def _body(actor: str, seq: int, frame: int, t: float, stamp_ns: int, fields: Sequence[tuple[str, Any]]) -> bytes:
    """Map header (counting the pub_ns entry), the common keys, ``fields``, no pub_ns.

    One ``packb`` call for everything after ``actor``: the keys and values
    packed as one flat msgpack array are, byte for byte, the entries of the
    map, so the array's own header is dropped. The map header plus ``v`` and
    ``actor`` come from a per-(actor, entry count) cache.
    """
    n = len(fields) + 6
    head = _HEAD_CACHE.get((actor, n))
    if head is None:
        actor = str(actor)
        head = _map_header(n + 1) + _PACKER.pack("v") + _PACKER.pack(VERSION) + _PACKER.pack("actor") + _PACKER.pack(actor)
        if len(_HEAD_CACHE) > 4096:
            _HEAD_CACHE.clear()
        _HEAD_CACHE[(actor, n)] = head
    flat: list[Any] = ["seq", int(seq), "frame", int(frame), "t", float(t), "stamp_ns", int(stamp_ns)]
    for key, value in fields:
        flat.append(key)
        flat.append(value)
    packed = _PACKER.pack(flat)
    skip = 1 if len(flat) <= 15 else (3 if len(flat) <= 0xFFFF else 5)
    return head + packed[skip:]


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
    return _body(frame.actor, seq, frame.frame, frame.t, frame.stamp_ns, (("epoch", int(frame.epoch)), ("values", _f32(frame.values))))


def encode_calc(frame: Frame, seq: int) -> bytes:
    """Body of ``calc/<actor>`` from the one-frame ``frame.calc`` (the last frame if it holds more)."""
    calc = frame.calc
    if calc is None:
        raise ValueError(f"frame {frame.frame} of {frame.actor!r} has no calc data to encode")
    i = calc.X.shape[0] - 1
    arrays = [getattr(calc, key)[i].astype(_F32).tobytes() for key, _width in _CALC_ARRAYS]
    return _body(frame.actor, seq, frame.frame, frame.t, frame.stamp_ns, _calc_fields(frame.epoch, len(calc.bones), arrays, calc.contact[i].tolist()))


#: the calc body's arrays in payload order, with their widths
_CALC_ARRAYS = (("X", 3), ("V", 3), ("Q", 4), ("A", 3), ("W", 3))


def _calc_fields(epoch: int, bones: int, arrays: Sequence[bytes], contact: list[float]) -> list[tuple[str, Any]]:
    """The calc body's entries after the common keys: ``epoch``, ``bones``, the float32 arrays of :data:`_CALC_ARRAYS`, ``contact``."""
    return [("epoch", int(epoch)), ("bones", bones), *zip((key for key, _width in _CALC_ARRAYS), arrays), ("contact", contact)]


def encode_frames(frames: Sequence[Frame], seqs: Sequence[tuple[int, int]]) -> list[tuple[bytes, bytes]]:
    """``(encode_bvh(frame, seq_bvh), encode_calc(frame, seq_calc))`` of every frame, byte for byte.

    For a batch (one frame per actor of a tick) the float32 conversion runs
    once per field over the whole batch instead of once per frame and field;
    frames that do not fit one array (different channel or bone counts,
    multi-frame calc) are encoded one by one.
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
    width = 4 * values[0].shape[0]  # type: ignore[union-attr]
    flat = np.concatenate(values).astype(_F32).tobytes()  # type: ignore[arg-type]
    bones = len(calcs[0].bones)  # type: ignore[union-attr]
    blobs = [(np.concatenate([getattr(c, key) for c in calcs]).astype(_F32).tobytes(), 4 * w * bones) for key, w in _CALC_ARRAYS]
    contact = np.concatenate([c.contact for c in calcs]).tolist()  # type: ignore[union-attr]
    out = []
    for k, (frame, (seq_bvh, seq_calc)) in enumerate(zip(frames, seqs)):
        bvh = _body(frame.actor, seq_bvh, frame.frame, frame.t, frame.stamp_ns, (("epoch", int(frame.epoch)), ("values", flat[k * width:(k + 1) * width])))
        fields = _calc_fields(frame.epoch, bones, [blob[k * size:(k + 1) * size] for blob, size in blobs], contact[k])
        out.append((bvh, _body(frame.actor, seq_calc, frame.frame, frame.t, frame.stamp_ns, fields)))
    return out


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
    float64 (J, 3) array. Other fields keep their msgpack types. Raises
    :class:`~axisbridge.errors.ProtocolError` for anything that is not an
    axisbridge payload.
    """
    try:
        d = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as err:  # msgpack raises several unrelated types (ExtraData, ValueError, TypeError...)
        raise ProtocolError(f"payload is not valid msgpack ({type(err).__name__}: {err})") from None
    if not isinstance(d, dict):
        raise ProtocolError(f"payload is a msgpack {type(d).__name__}, expected a map")
    if d.get("v") != VERSION:
        raise ProtocolError(f"payload version {d.get('v')!r} is not {VERSION}")
    rows = d.get("bones") if isinstance(d.get("bones"), int) else None
    _array(d, "values", 0, None)
    for key in _VEC3_KEYS:
        _array(d, key, 3, rows)
    _array(d, "Q", 4, rows)
    if "offsets" in d:
        off = d["offsets"]
        try:
            d["offsets"] = np.frombuffer(off, dtype="<f4").reshape(-1, 3).astype(np.float64) if isinstance(off, (bytes, bytearray)) else np.asarray(off, dtype=np.float64).reshape(-1, 3)
        except (TypeError, ValueError) as err:
            raise ProtocolError(f"field 'offsets': expected [[x, y, z]], {err}") from None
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
        return other is not None and self.skeleton == other.skeleton and self.calc_bones == other.calc_bones and self.frame_time == other.frame_time


def skeleton_from_payload(d: Mapping[str, Any]) -> SkeletonInfo:
    """Rebuild the skeleton of a decoded ``skeleton/`` payload (named after its actor)."""
    try:
        skeleton = Skeleton(
            tuple(d["joints"]),
            tuple(d["parents"]),
            np.asarray(d["offsets"], dtype=np.float64),
            tuple(tuple(c) for c in d["channels"]),
            {k: np.asarray(v, dtype=np.float64) for k, v in dict(d.get("end_sites") or {}).items()},
            str(d.get("actor", "")),
        )
        return SkeletonInfo(skeleton, tuple(str(b) for b in d.get("calc_bones") or ()), float(d.get("frame_time") or 0.0))
    except KeyError as err:
        raise ProtocolError(f"skeleton payload has no field {err.args[0]!r}") from None
    except (TypeError, ValueError) as err:
        if isinstance(err, SkeletonMismatchError):
            raise ProtocolError(f"skeleton payload of {d.get('actor')!r}: {err}") from None
        raise ProtocolError(f"skeleton payload of {d.get('actor')!r} is malformed: {err}") from None


def _calc_from_payload(d: Mapping[str, Any], info: SkeletonInfo) -> CalcData:
    n = int(d["bones"])
    bones = info.calc_bones if len(info.calc_bones) == n else tuple(f"bone{i + 1:02d}" for i in range(n))
    ft = info.frame_time if info.frame_time > 0 else DEFAULT_CALC_FRAME_TIME
    return CalcData(
        bones,
        d["X"].astype(np.float64)[None],
        d["V"].astype(np.float64)[None],
        d["Q"].astype(np.float64)[None],
        d["A"].astype(np.float64)[None],
        d["W"].astype(np.float64)[None],
        np.asarray(d.get("contact") or (0.0, 0.0), dtype=np.float64).reshape(1, 2),
        ft,
        name=str(d.get("actor", "")),
    )


def frame_from_payloads(
    info: SkeletonInfo,
    bvh: Mapping[str, Any] | None = None,
    calc: Mapping[str, Any] | None = None,
    stamp_ns: int | None = None,
    raw: dict[str, object] | None = None,
) -> Frame:
    """A :class:`Frame` from decoded ``bvh/`` and/or ``calc/`` payloads of one source frame.

    The frame carries the payloads' ``actor``, ``frame``, ``t`` and (unless
    ``stamp_ns`` is given) ``stamp_ns``, so encoding it again gives the same bodies.
    """
    from axisbridge.hub.frame import Frame

    head = bvh if bvh is not None else calc
    if head is None:
        raise ValueError("frame_from_payloads needs a bvh or a calc payload")
    try:
        values = None
        if bvh is not None:
            values = bvh["values"].astype(np.float64)
            if values.shape[0] != info.skeleton.n_channels:
                raise ProtocolError(
                    f"bvh/{bvh.get('actor')} frame {bvh.get('frame')}: {values.shape[0]} values, skeleton has {info.skeleton.n_channels} channels"
                )
        calc_data = _calc_from_payload(calc, info) if calc is not None else None
        return Frame(
            str(head["actor"]),
            info.skeleton,
            int(head["frame"]),
            float(head["t"]),
            int(head["stamp_ns"]) if stamp_ns is None else stamp_ns,
            values,
            calc_data,
            raw,
            info.frame_time,
            int(head.get("epoch", 0)),
        )
    except KeyError as err:
        raise ProtocolError(f"payload has no field {err.args[0]!r}") from None
    except SkeletonMismatchError as err:
        raise ProtocolError(f"calc payload does not fit: {err}") from None
