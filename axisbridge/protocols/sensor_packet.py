"""The open axisbridge sensor packet, version 1 (docs/sensor-protocol.md).

A suit sends one :class:`SensorPacket` per sample period (120 Hz): a header
(suit id, sequence number, suit clock in microseconds) and one
:class:`SensorRecord` per sensor module (accelerometer in g, gyroscope in
rad/s, optionally magnetometer in microtesla and the module's own
orientation quaternion), all in the module's own axes (SPEC section 1:
X -> the button, Y -> the USB port, Z -> down through the LED face).

Wire form (all little-endian)::

    0x00 | COBS( header(20) | records | CRC-32C(4) ) | 0x00

The leading 0x00 is redundant on a clean link but means one lost delimiter
costs only one packet. :class:`PacketDecoder` takes arbitrary chunks of a
byte stream; a lost, flipped or inserted byte loses only the packet it hits,
which is skipped and counted. :func:`decode_datagram` is the strict form for
one UDP datagram.
"""

from __future__ import annotations

import logging
import struct
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from axisbridge.errors import SensorPacketError
from axisbridge.model.presets import SENSORED_BONES
from axisbridge.protocols.cobs import cobs_decode, cobs_encode, max_encoded_size
from axisbridge.protocols.crc import crc32c

__all__ = [
    "VERSION",
    "MAGIC",
    "HEADER",
    "HEADER_SIZE",
    "CRC_SIZE",
    "MAX_RECORDS",
    "MAX_PAYLOAD_BYTES",
    "MAX_FRAME_BYTES",
    "RATE_HZ",
    "FLAG_CLOCK_RESET",
    "RECORD_HAS_MAG",
    "RECORD_HAS_QUAT",
    "MODULE_SEGMENTS",
    "SEGMENT_MODULES",
    "SensorRecord",
    "SensorPacket",
    "SensorFramingError",
    "SensorCrcError",
    "encode_packet",
    "encode_payload",
    "decode_payload",
    "decode_frame",
    "decode_datagram",
    "decode_datagram_packets",
    "PacketDecoder",
    "sequence_delta",
]

log = logging.getLogger(__name__)

VERSION = 1
MAGIC = b"AB"
HEADER = struct.Struct("<2sBBHBBIQ")
"""magic, version, flags, suit_id, record_count, reserved, sequence, timestamp_us."""
HEADER_SIZE = HEADER.size  # 20
CRC_SIZE = 4
MAX_RECORDS = 32
"""At most 32 modules per packet (a full Perception Neuron v1 suit with both hands)."""
RATE_HZ = 120.0
"""Nominal packet rate of a suit."""

FLAG_CLOCK_RESET = 0x01
"""Header flag: the suit clock restarted; ``timestamp_us`` is not continuous with the previous packet."""
RECORD_HAS_MAG = 0x01
RECORD_HAS_QUAT = 0x02

_RECORD_FLOATS = {0: 6, RECORD_HAS_MAG: 9, RECORD_HAS_QUAT: 10, RECORD_HAS_MAG | RECORD_HAS_QUAT: 13}
_RECORD_STRUCTS = {f: struct.Struct(f"<BB{n}f") for f, n in _RECORD_FLOATS.items()}
_RECORD_DTYPES = {f: np.dtype([("id", "u1"), ("flags", "u1"), ("v", "<f4", (n,))]) for f, n in _RECORD_FLOATS.items()}
MAX_RECORD_BYTES = _RECORD_STRUCTS[RECORD_HAS_MAG | RECORD_HAS_QUAT].size  # 54
MAX_PAYLOAD_BYTES = HEADER_SIZE + MAX_RECORDS * MAX_RECORD_BYTES + CRC_SIZE  # 1752
MAX_FRAME_BYTES = max_encoded_size(MAX_PAYLOAD_BYTES)
"""Longest COBS frame a v1 sender can produce, delimiters excluded (1759)."""

MODULE_SEGMENTS: dict[int, str] = {
    0x01: "Hips",
    0x02: "RightUpLeg",
    0x03: "RightLeg",
    0x04: "RightFoot",
    0x24: "LeftUpLeg",
    0x25: "LeftLeg",
    0x26: "LeftFoot",
    0x48: "Spine3",
    0x5A: "Head",
    0x5B: "RightShoulder",
    0x5C: "RightArm",
    0x5D: "RightForeArm",
    0x5E: "RightHand",
    0x7E: "LeftShoulder",
    0x7F: "LeftArm",
    0x80: "LeftForeArm",
    0x81: "LeftHand",
}
"""Module (node) id -> calc bone name. The ids are the vendor's (SPEC section 7)
except the two shoulders, which SPEC does not list: 0x5B and 0x7E are our
own choice (the free id before each arm chain). Other ids decode fine; the
solver ignores the ones it has no segment for."""
SEGMENT_MODULES: dict[str, int] = {bone: mid for mid, bone in MODULE_SEGMENTS.items()}
assert set(MODULE_SEGMENTS.values()) == set(SENSORED_BONES)


class SensorFramingError(SensorPacketError):
    """A COBS frame that cannot be decoded, or one longer than any v1 packet."""


class SensorCrcError(SensorPacketError):
    """A frame whose CRC-32C does not match its contents."""


@dataclass(eq=False)
class SensorRecord:
    """One sensor module's sample, in the module's own axes.

    Attributes:
        module_id: node id (see :data:`MODULE_SEGMENTS`), 0..255.
        accel: (3,) specific force in g (gravity included: about 1 g at rest).
        gyro: (3,) angular velocity in rad/s.
        mag: (3,) magnetic field in microtesla, or None.
        quat: (4,) on-module orientation (s, x, y, z), or None.
    """

    module_id: int
    accel: np.ndarray
    gyro: np.ndarray
    mag: np.ndarray | None = None
    quat: np.ndarray | None = None

    @property
    def segment(self) -> str | None:
        """The calc bone this module is worn on, or None for an unknown id."""
        return MODULE_SEGMENTS.get(self.module_id)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SensorRecord):
            return NotImplemented
        return (
            self.module_id == other.module_id
            and np.array_equal(self.accel, other.accel)
            and np.array_equal(self.gyro, other.gyro)
            and _opt_equal(self.mag, other.mag)
            and _opt_equal(self.quat, other.quat)
        )


def _opt_equal(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return bool(np.array_equal(a, b))


@dataclass(eq=True)
class SensorPacket:
    """One sample period of a suit.

    Attributes:
        version: wire format version (1).
        suit_id: which suit sent it (u16); also readable and settable as ``hub_id``.
        sequence: packet counter (u32, wraps to 0); a gap means lost packets.
        timestamp_us: suit clock in microseconds (u64) at the sample instant.
        records: one record per module.
        flags: header flags (:data:`FLAG_CLOCK_RESET`).
    """

    version: int
    suit_id: int
    sequence: int
    timestamp_us: int
    records: list[SensorRecord] = field(default_factory=list)
    flags: int = 0

    @property
    def hub_id(self) -> int:
        """The former name of :attr:`suit_id`."""
        return self.suit_id

    @hub_id.setter
    def hub_id(self, value: int) -> None:
        self.suit_id = value

    def by_module(self) -> dict[int, SensorRecord]:
        """Records keyed by module id."""
        return {r.module_id: r for r in self.records}


def sequence_delta(previous: int, current: int) -> int:
    """Packets lost between two sequence numbers (u32 wrap aware; 0 when consecutive)."""
    return ((current - previous) & 0xFFFFFFFF) - 1


def _stack(records: list[SensorRecord], attr: str, n: int) -> np.ndarray:
    """(len(records), n) float64 of one field; names the first bad record on failure."""
    try:
        arr = np.array([getattr(r, attr) for r in records], dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (len(records), n) or not np.all(np.isfinite(arr)):
        for k, r in enumerate(records):
            v = np.asarray(getattr(r, attr), dtype=np.float64)
            if v.shape != (n,):
                raise SensorPacketError(f"record {k} (module {r.module_id}): {attr} must have shape ({n},), got {v.shape}")
            if not np.all(np.isfinite(v)):
                raise SensorPacketError(f"record {k} (module {r.module_id}): {attr} holds a non-finite value {v.tolist()}")
        raise SensorPacketError(f"{attr}: cannot stack the records' values")  # pragma: no cover - defensive
    return arr


def encode_payload(packet: SensorPacket) -> bytes:
    """Header, records and CRC-32C of ``packet``: the bytes COBS encodes.

    Raises :class:`SensorPacketError` naming the bad field (range, shape,
    non-finite value, duplicate module id, too many records).
    """
    if packet.version != VERSION:
        raise SensorPacketError(f"this encoder writes version {VERSION}, packet says {packet.version}")
    checks = (
        ("suit_id", packet.suit_id, 0xFFFF),
        ("sequence", packet.sequence, 0xFFFFFFFF),
        ("timestamp_us", packet.timestamp_us, 0xFFFFFFFFFFFFFFFF),
        ("flags", packet.flags, 0xFF),
    )
    for name, value, top in checks:
        if not 0 <= int(value) <= top:
            raise SensorPacketError(f"{name} must be in 0..{top}, got {value}")
    records = list(packet.records)
    n = len(records)
    if n > MAX_RECORDS:
        raise SensorPacketError(f"a packet holds at most {MAX_RECORDS} records, got {n}")
    header = HEADER.pack(MAGIC, VERSION, packet.flags, packet.suit_id, n, 0, packet.sequence, packet.timestamp_us)
    ids = [int(r.module_id) for r in records]
    for k, mid in enumerate(ids):
        if not 0 <= mid <= 0xFF:
            raise SensorPacketError(f"record {k}: module_id must be in 0..255, got {mid}")
    if len(set(ids)) != n:
        dup = next(m for m in ids if ids.count(m) > 1)
        raise SensorPacketError(f"module 0x{dup:02X} appears twice in one packet")
    layout = [(RECORD_HAS_MAG if r.mag is not None else 0) | (RECORD_HAS_QUAT if r.quat is not None else 0) for r in records]
    arr = np.zeros(n, dtype=_RECORD_DTYPES[RECORD_HAS_MAG | RECORD_HAS_QUAT])
    arr["id"] = ids
    arr["flags"] = layout
    v = arr["v"]  # accel 0:3, gyro 3:6, mag 6:9, quat 9:13 (packed per record below)
    if n:
        v[:, 0:3] = _stack(records, "accel", 3)
        v[:, 3:6] = _stack(records, "gyro", 3)
        has_mag = [k for k in range(n) if layout[k] & RECORD_HAS_MAG]
        has_quat = [k for k in range(n) if layout[k] & RECORD_HAS_QUAT]
        if has_mag:
            v[has_mag, 6:9] = _stack([records[k] for k in has_mag], "mag", 3)
        if has_quat:
            v[has_quat, 9:13] = _stack([records[k] for k in has_quat], "quat", 4)
        if not np.all(np.isfinite(v)):
            k = int(np.argwhere(~np.isfinite(v))[0, 0])
            raise SensorPacketError(f"record {k} (module {ids[k]}): a value overflows float32")
    if n and len(set(layout)) == 1:  # the common case: one numpy record array
        f = layout[0]
        cols = list(range(6)) + ([6, 7, 8] if f & RECORD_HAS_MAG else []) + ([9, 10, 11, 12] if f & RECORD_HAS_QUAT else [])
        packed = np.empty(n, dtype=_RECORD_DTYPES[f])
        packed["id"] = ids
        packed["flags"] = f
        packed["v"] = v[:, cols]
        body = header + packed.tobytes()
    elif not n:
        body = header
    else:
        parts = [header]
        for k, f in enumerate(layout):
            row = v[k]
            cols = [row[0:6]]
            if f & RECORD_HAS_MAG:
                cols.append(row[6:9])
            if f & RECORD_HAS_QUAT:
                cols.append(row[9:13])
            parts.append(bytes((ids[k], f)) + np.concatenate(cols).tobytes())
        body = b"".join(parts)
    return body + crc32c(body).to_bytes(4, "little")


def encode_packet(packet: SensorPacket) -> bytes:
    """``packet`` ready for the wire: ``0x00 | COBS(payload) | 0x00``."""
    return b"\x00" + cobs_encode(encode_payload(packet)) + b"\x00"


def decode_payload(raw: bytes, offset: int = 0) -> SensorPacket:
    """Parse a COBS-decoded packet (header, records, CRC).

    ``offset`` locates the frame in its stream or datagram for messages.
    Raises :class:`SensorFramingError` for a frame too short to be a packet,
    :class:`SensorCrcError` for a CRC mismatch and :class:`SensorPacketError`
    for anything else that does not follow v1.
    """
    n = len(raw)
    if n < HEADER_SIZE + CRC_SIZE:
        raise SensorFramingError(f"packet of {n} bytes is shorter than header + CRC ({HEADER_SIZE + CRC_SIZE} bytes)", offset)
    body = raw[:-CRC_SIZE]
    want = int.from_bytes(raw[-CRC_SIZE:], "little")
    got = crc32c(body)
    if got != want:
        raise SensorCrcError(f"CRC-32C mismatch over {len(body)} bytes: packet says 0x{want:08X}, data gives 0x{got:08X}", offset)
    magic, version, flags, suit_id, count, _reserved, sequence, stamp = HEADER.unpack_from(body)
    if magic != MAGIC:
        raise SensorPacketError(f"bad magic {magic!r} (expected {MAGIC!r})", offset)
    if version != VERSION:
        raise SensorPacketError(f"unsupported packet version {version} (this receiver reads version {VERSION})", offset)
    if count > MAX_RECORDS:
        raise SensorPacketError(f"record count {count} exceeds the maximum of {MAX_RECORDS}", offset)
    records = _decode_records(body, count, offset)
    return SensorPacket(version, suit_id, sequence, stamp, records, flags)


def _decode_records(body: bytes, count: int, offset: int) -> list[SensorRecord]:
    end = len(body)
    if count == 0:
        if end != HEADER_SIZE:
            raise SensorPacketError(f"{end - HEADER_SIZE} bytes follow a header that announces 0 records", offset)
        return []
    # the flags of record 0 (-1 when the packet ends inside its header: the walk below reports it)
    first_flags = body[HEADER_SIZE + 1] if end >= HEADER_SIZE + 2 else -1
    floats: np.ndarray
    ids: list[int]
    layout: list[int]
    if first_flags in _RECORD_DTYPES and end - HEADER_SIZE == count * _RECORD_STRUCTS[first_flags].size:
        # the common case: every record has the same fields -> one numpy view
        arr = np.frombuffer(body, dtype=_RECORD_DTYPES[first_flags], count=count, offset=HEADER_SIZE)
        if np.all(arr["flags"] == first_flags):
            v = arr["v"]
            if np.isfinite(v).all():
                floats = v.astype(np.float64)
            else:  # refused by _build_records; a signalling NaN from the wire must not make the cast warn
                with np.errstate(invalid="ignore"):
                    floats = v.astype(np.float64)
            ids = arr["id"].tolist()
            layout = [first_flags] * count
            return _build_records(floats, ids, layout, offset)
    # mixed layouts: walk the records
    pos = HEADER_SIZE
    rows: list[tuple[float, ...]] = []
    ids, layout = [], []
    for k in range(count):
        if pos + 2 > end:
            raise SensorPacketError(f"record {k} (payload byte {pos}): packet ends inside the record header", offset)
        flags = body[pos + 1]
        st = _RECORD_STRUCTS.get(flags)
        if st is None:
            raise SensorPacketError(
                f"record {k} (payload byte {pos + 1}): flags 0x{flags:02X} set bits unknown to version {VERSION}", offset
            )
        if pos + st.size > end:
            raise SensorPacketError(f"record {k} (payload byte {pos}): needs {st.size} bytes, {end - pos} left", offset)
        vals = st.unpack_from(body, pos)
        ids.append(vals[0])
        layout.append(flags)
        rows.append(vals[2:] + (0.0,) * (13 - len(vals) + 2))
        pos += st.size
    if pos != end:
        raise SensorPacketError(f"{end - pos} bytes follow the last of {count} records (payload byte {pos})", offset)
    floats = np.array(rows, dtype=np.float64)
    return _build_records(floats, ids, layout, offset)


def _build_records(floats: np.ndarray, ids: list[int], layout: list[int], offset: int) -> list[SensorRecord]:
    if not np.all(np.isfinite(floats)):
        k = int(np.argwhere(~np.isfinite(floats))[0, 0])
        raise SensorPacketError(f"record {k} (module 0x{ids[k]:02X}) holds a non-finite value", offset)
    if len(set(ids)) != len(ids):
        dup = next(m for m in ids if ids.count(m) > 1)
        raise SensorPacketError(f"module 0x{dup:02X} appears twice in one packet", offset)
    out: list[SensorRecord] = []
    for k, (mid, flags) in enumerate(zip(ids, layout)):
        row = floats[k]
        j = 6
        mag = quat = None
        if flags & RECORD_HAS_MAG:
            mag = row[j : j + 3]
            j += 3
        if flags & RECORD_HAS_QUAT:
            quat = row[j : j + 4]
        out.append(SensorRecord(mid, row[0:3], row[3:6], mag, quat))
    return out


def decode_frame(frame: bytes, offset: int = 0) -> SensorPacket:
    """Decode one COBS frame (no 0x00 in it) into a packet.

    Raises :class:`SensorFramingError`, :class:`SensorCrcError` or
    :class:`SensorPacketError`, each with the frame's byte ``offset``.
    """
    if len(frame) > MAX_FRAME_BYTES:
        raise SensorFramingError(f"frame of {len(frame)} bytes exceeds the {MAX_FRAME_BYTES}-byte maximum", offset)
    try:
        raw = cobs_decode(frame, offset)
    except SensorPacketError as err:
        raise SensorFramingError(str(err).removeprefix(f"at byte {err.offset}: "), err.offset) from None
    return decode_payload(raw, offset)


def _frames(data: bytes) -> Iterable[tuple[int, bytes]]:
    pos = 0
    for frame in data.split(b"\x00"):
        if frame:
            yield pos, frame
        pos += len(frame) + 1


def decode_datagram_packets(data: bytes) -> list[SensorPacket]:
    """Every packet in one datagram (frames split on 0x00; the datagram end also ends a frame).

    Strict: the first damaged frame raises its error with its byte offset in the datagram.
    """
    return [decode_frame(frame, pos) for pos, frame in _frames(bytes(data))]


def decode_datagram(data: bytes) -> SensorPacket:
    """The one packet in a UDP datagram (strict; see :func:`decode_datagram_packets` for several)."""
    packets = decode_datagram_packets(data)
    if len(packets) != 1:
        raise SensorPacketError(f"datagram of {len(data)} bytes holds {len(packets)} packets, expected exactly 1", 0)
    return packets[0]


class PacketDecoder:
    """Incremental decoder for a byte stream (serial, USB bulk) or a series of datagrams.

    :meth:`feed` takes chunks of any size and returns the packets completed
    by them. Damage is skipped and counted, never raised:

    * ``framing_errors`` - frames that are not valid COBS or are too long;
    * ``crc_errors`` - frames whose CRC-32C does not match;
    * ``bad_packets`` - frames with a valid CRC that do not follow v1;
    * ``skipped_bytes`` - bytes of all discarded frames;
    * ``packets`` - good packets returned.

    ``last_error`` keeps the latest fault (its offset counts bytes since the
    decoder started). Faults are logged (a warning at most every 5 s, the
    rest at debug level).
    """

    COUNTERS = ("packets", "framing_errors", "crc_errors", "bad_packets", "skipped_bytes")

    def __init__(self, max_frame_bytes: int = MAX_FRAME_BYTES, name: str = "sensor stream") -> None:
        self.max_frame_bytes = max_frame_bytes
        self.name = name
        self.packets = 0
        self.framing_errors = 0
        self.crc_errors = 0
        self.bad_packets = 0
        self.skipped_bytes = 0
        self.last_error: SensorPacketError | None = None
        self._buf = bytearray()
        self._start = 0  # stream offset of _buf[0]
        self._discarding = False
        self._last_warning = -1e9

    @property
    def counters(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in self.COUNTERS}

    def feed(self, chunk: bytes | bytearray | memoryview) -> list[SensorPacket]:
        """Add bytes; return the packets whose closing 0x00 they contain."""
        if isinstance(chunk, memoryview):
            chunk = chunk.tobytes()
        if not chunk:
            return []
        if 0 not in chunk:
            self._buf += chunk
            self._check_overflow()
            return []
        self._buf += chunk
        pieces = bytes(self._buf).split(b"\x00")
        out: list[SensorPacket] = []
        pos = self._start
        for frame in pieces[:-1]:
            self._frame(frame, pos, out)
            pos += len(frame) + 1
        self._buf = bytearray(pieces[-1])
        self._start = pos
        self._check_overflow()
        return out

    def end_frame(self) -> list[SensorPacket]:
        """Treat the buffered bytes as a complete frame (the end of a datagram, or of the stream)."""
        out: list[SensorPacket] = []
        if self._buf:
            self._frame(bytes(self._buf), self._start, out)
            self._start += len(self._buf)
            self._buf.clear()
        self._discarding = False
        return out

    def feed_datagram(self, data: bytes | bytearray | memoryview) -> list[SensorPacket]:
        """Decode one datagram: its frames, the last one ended by the datagram's end."""
        return self.feed(data) + self.end_frame()

    def reset(self) -> None:
        """Drop a partial frame (e.g. after a reconnect); counters are kept."""
        if self._buf:
            self.skipped_bytes += len(self._buf)
        self._start += len(self._buf)
        self._buf.clear()
        self._discarding = False

    def _check_overflow(self) -> None:
        if len(self._buf) > self.max_frame_bytes:
            if not self._discarding:
                self._fault(
                    SensorFramingError(f"no frame delimiter within {self.max_frame_bytes} bytes; skipping to the next 0x00", self._start),
                    "framing_errors",
                )
            self.skipped_bytes += len(self._buf)
            self._start += len(self._buf)
            self._buf.clear()
            self._discarding = True

    def _frame(self, frame: bytes, pos: int, out: list[SensorPacket]) -> None:
        if self._discarding:
            self._discarding = False
            self.skipped_bytes += len(frame)
            return
        if not frame:
            return
        try:
            out.append(decode_frame(frame, pos))
        except SensorFramingError as err:
            self.skipped_bytes += len(frame)
            self._fault(err, "framing_errors")
        except SensorCrcError as err:
            self.skipped_bytes += len(frame)
            self._fault(err, "crc_errors")
        except SensorPacketError as err:
            self.skipped_bytes += len(frame)
            self._fault(err, "bad_packets")
        else:
            self.packets += 1

    def _fault(self, err: SensorPacketError, counter: str) -> None:
        setattr(self, counter, getattr(self, counter) + 1)
        self.last_error = err
        now = time.monotonic()
        if now - self._last_warning >= 5.0:
            self._last_warning = now
            log.warning("%s: skipped a damaged packet (%s): %s [counters: %s]", self.name, counter, err, self.counters)
        else:
            log.debug("%s: skipped a damaged packet (%s): %s", self.name, counter, err)
