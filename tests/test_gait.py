"""The consistent walk (simulator/gait.py): feet that roll on still points, and the solver on it.

Everything here is measured on the motion the generator writes (forward
kinematics of its BVH rows), so a wrong pivot, an unreached ankle or a slide
shows up as a moving contact point.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from axisbridge.errors import ConfigError, SkeletonMismatchError
from axisbridge.formats.bvh import read_bvh
from axisbridge.kinematics.fk import forward_kinematics
from axisbridge.kinematics.rotations import quat_rotate
from axisbridge.skeleton import Skeleton
from axisbridge.solver.body import BodySolver
from axisbridge.solver.stance import contact_points
from axisbridge.take import Take
from axisbridge_simulator.gait import WalkParameters, walk_take
from axisbridge_simulator.sensors import SensorSimulation


def _contacts(take: Take) -> tuple[np.ndarray, np.ndarray]:
    """World hip (frames, 3) and the four heel / toe points (frames, 4, 3) of a take, cm."""
    sk = take.skeleton
    pos, rot = forward_kinematics(sk, take.motion)
    joints, offsets = contact_points(sk, (sk.index("LeftFoot"), sk.index("RightFoot")))
    return pos[:, 0], pos[:, joints] + quat_rotate(rot[:, joints], offsets)


@pytest.mark.parametrize("radius_cm", [0.0, 250.0])
def test_the_walk_always_stands_on_a_still_point_of_the_floor(radius_cm: float) -> None:
    take = walk_take(12.0, seed=3, params=WalkParameters(radius_cm=radius_cm))
    hip, c = _contacts(take)
    heights = c[:, :, 1]
    assert np.abs(heights.min(axis=1)).max() < 1e-6  # some point is on the floor every frame
    assert heights.min() > -1e-6  # none is below it
    step = np.linalg.norm(np.diff(c[:, :, [0, 2]], axis=0), axis=-1)  # (frames-1, 4) cm a frame
    on_floor = heights[:-1] < 1e-6
    still = np.where(on_floor, step, np.inf).min(axis=1)
    assert still.max() < 1e-6, still.max()  # one point on the floor does not move at all
    # ... while the walk covers the ground at its speed: 1.15 m/s by default
    path = np.linalg.norm(np.diff(hip[:, [0, 2]], axis=0), axis=-1).sum()
    assert path / take.duration == pytest.approx(115.0, rel=0.05)
    # and the feet really leave it: each foot's lowest point rises above the clearance in swing
    feet_low = heights.reshape(-1, 2, 2).min(axis=2)
    assert (feet_low.max(axis=0) > 3.0).all()


def test_laps_of_a_circle_turn_the_walker_round_and_keep_the_radius() -> None:
    take = walk_take(30.0, seed=1, params=WalkParameters(radius_cm=250.0))
    hip, _ = _contacts(take)
    forward = quat_rotate(forward_kinematics(take.skeleton, take.motion)[1][:, 0], np.array([0.0, 0.0, 1.0]))
    heading = np.unwrap(np.arctan2(forward[:, 0], forward[:, 2]))
    laps = (heading[-1] - heading[0]) / (2 * np.pi)
    assert laps == pytest.approx(30.0 * 115.0 / (2 * np.pi * 250.0), abs=0.1)
    centre = np.array([250.0, 0.0])
    radius = np.linalg.norm(hip[:, [0, 2]] - centre, axis=-1)
    assert np.abs(radius - 250.0).max() < 5.0  # the pelvis sways 2 cm about the centre line


def test_a_seed_reproduces_the_walk_and_another_seed_varies_the_steps() -> None:
    a, b, c = walk_take(6.0, seed=7), walk_take(6.0, seed=7), walk_take(6.0, seed=8)
    assert np.array_equal(a.motion, b.motion)
    assert not np.allclose(a.motion, c.motion)
    assert a.frame_time == pytest.approx(1 / 120) and a.n_frames == 720


def test_the_knees_bend_forward_and_the_walk_is_a_valid_bvh(tmp_path: Path) -> None:
    take = walk_take(4.0, seed=0)
    sk = take.skeleton
    pos, _ = forward_kinematics(sk, take.motion)
    for side in ("Left", "Right"):
        hip, knee, ankle = (pos[:, sk.index(f"{side}{j}")] for j in ("UpLeg", "Leg", "Foot"))
        # the knee lies ahead of the hip-ankle line (walking along +Z)
        mid = hip + (ankle - hip) * (np.sum((knee - hip) * (ankle - hip), -1) / np.sum((ankle - hip) ** 2, -1))[:, None]
        assert (knee[:, 2] - mid[:, 2] > 0).all()
    from axisbridge.formats.bvh import write_bvh

    write_bvh(take, tmp_path / "walk.bvh")
    back = read_bvh(tmp_path / "walk.bvh")
    assert back.n_frames == take.n_frames and back.skeleton.joints == sk.joints


def test_bad_walk_parameters_name_what_is_wrong() -> None:
    with pytest.raises(ConfigError, match="speed"):
        walk_take(5.0, params=WalkParameters(speed=3.0))  # strides the legs cannot reach
    with pytest.raises(ConfigError, match="radius_cm"):
        WalkParameters(radius_cm=-1.0)
    with pytest.raises(ConfigError, match="seconds"):
        walk_take(0.0)
    legless = Skeleton(("Hips", "Spine"), (-1, 0), np.zeros((2, 3)), (("Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation"),
                                                                        ("Yrotation", "Xrotation", "Zrotation")), name="legless")
    with pytest.raises(SkeletonMismatchError, match="LeftUpLeg"):
        walk_take(5.0, skeleton=legless)


def test_noise_free_solve_of_the_walk_keeps_the_hip_on_the_truth() -> None:
    # with a truth whose feet do not slide, the stance tracker's hip follows it: what is left is the solver's own
    # (measured 1.0 cm over these 10 s and 11.5 m; the demo walk, whose feet slide, ends 11 cm off in 8.9 s)
    sim = SensorSimulation(walk_take(10.0, seed=2), noise="none", seed=0)
    solver = BodySolver(sim.truth.skeleton)
    poses = {pose.sequence: pose for p in sim.packets() if (pose := solver.solve(p)) is not None}
    frames = np.arange(sim.take_start, sim.n_frames)
    hip = np.stack([poses[i].positions[0] for i in frames])
    true_hip = forward_kinematics(sim.truth.skeleton, sim.truth.motion)[0][frames, 0]
    err = (hip - true_hip)[:, [0, 2]]
    travel = np.linalg.norm(true_hip[-1, [0, 2]] - true_hip[0, [0, 2]])
    assert travel > 900.0  # cm: it did walk
    assert np.linalg.norm(err[-1] - err[0]) < 2.0, err[-1] - err[0]
    assert solver.stance.switches > 20  # every step changed the pinned point


def test_simulate_walk_writes_the_walk_and_refuses_bad_options(run_cli, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "walk.bvh"
    proc = run_cli("simulate", "walk", "--out", out, "--seconds", "3", "--seed", "4", "--radius", "300")
    assert proc.returncode == 0, proc.stderr
    assert "360 frames" in proc.stderr and "300 cm circle" in proc.stderr
    take = read_bvh(out)
    assert np.allclose(take.motion, walk_take(3.0, seed=4, params=WalkParameters(radius_cm=300.0)).motion, atol=1e-3)
    bad = run_cli("simulate", "walk", "--out", out, "--radius", "-2")
    assert bad.returncode != 0 and "--radius" in bad.stderr and "Traceback" not in bad.stderr
    fast = run_cli("simulate", "walk", "--out", out, "--speed", "3")
    assert fast.returncode != 0 and "speed" in fast.stderr and "Traceback" not in fast.stderr
