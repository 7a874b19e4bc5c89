"""The benchmark's non-walking captures: CMU Graphics Lab takes retargeted onto the Axis skeleton.

The files (their source, licence and cuts: benchmarks/MOTION_DATA.md) are
read from the shared data folder like the walking captures. They are on
the Character Creator rig (``CC_Base_*``) of an iClone conversion, whose
zero rotations are no pose at all: each take is re-expressed with its first
frame (the subject standing, arms down) as the rest pose, turned about Y so
that the subject faces +Z (:func:`rest_at_frame`), then retargeted with
:data:`CC_MAPPING` (hip path scaled, so the capture's own foot skating stays).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from axisbridge.formats.bvh import read_bvh
from axisbridge.kinematics.fk import forward_kinematics, motion_from_pose
from axisbridge.kinematics.rotations import quat_conj, quat_mul, quat_rotate, yaw_quat
from axisbridge.model.skeleton import Skeleton
from axisbridge.retarget import retarget_to_axis
from axisbridge.take import Take

CC_MAPPING: dict[str, str] = {
    "Hips": "CC_Base_Pelvis",
    "Spine3": "CC_Base_Spine02",
    "Head": "CC_Base_Head",
    **{
        f"{side}{axis}": f"CC_Base_{s}_{cc}"
        for side, s in (("Left", "L"), ("Right", "R"))
        for axis, cc in (
            ("Shoulder", "Clavicle"),
            ("Arm", "Upperarm"),
            ("ForeArm", "Forearm"),
            ("Hand", "Hand"),
            ("UpLeg", "Thigh"),
            ("Leg", "Calf"),
            ("Foot", "Foot"),
        )
    },
}
"""Axis joint -> Character Creator rig joint."""

#: file -> its label in the tables
MOTION_TAKES: dict[str, str] = {
    "cmu_02_04_jump.bvh": "cmu 02_04 jump, balance (60 Hz)",
    "cmu_02_05_punch.bvh": "cmu 02_05 punch/strike (60 Hz)",
    "cmu_02_06_bend.bvh": "cmu 02_06 bend over, scoop up, rise (60 Hz)",
    "cmu_05_02_dance.bvh": "cmu 05_02 dance, expressive arms, pirouette (60 Hz)",
}


def rest_at_frame(take: Take, left: str, right: str, frame: int = 0) -> Take:
    """``take`` on a skeleton whose zero rotations are its pose at ``frame``, turned about Y to face +Z.

    The facing comes from the hip joints: the horizontal vector from ``right`` to ``left`` is turned onto +X
    (the subject's left when facing +Z). Joint positions, world rotations relative to that frame and End
    Sites are kept (turned with the world); every joint keeps its channel layout.
    """
    sk = take.skeleton
    pos, quat = forward_kinematics(sk, take.motion)
    side = pos[frame, sk.index(left)] - pos[frame, sk.index(right)]
    w = yaw_quat(np.arctan2(side[2], side[0]))  # yaw taking the left-pointing side vector onto +X
    w_pos = quat_rotate(w, pos)
    rest = w_pos[frame]
    offsets = np.array([rest[j] - rest[p] if p >= 0 else rest[j] for j, p in enumerate(sk.parents)])
    ends = {j: quat_rotate(quat_mul(w, quat[frame, sk.index(j)]), e) for j, e in sk.end_sites.items()}
    rebased = Skeleton(sk.joints, sk.parents, offsets, sk.channels, ends, sk.name)
    # world rotation of each joint relative to its pose at ``frame``, in the turned world
    g = quat_mul(quat_mul(w, quat_mul(quat, quat_conj(quat[frame]))), quat_conj(w))
    return Take(rebased, motion_from_pose(rebased, g, w_pos[:, 0]), take.frame_time, take.name)


def motion_take(path: Path) -> Take:
    """The Character Creator rig capture at ``path`` retargeted onto the Axis skeleton."""
    source = read_bvh(path)
    return retarget_to_axis(rest_at_frame(source, "CC_Base_L_Thigh", "CC_Base_R_Thigh"), mapping=CC_MAPPING)


def motion_takes(folder: Path) -> dict[str, Take]:
    """Label -> retargeted take of every file of :data:`MOTION_TAKES` in ``folder``.

    Raises:
        FileNotFoundError: a file is missing (its name and the folder in the message).
    """
    missing = [f for f in MOTION_TAKES if not (folder / f).is_file()]
    if missing:
        raise FileNotFoundError(f"{folder}: no {', '.join(missing)} (benchmarks/MOTION_DATA.md says where they come from)")
    return {label: motion_take(folder / f) for f, label in MOTION_TAKES.items()}
