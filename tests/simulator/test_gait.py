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
from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.model.skeleton import Skeleton
from axisbridge.solver.body import BodySolver
from axisbridge.solver.stance import StanceTracker
from axisbridge.take import Take
from axisbridge_simulator.gait import WalkParameters, walk_take
from axisbridge_simulator.sensors import SensorSimulation


def _contacts(take: Take) -> tuple[np.ndarray, np.ndarray]:
    """World hip (frames, 3) and the four heel / toe points (frames, 4, 3) of a take, cm."""
    sk = take.skeleton
    pos, rot = forward_kinematics(sk, take.motion)
    return pos[:, 0], StanceTracker(sk, (sk.index("LeftFoot"), sk.index("RightFoot"))).points(pos, rot)


def _bent_skeleton() -> Skeleton:
    """The Axis template with knees and ankles whose rest offsets are not along -Y."""
    sk = axis_neuron_skeleton(name="bent")
    offsets = sk.offsets.copy()
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        offsets[sk.index(f"{side}Leg")] = (sign * 1.0, -42.0, 2.0)
        offsets[sk.index(f"{side}Foot")] = (0.0, -43.0, -2.0)
    return Skeleton(sk.joints, sk.parents, offsets, sk.channels, sk.end_sites, "bent")


@pytest.mark.parametrize(
    ("speed", "cycle_s", "radius_cm", "seed", "bent"),
    [
        (1.15, 1.06, 0.0, 3, False),
        (1.15, 1.06, 250.0, 3, False),
        (0.8, 1.2, 150.0, 5, False),
        (1.4, 0.98, 500.0, 1, False),
        (1.15, 1.06, 0.0, 2, True),
    ],
)
def test_the_walk_always_stands_on_still_points_of_the_floor(speed: float, cycle_s: float, radius_cm: float, seed: int, bent: bool) -> None:
    walk = WalkParameters(speed=speed, cycle_s=cycle_s, radius_cm=radius_cm)
    take = walk_take(12.0, seed=seed, params=walk, skeleton=_bent_skeleton() if bent else None)
    hip, c = _contacts(take)
    heights = c[:, :, 1]
    assert np.abs(heights.min(axis=1)).max() < 1e-6  # some point is on the floor every frame
    assert heights.min() > -1e-6  # none is below it
    step = np.linalg.norm(np.diff(c[:, :, [0, 2]], axis=0), axis=-1)  # (frames-1, 4) cm a frame
    planted = (heights[:-1] < 1e-6) & (heights[1:] < 1e-6)  # on the floor in both frames
    assert planted.any(axis=1).all()  # every frame step has a point on the floor in both of its frames
    assert step[planted].max() < 1e-6, step[planted].max()  # every point on the floor stays where it is
    # ... while the walk covers the ground at its speed
    path = np.linalg.norm(np.diff(hip[:, [0, 2]], axis=0), axis=-1).sum()
    assert path / take.duration == pytest.approx(100.0 * speed, rel=0.03)
    # and each foot leaves it in every swing, lifted well clear of the floor
    for foot in (0, 1):
        low = heights[:, 2 * foot : 2 * foot + 2].min(axis=1)
        off = np.flatnonzero(np.diff((low > 0.5).astype(int)))  # lift-offs and landings
        swings = [low[a : b + 1].max() for a, b in zip(off[::2], off[1::2], strict=False)]
        assert len(swings) >= take.duration / cycle_s - 3, len(swings)
        assert min(swings) > 5.0, min(swings)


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


@pytest.mark.parametrize("radius_cm", [0.0, 200.0])
def test_the_knees_bend_forward_and_the_walk_is_a_valid_bvh(tmp_path: Path, radius_cm: float) -> None:
    take = walk_take(6.0, seed=0, params=WalkParameters(radius_cm=radius_cm))
    sk = take.skeleton
    pos, rot = forward_kinematics(sk, take.motion)
    forward = quat_rotate(rot[:, 0], np.array([0.0, 0.0, 1.0]))  # the pelvis' facing
    for side in ("Left", "Right"):
        hip, knee, ankle = (pos[:, sk.index(f"{side}{j}")] for j in ("UpLeg", "Leg", "Foot"))
        # the knee lies ahead of the hip-ankle line, bent between 5 and 80 deg
        mid = hip + (ankle - hip) * (np.sum((knee - hip) * (ankle - hip), -1) / np.sum((ankle - hip) ** 2, -1))[:, None]
        assert (np.sum((knee - mid) * forward, axis=-1) > 0).all()
        thigh, shank = knee - hip, ankle - knee
        flexion = np.degrees(np.arccos(np.sum(thigh * shank, -1) / np.linalg.norm(thigh, axis=-1) / np.linalg.norm(shank, axis=-1)))
        assert 5.0 < flexion.min() and flexion.max() < 80.0, (flexion.min(), flexion.max())
    from axisbridge.formats.bvh import write_bvh

    write_bvh(take, tmp_path / "walk.bvh")
    back = read_bvh(tmp_path / "walk.bvh")
    assert back.skeleton.joints == sk.joints and np.allclose(back.motion, take.motion, atol=1e-3)


@pytest.mark.parametrize(
    ("call", "key", "reason"),
    [
        (lambda: walk_take(5.0, params=WalkParameters(speed=3.0)), "speed", "longer than the legs reach"),
        (lambda: walk_take(5.0, params=WalkParameters(speed=1.8)), "speed", "crouches the pelvis"),
        (lambda: WalkParameters(radius_cm=-1.0), "radius_cm", "must be at least 0"),
        (lambda: WalkParameters(radius_cm=50.0), "radius_cm", "or at least 100 cm"),  # a spin, not a walk
        (lambda: WalkParameters(radius_cm=float("inf")), "radius_cm", "finite"),
        (lambda: WalkParameters(heel_strike_deg=-20.0), "heel_strike_deg", "from 0 to 30"),
        (lambda: WalkParameters(toe_off_deg=90.0), "toe_off_deg", "from 0 to 60"),
        (lambda: walk_take(0.0), "seconds", "more than 0"),
        (lambda: walk_take(0.001), "seconds", "two frames"),
        (lambda: walk_take(5.0, seed=-1), "seed", "at least 0"),
    ],
)
def test_bad_walk_parameters_name_what_is_wrong(call, key: str, reason: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ConfigError, match=reason) as err:
        call()
    assert err.value.key == key


def test_a_skeleton_the_walk_cannot_use_is_refused() -> None:
    legless = Skeleton(
        ("Hips", "Spine"),
        (-1, 0),
        np.zeros((2, 3)),
        (("Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation"), ("Yrotation", "Xrotation", "Zrotation")),
        name="legless",
    )
    with pytest.raises(SkeletonMismatchError, match="LeftUpLeg"):
        walk_take(5.0, skeleton=legless)
    sk = axis_neuron_skeleton()
    toeless = Skeleton(sk.joints, sk.parents, sk.offsets, sk.channels, {k: v for k, v in sk.end_sites.items() if k != "LeftFoot"})
    with pytest.raises(SkeletonMismatchError, match="LeftFoot to end in an End Site"):
        walk_take(5.0, skeleton=toeless)


def test_noise_free_solve_of_the_walk_keeps_the_hip_on_the_truth() -> None:
    # with a truth whose feet do not slide, the stance tracker's hip follows it over a 5 s walk after a T-pose: what is
    # left is the solver's own
    seconds = 5.0
    sim = SensorSimulation(
        walk_take(seconds, seed=2), noise="none", seed=0, tpose_seconds=2.5, transition_seconds=0.5, calibration_poses=("T",)
    )
    solver = BodySolver(sim.truth.skeleton)
    poses = {pose.sequence: pose for p in sim.packets() if (pose := solver.solve(p)) is not None}
    frames = np.arange(sim.take_start, sim.n_frames)
    hip = np.stack([poses[i].positions[0] for i in frames])
    true_hip = forward_kinematics(sim.truth.skeleton, sim.truth.motion)[0][frames, 0]
    err = (hip - true_hip)[:, [0, 2]]
    travel = np.linalg.norm(true_hip[-1, [0, 2]] - true_hip[0, [0, 2]])
    assert travel > 500.0  # cm: it did walk
    assert np.linalg.norm(err[-1] - err[0]) < 4.0, err[-1] - err[0]  # cm
    steps = 2 * seconds / WalkParameters().cycle_s
    sides = [poses[i].stance for i in frames]
    assert sum(a != b for a, b in zip(sides, sides[1:])) >= steps - 1  # foot to foot in every step
    assert solver.stance.switches >= 1.2 * steps  # and heel to toe in many (a flat foot's toe and heel are both still)


def test_simulate_walk_writes_the_walk_and_refuses_bad_options(run_cli, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "walk.bvh"
    proc = run_cli("simulate", "walk", "--out", out, "--seconds", "3", "--seed", "4", "--radius", "300")
    assert proc.returncode == 0, proc.stderr
    assert "360 frames" in proc.stderr and "300 cm circle" in proc.stderr
    take = read_bvh(out)
    assert np.allclose(take.motion, walk_take(3.0, seed=4, params=WalkParameters(radius_cm=300.0)).motion, atol=1e-3)
    bad = run_cli("simulate", "walk", "--out", out, "--radius", "-2")
    assert bad.returncode != 0 and "--radius: must be at least 0" in bad.stderr and "Traceback" not in bad.stderr
    missing = run_cli("simulate", "walk", "--out", out, "--skeleton", tmp_path / "nope.bvh")
    assert missing.returncode != 0 and "--skeleton: no such file" in missing.stderr and "Traceback" not in missing.stderr
    fast = run_cli("simulate", "walk", "--out", out, "--speed", "3")
    assert fast.returncode != 0 and "--speed: walk strides are longer" in fast.stderr and "Traceback" not in fast.stderr
