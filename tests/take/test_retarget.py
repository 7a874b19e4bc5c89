"""Retargeting onto the Axis Neuron skeleton: the scaled hip path, and the one that keeps the source's contacts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from axisbridge.data import demo_path
from axisbridge.formats.bvh import read_bvh
from axisbridge.kinematics.calc_convert import contact_point_positions, foot_joints
from axisbridge.kinematics.fk import forward_kinematics, motion_from_pose
from axisbridge.kinematics.rotations import quat_angle, quat_from_axis_angle, quat_mul, quat_rotate
from axisbridge.retarget import ground_gradient, level_ground, retarget_to_axis
from axisbridge.take import Take


def _points(take: Take) -> np.ndarray:
    """(frames, 4, 3) the contact points (cm) of a take: left heel, left toe, right heel, right toe."""
    pos, quat = forward_kinematics(take.skeleton, take.motion)
    feet = foot_joints(take.skeleton)
    assert feet is not None
    return contact_point_positions(take.skeleton, pos, quat, feet)


@pytest.fixture(scope="module")
def walk(shared_data: Path) -> Take:
    return read_bvh(shared_data / "meredith_walk.bvh")


def test_keeping_contacts_pins_the_point_the_source_planted(walk: Take) -> None:
    source_steps = np.linalg.norm(np.diff(_points(walk)[..., [0, 2]], axis=0), axis=-1)  # (steps, 4) cm
    pinned = source_steps.argmin(axis=1)
    scaled, kept = retarget_to_axis(walk), retarget_to_axis(walk, keep_contacts=True)
    for take, most in ((scaled, None), (kept, 1e-9)):
        moved = np.linalg.norm(np.diff(_points(take), axis=0), axis=-1)[np.arange(pinned.size), pinned]
        if most is None:
            assert moved.sum() > 50.0  # the scaled hip path: the planted points slide
        else:
            assert moved.max() < most  # kept: the point the source planted does not move, in 3D
    # the same rotations below the hip (the hip's own turned by the levelling), a hip path of about the same length
    sk = kept.skeleton
    below_hip = [c for j in range(1, sk.n_joints) for c in sk.rotation_columns[j] if c >= 0]
    np.testing.assert_allclose(kept.motion[:, below_hip], scaled.motion[:, below_hip], atol=1e-9)
    assert np.abs(kept.motion[:, 3:6] - scaled.motion[:, 3:6]).max() < 1.0  # deg
    path = [np.linalg.norm(np.diff(t.motion[:, [0, 2]], axis=0), axis=1).sum() for t in (scaled, kept)]
    assert abs(path[1] - path[0]) < 0.05 * path[0], path


def test_kept_contacts_stand_the_walk_on_a_level_floor(walk: Take) -> None:
    points = _points(retarget_to_axis(walk, keep_contacts=True))
    lowest = points[np.arange(points.shape[0]), points[..., 1].argmin(axis=1)]  # (frames, 3) per frame
    # the ground under the walk: level, its mean at y = 0, even to within 5 cm over the 16 m
    assert np.abs(ground_gradient(lowest)).max() < 1e-6 and np.ptp(lowest[:, 1]) < 5.0, np.ptp(lowest[:, 1])
    assert abs(lowest[:, 1].mean()) < 1e-9


def test_levelling_turns_a_walk_on_a_slope_back_onto_the_floor(walk: Take) -> None:
    level = retarget_to_axis(walk, keep_contacts=True)
    sk = level.skeleton
    pos, g = forward_kinematics(sk, level.motion)
    slope = quat_from_axis_angle(np.array([1.0, 0.0, 0.3]) / np.hypot(1.0, 0.3), np.radians(3.0))  # a 3 deg slope
    sloped_g, sloped_hip = quat_mul(slope, g), quat_rotate(slope, pos[:, 0]) + [10.0, 20.0, 30.0]
    rise = np.ptp(_points(Take(sk, motion_from_pose(sk, sloped_g, sloped_hip), level.frame_time))[..., 1].min(axis=1))
    g2, hip2 = level_ground(sk, sloped_g, sloped_hip)
    back = Take(sk, motion_from_pose(sk, g2, hip2), level.frame_time)
    assert rise > 20.0  # up the slope: 3 deg over the walk's 6 m
    np.testing.assert_allclose(_points(back), _points(level), atol=0.01)  # the levelled take again, still points still
    np.testing.assert_allclose(quat_angle(g2, g), 0.0, atol=1e-5)


def test_kept_contacts_give_a_walk_a_foot_on_the_floor(walk: Take) -> None:
    scaled, kept = retarget_to_axis(walk), retarget_to_axis(walk, keep_contacts=True)
    off = [np.mean((t.to_calc().contact < 0.5).all(axis=1)) for t in (scaled, kept)]
    assert off[0] > 0.3 and off[1] < 0.05, off  # the share of frames with both feet "off"


@pytest.mark.parametrize("name", ["mocapbank_zxy.bvh", "mixamo_zyx.bvh"])
def test_a_take_in_place_is_not_turned(shared_data: Path, name: str) -> None:
    # on the spot (mocapbank_zxy crouching and bending, mixamo_zyx stepping): the lowest points spread over a few cm,
    # which say nothing of a slope, so the levelling leaves the rotations as the plain retarget has them
    take = read_bvh(shared_data / name)
    kept, scaled = retarget_to_axis(take, keep_contacts=True), retarget_to_axis(take)
    sk = scaled.skeleton
    rotations = [c for j in range(sk.n_joints) for c in sk.rotation_columns[j] if c >= 0]
    np.testing.assert_allclose(kept.motion[:, rotations], scaled.motion[:, rotations], atol=1e-9)
    hip_height = forward_kinematics(sk, kept.motion)[0][:, 0, 1]
    assert 40.0 < hip_height.min() and hip_height.max() < 100.0  # standing and crouching, on the floor


def test_a_ramp_steeper_than_the_limit_is_not_turned(walk: Take, caplog: pytest.LogCaptureFixture) -> None:
    level = retarget_to_axis(walk, keep_contacts=True)
    sk = level.skeleton
    pos, g = forward_kinematics(sk, level.motion)
    for deg, turned in ((4.0, True), (8.0, False)):  # the limit: 5 deg
        slope = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), np.radians(deg))
        sloped_g = quat_mul(slope, g)
        caplog.clear()
        g2, _ = level_ground(sk, sloped_g, quat_rotate(slope, pos[:, 0]))
        left = float(np.degrees(quat_angle(g2[:, 0], sloped_g[:, 0])).max())
        assert (left > 3.0) == turned, (deg, left)
        assert ("taken for a ramp" in caplog.text) == (not turned)


def test_ground_gradient_refuses_points_that_are_not_finite() -> None:
    points = np.zeros((10, 3))
    points[7, 1] = np.nan
    with pytest.raises(ValueError, match="first at frame 7"):
        ground_gradient(points)


def test_ground_gradient_is_observed_only_along_the_directions_the_points_spread() -> None:
    rng = np.random.default_rng(0)
    along = np.column_stack([rng.uniform(0.0, 600.0, 400), np.zeros(400), rng.normal(0.0, 8.0, 400)])  # a straight walk in X
    along[:, 1] = 0.02 * along[:, 0] + 0.5 * along[:, 2]  # up 2 cm per metre along it; across, 8 cm of spread only
    np.testing.assert_allclose(ground_gradient(along), [0.02, 0.0], atol=1e-3)  # not the 0.5 across it
    room = np.column_stack([rng.uniform(0.0, 400.0, 400), np.zeros(400), rng.uniform(0.0, 300.0, 400)])
    room[:, 1] = -0.01 * room[:, 0] + 0.03 * room[:, 2] + 7.0
    np.testing.assert_allclose(ground_gradient(room), [-0.01, 0.03], atol=1e-12)
    heading = np.radians(30.0)  # a straight walk at 30 deg to X: only the slope along it is observed
    d = np.array([np.cos(heading), np.sin(heading)])
    s_along, s_across = rng.uniform(0.0, 600.0, 400), rng.normal(0.0, 8.0, 400)
    xz = np.outer(s_along, d) + np.outer(s_across, [-d[1], d[0]])
    true = np.array([0.015, -0.04])
    diagonal = np.column_stack([xz[:, 0], xz @ true, xz[:, 1]])
    np.testing.assert_allclose(ground_gradient(diagonal), d * (d @ true), atol=2e-3)
    spot = rng.normal(0.0, 5.0, (400, 3))
    np.testing.assert_array_equal(ground_gradient(spot), [0.0, 0.0])


def test_the_bundled_demo_is_the_walk_with_its_planted_points_still_in_3d(walk: Take) -> None:
    demo = read_bvh(demo_path())
    built = retarget_to_axis(walk, keep_contacts=True)
    sk = demo.skeleton
    curled = [j for j, name in enumerate(sk.joints) if "Hand" in name and name[-1] in "123"]  # the demo's fingers
    body = [c for j in range(sk.n_joints) if j not in curled for c in (*sk.position_columns[j], *sk.rotation_columns[j]) if c >= 0]
    assert len(curled) == 30 and len(body) == sk.n_channels - 90
    np.testing.assert_allclose(demo.motion[:, body], built.motion[:, body], atol=1e-3)  # written to 4 decimals
