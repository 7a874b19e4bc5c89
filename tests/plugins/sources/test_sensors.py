"""Sensor sources end to end: real UDP on loopback, a real pseudo-terminal pair, real subprocesses and ZeroMQ."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
import time
import tty
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zmq
from _sockets import free_port

from axisbridge.data import demo_path
from axisbridge.formats.bvh import read_bvh
from axisbridge.model.frame import Frame
from axisbridge.plugin.registry import source_from_uri
from axisbridge.protocols import payload
from axisbridge.protocols.sensor_packet import encode_packet
from axisbridge_plugins.sources.sensors import SerialSensorSource, UdpSensorSource, UsbSensorSource
from axisbridge_simulator.sensors import SensorSimulation
from axisbridge_simulator.sensors_wire import paced, send_udp

PY = sys.executable


def _sim(frames: int = 60, tpose: float = 2.5) -> SensorSimulation:
    return SensorSimulation(read_bvh(demo_path()).slice(0, frames), noise="realistic", seed=4, tpose_seconds=tpose, transition_seconds=0.5)


async def _collect(frames: AsyncIterator[Frame], n: int, timeout: float = 30.0) -> list[Frame]:
    out: list[Frame] = []

    async def run() -> None:
        async for f in frames:
            out.append(f)
            if len(out) >= n:
                return

    await asyncio.wait_for(run(), timeout)
    return out


async def test_udp_source_solves_simulated_packets() -> None:
    sim = _sim()
    src = source_from_uri("sensors+udp://127.0.0.1:0?calibrate_seconds=1.5&actor=suit")
    assert isinstance(src, UdpSensorSource)
    await src.start()
    host, port = src.address
    sender = asyncio.create_task(send_udp(sim.packets(), host, port))
    try:
        frames = await _collect(src.frames(), 40)
    finally:
        sender.cancel()
        await asyncio.gather(sender, return_exceptions=True)
        await src.close()
    seqs = [f.frame for f in frames]
    assert seqs == sorted(seqs) and seqs[0] >= int(1.5 * 120) - 1
    assert all(f.actor == "suit" and f.values is not None and f.calc is not None for f in frames)
    stats = src.stats()
    assert stats["solver"] == "tracking" and stats["packets"] + stats["unlocked_packets"] >= seqs[-1] and stats["crc_errors"] == 0


async def test_serial_source_over_a_real_pseudo_terminal() -> None:
    sim = _sim()
    master, slave = os.openpty()
    tty.setraw(master)
    src = SerialSensorSource.from_uri(f"serial:{os.ttyname(slave)}?baudrate=921600&calibrate_seconds=1.5")
    assert isinstance(src, SerialSensorSource)
    loop = asyncio.get_running_loop()

    async def write() -> None:
        async for p in paced(sim.packets(), 120.0):
            data = encode_packet(p)
            if p.sequence == 100:
                data = data[:10] + b"\xff" + data[11:]  # one damaged packet: skipped and counted
            await loop.run_in_executor(None, os.write, master, data)

    writer = asyncio.create_task(write())
    try:
        frames = await _collect(src.frames(), 40)
    finally:
        writer.cancel()
        await asyncio.gather(writer, return_exceptions=True)
        await src.close()
        os.close(master)
        os.close(slave)
    assert all(f.calc is not None for f in frames)
    stats = src.stats()
    assert stats["crc_errors"] + stats["framing_errors"] + stats["bad_packets"] >= 1
    assert stats["solver"] == "tracking"


def test_uri_options_are_validated() -> None:
    from axisbridge.errors import ConfigError

    with pytest.raises(ConfigError, match="calibrate_seconds"):
        UdpSensorSource.from_uri("sensors+udp://127.0.0.1:0?calibrate_seconds=0")
    with pytest.raises(ConfigError, match="unknown option"):
        UdpSensorSource.from_uri("sensors+udp://127.0.0.1:0?colour=red")
    with pytest.raises(ConfigError, match="usb:VID:PID"):
        UsbSensorSource.from_uri("usb:0483")
    with pytest.raises(ConfigError, match="skeleton"):
        UdpSensorSource.from_uri("sensors+udp://127.0.0.1:0?skeleton=/nonexistent/avatar.bvh")
    usb = UsbSensorSource.from_uri("usb:0483:5740?endpoint=0x81")  # no device needed until frames() runs
    assert (usb.vid, usb.pid, usb.endpoint) == (0x0483, 0x5740, 0x81)
    with pytest.raises(ConfigError, match="port: must be at most 65535"):
        UdpSensorSource.from_options({"port": 70000}, path="cfg.toml")
    assert usb.describe() == "usb:0483:5740"


def test_suit_id_and_its_former_name_hub_id_are_one_option() -> None:
    from axisbridge.errors import ConfigError

    assert UdpSensorSource.from_uri("sensors+udp://127.0.0.1:0").suit_id == -1
    assert UdpSensorSource.from_uri("sensors+udp://127.0.0.1:0?suit_id=3").suit_id == 3
    assert UdpSensorSource.from_uri("sensors+udp://127.0.0.1:0?hub_id=3").suit_id == 3
    assert UdpSensorSource.from_options({"hub_id": 3, "suit_id": 3}).suit_id == 3
    with pytest.raises(ConfigError, match="give one") as err:
        UdpSensorSource.from_options({"hub_id": 3, "suit_id": 4}, where="sources[0]", path="cfg.toml")
    assert err.value.key == "sources[0].hub_id"
    with pytest.raises(ConfigError, match="hub_id: must be at least -1"):
        UdpSensorSource.from_uri("sensors+udp://127.0.0.1:0?hub_id=-2")


def test_the_cli_takes_suit_id_under_both_names() -> None:
    from axisbridge.cli.main import build_parser

    parser = build_parser()
    for flag in ("--suit-id", "--hub-id"):
        assert parser.parse_args(["simulate", "sensors", "--udp", "127.0.0.1:9", flag, "5"]).suit_id == 5


def _serve_sensors(udp: int, zport: int, *extra: str, calibrate_seconds: float = 1.5) -> subprocess.Popen[str]:
    """``axisbridge serve`` with a sensors+udp source (calibrating on ``calibrate_seconds`` of T-pose) and a ZeroMQ sink."""
    return subprocess.Popen(
        [
            PY,
            "-m",
            "axisbridge",
            "serve",
            *extra,
            "--source",
            f"sensors+udp://127.0.0.1:{udp}?calibrate_seconds={calibrate_seconds}",
            "--sink",
            f"zmq+tcp://127.0.0.1:{zport}",
            "--duration",
            "60",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _subscriber(ctx: zmq.Context, zport: int, topic: bytes) -> zmq.Socket:
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, topic)
    sub.setsockopt(zmq.LINGER, 0)
    sub.connect(f"tcp://127.0.0.1:{zport}")
    return sub


def _interrupt(*procs: subprocess.Popen[str] | None) -> dict[object, str]:
    """SIGINT every process still running, wait (kill after 20 s); their stderr."""
    err: dict[object, str] = {}
    for proc in procs:
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    for proc in procs:
        if proc is not None:
            try:
                err[proc] = proc.communicate(timeout=20)[1]
            except subprocess.TimeoutExpired:
                proc.kill()
                err[proc] = proc.communicate()[1]
    return err


def test_simulate_sensors_into_serve_publishes_calc_on_zmq(tmp_path: Path) -> None:
    udp = free_port(socket.SOCK_DGRAM)
    zport = free_port(socket.SOCK_STREAM)
    truth = tmp_path / "truth.bvh"
    ctx = zmq.Context()
    sub = _subscriber(ctx, zport, b"calc/")
    serve = _serve_sensors(udp, zport)
    sim = None
    try:
        time.sleep(1.0)  # let serve bind its UDP port; the simulator's T-pose lasts long enough anyway
        sim = subprocess.Popen(
            [
                PY,
                "-m",
                "axisbridge",
                "simulate",
                "sensors",
                "--udp",
                f"127.0.0.1:{udp}",
                "--tpose-seconds",
                "3",
                "--seed",
                "9",
                "--truth",
                str(truth),
                "--loop",
                "--duration",
                "30",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        got: list[dict] = []
        end = time.monotonic() + 30
        while time.monotonic() < end and len(got) < 20:
            if sub.poll(200):
                topic, body = sub.recv_multipart()
                assert topic.decode().startswith("calc/")
                got.append(payload.decode(body))
        assert len(got) >= 20, (serve.poll(), sim.poll())
        first = got[0]
        assert first["bones"] == 59 and first["Q"].shape == (59, 4) and first["A"].shape == (59, 3)
        assert np.allclose(np.linalg.norm(first["Q"], axis=1), 1.0, atol=1e-5)
        assert [g["frame"] for g in got] == sorted(g["frame"] for g in got)
        assert truth.is_file() and read_bvh(truth).n_frames > 360
    finally:
        err = _interrupt(sim, serve)
        sub.close()
        ctx.term()
    assert serve.returncode == 0, err[serve]


@pytest.mark.skipif(not hasattr(signal, "SIGUSR1"), reason="POSIX signal")
def test_sigusr1_recalibrates_the_sensor_sources_of_serve(tmp_path: Path) -> None:
    # a 10-frame take looping through a 0.8 s T-pose (a 1.3 s pass) into a source calibrating on 0.5 s of it: each pass
    # offers a T-pose to calibrate again at
    short = tmp_path / "short.bvh"
    from axisbridge.formats.bvh import write_bvh

    write_bvh(read_bvh(demo_path()).slice(0, 10), short)
    udp = free_port(socket.SOCK_DGRAM)
    zport = free_port(socket.SOCK_STREAM)
    ctx = zmq.Context()
    sub = _subscriber(ctx, zport, b"status")
    serve = _serve_sensors(udp, zport, "--no-status", calibrate_seconds=0.5)
    sim = None

    def stats(until: float, pred: Any) -> dict:
        while time.monotonic() < until:
            if sub.poll(200):
                _topic, body = sub.recv_multipart()
                st = next(iter(payload.decode(body).get("source_stats", {}).values()), {})
                if pred(st):
                    return st
        raise AssertionError(f"status never matched (serve {serve.poll()}, sim {sim.poll() if sim else None})")

    try:
        time.sleep(1.0)
        sim = subprocess.Popen(
            [
                PY,
                "-m",
                "axisbridge",
                "simulate",
                "sensors",
                "--udp",
                f"127.0.0.1:{udp}",
                "--file",
                str(short),
                "--tpose-seconds",
                "0.8",
                "--calibration-poses",
                "T",
                "--transition-seconds",
                "0.2",
                "--loop",
                "--duration",
                "40",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        first = stats(time.monotonic() + 20, lambda st: st.get("calibrations", 0) >= 1 and st.get("solver") == "tracking")
        assert first["calibrations"] == 1 and first.get("recalibrations_requested", 0) == 0
        time.sleep(1.5)  # more than one pass: without the signal nothing calibrates again
        assert stats(time.monotonic() + 5, lambda st: True)["calibrations"] == 1
        serve.send_signal(signal.SIGUSR1)
        again = stats(time.monotonic() + 15, lambda st: st.get("calibrations", 0) >= 2)
        assert again["recalibrations_requested"] == 1 and again["solver"] == "tracking"
    finally:
        err = _interrupt(sim, serve)
        sub.close()
        ctx.term()
    assert serve.returncode == 0, err[serve]
    assert "recalibrate requested: 1 source(s)" in err[serve]


def test_simulate_sensors_can_keep_a_retargeted_take_s_contacts(tmp_path: Path, shared_data: Path) -> None:
    from axisbridge.kinematics.calc_convert import contact_point_positions, foot_joints
    from axisbridge.kinematics.fk import forward_kinematics

    truths = {}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        for flag in ([], ["--keep-contacts"]):
            truth = tmp_path / f"truth{len(flag)}.bvh"
            proc = subprocess.run(
                [
                    PY,
                    "-m",
                    "axisbridge",
                    "simulate",
                    "sensors",
                    "--udp",
                    f"127.0.0.1:{rx.getsockname()[1]}",
                    "--file",
                    str(shared_data / "meredith_walk.bvh"),
                    "--tpose-seconds",
                    "0.2",
                    "--calibration-poses",
                    "T",
                    "--transition-seconds",
                    "0",
                    "--truth",
                    str(truth),
                    "--duration",
                    "0.2",
                    *flag,
                ],  # the truth is written first
                capture_output=True,
                text=True,
                timeout=120,
            )
            assert proc.returncode == 0, proc.stderr
            assert ("its contacts kept" in proc.stderr) == bool(flag)
            truths[" ".join(flag)] = read_bvh(truth)
    for flag, take in truths.items():
        pos, quat = forward_kinematics(take.skeleton, take.motion)
        points = contact_point_positions(take.skeleton, pos, quat, foot_joints(take.skeleton))[100:]  # the walk
        slowest = np.linalg.norm(np.diff(points, axis=0), axis=-1).min(axis=1).sum()  # cm over the walk, in 3D
        assert (slowest < 10.0) == bool(flag), (flag, slowest)  # scaled: the slowest point slides


def test_kept_contacts_of_a_slower_take_hold_at_the_packet_rate(tmp_path: Path, shared_data: Path) -> None:
    # mixamo_zyx is at 30 Hz: retargeted first and resampled after, the frames interpolated between two still ones
    # move its planted point 3.2 cm over the 2.3 s (1.9 horizontally); resampled to 120 Hz first, the point is still in every frame
    from axisbridge.kinematics.calc_convert import contact_point_positions, foot_joints
    from axisbridge.kinematics.fk import forward_kinematics

    truth = tmp_path / "truth.bvh"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        proc = _simulate_mixamo(rx, shared_data, truth, "--duration", "0.2", "--keep-contacts")
    assert proc.returncode == 0, proc.stderr
    take = read_bvh(truth)
    assert take.frame_time == pytest.approx(1 / 120, rel=1e-3)
    pos, quat = forward_kinematics(take.skeleton, take.motion)
    points = contact_point_positions(take.skeleton, pos, quat, foot_joints(take.skeleton))[24:]  # the take
    slowest_3d = np.linalg.norm(np.diff(points, axis=0), axis=-1).min(axis=1).sum()  # cm over the take
    assert slowest_3d < 0.1, slowest_3d


def _simulate_mixamo(rx: socket.socket, shared_data: Path, truth: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    """``simulate sensors`` of the Mixamo capture to ``rx`` after a 0.2 s T-pose alone, writing its truth to ``truth``."""
    args = ["--udp", f"127.0.0.1:{rx.getsockname()[1]}", "--file", str(shared_data / "mixamo_zyx.bvh"), "--truth", str(truth)]
    poses = ["--tpose-seconds", "0.2", "--calibration-poses", "T", "--transition-seconds", "0"]
    return subprocess.run(
        [PY, "-m", "axisbridge", "simulate", "sensors", *args, *poses, *extra], capture_output=True, text=True, timeout=120
    )


def test_magnetometer_and_calibration_pose_options() -> None:
    src = UdpSensorSource.from_uri("sensors+udp://127.0.0.1:0?magnetometer=false&calibration_poses=false")
    assert src.solver.use_mag is False and src.solver.multi_pose is False
    default = UdpSensorSource.from_uri("sensors+udp://127.0.0.1:0")
    assert default.solver.use_mag is True and default.solver.multi_pose is True


def test_simulate_sensors_retargets_a_take_on_another_skeleton(tmp_path: Path, shared_data: Path) -> None:
    """A real capture on its own (Mixamo) skeleton: the CLI retargets it, --truth is the Axis take it encoded."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(30)
        truth = tmp_path / "truth.bvh"
        proc = _simulate_mixamo(rx, shared_data, truth)
        assert proc.returncode == 0, proc.stderr
        assert "retargeted onto the Axis template" in proc.stderr
        first = rx.recv(65536)
    assert first.endswith(b"\x00")  # a COBS-framed sensor packet
    take = read_bvh(truth)
    assert take.skeleton.n_joints == 59 and take.skeleton.joints[0] == "Hips"
    source = read_bvh(shared_data / "mixamo_zyx.bvh")
    assert take.n_frames >= round(source.n_frames * source.frame_time / take.frame_time) - 2  # the whole take, at 120 Hz
    tpose = round(0.2 / take.frame_time)
    span = round((source.n_frames - 1) * source.frame_time / take.frame_time) + 1  # the take's frames at 120 Hz
    assert take.n_frames - tpose >= span - 2  # after the T-pose
    assert np.ptp(take.motion[:tpose], axis=0).max() < 1e-6  # still in the T-pose
    assert np.ptp(take.motion[tpose:], axis=0).max() > 10  # then it moves


def test_simulate_sensors_refuses_a_take_it_cannot_map(tmp_path: Path) -> None:
    odd = tmp_path / "odd.bvh"
    odd.write_text(
        "HIERARCHY\nROOT Body\n{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
        "\tEnd Site\n\t{\n\t\tOFFSET 0 10 0\n\t}\n}\nMOTION\nFrames: 2\nFrame Time: 0.01\n0 0 0 0 0 0\n0 0 0 0 0 0\n"
    )
    proc = subprocess.run(
        [PY, "-m", "axisbridge", "simulate", "sensors", "--udp", "127.0.0.1:9", "--file", str(odd)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1
    assert "cannot retarget" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
