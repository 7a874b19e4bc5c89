"""Forward / inverse kinematics, axes, derivatives, the virtual sensor and calc conversion."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from axisbridge.formats.bvh import read_bvh
from axisbridge.kinematics.axes import bvh_to_ned, ned_to_bvh
from axisbridge.kinematics.derivatives import acceleration, angular_velocity, velocity
from axisbridge.kinematics.fk import (
    end_site_positions,
    forward_kinematics,
    joint_offsets,
    local_rotations,
    motion_from_pose,
    world_positions,
)
from axisbridge.kinematics.rotations import ORDERS, euler_to_quat, quat_angle, quat_from_axis_angle, quat_to_euler
from axisbridge.kinematics.sensor import SensorModel, virtual_imu
from axisbridge.kinematics.streaming import LiveBvh, LiveCalc
from axisbridge.model.presets import CALC_BONES_21, CALC_BONES_59, axis_neuron_skeleton
from axisbridge.model.skeleton import Skeleton
from axisbridge.take import Take, calc_to_take, take_to_calc


def arm() -> Skeleton:
    """Root at (0, 100, 0) with 6 channels, a shoulder 10 cm along +X, a hand 20 cm further, an End Site 5 cm."""
    return Skeleton(
        joints=("Root", "Arm", "Hand"),
        parents=(-1, 0, 1),
        offsets=[[0, 100, 0], [10, 0, 0], [20, 0, 0]],
        channels=[
            ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),
            ("Zrotation", "Xrotation", "Yrotation"),
            ("Zrotation", "Xrotation", "Yrotation"),
        ],
        end_sites={"Hand": [5, 0, 0]},
    )


def smooth_motion(skeleton: Skeleton, frames: int, seed: int = 0, amplitude: float = 40.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / 120.0
    freq = rng.uniform(0.2, 1.2, skeleton.n_channels)
    phase = rng.uniform(0, 2 * np.pi, skeleton.n_channels)
    amp = rng.uniform(0.2, 1.0, skeleton.n_channels) * amplitude
    motion = amp * np.sin(2 * np.pi * freq * t[:, None] + phase)
    pos = skeleton.position_columns[0]
    motion[:, pos[pos >= 0]] += skeleton.offsets[0][pos >= 0]
    return motion


def test_forward_kinematics_hand_computed() -> None:
    sk = arm()
    # root at (1, 2, 3) turned 90 deg about Z; arm turned 90 deg about Y (ZXY order: z, x, y)
    motion = np.array([[1.0, 2.0, 3.0, 90.0, 0.0, 0.0, 0.0, 0.0, 90.0, 0.0, 0.0, 0.0]])
    pos, quat = forward_kinematics(sk, motion)
    # position channels replace the root offset
    np.testing.assert_allclose(pos[0, 0], [1, 2, 3], atol=1e-12)
    # Rz(90) maps +X to +Y: the arm sits 10 cm above the root
    np.testing.assert_allclose(pos[0, 1], [1, 12, 3], atol=1e-12)
    # global arm rotation = Rz(90) Ry(90): the hand offset +X -> Ry: -Z -> Rz: -Z
    np.testing.assert_allclose(pos[0, 2], [1, 12, -17], atol=1e-12)
    ends = end_site_positions(sk, pos, quat)
    np.testing.assert_allclose(ends["Hand"][0], [1, 12, -22], atol=1e-12)
    expected = Rotation.from_euler("ZY", [90, 90], degrees=True).as_quat(scalar_first=True)
    assert np.degrees(quat_angle(quat[0, 2], expected)) < 1e-9
    np.testing.assert_allclose(world_positions(sk, motion), pos)


def test_position_channels_replace_offsets_on_named_axes_only() -> None:
    sk = Skeleton(
        ("R", "C"),
        (-1, 0),
        [[5, 6, 7], [1, 2, 3]],
        [("Yposition", "Yrotation", "Xrotation", "Zrotation"), ("Xposition", "Zrotation", "Xrotation", "Yrotation")],
    )
    pos, _ = forward_kinematics(sk, np.array([[50.0, 0, 0, 0, 9.0, 0, 0, 0]]))
    np.testing.assert_allclose(pos[0, 0], [5, 50, 7])
    np.testing.assert_allclose(pos[0, 1], [5 + 9, 50 + 2, 7 + 3])


def test_fk_matches_scipy_chain_on_the_axis_template() -> None:
    sk = axis_neuron_skeleton()
    motion = smooth_motion(sk, 40)
    pos, quat = forward_kinematics(sk, motion)
    g = [None] * sk.n_joints
    p = [None] * sk.n_joints
    for j, parent in enumerate(sk.parents):
        cols = sk.rotation_columns[j]
        local = Rotation.from_euler(sk.joint_rotation_orders[j], motion[:, cols], degrees=True)
        if parent < 0:
            g[j], p[j] = local, motion[:, :3]
        else:
            g[j], p[j] = g[parent] * local, p[parent] + g[parent].apply(np.array(sk.offsets[j]))
        np.testing.assert_allclose(pos[:, j], p[j], atol=1e-9)
        np.testing.assert_allclose(Rotation.from_quat(quat[:, j], scalar_first=True).as_matrix(), g[j].as_matrix(), atol=1e-9)


@pytest.mark.parametrize("order", ORDERS)
def test_inverse_kinematics_round_trip_every_order(order: str) -> None:
    sk = axis_neuron_skeleton(rotation_order=order, with_displacement=True)
    motion = smooth_motion(sk, 120, seed=2, amplitude=60.0)
    # with displacement: non-root position channels hold the offsets (as Axis Neuron writes them)
    for j in range(1, sk.n_joints):
        motion[:, sk.position_columns[j]] = sk.offsets[j]
    pos, quat = forward_kinematics(sk, motion)
    back = motion_from_pose(sk, quat, motion[:, :3])
    np.testing.assert_allclose(back, motion, atol=1e-8)


def test_local_rotations_invert_composition() -> None:
    sk = axis_neuron_skeleton()
    motion = smooth_motion(sk, 10)
    _, quat = forward_kinematics(sk, motion)
    local = local_rotations(sk, quat)
    angles = quat_to_euler(local[:, 5], "YXZ")
    np.testing.assert_allclose(angles, motion[:, sk.rotation_columns[5]], atol=1e-9)


def test_axes_and_units() -> None:
    p = np.array([100.0, 200.0, 300.0])  # cm: 1 m north, 2 m up, 3 m east
    np.testing.assert_allclose(bvh_to_ned(p), [1.0, 3.0, -2.0])
    np.testing.assert_allclose(ned_to_bvh(bvh_to_ned(p)), p)


def test_derivatives_central_and_causal() -> None:
    dt = 0.01
    t = np.arange(200) * dt
    x = np.stack([t**2, np.sin(t), 3 * t], axis=-1)
    v = velocity(x, dt)
    np.testing.assert_allclose(v[1:-1, 0], 2 * t[1:-1], atol=1e-9)
    np.testing.assert_allclose(v[1:-1, 2], 3.0, atol=1e-9)
    vc = velocity(x, dt, causal=True)
    np.testing.assert_allclose(vc[1:, 0], 2 * t[1:] - dt, atol=1e-9)  # lags half a frame
    a = acceleration(x, dt)
    np.testing.assert_allclose(a[:, 0], 2.0, atol=1e-6)
    ac = acceleration(x, dt, causal=True)
    np.testing.assert_allclose(ac[2:, 0], 2.0, atol=1e-6)
    assert np.all(ac[:2] == 0)  # nothing is computed across the first frame: no spike from a start in motion


def test_angular_velocity_of_a_constant_spin() -> None:
    dt = 1 / 120
    rate = np.array([0.3, -1.2, 2.0])  # rad/s in the body frame
    q0 = euler_to_quat(np.array([20.0, 10.0, -30.0]), "YXZ")
    from axisbridge.kinematics.rotations import quat_from_rotvec, quat_mul

    q = quat_mul(q0, quat_from_rotvec(np.arange(100)[:, None] * dt * rate))
    np.testing.assert_allclose(angular_velocity(q, dt), np.broadcast_to(rate, (100, 3)), atol=1e-9)
    np.testing.assert_allclose(angular_velocity(q, dt, causal=True)[1:], np.broadcast_to(rate, (99, 3)), atol=1e-9)
    # in the global frame the spin axis is R(q0) rate
    from axisbridge.kinematics.rotations import quat_rotate

    np.testing.assert_allclose(angular_velocity(q, dt, body=False)[5], quat_rotate(q0, rate), atol=1e-9)


def test_virtual_sensor_at_rest_reads_one_g_up() -> None:
    frames = 50
    pos = np.zeros((frames, 2, 3))
    tilt = euler_to_quat(np.array([0.0, 90.0, 0.0]), "YXZ")  # bone Y turned to point along global -Z... (X by 90)
    quats = np.zeros((frames, 2, 4))
    quats[:, 0] = (1, 0, 0, 0)
    quats[:, 1] = tilt
    a, w = virtual_imu(pos, quats, 1 / 120)
    np.testing.assert_allclose(a[:, 0], np.broadcast_to([0, 1, 0], (frames, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(a[:, 1], axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(a[:, 1], np.broadcast_to([0, 0, -1], (frames, 3)), atol=1e-12)  # Rx(90) takes bone -Z to up
    np.testing.assert_allclose(w, 0.0, atol=1e-12)


def test_virtual_sensor_mounting_and_free_fall() -> None:
    frames = 30
    dt = 0.01
    t = np.arange(frames) * dt
    pos = np.zeros((frames, 1, 3))
    pos[:, 0, 1] = -0.5 * 9.80665 * t**2 * 100  # free fall in cm
    quats = np.tile([1.0, 0, 0, 0], (frames, 1, 1))
    a, _ = virtual_imu(pos, quats, dt)
    np.testing.assert_allclose(a, 0.0, atol=1e-9)
    # a module mounted turned 90 deg about bone Z reads gravity on its -X axis
    mount = SensorModel({"b": quat_from_axis_angle(np.array([0, 0, 1.0]), np.pi / 2)}).mounting_quats(["b"])
    a2, _ = virtual_imu(np.zeros((5, 1, 3)), np.tile([1.0, 0, 0, 0], (5, 1, 1)), dt, mount)
    np.testing.assert_allclose(a2[:, 0], np.broadcast_to([1, 0, 0], (5, 3)), atol=1e-12)


def test_take_to_calc_layout_and_conventions() -> None:
    sk = axis_neuron_skeleton()
    take = Take(sk, smooth_motion(sk, 240), 1 / 120, "gen")
    calc = take.to_calc()
    assert calc.bones == CALC_BONES_59
    assert calc.X.shape == (240, 59, 3) and calc.Q.shape == (240, 59, 4) and calc.contact.shape == (240, 2)
    np.testing.assert_allclose(calc.X[0, 0], 0.0, atol=1e-12)  # origin = hip at the first frame
    pos, quat = take.world()
    hip = sk.index("Hips")
    np.testing.assert_allclose(calc.X[:, 0], bvh_to_ned(pos[:, hip] - pos[0, hip]))
    # Q is global, and the hip's Q equals its BVH angles (SPEC section 2)
    np.testing.assert_allclose(quat_to_euler(calc.Q[:, 0], "YXZ"), take.motion[:, 3:6], atol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(calc.Q[:, 1] * quat[:, sk.index("RightUpLeg")], axis=-1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(calc.V[:, 0], velocity(calc.X[:, 0], 1 / 120), atol=1e-12)
    calc21 = take.to_calc(bones=CALC_BONES_21)
    assert calc21.n_bones == 21


def test_standing_still_is_in_contact() -> None:
    sk = axis_neuron_skeleton()
    motion = np.zeros((60, sk.n_channels))
    motion[:, 1] = sk.offsets[0][1]
    calc = Take(sk, motion, 1 / 120).to_calc()
    np.testing.assert_allclose(calc.contact, 1.0)
    np.testing.assert_allclose(calc.A[:, 0], np.broadcast_to([0, 1, 0], (60, 3)), atol=1e-9)
    # lifted 20 cm: no contact
    motion[:, 1] += np.linspace(0, 20, 60)
    lifted = Take(sk, motion, 1 / 120).to_calc()
    assert lifted.contact[-1].max() == 0.0


def test_contact_is_left_then_right_and_falls_with_the_feet_speed() -> None:
    sk = axis_neuron_skeleton()
    motion = np.zeros((60, sk.n_channels))
    motion[:, 1] = sk.offsets[0][1]
    lifted = motion.copy()
    lifted[:, sk.rotation_columns[sk.index("LeftUpLeg")][1]] = 60.0  # Xrotation: the left thigh swung, its foot up
    calc = Take(sk, lifted, 1 / 120).to_calc()
    np.testing.assert_allclose(calc.contact[:, 0], 0.0)  # CONTRACT: contact [left, right]
    np.testing.assert_allclose(calc.contact[:, 1], 1.0)
    for speed_m_s, want in ((1.0, 0.0), (0.1, 1.0)):  # feet on the floor, sliding: the speed ramp is 0.25-0.75 m/s
        sliding = motion.copy()
        sliding[:, 0] = np.arange(60) / 120 * speed_m_s * 100.0  # root Xposition, cm
        c = Take(sk, sliding, 1 / 120).to_calc().contact
        np.testing.assert_allclose(c[5:-5], want, atol=1e-9, err_msg=f"{speed_m_s} m/s")


def test_a_walk_on_still_heel_and_toe_points_always_has_a_foot_in_contact() -> None:
    # heel strike, flat foot and toe-off: the foot rolls on a still point while its ankle moves, so contact comes
    # from the heel and toe points (an ankle-only rule left both feet "off" in 27 % of this walk's frames)
    from axisbridge_simulator.gait import walk_take

    walk = walk_take(6.0, seed=3)
    for causal in (False, True):
        contact = walk.to_calc(causal=causal).contact[12:-12]  # the first and last tenth of a second apart
        assert np.all(contact.max(axis=1) > 0.5), np.mean(contact.max(axis=1) <= 0.5)
        assert np.all((contact < 0.5).mean(axis=0) > 0.2)  # each foot swings: off for a good part of each stride
        assert 0.2 < np.mean(contact.min(axis=1) > 0.5) < 0.5  # double support, a third of a walking stride


def test_a_foot_with_a_toe_joint_rolls_on_the_toe_joint_and_a_heel_behind_it(shared_data: Path) -> None:
    from axisbridge.kinematics.calc_convert import contact_points, foot_joints

    sk = read_bvh(shared_data / "mixamo_zyx.bvh").skeleton  # LeftFoot -> LeftToeBase, no End Site on the foot
    feet = foot_joints(sk)
    assert feet is not None
    joints, offsets = contact_points(sk, feet)
    toe = sk.offsets[sk.index("mixamorig:LeftToeBase")]
    np.testing.assert_allclose(offsets[1], toe)  # left toe: the toe joint
    np.testing.assert_allclose(offsets[0], [-0.25 * toe[0], toe[1], -0.25 * toe[2]])  # left heel: behind, as low
    assert list(joints) == [feet[0], feet[0], feet[1], feet[1]]


def test_a_21_bone_calc_gives_the_joints_it_lacks_their_parents_rotation() -> None:
    sk = axis_neuron_skeleton()
    take = Take(sk, smooth_motion(sk, 30, seed=5, amplitude=50.0), 1 / 120)
    back = calc_to_take(take.to_calc(bones=CALC_BONES_21), sk)
    lacking = [j for j, name in enumerate(sk.joints) if name not in CALC_BONES_21]
    assert len(lacking) == 38  # the fingers
    np.testing.assert_allclose(back.motion[:, sk.rotation_columns[lacking]], 0.0, atol=1e-9)  # identity locals
    present = [sk.index(b) for b in CALC_BONES_21]
    np.testing.assert_allclose(back.motion[:, sk.rotation_columns[present]], take.motion[:, sk.rotation_columns[present]], atol=1e-6)


def test_bvh_calc_bvh_round_trip_on_the_axis_template() -> None:
    sk = axis_neuron_skeleton()
    motion = smooth_motion(sk, 300, seed=4, amplitude=70.0)
    take = Take(sk, motion, 1 / 120)
    back = Take.from_calc(take.to_calc(), sk)
    pos_err = np.abs(back.motion[:, :3] - motion[:, :3]).max()
    assert pos_err < 1e-4  # cm
    _, q0 = take.world()
    _, q1 = back.world()
    assert np.degrees(quat_angle(q0, q1)).max() < 1e-3
    far_from_lock = np.abs(motion[:, sk.rotation_columns[:, 1]]) < 85
    diff = np.abs(back.motion[:, sk.rotation_columns] - motion[:, sk.rotation_columns])
    assert diff[np.broadcast_to(far_from_lock[..., None], diff.shape)].max() < 1e-3


@pytest.mark.parametrize("name", ["meredith_walk.bvh", "mixamo_zyx.bvh", "mocapbank_zxy.bvh"])
def test_real_files_round_trip_through_calc(name: str, shared_data: Path) -> None:
    from axisbridge.formats.bvh import read_bvh

    take = read_bvh(shared_data / name)
    calc = take.to_calc()
    assert calc.bones == take.skeleton.joints  # a non-Axis skeleton: every joint a bone, BVH order
    back = calc_to_take(calc, take.skeleton)
    _, q0 = take.world()
    _, q1 = back.world()
    assert np.degrees(quat_angle(q0, q1)).max() < 1e-3
    root = take.skeleton.position_columns[0]
    np.testing.assert_allclose(back.motion[:, root[root >= 0]], take.motion[:, root[root >= 0]], atol=1e-4)


def test_live_calc_equals_the_causal_file_conversion() -> None:
    sk = axis_neuron_skeleton()
    take = Take(sk, smooth_motion(sk, 50, seed=7), 1 / 120)
    causal = take_to_calc(take, causal=True)
    live = LiveCalc(sk, frame_time=1 / 120)
    for i in range(take.n_frames):
        frame = live.push(take.motion[i])
        for key in ("X", "V", "A", "W", "contact"):
            np.testing.assert_allclose(getattr(frame, key)[0], getattr(causal, key)[i], atol=1e-9, err_msg=f"{key} frame {i}")
        assert np.degrees(quat_angle(frame.Q[0], causal.Q[i])).max() < 1e-9


def test_live_calc_batches_actors_like_separate_converters() -> None:
    sk = axis_neuron_skeleton()
    takes = [Take(sk, smooth_motion(sk, 12, seed=s), 1 / 120) for s in (10, 11, 12)]
    files = [take_to_calc(t, causal=True) for t in takes]
    bank = LiveCalc(sk, frame_time=1 / 120)
    for i in range(12):
        actors = ["a", "b", "c"] if i != 4 else ["c", "a"]  # "b" skips a frame, order varies
        rows = [takes["abc".index(a)].motion[i if a != "b" or i < 4 else i] for a in actors]
        out = bank.push_many(actors, np.stack(rows))
        for k, a in enumerate(actors):
            if a == "b" and i >= 4:
                continue
            np.testing.assert_allclose(out.X[k], files["abc".index(a)].X[i], atol=1e-9)
            np.testing.assert_allclose(out.A[k], files["abc".index(a)].A[i], atol=1e-9)


def test_live_calc_batches_in_any_order_with_mounting_match_the_file_conversion() -> None:
    """Every field, actors pushed in shuffled order with gaps in their slots, a rotated sensor mounting."""
    sk = axis_neuron_skeleton()
    sensor = SensorModel({"LeftForeArm": (0.0, 0.0, 1.0, 0.0), "Hips": (0.7071067811865476, 0.7071067811865476, 0.0, 0.0)})
    names = ["p", "q", "r", "s"]
    takes = {a: Take(sk, smooth_motion(sk, 10, seed=20 + k), 1 / 120) for k, a in enumerate(names)}
    files = {a: take_to_calc(t, causal=True, sensor=sensor) for a, t in takes.items()}
    bank = LiveCalc(sk, frame_time=1 / 120, sensor=sensor)
    alone = {a: LiveCalc(sk, frame_time=1 / 120, sensor=sensor) for a in names}  # one converter per actor
    rng = np.random.default_rng(3)
    for i in range(10):
        actors = [str(a) for a in rng.permutation(names)] if i % 3 else ["s", "p"]  # q and r skip frames 0, 3, 6, 9
        out = bank.push_many(actors, np.stack([takes[a].motion[i] for a in actors]))
        for k, a in enumerate(actors):
            ref = alone[a].push(takes[a].motion[i], a)
            for key in ("X", "V", "Q", "A", "W", "contact"):
                np.testing.assert_allclose(getattr(out, key)[k], getattr(ref, key)[0], atol=1e-12, err_msg=f"{key} {a} frame {i}")
            if a in ("p", "s"):  # no gaps in their history: the causal file conversion
                for key in ("X", "V", "Q", "A", "W"):
                    np.testing.assert_allclose(getattr(out, key)[k], getattr(files[a], key)[i], atol=1e-9, err_msg=f"{key} {a} frame {i}")
    assert bank.push_many(["q"], takes["q"].motion[:1]).V.shape == (1, len(bank.bones), 3)


def test_live_bvh_inverts_calc() -> None:
    sk = axis_neuron_skeleton()
    take = Take(sk, smooth_motion(sk, 20, seed=8), 1 / 120)
    calc = take.to_calc()
    live = LiveBvh(sk)
    for i in (0, 7, 19):
        np.testing.assert_allclose(live.push(calc.frame(i)), take.motion[i], atol=1e-8)


def test_joint_offsets_puts_each_joints_position_channels_on_that_joint() -> None:
    """A BVH "with displacement" (position channels on every joint): each joint's translation is its own three values."""
    base = axis_neuron_skeleton()
    pos = ("Xposition", "Yposition", "Zposition")
    skeleton = base.with_channels([pos + tuple(c for c in chans if c.endswith("rotation")) for chans in base.channels])
    motion = np.random.default_rng(3).uniform(-50, 50, (4, skeleton.n_channels))
    off = joint_offsets(skeleton, motion)
    for j in range(skeleton.n_joints):
        start = skeleton.channel_starts[j]
        np.testing.assert_array_equal(off[:, j], motion[:, start : start + 3])
    # and the hip-only template keeps the rest offsets below the hips
    np.testing.assert_array_equal(joint_offsets(base, np.zeros((1, base.n_channels)))[0, 1:], base.offsets[1:])
