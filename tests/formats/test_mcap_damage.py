"""Damaged recordings: what is damaged is skipped with a warning naming its byte offset, everything else is read.

The recording is a real one, made by the project's writer (the hub's
payloads of a take, in many chunks, with the summary and the footer), the
same bytes every run so that a failing example replays. Damage is made
to a copy: flipped bytes, length fields set to 2**60, spans deleted or
duplicated, cuts, random bytes. Property tests (hypothesis) assert that a
read yields messages or raises :class:`RecordingError`, never anything
else, and what it yields.
"""

from __future__ import annotations

import io
import logging
import math
import struct
import subprocess
import sys
import tracemalloc
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import pytest
from conftest import make_axis_take
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.records import Message as McapMessage
from mcap.stream_reader import breakup_chunk

import axisbridge as ab
from axisbridge.errors import RecordingError
from axisbridge.formats.mcap import RecordingReader, RecordingWriter, load_mcap, save_mcap
from axisbridge.protocols import payload as pl

PY = sys.executable
FRAMES = 48
_HEAD = struct.Struct("<BQ")
CHUNK, MESSAGE_INDEX, DATA_END = 0x06, 0x07, 0x0F


class Record(NamedTuple):
    offset: int
    opcode: int
    end: int


class Base(NamedTuple):
    path: Path
    data: bytes
    records: list[Record]  # every record of the file, the summary's too
    messages: list[tuple[int, str, bytes, int]]  # chunk offset, topic, payload, log time: what an undamaged read gives

    def __repr__(self) -> str:
        return f"Base({self.path.name}, {len(self.data)} bytes, {len(self.chunks())} chunks)"

    def chunks(self) -> list[Record]:
        return [r for r in self.records if r.opcode == CHUNK]


def _records(data: bytes) -> list[Record]:
    out, at = [], 8
    while at + 9 <= len(data) - 8:
        opcode, length = _HEAD.unpack_from(data, at)
        out.append(Record(at, opcode, at + 9 + length))
        at += 9 + length
    return out


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Base:
    """A recording of FRAMES frames (skeleton, bvh, calc) made by the project's writer, in about 20 chunks; the same bytes every run."""
    folder = tmp_path_factory.mktemp("damage")
    saved = folder / "saved.mcap"
    save_mcap(make_axis_take(n_frames=FRAMES), saved, start_ns=1_700_000_000_000_000_000)
    rec = folder / "rec.mcap"
    with RecordingWriter(rec, flush_interval=math.inf, chunk_size=12_000) as w:  # small chunks, closed by size alone
        for m in RecordingReader(saved):
            w.write_payload(m.topic, m.payload, m.log_time_ns)
    data = rec.read_bytes()
    records = _records(data)
    with rec.open("rb") as f:  # the mcap package's own reader: the topics, and each chunk's messages
        summary = make_reader(f).get_summary()
        assert summary is not None
        topics = {c.id: c.topic for c in summary.channels.values()}
        f.seek(0)
        oracle = [(c.topic, bytes(m.data), m.log_time) for _s, c, m in make_reader(f).iter_messages(log_time_order=False)]
    messages = []
    for r in records:
        if r.opcode == CHUNK:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(data[r.offset + 9 : r.end])))
            messages += [
                (r.offset, topics[m.channel_id], bytes(m.data), m.log_time)
                for m in breakup_chunk(chunk, validate_crc=True)
                if isinstance(m, McapMessage)
            ]
    base = Base(rec, data, records, messages)
    assert [(t, p, lt) for _at, t, p, lt in messages] == oracle
    assert len(base.chunks()) >= 4 and sum(1 for m in base.messages if m[1].startswith("bvh/")) == FRAMES
    return base


def read(path: Path) -> tuple[list[tuple[str, bytes, int]], RecordingReader]:
    reader = RecordingReader(path)
    return [(m.topic, m.payload, m.log_time_ns) for m in reader], reader


def expected(base: Base, spared: Iterator[int] | list[int]) -> list[tuple[str, bytes, int]]:
    keep = set(spared)
    return [(t, p, lt) for at, t, p, lt in base.messages if at in keep]


def is_subsequence(small: list[object], big: list[object]) -> bool:
    it = iter(big)
    return all(any(x == y for y in it) for x in small)


def untouched_chunks(base: Base, start: int, end: int) -> list[int]:
    """Offsets of the chunks with no byte in ``[start, end)``."""
    return [c.offset for c in base.chunks() if c.end <= start or c.offset >= end]


# ------------------------------------------------------------------ what the user meets
def test_a_flipped_byte_costs_its_chunk_in_inspect_replay_and_convert(base: Base, tmp_path: Path) -> None:
    first = base.chunks()[1]  # (the first holds the only skeleton message: without it no frame can be read)
    bad = bytearray(base.data)
    at = first.offset + 9 + 40 + 4 + 6  # the first bytes of its zstd frame
    bad[at] ^= 0x5A
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(bad))
    kept = expected(base, untouched_chunks(base, at, at + 1))
    frames = sum(1 for t, _p, _l in kept if t.startswith("bvh/"))
    assert 0 < frames < FRAMES

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        r = subprocess.run([PY, "-m", "axisbridge", *args], capture_output=True, text=True, timeout=60, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert "Traceback" not in r.stderr
        warnings = [line for line in r.stderr.splitlines() if "WARNING: axisbridge.formats.mcap:" in line]  # the reader's
        assert len(warnings) == 1 and f"damaged chunk at byte {first.offset} skipped" in warnings[0], r.stderr
        return r

    r = run("inspect", str(damaged))
    assert f"frames:     {frames}" in r.stdout
    assert f"damage:     1 damaged chunk and 0 damaged spans skipped ({first.end - first.offset} bytes)" in r.stdout
    r = run("convert", str(damaged), str(tmp_path / "out.bvh"))
    assert f"({frames} frames)" in r.stdout
    assert ab.load(tmp_path / "out.bvh").n_frames == frames
    copy = tmp_path / "copy.mcap"
    run("replay", str(damaged), "--speed", "20", "--sink", f"record:{copy}")
    replayed = {d["frame"]: d["values"].tolist() for d in (pl.decode(p) for t, p, _l in read(copy)[0] if t.startswith("bvh/"))}
    read_back = {d["frame"]: d["values"].tolist() for d in (pl.decode(p) for t, p, _l in kept if t.startswith("bvh/"))}
    assert {f: replayed.get(f) for f in read_back} == read_back  # (a frame whose calc alone survived is solved from it)


def test_huge_lengths_are_not_allocated_and_cost_only_their_chunk(base: Base, tmp_path: Path) -> None:
    chunks = base.chunks()
    for name, field_at in (("record length", 1), ("uncompressed size", 9 + 16)):
        bad = bytearray(base.data)
        struct.pack_into("<Q", bad, chunks[1].offset + field_at, 2**60)
        path = tmp_path / "huge.mcap"
        path.write_bytes(bytes(bad))
        tracemalloc.start()
        got, reader = read(path)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < 32 << 20, (name, peak)
        assert got == expected(base, untouched_chunks(base, chunks[1].offset, chunks[1].offset + 1)), name
        assert reader.damaged == 1, name
    # a chunk whose zstd frame declares 2**40 bytes (zstd allocates what a frame declares), its lengths made to add up
    c = chunks[2]
    body = base.data[c.offset + 9 : c.end]
    frame = body[44:]
    assert body[28:36] == b"\x04\x00\x00\x00zstd" and frame[:4] == b"\x28\xb5\x2f\xfd"
    fhd = frame[4]
    width = {0: 1 if fhd & 0x20 else 0, 1: 2, 2: 4, 3: 8}[fhd >> 6]
    assert fhd & 0x03 == 0  # no dictionary id
    blocks = frame[5 + (0 if fhd & 0x20 else 1) + width :]
    forged = frame[:4] + bytes([(fhd & 0x04) | 0xE0]) + struct.pack("<Q", 2**40) + blocks  # single segment, 8-byte size
    record = body[:36] + struct.pack("<Q", len(forged)) + forged
    bad = base.data[: c.offset] + _HEAD.pack(CHUNK, len(record)) + record + base.data[c.end :]
    path = tmp_path / "bomb.mcap"
    path.write_bytes(bad)
    tracemalloc.start()
    got, reader = read(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 32 << 20, peak
    assert got == expected(base, untouched_chunks(base, c.offset, c.end)) and reader.bad_chunks == 1 and reader.damaged == 1


def test_every_chunk_damaged_warns_a_few_lines_not_one_per_chunk(base: Base, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    bad = bytearray(base.data)
    for c in base.chunks():
        bad[(c.offset + c.end) // 2] ^= 0xFF
    path = tmp_path / "all.mcap"
    path.write_bytes(bytes(bad))
    with caplog.at_level(logging.WARNING, logger="axisbridge.formats.mcap"):
        got, reader = read(path)
    assert got == [] and reader.bad_chunks == len(base.chunks())
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) <= 6 < len(base.chunks()), lines
    assert len(lines) == RecordingReader.MAX_WARNINGS + 1
    assert f"{len(base.chunks()) - RecordingReader.MAX_WARNINGS} more damaged or unreadable parts skipped" in lines[-1]
    with pytest.raises(RecordingError, match="no skeleton/bvh/calc messages"):
        load_mcap(path)


def test_lost_channel_records_come_from_the_summary_even_when_the_footer_is_damaged(base: Base, tmp_path: Path) -> None:
    first = base.chunks()[0]
    for footer_damage in (None, len(base.data) - 1, len(base.data) - 28):  # intact; the last magic byte; the summary start
        bad = bytearray(base.data)
        bad[(first.offset + first.end) // 2] ^= 0xFF
        if footer_damage is not None:
            bad[footer_damage] ^= 0x01
        path = tmp_path / "nochannels.mcap"
        path.write_bytes(bytes(bad))
        got, reader = read(path)
        assert got == expected(base, untouched_chunks(base, first.offset, first.end)) and got, footer_damage
        assert reader.skipped_messages == 0 and reader.bad_chunks == 1 and not reader.truncated


def test_damaged_records_between_chunks_resynchronise(base: Base, tmp_path: Path) -> None:
    index = next(r for r in base.records if r.opcode == MESSAGE_INDEX)
    header = base.records[0]
    for at in (header.offset + 3, index.offset + 5, header.offset, index.offset):  # a length, an opcode
        bad = bytearray(base.data)
        bad[at] ^= 0x40
        path = tmp_path / "between.mcap"
        path.write_bytes(bytes(bad))
        got, reader = read(path)
        assert got == expected(base, [c.offset for c in base.chunks()]), at
        assert reader.damaged_spans == 1 and reader.bad_chunks == 0, at


# ------------------------------------------------------------------ properties
_SETTINGS = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def _write(tmp_path: Path, data: bytes) -> Path:
    path = tmp_path / "mutated.mcap"
    path.write_bytes(data)
    return path


@_SETTINGS
@given(data=st.data())
def test_any_single_flipped_byte_costs_at_most_its_chunk(base: Base, tmp_path: Path, data: st.DataObject) -> None:
    boundaries = sorted({r.offset + k for r in base.records for k in range(0, 13)} | {len(base.data) - k for k in range(1, 38)})
    at = data.draw(st.one_of(st.integers(8, len(base.data) - 1), st.sampled_from(boundaries)))
    bit = data.draw(st.integers(0, 7))
    bad = bytearray(base.data)
    bad[at] ^= 1 << bit
    got, reader = read(_write(tmp_path, bytes(bad)))
    assert is_subsequence(expected(base, untouched_chunks(base, at, at + 1)), got)  # every other chunk, in order
    assert set(got) <= {(t, p, lt) for _c, t, p, lt in base.messages}  # nothing garbled
    assert reader.damaged <= 1


@_SETTINGS
@given(data=st.data())
def test_a_deleted_or_duplicated_span_costs_at_most_the_chunks_it_touches(base: Base, tmp_path: Path, data: st.DataObject) -> None:
    start = data.draw(st.integers(8, len(base.data) - 1))
    end = data.draw(st.integers(start + 1, min(len(base.data), start + data.draw(st.sampled_from([16, 4096, 1 << 20])))))
    duplicate = data.draw(st.booleans())
    mutated = base.data[:end] + base.data[start:] if duplicate else base.data[:start] + base.data[end:]
    got, _reader = read(_write(tmp_path, mutated))
    assert is_subsequence(expected(base, untouched_chunks(base, start, end)), got)
    assert set(got) <= {(t, p, lt) for _c, t, p, lt in base.messages}


def _mutate(base: Base, draw: st.DataObject) -> bytes:
    bad = bytearray(base.data)
    for _ in range(draw.draw(st.integers(1, 6))):
        kind = draw.draw(st.sampled_from(["flip", "cut", "delete", "duplicate", "length", "random"]))
        at = draw.draw(st.integers(0, max(0, len(bad) - 1)))
        if kind == "flip" and bad:
            bad[at] ^= draw.draw(st.integers(1, 255))
        elif kind == "cut":
            del bad[at:]
        elif kind in ("delete", "duplicate"):
            span = bad[at : at + draw.draw(st.integers(1, 2048))]
            bad[at : at + len(span)] = span + span if kind == "duplicate" else b""
        elif kind == "length":  # a record's length or a chunk's size field set to something huge
            record = draw.draw(st.sampled_from(base.records))
            field = record.offset + draw.draw(st.sampled_from([1, 9 + 16, 9 + 32 + 4 + 4]))
            if field + 8 <= len(bad):
                struct.pack_into("<Q", bad, field, draw.draw(st.sampled_from([2**60, 2**64 - 1, 2**32, len(bad)])))
        else:
            bad[at : at + 64] = draw.draw(st.binary(min_size=1, max_size=64))
    return bytes(bad)


@_SETTINGS
@given(data=st.data())
def test_any_damage_yields_original_messages_or_a_recording_error(base: Base, tmp_path: Path, data: st.DataObject) -> None:
    path = _write(tmp_path, _mutate(base, data))
    try:
        got, _reader = read(path)
    except RecordingError as err:
        assert err.path == str(path) and err.offset == 0
        return
    assert set(got) <= {(t, p, lt) for _c, t, p, lt in base.messages}
    try:
        take = load_mcap(path)
    except RecordingError as err:
        assert err.path == str(path)
    else:
        assert take.n_frames > 0


@_SETTINGS
@given(blob=st.binary(max_size=4096), magic=st.booleans())
def test_random_bytes_are_a_recording_error_or_nothing(tmp_path: Path, blob: bytes, magic: bool) -> None:
    path = _write(tmp_path, (b"\x89MCAP0\r\n" if magic else b"") + blob)
    try:
        got, _reader = read(path)
    except RecordingError as err:
        assert err.path == str(path) and err.offset == 0 and not (magic or blob.startswith(b"\x89MCAP0\r\n"))
        return
    assert all(isinstance(t, str) and isinstance(p, bytes) and isinstance(lt, int) for t, p, lt in got)
