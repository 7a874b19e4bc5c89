"""The body's axes read from how the segments turned into the calibration poses (functional calibration).

A segment's rotation between two still poses, expressed in the world, does not depend on how its module is
strapped on, so its axis shows the body's lateral or forward axis, and with it the direction the subject faced.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from axisbridge.kinematics.rotations import quat_rotate, quat_to_rotvec

__all__ = ["facing_from_pose_rotations", "pose_axis_offsets", "median_and_spread"]


def facing_from_pose_rotations(
    q_tpose: np.ndarray,
    pose_rotations: Sequence[np.ndarray],
    prior_rad: float,
    min_angle_deg: float = 10.0,
    max_tilt_deg: float = 30.0,
    window_deg: float = 10.0,
    min_axes: int = 3,
) -> tuple[float, int, float] | None:
    """The direction the subject faced in the T-pose, from how the segments turned into the further poses.

    Functional calibration: the calibration poses turn segments about the body's own axes (the
    vendor's S pose, a squat, turns the pelvis, legs, feet, trunk and head about the lateral
    axis; an A pose or a side lean turns arms, pelvis and feet about the forward axis). A
    segment's rotation between two still poses, expressed in the world, does not depend on how
    its module is strapped on (``q_module = q_segment * q_mount``: the mounting cancels), so its
    axis shows the body's axes, and with them the facing, without the mountings' yaw.

    Args:
        q_tpose: (modules, 4) module orientations in the T-pose, global BVH axes (one common
            earth frame: 9D).
        pose_rotations: per pose, (modules, 4) the rotation from the module axes in the
            T-pose to those in the pose (gyroscope, module axes).
        prior_rad: the facing estimated otherwise (radians about BVH Y from +Z): each axis is
            read as lateral or forward, whichever is within ``window_deg`` of it.
        min_angle_deg: smaller rotations are skipped (their axis is noise).
        max_tilt_deg: axes further than this from the horizontal are skipped (a turn about the
            vertical says nothing of the facing).
        min_axes: fewer usable axes than this: None.

    Returns:
        ``(facing_rad, axes_used, standard_error_rad)``: the median over the usable axes and its
        standard error (from their median absolute deviation), or None.
    """
    d, _ = pose_axis_offsets(q_tpose, pose_rotations, prior_rad, min_angle_deg, max_tilt_deg, window_deg)
    if len(d) < min_axes:
        return None
    centre, spread = median_and_spread(d)
    return float(prior_rad + centre), len(d), spread / np.sqrt(len(d))


def pose_axis_offsets(
    q_tpose: np.ndarray,
    pose_rotations: Sequence[np.ndarray],
    prior_rad: float,
    min_angle_deg: float = 10.0,
    max_tilt_deg: float = 30.0,
    window_deg: float = 10.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The usable rotation axes of :func:`facing_from_pose_rotations` (same arguments), one value per axis.

    Returns:
        ``(offset_rad, lateral)``: how far (rad) the facing each axis shows lies from ``prior_rad``, and
        whether the axis was read as the body's lateral one (else its forward one).
    """
    q_t = np.asarray(q_tpose, dtype=np.float64)
    offsets: list[float] = []
    lateral: list[bool] = []
    half_window = np.radians(window_deg)
    for rotation in pose_rotations:
        rotvec = quat_to_rotvec(np.asarray(rotation, dtype=np.float64))
        angle = np.linalg.norm(rotvec, axis=-1)
        axis = quat_rotate(q_t, rotvec / np.maximum(angle, 1e-12)[:, None])  # world axes
        horizontal = np.hypot(axis[:, 0], axis[:, 2])
        usable = (angle > np.radians(min_angle_deg)) & (horizontal > np.cos(np.radians(max_tilt_deg)))
        for ax, az in axis[usable][:, [0, 2]]:
            # +Z turned by f about Y is (sin f, 0, cos f) (forward), +X is (cos f, 0, -sin f) (lateral)
            for is_lateral, facing in ((True, np.arctan2(-az, ax)), (False, np.arctan2(ax, az))):
                d = (facing - prior_rad + 0.5 * np.pi) % np.pi - 0.5 * np.pi  # an axis has no sign: modulo 180 deg
                if abs(d) < half_window:
                    offsets.append(float(d))
                    lateral.append(is_lateral)
    return np.asarray(offsets, dtype=np.float64), np.asarray(lateral, dtype=bool)


def median_and_spread(d: np.ndarray) -> tuple[float, float]:
    """The median of ``d`` and the robust standard deviation of one value about it (1.4826 x the median absolute deviation)."""
    centre = float(np.median(d))
    return centre, 1.4826 * float(np.median(np.abs(d - centre)))
