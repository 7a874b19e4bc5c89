"""Conversions between BVH motion and calc data (SPEC sections 1, 4, 5), on arrays.

:class:`axisbridge.take.Take` wraps them (``Take.to_calc``, ``calc_to_take``).

BVH -> calc, per calc bone (the Axis order of SPEC section 4, or every joint
in BVH order for other skeletons):

* X: joint position, N-E-D metres, origin = the root (hip) at the first frame.
* V: d/dt of X (central differences for files, causal for live frames).
* Q: global rotation in BVH axes (not parent-relative), sign-continuous in time.
* A, W: the virtual sensor of :mod:`axisbridge.kinematics.sensor`.
* contact (left, right): per foot, the better of its two contact points
  (heel and toe, :func:`contact_points`), each from its height above the
  floor and its speed, see :func:`feet_contact`: a foot rolling on its heel
  or its toe is in contact.

calc -> BVH: local angles in the skeleton's own rotation orders from the
global Q (joints without a calc bone keep the identity local rotation), the
hip position from X (plus ``CalcData.origin`` when known, else the
skeleton's root offset, i.e. the T-pose hip height).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from axisbridge.errors import SkeletonMismatchError
from axisbridge.kinematics.axes import CM_PER_M, bvh_to_ned, ned_to_bvh
from axisbridge.kinematics.derivatives import velocity
from axisbridge.kinematics.fk import forward_kinematics, motion_from_pose
from axisbridge.kinematics.rotations import quat_canonical, quat_continuous, quat_rotate
from axisbridge.kinematics.sensor import SensorModel, virtual_imu
from axisbridge.model.calc import CalcData
from axisbridge.model.presets import calc_bones_for
from axisbridge.model.skeleton import Skeleton

__all__ = [
    "motion_to_calc",
    "calc_to_motion",
    "foot_contact",
    "feet_contact",
    "contact_points",
    "contact_point_positions",
    "place_points",
    "foot_joints",
    "calc_arrays",
    "CONTACT_HEIGHT_CM",
    "CONTACT_SPEED_M_S",
]

CONTACT_HEIGHT_CM = (2.0, 6.0)
"""Foot height above the floor (cm) below which contact is 1, above which it is 0."""
CONTACT_SPEED_M_S = (0.25, 0.75)
"""Foot speed (m/s) below which contact is 1, above which it is 0."""


def foot_joints(skeleton: Skeleton) -> tuple[int, int] | None:
    """Indices of the (left, right) foot joints, found by name (``...LeftFoot``), or None."""
    found: dict[str, int] = {}
    for side in ("Left", "Right"):
        for i, name in enumerate(skeleton.joints):
            base = name.rsplit(":", 1)[-1]
            if base.lower() in (f"{side}Foot".lower(), f"{side}Ankle".lower(), f"{side[0]}Foot".lower()):
                found[side] = i
                break
    if len(found) != 2:
        return None
    return found["Left"], found["Right"]


def contact_points(skeleton: Skeleton, feet: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(4,) joint index and (4, 3) local offsets (cm) of left heel, left toe, right heel, right toe.

    In the foot segment's axes: the toe is the foot's End Site, or its first child joint (a toe joint: the ball of
    the foot); the heel lies at the toe's height, behind the ankle by a quarter of the toe's horizontal reach. A
    foot with neither has both at its joint.
    """
    joints, offsets = [], []
    children = skeleton.children
    for foot in feet:
        toe = skeleton.end_sites.get(skeleton.joints[foot])
        if toe is None and children[foot]:
            toe = skeleton.offsets[children[foot][0]]
        toe = np.zeros(3) if toe is None else np.asarray(toe, dtype=np.float64)
        heel = np.array([-0.25 * toe[0], toe[1], -0.25 * toe[2]])
        joints += [foot, foot]
        offsets += [heel, toe]
    return np.array(joints, dtype=np.intp), np.array(offsets)


def foot_contact(heights_cm: np.ndarray, speeds_m_s: np.ndarray, floor_cm: float | np.ndarray) -> np.ndarray:
    """Contact 0..1 per point: the product of a height ramp and a speed ramp.

    Args:
        heights_cm: (..., points) height of each point, cm, Y up.
        speeds_m_s: (..., points) its speed, m/s.
        floor_cm: floor height (cm), scalar or broadcasting against the points (..., 1).
    """
    lo, hi = CONTACT_HEIGHT_CM
    c_h = hi - (heights_cm - floor_cm)
    c_h /= hi - lo
    slo, shi = CONTACT_SPEED_M_S
    c_v = np.subtract(shi, speeds_m_s)
    c_v /= shi - slo
    # clip to [0, 1] (np.clip's Python wrapper costs more than the arithmetic on a live frame)
    for c in (c_h, c_v):
        np.maximum(c, 0.0, out=c)
        np.minimum(c, 1.0, out=c)
    out: np.ndarray = c_h * c_v
    return out


def contact_point_positions(skeleton: Skeleton, pos: np.ndarray, quat: np.ndarray, feet: tuple[int, int]) -> np.ndarray:
    """(..., 4, 3) positions (cm) of the :func:`contact_points` from joint positions (..., joints, 3) and global
    rotations (..., joints, 4)."""
    return place_points(pos, quat, *contact_points(skeleton, feet))


def place_points(pos: np.ndarray, quat: np.ndarray, joints: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(..., points, 3) positions (cm) of points at ``offsets`` (points, 3) cm in the axes of ``joints`` (points,)."""
    out: np.ndarray = pos[..., joints, :] + quat_rotate(quat[..., joints, :], offsets)
    return out


def feet_contact(heights_cm: np.ndarray, speeds_m_s: np.ndarray, floor_cm: float | np.ndarray) -> np.ndarray:
    """Contact 0..1 of the (left, right) feet, (..., 2): per foot the better of its heel and toe.

    ``heights_cm``, ``speeds_m_s``: (..., 4) of the :func:`contact_points` (left heel, left toe, right heel,
    right toe); ``floor_cm`` as in :func:`foot_contact`.
    """
    c = foot_contact(heights_cm, speeds_m_s, floor_cm)
    out: np.ndarray = np.maximum(c[..., 0::2], c[..., 1::2])
    return out


def calc_arrays(
    skeleton: Skeleton,
    pos: np.ndarray,
    quat: np.ndarray,
    bones: Sequence[str],
    frame_time: float,
    origin: np.ndarray,
    sensor: SensorModel | None = None,
    causal: bool = False,
    floor_cm: float | np.ndarray | None = None,
    bone_quats: np.ndarray | None = None,
) -> tuple[np.ndarray, ...]:
    """X, V, Q, A, W, contact from FK output of consecutive frames.

    ``pos`` (time, ..., joints, 3) cm and ``quat`` (time, ..., joints, 4):
    time is axis 0; any batch axes (e.g. several actors of one skeleton)
    follow it. ``origin`` (..., 3) cm is the hip at the first frame;
    ``floor_cm`` the floor height (scalar or (...,)), default the lowest foot
    point of ``pos``. ``bone_quats`` (time, ..., bones, 4): Q already signed
    (default: the bones' rotations of ``quat``, the first frame's scalar part
    >= 0, then sign-continuous). Shared by :func:`take_to_calc` (whole files) and
    :class:`axisbridge.kinematics.calc_blocks.BlockCalc` (a window of a take in blocks).
    """
    idx = [skeleton.index(b) for b in bones]
    bone_pos = pos[..., idx, :]
    X = bvh_to_ned(bone_pos - np.asarray(origin)[..., None, :])
    V = velocity(X, frame_time, causal=causal)
    if bone_quats is None:
        Q = quat_continuous(quat[..., idx, :], axis=0)
        Q = np.where(Q[:1, ..., :1] < 0, -Q, Q)  # first frame with s >= 0, then continuous
    else:
        Q = bone_quats
    mounting = sensor.mounting_quats(bones) if sensor is not None else None
    A, W = virtual_imu(bone_pos, Q, frame_time, mounting, causal=causal)
    contact = np.zeros(pos.shape[:-2] + (2,))
    feet = foot_joints(skeleton)
    if feet is not None and pos.shape[0]:  # no frames: no contacts (and no floor)
        points = contact_point_positions(skeleton, pos, quat, feet)  # (time, ..., 4, 3) cm
        heights = points[..., 1]
        speeds = np.linalg.norm(velocity(points / CM_PER_M, frame_time, causal=causal), axis=-1)
        floor = np.min(heights) if floor_cm is None else np.asarray(floor_cm)[..., None]
        contact = feet_contact(heights, speeds, floor)
    return X, V, Q, A, W, contact


def motion_to_calc(
    skeleton: Skeleton,
    motion: np.ndarray,
    frame_time: float,
    bones: Sequence[str] | None = None,
    sensor: SensorModel | None = None,
    causal: bool = False,
    name: str = "",
) -> CalcData:
    """Calc data of BVH ``motion`` (frames, channels) on ``skeleton`` (central differences unless ``causal``).

    ``bones`` defaults to :func:`axisbridge.model.presets.calc_bones_for`: the 59
    (or 21) Axis calc bones for an Axis-like skeleton, every joint in BVH
    order otherwise. The floor for foot contact is the lowest foot point of
    the motion.
    """
    sk = skeleton
    bones = tuple(bones) if bones is not None else calc_bones_for(sk)
    missing = [b for b in bones if b not in sk.joints]
    if missing:
        raise SkeletonMismatchError(f"calc bones not in skeleton {sk.name!r}: {', '.join(missing[:5])}")
    pos, quat = forward_kinematics(sk, motion)
    root = sk.parents.index(-1)
    origin = pos[0, root].copy() if len(pos) else np.zeros(3)  # a take of no frames: the origin is 0
    X, V, Q, A, W, contact = calc_arrays(sk, pos, quat, bones, frame_time, origin, sensor, causal)
    return CalcData(bones, X, V, Q, A, W, contact, frame_time, [], name, origin)


def global_rotations_from_calc(calc: CalcData, skeleton: Skeleton) -> np.ndarray:
    """(frames, joints, 4) global rotations: calc Q where a bone exists, the parent's otherwise."""
    index = {b: i for i, b in enumerate(calc.bones)}
    g = np.empty((calc.n_frames, skeleton.n_joints, 4))
    for j, (name, parent) in enumerate(zip(skeleton.joints, skeleton.parents)):
        if name in index:
            g[:, j] = calc.Q[:, index[name]]
        elif parent >= 0:
            g[:, j] = g[:, parent]
        else:
            g[:, j] = (1.0, 0.0, 0.0, 0.0)
    return g


def calc_to_motion(calc: CalcData, skeleton: Skeleton) -> np.ndarray:
    """(frames, channels) BVH motion from calc data: local angles in each joint's order, hip position from X.

    ``skeleton`` gives offsets and channel layout (see
    :func:`axisbridge.model.presets.axis_neuron_skeleton` for the template).
    """
    sk = skeleton
    root = sk.parents.index(-1)
    root_name = sk.joints[root]
    if root_name not in calc.bones:
        raise SkeletonMismatchError(f"calc data has no bone {root_name!r} (the skeleton's root); bones: {', '.join(calc.bones[:6])}...")
    unknown = [b for b in calc.bones if b not in sk.joints]
    if unknown:
        raise SkeletonMismatchError(f"calc bones not in skeleton {sk.name or 'template'!r}: {', '.join(unknown[:5])}")
    g = quat_canonical(global_rotations_from_calc(calc, sk))
    origin = calc.origin if calc.origin is not None else sk.offsets[root]
    root_pos = ned_to_bvh(calc.X[:, calc.bones.index(root_name)]) + origin
    return motion_from_pose(sk, g, root_pos)
