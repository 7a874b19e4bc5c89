"""The suit framing: the frames of the Perception Neuron v1 suit's own hub (SPEC section 7), partly reverse engineered.

In code, "suit" names the vendor's hardware (its body hub and sensor
modules); "hub" names axisbridge's asyncio hub (:mod:`axisbridge.hub`).

A frame, as seen over USB bulk and UDP 7009::

    0xFD | type | transaction | source | destination | payload ... | CRC8 | 0xFE

Each header field is one byte (our reading: the public notes give the field
order, not the widths). Types: 0x01 call, 0x02 ack, 0x03 value, 0x04 data,
0x07 firmware, 0x09 IMU data (31 payload bytes), 0x0A set. Source and
destination are node ids (modules, 0xA0 server, 0xC0 the suit's hub).

What is *not* known, and how this module copes:

* The payload length is not in the header. Types with a known length
  (``payload_lengths``, by default only 0x09 -> 31) are cut at that length
  and must end in 0xFE; any other frame ends at the first 0xFE (after the
  CRC position) that is followed by the next 0xFD or by the end of the
  available data when the caller says the data ends on a frame boundary
  (``final=True``: a UDP datagram, a USB bulk transfer).
* The CRC8 polynomial and span are unknown. By default the CRC byte is
  *recorded, not enforced* (``crc_ok`` is None). Pass ``crc_check`` - a
  function of the frame bytes from 0xFD through the last payload byte that
  returns the expected CRC - to enforce one (e.g.
  :func:`axisbridge.protocols.crc.make_crc8`); then a mismatch is a fault
  and, for variable-length frames, also disambiguates 0xFE inside payloads.
* The IMU payload layout is not decoded: no pose is claimed from these
  frames. axisbridge only captures and records them (``hub+udp`` / ``suit+udp``,
  ``hub+usb`` / ``suit+usb``).

:class:`SuitFrameDecoder` resynchronises on 0xFD after damage and counts
faults, never raising for the bytes it is fed, in time linear in them: the
possible frame ends are indexed once per read, and a
:class:`~axisbridge.protocols.crc.Crc8` check (what ``make_crc8`` returns)
matches a start to its end by key instead of computing a CRC per candidate.
Any other ``crc_check`` callable is called once per candidate end.
"""

from __future__ import annotations

import logging
import time
from bisect import bisect_left
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from axisbridge.errors import ProtocolError
from axisbridge.protocols.crc import Crc8, crc8

__all__ = [
    "START",
    "END",
    "FRAME_TYPES",
    "NODE_NAMES",
    "DEFAULT_PAYLOAD_LENGTHS",
    "MAX_FRAME_BYTES",
    "SuitFrame",
    "SuitFrameDecoder",
    "encode_suit_frame",
    "default_crc8",
]

log = logging.getLogger(__name__)

START = 0xFD
END = 0xFE
HEADER_BYTES = 5  # FD, type, transaction, source, destination
MIN_FRAME_BYTES = HEADER_BYTES + 2  # + CRC8 + FE
MAX_FRAME_BYTES = 512
"""Longest variable-length frame accepted before resynchronising (our bound)."""

FRAME_TYPES: dict[int, str] = {
    0x01: "call",
    0x02: "ack",
    0x03: "value",
    0x04: "data",
    0x07: "firmware",
    0x09: "imu",
    0x0A: "set",
}
NODE_NAMES: dict[int, str] = {
    0x01: "waist",
    0x02: "right thigh",
    0x03: "right calf",
    0x04: "right foot",
    0x24: "left thigh",
    0x25: "left calf",
    0x26: "left foot",
    0x48: "back",
    0x5A: "head",
    0x5C: "right upper arm",
    0x5D: "right forearm",
    0x5E: "right hand",
    0x7F: "left upper arm",
    0x80: "left forearm",
    0x81: "left hand",
    0xA0: "server",
    0xC0: "hub",
}
DEFAULT_PAYLOAD_LENGTHS: Mapping[int, int] = {0x09: 31}

CrcCheck = Callable[[bytes], int]


def default_crc8(data: bytes) -> int:
    """Our *guess* (CRC-8/SMBUS over 0xFD..payload), used by the simulator; not the vendor's known CRC."""
    return crc8(data)


@dataclass(frozen=True, slots=True)
class SuitFrame:
    """One suit frame.

    Attributes:
        type: frame type byte (see :data:`FRAME_TYPES`).
        transaction: transaction id byte.
        source, destination: node ids (see :data:`NODE_NAMES`).
        payload: the bytes between destination and CRC8 (undecoded).
        crc: the CRC8 byte as received.
        crc_ok: True / False when a ``crc_check`` was applied, None when not checked.
        raw: the whole frame, 0xFD through 0xFE.
    """

    type: int
    transaction: int
    source: int
    destination: int
    payload: bytes
    crc: int
    crc_ok: bool | None
    raw: bytes

    @property
    def type_name(self) -> str:
        return FRAME_TYPES.get(self.type, f"0x{self.type:02X}")


def encode_suit_frame(
    type: int,
    transaction: int,
    source: int,
    destination: int,
    payload: bytes = b"",
    crc: int | None = None,
    crc_check: CrcCheck = default_crc8,
) -> bytes:
    """Build a suit frame; the CRC byte is ``crc`` or ``crc_check(0xFD..payload)``."""
    for name, value in (("type", type), ("transaction", transaction), ("source", source), ("destination", destination)):
        if not 0 <= value <= 0xFF:
            raise ProtocolError(f"suit frame {name} must be one byte (0..255), got {value}")
    head = bytes((START, type, transaction, source, destination)) + bytes(payload)
    c = crc_check(head) if crc is None else crc
    if not 0 <= c <= 0xFF:
        raise ProtocolError(f"suit frame CRC8 must be one byte, got {c}")
    return head + bytes((c, END))


class SuitFrameDecoder:
    """Incremental suit-frame decoder that resynchronises on 0xFD.

    Counters: ``frames`` (returned), ``framing_errors`` (a 0xFD that did not
    start a well-formed frame, or a datagram ending inside a frame),
    ``crc_errors`` (only with ``crc_check``), ``skipped_bytes`` (bytes not
    part of any returned frame), ``by_type`` (frames per type name).
    """

    COUNTERS = ("frames", "framing_errors", "crc_errors", "skipped_bytes")

    def __init__(
        self,
        crc_check: CrcCheck | None = None,
        payload_lengths: Mapping[int, int] | None = None,
        max_frame_bytes: int = MAX_FRAME_BYTES,
        name: str = "suit stream",
    ) -> None:
        self.crc_check = crc_check
        self.payload_lengths = dict(DEFAULT_PAYLOAD_LENGTHS if payload_lengths is None else payload_lengths)
        self.max_frame_bytes = max_frame_bytes
        self.name = name
        self.frames = 0
        self.framing_errors = 0
        self.crc_errors = 0
        self.skipped_bytes = 0
        self.by_type: dict[str, int] = {}
        self.last_error: ProtocolError | None = None
        self._buf = bytearray()
        self._start = 0  # stream offset of _buf[0]
        self._last_warning = -1e9

    @property
    def counters(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in self.COUNTERS}

    def feed(self, chunk: bytes | bytearray | memoryview, final: bool = False) -> list[SuitFrame]:
        """Add bytes; return the frames completed.

        ``final``: the data ends on a frame boundary (a datagram, a bulk
        transfer), so a 0xFE as the last byte may close a frame.

        Linear in the bytes held: the frame ends a variable-length frame may
        have are indexed once per call (:class:`_Ends`), so each candidate
        start costs a lookup, not a scan with a CRC per possible end.
        """
        self._buf += chunk
        out: list[SuitFrame] = []
        buf = self._buf
        size = len(buf)
        ends: _Ends | None = None
        p = 0  # the candidate frame start; bytes before it are consumed
        while True:
            i = buf.find(START, p)
            if i < 0:
                self._skip(size - p)
                p = size
                break
            if i > p:
                self._skip(i - p)
                p = i
            if size - p < MIN_FRAME_BYTES:
                break
            length = self.payload_lengths.get(buf[p + 1])
            if length is not None:
                n = HEADER_BYTES + length + 2
                if size - p < n:
                    break
                if buf[p + n - 1] != END:
                    self._fault(
                        ProtocolError(
                            f"{FRAME_TYPES.get(buf[p + 1], hex(buf[p + 1]))} frame of {n} bytes does not end in 0xFE (found 0x{buf[p + n - 1]:02X})",
                            self._start,
                        ),
                        "framing_errors",
                    )
                    self._skip(1)
                    p += 1
                    continue
                if not self._emit(bytes(buf[p : p + n]), out):
                    self._skip(n)
                else:
                    self._consume(n)
                p += n
                continue
            if ends is None:
                ends = _Ends(bytes(buf), self.crc_check)
            end = ends.frame_end(p, self.max_frame_bytes, final)
            if end is None:  # need more data
                if size - p > self.max_frame_bytes:
                    self._fault(ProtocolError(f"no frame end within {self.max_frame_bytes} bytes of 0xFD", self._start), "framing_errors")
                    self._skip(1)
                    p += 1
                    continue
                break
            if end < 0:  # no valid end possible in what is buffered and data is final
                self._fault(ProtocolError("0xFD starts no well-formed frame", self._start), "framing_errors")
                self._skip(1)
                p += 1
                continue
            self._emit(bytes(buf[p : p + end]), out)
            self._consume(end)
            p += end
        del buf[:p]
        return out

    def end_datagram(self) -> list[SuitFrame]:
        """After a datagram: bytes still buffered are a truncated frame; count and drop them."""
        if self._buf:
            self._fault(ProtocolError(f"datagram ends inside a frame ({len(self._buf)} bytes)", self._start), "framing_errors")
            self._skip(len(self._buf))
            self._buf.clear()
        return []

    def feed_datagram(self, data: bytes | bytearray | memoryview) -> list[SuitFrame]:
        """Decode one datagram (frames never span datagrams)."""
        return self.feed(data, final=True) + self.end_datagram()

    # -- internals -------------------------------------------------------

    def _emit(self, raw: bytes, out: list[SuitFrame]) -> bool:
        crc = raw[-2]
        ok: bool | None = None
        if self.crc_check is not None:
            want = self.crc_check(raw[:-2])
            ok = want == crc
            if not ok:
                self._fault(ProtocolError(f"CRC8 mismatch: frame says 0x{crc:02X}, check gives 0x{want:02X}", self._start), "crc_errors")
                return False
        frame = SuitFrame(raw[1], raw[2], raw[3], raw[4], raw[5:-2], crc, ok, raw)
        out.append(frame)
        self.frames += 1
        self.by_type[frame.type_name] = self.by_type.get(frame.type_name, 0) + 1
        return True

    def _consume(self, n: int) -> None:
        """Count ``n`` bytes as read (the caller drops them from the buffer)."""
        self._start += n

    def _skip(self, n: int) -> None:
        self.skipped_bytes += n
        self._consume(n)

    def _fault(self, err: ProtocolError, counter: str) -> None:
        setattr(self, counter, getattr(self, counter) + 1)
        self.last_error = err
        now = time.monotonic()
        if now - self._last_warning >= 5.0:
            self._last_warning = now
            log.warning("%s: %s [counters: %s]", self.name, err, self.counters)
        else:
            log.debug("%s: %s", self.name, err)


class _Ends:
    """Where the variable-length frames starting in one buffer can end (what ``SuitFrameDecoder.feed`` searches).

    A frame starting at ``p`` ends at the first 0xFE at ``j`` (``p + 6 <=
    j < p + max_frame_bytes``) that is followed by 0xFD, or is the buffer's
    last byte, and (with a CRC check) whose preceding byte is the CRC of
    ``buf[p:j - 1]``. The 0xFE-0xFD pairs are listed once; with a
    :class:`~axisbridge.protocols.crc.Crc8` they are grouped by the CRC key
    of their span end (:meth:`~axisbridge.protocols.crc.Crc8.span_keys`), so
    the first matching end of any start is one bisection. Any other CRC
    callable is called per candidate end (at most ``max_frame_bytes / 2`` per start).
    """

    def __init__(self, buf: bytes, crc_check: CrcCheck | None) -> None:
        self.buf = buf
        self.crc_check = crc_check
        size = len(buf)
        arr = np.frombuffer(buf, dtype=np.uint8)
        pairs = np.flatnonzero((arr[:-1] == END) & (arr[1:] == START)) if size > 1 else np.zeros(0, dtype=np.intp)
        self.last_end = size - 1 if size and buf[-1] == END else -1
        self.start_keys: np.ndarray | None = None
        self.end_keys: np.ndarray | None = None
        self.groups: dict[int, list[int]] = {}
        self.pairs: list[int] = pairs.tolist()
        if isinstance(crc_check, Crc8) and size > 1:
            self.start_keys, self.end_keys = crc_check.span_keys(buf)
            keys = self.end_keys[pairs - 1]  # the CRC byte sits just before the 0xFE
            keep = keys >= 0
            pairs, keys = pairs[keep], keys[keep]
            order = np.argsort(keys, kind="stable")
            for key, group in zip(*_split_sorted(keys[order], pairs[order])):
                self.groups[key] = group

    def frame_end(self, p: int, max_frame_bytes: int, final: bool) -> int | None:
        """Length of the frame at ``p``; None to wait for more data; -1 when none can fit the buffered final data."""
        size = len(self.buf)
        lo = p + MIN_FRAME_BYTES - 1  # the first possible 0xFE
        hi = min(size, p + max_frame_bytes)  # 0xFE positions searched: lo <= j < hi
        crc = self.crc_check
        if crc is None or self.start_keys is None:
            candidates = self.pairs
        else:
            candidates = self.groups.get(int(self.start_keys[p]), [])
        k = bisect_left(candidates, lo)
        if crc is not None and self.start_keys is None:  # a plain callable: try each candidate in turn
            while k < len(candidates) and candidates[k] < hi:
                j = candidates[k]
                if crc(self.buf[p : j - 1]) == self.buf[j - 1]:
                    return j + 1 - p
                k += 1
        elif k < len(candidates) and candidates[k] < hi:
            return candidates[k] + 1 - p
        j = self.last_end
        if lo <= j < hi:
            if not final:
                return None
            if self._crc_matches(p, j):
                return j + 1 - p
        if final and size - p <= max_frame_bytes:
            return -1
        return None

    def _crc_matches(self, p: int, j: int) -> bool:
        """Is the byte before the 0xFE at ``j`` the CRC of ``buf[p:j - 1]``?"""
        crc = self.crc_check
        if crc is None:
            return True
        if self.start_keys is not None and self.end_keys is not None:
            return bool(self.end_keys[j - 1] == self.start_keys[p])
        return crc(self.buf[p : j - 1]) == self.buf[j - 1]


def _split_sorted(keys: np.ndarray, values: np.ndarray) -> tuple[list[int], list[list[int]]]:
    """Group ``values`` by ``keys`` (sorted, the values in order within a key): (distinct keys, value lists)."""
    if keys.size == 0:
        return [], []
    cuts = np.flatnonzero(np.diff(keys)) + 1
    return [int(keys[0]), *keys[cuts].tolist()], [g.tolist() for g in np.split(values, cuts)]
