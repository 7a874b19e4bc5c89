"""T-pose calibration: per module, the heading of its fused frame and its mounting on the segment.

The subject stands still in the avatar's T-pose (every local rotation the
identity, so every segment's global orientation is ``Y(facing)``, a rotation
by ``facing_deg`` about the vertical) for ``calibrate_seconds``. Stillness is
detected automatically (:class:`~axisbridge.solver.stillness.StillnessDetector`):
at start-up, and again after :meth:`Calibration.recalibrate`.

Per module ``m`` the fused orientation (global BVH axes, heading arbitrary in
6D, see :mod:`axisbridge.solver.fusion`) is modelled as::

    q_fused = H_m * q_segment * q_mount         (H_m: a heading about BVH Y)

At the calibration instant ``q_segment = Y(facing)``. The fused orientation
fixes three degrees of freedom, the model has four (``H_m``: 1,
``q_mount``: 3), so without a magnetometer the module's rotation about the
segment's T-pose vertical axis cannot be told apart from its heading. The
T-pose alone resolves it by taking the mounting to have **no twist about the
segment's Y axis** (the module's tilt on the segment, 2 DOF, comes from
gravity exactly; its yaw about the vertical is attributed to ``H_m``). With
the swing-twist split ``q_fused = T_Y * S`` (``T_Y`` about Y, ``S`` with an
axis perpendicular to Y)::

    q_mount = S,   H_m = T_Y * Y(facing)^-1,
    q_segment = H_m^-1 * q_fused * q_mount^-1 = left * q_fused * right

A yaw ``d`` of the module on its segment then shows up as the segment's
movement turned by ``d`` about its T-pose vertical axis
(``q_est = Y(d) q_true Y(-d)``): nothing at the T-pose, about ``d`` for an
arm hanging down. The further calibration poses observe it (functional
calibration, :mod:`axisbridge.solver.pose_axes`): a segment turned about the
body's lateral or forward axis shows, in its module's gyroscope, an axis that
the no-yaw mounting places ``d`` off the body's axis.

With a magnetometer (9D) every module's heading ``H_m`` is the one magnetic
frame, so the T-pose observes the whole mounting, yaw included, but only as
well as the field at the calibration spot is uniform. Near the floor it is
not (reinforcement steel, pipes), and the field the leg modules
(``floor_modules``) later walk through averages that error out. So in 9D a
leg module whose yaw on the segment the poses show is calibrated like a 6D
one (mounting ``Y(psi) * S``), and the difference between its magnetic
heading and the one the body's geometry gives it is handed back to the
fusion as :attr:`Calibration.heading_turn`, to be removed from its fused
heading (:meth:`axisbridge.solver.fusion.ModuleFusion.turn_heading`) rather
than kept in the calibration; the common facing is then read from the
modules off the floor.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from axisbridge.kinematics.rotations import quat_conj, quat_mul, quat_normalize, twist_about_y, twist_angle, wrap_angle, yaw_quat
from axisbridge.solver.pose_axes import facing_from_pose_rotations, median_and_spread, pose_axis_offsets
from axisbridge.solver.stillness import StillnessDetector

__all__ = ["Calibration", "SegmentYaws"]

MOUNT_YAW_SD_DEG = 5.0
"""The least standard deviation (deg) assumed for the modules' yaw on their segments when the mean of their twists is
weighed against the pose axes: their twists may agree because the straps sit turned alike, not because they are right."""

FLOOR_MAG_YAW_SD_DEG = 3.0
"""The standard deviation (deg) assumed for a floor module's yaw on its segment read off its magnetometer in the T-pose
(the field at the calibration spot near the floor); weighed against the yaw from the poses (:meth:`Calibration._floor_weights`)."""

AXIS_SD_MIN_DEG = 0.5
"""The least standard deviation (deg) assumed for one pose rotation axis: the gyroscope's and the poses' own noise."""

AXIS_SD_TRUST_DEG = 1.5
"""The most (deg) one pose rotation axis of the legs may stray (pooled over their modules' own pairs of axes) for the
poses' yaw to be weighed against the magnetometer's at all; poses taken more loosely keep the magnetometer's yaw."""

MOUNT_YAW_WINDOW_DEG = 25.0
"""How far (deg) a module's rotation axis, read with the no-yaw mounting, may point from the body's lateral or forward
axis to be read as that axis: more than a strap's misalignment (up to about 15 deg), well under the 45 deg where the
two axes could be confused."""


class SegmentYaws(NamedTuple):
    """Per module, its yaw on the segment from its own rotation axes into the poses (:meth:`Calibration._yaw_on_segments`)."""

    yaw: np.ndarray
    """(modules,) rad; 0 where not found"""
    found: np.ndarray
    """(modules,) bool: at least one usable axis"""
    both_axes: np.ndarray
    """(modules,) bool: it turned about the body's lateral axis (the squat) and about its forward one (the side lean)"""
    spread: np.ndarray
    """(modules,) rad: the robust standard deviation of one of its axes (0 from a single axis)"""


class Calibration:
    """Per-module correction ``q_segment = left * q_fused * right`` from a still T-pose.

    Args:
        n_modules: modules, in the solver's order.
        frame_time: sample period (s).
        calibrate_seconds: how long the subject must stand still in the T-pose.
        facing_deg: the direction the subject faces in the T-pose, degrees
            about the vertical from the avatar's rest facing (BVH +Z, east).
        floor_modules: per module, whether it sits near the floor (thigh, shank, foot), where
            the magnetic field at the calibration spot is not trusted (module docstring).
        rides_on: per module, the index of the module whose segment it rides on in the side lean, or -1
            (the shoulders on the back: :meth:`_yaw_on_segments`).
    """

    def __init__(
        self,
        n_modules: int,
        frame_time: float,
        calibrate_seconds: float = 2.0,
        facing_deg: float = 0.0,
        floor_modules: Sequence[bool] | np.ndarray | None = None,
        rides_on: Sequence[int] | np.ndarray | None = None,
    ) -> None:
        if not calibrate_seconds > 0:
            raise ValueError(f"calibrate_seconds must be positive, got {calibrate_seconds!r}")
        self.n_modules = n_modules
        self.frame_time = frame_time
        self.calibrate_seconds = float(calibrate_seconds)
        self.facing_deg = float(facing_deg)
        self.needed = max(1, int(round(self.calibrate_seconds / frame_time)))
        self.detector = StillnessDetector()
        self.left = np.tile([1.0, 0.0, 0.0, 0.0], (n_modules, 1))
        self.right = self.left.copy()
        self.mounting = self.left.copy()
        self.nine_d = np.zeros(n_modules, dtype=bool)
        self.calibrated = False
        self.pending = True
        self.count = 0
        self.facing_from_poses = 0
        """How many pose rotation axes fixed the common 9D heading at the last calibration (0: the modules' mean twist)."""
        self.floor_modules = np.zeros(n_modules, dtype=bool) if floor_modules is None else np.asarray(floor_modules, dtype=bool)
        if self.floor_modules.shape != (n_modules,):
            raise ValueError(f"floor_modules: one flag per module ({n_modules}), got shape {self.floor_modules.shape}")
        self.rides_on = np.full(n_modules, -1, dtype=np.intp) if rides_on is None else np.asarray(rides_on, dtype=np.intp)
        if self.rides_on.shape != (n_modules,) or np.any(self.rides_on >= n_modules):
            raise ValueError(f"rides_on: one module index (or -1) per module ({n_modules}), got {rides_on!r}")
        self.mount_yaw_from_poses = np.zeros(n_modules, dtype=bool)
        """Per 6D module, and per 9D floor module: its yaw on the segment came from its rotation axes into the further poses."""
        self.floor_axis_sd: float | None = None
        """How far one pose rotation axis of the legs strayed at the last 9D calibration (rad, at least
        :data:`AXIS_SD_MIN_DEG`; :meth:`_floor_weights`). None when no leg module turned about both the body's lateral
        and forward axes (T-pose or T, A, S alone, or 6D)."""
        self.heading_turn = np.zeros(n_modules)
        """Per module: the turn (rad, about BVH Y) its fused heading needs at the calibration instant to agree with its
        segment's (nonzero only for 9D floor modules whose yaw came from the poses; module docstring)."""
        self._in_run = False

    @property
    def heading_from_poses(self) -> np.ndarray:
        """Per module: a 9D (floor) module whose yaw, and heading (:attr:`heading_turn`), came from the poses at the last calibration."""
        return self.mount_yaw_from_poses & self.nine_d

    def recalibrate(self) -> None:
        """Ask for a new calibration at the next still T-pose of ``calibrate_seconds`` (tracking goes on meanwhile)."""
        self.pending = True
        self._in_run = False
        self.detector.reset()

    def observe(self, gyro: np.ndarray, accel_g: np.ndarray) -> bool:
        """Feed one sample; True when a calibration should be taken (again) now.

        A pending calibration is first taken once the subject has been still for
        ``calibrate_seconds``, then retaken every sample while the stillness lasts,
        so the one in force is from the last still instant (the longest bias
        estimation, the pose just before the movement starts).
        """
        if not (self.pending or self._in_run):
            return False
        run = self.detector.update(gyro, accel_g)
        if run >= self.needed:
            self._in_run = True
            return True
        if self._in_run:
            self._in_run = False
            self.detector.reset()
        return False

    def calibrate(self, q_fused: np.ndarray, nine_d: np.ndarray | None = None, pose_rotations: Sequence[np.ndarray] | None = None) -> None:
        """Compute every module's heading and mounting from the fused orientations (modules, 4) in the T-pose.

        Args:
            q_fused: (modules, 4) fused orientations at the calibration instant, global BVH axes.
            nine_d: per module, fused with its magnetometer. Three or more such modules share one earth frame:
                one common heading serves them all, the direction the subject faced in that frame
                (:meth:`_common_facing`), and each one's full mounting, yaw included, is observed. Fewer are
                calibrated as 6D ones.
            pose_rotations: per further still pose, (modules, 4) the rotation from the module axes in the T-pose to
                those in the pose (:meth:`~axisbridge.solver.poses.PoseSequence.pose_rotations`), or None (the
                T-pose alone).

        A 6D module gets the no-yaw mounting of the module docstring, unless ``pose_rotations`` show its yaw on
        the segment (:meth:`_yaw_on_segments`): a module whose own rotation axis, read with the no-yaw mounting,
        points ``psi`` off the body's lateral or forward axis (within :data:`MOUNT_YAW_WINDOW_DEG`) sits turned
        by ``psi`` about the segment's vertical: ``q_mount = Y(psi) * S``, ``H_m = T_Y * Y(psi)^-1 * Y(facing)^-1``.
        In 9D a floor module whose ``psi`` the poses show weighs it against the yaw its magnetometer gives
        (``T_Y`` less the common heading), each by the inverse of its variance (:meth:`_floor_weights`); the
        share of the difference given to the poses is its magnetic heading's error at the calibration spot and
        goes to :attr:`heading_turn` rather than into the mounting, and the common heading is then read from the
        modules off the floor (when there are 3 or more; otherwise from every 9D module).
        """
        q = quat_normalize(q_fused)
        twist = twist_about_y(q)
        swing = quat_mul(quat_conj(twist), q)
        facing_rad = float(np.radians(self.facing_deg))
        facing = yaw_quat(facing_rad)
        m9 = np.zeros(len(q), dtype=bool) if nine_d is None else np.asarray(nine_d, dtype=bool)
        if np.count_nonzero(m9) < 3:
            m9 = np.zeros_like(m9)  # too few to share a frame: each module on its own, as in 6D
        no_yaw_world = quat_mul(facing, swing)
        own = self._yaw_on_segments(no_yaw_world, ~m9, pose_rotations, facing_rad, self.rides_on)
        self.mount_yaw_from_poses = own.found
        mount_yaw = yaw_quat(own.yaw)
        self.mounting = quat_mul(mount_yaw, swing)
        self.right = quat_conj(self.mounting)
        self.left = quat_mul(quat_mul(facing, mount_yaw), quat_conj(twist))  # H_m^-1 = Y(facing) * Y(psi) * T^-1
        self.facing_from_poses = 0
        self.heading_turn = np.zeros(len(q))
        self.floor_axis_sd = None
        if m9.any():
            floor = self._yaw_on_segments(no_yaw_world, m9 & self.floor_modules, pose_rotations, facing_rad)
            w, self.floor_axis_sd = self._floor_weights(floor)
            turned = w > 0.0
            upper = m9 & ~self.floor_modules
            # the facing from the modules off the floor once the legs' yaw comes from the poses, else from every module
            ref = upper if turned.any() and np.count_nonzero(upper) >= 3 else m9
            poses_ref = [r[ref] for r in pose_rotations] if pose_rotations else None
            common_rad = self._common_facing(q[ref], twist[ref], poses_ref)  # H * Y(facing)
            common = yaw_quat(common_rad)
            self.mounting[m9] = quat_mul(quat_conj(common), q[m9])
            self.right[m9] = quat_conj(self.mounting[m9])
            self.left[m9] = quat_mul(facing, quat_conj(common))
            if turned.any():  # the poses' share of the yaw; that of the magnetic heading's error goes back to the fusion
                off = wrap_angle(twist_angle(twist) - common_rad - floor.yaw)  # the magnetometer's yaw less the poses'
                self.heading_turn[turned] = -w[turned] * off[turned]
                self.mounting[turned] = quat_mul(yaw_quat(floor.yaw[turned] + (1.0 - w[turned]) * off[turned]), swing[turned])
                self.right[turned] = quat_conj(self.mounting[turned])
                self.mount_yaw_from_poses |= turned
        self.nine_d = m9
        self.calibrated = True
        self.pending = False
        self.count += 1

    @staticmethod
    def _yaw_on_segments(
        no_yaw_world: np.ndarray,
        modules: np.ndarray,
        pose_rotations: Sequence[np.ndarray] | None,
        facing_rad: float,
        rides_on: np.ndarray | None = None,
    ) -> SegmentYaws:
        """Each selected module's yaw on its segment from its own rotation axes into the poses.

        The yaw ``psi`` is unobserved in the T-pose (6D: attributed to the heading), but the module's own rotation
        axes, read with the no-yaw mounting (``no_yaw_world``: the modules in the T-pose as it has them, global BVH
        axes), point ``psi`` off the body's axes: ``psi`` is minus the median offset over its axes
        (:func:`~axisbridge.solver.pose_axes.pose_axis_offsets`).

        A module that ``rides_on`` another selected one (index, -1 none) takes that one's yaw plus the median
        difference of their forward axes in the same poses (the side lean), when they have one: the shoulders ride
        on the back in the lean, but reach forward with the arms in the squat, where their own axis is not the
        body's lateral one. In the difference the trunk's own error in the lean cancels.
        """
        n = len(no_yaw_world)
        out = SegmentYaws(np.zeros(n), np.zeros(n, dtype=bool), np.zeros(n, dtype=bool), np.zeros(n))
        if not pose_rotations:
            return out

        def axes(k: int | np.integer, poses: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
            return pose_axis_offsets(no_yaw_world[k : k + 1], [r[k : k + 1] for r in poses], facing_rad, window_deg=MOUNT_YAW_WINDOW_DEG)

        for k in np.flatnonzero(modules):
            d, lateral = axes(k, pose_rotations)
            if len(d):
                centre, out.spread[k] = median_and_spread(d)
                out.yaw[k] = -centre
                out.found[k] = True
                out.both_axes[k] = bool(lateral.any() and not lateral.all())
        if rides_on is None:
            return out
        for k in np.flatnonzero(modules & (rides_on >= 0)):
            base = int(rides_on[k])
            if not (modules[base] and out.found[base]):
                continue
            diffs = []
            for rotation in pose_rotations:
                d_k, lat_k = axes(k, [rotation])
                d_b, lat_b = axes(base, [rotation])
                diffs += [a - b for a in d_k[~lat_k] for b in d_b[~lat_b]]
            if diffs:
                centre, out.spread[k] = median_and_spread(np.asarray(diffs))
                out.yaw[k] = out.yaw[base] - centre
                out.found[k] = True
                out.both_axes[k] = False
        return out

    @staticmethod
    def _floor_weights(floor: SegmentYaws) -> tuple[np.ndarray, float | None]:
        """Per floor module, the weight (0..1) of its yaw from the poses against the one from its magnetometer, and
        ``sd_axis`` (rad; None if no module turned about both axes).

        Inverse variances: the magnetometer's yaw :data:`FLOOR_MAG_YAW_SD_DEG`; the poses' ``sd_axis / sqrt(2)``
        (``sd_axis`` alone for a module with one axis, the feet), ``sd_axis`` being how far one axis strays, pooled
        over the floor modules that turned about the body's lateral axis (the squat) and its forward one (the side
        lean): the difference of a module's own axes, which neither its mounting nor its magnetic heading enters;
        at least :data:`AXIS_SD_MIN_DEG`. No module turned about both axes (T, A, S alone, or one pose taken
        twice), or ``sd_axis`` over :data:`AXIS_SD_TRUST_DEG` (poses taken loosely): weight 0, the magnetometer's
        yaw kept.
        """
        both = floor.found & floor.both_axes
        none = np.zeros(len(floor.found))
        if not both.any():
            return none, None
        sd_axis = max(float(np.sqrt(np.mean(floor.spread[both] ** 2))), float(np.radians(AXIS_SD_MIN_DEG)))
        if sd_axis > np.radians(AXIS_SD_TRUST_DEG):
            return none, sd_axis
        var_poses = sd_axis**2 / np.where(floor.both_axes, 2.0, 1.0)
        var_mag = float(np.radians(FLOOR_MAG_YAW_SD_DEG)) ** 2
        return np.where(floor.found, var_mag / (var_mag + var_poses), 0.0), sd_axis

    def _common_facing(self, q9: np.ndarray, twist9: np.ndarray, pose_rotations: Sequence[np.ndarray] | None) -> float:
        """The direction (rad about Y) the subject faced in the 9D modules' earth frame.

        The circular mean of their twists, weighed, when the poses give one, with the facing of their rotation
        axes: each by the inverse of its variance (the twists' spread is the mountings' yaw, taken as at least
        :data:`MOUNT_YAW_SD_DEG` because straps may sit turned alike; the axes' spread is how far the poses were from
        turning about the body's own axes).
        """
        yaw = twist_angle(twist9)
        mean = float(np.arctan2(np.sin(yaw).mean(), np.cos(yaw).mean()))
        found = facing_from_pose_rotations(q9, pose_rotations, mean) if pose_rotations else None
        if found is None:
            return mean
        from_axes, self.facing_from_poses, se_axes = found
        d_yaw = wrap_angle(yaw - mean)
        se_mean = max(float(np.sqrt(np.mean(d_yaw**2))), np.radians(MOUNT_YAW_SD_DEG)) / np.sqrt(len(yaw))
        return float(mean + se_mean**2 / max(se_mean**2 + se_axes**2, 1e-12) * (from_axes - mean))

    def segment_quats(self, q_fused: np.ndarray) -> np.ndarray:
        """(modules, 4) segment orientations in global BVH axes."""
        return quat_mul(quat_mul(self.left, q_fused), self.right)
