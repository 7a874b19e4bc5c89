"""Rotation conventions: SPEC section 2 golden vectors, and scipy as an oracle."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from axisbridge.kinematics.rotations import (
    ORDERS,
    euler_to_matrix,
    euler_to_quat,
    matrix_to_quat,
    quat_angle,
    quat_between,
    quat_conj,
    quat_continuous,
    quat_from_axis_angle,
    quat_from_rotvec,
    quat_identity,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_to_dcm,
    quat_to_euler,
    quat_to_matrix,
    quat_to_rotvec,
    slerp,
    twist_about_y,
    twist_angle,
    wrap_angle,
    yaw_quat,
)

HIP_Q = [
    (0.897, -0.0857, 0.4335, 0.0058),
    (0.8971, -0.0858, 0.4333, 0.0056),
    (0.8973, -0.0858, 0.4331, 0.0056),
    (0.8973, -0.0859, 0.4329, 0.0055),
    (0.8975, -0.0858, 0.4325, 0.0054),
    (0.8976, -0.0858, 0.4324, 0.0054),
    (0.8977, -0.0858, 0.4321, 0.0054),
    (0.8978, -0.0858, 0.4320, 0.0054),
    (0.8979, -0.0858, 0.4318, 0.0053),
    (0.8979, -0.0858, 0.4317, 0.0054),
    (0.8980, -0.0858, 0.4314, 0.0056),
    (0.8981, -0.0856, 0.4314, 0.0056),
    (0.8981, -0.0855, 0.4314, 0.0056),
    (0.8981, -0.0852, 0.4313, 0.0057),
    (0.8983, -0.0849, 0.4311, 0.0057),
]
HIP_YXZ = [
    (51.89, -9.14, -3.72),
    (51.86, -9.14, -3.73),
    (51.83, -9.13, -3.73),
    (51.80, -9.14, -3.75),
    (51.76, -9.13, -3.74),
    (51.74, -9.13, -3.75),
    (51.70, -9.13, -3.74),
    (51.69, -9.13, -3.75),
    (51.67, -9.13, -3.75),
    (51.65, -9.14, -3.74),
    (51.62, -9.14, -3.72),
    (51.61, -9.13, -3.70),
    (51.61, -9.12, -3.70),
    (51.60, -9.09, -3.68),
    (51.56, -9.06, -3.65),
]
RUL_Q = [
    (0.8532, -0.0046, 0.5199, 0.0429),
    (0.8533, -0.0047, 0.5197, 0.0429),
    (0.8533, -0.0047, 0.5196, 0.0429),
    (0.8534, -0.0047, 0.5194, 0.0430),
    (0.8536, -0.0048, 0.5191, 0.0431),
    (0.8537, -0.0048, 0.5189, 0.0431),
    (0.8539, -0.0047, 0.5186, 0.0429),
    (0.8541, -0.0049, 0.5184, 0.0429),
    (0.8544, -0.0048, 0.5178, 0.0426),
    (0.8548, -0.0047, 0.5172, 0.0422),
    (0.8555, -0.0043, 0.5161, 0.0418),
    (0.8563, -0.0039, 0.5148, 0.0413),
    (0.8567, -0.0038, 0.5141, 0.0409),
    (0.8576, -0.0032, 0.5128, 0.0405),
    (0.8583, -0.0026, 0.5116, 0.0402),
]
RUL_YXZ = [
    (11.12, 5.27, 9.29),
    (11.13, 5.25, 9.31),
    (11.15, 5.25, 9.31),
    (11.14, 5.24, 9.33),
    (11.15, 5.23, 9.34),
    (11.15, 5.22, 9.34),
    (11.14, 5.24, 9.32),
    (11.12, 5.24, 9.32),
    (11.08, 5.27, 9.29),
    (11.01, 5.32, 9.24),
    (10.90, 5.40, 9.19),
    (10.75, 5.47, 9.13),
    (10.65, 5.52, 9.08),
    (10.49, 5.60, 9.04),
    (10.37, 5.66, 8.99),
]
TOL_DEG = 0.05


@pytest.mark.parametrize("row", range(15))
def test_hip_quaternion_to_yxz_angles(row: int) -> None:
    angles = quat_to_euler(np.array(HIP_Q[row]), "YXZ")
    np.testing.assert_allclose(angles, HIP_YXZ[row], atol=TOL_DEG)


@pytest.mark.parametrize("row", range(15))
def test_right_up_leg_local_angles_from_global_quaternions(row: int) -> None:
    hip = quat_normalize(np.array(HIP_Q[row]))
    leg = quat_normalize(np.array(RUL_Q[row]))
    local = quat_mul(quat_conj(hip), leg)  # Q_global(child) = Q_global(parent) * Q_local
    np.testing.assert_allclose(quat_to_euler(local, "YXZ"), RUL_YXZ[row], atol=TOL_DEG)


def test_golden_angles_back_to_quaternions() -> None:
    q = euler_to_quat(np.array(HIP_YXZ), "YXZ")
    assert np.all(np.degrees(quat_angle(q, np.array(HIP_Q))) < 2 * TOL_DEG)


def test_vendor_dcm_example() -> None:
    dcm = quat_to_dcm(quat_normalize(np.array(HIP_Q[0])))
    expected = np.array([[0.6241, -0.0639, -0.7788], [-0.0847, 0.9852, -0.1487], [0.7768, 0.1588, 0.6094]])
    np.testing.assert_allclose(dcm, expected, atol=2e-4)
    # rows are the bone axes in global coordinates: R(q) maps bone X onto row 0
    np.testing.assert_allclose(quat_rotate(quat_normalize(np.array(HIP_Q[0])), [0.0, 0.0, 1.0]), dcm[2], atol=1e-12)


def test_yxz_means_ry_rx_rz_on_column_vectors() -> None:
    y, x, z = np.radians([30.0, 20.0, 10.0])
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    rx = np.array([[1, 0, 0], [0, np.cos(x), -np.sin(x)], [0, np.sin(x), np.cos(x)]])
    rz = np.array([[np.cos(z), -np.sin(z), 0], [np.sin(z), np.cos(z), 0], [0, 0, 1]])
    np.testing.assert_allclose(euler_to_matrix(np.array([30.0, 20.0, 10.0]), "YXZ"), ry @ rx @ rz, atol=1e-14)
    np.testing.assert_allclose(quat_to_matrix(euler_to_quat(np.array([30.0, 20.0, 10.0]), "YXZ")), ry @ rx @ rz, atol=1e-14)


angle = st.floats(-179.0, 179.0, allow_nan=False)
middle = st.floats(-89.0, 89.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(order=st.sampled_from(ORDERS), a=angle, b=middle, c=angle)
def test_euler_to_quat_matches_scipy(order: str, a: float, b: float, c: float) -> None:
    ours = euler_to_quat(np.array([a, b, c]), order)
    oracle = Rotation.from_euler(order, [a, b, c], degrees=True).as_quat(scalar_first=True)
    assert min(np.abs(ours - oracle).max(), np.abs(ours + oracle).max()) < 1e-12
    np.testing.assert_allclose(
        euler_to_matrix(np.array([a, b, c]), order), Rotation.from_euler(order, [a, b, c], degrees=True).as_matrix(), atol=1e-12
    )


@settings(max_examples=300, deadline=None)
@given(order=st.sampled_from(ORDERS), a=angle, b=middle, c=angle)
def test_quat_to_euler_matches_scipy(order: str, a: float, b: float, c: float) -> None:
    q = Rotation.from_euler(order, [a, b, c], degrees=True).as_quat(scalar_first=True)
    ours = quat_to_euler(q, order)
    np.testing.assert_allclose(ours, [a, b, c], atol=1e-8)
    oracle = Rotation.from_quat(q, scalar_first=True).as_euler(order, degrees=True)
    np.testing.assert_allclose(ours, oracle, atol=1e-8)


@settings(max_examples=100, deadline=None)
@given(order=st.sampled_from(ORDERS), a=angle, c=angle, sign=st.sampled_from([-90.0, 90.0]))
def test_gimbal_lock_gives_the_same_rotation(order: str, a: float, c: float, sign: float) -> None:
    q = euler_to_quat(np.array([a, sign, c]), order)
    back = quat_to_euler(q, order)
    assert np.degrees(quat_angle(euler_to_quat(back, order), q)) < 1e-5


def test_vectorised_over_frames_and_joints() -> None:
    rng = np.random.default_rng(1)
    angles = rng.uniform(-80, 80, size=(50, 7, 3))
    for order in ORDERS:
        q = euler_to_quat(angles, order)
        assert q.shape == (50, 7, 4)
        oracle = Rotation.from_euler(order, angles.reshape(-1, 3), degrees=True).as_matrix().reshape(50, 7, 3, 3)
        np.testing.assert_allclose(quat_to_matrix(q), oracle, atol=1e-12)
        np.testing.assert_allclose(quat_to_euler(q, order), angles, atol=1e-9)


def test_matrix_to_quat_all_branches_against_scipy() -> None:
    rot = Rotation.random(2000, random_state=3)
    extra = Rotation.from_rotvec([[np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi], [0, 0, 0], [np.pi / np.sqrt(2), np.pi / np.sqrt(2), 0]])
    for r in (rot, extra):
        q = matrix_to_quat(r.as_matrix())
        assert np.all(q[:, 0] >= 0)
        np.testing.assert_allclose(quat_to_matrix(q), r.as_matrix(), atol=1e-12)


def test_rotate_matches_matrix_and_scipy() -> None:
    rot = Rotation.random(100, random_state=4)
    v = np.random.default_rng(5).normal(size=(100, 3))
    q = rot.as_quat(scalar_first=True)
    np.testing.assert_allclose(quat_rotate(q, v), rot.apply(v), atol=1e-12)


def test_rotvec_round_trip_and_slerp() -> None:
    rot = Rotation.random(200, random_state=6)
    q = rot.as_quat(scalar_first=True)
    np.testing.assert_allclose(quat_to_rotvec(q), rot.as_rotvec(), atol=1e-10)
    np.testing.assert_allclose(quat_to_matrix(quat_from_rotvec(rot.as_rotvec())), rot.as_matrix(), atol=1e-12)
    q0 = euler_to_quat(np.array([0.0, 0.0, 0.0]), "XYZ")
    q1 = euler_to_quat(np.array([0.0, 0.0, 90.0]), "XYZ")
    mid = slerp(q0, q1, 0.5)
    np.testing.assert_allclose(quat_to_euler(mid, "XYZ"), [0.0, 0.0, 45.0], atol=1e-12)
    np.testing.assert_allclose(slerp(q0, q1, np.array([0.0, 1.0])), np.stack([q0, q1]), atol=1e-12)


def test_structure_of_arrays_matrix_to_quat_matches_scipy() -> None:
    from axisbridge.kinematics.rotations import soa_matrix_to_quat

    rot = Rotation.random(3000, random_state=7)
    soa = np.moveaxis(rot.as_matrix().reshape(30, 100, 3, 3), (2, 3), (0, 1))  # (3, 3, 30, 100)
    q = np.moveaxis(soa_matrix_to_quat(soa), 0, -1).reshape(-1, 4)
    oracle = rot.as_quat(scalar_first=True)
    oracle = np.where(oracle[:, :1] < 0, -oracle, oracle)
    np.testing.assert_allclose(q, oracle, atol=1e-12)


def test_wrap_angle_folds_into_minus_pi_to_pi() -> None:
    angles = np.array([0.0, 0.5, np.pi - 1e-9, np.pi, -np.pi, 3 * np.pi + 0.25, -2 * np.pi - 0.25, 1e3])
    wrapped = wrap_angle(angles)
    assert np.all((wrapped >= -np.pi) & (wrapped < np.pi))
    assert np.allclose(np.cos(wrapped), np.cos(angles)) and np.allclose(np.sin(wrapped), np.sin(angles))
    assert wrapped[1] == 0.5 and wrapped[3] == pytest.approx(-np.pi) and wrapped[5] == pytest.approx(-np.pi + 0.25)


def test_yaw_quat_turns_about_the_vertical() -> None:
    angles = np.radians([-120.0, 0.0, 15.0, 90.0])
    assert np.allclose(yaw_quat(angles), quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), angles))
    assert yaw_quat(np.zeros((2, 3))).shape == (2, 3, 4)
    np.testing.assert_allclose(quat_rotate(yaw_quat(np.pi / 2), np.array([0.0, 0.0, 1.0])), [1.0, 0.0, 0.0], atol=1e-12)  # +Z onto +X


def test_twist_about_y_splits_a_rotation_into_a_heading_and_a_swing() -> None:
    rng = np.random.default_rng(5)
    q = quat_from_rotvec(rng.normal(size=(100, 3)))
    twist = twist_about_y(q)
    swing = quat_mul(quat_conj(twist), q)
    assert np.allclose(twist[:, [1, 3]], 0.0)  # about Y only
    assert np.allclose(swing[:, 2], 0.0, atol=1e-12)  # the swing's axis is horizontal
    assert np.allclose(quat_mul(twist, swing), q)
    assert np.allclose(np.linalg.norm(twist, axis=-1), 1.0)
    half_turn = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), np.pi)  # no twist at all: the identity
    assert np.allclose(twist_about_y(half_turn), [1.0, 0.0, 0.0, 0.0])


def test_twist_angle_is_the_yaw_of_a_heading_turn() -> None:
    yaw = np.radians([-170.0, -20.0, 0.0, 35.0, 179.0])
    tilt = quat_from_rotvec(np.array([[0.3, 0.0, -0.2]] * 5))  # a swing about a horizontal axis, applied first
    assert np.allclose(twist_angle(quat_mul(yaw_quat(yaw), tilt)), yaw)


# ------------------------------------------------ between, slerp, continuity
def test_quat_between_turns_a_onto_b() -> None:
    rng = np.random.default_rng(11)
    a = rng.normal(size=(200, 3))
    b = rng.normal(size=(200, 3))
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    b /= np.linalg.norm(b, axis=-1, keepdims=True)
    q = quat_between(a, b)
    np.testing.assert_allclose(quat_rotate(q, a), b, atol=1e-9)
    # the shortest such rotation: its angle is the angle between the directions
    np.testing.assert_allclose(
        quat_angle(q, np.broadcast_to(quat_identity(), q.shape)), np.arccos(np.clip(np.sum(a * b, axis=-1), -1, 1)), atol=1e-7
    )


def test_slerp_goes_the_shorter_way() -> None:
    q1 = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.pi / 2)
    half = slerp(quat_identity(), -q1, 0.5)  # -q1 is the same rotation: halfway is 45 deg, not 135
    assert quat_angle(half, quat_identity()) == pytest.approx(np.pi / 4)
    assert quat_angle(half, quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.pi / 4)) == pytest.approx(0.0, abs=1e-9)


def test_quat_continuous_keeps_a_long_spin_in_one_hemisphere() -> None:
    angles = np.linspace(0.0, 4 * np.pi, 400)  # two whole turns about Y, 1.8 deg a step
    q = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), angles)
    q = q * np.where(q[:, :1] < 0, -1.0, 1.0)  # canonical (s >= 0): a sign jump at every half turn of q
    c = quat_continuous(q)
    assert np.all(np.sum(c[1:] * c[:-1], axis=-1) > 0)
    np.testing.assert_allclose(np.abs(np.sum(c * q, axis=-1)), 1.0)  # the same rotations
