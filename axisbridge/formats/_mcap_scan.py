"""Bounded, damage-tolerant walking of MCAP records: the low level of :class:`axisbridge.formats.mcap.RecordingReader`.

Every length read from the file is checked against what is left of the file
(or of the chunk) before anything is read or allocated, and a chunk is
decompressed only up to the size its header gives, at most
:data:`MAX_CHUNK_BYTES`. A record whose fields do not add up to its length is
damaged: :func:`resync` finds the next record that does (a chunk, a message
index, the data end), so one damaged byte costs its chunk, not the rest of the
file. :func:`walk` turns a file into events in file order: the channels and
messages of every chunk that is whole (its CRC checks), the damaged spans it
skipped, and where a file cut short ends.
"""

from __future__ import annotations

import re
import struct
import zlib
from collections.abc import Iterator
from typing import IO, NamedTuple

from mcap.opcode import Opcode

__all__ = [
    "MAGIC",
    "MAX_CHUNK_BYTES",
    "SUMMARY_OPCODES",
    "HEAD",
    "Channel",
    "Message",
    "Damage",
    "Skipped",
    "Cut",
    "Bad",
    "ChunkHead",
    "chunk_head",
    "chunk_data",
    "chunk_records",
    "data_section",
    "summary_crc",
    "walk",
    "resync",
]

MAGIC = b"\x89MCAP0\r\n"
#: the largest chunk (uncompressed, bytes) that is read; the project's writers close theirs at 1 MiB
MAX_CHUNK_BYTES = 64 << 20
#: the largest record other than a chunk that is read (a message outside chunks, a channel, a schema)
MAX_RECORD_BYTES = 16 << 20
#: the largest summary section whose channels are read
MAX_SUMMARY_BYTES = 64 << 20
#: how far from the end a summary is looked for when the footer does not say where it is
_SUMMARY_SEARCH_BYTES = 4 << 20

HEAD = struct.Struct("<BQ")  # opcode, length of the body that follows
_CHUNK_FIXED = struct.Struct("<QQQII")  # message start time, end time, uncompressed size, uncompressed crc, compression length
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_MESSAGE_FIXED = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_FOOTER = struct.Struct("<QQI")  # summary start, summary offset start, summary crc
_DATA_END_HEAD = HEAD.pack(Opcode.DATA_END, 4)
_COMPRESSIONS = (b"", b"zstd", b"lz4")
#: bytes of a chunk record that :func:`chunk_head` needs: its head and its longest compression name
_CHUNK_PREFIX = HEAD.size + _CHUNK_FIXED.size + 4 + 8
_SYNC = re.compile(rb"[\x06\x07\x0f]")  # the opcodes resync looks for: chunk, message index, data end
_WINDOW = 1 << 20

#: records that only the summary section holds: the data section is over when one comes
SUMMARY_OPCODES = frozenset(
    {Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX, Opcode.STATISTICS, Opcode.METADATA_INDEX, Opcode.SUMMARY_OFFSET, Opcode.FOOTER}
)


class Channel(NamedTuple):
    """A channel record: which topic a channel id carries (``offset``: the record's, or its chunk's, byte offset)."""

    offset: int
    id: int
    topic: str
    encoding: str


class Message(NamedTuple):
    """A message record (``offset``: its chunk's byte offset, or its own outside chunks)."""

    offset: int
    channel_id: int
    log_time: int
    data: bytes


class Damage(NamedTuple):
    """Bytes ``offset`` to ``end`` were skipped: a damaged chunk (``chunk``) or records that do not parse."""

    offset: int
    end: int
    chunk: bool
    reason: str


class Skipped(NamedTuple):
    """A whole record that is not damaged but is not read (an unknown opcode)."""

    offset: int
    reason: str


class Cut(NamedTuple):
    """The file ends at ``offset`` without closing its data section: a recording cut short (or still being written)."""

    offset: int


Event = Channel | Message | Damage | Skipped | Cut


class ChunkHead(NamedTuple):
    size: int  # uncompressed bytes
    crc: int  # CRC-32 of the uncompressed records, 0 when the writer gave none
    compression: str
    records_at: int  # where the compressed records start in the record body
    records_length: int


class Bad(Exception):
    """A record or chunk that is damaged, with the reason (internal: :func:`walk` turns it into a :class:`Damage`)."""


def chunk_head(body: bytes | memoryview, length: int) -> ChunkHead | None:
    """The fields of a chunk record whose body (of ``length`` bytes) starts with ``body``; None when they do not add up."""
    if len(body) < _CHUNK_FIXED.size:
        return None
    _start, _end, size, crc, clen = _CHUNK_FIXED.unpack_from(body)
    at = _CHUNK_FIXED.size
    if clen > 4 or len(body) < at + clen + 8:
        return None
    compression = bytes(body[at : at + clen])
    if compression not in _COMPRESSIONS:
        return None
    (records_length,) = _U64.unpack_from(body, at + clen)
    if length != at + clen + 8 + records_length:
        return None
    return ChunkHead(size, crc, compression.decode("ascii"), at + clen + 8, records_length)


def chunk_data(head: ChunkHead, records: bytes | memoryview) -> bytes:
    """The uncompressed records of a chunk, checked against its size and CRC; raises :class:`Bad` saying why not."""
    if head.size > MAX_CHUNK_BYTES:
        raise Bad(f"a chunk of {head.size} bytes uncompressed (more than the {MAX_CHUNK_BYTES} read)")
    if head.compression == "":
        data = bytes(records)
    elif head.compression == "zstd":
        data = _unzstd(records, head.size)
    else:
        data = _unlz4(records, head.size)
    if len(data) != head.size:
        raise Bad(f"decompressed to {len(data)} bytes, its header says {head.size}")
    if head.crc and zlib.crc32(data) != head.crc:
        raise Bad("CRC mismatch")
    return data


def _unzstd(records: bytes | memoryview, size: int) -> bytes:
    import zstandard

    if size == 0:
        return b""
    try:
        declared = zstandard.get_frame_parameters(records).content_size
        if declared not in (size, zstandard.CONTENTSIZE_UNKNOWN):  # zstd would allocate what the frame declares
            raise Bad(f"its zstd frame declares {declared} bytes, its header {size}")
        return zstandard.ZstdDecompressor().decompress(records, max_output_size=size)
    except zstandard.ZstdError as err:
        raise Bad(f"zstd: {err}") from None


def _unlz4(records: bytes | memoryview, size: int) -> bytes:
    try:
        import lz4.frame  # type: ignore[import-not-found, import-untyped, unused-ignore]
    except ImportError:
        raise Bad("lz4 compressed (install the lz4 package to read it)") from None
    try:
        out: bytes = lz4.frame.LZ4FrameDecompressor().decompress(bytes(records), max_length=size)
    except RuntimeError as err:
        raise Bad(f"lz4: {err}") from None
    return out


def _string(body: bytes | memoryview, at: int) -> tuple[str, int]:
    """A length-prefixed UTF-8 string at ``at`` and the offset after it; raises :class:`Bad`."""
    if len(body) - at < 4:
        raise Bad("a string's length is cut short")
    (n,) = _U32.unpack_from(body, at)
    at += 4
    if n > len(body) - at:
        raise Bad("a string runs past its record")
    try:
        return bytes(body[at : at + n]).decode("utf-8"), at + n
    except UnicodeDecodeError:
        raise Bad("a string that is not UTF-8") from None


def _skip_bytes(body: bytes | memoryview, at: int, width: struct.Struct) -> int:
    """The offset after a ``width``-length-prefixed byte field at ``at``; raises :class:`Bad`."""
    if len(body) - at < width.size:
        raise Bad("a field's length is cut short")
    (n,) = width.unpack_from(body, at)
    at += width.size
    if n > len(body) - at:
        raise Bad("a field runs past its record")
    end: int = at + n
    return end


def parse_channel(body: bytes | memoryview, offset: int) -> Channel:
    if len(body) < 4:
        raise Bad("a channel record too short")
    (cid,) = _U16.unpack_from(body, 0)
    topic, at = _string(body, 4)
    encoding, at = _string(body, at)
    if _skip_bytes(body, at, _U32) != len(body):
        raise Bad("a channel record whose fields do not add up to its length")
    return Channel(offset, cid, topic, encoding)


def parse_message(body: bytes | memoryview, offset: int) -> Message:
    if len(body) < _MESSAGE_FIXED.size:
        raise Bad("a message record too short")
    cid, _seq, log_time, _pub = _MESSAGE_FIXED.unpack_from(body)
    return Message(offset, cid, log_time, bytes(body[_MESSAGE_FIXED.size :]))


def _check_schema(body: bytes | memoryview) -> None:
    if len(body) < 2:
        raise Bad("a schema record too short")
    _name, at = _string(body, 2)
    _encoding, at = _string(body, at)
    if _skip_bytes(body, at, _U32) != len(body):
        raise Bad("a schema record whose fields do not add up to its length")


def _check_header(body: bytes | memoryview) -> None:
    _profile, at = _string(body, 0)
    _library, at = _string(body, at)
    if at != len(body):
        raise Bad("a header record whose fields do not add up to its length")


def _message_index_ok(body: bytes | memoryview, length: int) -> bool:
    if length < 6 or len(body) < 6:
        return False
    (n,) = _U32.unpack_from(body, 2)
    ok: bool = length == 6 + n and n % 16 == 0
    return ok


def _summary_record_ok(opcode: int, body: bytes, length: int) -> bool:
    """Whether the fields of a summary section record (its body's first bytes ``body``) add up to its ``length``."""
    try:
        if opcode == Opcode.FOOTER:
            return length == _FOOTER.size
        if opcode == Opcode.SUMMARY_OFFSET:
            return length == 17
        if opcode == Opcode.STATISTICS:
            return len(body) >= 46 and length == 46 + _U32.unpack_from(body, 42)[0]
        if opcode == Opcode.CHUNK_INDEX:
            at = _skip_bytes(body, 32, _U32) + 8
            _compression, at = _string(body, at)
            return length == at + 16
        if opcode == Opcode.ATTACHMENT_INDEX:
            _name, at = _string(body, 40)
            _media, at = _string(body, at)
            return length == at
        _name, at = _string(body, 16)  # metadata index
        return length == at
    except Bad:
        return False


def chunk_records(data: bytes, offset: int) -> list[Channel | Message]:
    """The channel and message records of a chunk's uncompressed ``data`` (``offset``: the chunk's); raises :class:`Bad`."""
    out: list[Channel | Message] = []
    view = memoryview(data)
    at, n = 0, len(data)
    while at < n:
        if n - at < HEAD.size:
            raise Bad(f"a record head cut short at byte {at} of its records")
        opcode, length = HEAD.unpack_from(data, at)
        body_at = at + HEAD.size
        if length > n - body_at:
            raise Bad(f"a record at byte {at} of its records runs past them")
        body = view[body_at : body_at + length]
        if opcode == Opcode.MESSAGE:
            out.append(parse_message(body, offset))
        elif opcode == Opcode.CHANNEL:
            out.append(parse_channel(body, offset))
        elif opcode == Opcode.SCHEMA:
            _check_schema(body)
        at = body_at + length
    return out


def data_section(f: IO[bytes], size: int) -> tuple[int, list[Channel]]:
    """Where the data section of a file of ``size`` bytes ends, and the channels its summary repeats.

    From the footer, when it checks out: the magic after it, its summary's
    CRC (or, when it has none, a data end record just before the summary).
    Otherwise the data section runs to the end of the file, and the channels
    are those of a summary that its CRC finds after one of the file's last
    data end records (a span lost or doubled moved it); none without one.
    """
    footer = _footer(f, size)
    if footer is None:
        return size, []
    found = _footer_section(f, *footer)
    return found if found is not None else (size, _moved_summary_channels(f, *footer))


def _footer(f: IO[bytes], size: int) -> tuple[int, int, int, int, bool] | None:
    """The footer record at the end of the file: its offset, summary start, summary offset start, CRC, and whether the magic follows."""
    tail_size = HEAD.size + _FOOTER.size + len(MAGIC)
    footer_at = size - tail_size
    if footer_at < len(MAGIC):
        return None
    f.seek(footer_at)
    tail = f.read(tail_size)
    if len(tail) != tail_size or tail[: HEAD.size] != HEAD.pack(Opcode.FOOTER, _FOOTER.size):
        return None
    summary_start, offset_start, crc = _FOOTER.unpack_from(tail, HEAD.size)
    return footer_at, summary_start, offset_start, crc, tail[-len(MAGIC) :] == MAGIC


def summary_crc(summary: bytes, summary_start: int, offset_start: int) -> int:
    """The footer's CRC of a summary section and the footer's two offsets (MCAP's ``summary_crc``)."""
    return zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, _FOOTER.size, summary_start, offset_start), zlib.crc32(summary))


def _footer_section(
    f: IO[bytes], footer_at: int, summary_start: int, offset_start: int, crc: int, magic: bool
) -> tuple[int, list[Channel]] | None:
    end = summary_start or footer_at
    if not magic or not len(MAGIC) + HEAD.size <= end <= footer_at:
        return None
    channels: list[Channel] = []
    if summary_start and footer_at - summary_start <= MAX_SUMMARY_BYTES:
        f.seek(summary_start)
        summary = f.read(footer_at - summary_start)
        if crc and summary_crc(summary, summary_start, offset_start) != crc:
            return None
        try:
            channels = _summary_channels(summary, summary_start)
        except Bad:
            if crc:
                return None  # a summary whose CRC checks but does not parse: trust none of it
            channels = []
    elif crc and summary_start:
        return None  # too large to check: trust it no more than a file without a footer
    if not (crc and summary_start):  # nothing checked the footer's offsets: a data end must stand where they point
        f.seek(end - 13)
        if f.read(HEAD.size) != _DATA_END_HEAD:
            return None
    return end, channels


def _moved_summary_channels(
    f: IO[bytes], footer_at: int, summary_start: int, offset_start: int, crc: int, _magic: bool, tries: int = 4
) -> list[Channel]:
    """The channels of a summary the footer's offset misses but its CRC confirms, after one of the last data end records."""
    if not crc:
        return []  # nothing could tell a summary from records that only look like one
    start = max(len(MAGIC), footer_at - _SUMMARY_SEARCH_BYTES)
    f.seek(start)
    tail = f.read(footer_at - start)
    at = len(tail)
    for _ in range(tries):
        at = tail.rfind(_DATA_END_HEAD, 0, at)
        if at < 0:
            return []
        found = start + at + 13
        summary = tail[at + 13 :]
        # the CRC covers the footer's offsets as they were written: the old ones (the file moved) or the found one (damaged)
        if crc in (summary_crc(summary, summary_start, offset_start), summary_crc(summary, found, offset_start)):
            try:
                return _summary_channels(summary, found)
            except Bad:
                return []
    return []


def _summary_channels(summary: bytes, offset: int) -> list[Channel]:
    """The channel records of a summary section; raises :class:`Bad`."""
    out: list[Channel] = []
    view = memoryview(summary)
    at = 0
    while at < len(summary):
        if len(summary) - at < HEAD.size:
            raise Bad("a summary record head cut short")
        opcode, length = HEAD.unpack_from(summary, at)
        if length > len(summary) - at - HEAD.size:
            raise Bad("a summary record runs past the summary")
        if opcode == Opcode.CHANNEL:
            out.append(parse_channel(view[at + HEAD.size : at + HEAD.size + length], offset + at))
        at += HEAD.size + length
    return out


def _sync_at(f: IO[bytes], buf: bytes, i: int, at: int, limit: int) -> bool:
    """Whether a chunk, message index or data end record whose fields add up starts at ``at`` (``buf[i]``)."""
    head = buf[i : i + _CHUNK_PREFIX]
    if len(head) < _CHUNK_PREFIX and at + len(head) < limit:
        f.seek(at)
        head = f.read(min(_CHUNK_PREFIX, limit - at))
    if len(head) < HEAD.size:
        return False
    opcode, length = HEAD.unpack_from(head)
    if length > limit - at - HEAD.size:
        return False
    if opcode == Opcode.CHUNK:
        return chunk_head(head[HEAD.size :], length) is not None
    if opcode == Opcode.MESSAGE_INDEX:
        return _message_index_ok(head[HEAD.size :], length)
    ok: bool = length == 4  # data end
    return ok


def resync(f: IO[bytes], start: int, limit: int) -> int | None:
    """The offset of the first record at or after ``start`` that :func:`_sync_at` accepts, before ``limit``; None if none."""
    at = start
    while at + HEAD.size <= limit:
        f.seek(at)
        buf = f.read(min(_WINDOW + _CHUNK_PREFIX, limit - at))
        stop = min(_WINDOW, len(buf))
        for m in _SYNC.finditer(buf, 0, stop):
            if _sync_at(f, buf, m.start(), at + m.start(), limit):
                return at + m.start()
        at += stop
    return None


def walk(f: IO[bytes], size: int, limit: int) -> Iterator[Event]:
    """The events of the data section ``[8, limit)`` of a file of ``size`` bytes, in file order.

    ``limit < size`` when a footer marked the end of the data section
    (:func:`data_section`); otherwise a file that ends before its data end
    record ends in a :class:`Cut`.
    """
    closed = limit < size  # a footer says where the data ends: a short end there is damage, not a cut
    at = len(MAGIC)
    # one past the start of the last record, unless a CRC confirmed its length: a resync starts there, as a record
    # whose fields add up may still have the wrong length (a span lost inside it), and small records cost little to rescan
    rewind: int | None = None
    unchunked: set[int] = set()  # channels declared outside chunks: messages outside chunks may use them
    while True:
        if at + HEAD.size > limit:
            if at < limit and closed:
                yield Damage(at, limit, False, "a record head cut short")
            elif not closed:
                yield Cut(at)
            return
        f.seek(at)
        head = f.read(HEAD.size)
        if len(head) < HEAD.size:  # the file shrank while being read
            yield Cut(at)
            return
        opcode, length = HEAD.unpack(head)
        end = at + HEAD.size + length
        reason: str | None = None
        if length > limit - at - HEAD.size:
            reason = "a record longer than the rest of the file"
        elif opcode == Opcode.CHUNK:
            prefix = f.read(min(length, _CHUNK_PREFIX))
            chunk = chunk_head(prefix, length)
            if chunk is None:
                reason = "a chunk record whose fields do not add up to its length"
            else:
                # a chunk whose content is damaged may have a damaged length too (a span lost or doubled inside it):
                # when the record after it does not parse, look for the next one from inside this chunk
                rewind = at + 1
                if chunk.size > MAX_CHUNK_BYTES or length > MAX_CHUNK_BYTES + _CHUNK_PREFIX:
                    yield Damage(at, end, True, f"a chunk of {chunk.size} bytes uncompressed (more than the {MAX_CHUNK_BYTES} read)")
                else:
                    f.seek(at + HEAD.size + chunk.records_at)
                    records = f.read(chunk.records_length)
                    try:
                        events = chunk_records(chunk_data(chunk, records), at)
                    except Bad as err:
                        yield Damage(at, end, True, str(err))
                    else:
                        rewind = None  # its CRC (or its decompression) confirmed its length
                        yield from events
                at = end
                continue
        elif opcode == Opcode.MESSAGE_INDEX:
            if _message_index_ok(f.read(min(length, 6)), length):
                rewind = at + 1
                at = end
                continue
            reason = "a message index whose fields do not add up to its length"
        elif opcode == Opcode.DATA_END:
            if length == 4:
                return
            reason = "a data end record of the wrong length"
        elif opcode in SUMMARY_OPCODES:
            if not closed and _summary_record_ok(opcode, f.read(min(length, 1 << 20)), length):
                return  # the summary begins (no data end record before it)
            reason = (
                f"a record of opcode {opcode:#04x} whose fields do not add up to its length"
                if not closed
                else f"a summary record (opcode {opcode:#04x}) in the data section"
            )
        elif opcode in (Opcode.CHANNEL, Opcode.MESSAGE, Opcode.SCHEMA, Opcode.HEADER):
            if length > MAX_RECORD_BYTES:
                reason = f"a record of {length} bytes (more than the {MAX_RECORD_BYTES} read)"
            else:
                body = f.read(length)
                try:
                    if opcode == Opcode.CHANNEL:
                        event: Event | None = parse_channel(body, at)
                    elif opcode == Opcode.MESSAGE:
                        event = parse_message(body, at)
                    elif opcode == Opcode.SCHEMA:
                        event = None
                        _check_schema(body)
                    else:
                        event = None
                        _check_header(body)
                except Bad as err:
                    reason = str(err)
                else:
                    rewind = at + 1
                    if isinstance(event, Channel):
                        unchunked.add(event.id)
                    if isinstance(event, Message) and event.channel_id not in unchunked:
                        # nothing checks a message outside chunks but its channel: one on a channel that only chunks
                        # declare is a damaged record (a message index whose opcode lost a bit), not data
                        yield Skipped(
                            at, f"a message outside chunks on channel {event.channel_id}, which no record outside chunks declares"
                        )
                    elif event is not None:
                        yield event
                    at = end
                    continue
        elif opcode in (Opcode.ATTACHMENT, Opcode.METADATA):
            rewind = at + 1
            at = end
            continue
        elif opcode >= 0x80:  # a private record: legal, but not one this reader knows
            yield Skipped(at, f"a record of opcode {opcode:#04x}, which this reader does not know")
            rewind = at + 1
            at = end
            continue
        else:
            reason = f"no record has opcode {opcode:#04x}"
        # a damaged record, or a damaged length of the record before it (then the next record may start inside
        # that one, before ``at``): go on at the next record whose fields add up
        found = resync(f, at + 1 if rewind is None else rewind, limit)
        rewind = None
        if found is None:
            if not closed and end > limit:
                yield Cut(at)  # the last record is cut short: a recording killed while writing it
            else:
                yield Damage(at, limit, False, reason)
                if not closed:
                    yield Cut(limit)
            return
        if found > at:
            yield Damage(at, found, False, reason)
        at = found
