"""Scoring a solved pose sequence against the truth (what the benchmark reports, the tests bound and `axisbridge compare` prints).

Both sides are global: rotations as (s, x, y, z) quaternions in global BVH
axes, positions in cm. Orientation error = the angle between solved and true
global rotations of the 21 calc bones (SPEC section 4), in degrees; end
effector error = distance of Head, hands and feet (their End Sites) from
the hip, solved vs true, in cm (so a hip translation error does not count
twice).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from axisbridge.errors import ComparisonError, SkeletonMismatchError
from axisbridge.kinematics.fk import forward_kinematics
from axisbridge.kinematics.rotations import quat_angle, quat_rotate
from axisbridge.model.presets import CALC_BONES_21
from axisbridge.model.skeleton import Skeleton
from axisbridge.take import Take

__all__ = ["END_EFFECTORS", "TARGETS", "pose_errors", "hip_drift", "score_take"]

END_EFFECTORS = ("Head", "LeftHand", "RightHand", "LeftFoot", "RightFoot")

TARGETS = {"orientation_mean_deg": 3.0, "orientation_p95_deg": 8.0, "end_effector_mean_cm": 3.0, "hip_drift_cm_per_min": 10.0}
"""The sensor solver's accuracy targets (issue 4): at most these."""


def pose_errors(
    skeleton: Skeleton,
    truth_motion: np.ndarray,
    frames: np.ndarray,
    globals_: np.ndarray,
    positions: np.ndarray,
    truth_fk: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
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


def score_take(solved: Take, frame_numbers: np.ndarray, truth: Take, start: int = 0) -> dict[str, Any]:
    """Errors of ``solved`` (row i = truth frame ``frame_numbers[i]``) against ``truth`` from truth frame ``start`` on.

    Raises:
        SkeletonMismatchError: the two takes are not on the same skeleton layout, or it lacks a calc segment.
        ComparisonError: no solved frame falls within the truth's frames from ``start``.
    """
    sk = truth.skeleton
    if not solved.skeleton.same_layout(sk):
        raise SkeletonMismatchError(
            f"SOLVED's skeleton ({solved.skeleton.n_joints} joints, {solved.skeleton.n_channels} channels) is not TRUTH's "
            f"({sk.n_joints} joints, {sk.n_channels} channels): compare takes of the same avatar"
        )
    missing = [b for b in (*CALC_BONES_21, *END_EFFECTORS) if b not in sk.joints]
    if missing:
        raise SkeletonMismatchError(f"the skeleton has no {', '.join(missing)}: the measure needs the Axis body segments")
    numbers = np.asarray(frame_numbers, dtype=np.int64)
    unique, first_row = np.unique(numbers, return_index=True)  # sorted; a repeated frame number: its first row
    inside = (unique >= start) & (unique < truth.n_frames)
    if not inside.any():
        span = f"{numbers.min()}-{numbers.max()}" if numbers.size else "none"
        raise ComparisonError(f"no SOLVED frame is among TRUTH's frames {start}-{truth.n_frames - 1} (SOLVED has frames {span})")
    frames = unique[inside]
    pos, g = forward_kinematics(sk, solved.motion[first_row[inside]])
    truth_fk = forward_kinematics(sk, truth.motion)
    orient, ee = pose_errors(sk, truth.motion, frames, g, pos, truth_fk=truth_fk)
    span_s = float(frames[-1] - frames[0] + 1) * truth.frame_time
    per_segment = orient.mean(axis=0)
    worst = np.argsort(per_segment)[::-1][:3]
    result: dict[str, Any] = {
        "frames": int(frames.size),
        "first_frame": int(frames[0]),
        "last_frame": int(frames[-1]),
        "missing_frames": int(frames[-1] - frames[0] + 1 - frames.size),
        "seconds": span_s,
        "orientation_mean_deg": float(orient.mean()),
        "orientation_p95_deg": float(np.percentile(orient, 95)),
        "orientation_max_deg": float(orient.max()),
        "orientation_by_segment_deg": {b: float(v) for b, v in zip(CALC_BONES_21, per_segment, strict=True)},
        "worst_segments": [CALC_BONES_21[i] for i in worst],
        "end_effector_mean_cm": float(ee.mean()),
        "end_effector_p95_cm": float(np.percentile(ee, 95)),
        "hip_drift_cm_per_min": hip_drift(pos[:, 0], truth_fk[0][frames, 0], span_s),
    }
    result["targets_met"] = {k: bool(result[k] <= v) for k, v in TARGETS.items()}
    return result
