"""``axisbridge compare``: a solved take scored against its truth, rows matched by frame number.

Known perturbations of the bundled demo give the expected errors in closed form; the last test is the user's
flow with the real processes: ``simulate sensors --truth`` into ``serve --sink record:`` over UDP, then ``compare``.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _sockets import free_port

from axisbridge.data import demo_path
from axisbridge.errors import ComparisonError, SkeletonMismatchError
from axisbridge.formats.bvh import read_bvh, write_bvh
from axisbridge.formats.mcap import load_mcap_numbered, save_mcap
from axisbridge.kinematics.fk import forward_kinematics, motion_from_pose
from axisbridge.kinematics.rotations import quat_from_axis_angle, quat_mul, quat_rotate
from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.solver.accuracy import END_EFFECTORS
from axisbridge.solver.accuracy import score_take as compare
from axisbridge.take import Take


@pytest.fixture(scope="module")
def truth() -> Take:
    return read_bvh(demo_path()).slice(0, 240)


def turned(take: Take, deg: float, drift_cm_s: float = 0.0) -> Take:
    """``take`` with every global rotation turned ``deg`` about the vertical (Y) and the hip moved ``drift_cm_s`` along X."""
    sk = take.skeleton
    pos, quat = forward_kinematics(sk, take.motion)
    turn = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.radians(deg))
    hip = pos[:, 0] + np.outer(np.arange(take.n_frames) * take.frame_time * drift_cm_s, [1.0, 0.0, 0.0])
    return Take(sk, motion_from_pose(sk, quat_mul(turn, quat), hip, template=take.motion), take.frame_time, take.name)


def test_a_turned_take_is_off_by_the_turn_and_a_moving_hip_by_its_speed(truth: Take) -> None:
    r = compare(turned(truth, 2.0, drift_cm_s=0.5), np.arange(truth.n_frames), truth)
    assert r["frames"] == truth.n_frames and r["missing_frames"] == 0
    assert r["orientation_mean_deg"] == pytest.approx(2.0, abs=1e-3)
    assert r["orientation_max_deg"] == pytest.approx(2.0, abs=1e-3)
    # each end effector (its End Site, or the joint where it has none: the hands) seen from the hip, turned 2 deg about Y:
    # off by its horizontal length times 2 sin(1 deg)
    sk = truth.skeleton
    pos, quat = forward_kinematics(sk, truth.motion)
    ends = [sk.index(n) for n in END_EFFECTORS]
    tips = pos[:, ends] + quat_rotate(quat[:, ends], np.stack([sk.end_sites.get(n, np.zeros(3)) for n in END_EFFECTORS])) - pos[:, :1]
    expected = np.linalg.norm(tips[..., [0, 2]], axis=-1) * 2 * np.sin(np.radians(1.0))
    assert r["end_effector_mean_cm"] == pytest.approx(float(expected.mean()), rel=1e-3)
    assert r["hip_drift_cm_per_min"] == pytest.approx(30.0 * (truth.n_frames - 1) / truth.n_frames, rel=1e-6)
    assert r["targets_met"] == {
        "orientation_mean_deg": True,
        "orientation_p95_deg": True,
        "end_effector_mean_cm": True,
        "hip_drift_cm_per_min": False,
    }
    exact = compare(truth, np.arange(truth.n_frames), truth)
    assert exact["orientation_max_deg"] < 1e-3 and exact["end_effector_mean_cm"] < 1e-6 and exact["hip_drift_cm_per_min"] < 1e-6


def test_a_recording_lines_up_by_its_frame_numbers(truth: Take, tmp_path: Path) -> None:
    # what a sensor source publishes: frames from 40 on (after the calibration), 10 lost on the way
    numbers = np.r_[40:120, 130:240]
    solved = Take(truth.skeleton, turned(truth, 1.0).motion[numbers], truth.frame_time, "alice")
    rec = tmp_path / "out.mcap"
    save_mcap(solved, rec, calc=False, frame_numbers=numbers)
    back, got = load_mcap_numbered(rec)
    assert np.array_equal(got, numbers)
    r = compare(back, got, truth)
    assert (r["frames"], r["first_frame"], r["last_frame"], r["missing_frames"]) == (190, 40, 239, 10)
    assert r["orientation_mean_deg"] == pytest.approx(1.0, abs=1e-3)  # float32 on the wire
    assert compare(back, got, truth, start=200)["frames"] == 40
    shifted = compare(back, np.arange(got.size), truth)  # the same rows taken as frames 0.. are another pose
    assert shifted["orientation_mean_deg"] > 2.0


def test_takes_that_cannot_be_compared_are_refused(truth: Take) -> None:
    other = axis_neuron_skeleton(with_displacement=True)  # the same joints, 6 channels each: another layout
    assert not other.same_layout(truth.skeleton)
    with pytest.raises(SkeletonMismatchError, match="same avatar"):
        compare(Take(other, np.zeros((2, other.n_channels)), truth.frame_time), np.arange(2), truth)
    with pytest.raises(ComparisonError, match="no SOLVED frame is among TRUTH's frames 0-239"):
        compare(truth, np.arange(truth.n_frames) + 1000, truth)


def test_the_command_prints_the_scores_and_refuses_bad_input_in_one_line(truth: Take, tmp_path: Path, run_cli) -> None:
    write_bvh(truth, tmp_path / "truth.bvh")
    write_bvh(turned(truth, 2.0), tmp_path / "solved.bvh")
    out = run_cli("compare", "solved.bvh", "truth.bvh")
    assert out.returncode == 0, out.stderr
    assert "240 frames" in out.stdout and "mean 2.00 deg (target <= 3: met)" in out.stdout
    js = run_cli("compare", "solved.bvh", "truth.bvh", "--json", "--start", "100")
    assert json.loads(js.stdout)["frames"] == 140
    for args, code, message in (
        (("missing.mcap", "truth.bvh"), 2, "SOLVED: no such file"),
        (("solved.bvh", "truth.bvh", "--start", "-1"), 2, "--start"),
        (("solved.bvh", "truth.bvh", "--start", "5000"), 1, "no SOLVED frame"),
    ):
        bad = run_cli("compare", *args)
        assert bad.returncode == code and message in bad.stderr and "Traceback" not in bad.stderr, bad.stderr
        assert len(bad.stderr.strip().splitlines()) == 1


def test_a_file_without_frame_numbers_is_placed_by_first_frame(truth: Take, tmp_path: Path, run_cli) -> None:
    write_bvh(truth, tmp_path / "truth.bvh")
    write_bvh(truth.slice(100), tmp_path / "late.bvh")  # what `convert out.mcap` gives: rows from the first published frame
    off = run_cli("compare", "late.bvh", "truth.bvh")
    assert off.returncode == 0 and "do the rows line up?" in off.stderr and "--first-frame" in off.stderr
    placed = run_cli("compare", "late.bvh", "truth.bvh", "--first-frame", "100", "--json")
    r = json.loads(placed.stdout)
    assert (r["frames"], r["first_frame"]) == (140, 100) and r["orientation_max_deg"] < 1e-3 and placed.stderr == ""
    save_mcap(truth, tmp_path / "rec.mcap", calc=False)
    refused = run_cli("compare", "rec.mcap", "truth.bvh", "--first-frame", "5")
    assert refused.returncode == 2 and "carry their own numbers" in refused.stderr


def test_a_sensor_run_recorded_by_serve_scores_against_the_simulator_s_truth(truth: Take, tmp_path: Path) -> None:
    take, truth_path, rec = tmp_path / "take.bvh", tmp_path / "truth.bvh", tmp_path / "out.mcap"
    write_bvh(truth.slice(0, 120), take)
    port = free_port(socket.SOCK_DGRAM)
    py = sys.executable
    serve = subprocess.Popen(
        [
            py,
            "-m",
            "axisbridge",
            "serve",
            "--no-status",
            "--source",
            f"sensors+udp://127.0.0.1:{port}?skeleton={take}",
            "--sink",
            f"record:{rec}",
            "--duration",
            "60",
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        time.sleep(1.5)  # serve binds its port; the simulator's T-pose outlasts a late start
        sim = subprocess.run(
            [
                py,
                "-m",
                "axisbridge",
                "simulate",
                "sensors",
                "--file",
                str(take),
                "--udp",
                f"127.0.0.1:{port}",
                "--noise",
                "none",
                "--calibration-poses",
                "T",
                "--tpose-seconds",
                "2.5",
                "--transition-seconds",
                "0.5",
                "--truth",
                str(truth_path),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert sim.returncode == 0, sim.stderr
        time.sleep(0.5)
    finally:
        serve.send_signal(signal.SIGINT)
        err = serve.communicate(timeout=30)[1]
    assert serve.returncode == 0, err
    start = int(sim.stderr.split("take from frame ")[1].split(",")[0])
    offset = int(sim.stderr.split("its own frame ")[1].split(" ")[0])  # the run-in plays the take's frames before it
    out = subprocess.run(
        [py, "-m", "axisbridge", "compare", str(rec), str(truth_path), "--start", str(start), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert offset == 10  # the run-in of a 0.5 s transition: 1/6 s
    # every frame of the take from there on, by number
    assert (r["frames"], r["first_frame"], r["missing_frames"]) == (120 - offset, start, 0)
    assert r["orientation_mean_deg"] < 0.5 and r["end_effector_mean_cm"] < 0.5, r  # noise-free sensors
