"""Scoring a solved pose sequence against the truth (what the benchmark reports and the tests bound).

Both sides are global: rotations as (s, x, y, z) quaternions in global BVH
axes, positions in cm. Orientation error = the angle between solved and true
global rotations of the 21 calc bones (SPEC section 4), in degrees; end
effector error = distance of Head, hands and feet (their End Sites) from
the hip, solved vs true, in cm (so a hip translation error does not count
twice).
"""

from __future__ import annotations

import numpy as np

from axisbridge.kinematics.fk import forward_kinematics
from axisbridge.kinematics.rotations import quat_angle, quat_rotate
from axisbridge.presets import CALC_BONES_21
from axisbridge.skeleton import Skeleton

__all__ = ["END_EFFECTORS", "pose_errors", "hip_drift"]

END_EFFECTORS = ("Head", "LeftHand", "RightHand", "LeftFoot", "RightFoot")


def pose_errors(skeleton: Skeleton, truth_motion: np.ndarray, frames: np.ndarray, globals_: np.ndarray,
                positions: np.ndarray, truth_fk: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Orientation errors (len(frames), 21) in degrees and end-effector errors (len(frames), 5) in cm.

    Args:
        skeleton: the avatar both motions are on.
        truth_motion: (truth frames, channels) BVH motion of the truth.
        frames: which truth frames the solved rows are (solved row i = truth frame ``frames[i]``).
        globals_: (len(frames), joints, 4) solved global rotations.
        positions: (len(frames), joints, 3) solved global joint positions, cm.
        truth_fk: ``forward_kinematics(skeleton, truth_motion)`` when the caller has it already.
    """
    true_pos, true_rot = truth_fk if truth_fk is not None else forward_kinematics(skeleton, truth_motion)
    true_pos, true_rot = true_pos[frames], true_rot[frames]
    bones = [skeleton.index(b) for b in CALC_BONES_21]
    orient = np.degrees(quat_angle(globals_[:, bones], true_rot[:, bones]))
    ends = [skeleton.index(name) for name in END_EFFECTORS]
    tips = np.stack([skeleton.end_sites.get(name, np.zeros(3)) for name in END_EFFECTORS])
    est = positions[:, ends] + quat_rotate(globals_[:, ends], tips) - positions[:, :1]
    true = true_pos[:, ends] + quat_rotate(true_rot[:, ends], tips) - true_pos[:, :1]
    return orient, np.linalg.norm(est - true, axis=-1)


def hip_drift(solved_hip: np.ndarray, true_hip: np.ndarray, seconds: float) -> float:
    """Hip drift in cm per minute: how far the horizontal (X, Z) hip error moved from the first frame to the last.

    ``solved_hip``, ``true_hip``: (frames, 3) cm; ``seconds``: the time those frames span (first frame to one
    frame time past the last).
    """
    err = solved_hip[:, [0, 2]] - true_hip[:, [0, 2]]
    return float(np.linalg.norm(err[-1] - err[0]) / (seconds / 60))
