"""Recordings and other outputs are never lost: no silent overwrite, no self-truncation, a clean close on a full disk.

Every check runs the real CLI (``python -m axisbridge``) in a subprocess on
real files; a full disk is a real write error: the subprocess runs under a
file size limit (``RLIMIT_FSIZE``, with ``SIGXFSZ`` ignored), so its writes
fail with EFBIG once the recording reaches it, in the middle of a chunk.
"""

from __future__ import annotations

import os
import resource
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zmq
from _sockets import free_port
from conftest import make_axis_take
from mcap.reader import make_reader

import axisbridge as ab
from axisbridge.formats.mcap import RecordingReader
from axisbridge.protocols import payload as pl
from axisbridge.protocols.suit_frame import encode_suit_frame

PY = sys.executable
OLD = b"an earlier take, not to be lost\n"


def cli(args: list[str], cwd: Path, size_limit: int | None = None, timeout: float = 90) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [PY, "-m", "axisbridge", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        preexec_fn=_limit(size_limit) if size_limit else None,
    )


def _limit(size: int) -> Callable[[], None]:
    """In the child: files may not grow past ``size`` bytes, and a write that would is an error (EFBIG), not a signal."""

    def apply() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))

    return apply


def error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if "error:" in line]


def refused(r: subprocess.CompletedProcess[str], *words: str) -> str:
    """The one error line of a run refused as a user's mistake (exit 2) before the hub started."""
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and "->" not in r.stderr, r.stderr  # nothing was started
    lines = error_lines(r.stderr)
    assert len(lines) == 1 and lines[0].startswith("axisbridge "), r.stderr
    for word in words:
        assert word in lines[0], (word, lines[0])
    return lines[0]


@pytest.fixture
def take_bvh(tmp_path: Path) -> Path:
    path = tmp_path / "take.bvh"
    ab.save(make_axis_take(n_frames=60), path)
    return path


@pytest.fixture
def old(tmp_path: Path) -> Path:
    path = tmp_path / "old.mcap"
    path.write_bytes(OLD)
    return path


def recorded_bvh_frames(path: Path) -> list[int]:
    return [pl.decode(m.payload)["frame"] for m in RecordingReader(path) if m.topic.startswith("bvh/")]


def assert_sealed_as_said(path: Path, line: str, kept: int) -> None:
    """``path`` ends as the sink's error ``line`` says and holds its ``kept`` messages, by both readers.

    How much room the cut back to the last whole chunk freed decides whether a
    summary fits, so each ending the line can name is checked for what it means.
    """
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if "closed with its summary" in line or "closed with a summary of its channels" in line:
            assert summary is not None and summary.statistics is not None
            assert summary.statistics.message_count == kept
            assert {c.topic for c in summary.channels.values()} >= {"skeleton/long", "bvh/long", "calc/long"}
        else:
            assert "closed with a footer but no summary" in line or "left ending at its last whole chunk" in line, line
            assert summary is None
        assert sum(1 for _ in reader.iter_messages()) == kept
    ours = RecordingReader(path)
    assert len(list(ours)) == kept and ours.damaged == 0
    assert ours.truncated == ("left ending at its last whole chunk" in line)


# ------------------------------------------------------------------ overwriting
def test_record_refuses_an_existing_file_unless_overwrite(tmp_path: Path, take_bvh: Path, old: Path) -> None:
    line = refused(cli(["record", str(old), "--source", f"replay:{take_bvh}?speed=20"], tmp_path), str(old), "--overwrite")
    assert "exists" in line
    assert old.read_bytes() == OLD
    new = tmp_path / "new.mcap"  # a new file beside an existing one is fine
    r = cli(["record", str(new), "--source", f"replay:{take_bvh}?speed=20"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert recorded_bvh_frames(new) == list(range(60)) and old.read_bytes() == OLD
    r = cli(["record", str(old), "--overwrite", "--source", f"replay:{take_bvh}?speed=20"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert recorded_bvh_frames(old) == list(range(60))


def test_record_sinks_refuse_an_existing_file_unless_their_overwrite_option(tmp_path: Path, take_bvh: Path, old: Path) -> None:
    src = f"replay:{take_bvh}?speed=20"
    refused(cli(["serve", "--source", src, "--sink", f"record:{old}"], tmp_path), str(old), "overwrite=1", "overwrite = true")
    refused(cli(["replay", str(take_bvh), "--sink", f"record:{old}"], tmp_path), str(old), "overwrite=1")
    assert old.read_bytes() == OLD
    config = tmp_path / "rec.toml"
    config.write_text(
        f'[[sources]]\ntype = "replay"\npath = "{take_bvh}"\nspeed = 20\n\n[[sinks]]\ntype = "record"\npath = "{old}"\n', encoding="utf-8"
    )
    refused(cli(["serve", "-c", str(config)], tmp_path), str(old), "overwrite = true")
    assert old.read_bytes() == OLD
    config.write_text(config.read_text(encoding="utf-8") + "overwrite = true\n", encoding="utf-8")
    r = cli(["serve", "-c", str(config)], tmp_path)
    assert r.returncode == 0, r.stderr
    assert recorded_bvh_frames(old) == list(range(60))
    old.write_bytes(OLD)
    r = cli(["serve", "--source", src, "--sink", f"record:{old}?overwrite=1"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert recorded_bvh_frames(old) == list(range(60))


def test_suit_capture_refuses_an_existing_out_file_before_it_binds(tmp_path: Path, old: Path) -> None:
    port = free_port(socket.SOCK_DGRAM)
    config = tmp_path / "cap.toml"
    config.write_text(f'sinks = []\n\n[[sources]]\ntype = "hub+udp"\nhost = "127.0.0.1"\nport = {port}\nout = "{old}"\n', encoding="utf-8")
    refused(cli(["serve", "-c", str(config), "--duration", "30"], tmp_path), str(old), "overwrite = true")
    refused(
        cli(["serve", "--source", f"hub+udp://127.0.0.1:{port}?out={old}", "--sink", "record:other.mcap", "--duration", "30"], tmp_path),
        str(old),
        "overwrite=1",
    )
    assert old.read_bytes() == OLD and not (tmp_path / "other.mcap").exists()
    config.write_text(config.read_text(encoding="utf-8") + "overwrite = true\n", encoding="utf-8")
    r = cli(["serve", "-c", str(config), "--duration", "0.5"], tmp_path)
    assert r.returncode == 0, r.stderr
    with old.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and [c.topic for c in summary.channels.values()] == ["hub/raw"]


@pytest.mark.parametrize("command", ["convert", "simulate walk", "simulate sensors", "plot"])
def test_commands_that_write_a_file_refuse_an_existing_one_unless_overwrite(tmp_path: Path, take_bvh: Path, command: str) -> None:
    port = free_port(socket.SOCK_DGRAM)
    out = tmp_path / ("out.png" if command == "plot" else "out.bvh")
    args = {
        "convert": ["convert", str(take_bvh), str(out)],
        "simulate walk": ["simulate", "walk", "--out", str(out), "--seconds", "1"],
        "simulate sensors": [
            "simulate",
            "sensors",
            "--file",
            str(take_bvh),
            "--truth",
            str(out),
            "--udp",
            f"127.0.0.1:{port}",
            "--tpose-seconds",
            "0",
            "--pose-seconds",
            "0",
            "--calibration-poses",
            "T",
            "--noise",
            "none",
        ],
        "plot": ["plot", str(take_bvh), "--out", str(out)],
    }[command]
    out.write_bytes(OLD)
    refused(cli(args, tmp_path), str(out), "--overwrite")
    assert out.read_bytes() == OLD
    beside = out.with_name("new" + out.suffix)
    r = cli([str(beside) if a == str(out) else a for a in args], tmp_path)
    assert r.returncode == 0, r.stderr
    assert beside.stat().st_size > 0 and out.read_bytes() == OLD
    r = cli([*args, "--overwrite"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert out.read_bytes() != OLD and out.stat().st_size > 0
    if command != "plot":  # the same output, now in place of the old file (an image's encoder may differ in metadata)
        assert out.read_bytes() == beside.read_bytes()


async def test_writers_create_their_file_exclusively(tmp_path: Path) -> None:
    """A file that appears between the check and the open is not replaced either (the open is exclusive)."""
    from axisbridge.errors import OutputExistsError
    from axisbridge.plugin.registry import sink_from_uri
    from axisbridge_plugins.sources.suit_capture import SuitRawWriter

    path = tmp_path / "late.mcap"
    sink = sink_from_uri(f"record:{path}")  # validated while the file did not exist
    path.write_bytes(OLD)  # ... and then it appeared
    with pytest.raises(OutputExistsError, match="late.mcap exists"):
        await sink.start()
    with pytest.raises(OutputExistsError):
        SuitRawWriter(path, overwrite=False)
    take = make_axis_take(n_frames=5)
    for suffix in (".mcap", ".bvh", ".calc", ".csv"):
        other = path.with_suffix(suffix)
        other.write_bytes(OLD)
        with pytest.raises(OutputExistsError, match=f"late\\{suffix} exists"):
            ab.save(take, other, overwrite=False)
        assert other.read_bytes() == OLD
    assert path.read_bytes() == OLD


# ------------------------------------------------------------ reading and writing one file
@pytest.mark.parametrize("how", ["replay", "replay --overwrite", "serve", "config", "symlink", "hard link", "two writers"])
def test_a_sink_may_not_write_a_file_a_source_reads(tmp_path: Path, how: str) -> None:
    rec = tmp_path / "same.mcap"
    ab.save(make_axis_take(n_frames=30), rec)
    before = rec.read_bytes()
    link = tmp_path / "link.mcap"
    if how == "symlink":
        link.symlink_to(rec)
    elif how == "hard link":
        os.link(rec, link)
    args = {
        "replay": ["replay", str(rec), "--sink", f"record:{rec}"],
        "replay --overwrite": ["replay", str(rec), "--sink", f"record:{rec}?overwrite=1"],
        "serve": ["serve", "--source", f"replay:{rec}", "--sink", f"record:{tmp_path}/./same.mcap?overwrite=1", "--duration", "5"],
        "config": ["serve", "-c", str(tmp_path / "same.toml"), "--duration", "5"],
        "symlink": ["replay", str(link), "--sink", f"record:{rec}"],
        "hard link": ["replay", str(link), "--sink", f"record:{rec}"],
        "two writers": [
            "serve",
            "--source",
            f"hub+udp://127.0.0.1:0?out={tmp_path}/cap.mcap",
            "--sink",
            f"record:{tmp_path}/cap.mcap",
            "--duration",
            "5",
        ],
    }[how]
    (tmp_path / "same.toml").write_text(
        f'[[sources]]\ntype = "replay"\npath = "{rec}"\n\n[[sinks]]\ntype = "record"\npath = "{rec}"\n', encoding="utf-8"
    )
    line = refused(cli(args, tmp_path))
    assert ("both write" if how == "two writers" else "reads") in line, line
    assert rec.read_bytes() == before and not (tmp_path / "cap.mcap").exists()


# ------------------------------------------------------------------ a full disk
def test_full_disk_closes_the_recording_and_the_other_sinks_go_on(tmp_path: Path) -> None:
    bvh = tmp_path / "long.bvh"
    ab.save(make_axis_take(n_frames=1200), bvh)
    out = tmp_path / "full.mcap"
    port = free_port()
    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"bvh/")
    sub.setsockopt(zmq.LINGER, 0)
    sub.connect(f"tcp://127.0.0.1:{port}")
    proc = subprocess.Popen(
        [
            PY,
            "-m",
            "axisbridge",
            "replay",
            str(bvh),
            "--speed",
            "3",
            "--no-status",
            "--sink",
            f"record:{out}?flush_interval=0.05",
            "--sink",
            f"zmq+tcp://127.0.0.1:{port}",
        ],
        cwd=tmp_path,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_limit(600_000),
    )
    frames: list[int] = []
    try:
        while proc.poll() is None or sub.poll(0):
            if sub.poll(100):
                _topic, body = sub.recv_multipart()
                frames.append(pl.decode(body)["frame"])
        _out, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        sub.close()
        ctx.term()
    assert proc.returncode == 1, stderr
    assert "Traceback" not in stderr and "publish failed" not in stderr, stderr
    said = [line for line in stderr.splitlines() if "ERROR" in line]
    assert len(said) == 1 and "full.mcap" in said[0] and "File too large" in said[0], stderr  # which file, what error
    kept = int(said[0].split("holding the ")[1].split()[0])  # how many messages it holds
    last = stderr.splitlines()[-1]
    assert last.startswith("axisbridge replay: error: record:") and "not recorded" in last and "publications after the failure" in last
    assert error_lines(stderr) == [last]
    assert_sealed_as_said(out, said[0], kept)
    recorded = recorded_bvh_frames(out)
    assert recorded == list(range(len(recorded))) and 0 < len(recorded) < 1200  # everything up to the fault, in order
    # the ZeroMQ sink went on to the end of the take, long after the recording stopped
    assert max(frames) > 1100 and len([f for f in frames if f > recorded[-1]]) > 500
    r = cli(["inspect", str(out)], tmp_path)
    damage = "damage:     cut short at byte" if "left ending at its last whole chunk" in said[0] else "damage:     none"
    assert r.returncode == 0 and damage in r.stdout and f"frames:     {len(recorded)}" in r.stdout, r.stderr
    copy = tmp_path / "copy.mcap"
    r = cli(["replay", str(out), "--speed", "20", "--sink", f"record:{copy}"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert recorded_bvh_frames(copy) == recorded


def test_record_on_a_full_disk_exits_1_saying_what_was_kept(tmp_path: Path) -> None:
    bvh = tmp_path / "long.bvh"
    ab.save(make_axis_take(n_frames=1200), bvh)
    out = tmp_path / "rec.mcap"
    r = cli(["record", str(out), "--source", f"replay:{bvh}?speed=4", "--no-status"], tmp_path, size_limit=1_000_000)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr
    assert len(error_lines(r.stderr)) == 1 and error_lines(r.stderr)[0].startswith("axisbridge record: error: record:")
    said = [line for line in r.stderr.splitlines() if "ERROR" in line and "rec.mcap: writing failed (File too large)" in line]
    assert len(said) == 1, r.stderr
    kept = int(said[0].split("holding the ")[1].split()[0])
    assert_sealed_as_said(out, said[0], kept)
    recorded = recorded_bvh_frames(out)
    assert kept > len(recorded) > 0 and recorded == list(range(len(recorded)))


def _capture_frames(count: int) -> Iterator[bytes]:
    rng = np.random.default_rng(7)
    for k in range(count):
        yield encode_suit_frame(0x09, k & 0xFF, 0x01 + k % 17, 0xC0, rng.integers(0, 0xFD, 31, dtype=np.uint8).tobytes())


@pytest.mark.parametrize("alone", [True, False])
def test_full_disk_closes_the_suit_capture(tmp_path: Path, alone: bool) -> None:
    """Alone, the capture's failure ends the run; beside a replay the run goes on and ends with exit 1 all the same."""
    port = free_port(socket.SOCK_DGRAM)
    out = tmp_path / "cap.mcap"
    config = tmp_path / "cap.toml"
    config.write_text(f'sinks = []\n\n[[sources]]\ntype = "hub+udp"\nhost = "127.0.0.1"\nport = {port}\nout = "{out}"\n', encoding="utf-8")
    if not alone:
        ab.save(make_axis_take(n_frames=360), tmp_path / "other.bvh")
        config.write_text(
            config.read_text(encoding="utf-8") + f'\n[[sources]]\ntype = "replay"\npath = "{tmp_path / "other.bvh"}"\n', encoding="utf-8"
        )
    proc = subprocess.Popen(
        [PY, "-m", "axisbridge", "serve", "-c", str(config), "--no-status", "--duration", "60"],
        cwd=tmp_path,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_limit(150_000),
    )
    sent = 0
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            deadline = time.monotonic() + 45
            while proc.poll() is None and time.monotonic() < deadline:
                if out.exists():  # bound and capturing: send in bursts until the capture fails and the hub stops
                    for datagram in _capture_frames(200):
                        s.sendto(datagram, ("127.0.0.1", port))
                    sent += 200
                time.sleep(0.01)
        _out, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, stderr
    assert "Traceback" not in stderr, stderr
    lines = error_lines(stderr)
    assert len(lines) == 1 and "cap.mcap: writing failed (File too large)" in lines[0], stderr
    assert lines[0].startswith("axisbridge serve: error: " + ("" if alone else "hub+udp failed: ")), stderr
    kept = int(lines[0].split("holding the ")[1].split()[0])
    with out.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None and summary.statistics.message_count == kept > 0
        seqs = [msgpack.unpackb(m.data)["seq"] for _s, _c, m in reader.iter_messages()]
    assert seqs == list(range(kept)) and kept < sent


_FILL = """
import json, os, resource, signal, sys
import numpy as np
from axisbridge.errors import RecordingWriteError
from axisbridge.formats.mcap import RecordingWriter
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
rng = np.random.default_rng(3)
payloads = [rng.integers(0, 256, int(n), dtype=np.uint8).tobytes() for n in rng.integers(20, 600, 4000)]
out = {}
for limit in map(int, sys.argv[2:]):
    path = os.path.join(sys.argv[1], f"fill{limit}.mcap")
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
    try:
        w = RecordingWriter(path, flush_interval=1e9, chunk_size=4096)
        for i, p in enumerate(payloads):
            w.write_payload(f"t/{i % 3}", p, 1000 + i, 2000 + i)
        w.close()
        out[limit] = None
    except RecordingWriteError as err:
        out[limit] = [err.kept, err.lost, str(err)]
    resource.setrlimit(resource.RLIMIT_FSIZE, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
print(json.dumps(out))
"""


def test_a_failed_write_keeps_every_whole_chunk_however_little_room_is_left(tmp_path: Path) -> None:
    """RecordingWriter under file size limits from 'not even the header fits' to 'the summary fits': every file it leaves reads."""
    import json

    limits = [0, 20, 60, 100, *range(5_000, 60_000, 1_237)]
    r = subprocess.run([PY, "-c", _FILL, str(tmp_path), *map(str, limits)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    results = json.loads(r.stdout)
    endings = set()
    for limit in limits:
        kept, lost, text = results[str(limit)]
        path = tmp_path / f"fill{limit}.mcap"
        assert path.stat().st_size <= limit and kept + lost <= 4000 and "File too large" in text, (limit, text)
        endings.add(text.split("; ", 1)[1].split(",")[0])
        if path.stat().st_size == 0:  # not even the header fitted: nothing was written, and the file says nothing false
            assert kept == 0
            continue
        reader = RecordingReader(path)
        got = [m.payload for m in reader]
        assert len(got) == kept and reader.damaged == 0, (limit, text)
        if "no room for a footer" in text:  # read as a recording cut short
            assert reader.truncated, (limit, text)
            continue
        with path.open("rb") as f:  # a complete MCAP: the mcap package's reader agrees
            assert sum(1 for _ in make_reader(f).iter_messages(log_time_order=False)) == kept, (limit, text)
    assert {
        "closed with its summary",
        "closed with a summary of its channels and statistics (no room for its chunk indexes)",
        "closed with a footer but no summary (no room for one)",
        "left ending at its last whole chunk (no room for a footer: read as cut short)",
    } <= endings, endings


@pytest.mark.parametrize("command", ["convert", "convert --skeleton", "simulate walk", "simulate sensors"])
def test_a_command_may_not_write_a_file_it_reads(tmp_path: Path, take_bvh: Path, command: str) -> None:
    port = free_port(socket.SOCK_DGRAM)
    before = take_bvh.read_bytes()
    args = {
        "convert": ["convert", str(take_bvh), str(tmp_path / "." / "take.bvh"), "--overwrite"],
        "convert --skeleton": ["convert", str(take_bvh.with_suffix(".calc")), str(take_bvh), "--skeleton", str(take_bvh), "--overwrite"],
        "simulate walk": ["simulate", "walk", "--out", str(take_bvh), "--skeleton", str(take_bvh), "--seconds", "1", "--overwrite"],
        "simulate sensors": [
            "simulate",
            "sensors",
            "--file",
            str(take_bvh),
            "--truth",
            str(take_bvh),
            "--udp",
            f"127.0.0.1:{port}",
            "--overwrite",
        ],
    }[command]
    ab.save(make_axis_take(n_frames=10), take_bvh.with_suffix(".calc"))
    refused(cli(args, tmp_path), str(take_bvh), "also read")
    assert take_bvh.read_bytes() == before
