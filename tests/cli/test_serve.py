"""``axisbridge serve`` / ``replay`` / ``record`` as subprocesses, with real ZeroMQ, UDP and MCAP files.

Test plugins (a generated Axis Neuron source) and the example third-party
sink are found through real entry-point discovery: a temporary
``*.dist-info`` on PYTHONPATH, as an installed distribution would be.
"""

from __future__ import annotations

import json
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zmq
from _entrypoints import EXAMPLE, TEST_SINKS, TEST_SOURCES, TESTS, example_dist, make_dist, subprocess_env
from _sockets import free_port

from axisbridge.data import demo_path
from axisbridge.protocols import payload

PY = sys.executable


@pytest.fixture
def env(tmp_path: Path) -> dict[str, str]:
    site = make_dist(tmp_path / "site", "axisbridge_testplugins", TEST_SOURCES, TEST_SINKS)
    example_dist(site)
    return subprocess_env(site, TESTS, EXAMPLE)


def cli(args: list[str], env: dict[str, str], timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([PY, "-m", "axisbridge", *args], env=env, capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def sub() -> Iterator[zmq.Socket]:
    ctx = zmq.Context()
    s = ctx.socket(zmq.SUB)
    s.setsockopt(zmq.SUBSCRIBE, b"")
    s.setsockopt(zmq.LINGER, 0)
    yield s
    s.close()
    ctx.term()


def receive(s: zmq.Socket, seconds: float) -> list[tuple[str, dict]]:
    """Every [topic, payload] message for up to ``seconds``."""
    out: list[tuple[str, dict]] = []
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        if s.poll(int(left * 1000) + 1):
            topic, body = s.recv_multipart()
            out.append((topic.decode(), payload.decode(body)))
    return out


def wait_for_message(s: zmq.Socket, proc: subprocess.Popen[str], timeout: float = 20) -> tuple[str, dict]:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        assert proc.poll() is None, proc.communicate()[1]
        if s.poll(200):
            topic, body = s.recv_multipart()
            return topic.decode(), payload.decode(body)
    raise AssertionError("no message from the hub")


def test_serve_publishes_every_topic_on_zmq(env: dict[str, str], sub: zmq.Socket) -> None:
    port = free_port()
    sub.connect(f"tcp://127.0.0.1:{port}")
    proc = subprocess.Popen(
        [
            PY,
            "-m",
            "axisbridge",
            "serve",
            "--source",
            "gen:alice?rate=120",
            "--source",
            "gen:bob?rate=60",
            "--sink",
            f"zmq+tcp://127.0.0.1:{port}",
            "--duration",
            "3",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for_message(sub, proc)
        msgs = receive(sub, 1.6)  # a late subscriber: skeleton within a second
    finally:
        _out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    topics = {t for t, _ in msgs}
    assert {"skeleton/alice", "bvh/alice", "calc/alice", "skeleton/bob", "bvh/bob", "status"} <= topics
    seqs = [d["seq"] for t, d in msgs if t == "bvh/alice"]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # no gaps
    status = [d for t, d in msgs if t == "status"]
    assert status[-1]["sources"] == {"gen:alice": "streaming", "gen:bob": "streaming"}
    assert 90 <= status[-1]["fps"]["alice"] <= 150 and 40 <= status[-1]["fps"]["bob"] <= 80
    assert list(status[-1]["dropped"]) == [f"zmq+tcp://127.0.0.1:{port}"]
    assert "Traceback" not in err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_serve_promptly_with_exit_0(env: dict[str, str], sub: zmq.Socket, tmp_path: Path, sig: signal.Signals) -> None:
    port = free_port()
    sub.connect(f"tcp://127.0.0.1:{port}")
    out = tmp_path / "rec.mcap"
    proc = subprocess.Popen(
        [
            PY,
            "-m",
            "axisbridge",
            "serve",
            "--source",
            "gen:s?rate=120",
            "--sink",
            f"zmq+tcp://127.0.0.1:{port}",
            "--sink",
            f"record:{out}",
            "--duration",
            "30",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    wait_for_message(sub, proc)
    proc.send_signal(sig)
    _o, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    # a graceful stop flushed the recording through the record sink's stop()
    from mcap.reader import make_reader

    with out.open("rb") as f:
        topics = {ch.topic for ch in make_reader(f).get_summary().channels.values()}
    assert {"skeleton/s", "bvh/s", "calc/s"} <= topics


def test_serve_embedded_default_publishes_on_7100_and_vmc(sub: zmq.Socket) -> None:
    """The one test of the real default ports: the demo take to tcp://127.0.0.1:7100 and VMC on 39539."""
    vmc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        vmc.bind(("127.0.0.1", 39539))
        vmc.settimeout(10)
    except OSError:  # someone else listens on the VMC port: check ZeroMQ only
        vmc.close()
        vmc = None
    sub.connect("tcp://127.0.0.1:7100")
    proc = subprocess.Popen(
        [PY, "-m", "axisbridge", "serve", "--duration", "2.5"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        first = wait_for_message(sub, proc)
        msgs = [first, *receive(sub, 1.2)]
        datagram = vmc.recvfrom(65536)[0] if vmc is not None else None
    finally:
        _o, err = proc.communicate(timeout=30)
        if vmc is not None:
            vmc.close()
    assert proc.returncode == 0, err
    assert "-> zmq+tcp://127.0.0.1:7100, osc://127.0.0.1:39539 (Ctrl-C stops)" in err.splitlines()[0], err  # every sink by its address
    actor = demo_path().stem
    topics = {t for t, _ in msgs}
    assert {f"skeleton/{actor}", f"bvh/{actor}", f"calc/{actor}"} <= topics
    skel = next(d for t, d in msgs if t.startswith("skeleton/"))
    assert len(skel["joints"]) == 59
    if datagram is not None:
        from pythonosc.osc_packet import OscPacket

        addresses = {m.message.address for m in OscPacket(datagram).messages}
        assert addresses & {"/VMC/Ext/Root/Pos", "/VMC/Ext/Bone/Pos", "/VMC/Ext/OK", "/VMC/Ext/T"}


def test_third_party_example_plugin_through_entry_points(env: dict[str, str], tmp_path: Path) -> None:
    out = tmp_path / "frames.jsonl"
    r = cli(["serve", "--sink", f"example-jsonl:{out}", "--duration", "1"], env)
    assert r.returncode == 0, r.stderr
    lines = [json.loads(line) for line in out.read_text(encoding="utf-8").splitlines()]
    assert len(lines) >= 30  # the demo take at its recorded rate for a second
    assert lines[0]["topics"][0].startswith("skeleton/")
    frames = [rec["frame"] for rec in lines]
    assert frames == sorted(frames) and len(lines[5]["hips"]) == 6


def test_serve_with_config_file(env: dict[str, str], tmp_path: Path) -> None:
    out = tmp_path / "cfg.jsonl"
    cfg = tmp_path / "hub.toml"
    cfg.write_text(
        f'[hub]\nstatus_interval = 0.5\n[[sources]]\ntype = "gen"\nactor = "cfg"\nrate = 100\nframes = 40\n'
        f'[[sinks]]\ntype = "example-jsonl"\npath = "{out}"\n',
        encoding="utf-8",
    )
    r = cli(["serve", "-c", str(cfg), "--duration", "3600"], env)  # stops by itself when the source finishes (cli() waits 60 s)
    assert r.returncode == 0, r.stderr
    assert [json.loads(x)["frame"] for x in out.read_text().splitlines()] == list(range(40))
    # --sink replaces the configured sinks
    out2 = tmp_path / "other.jsonl"
    r = cli(["serve", "-c", str(cfg), "--sink", f"example-jsonl:{out2}"], env)
    assert r.returncode == 0, r.stderr
    assert len(out2.read_text().splitlines()) == 40 and len(out.read_text().splitlines()) == 40


def test_serve_says_what_it_connects_and_what_it_published_in_a_log(env: dict[str, str]) -> None:
    # not a TTY (a log, a service): one line at the start, one at the stop
    r = cli(["serve", "--source", "gen:p?rate=100", "--sink", "collect:", "--duration", "1.5"], env)
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    assert lines[0] == "axisbridge serve: gen:p -> collect (Ctrl-C stops)", lines
    stop = re.fullmatch(r"axisbridge serve: stopped \(collect (\d+) published, 0 dropped\)", lines[-1])
    assert stop is not None and int(stop.group(1)) >= 100, lines  # 1.5 s at 100 Hz, frames and their messages


def test_replay_a_bvh_file_once_then_stop(env: dict[str, str], tmp_path: Path) -> None:
    # a short cut of the demo take: the header and 30 MOTION rows
    text = demo_path().read_text(encoding="utf-8").splitlines()
    motion = next(i for i, line in enumerate(text) if line.strip().startswith("Frame Time"))
    lines = text[: motion + 1] + text[motion + 1 : motion + 31]
    lines[motion - 1] = "Frames: 30"
    short = tmp_path / "short.bvh"
    short.write_text("\n".join(lines) + "\n", encoding="utf-8")
    out = tmp_path / "replay.jsonl"
    r = cli(["replay", str(short), "--speed", "4", "--sink", f"example-jsonl:{out}", "--duration", "20"], env)
    assert r.returncode == 0, r.stderr
    recs = [json.loads(x) for x in out.read_text().splitlines()]
    assert [x["frame"] for x in recs] == list(range(30)) and recs[0]["actor"] == "short"


def test_record_to_mcap(env: dict[str, str], tmp_path: Path) -> None:
    out = tmp_path / "take.mcap"
    r = cli(["record", str(out), "--source", "gen:rec?rate=100&frames=50"], env)
    assert r.returncode == 0, r.stderr
    from mcap.reader import make_reader

    with out.open("rb") as f:
        counts: dict[str, int] = {}
        for _schema, channel, _message in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert counts["bvh/rec"] == 50 and counts["calc/rec"] == 50 and counts["skeleton/rec"] >= 1 and counts["status"] >= 1


@pytest.mark.parametrize(
    ("args", "code", "text"),
    [
        (["serve", "--duration", "-1"], 2, "must be a positive number of seconds"),
        (["serve", "--duration", "abc"], 2, "expected a number of seconds"),
        (["replay", "x.bvh", "--speed", "0"], 2, "must be a positive number"),
        # the command line is wrong: exit 2, as argparse's own (CONTRACT: "bad arguments exit 2")
        (["serve", "-c", "no/such.toml"], 2, "axisbridge serve: error: no/such.toml: no such config file"),
        (["serve", "--source", "nosuch:x"], 2, "unknown source 'nosuch' (known sources: "),
        (["serve", "--source", "gen:a?rate=fast", "--sink", "collect:"], 2, "rate: expected a number, got 'fast'"),
        (["serve", "--sink", "osc://127.0.0.1:abc"], 2, "osc://127.0.0.1:abc"),
        (["replay", "no/such/file.bvh", "--sink", "collect:"], 2, "FILE: no such file 'no/such/file.bvh'"),
        (["record", "out.txt"], 2, "OUT.mcap: 'out.txt' must end in .mcap"),
        # the run fails: exit 1
        (["serve", "--source", "gen:a?fail_after=2&rate=0", "--sink", "collect:"], 1, "generated failure after 2 frames"),
    ],
)
def test_user_mistakes_give_one_line_and_no_traceback(env: dict[str, str], args: list[str], code: int, text: str) -> None:
    r = cli(args, env)
    assert r.returncode == code, (r.returncode, r.stderr)
    assert text in r.stderr
    assert "Traceback" not in r.stderr
    errors = [line for line in r.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1 and errors[0].startswith("axisbridge "), r.stderr


def test_bad_config_is_refused_at_start(env: dict[str, str], tmp_path: Path) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[[sinks]]\ntype = "zmq+tcp"\n[[sinks]]\ntype = "zmq+tcp"\nport = "abc"\n', encoding="utf-8")
    r = cli(["serve", "-c", str(cfg)], env)
    assert r.returncode == 1
    assert f"{cfg}: sinks[1].port: expected an integer, got 'abc'" in r.stderr


def test_status_line_is_drawn_in_place_on_a_tty_only(env: dict[str, str]) -> None:
    import os
    import pty

    master, slave = pty.openpty()
    try:
        proc = subprocess.Popen(
            [PY, "-m", "axisbridge", "serve", "--source", "gen:tty?rate=100", "--sink", "collect:", "--duration", "2.5"],
            env=env,
            stdin=slave,
            stdout=slave,
            stderr=slave,
        )
        os.close(slave)
        chunks = []
        while True:
            try:
                data = os.read(master, 4096)
            except OSError:  # EIO: the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
        assert proc.wait(timeout=30) == 0
    finally:
        os.close(master)
    text = b"".join(chunks).decode(errors="replace")
    redraws = text.count("\r") - text.count("\r\n")
    assert redraws >= 2, text
    assert "tty " in text and " fps" in text and "collect 1 sub 0 dropped" in text and "gen:tty streaming" in text
    # not a TTY: no status line at all
    r = cli(["serve", "--source", "gen:p?rate=100", "--sink", "collect:", "--duration", "1.5"], env)
    assert r.returncode == 0 and "\r" not in r.stderr and "fps" not in r.stderr


def test_example_plugin_installed_with_pip_runs_in_serve(tmp_path: Path) -> None:
    """`pip install ./examples/plugin-example` (as docs/plugins.md says), here into a target folder, with no package index:
    the build uses this environment's setuptools (no build isolation)."""
    site, source = tmp_path / "site", tmp_path / "plugin-example"
    shutil.copytree(EXAMPLE, source, ignore=shutil.ignore_patterns("build", "*.egg-info"))  # the build's files stay out of the tree
    proc = subprocess.run(
        [
            PY,
            "-m",
            "pip",
            "install",
            "--quiet",
            "--no-deps",
            "--no-input",
            "--no-index",
            "--no-build-isolation",
            "--target",
            str(site),
            str(source),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert list(site.glob("axisbridge_example_jsonl-*.dist-info/entry_points.txt"))
    out = tmp_path / "frames.jsonl"
    r = cli(["serve", "--sink", f"example-jsonl:{out}", "--duration", "1"], subprocess_env(site))
    assert r.returncode == 0, r.stderr
    lines = [json.loads(line) for line in out.read_text(encoding="utf-8").splitlines()]
    assert len(lines) >= 30 and lines[0]["topics"][0].startswith("skeleton/")


@pytest.mark.parametrize("how", ["flag", "config"])
def test_calc_bones_body_publishes_the_21_body_segments(env: dict[str, str], sub: zmq.Socket, tmp_path: Path, how: str) -> None:
    from axisbridge.model.presets import CALC_BONES_21

    port = free_port()
    sub.connect(f"tcp://127.0.0.1:{port}")
    args = [PY, "-m", "axisbridge", "serve", "--source", "replay:@demo?loop=1", "--sink", f"zmq+tcp://127.0.0.1:{port}", "--duration", "3"]
    if how == "flag":
        args += ["--calc-bones", "body"]
    else:
        config = tmp_path / "body.toml"
        config.write_text('[hub]\ncalc_bones = "body"\n', encoding="utf-8")
        args += ["-c", str(config)]
    proc = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_message(sub, proc)
        msgs = receive(sub, 1.5)
    finally:
        _out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    calcs = [d for t, d in msgs if t.startswith("calc/")]
    skeletons = [d for t, d in msgs if t.startswith("skeleton/")]
    assert calcs and skeletons
    assert {d["bones"] for d in calcs} == {21} and all(np.asarray(d["X"]).size == 21 * 3 for d in calcs)
    assert tuple(skeletons[-1]["calc_bones"]) == CALC_BONES_21
