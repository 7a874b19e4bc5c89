"""Calibration guidance of a sensor source: the steps `serve` prints, the status message's `calibration`, the live line.

Real parts: `axisbridge serve` with a sensors+udp source, fed by `axisbridge simulate sensors` over UDP on loopback,
its stderr on a real pseudo-terminal (the live line is drawn only on one), its status read from the real ZeroMQ
socket; the solver-level test feeds the simulator's packets to a real BodySolver.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zmq
from _sockets import free_port

from axisbridge.cli.calibration import calibration_state, describe_step
from axisbridge.cli.status import render_status
from axisbridge.data import demo_path
from axisbridge.formats.bvh import read_bvh
from axisbridge.protocols import payload
from axisbridge.solver.body import BodySolver
from axisbridge.solver.guide import CalibrationEvent
from axisbridge_simulator.sensors import SensorSimulation

PY = sys.executable

SEQUENCE_LINES = [
    r"hold the T-pose still for 1\.5 s \(pose 1 of 5: T-pose, A-pose, S-pose, side lean, quarter turn\)",
    r"T-pose taken \(pose 1 of 5\)",
    r"T-pose result: sway \d+\.\d\d deg .*gyroscope bias up to \d+\.\d\d deg/s",
    r"hold the A-pose still for 2 s, 1 s at least \(pose 2 of 5",
    r"A-pose taken \(pose 2 of 5\)",
    r"A-pose result: residual \d+\.\d\d deg \(the largest over the modules",
    r"hold the S-pose still for 2 s",
    r"S-pose failed \(pose 3 of 5\): moved after 0\.\d+ s still, 1 s needed: hold the S-pose again, still for 2 s",
    r"S-pose taken \(pose 3 of 5\)",
    r"S-pose result: residual \d+\.\d\d deg",
    r"hold the side lean still",
    r"side lean taken \(pose 4 of 5\)",
    r"side lean result: residual",
    r"hold the quarter turn still",
    r"quarter turn taken \(pose 5 of 5\)",
    r"quarter turn result: residual",
    r"done with 5 of 5 poses: tracking",
]
"""The calibration lines serve prints for T, A, S (its first hold broken), L, Q, in this order."""


class _PtyReader(threading.Thread):
    """Collects what a child writes to a pseudo-terminal until it closes it."""

    def __init__(self, master: int) -> None:
        super().__init__(daemon=True)
        self.master = master
        self.chunks: list[bytes] = []
        self.lock = threading.Lock()

    def run(self) -> None:
        while True:
            try:
                data = os.read(self.master, 4096)
            except OSError:  # EIO: the child closed the terminal
                return
            if not data:
                return
            with self.lock:
                self.chunks.append(data)

    def text(self) -> str:
        with self.lock:
            return b"".join(self.chunks).decode(errors="replace")


def _calibration_lines(text: str) -> list[str]:
    """The calibration messages in terminal output: each starts a line of its own after the live line was cleared."""
    lines = []
    for raw in text.replace("\r\n", "\n").split("\n"):
        last = raw.split("\r")[-1].strip()  # what is left on the line after the live line was wiped
        if ": calibration: " in last:
            lines.append(last.split(": calibration: ", 1)[1])
    return lines


def _in_order(lines: list[str], patterns: list[str]) -> list[str]:
    """The patterns not found in order (each after the previous one's line) in ``lines``."""
    missing, at = [], 0
    for pattern in patterns:
        hit = next((i for i in range(at, len(lines)) if re.search(pattern, lines[i])), None)
        if hit is None:
            missing.append(pattern)
        else:
            at = hit + 1
    return missing


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="POSIX pseudo-terminals")
def test_serve_guides_the_calibration_on_the_terminal_and_in_the_status(tmp_path: Path) -> None:
    udp = free_port(socket.SOCK_DGRAM)
    zport = free_port(socket.SOCK_STREAM)
    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"status")
    sub.setsockopt(zmq.LINGER, 0)
    sub.connect(f"tcp://127.0.0.1:{zport}")
    master, slave = os.openpty()
    serve = subprocess.Popen(
        [PY, "-m", "axisbridge", "serve", "--source", f"sensors+udp://127.0.0.1:{udp}?calibrate_seconds=1.5"]
        + ["--sink", f"zmq+tcp://127.0.0.1:{zport}", "--duration", "120"],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=slave,
        env={**os.environ, "COLUMNS": "200"},  # the live line is cut to the terminal's width; a pty reports none
    )
    os.close(slave)
    reader = _PtyReader(master)
    reader.start()
    sim = None
    statuses: list[dict] = []
    try:
        end = time.monotonic() + 30
        while time.monotonic() < end and "Ctrl-C stops" not in reader.text():
            time.sleep(0.05)  # serve has bound its UDP port once it says what it runs
        sim = subprocess.Popen(
            [PY, "-m", "axisbridge", "simulate", "sensors", "--udp", f"127.0.0.1:{udp}", "--tpose-seconds", "3"]
            + ["--transition-seconds", "0.5", "--moved-hold", "S", "--seed", "3", "--duration", "60"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        end = time.monotonic() + 90
        while time.monotonic() < end:
            if sub.poll(100):
                statuses.append(payload.decode(sub.recv_multipart()[1]))
            if _in_order(_calibration_lines(reader.text()), SEQUENCE_LINES) == [] and any(
                _progress(st).get("state") == "tracking" for st in statuses
            ):
                break
    finally:
        for proc in (sim, serve):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in (sim, serve):
            if proc is not None:
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        reader.join(timeout=10)
        os.close(master)
        sub.close()
        ctx.term()
    text = reader.text()
    lines = _calibration_lines(text)
    assert _in_order(lines, SEQUENCE_LINES) == [], "\n".join(lines)
    assert serve.returncode == 0, text[-2000:]
    # the status message: the calibration state and the pose waited for, in the order of the sequence, then tracking
    progress = [_progress(st) for st in statuses]
    seen = [(p["state"], p["pose"]) for p in progress if p]
    calibrating = [pose for state, pose in seen if state == "calibrating"]
    assert calibrating and calibrating == sorted(calibrating) and set(calibrating) <= {1, 2, 3, 4, 5}, seen
    assert seen[-1] == ("tracking", 0), seen
    first = next(p for p in progress if p and p["state"] == "calibrating")
    assert first["poses"] == 5 and first["pose_name"] in ("T-pose", "A-pose", "S-pose", "side lean", "quarter turn")
    assert first["hold_s"] > 0
    last = progress[-1]
    assert last["failures"] >= 1 and last["residual_deg"] is not None and 0 <= last["residual_deg"] < 3
    # the live line on the terminal shows the calibration state of the source
    live = [part for part in re.split(r"[\r\n]", text) if "sensors+udp://127.0.0.1" in part and " | " in part]
    assert any(re.search(r"sensors\+udp://127\.0\.0\.1:\d+ calibrating \(pose [1-5] of 5\)", part) for part in live), live[-5:]
    assert any(re.search(r"sensors\+udp://127\.0\.0\.1:\d+ tracking", part) for part in live), live[-5:]


def _progress(status: dict) -> dict:
    stats = next(iter(status.get("source_stats", {}).values()), {})
    progress = stats.get("calibration")
    return progress if isinstance(progress, dict) else {}


def test_a_pose_over_the_residual_limit_is_dropped_and_asked_for_again() -> None:
    """A limit below the simulated poses' residuals: each further pose fails, is not used, and the same pose is
    asked for again (the solver's calibration keeps only the poses under the limit)."""
    sim = SensorSimulation(read_bvh(demo_path()).slice(0, 10), noise="realistic", seed=1, transition_seconds=0.5)
    solver = BodySolver(frame_time=sim.frame_time)
    solver.guide.residual_limit_deg = 0.05
    events: list[CalibrationEvent] = []
    for packet in sim.packets():
        solver.push(packet, 0)
        events += solver.calibration_events()
    failed = [e for e in events if e.kind == "failed"]
    assert failed and all(e.reason == "residual" and e.pose == 2 and e.residual_deg > 0.05 for e in failed), failed
    # the failure asks for the A-pose (pose 2) again, which the next still hold is taken as
    after = [(e.kind, e.pose) for e in events[events.index(failed[0]) :]]
    assert after[:2] == [("failed", 2), ("taken", 2)], after
    assert solver.counters["calibration_poses"] == 0  # no pose under the limit: the T-pose calibration alone
    assert solver.stats()["calibration"]["failures"] == len(failed)
    assert "not used: hold the A-pose again, still for 2 s" in describe_step(failed[0])
    assert "over the 0.05 deg limit" in describe_step(failed[0])


def test_the_t_pose_alone_when_the_further_poses_are_off() -> None:
    sim = SensorSimulation(read_bvh(demo_path()).slice(0, 10), noise="realistic", seed=1, calibration_poses=("T",))
    solver = BodySolver(frame_time=sim.frame_time, multi_pose=False)
    events: list[CalibrationEvent] = []
    for packet in sim.packets():
        solver.push(packet, 0)
        events += solver.calibration_events()
    assert [(e.kind, e.pose, e.poses) for e in events] == [("hold", 1, 1), ("taken", 1, 1), ("result", 1, 1), ("done", 1, 1)]
    assert describe_step(events[-1]) == "calibration: done with the T-pose alone (calibration_poses=false): tracking"
    assert solver.stats()["calibration"]["state"] == "tracking"


def test_status_line_shows_the_calibration_state_of_a_sensor_source() -> None:
    name = "sensors+udp://0.0.0.0:7010"
    calibrating = {"state": "calibrating", "pose": 2, "poses": 5, "pose_name": "A-pose", "hold_s": 2.0, "residual_deg": None}

    def line(state: str, progress: dict) -> str:
        return render_status(
            {"fps": {}, "sources": {name: state, "replay:x.bvh": "streaming"}, "source_stats": {name: {"calibration": progress}}}
        )

    assert f"{name} calibrating (pose 2 of 5)" in line("streaming", calibrating)
    assert f"{name} tracking" in line("streaming", {**calibrating, "state": "tracking", "pose": 0})
    assert f"{name} waiting for modules" in line("waiting", {**calibrating, "state": "waiting"})
    assert f"{name} reconnecting, calibrating (pose 2 of 5)" in line("reconnecting", calibrating)
    assert "replay:x.bvh streaming" in line("streaming", calibrating)  # a source without a calibration: its state
    assert calibration_state({"state": "calibrating", "pose": 1, "poses": 1}) == "calibrating (pose 1 of 1)"
