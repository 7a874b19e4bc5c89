"""The Axis Neuron network broadcast (NeuronDataReader SDK), SPEC section 6.

Binary packets are a 64-byte header followed by ``DataCount`` little-endian
float32 values:

* BVH: ``'<HIHBBI32sIIIIH'`` = Token1 0xDDFF, DataVersion (u32: build,
  revision, minor, major bytes), DataCount u16, WithDisp u8, WithReference
  u8, AvatarIndex u32, AvatarName 32 bytes (NUL padded), FrameIndex u32,
  3 reserved u32, Token2 0xEEFF.
* calc: ``'<HIII32sIIIIH'`` = Token1 0x88FF, DataVersion, DataCount u32,
  AvatarIndex u32, AvatarName[32], FrameIndex u32, 3 reserved u32,
  Token2 0x99FF.

Both struct strings are exactly 64 bytes with ``<`` (no alignment), which is
the SDK's ``#pragma pack(1)`` layout, so no padding is added.

String format: frames separated by ``||``, each ``<avatar index> <avatar
name> v0 v1 ... vN`` with space separators; calc over UDP as a string is one
frame per line with whitespace-separated values and no prefix. String frames
carry no FrameIndex and no WithDisp / WithReference flags: the decoder infers
the flags from the value count.

Value layouts:

* BVH: with displacement 6 values per joint (X Y Z position cm, then 3
  rotations in degrees in the configured order): 354 for 59 joints; without,
  root 6 + 3 per other joint = 180. WithReference puts 6 values of a virtual
  parent of Hips (position, rotation) in front.
* calc: 16 values per bone (X 3 m N-E-D, V 3 m/s, Q 4 s x y z, A 3 g, W 3
  rad/s), 21 or 59 bones, with the 2 contact values (left, right) after bone
  21 when present: 338 or 946 values, or 336 / 944 without contact.

:class:`StreamDecoder` (binary) and :class:`StringStreamDecoder` (text) are
incremental: feed them arbitrary chunks of a TCP stream (or whole UDP
datagrams) and they yield :class:`AxisPacket` objects, resynchronising after
garbage and counting what they skip. A packet that cannot be used (a value
count that does not fit the skeleton, a value that is NaN or infinite,
unparsable text, a packet cut short by the next header) is counted in
``bad_packets``, its reason logged; decoding goes on.
"""

from __future__ import annotations

import logging
import struct
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from axisbridge.errors import ProtocolError
from axisbridge.limits import MAX_AVATAR_INDEX
from axisbridge.model.calc import DEFAULT_CALC_FRAME_TIME, CalcData
from axisbridge.model.presets import CALC_BONES_21, CALC_BONES_59

__all__ = [
    "HEADER_SIZE",
    "BVH_HEADER",
    "CALC_HEADER",
    "BVH_TOKEN1",
    "BVH_TOKEN2",
    "CALC_TOKEN1",
    "CALC_TOKEN2",
    "DEFAULT_DATA_VERSION",
    "DEFAULT_PORTS",
    "MAX_VALUES",
    "CALC_VALUES_PER_BONE",
    "REFERENCE_VALUES",
    "AxisPacket",
    "bvh_value_count",
    "bvh_layout",
    "calc_value_count",
    "calc_layout",
    "encode_bvh_binary",
    "encode_calc_binary",
    "encode_string",
    "encode_calc_line",
    "decode_binary",
    "calc_to_values",
    "values_to_calc",
    "StreamDecoder",
    "StringStreamDecoder",
]

log = logging.getLogger(__name__)

BVH_HEADER = struct.Struct("<HIHBBI32sIIIIH")
CALC_HEADER = struct.Struct("<HIII32sIIIIH")
HEADER_SIZE = 64
assert BVH_HEADER.size == HEADER_SIZE and CALC_HEADER.size == HEADER_SIZE

BVH_TOKEN1, BVH_TOKEN2 = 0xDDFF, 0xEEFF
CALC_TOKEN1, CALC_TOKEN2 = 0x88FF, 0x99FF
_BVH_START = struct.pack("<H", BVH_TOKEN1)  # b"\xff\xdd"
_CALC_START = struct.pack("<H", CALC_TOKEN1)  # b"\xff\x88"
_BVH_END = struct.pack("<H", BVH_TOKEN2)
_CALC_END = struct.pack("<H", CALC_TOKEN2)

#: DataVersion we write: bytes (build, revision, minor, major) = 0.0.1.1 -> "1.1.0.0"
DEFAULT_DATA_VERSION = (1 << 24) | (1 << 16)

#: Axis Neuron's default broadcast ports (TCP BVH / calc; UDP as seen in the field, user-chosen)
DEFAULT_PORTS = {("tcp", "bvh"): 7001, ("tcp", "calc"): 7003, ("udp", "bvh"): 7002, ("udp", "calc"): 7006}

#: headers announcing more values than this are taken for garbage (59 bones of calc = 946)
MAX_VALUES = 8192
CALC_VALUES_PER_BONE = 16
REFERENCE_VALUES = 6
_NAME_BYTES = 32

Kind = Literal["bvh", "calc"]


# --------------------------------------------------------------------- layouts
def bvh_value_count(n_joints: int = 59, with_disp: bool = False, with_reference: bool = False) -> int:
    """BVH values per frame: 6 per joint with displacement, else 6 + 3 per non-root joint; +6 with reference."""
    n = 6 * n_joints if with_disp else 6 + 3 * (n_joints - 1)
    return n + (REFERENCE_VALUES if with_reference else 0)


def bvh_layout(count: int, n_joints: int = 59) -> tuple[bool, bool]:
    """(with_disp, with_reference) of a BVH frame of ``count`` values; ProtocolError if none fits."""
    for disp in (True, False):
        for ref in (False, True):
            if bvh_value_count(n_joints, disp, ref) == count:
                return disp, ref
    raise ProtocolError(
        f"BVH frame has {count} values; a {n_joints}-joint skeleton needs "
        f"{bvh_value_count(n_joints, True)} (with displacement) or {bvh_value_count(n_joints, False)} (without), +6 with reference"
    )


def calc_value_count(n_bones: int = 59, contact: bool = True) -> int:
    """Calc values per frame: 16 per bone, +2 contact values (after bone 21) when present."""
    return CALC_VALUES_PER_BONE * n_bones + (2 if contact else 0)


def calc_layout(count: int, bone_counts: Sequence[int] = (21, 59)) -> tuple[int, bool]:
    """(n_bones, has_contact) of a calc frame of ``count`` values; ProtocolError if none fits."""
    for n in bone_counts:
        if count == calc_value_count(n, True) and n >= 21:
            return n, True
        if count == calc_value_count(n, False):
            return n, False
    allowed = ", ".join(f"{calc_value_count(n, True)}/{calc_value_count(n, False)} ({n} bones)" for n in bone_counts)
    raise ProtocolError(f"calc frame has {count} values; expected {allowed} (16 per bone, +2 contact)")


# -------------------------------------------------------------------- packets
@dataclass(slots=True, eq=False)
class AxisPacket:
    """One decoded frame of one avatar.

    Attributes:
        kind: ``"bvh"`` or ``"calc"``.
        avatar_index: AvatarIndex from the header or the string prefix (0 when absent).
        avatar_name: AvatarName (NUL padding removed; ``""`` when absent).
        frame_index: FrameIndex (binary), or None for string frames (no index on the wire).
        values: the values as sent (float32 from binary, float64 from text), reference included.
        with_disp: BVH displacement flag (header or inferred from the count); False for calc.
        with_reference: BVH reference flag; False for calc.
        data_version: DataVersion (binary), or None.
    """

    kind: Kind
    avatar_index: int
    avatar_name: str
    frame_index: int | None
    values: np.ndarray
    with_disp: bool = False
    with_reference: bool = False
    data_version: int | None = None

    @property
    def bvh_values(self) -> np.ndarray:
        """BVH values without the 6 reference values (the MOTION line of the avatar)."""
        return self.values[REFERENCE_VALUES:] if self.with_reference else self.values

    @property
    def reference(self) -> np.ndarray | None:
        """The 6 reference values (virtual parent of Hips), or None."""
        return self.values[:REFERENCE_VALUES] if self.with_reference else None


def _name_bytes(name: str) -> bytes:
    raw = name.encode("utf-8")
    if len(raw) >= _NAME_BYTES:
        raise ProtocolError(f"avatar name {name!r} is {len(raw)} bytes; at most {_NAME_BYTES - 1} fit the 32-byte AvatarName field")
    return raw


def _f32(values: np.ndarray | Sequence[float]) -> bytes:
    return np.ascontiguousarray(values, dtype="<f4").tobytes()


def encode_bvh_binary(
    values: np.ndarray | Sequence[float],
    avatar_index: int = 0,
    avatar_name: str = "",
    frame_index: int = 0,
    with_disp: bool = False,
    with_reference: bool = False,
    data_version: int = DEFAULT_DATA_VERSION,
) -> bytes:
    """One BVH binary packet: 64-byte header + float32 values (reference first when ``with_reference``)."""
    body = _f32(values)
    count = len(body) // 4
    if count > 0xFFFF:
        raise ProtocolError(f"{count} BVH values do not fit the u16 DataCount")
    header = BVH_HEADER.pack(
        BVH_TOKEN1,
        data_version,
        count,
        int(bool(with_disp)),
        int(bool(with_reference)),
        avatar_index,
        _name_bytes(avatar_name),
        frame_index & 0xFFFFFFFF,
        0,
        0,
        0,
        BVH_TOKEN2,
    )
    return header + body


def encode_calc_binary(
    values: np.ndarray | Sequence[float],
    avatar_index: int = 0,
    avatar_name: str = "",
    frame_index: int = 0,
    data_version: int = DEFAULT_DATA_VERSION,
) -> bytes:
    """One calc binary packet: 64-byte header + float32 values (see :func:`calc_to_values`)."""
    body = _f32(values)
    header = CALC_HEADER.pack(
        CALC_TOKEN1,
        data_version,
        len(body) // 4,
        avatar_index,
        _name_bytes(avatar_name),
        frame_index & 0xFFFFFFFF,
        0,
        0,
        0,
        CALC_TOKEN2,
    )
    return header + body


def _format_values(values: np.ndarray | Sequence[float]) -> str:
    arr = np.asarray(values, dtype=np.float64).ravel()
    return ("%.6f " * arr.size % tuple(arr.tolist())).rstrip()


def encode_string(values: np.ndarray | Sequence[float], avatar_index: int = 0, avatar_name: str = "") -> bytes:
    """One string-format frame ``<index> <name> v0 ... vN ||`` (values with 6 decimals).

    Names must not contain whitespace or ``||`` (the format has no quoting).
    """
    name = avatar_name or f"avatar{avatar_index}"
    if not name.split() == [name] or "||" in name:
        raise ProtocolError(f"avatar name {avatar_name!r} cannot be sent as a string frame (whitespace or '||')")
    return f"{avatar_index} {name} {_format_values(values)} ||".encode("ascii")


def encode_calc_line(values: np.ndarray | Sequence[float]) -> bytes:
    """One calc frame as Axis Neuron sends calc strings over UDP: values, no prefix, one line."""
    return (_format_values(values) + "\n").encode("ascii")


def _plausible_header(buf: bytes | bytearray | memoryview, pos: int) -> int:
    """Total packet length if a plausible header starts at ``pos`` (enough bytes assumed), else 0."""
    token = buf[pos] | (buf[pos + 1] << 8)
    end = buf[pos + HEADER_SIZE - 2] | (buf[pos + HEADER_SIZE - 1] << 8)
    if token == BVH_TOKEN1 and end == BVH_TOKEN2:
        count = buf[pos + 6] | (buf[pos + 7] << 8)
        if buf[pos + 8] > 1 or buf[pos + 9] > 1:
            return 0
    elif token == CALC_TOKEN1 and end == CALC_TOKEN2:
        (count,) = struct.unpack_from("<I", buf, pos + 6)
    else:
        return 0
    if count > MAX_VALUES:
        return 0
    return HEADER_SIZE + 4 * count


def decode_binary(packet: bytes | bytearray | memoryview) -> AxisPacket:
    """Decode exactly one binary packet (header + values); ProtocolError if it is not one.

    Only the framing is checked here; the value count against a skeleton is
    the decoder's (:class:`StreamDecoder`) job.
    """
    packet = bytes(packet)
    if len(packet) < HEADER_SIZE:
        raise ProtocolError(f"packet of {len(packet)} bytes is shorter than the 64-byte header", offset=0)
    token = packet[0] | (packet[1] << 8)
    if token == BVH_TOKEN1:
        _t1, version, count, disp, ref, index, name, frame, _r1, _r2, _r3, t2 = BVH_HEADER.unpack_from(packet)
        if t2 != BVH_TOKEN2:
            raise ProtocolError(f"BVH header Token2 is 0x{t2:04X}, expected 0xEEFF", offset=62)
        kind: Kind = "bvh"
    elif token == CALC_TOKEN1:
        _t1, version, count, index, name, frame, _r1, _r2, _r3, t2 = CALC_HEADER.unpack_from(packet)
        if t2 != CALC_TOKEN2:
            raise ProtocolError(f"calc header Token2 is 0x{t2:04X}, expected 0x99FF", offset=62)
        kind, disp, ref = "calc", 0, 0
    else:
        raise ProtocolError(f"start token 0x{token:04X} is neither 0xDDFF (BVH) nor 0x88FF (calc)", offset=0)
    need = HEADER_SIZE + 4 * count
    if len(packet) != need:
        raise ProtocolError(f"header announces {count} values ({need} bytes), packet has {len(packet)} bytes", offset=HEADER_SIZE)
    values = np.frombuffer(packet, dtype="<f4", count=count, offset=HEADER_SIZE)
    avatar = name.split(b"\0", 1)[0].decode("utf-8", errors="replace")
    return AxisPacket(kind, index, avatar, frame, values, bool(disp), bool(ref), version)


# ------------------------------------------------------------------ calc data
def calc_to_values(calc: CalcData, i: int | None = None, contact: bool = True) -> np.ndarray:
    """Calc frames as wire values: per bone X V Q A W (16), then contact after bone 21.

    Returns (values,) for frame ``i``, or (frames, values) for every frame when
    ``i`` is None. Contact is written only when ``contact`` and there are at
    least 21 bones.
    """
    s = slice(None) if i is None else slice(i, i + 1)
    per_bone = np.concatenate([calc.X[s], calc.V[s], calc.Q[s], calc.A[s], calc.W[s]], axis=2)
    flat = per_bone.reshape(per_bone.shape[0], -1)
    if contact and calc.n_bones >= 21:
        k = 21 * CALC_VALUES_PER_BONE
        flat = np.concatenate([flat[:, :k], calc.contact[s], flat[:, k:]], axis=1)
    return flat if i is None else flat[0]


def values_to_calc(
    values: np.ndarray,
    bones: Sequence[str] | None = None,
    frame_time: float = DEFAULT_CALC_FRAME_TIME,
    name: str = "",
) -> CalcData:
    """One-frame :class:`CalcData` from wire values (layout from the count; bones default SPEC section 4).

    Contact is 0 when the frame carries none. Raises ProtocolError when the
    count fits no layout or not ``bones``.
    """
    values = np.asarray(values, dtype=np.float64).ravel()
    counts = (len(bones),) if bones is not None else (21, 59)
    n, has_contact = calc_layout(values.size, counts)
    if bones is None:
        bones = CALC_BONES_21 if n == 21 else CALC_BONES_59
    k = 21 * CALC_VALUES_PER_BONE
    if has_contact:
        contact = values[k : k + 2]
        per_bone = np.concatenate([values[:k], values[k + 2 :]])
    else:
        contact = np.zeros(2)
        per_bone = values
    b = per_bone.reshape(1, n, CALC_VALUES_PER_BONE)
    return CalcData(
        tuple(bones), b[..., 0:3], b[..., 3:6], b[..., 6:10], b[..., 10:13], b[..., 13:16], contact.reshape(1, 2), frame_time, name=name
    )


# ------------------------------------------------------------------ decoders
class _Counting:
    """Counters and rate-limited reporting shared by both decoders."""

    #: seconds between two warnings about bad input from one decoder
    LOG_INTERVAL = 1.0

    def __init__(self, n_joints: int, calc_bone_counts: Sequence[int], label: str) -> None:
        self.n_joints = n_joints
        self.calc_bone_counts = tuple(calc_bone_counts)
        self.label = label
        self.packets = 0
        self.bad_packets = 0
        self.skipped_bytes = 0
        self.last_error = ""
        self._last_log = -1e9
        self._unlogged = 0

    def _bad(self, reason: str) -> None:
        self.bad_packets += 1
        self.last_error = reason
        now = time.monotonic()
        if now - self._last_log >= self.LOG_INTERVAL:
            more = f" (+{self._unlogged} more since the last report)" if self._unlogged else ""
            log.warning("%s: bad packet skipped: %s%s", self.label, reason, more)
            self._last_log = now
            self._unlogged = 0
        else:
            self._unlogged += 1

    def _check(self, packet: AxisPacket) -> bool:
        """Value count against the skeleton, and finite values; counts and logs a packet that fails."""
        n = packet.values.size
        try:
            if packet.kind == "bvh":
                want = bvh_value_count(self.n_joints, packet.with_disp, packet.with_reference)
                if n != want:
                    raise ProtocolError(
                        f"BVH packet of avatar {packet.avatar_index} ({packet.avatar_name!r}) has {n} values; "
                        f"the {self.n_joints}-joint skeleton with WithDisp={int(packet.with_disp)} "
                        f"WithReference={int(packet.with_reference)} needs {want}"
                    )
            else:
                calc_layout(n, self.calc_bone_counts)
            if not np.isfinite(packet.values).all():
                k = int(np.argmin(np.isfinite(packet.values)))
                raise ProtocolError(
                    f"{packet.kind} packet of avatar {packet.avatar_index} ({packet.avatar_name!r}): value "
                    f"{k} is {packet.values[k]!r}, not a finite number"
                )
        except ProtocolError as err:
            self._bad(str(err))
            return False
        self.packets += 1
        return True

    def counters(self) -> dict[str, int]:
        return {"packets": self.packets, "bad_packets": self.bad_packets, "skipped_bytes": self.skipped_bytes}


class StreamDecoder(_Counting):
    """Incremental decoder of binary packets (BVH and calc may be mixed).

    :meth:`feed` takes any chunk of a byte stream and returns the packets it
    completes. Bytes before a plausible header (start token, Token2 at byte
    62, sane flags and count) are skipped and counted in ``skipped_bytes``; a
    packet whose body holds the next header (it was cut short) and a packet
    whose value count does not fit the skeleton are counted in
    ``bad_packets``. With no checksum on the wire, bytes inserted inside a
    packet's values cannot be detected; the stream resynchronises on the next
    header.

    Args:
        n_joints: joints of the avatar skeleton (BVH counts are checked against it).
        calc_bone_counts: accepted calc bone counts (default 21 and 59).
        label: names the stream in log messages (e.g. ``axis+tcp://host:7001``).
    """

    def __init__(self, n_joints: int = 59, calc_bone_counts: Sequence[int] = (21, 59), label: str = "axis") -> None:
        super().__init__(n_joints, calc_bone_counts, label)
        self._buf = bytearray()
        self._offset = 0  # stream offset of _buf[0], for messages
        self._scanned = 0  # bytes of the pending packet already searched for an inner header

    @property
    def buffered(self) -> int:
        """Bytes held waiting for the rest of a packet."""
        return len(self._buf)

    def reset(self) -> None:
        """Drop a partial packet (e.g. after a reconnect); its bytes count as skipped."""
        self.skipped_bytes += len(self._buf)
        self._offset += len(self._buf)
        self._buf.clear()
        self._scanned = 0

    def feed(self, data: bytes | bytearray | memoryview) -> list[AxisPacket]:
        """Add ``data`` to the stream; return the packets completed by it, in order.

        A packet is complete once its bytes are in and so are those of any header that may start inside it (a
        start token in its last 63 bytes; none of the demo take's 1064 frames has one): whether it was cut short
        then does not depend on how the stream was chunked. :meth:`flush` when the stream ends.
        """
        return self._feed(data, final=False)

    def flush(self) -> list[AxisPacket]:
        """The stream ended (connection closed): return the packets held only for a header that could have started in
        their tail; a partial packet stays buffered (:meth:`reset` drops it)."""
        return self._feed(b"", final=True)

    def _feed(self, data: bytes | bytearray | memoryview, final: bool) -> list[AxisPacket]:
        """:meth:`feed`; ``final``: no byte follows (a datagram's end), so a header cannot start in a packet's tail."""
        buf = self._buf
        buf += data
        out: list[AxisPacket] = []
        pos = 0
        n = len(buf)
        # the pending packet at buf[0] (if any) was already searched for inner headers up to here
        resume = self._scanned
        self._scanned = 0
        while True:
            start = _find_start(buf, pos, n)
            if start < 0:
                self.skipped_bytes += n - pos
                pos = n
                break
            if start != pos:
                self.skipped_bytes += start - pos
                pos = start
                resume = 0
            if n - pos < HEADER_SIZE:
                break
            length = _plausible_header(buf, pos)
            if not length:
                self.skipped_bytes += 1
                pos += 1
                resume = 0
                continue
            # a header inside the (partial) body means this packet was cut short
            end = min(n, pos + length)
            inner = _find_header(buf, max(pos + 2, pos + resume), end)
            resume = 0
            if inner >= 0:
                self._bad(f"packet at stream byte {self._offset + pos} cut short by the next header at byte {self._offset + inner}")
                pos = inner
                continue
            if end < pos + length or (not final and _find_start(buf, max(pos + 2, n - HEADER_SIZE + 1), end) >= 0):
                # the rest of the packet is still to come, or the rest of a header that may start inside it
                self._scanned = max(2, n - HEADER_SIZE + 1 - pos)
                break
            packet = decode_binary(memoryview(buf)[pos : pos + length])
            pos += length
            if self._check(packet):
                out.append(packet)
        del buf[:pos]
        self._offset += pos
        return out

    def decode_datagram(self, data: bytes | bytearray | memoryview) -> list[AxisPacket]:
        """Decode one whole UDP datagram; an incomplete trailing packet is a bad packet."""
        out = self._feed(data, final=True)
        if self._buf:
            if len(self._buf) >= HEADER_SIZE and _plausible_header(self._buf, 0):
                self._bad(f"datagram ends inside a packet ({len(self._buf)} of its bytes received)")
                self._offset += len(self._buf)
                self._buf.clear()
                self._scanned = 0
            else:
                self.reset()
        return out


def _find_start(buf: bytearray, pos: int, end: int) -> int:
    """Index of the first possible start token (0xFF then 0xDD or 0x88) in [pos, end); a 0xFF at the very end counts."""
    while True:
        i = buf.find(0xFF, pos, end)
        if i < 0 or i + 1 >= len(buf) or buf[i + 1] in (0xDD, 0x88):
            return i
        pos = i + 1


def _find_header(buf: bytearray, pos: int, stop: int) -> int:
    """First plausible header starting in [pos, stop) whose 64 bytes are all in ``buf``."""
    limit = min(stop, len(buf) - HEADER_SIZE + 1)
    while pos < limit:
        s = _find_start(buf, pos, limit)
        if s < 0:
            return -1
        if _plausible_header(buf, s):
            return s
        pos = s + 1
    return -1


class StringStreamDecoder(_Counting):
    """Incremental decoder of the string format (frames split on ``||`` or newlines).

    Each frame is ``<avatar index> <avatar name> v0 ... vN`` or, for calc
    sent as lines, just the values. ``prefixed`` forces one reading; by
    default a frame has a prefix when its first token is an integer and its
    second is not a number (so avatar names that read as numbers need
    ``prefixed=True``). BVH flags are inferred from the count.

    Args:
        kind: ``"bvh"`` or ``"calc"`` (the text does not say which).
        n_joints: joints of the avatar skeleton.
        calc_bone_counts: accepted calc bone counts.
        prefixed: True / False to force the prefix reading, None to detect it.
        label: names the stream in log messages.
        max_frame_bytes: a frame longer than this without a separator is garbage.
    """

    def __init__(
        self,
        kind: Kind = "bvh",
        n_joints: int = 59,
        calc_bone_counts: Sequence[int] = (21, 59),
        prefixed: bool | None = None,
        label: str = "axis",
        max_frame_bytes: int = 1 << 16,
    ) -> None:
        if kind not in ("bvh", "calc"):
            raise ValueError(f"kind must be 'bvh' or 'calc', got {kind!r}")
        super().__init__(n_joints, calc_bone_counts, label)
        self.kind: Kind = kind
        self.prefixed = prefixed
        self.max_frame_bytes = max_frame_bytes
        self._buf = bytearray()
        self._avatars: dict[str, int] = {}  # avatar name -> its last index, to read an index after garbage

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def reset(self) -> None:
        """Drop a partial frame (e.g. after a reconnect); its bytes count as skipped."""
        self.skipped_bytes += len(self._buf)
        self._buf.clear()

    def feed(self, data: bytes | bytearray | memoryview) -> list[AxisPacket]:
        """Add ``data``; return the frames whose separator has arrived."""
        buf = self._buf
        buf += data
        nl, pp = buf.rfind(b"\n"), buf.rfind(b"||")
        end = max(nl + 1, pp + 2 if pp >= 0 else 0)
        out: list[AxisPacket] = []
        if end:
            for piece in bytes(buf[:end]).replace(b"||", b"\n").split(b"\n"):
                packet = self._parse(piece)
                if packet is not None:
                    out.append(packet)
            del buf[:end]
        if len(buf) > self.max_frame_bytes:
            self.skipped_bytes += len(buf)
            self._bad(f"{len(buf)} bytes without a frame separator ('||' or newline)")
            buf.clear()
        return out

    def flush(self) -> list[AxisPacket]:
        """Parse what is left as a final frame (end of a datagram or of the stream)."""
        rest = bytes(self._buf)
        self._buf.clear()
        packet = self._parse(rest)
        return [] if packet is None else [packet]

    def decode_datagram(self, data: bytes | bytearray | memoryview) -> list[AxisPacket]:
        """Decode one whole UDP datagram (the last frame needs no separator)."""
        return self.feed(data) + self.flush()

    def _parse(self, piece: bytes) -> AxisPacket | None:
        tokens = piece.split()
        if not tokens:
            return None
        index, name, numbers = 0, "", tokens
        prefixed = self.prefixed
        if prefixed is None:
            prefixed = len(tokens) >= 2 and _is_index(tokens[0]) and not _is_float(tokens[1])
        if prefixed:
            if len(tokens) < 2 or not _is_index(tokens[0]):
                found = self._resync(piece, tokens)
                if found is None:
                    self._refuse(piece, f"string frame does not start with '<avatar index> <avatar name>': {piece[:40]!r}")
                return found
            index, name, numbers = int(tokens[0]), tokens[1].decode("utf-8", errors="replace"), tokens[2:]
        try:
            values = np.array(numbers, dtype=np.float64)
        except ValueError:
            found = self._resync(piece, tokens)
            if found is None:
                bad = next((t for t in numbers if not _is_float(t)), b"?")
                self._refuse(piece, f"string frame of avatar {index} ({name!r}) holds a non-number {bad[:20]!r}")
            return found
        return self._packet(index, name, values, piece, tokens, prefixed)

    def _packet(
        self, index: int, name: str, values: np.ndarray, piece: bytes | None, tokens: list[bytes], prefixed: bool
    ) -> AxisPacket | None:
        """The packet of a parsed frame, if its value count fits the skeleton (else counted; ``piece`` given: resync first)."""
        disp = ref = False
        if self.kind == "bvh":
            try:
                disp, ref = bvh_layout(values.size, self.n_joints)
            except ProtocolError as err:
                if piece is not None:
                    found = self._resync(piece, tokens)
                    if found is not None:
                        return found
                self._bad(f"avatar {index} ({name!r}): {err}")
                return None
        packet = AxisPacket(self.kind, index, name, None, values, disp, ref, None)
        if piece is not None and self.kind == "calc" and not _fits(values.size, self.calc_bone_counts):
            found = self._resync(piece, tokens)
            if found is not None:
                return found
        if not self._check(packet):
            return None
        if prefixed:
            self._note_avatar(name, index)
        return packet

    def _refuse(self, piece: bytes, reason: str) -> None:
        """Count ``piece`` as a bad frame whose bytes are skipped."""
        self.skipped_bytes += len(piece)
        self._bad(reason)

    def _value_counts(self) -> list[int]:
        """Value counts a frame of this stream may have, largest first."""
        if self.kind == "bvh":
            counts = {bvh_value_count(self.n_joints, d, r) for d in (True, False) for r in (True, False)}
        else:
            counts = {calc_value_count(n, c) for n in self.calc_bone_counts for c in (True, False) if n >= 21 or not c}
        return sorted(counts, reverse=True)

    def _resync(self, piece: bytes, tokens: list[bytes]) -> AxisPacket | None:
        """A prefixed frame at the end of a piece that does not parse as a whole (bytes glued in front of it).

        The frame is the piece's last ``N + 2`` tokens for a value count ``N`` the skeleton allows: an index
        token that ends in digits, a name that is not a number, ``N`` numbers. The index is the longest digit
        tail of its token that fits a u32, or a shorter tail that is the index this name had before (garbage
        ending in a digit). The bytes before the index are counted in ``skipped_bytes``; None if no count fits.
        """
        if self.prefixed is False:
            return None
        for n in self._value_counts():
            if len(tokens) < n + 2:
                continue
            head, name_token = tokens[-n - 2], tokens[-n - 1]
            digits = _digit_tail(head)
            if not digits or _is_float(name_token):
                continue
            try:
                values = np.array(tokens[-n:], dtype=np.float64)
            except ValueError:
                continue
            name = name_token.decode("utf-8", errors="replace")
            index_text = self._index_tail(digits, name)
            if index_text is None:
                continue
            start = len(piece.rsplit(None, n + 1)[0].rstrip()) - len(index_text)
            self.skipped_bytes += start
            return self._packet(int(index_text), name, values, None, tokens, True)
        return None

    def _index_tail(self, digits: bytes, name: str) -> bytes | None:
        """The digit tail of ``digits`` read as the avatar index (see :meth:`_resync`), or None."""
        known = self._avatars.get(name)
        if known is not None and digits.endswith(str(known).encode()):
            return str(known).encode()
        for size in range(min(len(digits), _INDEX_DIGITS), 0, -1):
            tail = digits[-size:]
            if int(tail) <= MAX_AVATAR_INDEX:
                return tail
        return None  # pragma: no cover - a single digit always fits

    def _note_avatar(self, name: str, index: int) -> None:
        """Remember the index of an avatar name (for :meth:`_resync`), keeping the latest :data:`_KNOWN_AVATARS` names."""
        avatars = self._avatars
        if name not in avatars and len(avatars) >= _KNOWN_AVATARS:
            del avatars[next(iter(avatars))]
        avatars[name] = index


_INDEX_DIGITS = len(str(MAX_AVATAR_INDEX))
"""Digits of the largest avatar index (a u32)."""

_KNOWN_AVATARS = 64
"""Avatar names whose last index a string decoder remembers."""


def _fits(count: int, bone_counts: Sequence[int]) -> bool:
    try:
        calc_layout(count, bone_counts)
    except ProtocolError:
        return False
    return True


def _is_index(token: bytes) -> bool:
    """An avatar index: ASCII digits that fit the binary header's u32 AvatarIndex."""
    return token.isdigit() and len(token) <= _INDEX_DIGITS and int(token) <= MAX_AVATAR_INDEX


def _digit_tail(token: bytes) -> bytes:
    """The ASCII digits ``token`` ends with (``b""`` if none)."""
    stripped = token.rstrip(b"0123456789")
    return token[len(stripped) :]


def _is_float(token: bytes) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True
