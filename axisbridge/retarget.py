"""Retarget a take from another rig onto the Axis Neuron skeleton (scripts/make_demo_take.py builds the bundled demo with it).

Method (global rotations, vectorised over frames):

* every mapped Axis joint takes its source joint's global rotation times a
  fixed rest alignment: for limb segments, the shortest rotation taking the
  Axis rest bone direction (joint -> its child) onto the source's rest bone
  direction; identity for the others (the source rest pose is assumed to be
  a T-pose facing +Z with Y up, as BVH rigs usually are);
* Spine, Spine1, Spine2 (and Spine3 if unmapped) are slerped between Hips
  and the source joint mapped to Spine3 (the chest) at 1/4, 2/4, 3/4; Neck
  halfway between Spine3 and Head; fingers keep the identity local rotation;
* the hip path is scaled by the ratio of hip heights above the feet and
  starts above the origin; the lowest foot point of the take is put on the
  floor (y = 0);
* ``keep_contacts``: instead, the hip follows the feet. Segments of other
  lengths on the same rotations make the scaled path's planted feet slide.
  Per frame step the source's contact point (heel or toe of a foot,
  :func:`~axisbridge.kinematics.calc_convert.contact_points`) that moved
  least is pinned: the hip moves so that the same Axis point keeps its
  place in 3D, as a foot on the ground does (walking and standing: no
  flight phase). The heights of the points a retarget plants differ a
  little from step to step, so the take is then turned and moved as a
  rigid whole onto the floor (:func:`level_ground`).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

import numpy as np

from axisbridge.errors import SkeletonMismatchError
from axisbridge.kinematics.calc_convert import contact_point_positions
from axisbridge.kinematics.fk import end_site_positions, forward_kinematics, motion_from_pose, positions_from_globals
from axisbridge.kinematics.rotations import quat_angle, quat_between, quat_mul, quat_rotate, slerp
from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.model.skeleton import Skeleton
from axisbridge.take import Take

log = logging.getLogger(__name__)

__all__ = ["retarget_to_axis", "hip_on_planted_points", "level_ground", "ground_gradient", "guess_mapping", "ALIASES", "LIMB_CHILD"]

_LIMBS = ("Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot")
#: Axis joint -> names it goes by in other rigs (compared without a ``prefix:`` and case-insensitively)
ALIASES: dict[str, tuple[str, ...]] = {
    "Hips": ("Hips", "Hip", "Pelvis"),
    "Spine3": ("Spine3", "Spine2", "Chest2", "Chest", "Spine1", "Spine"),
    "Head": ("Head",),
    **{f"{s}Shoulder": (f"{s}Shoulder", f"{s}Collar", f"{s}Clavicle") for s in ("Left", "Right")},
    **{f"{s}Arm": (f"{s}Arm", f"{s}UpperArm", f"{s}Shoulder") for s in ("Left", "Right")},
    **{f"{s}ForeArm": (f"{s}ForeArm", f"{s}Elbow", f"{s}LowerArm") for s in ("Left", "Right")},
    **{f"{s}Hand": (f"{s}Hand", f"{s}Wrist") for s in ("Left", "Right")},
    **{f"{s}UpLeg": (f"{s}UpLeg", f"{s}Hip", f"{s}Thigh", f"{s}UpperLeg") for s in ("Left", "Right")},
    **{f"{s}Leg": (f"{s}Leg", f"{s}Knee", f"{s}Shin", f"{s}LowerLeg") for s in ("Left", "Right")},
    **{f"{s}Foot": (f"{s}Foot", f"{s}Ankle") for s in ("Left", "Right")},
}
#: limb joint -> the child that gives its rest bone direction
LIMB_CHILD: dict[str, str] = {
    f"{s}{a}": f"{s}{b}"
    for s in ("Left", "Right")
    for a, b in (("Shoulder", "Arm"), ("Arm", "ForeArm"), ("ForeArm", "Hand"), ("UpLeg", "Leg"), ("Leg", "Foot"))
}


def _base(name: str) -> str:
    return name.rsplit(":", 1)[-1].lower()


def guess_mapping(source: Skeleton) -> dict[str, str]:
    """Axis joint -> source joint, by :data:`ALIASES`; each source joint used once, limbs before the spine."""
    by_base = {_base(j): j for j in source.joints}
    used: set[str] = set()
    out: dict[str, str] = {}
    order = [j for j in ALIASES if j not in ("Spine3",)] + ["Spine3"]
    # the shoulder aliases overlap ("LeftShoulder" is a collar in Axis, an upper arm elsewhere): collars first
    order.sort(key=lambda j: 0 if j.endswith("Shoulder") else 1)
    for axis in order:
        for alias in ALIASES[axis]:
            src = by_base.get(alias.lower())
            if src is not None and src not in used:
                if (
                    axis.endswith("Shoulder")
                    and alias.endswith("Shoulder")
                    and any(_base(c).endswith("collar") or _base(c).endswith("clavicle") for c in source.joints)
                ):
                    continue  # in a rig with collars, "...Shoulder" is the upper arm
                out[axis] = src
                used.add(src)
                break
    return out


def _rest_positions(sk: Skeleton) -> np.ndarray:
    rest = np.zeros((1, sk.n_channels))
    for j in range(sk.n_joints):
        cols = sk.position_columns[j]
        rest[0, cols[cols >= 0]] = sk.offsets[j][cols >= 0]
    rest_pos: np.ndarray = forward_kinematics(sk, rest)[0][0]
    return rest_pos


def retarget_to_axis(
    source: Take,
    mapping: Mapping[str, str] | None = None,
    target: Skeleton | None = None,
    name: str = "",
    keep_contacts: bool = False,
) -> Take:
    """``source`` on the Axis Neuron skeleton (``target``, default the template); see the module docstring.

    ``mapping`` (Axis joint -> source joint) defaults to :func:`guess_mapping`; it must name
    Hips, both legs and feet, both arms and hands, and Head. ``keep_contacts``: the hip's path from the
    source's planted heel or toe (:func:`hip_on_planted_points`), so the retargeted feet do not slide where the
    source's did not, and the take levelled as a rigid whole (:func:`level_ground`: the lowest heel or toe
    points' mean height at y = 0, so some frames' feet are a little below the floor, some above); else the hip
    path scaled by the ratio of leg lengths and the take's lowest foot point put on the floor.

    Raises:
        SkeletonMismatchError: the mapping lacks one of the joints named above.
    """
    src = source.skeleton
    axis = target if target is not None else axis_neuron_skeleton(name=name or source.name)
    m = dict(mapping) if mapping is not None else guess_mapping(src)
    needed = ["Hips", "Head"] + [f"{s}{p}" for s in ("Left", "Right") for p in ("Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot")]
    missing = [j for j in needed if j not in m]
    if missing:
        raise SkeletonMismatchError(f"cannot retarget {source.name or 'take'!r}: no source joint for {', '.join(missing)} (pass mapping=)")
    s_pos, s_quat = forward_kinematics(src, source.motion)
    rs = _rest_positions(src)
    rt = _rest_positions(axis)
    n = source.n_frames
    g = np.zeros((n, axis.n_joints, 4))
    g[..., 0] = 1.0
    si = src.index
    for a_name, s_name in m.items():
        align = np.array([1.0, 0.0, 0.0, 0.0])
        child = LIMB_CHILD.get(a_name)
        if child is not None and child in m:
            d_t = rt[axis.index(child)] - rt[axis.index(a_name)]
            d_s = rs[si(m[child])] - rs[si(s_name)]
            if np.linalg.norm(d_s) > 1e-9:
                align = quat_between(d_t, d_s)
        g[:, axis.index(a_name)] = quat_mul(s_quat[:, si(s_name)], align)
    hips = g[:, axis.index("Hips")]
    chest = g[:, axis.index("Spine3")] if "Spine3" in m else s_quat[:, si(m["Hips"])]
    for joint, frac in (("Spine", 0.25), ("Spine1", 0.5), ("Spine2", 0.75), ("Spine3", 1.0)):
        g[:, axis.index(joint)] = slerp(hips, chest, frac)
    g[:, axis.index("Neck")] = slerp(g[:, axis.index("Spine3")], g[:, axis.index("Head")], 0.5)
    if "LeftShoulder" not in m:
        g[:, axis.index("LeftShoulder")] = g[:, axis.index("Spine3")]
    if "RightShoulder" not in m:
        g[:, axis.index("RightShoulder")] = g[:, axis.index("Spine3")]
    for j, parent in enumerate(axis.parents):  # fingers: identity local rotation
        if parent >= 0 and axis.joints[j] not in m and np.all(g[:, j] == (1.0, 0.0, 0.0, 0.0)):
            g[:, j] = g[:, parent]
    feet = [si(m["LeftFoot"]), si(m["RightFoot"])]
    if keep_contacts:
        hip = hip_on_planted_points(src, s_pos, s_quat, (feet[0], feet[1]), axis, g)
        g, hip = level_ground(axis, g, hip)
        return Take(axis, motion_from_pose(axis, g, hip), source.frame_time, name or source.name)
    leg_src = rs[si(m["Hips"]), 1] - rs[feet, 1].min()
    leg_axis = rt[0, 1] - rt[[axis.index("LeftFoot"), axis.index("RightFoot")], 1].min()
    hip = s_pos[:, si(m["Hips"])] * (leg_axis / leg_src)
    hip[:, [0, 2]] -= hip[0, [0, 2]]
    motion = motion_from_pose(axis, g, hip)
    take = Take(axis, motion, source.frame_time, name or source.name)
    pos, quat = take.world()
    ends = end_site_positions(axis, pos, quat, joints=["LeftFoot", "RightFoot"])
    floor = min(pos[:, [axis.index("LeftFoot"), axis.index("RightFoot")], 1].min(), *(e[:, 1].min() for e in ends.values()))
    motion[:, axis.position_columns[0][1]] -= floor
    return Take(axis, motion, source.frame_time, name or source.name)


GROUND_SPREAD_CM = 50.0
"""A direction along which the lowest heel or toe points spread less than this (standard deviation, cm) gives the
ground no slope (a take in place: its ground is not observed, so it is not turned)."""
MAX_LEVELLING_DEG = 5.0
"""A ground steeper than this is the take's own (a ramp), not a retarget's unevenness: it is not turned."""
_LEVEL_DONE_RAD = 1e-9
_UP = np.array([0.0, 1.0, 0.0])


def ground_gradient(points: np.ndarray) -> np.ndarray:
    """(2,) the ground's slope (dy/dx, dy/dz) through ``points`` (frames, 3) cm, BVH axes (Y up).

    Least squares of the height on the horizontal position, along each principal horizontal direction in which the
    points spread at least :data:`GROUND_SPREAD_CM` (none: a flat ground; one: a straight walk, whose ground is
    observed along it only).

    Raises:
        ValueError: a point is not finite (its frame is named).
    """
    bad = np.flatnonzero(~np.isfinite(points).all(axis=-1))
    if bad.size:
        raise ValueError(f"ground_gradient: the points of {bad.size} frame(s) are not finite, the first at frame {bad[0]}")
    xz = points[:, [0, 2]] - points[:, [0, 2]].mean(axis=0)
    spread, directions = np.linalg.eigh(xz.T @ xz / max(1, xz.shape[0]))
    observed = directions[:, np.sqrt(np.maximum(spread, 0.0)) >= GROUND_SPREAD_CM]  # (2, k)
    if observed.shape[1] == 0:
        return np.zeros(2)
    slopes, *_ = np.linalg.lstsq(xz @ observed, points[:, 1] - points[:, 1].mean(), rcond=None)
    return np.asarray(observed @ slopes)


def level_ground(axis: Skeleton, g: np.ndarray, hip: np.ndarray, iterations: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """The take turned and moved as a rigid whole so that the ground it walks on is the floor.

    ``g``: (frames, joints, 4) global rotations (w, x, y, z), ``hip``: (frames, 3) hip position (cm), BVH axes (Y up),
    on ``axis``. The ground is the slope through each frame's lowest heel or toe (:func:`ground_gradient`); the take
    is turned about the world origin by the rotation that takes that slope's normal onto +Y, and again from the
    turned take's lowest points (a turn can change which is lowest), at most ``iterations`` times or until a turn is
    below 1e-9 rad; a ground steeper than :data:`MAX_LEVELLING_DEG` is not turned. Then the take is moved so that the
    lowest points' mean height is y = 0 and the hip starts above the origin. A rigid motion of the whole take: what
    stood still in 3D still does. Returns the new ``g`` and ``hip``.
    """
    feet = (axis.index("LeftFoot"), axis.index("RightFoot"))
    relative = contact_point_positions(axis, positions_from_globals(axis, g), g, feet)  # (frames, 4, 3) from the hip
    frames = np.arange(g.shape[0])

    def lowest_points(turn: np.ndarray) -> np.ndarray:
        points = quat_rotate(turn, relative + hip[:, None])  # world, cm
        lowest: np.ndarray = points[frames, points[..., 1].argmin(axis=1)]  # (frames, 3)
        return lowest

    tilt = np.array([1.0, 0.0, 0.0, 0.0])
    for _ in range(iterations):
        slope_x, slope_z = ground_gradient(lowest_points(tilt))
        step = quat_between(np.array([-slope_x, 1.0, -slope_z]), _UP)  # the ground's normal onto +Y
        tilt = quat_mul(step, tilt)
        if 2.0 * np.linalg.norm(step[1:]) < _LEVEL_DONE_RAD:
            break
    turn_deg = float(np.degrees(quat_angle(tilt, np.array([1.0, 0.0, 0.0, 0.0]))))
    if turn_deg > MAX_LEVELLING_DEG:
        log.warning(
            "level_ground: the take's ground slopes %.1f deg, more than %.0f: taken for a ramp, not turned", turn_deg, MAX_LEVELLING_DEG
        )
        tilt = np.array([1.0, 0.0, 0.0, 0.0])
    floor = lowest_points(tilt)[:, 1].mean()
    g = quat_mul(tilt, g)
    hip = quat_rotate(tilt, hip)
    hip[:, 1] -= floor
    hip[:, [0, 2]] -= hip[0, [0, 2]]
    return g, hip


def hip_on_planted_points(
    src: Skeleton, s_pos: np.ndarray, s_quat: np.ndarray, src_feet: tuple[int, int], axis: Skeleton, g: np.ndarray
) -> np.ndarray:
    """(frames, 3) hip position (cm, BVH axes) for the Axis pose ``g`` (frames, joints, 4 global rotations) that keeps
    the source's contacts: from 0, each frame step, the Axis contact point matching the source's least moving one (of
    its two feet's heels and toes, horizontally, from the source's FK ``s_pos``, ``s_quat``) keeps its place in 3D,
    as a foot on the ground does; the lowest point of the whole take stands on the floor (y = 0). The ground under
    the walk is then as even as the retargeted heights make it (:func:`level_ground` levels it)."""
    src_points = contact_point_positions(src, s_pos, s_quat, src_feet)[..., [0, 2]]  # (frames, 4, 2) cm
    pinned = np.linalg.norm(np.diff(src_points, axis=0), axis=-1).argmin(axis=1)
    feet = (axis.index("LeftFoot"), axis.index("RightFoot"))
    points = contact_point_positions(axis, positions_from_globals(axis, g), g, feet)  # relative to the hip
    steps = np.diff(points, axis=0)[np.arange(pinned.size), pinned]  # the pinned point's move relative to the hip
    hip = np.zeros((g.shape[0], 3))
    hip[1:] = -np.cumsum(steps, axis=0)
    hip[:, 1] -= (points[..., 1] + hip[:, 1:2]).min()
    return hip
