"""T-pose calibration: per module, the heading of its fused frame and its mounting on the segment.

The subject stands still in the avatar's T-pose (every local rotation the
identity, so every segment's global orientation is ``Y(facing)``, a rotation
by ``facing_deg`` about the vertical) for ``calibrate_seconds``. Stillness is
detected automatically (:class:`StillnessDetector`): at start-up, and again
after :meth:`Calibration.recalibrate`.

Per module ``m`` the fused orientation (BVH axes, heading arbitrary in 6D,
see :mod:`axisbridge.solver.fusion`) is modelled as::

    q_fused = H_m * q_segment * q_mount         (H_m: a heading about BVH Y)

At the calibration instant ``q_segment = Y(facing)``. The fused orientation
fixes three degrees of freedom, the model has four (``H_m``: 1,
``q_mount``: 3), so without a magnetometer the module's rotation about the
segment's T-pose vertical axis cannot be told apart from its heading. We
resolve it the documented way: the mounting has **no twist about the
segment's Y axis** (the module's tilt on the segment, 2 DOF, comes from
gravity exactly; its yaw about the vertical is attributed to ``H_m``). With
the swing-twist split ``q_fused = T_Y * S`` (``T_Y`` about Y, ``S`` with an
axis perpendicular to Y)::

    q_mount = S,   H_m = T_Y * Y(facing)^-1,
    q_segment = H_m^-1 * q_fused * q_mount^-1 = left * q_fused * right

A yaw misalignment ``d`` about the vertical thus shows up, later, as the
segment's movement turned by ``d`` about its T-pose vertical axis
(``q_est = Y(d) q_true Y(-d)``): nothing at the T-pose, about ``d`` for an
arm hanging down. docs/solver.md quantifies it. The further calibration
poses observe it (functional calibration, :func:`facing_from_pose_rotations`):
a segment turned about the body's lateral or forward axis shows, in its
module's gyroscope, an axis that the no-yaw mounting places ``d`` off the
body's axis.

With a magnetometer (9D) every module's heading ``H_m`` is the one magnetic
frame, so the T-pose observes the whole mounting, yaw included, but only as
well as the field at the calibration spot is uniform. Near the floor it is
not (reinforcement steel, pipes): the leg modules (``floor_modules``) can read
their heading several degrees off there (the simulated suit's feet up to 9
degrees, up to 10 on some seeds) and the field they later walk through averages it out. So in 9D a
leg module whose yaw on the segment the poses show is calibrated like a 6D
one (mounting ``Y(psi) * S``), and the difference between its magnetic
heading and the one the body's geometry gives it is handed back to the
fusion as :attr:`Calibration.heading_turn`, to be removed from its fused
heading (:meth:`axisbridge.solver.fusion.ModuleFusion.turn_heading`) rather
than kept in the calibration; the common facing is read from the modules off
the floor.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from axisbridge.kinematics.rotations import (
    quat_between,
    quat_conj,
    quat_from_rotvec,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_to_dcm,
    quat_to_rotvec,
    wrap_angle,
)

__all__ = [
    "StillnessDetector",
    "Calibration",
    "twist_about_y",
    "twist_angle",
    "yaw_quat",
    "facing_from_pose_rotations",
    "pose_axis_offsets",
]


def yaw_quat(angle_rad: np.ndarray | float) -> np.ndarray:
    """Rotation(s) by ``angle_rad`` about the BVH Y (up) axis."""
    a = np.asarray(angle_rad, dtype=np.float64)
    q = np.zeros(a.shape + (4,))
    q[..., 0] = np.cos(0.5 * a)
    q[..., 2] = np.sin(0.5 * a)
    return q


def twist_about_y(q: np.ndarray) -> np.ndarray:
    """The twist part about Y of ``q = twist * swing`` (swing axis perpendicular to Y)."""
    q = np.asarray(q, dtype=np.float64)
    t = np.zeros_like(q)
    t[..., 0] = q[..., 0]
    t[..., 2] = q[..., 2]
    return quat_normalize(t)


def twist_angle(q: np.ndarray) -> np.ndarray:
    """The angle (rad) of the twist about Y of ``q`` (:func:`twist_about_y`), in (-pi, pi]."""
    q = np.asarray(q, dtype=np.float64)
    return wrap_angle(2.0 * np.arctan2(q[..., 2], q[..., 0]))


MOUNT_YAW_SD_DEG = 5.0
"""The least standard deviation (deg) assumed for the modules' yaw on their segments when the mean of their twists is
weighed against the pose axes: their twists may agree because the straps sit turned alike, not because they are right."""

FLOOR_MAG_YAW_SD_DEG = 3.0
"""The standard deviation (deg) assumed for a floor module's yaw on its segment read off its magnetometer in the T-pose:
the field at the calibration spot near the floor (the simulated suit's leg modules: 2.4 deg rms, the feet up to 6 deg,
realistic noise, seeds 0-4). Weighed against the yaw from the poses (:meth:`Calibration.calibrate`)."""

AXIS_SD_MIN_DEG = 0.5
"""The least standard deviation (deg) assumed for one pose rotation axis: the gyroscope's and the poses' own noise."""

AXIS_SD_TRUST_DEG = 1.5
"""The most (deg) one pose rotation axis of the legs may stray (pooled over their modules' own pairs of axes) for the
poses' yaw to be weighed against the magnetometer's at all: exact poses give 0.3-0.9, a swaying subject 0.3-1.7, one
who takes each joint up to 5 deg off 2.7-10 (realistic noise, seeds 0-4). Looser poses keep the magnetometer's yaw."""

GRAVITY_REF_SECONDS = 0.25
"""The end of the T-pose (s) whose mean specific force is gravity's direction in module axes at the instant the gyroscope
integration of the poses starts from (:meth:`PoseSequence.pose_rotations`): short, so that a subject's sway (0.1-0.3 Hz)
has not moved the modules meanwhile, and long enough to average the accelerometer's noise (0.4 mg: 0.02 deg)."""

MOUNT_YAW_WINDOW_DEG = 25.0
"""How far (deg) a 6D module's rotation axis may point from the body's lateral or forward axis to be read as one: a
mounting misaligned up to 15 deg about any axis turns it by less; 45 deg would confuse the two."""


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
    centre, spread = _median_and_spread(d)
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


def _median_and_spread(d: np.ndarray) -> tuple[float, float]:
    """The median of ``d`` and the robust standard deviation of one value about it (1.4826 x the median absolute deviation)."""
    centre = float(np.median(d))
    return centre, 1.4826 * float(np.median(np.abs(d - centre)))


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


class StillnessDetector:
    """Counts consecutive samples in which every module is still.

    A sample is still when every present module's angular rate is below
    ``gyro_rad_s`` and its specific force is within ``accel_tol_g`` of 1 g;
    the run breaks when any module's gravity direction has turned more than
    ``tilt_deg`` since the run began (a slow sway that the rate test misses).
    """

    def __init__(self, gyro_rad_s: float = 0.25, accel_tol_g: float = 0.15, tilt_deg: float = 4.0) -> None:
        self.gyro_rad_s = gyro_rad_s
        self.accel_tol_g = accel_tol_g
        self.cos_tilt = float(np.cos(np.radians(tilt_deg)))
        self.run = 0
        self._ref: np.ndarray | None = None

    def reset(self) -> None:
        self.run = 0
        self._ref = None

    def update(self, gyro: np.ndarray, accel_g: np.ndarray) -> int:
        """Feed one sample (modules, 3) of each; returns the current still run length (samples)."""
        w2 = np.einsum("ij,ij->i", gyro, gyro)
        an = np.sqrt(np.einsum("ij,ij->i", accel_g, accel_g))
        still = bool(np.all(w2 < self.gyro_rad_s**2) and np.all(np.abs(an - 1.0) < self.accel_tol_g))
        if still:
            unit = accel_g / an[:, None]
            if self._ref is None:
                self._ref = unit
            elif np.any(np.einsum("ij,ij->i", unit, self._ref) < self.cos_tilt):
                self._ref = unit
                self.run = 0
        if not still:
            self.run = 0
            self._ref = None
            return 0
        self.run += 1
        return self.run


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

        ``nine_d`` marks the modules fused with their magnetometer: their headings share one
        earth frame, so one common heading ``H`` serves them all and each one's full mounting,
        yaw included, is observed. ``H`` is the direction the subject faced in that frame: by
        default the mean of the modules' twists (every segment faces the same way in the T-pose,
        but each module's own yaw on its segment, up to 15 degrees, enters the mean: 1-3 degrees
        off with 17 modules); with ``pose_rotations`` (per further still pose, (modules, 4): the
        rotation from the module axes in the T-pose to those in the pose, from the gyroscope),
        it is weighed with the facing :func:`facing_from_pose_rotations` reads from the segments'
        rotation axes, which no mounting enters (:meth:`_common_facing`). The others (6D) get
        the no-yaw mounting of the module docstring, unless ``pose_rotations`` show their yaw on the segment: a module whose own
        rotation axis (with the no-yaw mounting) points ``psi`` off the body's lateral or forward
        axis (within :data:`MOUNT_YAW_WINDOW_DEG`) sits turned by ``psi`` about the segment's
        vertical: ``q_mount = Y(psi) * S``, ``H_m = T_Y * Y(psi)^-1 * Y(facing)^-1``.
        In 9D a floor module whose ``psi`` the poses show weighs it against the yaw its
        magnetometer gives (``T_Y`` less ``H``), each by the inverse of its variance
        (:meth:`_floor_weights`): the share of the difference given to the poses' yaw is its
        magnetic heading's error at the calibration spot, and goes to :attr:`heading_turn` rather
        than into the mounting (module docstring); ``H`` is then read from the modules off the
        floor (if 3 or more; with no floor module turned, from every 9D module as before).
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
            # the facing from the modules off the floor, once the legs' yaw comes from the poses (else every module's
            # twist and axes, which their number makes worth the floor's error: docs/benchmarks.md)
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
        axes, read with the no-yaw mounting (``no_yaw_world``: the modules in the T-pose as it has them), point
        ``psi`` off the body's axes: the median over its axes.

        A module that ``rides_on`` another selected one (index, -1 none) takes that one's yaw plus the median
        difference of their forward axes in the same poses (the side lean), when they have one. The shoulders ride on
        the back in the lean, but reach with the arms in the squat (S: arms forward), so their squat axis is not the
        body's lateral one: the simulated S pose's 5 deg shrug turns it 8 deg, and their yaw came out 4 deg off from
        exact poses (6D, mocapbank_zxy: shoulders 3.2 -> 0.4 deg mean error). In the difference the trunk's own error
        in the lean cancels (a subject who takes it loosely: 4.5 / 6.6 -> 4.4 / 4.4 deg; the shoulder's own axis
        alone, 6.3 / 5.5; docs/benchmarks.md).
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
                centre, out.spread[k] = _median_and_spread(d)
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
                centre, out.spread[k] = _median_and_spread(np.asarray(diffs))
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
        over the floor modules that turned about the body's lateral axis (the S squat) and its forward one (the L
        lean): the difference of a module's own axes, which neither its mounting nor its magnetic heading enters;
        at least :data:`AXIS_SD_MIN_DEG`. Exact poses give the poses' yaw 0.96-0.98 of the weight. No module turned
        about both axes (the vendor's T, A, S alone, or one pose taken twice), or ``sd_axis`` over
        :data:`AXIS_SD_TRUST_DEG` (a subject who takes the poses a few degrees off, whose axes give the legs' yaw
        worse than the magnetometer does: docs/benchmarks.md): weight 0, the magnetometer's yaw kept.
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
        return mean + se_mean**2 / max(se_mean**2 + se_axes**2, 1e-12) * (from_axes - mean)

    def segment_quats(self, q_fused: np.ndarray) -> np.ndarray:
        """(modules, 4) segment orientations in global BVH axes."""
        return quat_mul(quat_mul(self.left, q_fused), self.right)


def accel_bias_from_pairs(pairs: list[tuple[np.ndarray, np.ndarray, np.ndarray, float]], ridge: float = 0.02) -> np.ndarray:
    """Accelerometer bias (modules, 3) in g from pairs of still poses of known relative rotation.

    Each pair is ``(a_ref, a_p, q_p, weight)``: the mean specific force (modules, 3) in a
    reference pose and in a further pose, the rotation (modules, 4) from the reference pose to
    that pose from the gyroscope (module axes at the reference -> module axes in the pose), and
    the pair's weight. A fixed bias ``b`` satisfies ``a_p - b = M_p^T (a_ref - b)`` (gravity is
    the same vector in the world), i.e. ``(I - M_p^T) b = a_p - M_p^T a_ref``; the pairs are
    stacked and solved by weighted least squares with a small ridge, so the component along an
    axis no pose turned about (not observable, and harmless while the module keeps turning
    about that axis) stays 0.
    """
    n = pairs[0][0].shape[0]
    lhs = np.zeros((n, 3, 3))
    rhs = np.zeros((n, 3))
    eye = np.eye(3)
    for a_ref, a_p, q_p, w in pairs:
        mt = quat_to_dcm(q_p)  # (n, 3, 3): reference-pose axes -> pose axes
        a_mat = eye - mt
        r = a_p - np.einsum("nij,nj->ni", mt, a_ref)
        lhs += w * np.einsum("nki,nkj->nij", a_mat, a_mat)
        rhs += w * np.einsum("nki,nk->ni", a_mat, r)
    lhs += ridge * eye
    return np.linalg.solve(lhs, rhs[..., None])[..., 0]


class PoseSequence:
    """Records the calibration sequence (T-pose, then further still poses) for the accelerometer bias.

    Fed every fused sample (raw gyro rad/s, accel g, mag or NaN) while active. The T-pose is
    the first still run of ``tpose_samples``; after it, every still run of ``pose_samples``
    within ``window_seconds`` of the previous one is a calibration pose (the vendor's A / S
    poses, or any other still posture: only stillness and a change of attitude matter), up to
    ``max_poses`` poses and ``max_seconds`` of buffered samples (then recording stops). The
    gyro is integrated from the end of the T-pose (minus the bias estimate given by
    :meth:`start_poses`), so each pose's rotation relative to the T-pose is known without
    the accelerometer. :meth:`append` returns ``'tpose_end'`` when the T-pose run
    ends and ``'pose'`` when a pose can be used (the body solver then re-estimates).
    """

    def __init__(
        self,
        n_modules: int,
        frame_time: float,
        tpose_samples: int,
        pose_seconds: float = 1.0,
        window_seconds: float = 8.0,
        max_seconds: float = 40.0,
        max_poses: int = 8,
    ) -> None:
        self.n = n_modules
        self.dt = frame_time
        self.tpose_samples = tpose_samples
        self.pose_samples = max(1, int(round(pose_seconds / frame_time)))
        self.window_samples = int(round(window_seconds / frame_time))
        self.max_samples = int(round(max_seconds / frame_time))
        self.max_poses = max_poses
        self.detector = StillnessDetector()
        self.reset()

    def reset(self) -> None:
        """Start over: wait for a T-pose."""
        self.state = "tpose"
        self.gyro: list[np.ndarray] = []
        self.accel: list[np.ndarray] = []
        self.mag: list[np.ndarray] = []
        self.rot: list[np.ndarray] = []
        self.offset = 0  # absolute index of self.gyro[0]
        self.count = 0  # absolute index of the next sample
        self.t_run: tuple[int, int] | None = None  # absolute [start, end] of the T-pose still run
        self.poses: list[tuple[int, int]] = []
        self._pose_run: tuple[int, int] | None = None
        self._last_end = 0
        self._t_end = 0
        self._bias = np.zeros((self.n, 3))
        self._q = np.tile([1.0, 0.0, 0.0, 0.0], (self.n, 1))
        self.detector.reset()

    @property
    def active(self) -> bool:
        return self.state != "done"

    def start_poses(self, gyro_bias: np.ndarray) -> None:
        """The T-pose ended: integrate the gyro (minus ``gyro_bias``) from here on."""
        self.state = "poses"
        self._bias = np.asarray(gyro_bias, dtype=np.float64).copy()
        self._q = np.tile([1.0, 0.0, 0.0, 0.0], (self.n, 1))
        self._last_end = self.count
        self._t_end = self.count

    def append(self, gyro: np.ndarray, accel: np.ndarray, mag: np.ndarray) -> str | None:
        """Feed one sample; returns 'tpose_end' when the T-pose run just ended, 'pose' when a pose can be used, else None."""
        if self.state == "done":
            return None
        i = self.count
        self.count += 1
        self.gyro.append(np.array(gyro, dtype=np.float64))
        self.accel.append(np.array(accel, dtype=np.float64))
        self.mag.append(np.array(mag, dtype=np.float64))
        if self.state == "poses":
            self._q = quat_mul(self._q, quat_from_rotvec((self.gyro[-1] - self._bias) * self.dt))
        self.rot.append(self._q)  # never changed in place (only rebound), so no copy
        if len(self.gyro) > self.max_samples and self.state == "tpose":
            drop = len(self.gyro) - self.max_samples
            del self.gyro[:drop], self.accel[:drop], self.mag[:drop], self.rot[:drop]
            self.offset += drop
            if self.t_run is not None and self.t_run[0] < self.offset:  # a T-pose held longer than the buffer
                self.t_run = (self.offset, self.t_run[1])
        run = self.detector.update(self.gyro[-1], self.accel[-1])
        if self.state == "tpose":
            if run >= self.tpose_samples:
                self.t_run = (i - run + 1, i)
            elif self.t_run is not None:
                return "tpose_end"
            return None
        # poses
        event = None
        if run >= self.pose_samples:
            self._pose_run = (i - run + 1, i)
            if run == self.pose_samples:
                self.poses.append(self._pose_run)
                event = "pose"
            else:
                self.poses[-1] = self._pose_run
            self._last_end = i
        elif self._pose_run is not None:
            self._pose_run = None
            event = "pose"  # the pose ended: use all of it
        if event is None and (
            self.count - self._last_end > self.window_samples
            or self.count - self._t_end > self.max_samples
            or len(self.poses) > self.max_poses
        ):
            self.finish()  # no further pose in time, or the sequence is long enough: free the buffer
        return event

    def finish(self) -> None:
        """Stop recording (free the buffer)."""
        self.state = "done"
        self.gyro, self.accel, self.mag, self.rot = [], [], [], []

    def _mean(self, data: list[np.ndarray], run: tuple[int, int], skip: int = 12) -> np.ndarray:
        a, b = run[0] - self.offset, run[1] - self.offset + 1
        a = min(a + skip, b - 1)
        return np.mean(data[a:b], axis=0)

    def _t_window(self) -> tuple[int, int]:
        """The last second of the T-pose run: next to the instant the gyro integration starts from."""
        assert self.t_run is not None
        start, end = self.t_run
        return max(start, end - int(round(1.0 / self.dt)) + 1 + 12), end

    def _mean_rot(self, run: tuple[int, int], skip: int = 12) -> np.ndarray:
        """(modules, 4) mean of the integrated rotation over the same samples as :meth:`_mean` (a little sway averages out alike)."""
        a, b = run[0] - self.offset, run[1] - self.offset + 1
        a = min(a + skip, b - 1)
        q = np.array(self.rot[a:b])  # (samples, modules, 4), continuous: integrated step by step
        m = q.mean(axis=0)
        return m / np.linalg.norm(m, axis=-1, keepdims=True)

    def gyro_bias(self, edge_seconds: float = 0.25) -> np.ndarray:
        """(modules, 3) gyroscope bias (rad/s, module axes) from the still runs so far (the T-pose, then each pose).

        Per run, the mean rate less the rotation the subject made meanwhile: a person standing
        still sways about the feet, and the mean rate of that sway is what the accelerometer's
        gravity direction turned by between the run's first and last ``edge_seconds``:
        ``a_end - a_start = (a x w) T``, so the rate's part across the vertical is
        ``w_perp = -a x (a_end - a_start) / (|a|^2 T)``. The part about the vertical (a turn about
        one's own axis) is not seen by the accelerometer and is left to the mean rate. The runs
        are averaged weighted by their length.
        """
        assert self.t_run is not None
        runs = [self.t_run] + list(self.poses)
        total = np.zeros((self.n, 3))
        weight = 0.0
        for first, last in runs:
            start, end = max(first - self.offset, 0), last - self.offset + 1
            gyro = np.asarray(self.gyro[start:end])
            accel = np.asarray(self.accel[start:end])
            k = max(1, min(int(round(edge_seconds / self.dt)), len(gyro) // 2))
            a0, a1 = accel[:k].mean(axis=0), accel[-k:].mean(axis=0)
            span = max(len(gyro) - k, 1) * self.dt  # between the centres of the two edge windows
            a = 0.5 * (a0 + a1)
            w_perp = -np.cross(a, a1 - a0) / (np.einsum("ij,ij->i", a, a)[:, None] * span)
            total += len(gyro) * (gyro.mean(axis=0) - w_perp)
            weight += len(gyro)
        return total / weight

    def pose_rotations(self, accel_bias: np.ndarray | None = None, gravity_seconds: float | None = GRAVITY_REF_SECONDS) -> list[np.ndarray]:
        """Per pose recorded so far, (modules, 4) the rotation from the module axes at the end of the T-pose to those in the pose.

        The gyroscope's integrated rotation (:meth:`_mean_rot`), turned by the smallest rotation that brings the
        pose's mean specific force onto the one of the T-pose's last ``gravity_seconds`` (each less ``accel_bias``,
        default :meth:`accel_bias`): gravity is the same vector in both, and averaged over a hold the accelerometer
        gives its direction to about 0.01 deg, whereas the gyroscope's residual bias turns the integrated rotation
        by up to 0.2 deg over a sequence (the bias from the holds is 0.01-0.02 deg/s off: the accelerometer noise in
        their sway correction, :meth:`gyro_bias`), which tilts the axis of a 12 deg side lean by up to 1 deg: a
        leg module's yaw on its segment 0.6 deg off on some seeds, against 0.1 deg with the correction. What turns
        about the vertical is left to the gyroscope. ``gravity_seconds`` None: the gyroscope's rotation alone.
        """
        rotations = [self._mean_rot(run) for run in self.poses]
        if gravity_seconds is None or not rotations:
            return rotations
        assert self.t_run is not None
        bias = self.accel_bias() if accel_bias is None else accel_bias
        end = self.t_run[1]
        start = max(self.t_run[0], end - max(1, int(round(gravity_seconds / self.dt))) + 1)
        ref = self._mean(self.accel, (start, end), skip=0) - bias
        return [quat_mul(quat_between(quat_rotate(q, self._mean(self.accel, run) - bias), ref), q) for q, run in zip(rotations, self.poses)]

    def accel_bias(self) -> np.ndarray:
        """(modules, 3) bias estimate from the T-pose and the poses recorded so far."""
        assert self.t_run is not None
        return accel_bias_from_pairs(self._pairs(self.accel))

    def _pairs(self, data: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, float]]:
        """Every pair of still windows (T-pose, pose 1, pose 2, ...): mean readings, the gyro rotation between them, a weight.

        The weight falls with the square of the time between the two windows (1 up to 3 s apart,
        as consecutive poses are; the ridge keeps its meaning): a residual gyro
        bias (:meth:`gyro_bias` from a swaying subject is 0.03-0.09 deg/s off) turns the
        integrated rotation by an angle growing with that time, so close pairs count most.
        """
        windows = [self._t_window()] + list(self.poses)
        means = [self._mean(data, windows[0], skip=0)] + [self._mean(data, run) for run in self.poses]
        rots = [np.tile([1.0, 0.0, 0.0, 0.0], (self.n, 1))] + [self._mean_rot(run) for run in self.poses]
        centre = [0.5 * (a + b) * self.dt for a, b in windows]
        return [
            (means[i], means[j], quat_mul(quat_conj(rots[i]), rots[j]), min(1.0, 3.0 / (centre[j] - centre[i])) ** 2)
            for i in range(len(windows))
            for j in range(i + 1, len(windows))
        ]

    def mag_offset(self) -> np.ndarray | None:
        """(modules, 3) residual hard-iron offset (uT) from the same poses (the earth field is one vector too), or None.

        None when a module has no magnetometer readings or no pose was held. Rows whose
        estimate is not finite are 0.
        """
        assert self.t_run is not None
        if not self.poses:
            return None
        pairs = self._pairs(self.mag)
        if not all(np.all(np.isfinite(a)) and np.all(np.isfinite(b)) for a, b, _q, _w in pairs):
            return None
        out = accel_bias_from_pairs([(a / 50.0, b / 50.0, q, w) for a, b, q, w in pairs]) * 50.0
        return np.where(np.isfinite(out), out, 0.0)

    def samples(self, start: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Buffered gyro, accel, mag from absolute index ``start`` to now, each (samples, modules, 3)."""
        a = start - self.offset
        return np.array(self.gyro[a:]), np.array(self.accel[a:]), np.array(self.mag[a:])
