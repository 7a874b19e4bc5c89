"""Whole-body motion between still poses: parent-relative blends, and a quarter turn stepped on planted feet.

Rotations are quaternions (s, x, y, z) in BVH axes (Y up, the avatar facing +Z at rest, its left +X), positions in
cm. A blend slerps every joint's *local* (parent-relative) rotation, so no joint bends beyond the range of its two
endpoint poses; the hip is placed by a rule of the caller.

:func:`quarter_turn` turns an upright pose 90 deg to the left about the vertical in two steps, as a subject turns on
the spot: first the pelvis turns 45 deg over the planted left leg (it stays still, its hip joint rotating) while the
right foot steps round to its place in the turned pose; then the pelvis turns the other 45 deg over the planted right
leg while the left foot steps round. The planted foot's heel and toe stay where they are in 3D; every segment, the
feet too, ends turned by 90 deg about the vertical.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from axisbridge.kinematics.fk import global_rotations, local_rotations, positions_from_globals
from axisbridge.kinematics.rotations import quat_between, quat_conj, quat_from_axis_angle, quat_from_rotvec, quat_mul, quat_rotate, slerp

__all__ = [
    "MATCH_DEG",
    "blend_local",
    "floor_toes",
    "pinned_blend",
    "planted_blend",
    "quarter_turn",
    "reach_leg",
    "run_in",
    "smoothstep",
    "toe_points",
    "velocity_blend",
    "yaw",
]

STEP_LIFT_DEG = 20.0
"""Peak flexion of a stepping leg (deg): the thigh forward by this, the knee by twice it, the foot back level; the
foot rises about 5 cm."""

_UP = np.array([0.0, 1.0, 0.0])
_LATERAL = np.array([1.0, 0.0, 0.0])  # a leg bone's flexion axis, in its own axes


def smoothstep(n: int) -> np.ndarray:
    """(n,) weights 3x^2 - 2x^3 at x = 1/(n+1) .. n/(n+1): strictly between the two ends, zero rate at both."""
    x = (np.arange(n) + 1) / (n + 1)
    return x * x * (3 - 2 * x)


def yaw(angle_rad: np.ndarray | float) -> np.ndarray:
    """(..., 4) rotations about the vertical (+Y) by ``angle_rad``: positive turns the facing +Z towards +X (left)."""
    return quat_from_axis_angle(_UP, np.asarray(angle_rad, dtype=np.float64))


def blend_local(skeleton: Any, a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(len(w), joints, 4) global rotations of the pose ``a`` blended into ``b`` by the weights ``w`` (0: ``a``).

    ``a``, ``b``: local rotations (root global), (joints, 4) or (len(w), joints, 4); each joint's is slerped.
    """
    n = len(w)
    la = np.broadcast_to(a, (n, skeleton.n_joints, 4))
    lb = np.broadcast_to(b, (n, skeleton.n_joints, 4))
    return global_rotations(skeleton, slerp(la, lb, np.broadcast_to(np.asarray(w)[:, None], (n, skeleton.n_joints))))


_SIDES = ("Left", "Right")


def toe_points(skeleton: Any, g: np.ndarray, hip: np.ndarray) -> np.ndarray:
    """(..., 2, 3) the left and right toe (the foot's End Site) for global rotations ``g`` and hip positions ``hip``."""
    feet = [skeleton.index(s + "Foot") for s in _SIDES]
    tips = np.stack([skeleton.end_sites.get(s + "Foot", np.zeros(3)) for s in _SIDES])
    out: np.ndarray = positions_from_globals(skeleton, g, root=hip)[..., feet, :] + quat_rotate(g[..., feet, :], tips)
    return out


def floor_toes(skeleton: Any, g: np.ndarray, hip: np.ndarray, floor: float | None = None) -> np.ndarray:
    """(2, 3) where the toes of the pose ``g`` (joints, 4; hip at ``hip``) stand when each leg reaches the floor: each
    toe's place lowered to the height ``floor`` (cm; None: the lower toe's height, the floor the pose stands on)."""
    toes = toe_points(skeleton, g, hip)
    toes[:, 1] = toes[:, 1].min() if floor is None else floor
    return toes


def reach_leg(skeleton: Any, g: np.ndarray, hip: np.ndarray, side: str, ankle: np.ndarray) -> np.ndarray:
    """Global rotations ``g`` (..., joints, 4) with the ``side`` leg's thigh and shank turned so its ankle reaches
    ``ankle`` (..., 3) from the hip joint (hip at ``hip``), or comes as close as the straightened leg allows.

    The knee bends in the plane normal to the thigh's own +X (its flexion axis), forwards; the foot and everything
    below it keep their global rotations.
    """
    up, knee, foot = (skeleton.index(side + n) for n in ("UpLeg", "Leg", "Foot"))
    g = g.copy()
    pos = positions_from_globals(skeleton, g, root=hip)
    h, k0, a0 = pos[..., up, :], pos[..., knee, :], pos[..., foot, :]
    la, lb = float(np.linalg.norm(skeleton.offsets[knee])), float(np.linalg.norm(skeleton.offsets[foot]))
    reach = np.asarray(ankle, dtype=np.float64) - h
    d = np.clip(np.linalg.norm(reach, axis=-1, keepdims=True), abs(la - lb) + 1e-6, la + lb)
    e = reach / np.maximum(np.linalg.norm(reach, axis=-1, keepdims=True), 1e-12)
    f = np.cross(e, quat_rotate(g[..., up, :], _LATERAL))  # forwards, in the bending plane
    f /= np.maximum(np.linalg.norm(f, axis=-1, keepdims=True), 1e-12)
    cos_a = np.clip((la * la + d * d - lb * lb) / (2 * la * d), -1.0, 1.0)
    k = h + la * (cos_a * e + np.sqrt(1.0 - cos_a * cos_a) * f)
    thigh = quat_between(k0 - h, k - h)
    shank = quat_mul(quat_between(quat_rotate(thigh, a0 - k0), h + d * e - k), thigh)
    g[..., up, :] = quat_mul(thigh, g[..., up, :])
    g[..., knee, :] = quat_mul(shank, g[..., knee, :])
    return g


def planted_blend(
    skeleton: Any, a: np.ndarray, b: np.ndarray, w: np.ndarray, toes: np.ndarray, planted: str = "Left"
) -> tuple[np.ndarray, np.ndarray]:
    """(len(w), joints, 4) global rotations and (len(w), 3) hips of the pose ``a`` blended into ``b`` on planted feet.

    ``a``, ``b``: local rotations (joints, 4); every joint's is slerped by the weights ``w`` (0: ``a``)
    (:func:`blend_local`). The hip is placed so the ``planted`` foot's toe stands at its place in ``toes`` (2, 3: left,
    right; :func:`floor_toes`), the foot turning about it; the other leg bends to set its own toe at its place, or
    straightens towards it (:func:`reach_leg`). A weight of 1 gives the pose ``b`` standing on the same places.
    """
    g = blend_local(skeleton, a, b, w)
    feet = [skeleton.index(s + "Foot") for s in _SIDES]
    tips = np.stack([skeleton.end_sites.get(s + "Foot", np.zeros(3)) for s in _SIDES])
    ankles = toes[None] - quat_rotate(g[:, feet], tips)  # (n, 2, 3) where each ankle goes
    p = _SIDES.index(planted)
    hips = ankles[:, p] - positions_from_globals(skeleton, g)[:, feet[p]]
    return reach_leg(skeleton, g, hips, _SIDES[1 - p], ankles[:, 1 - p]), hips


def pinned_blend(
    skeleton: Any, a: np.ndarray, b: np.ndarray, w: np.ndarray, joint: int, offset: np.ndarray, place: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(len(w), joints, 4) global rotations and (len(w), 3) hips of the pose ``a`` blended into ``b`` (local rotations
    (joints, 4), each joint's slerped by the weights ``w``: :func:`blend_local`), the hip placed so the point at
    ``offset`` (3,) cm in the axes of ``joint`` stands at ``place`` ((3,) or (len(w), 3) cm); the segment turns about it."""
    g = blend_local(skeleton, a, b, w)
    point = positions_from_globals(skeleton, g)[:, joint] + quat_rotate(g[:, joint], offset)
    return g, np.broadcast_to(place, point.shape) - point


def run_in(local: np.ndarray, hip: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A take's first frames played from rest: (n, joints, 4) local rotations and (n, 3) hips.

    ``local``: (frames, joints, 4) the take's local rotations (root global), hemisphere-continuous; ``hip``: (frames, 3)
    its hip positions; ``n``: the run-in's frames (even, ``n // 2`` < frames). Frame ``i`` shows the take at the time
    ``tau = n F(i / n)`` (frames), ``F(x) = x^3 - x^4 / 2``: the playback speed ``tau' = 3x^2 - 2x^3`` rises smoothly from
    0 to 1 (zero acceleration at both ends), so frame 0 is the take's first frame at rest and the frame after the last
    is the take's frame ``n // 2`` at its own speed. Between take frames the local rotations are slerped, the hip
    interpolated linearly.
    """
    x = np.arange(n) / max(n, 1)
    tau = n * (x**3 - 0.5 * x**4)
    i0 = np.minimum(np.floor(tau).astype(np.intp), len(local) - 1)
    i1 = np.minimum(i0 + 1, len(local) - 1)
    f = tau - i0
    q = slerp(local[i0], local[i1], np.broadcast_to(f[:, None], (n, local.shape[1])))
    h = hip[i0] * (1 - f[:, None]) + hip[i1] * f[:, None]
    return q, h


MATCH_DEG = 1.0
"""How far (deg) a blend into or out of a moving take may carry a joint beyond the slerp between its two ends, to meet
the take's angular velocity: a joint turning fast at the seam gets a shorter ramp."""


def velocity_blend(skeleton: Any, a: np.ndarray, b: np.ndarray, rates: np.ndarray, n: int, dt: float, into: bool = True) -> np.ndarray:
    """(n, joints, 4) global rotations of a blend between a still pose and a moving take, their seam excluded.

    ``into``: from the pose ``a`` into the take starting at ``b`` (frames at -n*dt .. -dt before it); else out of the
    take ending at ``a`` into the pose ``b`` (frames dt .. n*dt after it). ``a``, ``b``: (joints, 4) local rotations;
    ``rates``: (joints, 3) the take's local body rates at the seam (rad/s). Each joint's local rotation is slerped
    between the two (:func:`smoothstep` weights) and turned at ``rates`` times a ramp ``t (1 - |t| / tau)^2`` (0 beyond
    ``tau``): rotation and angular velocity continuous at the seam, and no joint more than :data:`MATCH_DEG` beyond the
    slerp (``tau`` up to the blend's length, shorter for a fast joint).
    """
    w = smoothstep(n)
    t = ((np.arange(n) - n) if into else (np.arange(n) + 1)) * dt  # s from the seam
    speed = np.linalg.norm(rates, axis=-1)
    tau = np.minimum(n * dt, 27.0 / 4.0 * np.radians(MATCH_DEG) / np.maximum(speed, 1e-12))  # max |ramp| = 4 tau / 27
    u = np.clip(1.0 - np.abs(t)[:, None] / tau[None], 0.0, None)
    ramp = t[:, None] * u * u  # (n, joints) s
    base = slerp(np.broadcast_to(a, (n,) + a.shape), np.broadcast_to(b, (n,) + b.shape), np.broadcast_to(w[:, None], (n, a.shape[0])))
    return global_rotations(skeleton, quat_mul(base, quat_from_rotvec(rates[None] * ramp[:, :, None])))


def _leg(skeleton: Any, side: str) -> list[int]:
    """The joints of one leg: the ``UpLeg`` and everything below it."""
    top = skeleton.index(side + "UpLeg")
    out = [top]
    for j, p in enumerate(skeleton.parents):
        if p in out:
            out.append(j)
    return out


def _turn_phase(
    skeleton: Any,
    start: np.ndarray,
    hip: np.ndarray,
    planted: str,
    swing_end: np.ndarray,
    turn_rad: float,
    n: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One step of the turn: (n, joints, 4) globals and (n, 3) hips, then the end pose's globals and hip.

    The pelvis and everything above it turn by ``turn_rad`` about the vertical through the ``planted`` leg's hip joint;
    that leg keeps its global rotations (the hip joint turns over it); the other leg goes from its rotations in
    ``start`` to those of ``swing_end`` (joints, 4; only its leg's joints are read), flexing to lift the foot on the way.
    """
    root = skeleton.parents.index(-1)
    swing = "Right" if planted == "Left" else "Left"
    up_p, up_s = skeleton.index(planted + "UpLeg"), skeleton.index(swing + "UpLeg")
    knee, ankle = skeleton.index(swing + "Leg"), skeleton.index(swing + "Foot")
    pivot = hip + positions_from_globals(skeleton, start)[up_p]
    x = (np.arange(n) + 1) / (n + 1)
    s = smoothstep(n)
    lift = np.radians(STEP_LIFT_DEG) * np.sin(np.pi * x) ** 2
    turn = yaw(turn_rad * s)  # (n, 4)
    local = np.repeat(local_rotations(skeleton, start)[None], n, axis=0)
    local[:, root] = quat_mul(turn, start[root])
    above_p = quat_mul(turn, start[skeleton.parents[up_p]])  # the joints above the legs all turn
    above_s = quat_mul(turn, start[skeleton.parents[up_s]])
    local[:, up_p] = quat_mul(quat_conj(above_p), start[up_p])
    thigh = slerp(np.broadcast_to(start[up_s], (n, 4)), np.broadcast_to(swing_end[up_s], (n, 4)), s)
    local[:, up_s] = quat_mul(quat_mul(quat_conj(above_s), thigh), quat_from_axis_angle(_LATERAL, -lift))
    local[:, knee] = quat_mul(local[:, knee], quat_from_axis_angle(_LATERAL, 2 * lift))
    local[:, ankle] = quat_mul(local[:, ankle], quat_from_axis_angle(_LATERAL, -lift))
    hips = pivot + quat_rotate(turn, hip - pivot)
    end = start.copy()
    end_turn = yaw(turn_rad)
    others = [j for j in range(skeleton.n_joints) if j not in set(_leg(skeleton, "Left") + _leg(skeleton, "Right"))]
    end[others] = quat_mul(end_turn, start[others])
    end[_leg(skeleton, swing)] = swing_end[_leg(skeleton, swing)]
    return global_rotations(skeleton, local), hips, end, pivot + quat_rotate(end_turn, hip - pivot)


def quarter_turn(skeleton: Any, upright: np.ndarray, hip: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 90 deg turn to the left in two steps (module docstring) over ``n`` frames (first step ``n // 2``).

    Args:
        skeleton: the avatar (Axis Neuron joint names).
        upright: (joints, 4) global rotations of the pose before the turn, standing on both feet.
        hip: its hip position (cm).
        n: frames of the turn, strictly between its two still ends.

    Returns:
        (n, joints, 4) global rotations, (n, 3) hip positions, and the end's hip position: the end pose is ``upright``
        turned by 90 deg about the vertical (``yaw(pi / 2)`` times every global rotation).
    """
    final = quat_mul(yaw(np.pi / 2), upright)
    n1 = n // 2
    g1, h1, mid, mid_hip = _turn_phase(skeleton, upright, hip, "Left", final, np.pi / 4, n1)
    g2, h2, _, end_hip = _turn_phase(skeleton, mid, mid_hip, "Right", final, np.pi / 4, n - n1)
    return np.concatenate([g1, g2]), np.concatenate([h1, h2]), end_hip
