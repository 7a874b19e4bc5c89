"""Sensor packet *content*: a take turned into what 17 strapped-on IMU modules would send.

:class:`SensorSimulation` builds the motion the modules go through: the
calibration sequence (``calibration_poses``, default T, A, S, L, Q: a still
T-pose of ``tpose_seconds``, every local rotation the identity, facing the
avatar's rest direction +Z, hip above the origin; then each further pose
(:data:`POSES`) reached in ``transition_seconds`` and held still for
``pose_seconds``, every joint's local rotation slerped with the feet planted
(:func:`axisbridge_simulator.pose_motion.planted_blend`: the toe of the
foot on the floor in the T-pose stays put, the other leg bends to stand its
toe on the floor or hangs straight: the template's right leg is 1.64 cm
shorter, so in the straight-legged poses its foot floats that high, and the
side lean hikes the hip over a bent right knee); Q is reached by standing up
facing +Z, then a 90 deg turn stepped on one planted foot at a time:
:func:`axisbridge_simulator.pose_motion.quarter_turn`), a take-in of
``transition_seconds`` (a blend into the take's first frame at rest, every
joint's local rotation slerped, the hip placed so the stance foot's lower
contact point stays still: :func:`~axisbridge_simulator.pose_motion.pinned_blend`;
then a run-in of :data:`RUN_IN_SECONDS` that plays the take's first frames
from rest up to its own speed: :func:`~axisbridge_simulator.pose_motion.run_in`),
then the take resampled to 120 Hz from the frame the run-in reaches
(:attr:`SensorSimulation.take_offset`), turned about the vertical so the
stance foot faces as in the last pose (``take_turn``, rad) and shifted so its
lower contact point at the take's first frame stands where that point stands
in the last pose (``take_shift``, cm). The stance foot is the one whose lower
contact point (heel or toe) moves least over the run-in's part of the take.
With ``loop`` a transition back to the T-pose (joints slerped, meeting the
take's angular velocity: :func:`~axisbridge_simulator.pose_motion.velocity_blend`;
hip interpolated) closes the
cycle, so the readings stay continuous when it repeats. :attr:`SensorSimulation.truth` is exactly that
motion (frame i = packet sequence i, modulo the cycle when looping).

The virtual sensor is :func:`axisbridge.kinematics.sensor.virtual_imu` on
the 17 sensored segments (``presets.SENSORED_BONES``): the module sits at
the segment's joint, its axes are the bone axes turned by a per-module
mounting; the gyroscope is the backward-difference rate (what a sampled
rate integrates to), the accelerometer the central-difference specific
force in g.

Noise (``noise="realistic"``, :meth:`NoiseModel.realistic`), a consumer MEMS
IMU of the MPU-9250 / BMI160 class (datasheets: InvenSense PS-MPU-9250A-01
rev 1.1, gyro rate noise density 0.01 deg/s/sqrt(Hz), accel noise density
300 ug/sqrt(Hz), accel zero-g tolerance +-60 mg; Bosch BST-BMI160-DS000
rev 1.0, gyro 0.007 deg/s/sqrt(Hz), accel 180 ug/sqrt(Hz), zero-g offset
+-40 mg):

* gyroscope: a per-axis turn-on bias, normal with sigma 0.5 deg/s (the
  residual after the factory trim), drifting as a random walk of
  0.01 deg/s per sqrt(s) (``realistic-stable``: 0.001, a suit at a steady
  temperature); white noise 0.01 deg/s/sqrt(Hz) over the Nyquist band
  (0.077 deg/s rms at 120 Hz);
* accelerometer: a per-axis bias, normal with sigma 40 mg (the untrimmed
  zero-g tolerance; ``realistic-trimmed``: 10 mg, a factory-trimmed part);
  white noise 300 ug/sqrt(Hz) (2.3 mg rms);
* mounting: each module turned from the bone axes about a random axis by a
  random angle uniform in 0..15 degrees, fixed for the run;
* magnetometer (``magnetometer=True``, the default; AK8963 class, as in the
  MPU-9250): the earth field, 50 uT dipping 60 deg below north (BVH +X),
  plus a mild indoor disturbance (:func:`disturbance_field`: 2 uT at the
  floor, fading with height), seen through a per-module residual soft-iron
  matrix (I + E, E symmetric, sigma 2 %) and hard-iron offset (sigma 1 uT)
  left after the module's own magnetometer calibration, plus white noise
  0.4 uT rms. It draws from its own generator, so a seed's accel / gyro
  packets are the same with or without it.

Everything random comes from one ``numpy.random.Generator(PCG64(seed))``,
drawn in a fixed order, so a seed reproduces a run bit for bit.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from axisbridge.errors import ConfigError, SkeletonMismatchError
from axisbridge.kinematics.calc_convert import contact_points, place_points
from axisbridge.kinematics.fk import (
    chain_matrix,
    forward_kinematics,
    global_rotations,
    local_rotations,
    motion_from_pose,
    positions_from_globals,
)
from axisbridge.kinematics.rotations import (
    quat_conj,
    quat_continuous,
    quat_from_axis_angle,
    quat_from_rotvec,
    quat_identity,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_to_rotvec,
    slerp,
)
from axisbridge.kinematics.sensor import virtual_imu
from axisbridge.model.presets import CALC_BONES_21, SENSORED_BONES
from axisbridge.protocols.sensor_packet import RATE_HZ, SEGMENT_MODULES, SensorPacket, SensorRecord
from axisbridge.take import Take
from axisbridge_simulator.pose_motion import (
    floor_toes,
    pinned_blend,
    planted_blend,
    quarter_turn,
    run_in,
    smoothstep,
    toe_points,
    velocity_blend,
    yaw,
)

__all__ = ["NoiseModel", "SensorSimulation", "resample_take", "NOISE_PROFILES", "RUN_IN_SECONDS"]

NOISE_PROFILES = ("realistic", "none", "realistic-sway", "realistic-sloppy", "realistic-stable", "realistic-trimmed")


@dataclass(frozen=True)
class NoiseModel:
    """Sensor errors (see the module docstring for the datasheet values).

    Attributes:
        gyro_bias_deg_s: sigma of the per-axis turn-on gyro bias (deg/s).
        gyro_bias_walk_deg_s_rt_s: bias random walk (deg/s per sqrt(s)).
        gyro_noise_deg_s_rt_hz: gyro white noise density (deg/s/sqrt(Hz)).
        accel_bias_mg: sigma of the per-axis accel bias (mg).
        accel_noise_ug_rt_hz: accel white noise density (ug/sqrt(Hz)).
        misalignment_deg: largest mounting misalignment (deg).
        mag_noise_ut: magnetometer white noise, rms per axis per sample (uT).
        mag_hard_iron_ut: sigma of the per-axis residual hard-iron offset (uT).
        mag_soft_iron: sigma of the residual soft-iron matrix entries (fraction).
        mag_disturbance_ut: amplitude of the indoor field disturbance at the floor (uT).
        sway_deg: the subject's postural sway while holding the calibration poses: the whole
            body turns about the feet by up to this angle about each horizontal axis (two
            sines of 0.12-0.3 Hz per axis, quiet standing), 0 = perfectly still.
        pose_error_deg: how imprecisely the subject takes the further calibration poses (A, S, L):
            every body joint's local rotation in each such pose is turned about a random axis by an
            angle uniform in 0..this (its own random stream), so no segment turns about exactly the
            body's lateral or forward axis; 0 = the poses as defined.
    """

    gyro_bias_deg_s: float = 0.0
    gyro_bias_walk_deg_s_rt_s: float = 0.0
    gyro_noise_deg_s_rt_hz: float = 0.0
    accel_bias_mg: float = 0.0
    accel_noise_ug_rt_hz: float = 0.0
    misalignment_deg: float = 0.0
    mag_noise_ut: float = 0.0
    mag_hard_iron_ut: float = 0.0
    mag_soft_iron: float = 0.0
    mag_disturbance_ut: float = 0.0
    sway_deg: float = 0.0
    pose_error_deg: float = 0.0

    @classmethod
    def realistic(cls) -> NoiseModel:
        return cls(0.5, 0.01, 0.01, 40.0, 300.0, 15.0, 0.4, 1.0, 0.02, 2.0)

    @classmethod
    def realistic_sway(cls) -> NoiseModel:
        """``realistic`` plus a subject who sways while holding the calibration poses (up to 0.5 deg per axis)."""
        return dataclasses.replace(cls.realistic(), sway_deg=0.5)

    @classmethod
    def realistic_sloppy(cls) -> NoiseModel:
        """``realistic`` plus a subject who takes the A, S, L, Q poses imprecisely (every joint up to 5 deg off)."""
        return dataclasses.replace(cls.realistic(), pose_error_deg=5.0)

    @classmethod
    def realistic_stable(cls) -> NoiseModel:
        """``realistic`` with a tenth of its gyro bias random walk (0.001 deg/s per sqrt(s)): a suit at a steady temperature.

        ``realistic``'s 0.01 deg/s per sqrt(s) puts the gyro's Allan deviation at about 66 deg/h at 10 s and rising,
        several times the bias instability consumer MEMS gyros are quoted with (tens of deg/h): it stands for modules
        still warming on the body. This profile brackets the other side (about 20 deg/h at 100 s).
        """
        return dataclasses.replace(cls.realistic(), gyro_bias_walk_deg_s_rt_s=0.001)

    @classmethod
    def realistic_trimmed(cls) -> NoiseModel:
        """``realistic`` with accelerometers trimmed at the factory: a bias sigma of 10 mg per axis, not the 40 mg zero-g
        tolerance of an untrimmed part."""
        return dataclasses.replace(cls.realistic(), accel_bias_mg=10.0)

    @classmethod
    def none(cls) -> NoiseModel:
        return cls()

    @classmethod
    def named(cls, name: str) -> NoiseModel:
        """The profile ``name`` (one of :data:`NOISE_PROFILES`; its constructor is the name with ``_`` for ``-``)."""
        if name in NOISE_PROFILES:
            return getattr(cls, name.replace("-", "_"))()
        raise ConfigError(f"noise must be one of {', '.join(NOISE_PROFILES)}, got {name!r}", key="noise")


def resample_take(take: Take, frame_time: float) -> Take:
    """``take`` at another frame time: global rotations slerped, the root position interpolated linearly (other
    joints' position channels, if the rig has them, take their offsets: a translation animated there is not kept)."""
    if abs(take.frame_time - frame_time) <= 1e-4 * frame_time:  # the same rate, rounded in the file (0.008333)
        return Take(take.skeleton, take.motion, frame_time, take.name)
    sk = take.skeleton
    pos, quat = forward_kinematics(sk, take.motion)
    quat = quat_continuous(quat, axis=0)
    root = sk.parents.index(-1)
    n_out = max(1, int(np.floor((take.n_frames - 1) * take.frame_time / frame_time + 1e-9)) + 1)
    t = np.arange(n_out) * frame_time / take.frame_time
    i0 = np.minimum(np.floor(t).astype(int), take.n_frames - 1)
    i1 = np.minimum(i0 + 1, take.n_frames - 1)
    f = t - i0
    g = slerp(quat[i0], quat[i1], np.broadcast_to(f[:, None], (n_out, sk.n_joints)))
    hip = pos[i0, root] * (1 - f[:, None]) + pos[i1, root] * f[:, None]
    return Take(sk, motion_from_pose(sk, g, hip, template=None), frame_time, take.name)


EARTH_FIELD_UT = 50.0
"""Magnitude of the simulated earth field (uT, mid latitudes)."""
INCLINATION_DEG = 60.0
"""Dip of the simulated earth field below the horizontal (northern hemisphere)."""


def earth_field(positions_cm: np.ndarray) -> np.ndarray:
    """The uniform earth field (uT) in global BVH axes (X north, Y up): 50 uT dipping 60 deg, for each position."""
    inc = np.radians(INCLINATION_DEG)
    b = EARTH_FIELD_UT * np.array([np.cos(inc), -np.sin(inc), 0.0])
    return np.broadcast_to(b, np.shape(positions_cm)).copy()


def disturbance_field(positions_cm: np.ndarray, amplitude_ut: float, rng: np.random.Generator) -> np.ndarray:
    """A mild indoor disturbance (uT): three random plane waves of 2-4 m wavelength, strongest at the floor.

    ``amplitude_ut * exp(-height / 0.5 m)`` per wave (reinforcement steel in the floor, furniture): a
    foot module sees about 0.8 of it, the head almost none. Drawn from ``rng`` (3 waves, fixed order).
    """
    p = np.asarray(positions_cm, dtype=np.float64) / 100.0
    out = np.zeros_like(p)
    for _ in range(3):
        heading = rng.uniform(0.0, 2 * np.pi)
        k = 2 * np.pi / rng.uniform(2.0, 4.0) * np.array([np.cos(heading), 0.0, np.sin(heading)])
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        phase = rng.uniform(0.0, 2 * np.pi)
        out += amplitude_ut * np.sin(p @ k + phase)[..., None] * u
    return out * np.exp(-np.clip(p[..., 1:2], 0.0, None) / 0.5)


_POSE_LOCAL: dict[str, dict[str, tuple[tuple[float, float, float], float]]] = {
    "T": {},
    "A": {"LeftArm": ((0, 0, 1), -80.0), "RightArm": ((0, 0, 1), 80.0), "LeftForeArm": ((0, 0, 1), -5.0), "RightForeArm": ((0, 0, 1), 5.0)},
    "S": {
        "Hips": ((1, 0, 0), 25.0),
        "Spine2": ((1, 0, 0), 10.0),
        "Head": ((1, 0, 0), 10.0),
        "LeftUpLeg": ((1, 0, 0), -75.0),
        "RightUpLeg": ((1, 0, 0), -75.0),
        "LeftLeg": ((1, 0, 0), 90.0),
        "RightLeg": ((1, 0, 0), 90.0),
        "LeftFoot": ((1, 0, 0), -15.0),
        "RightFoot": ((1, 0, 0), -15.0),
        "LeftArm": ((0, 1, 0), -80.0),
        "RightArm": ((0, 1, 0), 80.0),
        "LeftShoulder": ((0, 0, 1), 5.0),
        "RightShoulder": ((0, 0, 1), -5.0),
    },
    "L": {
        "Hips": ((0, 0, 1), 12.0),
        "Spine2": ((0, 0, 1), 10.0),
        "Head": ((0, 0, 1), 10.0),
        "LeftFoot": ((0, 0, 1), -12.0),
        "RightFoot": ((0, 0, 1), -12.0),
        "LeftArm": ((0, 0, 1), -80.0),
        "RightArm": ((0, 0, 1), 80.0),
    },
    "Q": {
        "Hips": ((0, 1, 0), 90.0),
        "LeftArm": ((0, 0, 1), -80.0),
        "RightArm": ((0, 0, 1), 80.0),
        "LeftForeArm": ((0, 0, 1), -5.0),
        "RightForeArm": ((0, 0, 1), 5.0),
    },
}
"""Local rotations (axis in bone axes, degrees) of each calibration pose; every other joint keeps the identity."""

POSES = tuple(_POSE_LOCAL)
"""Calibration poses: T (arms out), A (steady pose: arms down at the sides), S (half squat on the balls of the feet, heels
25 deg up, trunk forward, arms forward), L (side lean of pelvis, trunk and head, arms down; in the simulation the legs
are then bent to stand both feet on the floor), Q (a quarter turn to the left on the spot, arms down
as in A, stepped round on one planted foot at a time)."""
CALIBRATION_POSES = ("T", "A", "S", "L", "Q")

RUN_IN_SECONDS = 1.0 / 3.0
"""How long (s) the take-in's run-in plays the take's first frames from rest up to its own speed: it reaches the take
half as far, 1/6 s (the scored take starts that far into the resampled take); at most a third of the transition, and
shorter for a take too short for it."""


def _heading(q: np.ndarray) -> float:
    """Facing (rad) about the vertical of a segment's global rotation (4,): where its +Z points, from +Z towards +X."""
    z = quat_rotate(q, np.array([0.0, 0.0, 1.0]))
    return float(np.arctan2(z[0], z[2]))


MOVED_HOLD_SECONDS = 0.7
"""A broken hold (``moved_hold``): how long (s) the subject holds still before moving."""

MOVED_SECONDS = 0.6
"""A broken hold: how long (s) the movement back towards the previous pose and back takes."""

MOVED_FRACTION = 0.4
"""A broken hold: how far (of the way back to the previous pose) the movement goes."""
"""The default calibration sequence: the vendor's T-pose, A (steady) pose and S-pose, then a side lean (L) and a quarter
turn (Q). The turn is about the vertical, the one axis no other pose turns the feet about: with it every module's
accelerometer bias is observed on all three axes (docs/solver.md, step 1)."""


def pose_globals(skeleton: Any, pose: str, error_deg: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
    """(joints, 4) global rotations of a calibration pose on ``skeleton`` (facing +Z).

    ``error_deg`` > 0 (with ``rng``): every body joint (``CALC_BONES_21``) of the pose turned about a random axis by
    an angle uniform in 0..error_deg, as a subject takes the pose (:attr:`NoiseModel.pose_error_deg`).
    """
    local = quat_identity((skeleton.n_joints,))
    for name, (axis, deg) in _POSE_LOCAL[pose].items():
        if name in skeleton.joints:
            local[skeleton.index(name)] = quat_from_axis_angle(np.asarray(axis, dtype=np.float64), np.radians(deg))
    if error_deg > 0 and rng is not None:
        body = [skeleton.index(b) for b in CALC_BONES_21 if b in skeleton.joints]
        off = quat_from_axis_angle(rng.normal(size=(len(body), 3)), np.radians(rng.uniform(0.0, error_deg, size=len(body))))
        local[body] = quat_mul(local[body], off)
    return global_rotations(skeleton, local)


class SensorSimulation:
    """Packets of 17 virtual modules moving through a take (see the module docstring).

    Args:
        take: the motion, on an avatar with the Axis Neuron body joint names.
        noise: a profile of :data:`NOISE_PROFILES` or a :class:`NoiseModel`.
        seed: seed of the random generator.
        tpose_seconds: still T-pose at the start (s).
        transition_seconds: blend into each further calibration pose and into the take, and back to the T-pose
            when looping (s).
        loop: close the cycle with a transition back to the T-pose.
        rate_hz: packet rate (the take is resampled to it).
        hub_id: header hub id.
        mounting: (17, 4) module-in-bone quaternions overriding the random misalignment.
        magnetometer: the records carry a magnetometer reading (9D modules).
        calibration_poses: the sequence before the take, starting with T (:data:`POSES`).
        pose_seconds: still hold of each pose after the T-pose (s).
        moved_hold: a pose of ``calibration_poses`` after T (its first occurrence) whose hold the subject breaks:
            still for :data:`MOVED_HOLD_SECONDS`, a movement back towards the previous pose and back
            (:data:`MOVED_SECONDS`), then the hold of ``pose_seconds`` (a failed hold, then the pose again); None: none.
    """

    def __init__(
        self,
        take: Take,
        noise: str | NoiseModel = "realistic",
        seed: int = 0,
        tpose_seconds: float = 3.0,
        transition_seconds: float = 1.0,
        loop: bool = False,
        rate_hz: float = RATE_HZ,
        hub_id: int = 1,
        mounting: np.ndarray | None = None,
        magnetometer: bool = True,
        calibration_poses: Sequence[str] = CALIBRATION_POSES,
        pose_seconds: float = 2.0,
        moved_hold: str | None = None,
    ) -> None:
        sk = take.skeleton
        missing = [b for b in SENSORED_BONES if b not in sk.joints]
        if missing:
            raise SkeletonMismatchError(
                f"take {take.name!r} has no joint for {', '.join(missing[:4])}...: retarget it onto the Axis Neuron "
                "skeleton first (axisbridge.retarget.retarget_to_axis)"
            )
        if tpose_seconds < 0 or transition_seconds < 0 or pose_seconds < 0:
            raise ConfigError("tpose_seconds, transition_seconds and pose_seconds must not be negative", key="tpose_seconds")
        poses = tuple(p.upper() for p in calibration_poses)
        if not poses or poses[0] != "T" or any(p not in POSES for p in poses):
            raise ConfigError(
                f"calibration poses must start with T and be among {', '.join(POSES)}, got {','.join(calibration_poses)!r}",
                key="calibration_poses",
            )
        self.calibration_poses = poses
        self.moved_hold = moved_hold.upper() if moved_hold else None
        if self.moved_hold is not None and self.moved_hold not in poses[1:]:
            raise ConfigError(
                f"moved_hold must be one of the poses after T ({','.join(poses[1:]) or 'none'}), got {moved_hold!r}", key="moved_hold"
            )
        self.pose_seconds = float(pose_seconds)
        self.magnetometer = magnetometer
        self.noise = NoiseModel.named(noise) if isinstance(noise, str) else noise
        self.seed = seed
        self.rate_hz = float(rate_hz)
        self.frame_time = 1.0 / self.rate_hz
        self.hub_id = hub_id
        self.loop = loop
        self.module_ids = np.array([SEGMENT_MODULES[b] for b in SENSORED_BONES], dtype=np.intp)
        self._rng = np.random.Generator(np.random.PCG64(seed))
        rng = self._rng
        m = len(SENSORED_BONES)
        nm = self.noise
        axes = rng.normal(size=(m, 3))
        angles = np.radians(rng.uniform(0.0, nm.misalignment_deg, size=m))
        self.mounting = quat_normalize(quat_from_axis_angle(axes, angles))
        if mounting is not None:  # a known mounting (tests); the random one is still drawn, keeping the stream of draws
            mounting = np.asarray(mounting, dtype=np.float64)
            if mounting.shape != (m, 4):
                raise ConfigError(f"mounting must have shape ({m}, 4), got {mounting.shape}", key="mounting")
            self.mounting = quat_normalize(mounting)
        self.truth = self._cycle(take, tpose_seconds, transition_seconds)
        self.tpose_frames = int(round(tpose_seconds * self.rate_hz))
        n_b = int(round(transition_seconds * self.rate_hz))
        self.pose_starts = self._pose_starts
        """First frame of each calibration pose's still hold (T-pose at 0; a broken hold's second one)."""
        self.take_start = self._sequence_end + n_b
        self.take_frames = self._take_frames
        """Frames of the take from ``take_start`` on: the resampled take from its frame :attr:`take_offset`."""
        self.take_offset = self._take_offset
        """The resampled take's frame at ``take_start`` (the run-in plays the frames before it from rest)."""
        self.take_turn: float = self._take_turn
        """How far (rad, about +Y) the take is turned: from ``take_start`` on, every global rotation is the take's
        turned by it and every position the take's turned by it plus :attr:`take_shift`."""
        self.take_shift: np.ndarray = self._take_shift
        """(3,) cm added to the turned take's positions (its hip's too)."""
        pos, quat = forward_kinematics(self.truth.skeleton, self.truth.motion)
        idx = [self.truth.skeleton.index(b) for b in SENSORED_BONES]
        seg_pos, seg_q = pos[:, idx], quat_continuous(quat[:, idx], axis=0)
        if loop:  # wrap around: pad with the cycle's other end so the derivatives see a periodic signal
            pad = 2
            seg_pos = np.concatenate([seg_pos[-pad:], seg_pos, seg_pos[:pad]])
            seg_q = quat_continuous(np.concatenate([seg_q[-pad:], seg_q, seg_q[:pad]]), axis=0)
        accel, _ = virtual_imu(seg_pos, seg_q, self.frame_time, self.mounting, causal=False)
        _, gyro = virtual_imu(seg_pos, seg_q, self.frame_time, self.mounting, causal=True)
        if loop:
            accel, gyro = accel[pad:-pad], gyro[pad:-pad]
        else:
            gyro[0] = 0.0
        self.ideal_accel = accel
        self.ideal_gyro = gyro
        self.ideal_mag: np.ndarray | None = None
        self.gyro_bias = np.radians(rng.normal(0.0, nm.gyro_bias_deg_s, size=(m, 3)))
        self.accel_bias = rng.normal(0.0, nm.accel_bias_mg * 1e-3, size=(m, 3))
        self._sigma_gyro = np.radians(nm.gyro_noise_deg_s_rt_hz) * np.sqrt(self.rate_hz / 2)
        self._sigma_accel = nm.accel_noise_ug_rt_hz * 1e-6 * np.sqrt(self.rate_hz / 2)
        self._sigma_walk = np.radians(nm.gyro_bias_walk_deg_s_rt_s) * np.sqrt(self.frame_time)
        # the magnetometer draws from its own stream, so the accel / gyro packets of a seed do not depend on it
        self._mag_rng = np.random.Generator(np.random.PCG64([seed, 9]))
        if magnetometer:
            mr = self._mag_rng
            sensor_q = quat_mul(seg_q, self.mounting)
            if loop:
                seg_pos, sensor_q = seg_pos[pad:-pad], sensor_q[pad:-pad]
            field = earth_field(seg_pos) + disturbance_field(seg_pos, nm.mag_disturbance_ut, mr)
            local = quat_rotate(quat_conj(sensor_q), field)
            e = mr.normal(0.0, nm.mag_soft_iron, size=(m, 3, 3))
            self.soft_iron = np.eye(3) + 0.5 * (e + np.swapaxes(e, 1, 2))
            self.hard_iron = mr.normal(0.0, nm.mag_hard_iron_ut, size=(m, 3))
            self.ideal_mag = np.einsum("mij,fmj->fmi", self.soft_iron, local) + self.hard_iron

    @property
    def n_frames(self) -> int:
        """Frames of one cycle (= packets before the end, or before the first repeat when looping)."""
        return self.truth.n_frames

    def _cycle(self, take: Take, tpose_seconds: float, transition_seconds: float) -> Take:
        sk = take.skeleton
        take = resample_take(take, self.frame_time)
        root = sk.parents.index(-1)
        dt = self.frame_time
        pos, quat = forward_kinematics(sk, take.motion)
        quat = quat_continuous(quat, axis=0)
        hip = pos[:, root].copy()
        n = take.n_frames
        n_t = int(round(tpose_seconds * self.rate_hz))
        n_b = int(round(transition_seconds * self.rate_hz))
        T = n_b * dt
        ident = np.zeros((sk.n_joints, 4))
        ident[:, 0] = 1.0
        t_hip = np.array([0.0, sk.offsets[root][1], 0.0])
        parts_q = [np.broadcast_to(ident, (n_t, sk.n_joints, 4))]
        parts_h = [np.broadcast_to(t_hip, (n_t, 3))]
        # the rest of the calibration sequence: a smooth transition into each pose, then a still hold
        last_q, last_hip = ident, t_hip
        n_p = int(round(self.pose_seconds * self.rate_hz))
        pose_rng = np.random.Generator(np.random.PCG64([self.seed, 31]))  # its own stream, like the sway
        frame = n_t
        self._pose_starts = [0]
        moved = self.moved_hold
        ident_toes = floor_toes(sk, ident, t_hip)
        planted = ("Left", "Right")[int(np.argmin(toe_points(sk, ident, t_hip)[:, 1]))]  # the foot on the floor in the T-pose
        floor, toes = float(ident_toes[0, 1]), ident_toes
        for name in self.calibration_poses[1:]:
            g_def = pose_globals(sk, name, self.noise.pose_error_deg, pose_rng)
            if name == "Q":  # stand up facing as before, then turn on the spot, one foot planted at a time
                n_up = n_b // 4
                up_q, up_h = planted_blend(
                    sk,
                    local_rotations(sk, last_q),
                    local_rotations(sk, quat_mul(yaw(-np.pi / 2), g_def)),
                    np.append(smoothstep(n_up), 1.0),
                    toes,
                    planted,
                )
                if n_b:
                    parts_q.append(up_q[:-1])
                    parts_h.append(up_h[:-1])
                    turn_q, turn_h, h_p = quarter_turn(sk, up_q[-1], up_h[-1], n_b - n_up)
                    parts_q.append(turn_q)
                    parts_h.append(turn_h)
                    frame += n_b
                    g_p = quat_mul(yaw(np.pi / 2), up_q[-1])
                else:
                    g_p, h_p = planted_blend(sk, local_rotations(sk, last_q), local_rotations(sk, g_def), np.ones(1), toes, planted)
                    g_p, h_p = g_p[0], h_p[0]
            else:
                q, h = planted_blend(
                    sk, local_rotations(sk, last_q), local_rotations(sk, g_def), np.append(smoothstep(n_b), 1.0), toes, planted
                )
                parts_q.append(q[:-1])
                parts_h.append(h[:-1])
                frame += n_b
                g_p, h_p = q[-1], h[-1]
            toes = floor_toes(sk, g_p, h_p, floor)
            if name == moved:  # a hold broken by a movement back towards the previous pose and back
                moved = None
                n_still, n_move = int(round(MOVED_HOLD_SECONDS * self.rate_hz)), int(round(MOVED_SECONDS * self.rate_hz))
                parts_q.append(np.broadcast_to(g_p, (n_still,) + g_p.shape))
                parts_h.append(np.broadcast_to(h_p, (n_still, 3)))
                there_back = MOVED_FRACTION * np.sin(np.pi * (np.arange(n_move) + 1) / (n_move + 1)) ** 2
                q, h = planted_blend(sk, local_rotations(sk, g_p), local_rotations(sk, last_q), there_back, toes, planted)
                parts_q.append(q)
                parts_h.append(h)
                frame += n_still + n_move
            self._pose_starts.append(frame)
            parts_q.append(np.broadcast_to(g_p, (n_p,) + g_p.shape))
            parts_h.append(np.broadcast_to(h_p, (n_p, 3)))
            frame += n_p
            last_q, last_hip = g_p, h_p
        self._sequence_end = frame
        c_j, c_o = contact_points(sk, (sk.index("LeftFoot"), sk.index("RightFoot")))
        # the take-in: a blend at rest into the take's first frame on its stance foot, then a run-in from rest
        n_w = 2 * min(int(round(RUN_IN_SECONDS * self.rate_hz / 2)), n_b // 6, n - 1)  # at most a third of it
        k = n_w // 2
        pts = place_points(pos, quat, c_j, c_o)  # (n, 4, 3) left heel, left toe, right heel, right toe
        ends = np.stack([np.argmin(pts[0, 2 * f : 2 * f + 2, 1]) + 2 * f for f in (0, 1)])  # each foot's lower point
        travel = np.linalg.norm(np.diff(pts[: max(k, 1) + 1, ends], axis=0), axis=-1).sum(axis=0)
        c = int(ends[int(np.argmin(travel))])  # the stance foot's lower point: the still one of the run-in
        foot = int(c_j[c])
        turn = yaw(_heading(last_q[foot]) - _heading(quat[0, foot]))  # the stance foot faces as in the last pose
        quat = quat_continuous(quat_mul(turn, quat), axis=0)
        hip = quat_rotate(turn, hip)
        last_pt = place_points(positions_from_globals(sk, last_q, root=last_hip), last_q, c_j, c_o)[c]
        hip += last_pt - (hip[0] + place_points(positions_from_globals(sk, quat[0]), quat[0], c_j, c_o)[c])
        local = quat_continuous(local_rotations(sk, quat), axis=0)
        self._take_turn = float(2 * np.arctan2(turn[2], turn[0]))
        self._take_shift = hip[0] - quat_rotate(turn, pos[0, root])
        self._take_offset = k
        if n_b:
            w = smoothstep(n_b - n_w)
            g_b, h_b = pinned_blend(sk, local_rotations(sk, last_q), local[0], w, foot, c_o[c], last_pt)
            parts_q.append(g_b)
            parts_h.append(h_b)
            q_w, h_w = run_in(local, hip, n_w)
            parts_q.append(global_rotations(sk, q_w))
            parts_h.append(h_w)
        quat, hip, local = quat[k:], hip[k:], local[k:]
        self._take_frames = n - k
        parts_q.append(quat)
        parts_h.append(hip)
        if self.loop and n_b:
            v1 = (hip[-1] - hip[-2]) / dt if len(hip) > 1 else np.zeros(3)
            wl1 = quat_to_rotvec(quat_mul(quat_conj(local[-2 if len(local) > 1 else -1]), local[-1])) / dt
            t = (np.arange(n_b) + 1) * dt  # dt .. T
            w = smoothstep(n_b)
            parts_q.append(velocity_blend(sk, local[-1], ident, wl1, n_b, dt, into=False))
            end_hip = hip[-1] + 0.5 * v1 * T
            end_hip[1] = t_hip[1]
            parts_h.append((hip[-1] + v1 * t[:, None]) * (1 - w[:, None]) + end_hip * w[:, None])
            self.cycle_shift = end_hip - t_hip
        else:
            self.cycle_shift = np.zeros(3)
        g = np.concatenate(parts_q)
        h = np.concatenate(parts_h)
        if self.noise.sway_deg > 0:
            g, h = self._sway(sk, g, h, self._sequence_end)
        return Take(sk, motion_from_pose(sk, g, h), self.frame_time, take.name or sk.name)

    def _sway(self, sk: Any, g: np.ndarray, h: np.ndarray, end: int) -> tuple[np.ndarray, np.ndarray]:
        """Postural sway over the calibration sequence (frames ``0..end``): the body turns about its feet."""

        rng = np.random.Generator(np.random.PCG64([self.seed, 23]))  # its own stream, like the magnetometer
        t = np.arange(end) / self.rate_hz
        rv = np.zeros((end, 3))
        for axis in (0, 2):
            for freq in (rng.uniform(0.12, 0.2), rng.uniform(0.2, 0.3)):
                rv[:, axis] += np.radians(self.noise.sway_deg) * 0.5 * np.sin(2 * np.pi * freq * t + rng.uniform(0, 2 * np.pi))
        r = quat_from_rotvec(rv)
        feet = [sk.index(n) for n in ("LeftFoot", "RightFoot")]
        g, h = g.copy(), h.copy()
        pivot = h[:end] + positions_from_globals(sk, g[:end], chain_matrix(sk))[:, feet].mean(axis=1)
        h[:end] = pivot + quat_rotate(r, h[:end] - pivot)
        g[:end] = quat_mul(r[:, None], g[:end])
        return g, h

    def readings(self, start: int, count: int) -> tuple[np.ndarray, np.ndarray]:
        """Noisy accel (g) and gyro (rad/s), (count, modules, 3), of the next ``count`` packets from ``start``.

        Draws from the generator: call it for consecutive ranges only (as :meth:`packets` does).
        """
        accel, gyro, _mag = self.readings_with_mag(start, count)
        return accel, gyro

    def readings_with_mag(self, start: int, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """:meth:`readings` plus the magnetometer (count, modules, 3) in uT, or None without one."""
        n = self.n_frames
        idx = (start + np.arange(count)) % n if self.loop else np.minimum(start + np.arange(count), n - 1)
        accel = self.ideal_accel[idx].copy()
        gyro = self.ideal_gyro[idx].copy()
        rng = self._rng
        m = len(self.module_ids)
        if self._sigma_walk > 0:
            walk = np.cumsum(rng.normal(0.0, self._sigma_walk, size=(count, m, 3)), axis=0)
            bias = self.gyro_bias + walk
            self.gyro_bias = bias[-1].copy()
        else:
            bias = np.broadcast_to(self.gyro_bias, gyro.shape)
        gyro += bias
        accel += self.accel_bias
        if self._sigma_gyro > 0:
            gyro += rng.normal(0.0, self._sigma_gyro, size=gyro.shape)
        if self._sigma_accel > 0:
            accel += rng.normal(0.0, self._sigma_accel, size=accel.shape)
        mag = None
        if self.ideal_mag is not None:
            mag = self.ideal_mag[idx].copy()
            if self.noise.mag_noise_ut > 0:
                mag += self._mag_rng.normal(0.0, self.noise.mag_noise_ut, size=mag.shape)
        return accel, gyro, mag

    def packets(self, count: int | None = None, chunk: int = 120) -> Iterator[SensorPacket]:
        """Packets with sequence 0, 1, ...: one cycle (``count`` None, not looping), forever when looping, or ``count``."""
        total = count if count is not None else (None if self.loop else self.n_frames)
        seq = 0
        ids = self.module_ids.tolist()
        while total is None or seq < total:
            k = chunk if total is None else min(chunk, total - seq)
            accel, gyro, mag = self.readings_with_mag(seq, k)
            for i in range(k):
                s = seq + i
                records = [SensorRecord(mid, accel[i, j], gyro[i, j], None if mag is None else mag[i, j]) for j, mid in enumerate(ids)]
                yield SensorPacket(1, self.hub_id, s & 0xFFFFFFFF, int(round(s * 1e6 / self.rate_hz)), records)
            seq += k
