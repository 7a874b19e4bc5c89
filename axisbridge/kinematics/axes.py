"""Axis systems and units (SPEC section 1).

* Global BVH axes: X north, Y up, Z east (right-handed), positions in cm.
* Global calc axes for X and V: north, east, down (right-handed), metres.

So ``ned = (x_bvh, z_bvh, -y_bvh) / 100`` and back
``bvh = (n, -d, e) * 100``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CM_PER_M", "bvh_to_ned", "ned_to_bvh", "bvh_vector_to_ned", "ned_vector_to_bvh", "GRAVITY", "UP_BVH", "GRAVITY_UP_CM_S2"]

CM_PER_M = 100.0
GRAVITY = 9.80665
"""Standard gravity, m/s^2 (the unit g of calc A)."""
UP_BVH = np.array([0.0, 1.0, 0.0])
"""The up direction in global BVH axes."""
GRAVITY_UP_CM_S2 = UP_BVH * (GRAVITY * CM_PER_M)
"""What an accelerometer at rest reads (specific force, cm/s^2, global BVH axes): g upwards; gravity is its opposite."""
GRAVITY_UP_CM_S2.setflags(write=False)


def bvh_vector_to_ned(v: np.ndarray) -> np.ndarray:
    """Re-express vectors (..., 3) from BVH axes (X north, Y up, Z east) in N-E-D, same unit."""
    v = np.asarray(v, dtype=np.float64)
    out = np.empty(v.shape)
    out[..., 0] = v[..., 0]
    out[..., 1] = v[..., 2]
    np.negative(v[..., 1], out=out[..., 2])
    return out


def ned_vector_to_bvh(v: np.ndarray) -> np.ndarray:
    """Re-express vectors (..., 3) from N-E-D in BVH axes, same unit."""
    v = np.asarray(v, dtype=np.float64)
    out = np.empty(v.shape)
    out[..., 0] = v[..., 0]
    np.negative(v[..., 2], out=out[..., 1])
    out[..., 2] = v[..., 1]
    return out


def bvh_to_ned(p_cm: np.ndarray) -> np.ndarray:
    """Positions in cm, BVH axes -> metres, N-E-D."""
    out: np.ndarray = bvh_vector_to_ned(p_cm) / CM_PER_M
    return out


def ned_to_bvh(p_m: np.ndarray) -> np.ndarray:
    """Positions in metres, N-E-D -> cm, BVH axes."""
    out: np.ndarray = ned_vector_to_bvh(p_m) * CM_PER_M
    return out
