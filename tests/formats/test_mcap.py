"""MCAP recordings: real files in tmp_path, checked with the mcap package's own reader too."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader

import axisbridge as ab
from axisbridge.errors import RecordingError
from axisbridge.formats.mcap import RecordingReader, RecordingWriter, load_mcap, load_mcap_calc, load_mcap_numbered, save_mcap
from axisbridge.model.frame import Frame
from axisbridge.model.messages import Message
from axisbridge.model.presets import CALC_BONES_21, axis_neuron_skeleton
from axisbridge.protocols import payload as pl
from axisbridge.take import Take

SKEL = axis_neuron_skeleton()
T0 = 1_700_000_000_000_000_000


def _take(frames: int = 30, seed: int = 1, name: str = "walk") -> Take:
    rng = np.random.default_rng(seed)
    motion = rng.uniform(-60, 60, (frames, SKEL.n_channels))
    motion[:, 1] += 95.0
    return Take(SKEL, motion, 1 / 120, name)


def _messages(n: int, actor: str = "alice") -> list[tuple[Message, int]]:
    """(message, pub_ns) pairs: a skeleton then n bvh frames."""
    rng = np.random.default_rng(0)
    out = [(Message(f"skeleton/{actor}", pl.encode_skeleton(actor, SKEL, CALC_BONES_21, 0, 0, 0.0, T0, frame_time=0.01), T0), T0 + 5)]
    for i in range(n):
        stamp = T0 + i * 10_000_000
        f = Frame(actor, SKEL, i, i * 0.01, stamp, rng.normal(size=SKEL.n_channels))
        out.append((Message(f"bvh/{actor}", pl.encode_bvh(f, i), stamp), stamp + 123))
    return out


def test_round_trip_and_mcap_oracle(tmp_path: Path) -> None:
    path = tmp_path / "rec.mcap"
    msgs = _messages(20)
    msgs.append((Message("status", pl.encode_status(0, T0 + 1, {"alice": 100.0}, {}, {}), T0 + 1), T0 + 2))
    with RecordingWriter(path) as w:
        for m, pub in msgs:
            w.write(m, pub)
    got = list(RecordingReader(path))
    assert [(g.topic, g.payload, g.log_time_ns) for g in got] == [(m.topic, pl.finish(m.body, pub), m.stamp_ns) for m, pub in msgs]
    with open(path, "rb") as f:  # the mcap package's own reader agrees on channels, encoding and times
        reader = make_reader(f)
        seen = [
            (ch.topic, ch.message_encoding, schema, msg.log_time, msg.publish_time, msg.data)
            for schema, ch, msg in reader.iter_messages(log_time_order=False)
        ]
        summary = reader.get_summary()
    assert [s[0] for s in seen] == [m.topic for m, _ in msgs]
    assert all(s[1] == "msgpack" and s[2] is None for s in seen)
    assert [(s[3], s[4]) for s in seen] == [(m.stamp_ns, pub) for m, pub in msgs]
    assert [s[5] for s in seen] == [g.payload for g in got]
    assert summary is not None and {c.topic for c in summary.channels.values()} == {"skeleton/alice", "bvh/alice", "status"}


def test_unclosed_file_is_readable_after_each_flush(tmp_path: Path) -> None:
    path = tmp_path / "live.mcap"
    w = RecordingWriter(path, flush_interval=0.0)  # every write closes its chunk
    msgs = _messages(5)
    for k, (m, pub) in enumerate(msgs, 1):
        w.write(m, pub)
        reader = RecordingReader(path)
        assert len(list(reader)) == k and reader.truncated
    w.close()
    reader = RecordingReader(path)
    assert len(list(reader)) == len(msgs) and not reader.truncated


def test_time_based_flush(tmp_path: Path) -> None:
    import time

    path = tmp_path / "t.mcap"
    w = RecordingWriter(path, flush_interval=0.05)
    msgs = _messages(3)
    w.write(*msgs[0])
    time.sleep(0.1)
    w.write(*msgs[1])  # more than flush_interval since the last flush: both are on disk now
    assert len(list(RecordingReader(path))) == 2
    w.close()


def test_truncated_file_reads_up_to_last_complete_chunk(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    msgs = _messages(60)
    chunk_ends: list[int] = []
    with RecordingWriter(path, flush_interval=1e9) as w:
        for i, (m, pub) in enumerate(msgs, 1):
            w.write(m, pub)
            if i % 10 == 0:
                w.flush()
                chunk_ends.append(path.stat().st_size)
    payloads = [pl.finish(m.body, pub) for m, pub in msgs]
    data = path.read_bytes()
    for n in (8, chunk_ends[0] - 1, chunk_ends[0], chunk_ends[2] + 37, chunk_ends[4] - 3, len(data) - 20):
        cut = tmp_path / f"cut{n}.mcap"
        cut.write_bytes(data[:n])  # a recorder killed after writing n bytes
        reader = RecordingReader(cut)
        got = [g.payload for g in reader]
        assert got == payloads[: len(got)], n  # a prefix, nothing garbled
        assert len(got) >= 10 * sum(1 for e in chunk_ends if e <= n), n  # every complete chunk
        if n <= chunk_ends[-1]:
            assert reader.truncated
    # every cut near a chunk's end (its record head, its last bytes) and a stride through the rest
    near_ends = {n for e in chunk_ends for n in range(e - 24, e + 24)}
    for n in sorted(near_ends | set(range(8, len(data), 61))):
        if not 8 <= n < len(data):
            continue
        cut = tmp_path / "cut.mcap"
        cut.write_bytes(data[:n])
        reader = RecordingReader(cut)
        got = [g.payload for g in reader]
        assert got == payloads[: len(got)] and reader.bad_chunks == 0, n
        assert reader.truncated_at is None or reader.truncated_at <= n, (n, reader.truncated_at)
    tail = tmp_path / "tail.mcap"
    tail.write_bytes(data[:-20])  # cut inside the footer: every message is still there
    assert [g.payload for g in RecordingReader(tail)] == payloads
    shutil.copy(path, tmp_path / "copy.mcap")
    assert len(list(RecordingReader(tmp_path / "copy.mcap"))) == len(msgs)


def test_damaged_chunk_is_skipped_and_counted(tmp_path: Path) -> None:
    path = tmp_path / "d.mcap"
    msgs = _messages(30)
    ends = []
    with RecordingWriter(path, flush_interval=1e9) as w:
        for i, (m, pub) in enumerate(msgs, 1):
            w.write(m, pub)
            if i % 10 == 0:
                w.flush()
                ends.append(path.stat().st_size)
    data = bytearray(path.read_bytes())
    mid = (ends[0] + ends[1]) // 2
    data[mid] ^= 0xFF  # flip a byte inside the second chunk's compressed data
    path.write_bytes(bytes(data))
    reader = RecordingReader(path)
    got = list(reader)
    assert reader.bad_chunks == 1
    assert len(got) == len(msgs) - 10
    assert got[-1].payload == pl.finish(msgs[-1][0].body, msgs[-1][1])


def test_not_an_mcap_file(tmp_path: Path) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"HIERARCHY\nROOT Hips\n")
    with pytest.raises(RecordingError, match=r"x\.mcap: not an MCAP file"):
        RecordingReader(bad)
    with pytest.raises(RecordingError, match="cannot create"):
        RecordingWriter(tmp_path / "missing-dir" / "r.mcap")


def test_save_and_load_take(tmp_path: Path) -> None:
    take = _take(300)
    path = tmp_path / "walk.mcap"
    save_mcap(take, path, start_ns=T0, calc=False)
    back = load_mcap(path)
    assert back.name == "walk" and back.frame_time == take.frame_time and back.skeleton == take.skeleton
    np.testing.assert_allclose(back.motion, take.motion, rtol=1e-6, atol=1e-4)  # float32 on the wire
    topics = [m.topic for m in RecordingReader(path)]
    assert topics.count("skeleton/walk") == 3  # at the start and once per second of take time
    times = [m.log_time_ns for m in RecordingReader(path) if m.topic == "bvh/walk"]
    assert times[0] == T0 and times[120] == T0 + 1_000_000_000


def test_load_picks_actor_and_names_the_choices(tmp_path: Path) -> None:
    path = tmp_path / "two.mcap"
    with RecordingWriter(path) as w:
        for m, pub in _messages(5, "alice") + _messages(7, "bob"):
            w.write(m, pub)
    assert load_mcap(path).n_frames == 5
    assert load_mcap(path, actor="bob").n_frames == 7 and load_mcap(path, actor="bob").frame_time == 0.01
    with pytest.raises(RecordingError, match="alice, bob"):
        load_mcap(path, actor="carol")
    empty = tmp_path / "empty.mcap"
    RecordingWriter(empty).close()
    with pytest.raises(RecordingError, match="no skeleton"):
        load_mcap(empty)


def test_frames_without_their_number_read_back_by_row(tmp_path: Path) -> None:
    # another producer may leave out a bvh payload's "frame" (the decoder does not require it): the row stands in
    numbered, bare = tmp_path / "numbered.mcap", tmp_path / "bare.mcap"
    with RecordingWriter(numbered) as w_numbered, RecordingWriter(bare) as w_bare:
        for m, pub in _messages(6):
            if m.topic.startswith("bvh/"):  # the frames as the hub numbers them: a source's own count, from 100
                body = msgpack.unpackb(pl.finish(m.body, pub))  # the whole payload as another producer might pack it
                body["frame"] += 100
                w_numbered.write_payload(m.topic, msgpack.packb(body), m.stamp_ns, pub)
                del body["frame"]
                w_bare.write_payload(m.topic, msgpack.packb(body), m.stamp_ns, pub)
            else:
                w_numbered.write(m, pub)
                w_bare.write(m, pub)
    (take, frames), (bare_take, bare_frames) = load_mcap_numbered(numbered), load_mcap_numbered(bare)
    assert frames.tolist() == list(range(100, 106)) and bare_frames.tolist() == list(range(6))
    np.testing.assert_array_equal(bare_take.motion, take.motion)
    np.testing.assert_array_equal(load_mcap(bare).motion, take.motion)


def test_save_with_calc_reads_back_calc(tmp_path: Path) -> None:
    take = _take(40)
    path = tmp_path / "c.mcap"
    save_mcap(take, path, start_ns=T0)
    calc = load_mcap_calc(path)
    ref = take.to_calc(causal=True)
    assert calc.bones == ref.bones and calc.n_frames == 40
    np.testing.assert_allclose(calc.Q, ref.Q, atol=1e-6)
    np.testing.assert_allclose(calc.X, ref.X, atol=1e-5)
    # CONTRACT: seq counts each topic's messages, +1 per message from 0
    seqs: dict[str, list[int]] = {}
    for m in RecordingReader(path):
        seqs.setdefault(m.topic.split("/")[0], []).append(pl.decode(m.payload)["seq"])
    assert set(seqs) == {"skeleton", "bvh", "calc"}
    assert all(v == list(range(len(v))) for v in seqs.values()), seqs


# ------------------------------------------------------------ record sink
async def test_record_sink_writes_finished_payloads(tmp_path: Path) -> None:
    from axisbridge.model.messages import Publication
    from axisbridge_plugins.sinks.record import RecordSink

    sink = RecordSink.from_uri(f"record:{tmp_path / 'r.mcap'}?flush_interval=0.05")
    assert isinstance(sink, RecordSink)
    await sink.start()
    msgs = _messages(40)
    for m, _ in msgs:
        await sink.publish(Publication([m]))
    await sink.stop()
    got = list(RecordingReader(tmp_path / "r.mcap"))
    assert [(g.topic, pl.body_of(g.payload), g.log_time_ns) for g in got] == [(m.topic, m.body, m.stamp_ns) for m, _ in msgs]
    assert sink.stats()["written"] == len(msgs) and sink.stats()["dropped"] == 0


async def test_record_sink_errors(tmp_path: Path) -> None:
    from axisbridge.errors import ConfigError
    from axisbridge_plugins.sinks.record import RecordSink

    with pytest.raises(ConfigError, match=r"\.mcap"):
        RecordSink.from_uri("record:out.bvh")
    with pytest.raises(ConfigError, match="path"):
        RecordSink.from_uri("record:")
    sink = RecordSink(str(tmp_path / "no" / "dir.mcap"))
    with pytest.raises(RecordingError, match="cannot create"):
        await sink.start()


def test_killed_recorder_leaves_a_readable_file(tmp_path: Path) -> None:
    """A real `axisbridge record` process, SIGKILLed mid-recording."""
    bvh = tmp_path / "walk.bvh"
    ab.save(_take(240), str(bvh))
    out = tmp_path / "killed.mcap"
    log = tmp_path / "stderr.txt"
    with log.open("wb") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "axisbridge", "record", str(out), "--source", f"replay:{bvh}?loop=1", "--duration", "60"],
            stdout=subprocess.DEVNULL,
            stderr=err,
        )
    try:
        deadline = time.monotonic() + 30
        n = 0
        while time.monotonic() < deadline:  # wait until at least two chunks have been flushed
            if out.exists() and out.stat().st_size > 0:
                n = sum(1 for _ in RecordingReader(out))
                if n >= 240:
                    break
            assert proc.poll() is None, log.read_text()
            time.sleep(0.1)
        assert n >= 240, f"only {n} messages flushed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    reader = RecordingReader(out)
    msgs = list(reader)
    assert reader.truncated and len(msgs) >= n
    bvh_msgs = [pl.decode(m.payload) for m in msgs if m.topic == "bvh/walk"]
    assert [d["seq"] for d in bvh_msgs] == list(range(len(bvh_msgs)))
    take = load_mcap(out)
    assert take.n_frames == len(bvh_msgs) and take.skeleton == _take().skeleton
