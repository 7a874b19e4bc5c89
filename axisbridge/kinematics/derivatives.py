"""Time derivatives of sampled motion, vectorised over frames (axis 0).

Two forms: *central* (for files: second-order accurate, one-sided at the
ends, no lag) and *causal* (for live frames: backward differences that use
only the past, so the value of frame i is known when frame i arrives; it
lags by half a frame for velocity and one frame for acceleration). Causal
differences compute nothing across the first frame: velocity is 0 on the
first frame and acceleration 0 on the first two (too few samples to say),
so a live converter that starts a history at any frame, mid-motion too,
publishes no spike there and gives exactly the file conversion's numbers.
"""

from __future__ import annotations

import numpy as np

from axisbridge.kinematics.rotations import quat_conj, quat_continuous, quat_mul, quat_to_rotvec

__all__ = ["velocity", "acceleration", "angular_velocity"]


def velocity(x: np.ndarray, dt: float, causal: bool = False) -> np.ndarray:
    """d/dt of samples ``x`` (frames, ...) with spacing ``dt`` seconds.

    Central: ``np.gradient`` (second order inside, first order at the ends).
    Causal: ``(x[i] - x[i-1]) / dt``, and 0 at the first frame.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.shape[0] < 2:
        return np.zeros_like(x)
    if causal:
        v = np.empty_like(x)
        v[0] = 0.0
        np.subtract(x[1:], x[:-1], out=v[1:])
        v[1:] /= dt
        return v
    out: np.ndarray = np.gradient(x, dt, axis=0)
    return out


def acceleration(x: np.ndarray, dt: float, causal: bool = False) -> np.ndarray:
    """Second derivative of ``x`` (frames, ...).

    Central: ``(x[i+1] - 2 x[i] + x[i-1]) / dt^2``, the ends copying their neighbour.
    Causal: ``(x[i] - 2 x[i-1] + x[i-2]) / dt^2``, and 0 at frames 0 and 1.
    """
    x = np.asarray(x, dtype=np.float64)
    a = np.zeros_like(x)
    if causal:
        if x.shape[0] >= 3:
            a[2:] = (x[2:] - 2.0 * x[1:-1] + x[:-2]) / (dt * dt)
        return a
    if x.shape[0] < 3:
        return a
    second = (x[2:] - 2.0 * x[1:-1] + x[:-2]) / (dt * dt)
    a[1:-1] = second
    a[0] = second[0]
    a[-1] = second[-1]
    return a


def angular_velocity(q: np.ndarray, dt: float, causal: bool = False, body: bool = True) -> np.ndarray:
    """Angular velocity (frames, ..., 3) in rad/s of orientations ``q`` (frames, ..., 4).

    ``body=True`` expresses it in the rotating (body / sensor) frame, as a
    gyroscope measures it; ``body=False`` in the global frame.
    Central: the mean of the two one-step rotation vectors around frame i,
    ``(rotvec(q[i-1]* q[i]) + rotvec(q[i]* q[i+1])) / 2dt`` (a relative
    rotation's axis is the same in both frames it joins); causal:
    ``rotvec(q[i-1]* q[i]) / dt``, 0 at the first frame.
    """
    q = quat_continuous(np.asarray(q, dtype=np.float64), axis=0)
    w = np.zeros(q.shape[:-1] + (3,))
    n = q.shape[0]
    if n < 2:
        return w

    def rel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return quat_mul(quat_conj(a), b) if body else quat_mul(b, quat_conj(a))

    step = quat_to_rotvec(rel(q[:-1], q[1:])) / dt  # step[i] spans frames i -> i+1
    if causal:
        w[1:] = step
        return w
    w[1:-1] = 0.5 * (step[:-1] + step[1:])
    w[0] = step[0]
    w[-1] = step[-1]
    return w
