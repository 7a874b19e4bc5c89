"""Rotations: Euler angles (all six orders) <-> Hamilton quaternions, and quaternion algebra.

Conventions (SPEC section 2):

* Quaternions are arrays ``(..., 4)`` ordered ``(s, x, y, z)``, Hamilton
  product, active rotation of column vectors: ``v' = q v q*``.
* An Euler ``order`` such as ``"YXZ"`` means ``R = Ry(a0) @ Rx(a1) @ Rz(a2)``
  with the angles in the same order as the letters, in degrees, exactly as
  BVH channels are read left to right.
* The vendor's DCM is ``R(q)`` transposed (:func:`quat_to_dcm`): its rows are
  the bone's X, Y, Z axes in global coordinates.

Everything is vectorised over leading dimensions; no scipy.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = [
    "ORDERS",
    "wrap_angle",
    "check_order",
    "euler_to_quat",
    "quat_to_euler",
    "euler_to_matrix",
    "matrix_to_euler",
    "quat_mul",
    "quat_conj",
    "quat_inv",
    "quat_normalize",
    "quat_rotate",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_to_dcm",
    "quat_identity",
    "quat_from_axis_angle",
    "quat_to_rotvec",
    "quat_from_rotvec",
    "quat_between",
    "quat_angle",
    "quat_canonical",
    "quat_continuous",
    "slerp",
    "yaw_quat",
    "twist_about_y",
    "twist_angle",
]

ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
_AXIS = {"X": 0, "Y": 1, "Z": 2}


def check_order(order: str) -> str:
    """Upper-cased ``order`` if it is one of the six Tait-Bryan orders, else ValueError."""
    o = order.upper()
    if o not in ORDERS:
        raise ValueError(f"rotation order must be one of {', '.join(ORDERS)}, got {order!r}")
    return o


def quat_identity(shape: tuple[int, ...] = ()) -> np.ndarray:
    q = np.zeros(shape + (4,))
    q[..., 0] = 1.0
    return q


# The Hamilton product's 16 terms (the gathered form of quat_mul): component c is ((T[c,0] + T[c,1]) + T[c,2]) + T[c,3]
# with T[c,n] = SIGN[c,n] a[A[c,n]] b[B[c,n]], the textbook formula's products and sums in its order (a - b == a + (-b)).
_MUL_A = np.array([[0, 1, 2, 3], [0, 1, 2, 3], [0, 1, 2, 3], [0, 1, 2, 3]], dtype=np.intp)
_MUL_B = np.array([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]], dtype=np.intp)
_MUL_SIGN = np.array([[1.0, -1.0, -1.0, -1.0], [1.0, 1.0, 1.0, -1.0], [1.0, -1.0, 1.0, 1.0], [1.0, 1.0, -1.0, 1.0]])
_MUL_FLAT = (4 * _MUL_A + _MUL_B).reshape(16)  # index into the (4 x 4) outer product a_i b_j, flattened


_SMALL = 256
"""Arrays of at most this many elements take the gathered form of :func:`quat_mul`, :func:`_cross` and
:func:`quat_to_matrix` (a few numpy calls; per-call overhead is their cost), larger ones the column form (a pass per
term; memory traffic is their cost). Both compute the same products and sums in the same order: the same bits."""


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` (apply b, then a), broadcasting.

    ``(aw bw - ax bx - ay by - az bz, aw bx + ax bw + ay bz - az by, aw by - ax bz + ay bw + az bx,
    aw bz + ax by - ay bx + az bw)``, summed left to right.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.size <= _SMALL and b.size <= _SMALL:
        outer = a[..., :, None] * b[..., None, :]
        t = outer.reshape(outer.shape[:-2] + (16,)).take(_MUL_FLAT, axis=-1).reshape(outer.shape)
        t *= _MUL_SIGN
        out: np.ndarray = t[..., 0] + t[..., 1]
        out += t[..., 2]
        out += t[..., 3]
        return out
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        axis=-1,
    )


_CONJ = np.array([1.0, -1.0, -1.0, -1.0])


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate; the inverse of a unit quaternion."""
    q = np.asarray(q, dtype=np.float64)
    return np.asarray(q * _CONJ)


def quat_inv(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return np.asarray(quat_conj(q) / np.sum(q * q, axis=-1, keepdims=True))


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s); a zero quaternion becomes the identity."""
    q = np.asarray(q, dtype=np.float64)
    n = _norm(q)
    if (n > 0).all():
        unit: np.ndarray = q / n
        return unit
    out: np.ndarray = np.divide(q, n, out=np.zeros_like(q), where=n > 0)
    out[..., 0] = np.where(n[..., 0] == 0, 1.0, out[..., 0])
    return out


def _norm(v: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis, kept as a length-1 axis: what ``np.linalg.norm(v, axis=-1, keepdims=True)``
    computes (the same sum of squares), without its overhead."""
    n: np.ndarray = np.sqrt(np.add.reduce(v * v, axis=-1, keepdims=True))
    return n


def quat_canonical(q: np.ndarray) -> np.ndarray:
    """The same rotations with a non-negative scalar part."""
    q = np.asarray(q, dtype=np.float64)
    return np.where(q[..., :1] < 0, -q, q)


def quat_continuous(q: np.ndarray, axis: int = 0) -> np.ndarray:
    """Flip signs along ``axis`` (time) so consecutive quaternions are in the same hemisphere."""
    q = np.array(q, dtype=np.float64)
    q = np.moveaxis(q, axis, 0)
    if q.shape[0] > 1:
        dots = np.sum(q[1:] * q[:-1], axis=-1)
        flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
        q[1:] *= flips[..., None]
    return np.moveaxis(q, 0, axis)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4): ``q v q*``."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    w = q[..., :1]
    u = q[..., 1:]
    if u.size <= _SMALL and v.size <= _SMALL:  # the gathered form, u's two gathers shared by both cross products
        u1, u2 = u.take(_CROSS_1, axis=-1), u.take(_CROSS_2, axis=-1)
        t = u1 * v.take(_CROSS_2, axis=-1)
        t -= u2 * v.take(_CROSS_1, axis=-1)
        t *= 2.0
        out: np.ndarray = w * t
        out += v
        c = u1 * t.take(_CROSS_2, axis=-1)
        c -= u2 * t.take(_CROSS_1, axis=-1)
        out += c
        return out
    t = _cross(u, v)
    t *= 2.0
    rotated: np.ndarray = w * t
    rotated += v  # v + w t, then + u x t
    rotated += _cross(u, t)
    return rotated


_CROSS_1 = np.array([1, 2, 0], dtype=np.intp)
_CROSS_2 = np.array([2, 0, 1], dtype=np.intp)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis, ``(a1 b2 - a2 b1, a2 b0 - a0 b2, a0 b1 - a1 b0)`` (np.cross costs ~20 us of
    overhead a call)."""
    if a.size <= _SMALL and b.size <= _SMALL:
        out: np.ndarray = a.take(_CROSS_1, axis=-1) * b.take(_CROSS_2, axis=-1)
        out -= a.take(_CROSS_2, axis=-1) * b.take(_CROSS_1, axis=-1)
        return out
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


# R(q)'s nine entries (the gathered form of quat_to_matrix) from the (4 x 4) outer product P = q_i q_j (flattened,
# w x y z): entry e is 2 (P[_M_A[e]] + _M_SIGN[e] P[_M_B[e]]), taken from 1 on the diagonal: R00 = 1 - 2 (yy + zz),
# R01 = 2 (xy - wz), as the column form writes them.
_M_A = np.array([10, 6, 7, 6, 5, 11, 7, 11, 5], dtype=np.intp)  # yy xy xz | xy xx yz | xz yz xx
_M_B = np.array([15, 3, 2, 3, 15, 1, 2, 1, 10], dtype=np.intp)  # zz wz wy | wz zz wx | wy wx yy
_M_SIGN = np.array([1.0, -1.0, 1.0, 1.0, 1.0, -1.0, -1.0, 1.0, 1.0])
_M_DIAG = np.array([0, 4, 8], dtype=np.intp)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``R(q)`` (..., 3, 3) of unit quaternions, ``v' = R @ v``."""
    q = np.asarray(q, dtype=np.float64)
    if q.size <= _SMALL:
        p = (q[..., :, None] * q[..., None, :]).reshape(q.shape[:-1] + (16,))
        e: np.ndarray = p.take(_M_B, axis=-1)
        e *= _M_SIGN
        e += p.take(_M_A, axis=-1)
        e *= 2.0
        e[..., _M_DIAG] = 1.0 - e[..., _M_DIAG]
        return e.reshape(q.shape[:-1] + (3, 3))
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (yy + zz)
    m[..., 0, 1] = 2 * (xy - wz)
    m[..., 0, 2] = 2 * (xz + wy)
    m[..., 1, 0] = 2 * (xy + wz)
    m[..., 1, 1] = 1 - 2 * (xx + zz)
    m[..., 1, 2] = 2 * (yz - wx)
    m[..., 2, 0] = 2 * (xz - wy)
    m[..., 2, 1] = 2 * (yz + wx)
    m[..., 2, 2] = 1 - 2 * (xx + yy)
    return m


def quat_to_dcm(q: np.ndarray) -> np.ndarray:
    """The vendor's DCM: ``R(q)`` transposed; row k is the bone's k-th axis in global coordinates."""
    return np.swapaxes(quat_to_matrix(q), -1, -2)


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Unit quaternions (s >= 0) of rotation matrices (..., 3, 3).

    Shepperd's method: per matrix, the largest of (trace, m00, m11, m22)
    picks the well-conditioned formula, so no branch loses precision.
    Memory stays O(n); the common trace > 0 case is one vectorised pass.
    """
    m = np.asarray(m, dtype=np.float64)
    shape = m.shape[:-2]
    f = m.reshape(-1, 3, 3)
    m00, m11, m22 = f[:, 0, 0], f[:, 1, 1], f[:, 2, 2]
    trace = m00 + m11 + m22
    q = np.empty((f.shape[0], 4))
    diag = np.stack((trace, m00, m11, m22), axis=-1)
    best = np.argmax(diag, axis=-1)
    for case in range(4):
        idx = np.nonzero(best == case)[0]
        if idx.size == 0:
            continue
        g = f[idx]
        a00, a11, a22 = g[:, 0, 0], g[:, 1, 1], g[:, 2, 2]
        if case == 0:
            r = np.sqrt(1.0 + a00 + a11 + a22)
            h = 0.5 / r
            q[idx] = np.stack((0.5 * r, (g[:, 2, 1] - g[:, 1, 2]) * h, (g[:, 0, 2] - g[:, 2, 0]) * h, (g[:, 1, 0] - g[:, 0, 1]) * h), -1)
        elif case == 1:
            r = np.sqrt(1.0 + a00 - a11 - a22)
            h = 0.5 / r
            q[idx] = np.stack(((g[:, 2, 1] - g[:, 1, 2]) * h, 0.5 * r, (g[:, 0, 1] + g[:, 1, 0]) * h, (g[:, 0, 2] + g[:, 2, 0]) * h), -1)
        elif case == 2:
            r = np.sqrt(1.0 - a00 + a11 - a22)
            h = 0.5 / r
            q[idx] = np.stack(((g[:, 0, 2] - g[:, 2, 0]) * h, (g[:, 0, 1] + g[:, 1, 0]) * h, 0.5 * r, (g[:, 1, 2] + g[:, 2, 1]) * h), -1)
        else:
            r = np.sqrt(1.0 - a00 - a11 + a22)
            h = 0.5 / r
            q[idx] = np.stack(((g[:, 1, 0] - g[:, 0, 1]) * h, (g[:, 0, 2] + g[:, 2, 0]) * h, (g[:, 1, 2] + g[:, 2, 1]) * h, 0.5 * r), -1)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    np.negative(q, out=q, where=q[:, :1] < 0)
    return q.reshape(shape + (4,))


def soa_matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Unit quaternions (4, ...) (s >= 0) of rotation matrices held as structure-of-arrays (3, 3, ...).

    The trace branch of :func:`matrix_to_quat` runs on whole contiguous rows;
    only the matrices where another branch is better conditioned (rotations
    past about 90 degrees) are gathered and sent through :func:`matrix_to_quat`.
    """
    m00, m11, m22 = m[0, 0], m[1, 1], m[2, 2]
    trace = m00 + m11 + m22
    r = np.sqrt(np.maximum(1.0 + trace, 1e-300))
    h = 0.5 / r
    q = np.empty((4,) + trace.shape)
    q[0] = 0.5 * r
    np.multiply(m[2, 1] - m[1, 2], h, out=q[1])
    np.multiply(m[0, 2] - m[2, 0], h, out=q[2])
    np.multiply(m[1, 0] - m[0, 1], h, out=q[3])
    other = trace < np.maximum(np.maximum(m00, m11), m22)
    if other.any():
        idx = np.nonzero(other)
        q[(slice(None),) + idx] = matrix_to_quat(np.moveaxis(m[(slice(None), slice(None)) + idx], (0, 1), (-2, -1))).T
    return q


def _axis_quats(angles_rad: np.ndarray, axis: int) -> np.ndarray:
    half = 0.5 * angles_rad
    q = np.zeros(angles_rad.shape + (4,))
    q[..., 0] = np.cos(half)
    q[..., 1 + axis] = np.sin(half)
    return q


def euler_to_quat(angles_deg: np.ndarray, order: str = "YXZ") -> np.ndarray:
    """Quaternions of Euler angles in degrees, ``R = R_order[0](a0) @ R_order[1](a1) @ R_order[2](a2)``."""
    order = check_order(order)
    a = np.radians(np.asarray(angles_deg, dtype=np.float64))
    i, j, k = (_AXIS[c] for c in order)
    return quat_mul(quat_mul(_axis_quats(a[..., 0], i), _axis_quats(a[..., 1], j)), _axis_quats(a[..., 2], k))


def _mix(p: np.ndarray, x: np.ndarray | float, q: np.ndarray, y: np.ndarray | float) -> np.ndarray | float:
    """``p * x + q * y`` where x or y may be the constant 0.0 or 1.0 (skipping the work)."""
    terms = [t for t in ((p, x), (q, y)) if not (isinstance(t[1], float) and t[1] == 0.0)]
    if not terms:
        return 0.0
    out = [c if (isinstance(v, float) and v == 1.0) else c * v for c, v in terms]
    return out[0] if len(out) == 1 else out[0] + out[1]


def euler_matrix_entries(angles_rad: np.ndarray, order: str) -> list[list[np.ndarray | float]]:
    """The 3 x 3 entries of ``R_i(a0) R_j(a1) R_k(a2)``, the three angles (rad) on the LAST axis.

    Entries that are constant stay Python floats (0.0 or 1.0), so callers
    can skip them.
    """
    return _entries(lambda col: angles_rad[..., col], order)


def euler_matrix_entries_first(angles_rad: np.ndarray, order: str) -> list[list[np.ndarray | float]]:
    """As :func:`euler_matrix_entries`, with the three angles on the FIRST axis (structure-of-arrays)."""
    return _entries(lambda col: angles_rad[col], order)


def _entries(angle: Callable[[int], np.ndarray], order: str) -> list[list[np.ndarray | float]]:
    i, j, k = (_AXIS[c] for c in check_order(order))
    m: list[list[np.ndarray | float]] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    for axis, col in ((k, 2), (j, 1), (i, 0)):  # R_i (R_j (R_k)): each axis rotation mixes two rows
        a = angle(col)
        c = np.cos(a)
        s = np.sin(a)
        b, d = (axis + 1) % 3, (axis + 2) % 3
        row_b, row_d = m[b], m[d]
        m[b] = [_mix(c, row_b[n], -s, row_d[n]) for n in range(3)]
        m[d] = [_mix(s, row_b[n], c, row_d[n]) for n in range(3)]
    return m


def euler_to_matrix(angles_deg: np.ndarray, order: str = "YXZ") -> np.ndarray:
    """Rotation matrices (..., 3, 3) of Euler angles in degrees (see :func:`euler_to_quat`).

    Built entry by entry on contiguous arrays; entries known to be 0 or 1 cost nothing.
    """
    a = np.radians(np.asarray(angles_deg, dtype=np.float64))
    m = euler_matrix_entries(a, order)
    out = np.empty(a.shape[:-1] + (3, 3))
    for r in range(3):
        for n in range(3):
            out[..., r, n] = m[r][n]
    return out


def matrix_to_euler(m: np.ndarray, order: str = "YXZ") -> np.ndarray:
    """Euler angles in degrees (a0, a1, a2) with ``R = R_i(a0) R_j(a1) R_k(a2)``.

    a1 lies in [-90, 90]; at gimbal lock (|a1| = 90) a2 is set to 0 and a0
    carries the whole remaining rotation.
    """
    order = check_order(order)
    m = np.asarray(m, dtype=np.float64)
    i, j, k = (_AXIS[c] for c in order)
    sign = 1.0 if (j - i) % 3 == 1 else -1.0  # +1 for cyclic orders (XYZ, YZX, ZXY)
    mik = m[..., i, k]
    cos_b = np.hypot(m[..., i, i], m[..., i, j])
    b = np.arctan2(sign * mik, cos_b)
    a = np.arctan2(-sign * m[..., j, k], m[..., k, k])
    c = np.arctan2(-sign * m[..., i, j], m[..., i, i])
    lock = cos_b < 1e-9
    if lock.any():
        # R = R_i(a) R_j(+-90) with c = 0: a from the j-k block of rows j, k.
        a_lock = np.arctan2(sign * m[..., k, j], m[..., j, j])
        a = np.where(lock, a_lock, a)
        c = np.where(lock, 0.0, c)
    out = np.empty(np.shape(a) + (3,))
    for n, angle in enumerate((a, b, c)):
        np.degrees(angle, out=out[..., n])
    return out


def quat_to_euler(q: np.ndarray, order: str = "YXZ") -> np.ndarray:
    """Euler angles in degrees of unit quaternions (see :func:`matrix_to_euler`)."""
    return matrix_to_euler(quat_to_matrix(quat_normalize(q)), order)


def quat_from_axis_angle(axis: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle_rad, dtype=np.float64)[..., None]
    return np.concatenate((np.cos(half), np.sin(half) * axis), axis=-1)


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (axis x angle, rad) of unit quaternions; the shorter way round."""
    q = quat_canonical(q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 0])
    scale = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0)
    return np.asarray(v * scale[..., None])


def quat_from_rotvec(r: np.ndarray) -> np.ndarray:
    """Unit quaternions of rotation vectors (rad)."""
    r = np.asarray(r, dtype=np.float64)
    angle = _norm(r)[..., 0]
    half = 0.5 * angle
    # sin(half)/angle, with its limit 1/2 at 0
    turning = angle > 1e-12
    if turning.all():
        k = np.sin(half) / angle
    else:
        k = np.where(turning, np.sin(half) / np.where(turning, angle, 1.0), 0.5 - angle**2 / 48.0)
    out = np.empty(r.shape[:-1] + (4,))
    out[..., 0] = np.cos(half)
    np.multiply(r, k[..., None], out=out[..., 1:])
    return out


def quat_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest rotations taking directions ``a`` onto directions ``b`` (..., 3), as unit quaternions (..., 4).

    Exactly opposite directions have no single shortest rotation: they give the identity (a zero quaternion,
    normalised), not a half turn. Callers pass directions that are close (the gravity correction) or checked.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return quat_normalize(np.concatenate(((1.0 + np.sum(a * b, axis=-1))[..., None], np.cross(a, b)), axis=-1))


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray:
    """Angle(s) in radians wrapped into [-pi, pi)."""
    return (np.asarray(angle_rad, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in radians of the rotation taking ``a`` to ``b`` (0..pi)."""
    rel = quat_mul(quat_conj(quat_normalize(a)), quat_normalize(b))
    # atan2 keeps full precision for tiny angles, where arccos(dot) does not
    return np.asarray(2.0 * np.arctan2(np.linalg.norm(rel[..., 1:], axis=-1), np.abs(rel[..., 0])))


def slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Spherical linear interpolation from ``q0`` (t=0) to ``q1`` (t=1), the shorter way."""
    q0 = quat_normalize(q0)
    q1 = quat_normalize(q1)
    t = np.asarray(t, dtype=np.float64)
    dot = np.add.reduce(q0 * q1, axis=-1, keepdims=True)
    flip = dot < 0
    if flip.shape[:-1] == q1.shape[:-1]:
        np.negative(q1, out=q1, where=flip)  # q1 is quat_normalize's own array
    else:
        q1 = np.where(flip, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.minimum(np.maximum(dot, -1.0), 1.0))
    sin_t = np.sin(theta)
    small = sin_t < 1e-9
    tt = t[..., None] if t.ndim else t
    if small.any():
        w0 = np.where(small, 1.0 - tt, np.sin((1.0 - tt) * theta) / np.where(small, 1.0, sin_t))
        w1 = np.where(small, tt, np.sin(tt * theta) / np.where(small, 1.0, sin_t))
    else:
        w0 = np.sin((1.0 - tt) * theta) / sin_t
        w1 = np.sin(tt * theta) / sin_t
    return quat_normalize(w0 * q0 + w1 * q1)


def yaw_quat(angle_rad: np.ndarray | float) -> np.ndarray:
    """Rotation(s) by ``angle_rad`` (rad, right-handed) about the Y axis (BVH up), shape ``angle.shape + (4,)``."""
    a = np.asarray(angle_rad, dtype=np.float64)
    q = np.zeros(a.shape + (4,))
    q[..., 0] = np.cos(0.5 * a)
    q[..., 2] = np.sin(0.5 * a)
    return q


def twist_about_y(q: np.ndarray) -> np.ndarray:
    """The twist about Y of the swing-twist split ``q = twist * swing`` (the swing's axis perpendicular to Y).

    A rotation with no Y component at all (a half turn about a horizontal axis) has no defined twist: the identity.
    """
    q = np.asarray(q, dtype=np.float64)
    t = np.zeros_like(q)
    t[..., 0] = q[..., 0]
    t[..., 2] = q[..., 2]
    return quat_normalize(t)


def twist_angle(q: np.ndarray) -> np.ndarray:
    """The angle (rad, in [-pi, pi)) of the twist about Y of ``q`` (:func:`twist_about_y`): a heading about the vertical."""
    q = np.asarray(q, dtype=np.float64)
    return wrap_angle(2.0 * np.arctan2(q[..., 2], q[..., 0]))
