"""The file an MCAP recording is written to, and how it is closed when a write fails.

:class:`RecordFile` is the stream the ``mcap`` writer writes to: unbuffered,
each of the writer's writes (whole records) handed to the OS at once, and it
knows where the last complete write ended, a record boundary. :func:`seal`
closes a recording whose write failed (a full disk, a file size limit): it
cuts the file back to that boundary, the end of its last whole chunk, and
appends a data end record, a summary (channels, statistics, chunk indexes)
and the footer, so the file is a complete MCAP of everything written before
the fault. The room it has is what the cut freed (the partly written chunk):
when the summary does not fit it leaves out the chunk indexes, then the whole
summary, and when not even a footer fits it leaves the file ending at the
chunk (a recording cut short, which the reader reads up to there).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Sequence
from typing import IO, NamedTuple

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, DataEnd, Footer, Header, Statistics, SummaryOffset

from axisbridge.formats import _mcap_scan as scan
from axisbridge.formats._files import exists_error

__all__ = ["RecordFile", "Sealed", "seal"]

_MESSAGE_INDEX_ENTRY = 16  # log time, offset


class RecordFile:
    """An output file for :class:`mcap.writer.Writer`: unbuffered writes, the offset of the last complete one.

    ``overwrite`` False creates the file exclusively (``O_EXCL``, as ``"xb"``):
    :class:`~axisbridge.errors.OutputExistsError` if it exists. Other
    :class:`OSError` of the open are raised as they are.
    """

    def __init__(self, path: str, overwrite: bool) -> None:
        self.path = path
        flags = os.O_WRONLY | os.O_CREAT | getattr(os, "O_BINARY", 0) | getattr(os, "O_CLOEXEC", 0)
        try:
            self._fd = os.open(path, flags | (os.O_TRUNC if overwrite else os.O_EXCL), 0o666)
        except FileExistsError:
            raise exists_error(path) from None
        self.pos = 0  # bytes written by complete writes: always a record boundary
        self.error: OSError | None = None

    @property
    def closed(self) -> bool:
        return self._fd < 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        """Write all of ``data``; after a failed write every later one raises the same error."""
        if self.error is not None:
            raise self.error
        view = memoryview(data)
        done = 0
        try:
            while done < len(view):
                done += os.write(self._fd, view[done:])
        except OSError as err:
            self.error = err
            raise
        self.pos += done
        return done

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        """Nothing to do: every write went to the OS."""

    def close(self) -> None:
        if self._fd >= 0:
            fd, self._fd = self._fd, -1
            os.close(fd)

    def _rewrite_tail(self, at: int, tail: bytes) -> None:
        """Cut the file to ``at`` bytes and append ``tail``; raises OSError (the file then ends at ``at``)."""
        os.ftruncate(self._fd, at)
        os.lseek(self._fd, at, os.SEEK_SET)
        done = 0
        try:
            while done < len(tail):
                done += os.write(self._fd, tail[done:])
        except OSError:
            os.ftruncate(self._fd, at)
            raise


class Sealed(NamedTuple):
    """What :func:`seal` left: the messages and chunks the file holds and how it ends.

    ``ending``: ``summary`` (complete), ``short summary`` (channels and
    statistics, no chunk indexes), ``footer`` (no summary) or ``cut`` (no
    footer: read as a recording cut short).
    """

    messages: int
    chunks: int
    ending: str

    def describe(self) -> str:
        return {
            "summary": "closed with its summary",
            "short summary": "closed with a summary of its channels and statistics (no room for its chunk indexes)",
            "footer": "closed with a footer but no summary (no room for one)",
            "cut": "left ending at its last whole chunk (no room for a footer: read as cut short)",
        }[self.ending]


def seal(out: RecordFile, channels: Sequence[Channel]) -> Sealed:
    """Close ``out`` after a failed write: cut back to its last whole write, append a summary and the footer.

    ``channels`` are those the writer registered (the summary repeats them,
    so a reader knows every topic). Never raises for a write that fails: it
    falls back to less (see the module notes); the file is closed.
    """
    try:
        with open(out.path, "rb") as f:
            data_end, indexes, stats = _index(f, out.pos)
        stats.channel_count = len(channels)
        cut_at, head = data_end, b""
        if data_end <= len(scan.MAGIC):  # not even the header record is whole: start the file again
            cut_at, head = 0, scan.MAGIC + _record_bytes(Header(profile="", library="axisbridge"))
        start = cut_at + len(head)
        attempts = [
            ("summary", _tail(start, channels, stats, indexes)),
            ("short summary", _tail(start, channels, stats, [])),
            ("footer", _tail(start, [], None, [])),
        ]
        for ending, tail in attempts:
            try:
                out._rewrite_tail(cut_at, head + tail)
            except OSError:
                continue
            return Sealed(stats.message_count, stats.chunk_count, ending)
        return Sealed(stats.message_count, stats.chunk_count, "cut")
    finally:
        out.close()


def _index(f: IO[bytes], end: int) -> tuple[int, list[ChunkIndex], Statistics]:
    """Chunk indexes and statistics of the records in ``[8, end)`` (the writer's own), and where its data section ends."""
    stats = Statistics(
        message_count=0,
        schema_count=0,
        channel_count=0,
        attachment_count=0,
        metadata_count=0,
        chunk_count=0,
        message_start_time=0,
        message_end_time=0,
        channel_message_counts={},
    )
    indexes: list[ChunkIndex] = []
    unindexed: tuple[int, scan.ChunkHead] | None = None  # the last chunk, until its message indexes follow
    at = len(scan.MAGIC)
    while at + scan.HEAD.size <= end:
        f.seek(at)
        opcode, length = scan.HEAD.unpack(f.read(scan.HEAD.size))
        if at + scan.HEAD.size + length > end or opcode == Opcode.DATA_END or opcode in scan.SUMMARY_OPCODES:
            break
        if opcode == Opcode.CHUNK:
            body = f.read(min(length, 64))
            head = scan.chunk_head(body, length)
            if head is None:
                break
            start_ns, end_ns = struct.unpack_from("<QQ", body)
            if unindexed is not None:
                _count_chunk(f, *unindexed, stats)
            unindexed = (at, head)
            _add_times(stats, start_ns, end_ns)
            stats.chunk_count += 1
            indexes.append(
                ChunkIndex(
                    message_start_time=start_ns,
                    message_end_time=end_ns,
                    chunk_start_offset=at,
                    chunk_length=scan.HEAD.size + length,
                    message_index_offsets={},
                    message_index_length=0,
                    compression=head.compression,
                    compressed_size=head.records_length,
                    uncompressed_size=head.size,
                )
            )
        elif opcode == Opcode.MESSAGE_INDEX and indexes:
            channel_id, n = struct.unpack("<HI", f.read(6))
            indexes[-1].message_index_offsets[channel_id] = at
            indexes[-1].message_index_length += scan.HEAD.size + length
            _count(stats, channel_id, n // _MESSAGE_INDEX_ENTRY)
            unindexed = None
        at += scan.HEAD.size + length
    if unindexed is not None:  # a chunk written whole whose message indexes were not
        _count_chunk(f, *unindexed, stats)
    return at, indexes, stats


def _count(stats: Statistics, channel_id: int, n: int) -> None:
    stats.channel_message_counts[channel_id] = stats.channel_message_counts.get(channel_id, 0) + n
    stats.message_count += n


def _add_times(stats: Statistics, start_ns: int, end_ns: int) -> None:
    first = stats.chunk_count == 0
    stats.message_start_time = start_ns if first else min(stats.message_start_time, start_ns)
    stats.message_end_time = end_ns if first else max(stats.message_end_time, end_ns)


def _count_chunk(f: IO[bytes], at: int, head: scan.ChunkHead, stats: Statistics) -> None:
    """Count the messages of the chunk at ``at`` by reading it (its message indexes are missing)."""
    f.seek(at + scan.HEAD.size + head.records_at)
    try:
        records = scan.chunk_records(scan.chunk_data(head, f.read(head.records_length)), at)
    except scan.Bad:
        return
    for r in records:
        if isinstance(r, scan.Message):
            _count(stats, r.channel_id, 1)


def _record_bytes(record: DataEnd | Footer | Header) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return _built(builder)


def _built(builder: RecordBuilder) -> bytes:
    """The bytes a record builder holds (the mcap package's builder is untyped)."""
    out: bytes = builder.end()  # type: ignore[no-untyped-call]
    return out


def _tail(data_end: int, channels: Sequence[Channel], stats: Statistics | None, indexes: Sequence[ChunkIndex]) -> bytes:
    """A data end record at ``data_end``, the summary (none without ``stats``), the footer and the magic."""
    data_end_record = _record_bytes(DataEnd(0))
    summary_start = data_end + len(data_end_record)
    summary = RecordBuilder()
    offsets: list[SummaryOffset] = []
    if stats is not None:
        groups: list[tuple[int, Sequence[Channel | Statistics | ChunkIndex]]] = [
            (Opcode.CHANNEL, channels),
            (Opcode.STATISTICS, [stats]),
            (Opcode.CHUNK_INDEX, indexes),
        ]
        for opcode, group in groups:
            start = summary.count
            for record in group:
                record.write(summary)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start, group_length=summary.count - start))
    offset_start = summary_start + summary.count if offsets else 0
    for offset in offsets:
        offset.write(summary)
    body = _built(summary)
    footer_start = summary_start if body else 0
    crc = scan.summary_crc(body, footer_start, offset_start)
    footer = _record_bytes(Footer(summary_start=footer_start, summary_offset_start=offset_start, summary_crc=crc))
    tail: bytes = data_end_record + body + footer + scan.MAGIC
    return tail
