"""The motion the sensor simulator puts its modules through outside the take: the quarter turn and the transitions.

The truth is read as the solver and the benchmarks see it: contact points from
:func:`axisbridge.kinematics.calc_convert.contact_points` (heel and toe of each
foot), local rotations from :func:`axisbridge.kinematics.fk.local_rotations`.
"""

from __future__ import annotations

import re
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from axisbridge.data import demo_path
from axisbridge.formats.bvh import read_bvh
from axisbridge.kinematics.calc_convert import contact_points, place_points
from axisbridge.kinematics.fk import forward_kinematics, local_rotations
from axisbridge.kinematics.rotations import quat_mul, quat_rotate
from axisbridge.retarget import retarget_to_axis
from axisbridge.take import Take
from axisbridge_simulator.gait import walk_take
from axisbridge_simulator.pose_motion import yaw
from axisbridge_simulator.sensors import RUN_IN_SECONDS, SensorSimulation, resample_take

MATCH_EPS_DEG = 1.5
"""How far a joint may bend beyond its two ends in the transition into the take (deg): the velocity match's 1 deg
(``pose_motion.MATCH_DEG``) plus the 6 decimals of the --truth BVH."""


@pytest.fixture(scope="module")
def demo() -> Take:
    return read_bvh(demo_path())


def _points(take: Take) -> np.ndarray:
    """(frames, 4, 3) left heel, left toe, right heel, right toe (cm, world)."""
    sk = take.skeleton
    pos, quat = forward_kinematics(sk, take.motion)
    joints, offsets = contact_points(sk, (sk.index("LeftFoot"), sk.index("RightFoot")))
    out: np.ndarray = place_points(pos, quat, joints, offsets)
    return out


def _heading_deg(quat: np.ndarray) -> np.ndarray:
    """Facing of segments (..., 4) about the vertical: where their +Z points, deg from +Z towards +X."""
    z = quat_rotate(quat, np.array([0.0, 0.0, 1.0]))
    out: np.ndarray = np.degrees(np.arctan2(z[..., 0], z[..., 2]))
    return out


def test_the_quarter_turn_pivots_on_a_planted_foot(demo: Take) -> None:
    """Over the transition into Q (from the upright A pose), at every frame step one foot's heel and toe stay put
    in 3D; the body, the feet included, turns by 90 deg."""
    sim = SensorSimulation(demo.slice(0, 10), noise="none", seed=0, calibration_poses=("T", "A", "Q"))
    n_p = int(round(sim.pose_seconds * sim.rate_hz))
    a_end, q_start = sim.pose_starts[1] + n_p - 1, sim.pose_starts[2]
    pts = _points(sim.truth)[a_end : q_start + 1]
    step = np.linalg.norm(np.diff(pts, axis=0), axis=2)  # (steps, 4) cm
    per_foot = np.maximum(step[:, 0::2], step[:, 1::2])  # a foot moves as much as the faster of its heel and toe
    planted = per_foot.argmin(axis=1)
    assert per_foot.min(axis=1).sum() < 0.1, f"the planted foot slid {per_foot.min(axis=1).sum():.2f} cm in total"
    assert set(planted.tolist()) == {0, 1}, "each foot is planted in turn: the other one steps"
    assert per_foot.sum(axis=0).min() > 10.0, "both feet step round"
    heights = pts[:, :, 1]
    floor = heights.min()
    assert (heights[np.arange(len(step)), 2 * planted] - floor).max() < 2.0, "the planted foot stands on the floor"
    sk = sim.truth.skeleton
    _, quat = forward_kinematics(sk, sim.truth.motion[[a_end, q_start]])
    turned = np.diff(_heading_deg(quat[:, [sk.index(n) for n in ("Hips", "LeftFoot", "RightFoot", "Head")]]), axis=0)
    np.testing.assert_allclose(turned, 90.0, atol=0.5)


def _truth_from_cli(tmp_path: Path) -> tuple[Take, int]:
    """The --truth of ``simulate sensors`` on the demo (sent for 0.1 s to a UDP socket of ours), and the frame the take
    starts at (from the command's stderr)."""
    out = tmp_path / "truth.bvh"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        port = rx.getsockname()[1]
        argv = ["simulate", "sensors", "--udp", f"127.0.0.1:{port}", "--truth", str(out), "--duration", "0.1", "--noise", "none"]
        proc = subprocess.run([sys.executable, "-m", "axisbridge", *argv], capture_output=True, text=True, timeout=120, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        rx.settimeout(5.0)
        assert len(rx.recv(65536)) > 0  # it did send
    found = re.search(r"take from frame (\d+)", proc.stderr)
    assert found, proc.stderr
    return read_bvh(out), int(found.group(1))


def test_the_transition_into_the_take_bends_no_joint_beyond_its_ends(tmp_path: Path) -> None:
    """Every joint's local rotation angle through the blend into the take's first frame (the transition before the
    run-in, which plays the take's own frames) stays within the larger of its two ends."""
    truth, take_start = _truth_from_cli(tmp_path)
    sk = truth.skeleton
    n_b = 120  # the default 1 s transition at 120 Hz
    n_w = int(round(RUN_IN_SECONDS * 120))
    _, quat = forward_kinematics(sk, truth.motion[take_start - n_b - 1 : take_start - n_w + 1])
    local = local_rotations(sk, quat)
    bend = np.degrees(2 * np.arccos(np.clip(np.abs(local[..., 0]), 0.0, 1.0)))  # (frames, joints)
    excess = bend.max(axis=0) - np.maximum(bend[0], bend[-1])
    worst = int(excess.argmax())
    assert excess[worst] < MATCH_EPS_DEG, (
        f"{sk.joints[worst]} bends {bend[:, worst].max():.1f} deg between ends of {bend[0, worst]:.1f} and {bend[-1, worst]:.1f}"
    )
    for name in ("Neck", "Spine", "Spine1", "Spine2", "Head"):
        j = sk.index(name)
        assert bend[:, j].max() <= max(bend[0, j], bend[-1, j]) + MATCH_EPS_DEG, name


def test_the_take_part_is_the_take_placed_from_the_last_pose(demo: Take) -> None:
    """From ``take_start`` on, the truth is the take resampled to 120 Hz from its frame ``take_offset`` (the run-in
    plays the frames before it), turned about the vertical by ``take_turn`` and shifted by ``take_shift``: its stance
    foot faces as in the last pose and its lower contact point at the take's first frame stands where that point stands
    in the last pose; and the packets there do not depend on what the calibration poses were (the readings see neither
    the place nor the heading)."""
    take = demo.slice(0, 240)
    kw = {"noise": "realistic", "seed": 4, "magnetometer": False}
    sim = SensorSimulation(take, calibration_poses=("T", "S", "Q"), **kw)
    sk = take.skeleton
    ref = resample_take(take, sim.frame_time)
    k = sim.take_offset
    assert k == 20  # the 1/3 s run-in reaches the take's frame 20 (1/6 s at 120 Hz)
    assert sim.take_frames == ref.n_frames - k == sim.n_frames - sim.take_start
    pos_r, quat_r = forward_kinematics(sk, ref.motion[k:])
    pos_t, quat_t = forward_kinematics(sk, sim.truth.motion[sim.take_start :])
    turn = yaw(sim.take_turn)
    lt, lr = local_rotations(sk, quat_t), local_rotations(sk, quat_r)
    lr[:, 0] = quat_mul(turn, lr[:, 0])
    np.testing.assert_allclose(lt * np.sign(lt[..., :1]), lr * np.sign(lr[..., :1]), atol=1e-6)
    np.testing.assert_allclose(pos_t[:, 0], quat_rotate(turn, pos_r[:, 0]) + sim.take_shift, atol=1e-4)
    # the take's first frame, at rest where the run-in starts, stands its stance foot's lower point on the last pose's
    pts = _points(sim.truth)
    first, last = pts[sim.take_start - k * 2], pts[sim.take_start - 121]
    stance = int(np.argmin(np.linalg.norm(first - last, axis=1)))
    np.testing.assert_allclose(first[stance], last[stance], atol=1e-6)
    assert first[stance, 1] <= first[stance ^ 1, 1] + 1e-9  # the lower of that foot's heel and toe
    other = SensorSimulation(take, calibration_poses=("T", "A", "L"), **kw)
    assert other.take_start == sim.take_start
    a = sim.readings(0, sim.n_frames)
    b = other.readings(0, other.n_frames)
    s = sim.take_start - 2 * k + 1  # the run-in's first packet differences against the blend's last frame
    for x, y in zip(a, b):
        np.testing.assert_allclose(x[s:], y[s:], rtol=0, atol=1e-9)  # the same up to the rounding of another place
        assert not np.array_equal(x[:s], y[:s])


TAKE_IN_CM = 1.0
"""How far (cm, summed over the last second before the take) the still foot's weight-bearing point may move."""


def _stance_slide(pts: np.ndarray) -> float:
    """Summed motion (cm) over ``pts`` (frames, 4, 3) of the weight-bearing points: per frame step, of the two feet,
    the slower one's lower contact point (heel or toe, the lower one at the step's first frame)."""
    step = np.linalg.norm(np.diff(pts, axis=0), axis=2)
    lower = [np.where(pts[:-1, 2 * f, 1] <= pts[:-1, 2 * f + 1, 1], step[:, 2 * f], step[:, 2 * f + 1]) for f in (0, 1)]
    return float(np.min(lower, axis=0).sum())


@pytest.mark.parametrize("which", ["mixamo_zyx", "straight walk"])
def test_the_take_in_keeps_a_foot_planted(shared_data: Path, which: str) -> None:
    """Into a take that starts walking, through the last second before ``take_start`` one foot always stands still on
    its weight-bearing point (the heel of a heel strike, the toe of a rising heel): the body turns and steps into the
    take's first pose on it, then the run-in plays the take's own first frames from rest, its stance foot planted."""
    take = retarget_to_axis(read_bvh(shared_data / "mixamo_zyx.bvh")) if which == "mixamo_zyx" else walk_take(4.0, seed=100)
    sim = SensorSimulation(take, noise="none", seed=0)
    pts = _points(sim.truth)[sim.take_start - 120 : sim.take_start + 1]  # the default 1 s transition
    slide = _stance_slide(pts)
    assert slide < TAKE_IN_CM, f"the slower foot moved {slide:.2f} cm in the last second before the take"


PLANTED_CM = 0.5
"""How far (cm, summed over a transition) the planted foot's contact points may move, and a sole may miss the floor."""


def _holds(sim: SensorSimulation) -> list[tuple[int, int]]:
    """(first, last) frame of each calibration pose's still hold (the T-pose's, then each further pose's last one)."""
    n_p = int(round(sim.pose_seconds * sim.rate_hz))
    return [(0, sim.tpose_frames - 1)] + [(s, s + n_p - 1) for s in sim.pose_starts[1:]]


def _planted_slide(pts: np.ndarray, floor: float) -> float:
    """Summed motion (cm) of the planted foot over ``pts`` (frames, 4, 3): per frame step, of the two feet, the slower
    one's contact points that stay on the floor (within :data:`PLANTED_CM` of ``floor``) throughout (a heel rising
    onto the ball of the foot is not planted, its toe is). A stretch in which no point stays on the floor slides
    without bound."""
    step = np.linalg.norm(np.diff(pts, axis=0), axis=2)
    down = (np.abs(pts[..., 1] - floor) < PLANTED_CM).all(axis=0)
    per_foot = [step[:, [2 * f + k for k in (0, 1) if down[2 * f + k]]].max(axis=1) for f in (0, 1) if down[2 * f : 2 * f + 2].any()]
    return float(np.min(per_foot, axis=0).sum()) if per_foot else float("inf")


def test_every_calibration_transition_keeps_a_foot_planted(demo: Take) -> None:
    """T -> A -> S -> L: at every frame step the slower foot's contact points that stay on the floor stay put in 3D
    (the heel may rise onto the ball of the foot, the toe stays); the quarter turn has its own test."""
    sim = SensorSimulation(demo.slice(0, 10), noise="none", seed=0, calibration_poses=("T", "A", "S", "L"))
    pts = _points(sim.truth)
    holds = _holds(sim)
    for (_, end), (start, _), name in zip(holds, holds[1:], ("A", "S", "L")):
        slide = _planted_slide(pts[end : start + 1], pts[0, :, 1].min())
        assert slide < PLANTED_CM, f"into {name}: the planted foot slid {slide:.2f} cm"


def test_the_side_lean_stands_both_feet_on_the_floor(demo: Take) -> None:
    """In the L pose the lower sole point (heel or toe) of each foot is at the floor the T-pose stands on (its lower
    foot's soles): the lean hikes the hip over one bent knee instead of lifting a foot or sinking one into the floor."""
    sim = SensorSimulation(demo.slice(0, 10), noise="none", seed=0, calibration_poses=("T", "A", "L"))
    pts = _points(sim.truth)
    floor = pts[0, :, 1].min()
    lean = sim.pose_starts[2]
    soles = pts[lean, :, 1].reshape(2, 2).min(axis=1) - floor
    assert np.abs(soles).max() < PLANTED_CM, f"the soles stand {soles.round(2)} cm from the floor"


@pytest.mark.parametrize("pose", ["S", "L"])
def test_a_broken_hold_moves_on_planted_feet(demo: Take, pose: str) -> None:
    """The movement that breaks a hold (back towards the previous pose and back) keeps the planted foot in place."""
    sim = SensorSimulation(demo.slice(0, 10), noise="none", seed=0, calibration_poses=("T", "A", "S", "L"), moved_hold=pose)
    pts = _points(sim.truth)
    i = ("T", "A", "S", "L").index(pose)
    n_b = int(round(1.0 * sim.rate_hz))  # the default 1 s transition
    broken = _holds(sim)[i - 1][1] + n_b  # the first, broken hold starts where the transition into the pose ends
    slide = _planted_slide(pts[broken : sim.pose_starts[i] + 1], pts[0, :, 1].min())
    assert slide < PLANTED_CM, f"the broken hold of {pose} slid the planted foot {slide:.2f} cm"
