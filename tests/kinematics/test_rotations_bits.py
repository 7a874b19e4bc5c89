"""The vectorised rotation helpers give, bit for bit, what the textbook formulas give one quaternion at a time.

quat_mul, quat_rotate and quat_to_matrix take a gathered form on small arrays and a column form on large ones
(``rotations._SMALL``); slerp, quat_from_rotvec and quat_normalize skip their masked branches when nothing needs
them. The references here are the formulas in plain Python floats, evaluated left to right, one element at a time:
any change of the products, of the order of the sums or of a branch shows as a differing bit.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from axisbridge.kinematics import rotations
from axisbridge.kinematics.rotations import matrix_to_euler, quat_from_rotvec, quat_mul, quat_normalize, quat_rotate, quat_to_matrix, slerp

SIZES = (1, 17, 59, rotations._SMALL // 4, rotations._SMALL // 4 + 1, rotations._SMALL // 3, rotations._SMALL // 3 + 1, 300)
"""Quaternion counts on both sides of the gathered / column switches (at 4 n and at 3 n values: quaternions, vectors;
17 modules, 59 joints of the live solver)."""


def _mul_ref(a: np.ndarray, b: np.ndarray) -> list[float]:
    aw, ax, ay, az = (float(v) for v in a)
    bw, bx, by, bz = (float(v) for v in b)
    return [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]


def _cross_ref(a: list[float], b: list[float]) -> list[float]:
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _rotate_ref(q: np.ndarray, v: np.ndarray) -> list[float]:
    w, u, vv = float(q[0]), [float(x) for x in q[1:]], [float(x) for x in v]
    t = [2.0 * c for c in _cross_ref(u, vv)]
    c = _cross_ref(u, t)
    return [vv[i] + w * t[i] + c[i] for i in range(3)]


def _matrix_ref(q: np.ndarray) -> list[list[float]]:
    w, x, y, z = (float(v) for v in q)
    xx, yy, zz, xy, xz, yz, wx, wy, wz = x * x, y * y, z * z, x * y, x * z, y * z, w * x, w * y, w * z
    return [
        [1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)],
        [2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)],
        [2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)],
    ]


def _quats(rng: np.random.Generator, n: int) -> np.ndarray:
    """Unit and non-unit quaternions with exact zeros and negative scalar parts among them."""
    q = rng.standard_normal((n, 4))
    q[rng.random((n, 4)) < 0.1] = 0.0
    unit = rng.random(n) < 0.5
    q[unit] /= np.linalg.norm(q[unit], axis=-1, keepdims=True).clip(1e-3)
    return q


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("seed", range(3))
def test_quat_mul_rotate_matrix_are_the_textbook_formulas_bit_for_bit(n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    a, b, v = _quats(rng, n), _quats(rng, n), rng.standard_normal((n, 3)) * 50.0
    got = quat_mul(a, b)
    assert got.shape == (n, 4)
    assert got.tolist() == [_mul_ref(a[i], b[i]) for i in range(n)]
    assert quat_mul(a[0], b).tolist() == [_mul_ref(a[0], b[i]) for i in range(n)]  # broadcasting a single quaternion
    assert quat_rotate(a, v).tolist() == [_rotate_ref(a[i], v[i]) for i in range(n)]
    assert quat_rotate(a, v[0]).tolist() == [_rotate_ref(a[i], v[0]) for i in range(n)]
    assert quat_to_matrix(a).tolist() == [_matrix_ref(a[i]) for i in range(n)]


@pytest.mark.parametrize("n", SIZES)
def test_the_two_forms_agree_on_batched_shapes(n: int) -> None:
    """(frames, joints, 4) batches as the live path and the offline path hand them in: one form or the other, the same bits."""
    rng = np.random.default_rng(n)
    a = _quats(rng, 3 * n).reshape(3, n, 4)
    per_frame_mul = np.stack([quat_mul(a[f], a[::-1][f]) for f in range(3)])  # n quaternions a call: the other form
    assert np.array_equal(quat_mul(a, a[::-1]), per_frame_mul)
    per_frame = np.stack([quat_to_matrix(a[f]) for f in range(3)])
    assert np.array_equal(quat_to_matrix(a), per_frame)


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.standard_normal((n, 4))
    return np.asarray(q / np.linalg.norm(q, axis=-1, keepdims=True))


def _slerp_ref(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The masked form for every pair, as slerp was written before its unmasked shortcut."""
    q0 = q0 / np.linalg.norm(q0, axis=-1, keepdims=True)
    q1 = q1 / np.linalg.norm(q1, axis=-1, keepdims=True)
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_t = np.sin(theta)
    small = sin_t < 1e-9
    tt = t[..., None]
    w0 = np.where(small, 1.0 - tt, np.sin((1.0 - tt) * theta) / np.where(small, 1.0, sin_t))
    w1 = np.where(small, tt, np.sin(tt * theta) / np.where(small, 1.0, sin_t))
    out = w0 * q0 + w1 * q1
    return np.asarray(out / np.linalg.norm(out, axis=-1, keepdims=True))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 8), parallel=st.booleans())
def test_slerp_unmasked_shortcut_is_the_masked_form(seed: int, n: int, parallel: bool) -> None:
    rng = np.random.default_rng(seed)
    q0, q1, t = _unit(rng, n), _unit(rng, n), rng.random(n)
    if parallel:  # some pairs the same rotation (either sign): the masked branch
        q1[: (n + 1) // 2] = q0[: (n + 1) // 2] * rng.choice([-1.0, 1.0])
    assert np.array_equal(slerp(q0, q1, t), _slerp_ref(q0, q1, t))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 20), still=st.integers(0, 3))
def test_quat_from_rotvec_and_normalize_shortcuts(seed: int, n: int, still: int) -> None:
    """Against the masked forms (the branch for zero rotations and zero quaternions taken for every element)."""
    rng = np.random.default_rng(seed)
    r = rng.standard_normal((n, 3)) * rng.choice([1e-3, 1.0, 3.0])
    r[: min(still, n)] = 0.0
    angle = np.linalg.norm(r, axis=-1)
    half = 0.5 * angle
    k = np.where(angle > 1e-12, np.sin(half) / np.where(angle > 1e-12, angle, 1.0), 0.5 - angle**2 / 48.0)
    assert np.array_equal(quat_from_rotvec(r), np.concatenate((np.cos(half)[..., None], r * k[..., None]), axis=-1))
    q = rng.standard_normal((n, 4))
    q[: min(still, n)] = 0.0
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    ref = np.divide(q, norm, out=np.zeros_like(q), where=norm > 0)
    ref[..., 0] = np.where(norm[..., 0] == 0, 1.0, ref[..., 0])
    assert np.array_equal(quat_normalize(q), ref)


def test_matrix_to_euler_writes_the_three_angles() -> None:
    rng = np.random.default_rng(7)
    m = quat_to_matrix(_unit(rng, 59))[None]
    got = matrix_to_euler(m, "YXZ")  # R = Ry(a) Rx(b) Rz(c)
    a = np.arctan2(m[..., 0, 2], m[..., 2, 2])
    b = np.arctan2(-1.0 * m[..., 1, 2], np.hypot(m[..., 1, 1], m[..., 1, 0]))
    c = np.arctan2(m[..., 1, 0], m[..., 1, 1])
    assert got.shape == (1, 59, 3)
    assert np.array_equal(got, np.degrees(np.stack((a, b, c), axis=-1)))
