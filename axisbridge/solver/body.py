"""The body solver: sensor packets -> BVH values and calc frames of an avatar (docs/solver.md).

Per packet (one sample period of every module):

1. **fusion** (:mod:`.fusion`): one VQF filter per module, 9D where the
   records carry a magnetometer (unless ``use_mag`` is False), else 6D;
   module orientations in global BVH axes (Y up), heading arbitrary per
   module in 6D;
2. **calibration** (:mod:`.calibration`): a still T-pose gives, per module,
   the heading of its filter and its mounting on the segment
   (``q_segment = left * q_fused * right``); until the first calibration no
   frames come out. The still poses held after it (:mod:`.poses`) give each
   module's gyroscope and accelerometer bias and refine the calibration;
3. **segments**: the 17 sensored segments (``presets.SENSORED_BONES``) take
   their module's orientation; a joint between two sensored ones on a
   single chain is slerped between them by its place on the chain (Spine,
   Spine1, Spine2 at 1/4, 2/4, 3/4 from Hips to Spine3; Neck halfway from
   Spine3 to Head); every other joint (fingers) keeps the identity local
   rotation;
4. **BVH**: :func:`axisbridge.kinematics.fk.motion_from_pose` onto the
   avatar (offsets and channel layout from ``skeleton``), the hip from
   :class:`.stance.StanceTracker` (the contact point that is still stays pinned);
5. **calc**: X (N-E-D m, origin = the hip at the first solved frame), V
   (causal difference), Q (global BVH axes), contact (height and speed
   ramps of :func:`axisbridge.kinematics.calc_convert.feet_contact`), and A,
   W the raw readings of each sensored bone's module in module axes (g,
   rad/s), as the vendor writes them; bones without a module (Spine,
   Spine1, Spine2, Neck, fingers) get A = W = 0: there is no reading.

Lost packets (a gap in ``sequence``) are bridged by repeating the current
sample for the missing periods (zero-order hold on the rates, up to
``max_gap`` periods), so the gyro integration does not lose the rotation.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from axisbridge.errors import SkeletonMismatchError
from axisbridge.kinematics.axes import CM_PER_M, GRAVITY, GRAVITY_UP_CM_S2, bvh_to_ned
from axisbridge.kinematics.calc_convert import feet_contact, foot_joints
from axisbridge.kinematics.fk import chain_matrix, motion_from_pose, positions_from_globals  # the last two re-exported
from axisbridge.kinematics.rotations import quat_conj, quat_from_rotvec, quat_mul, quat_rotate, slerp
from axisbridge.model.calc import DEFAULT_CALC_FRAME_TIME, CalcData
from axisbridge.model.frame import Frame, FrameExtras
from axisbridge.model.presets import LEG_BONES, SENSORED_BONES, axis_neuron_skeleton, calc_bones_for
from axisbridge.model.skeleton import Skeleton
from axisbridge.protocols.sensor_packet import FLAG_CLOCK_RESET, SEGMENT_MODULES, SensorPacket, sequence_delta
from axisbridge.solver.calibration import Calibration
from axisbridge.solver.fusion import ModuleFusion
from axisbridge.solver.guide import CalibrationEvent, CalibrationGuide
from axisbridge.solver.poses import PoseSequence
from axisbridge.solver.stance import StanceTracker

__all__ = ["BodySolver", "SolvedPose", "SegmentPlan", "positions_from_globals", "chain_matrix", "segment_quats_from_globals"]

log = logging.getLogger(__name__)

TAU_MAG_BODY = 18.0
"""Magnetometer time constant (s) of the modules above the legs (pelvis, trunk, head, arms): how slowly their heading
follows the magnetometer (:class:`~axisbridge.solver.fusion.ModuleFusion`, ``tau_mag``; VQF's default is 9 s)."""

TAU_MAG_LEGS = 20.0
"""Magnetometer time constant (s) of the thigh, shank and foot modules.

The field is most disturbed near the floor (reinforcement steel), and a walking subject carries the leg modules
through it; a longer constant averages a disturbance over more of the path, at the cost of about (residual vertical
gyro bias x 20 s) of heading.
"""

MAG_GATE_DEG_LEGS = 10.0
"""How far (deg) a thigh, shank or foot module's vertical may be from its calibration attitude for its magnetometer to
be fused (:class:`~axisbridge.solver.fusion.ModuleFusion`, ``mag_gate_deg``). The residual hard and soft iron turn the
magnetic heading by an amount that depends on the attitude; the calibration absorbs the T-pose's, and the stance leg
passes near that attitude every step. The other modules fuse every sample.
"""

_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])

_NO_READING = np.full(3, np.nan)
"""The magnetometer row of a record that carries none."""

MISSING_MODULE_WARN_S = 5.0
"""While some of the 17 modules has never reported, the solver publishes nothing; it says which every this many seconds."""

SILENT_MODULE_WARN_S = 1.0
"""A module that has reported and then sends nothing for this long (s) is warned about (counter ``silent_modules``)."""


RIDES_ON: dict[str, str] = {"LeftShoulder": "Spine3", "RightShoulder": "Spine3"}
"""Sensored segments whose module's yaw on the segment is read against another's in the side lean: the shoulders ride
on the back there, but reach with the arms in the squat (:meth:`~axisbridge.solver.calibration.Calibration.calibrate`)."""


@dataclass(frozen=True)
class SegmentPlan:
    """How every joint of a skeleton gets its global rotation from the sensored segments."""

    sensor_joints: np.ndarray  # (modules,) joint index of each module's segment
    slerp_joints: np.ndarray  # joints interpolated between two sensored joints
    slerp_from: np.ndarray
    slerp_to: np.ndarray
    slerp_frac: np.ndarray
    inherit_joints: np.ndarray  # joints with the identity local rotation: the global of ...
    inherit_from: np.ndarray  # ... their nearest ancestor that is sensored, interpolated or the root

    @classmethod
    def build(cls, skeleton: Skeleton, bones: Sequence[str]) -> SegmentPlan:
        """The plan for ``skeleton`` with a module on each of ``bones`` (see the module docstring, step 3).

        Raises:
            SkeletonMismatchError: the skeleton has no joint for one of ``bones``.
        """
        missing = [b for b in bones if b not in skeleton.joints]
        if missing:
            raise SkeletonMismatchError(
                f"skeleton {skeleton.name or 'unnamed'!r} has no joint for the sensored segment(s) {', '.join(missing)}; "
                f"the sensor solver needs the Axis Neuron body names ({', '.join(SENSORED_BONES)})"
            )
        sensor = [skeleton.index(b) for b in bones]
        sensored = set(sensor)
        children = skeleton.children
        s_j, s_a, s_d, s_f = [], [], [], []
        inherit: list[int] = []
        for j in range(skeleton.n_joints):
            if j in sensored:
                continue
            up, a = 1, skeleton.parents[j]
            while a >= 0 and a not in sensored:
                a, up = skeleton.parents[a], up + 1
            down, d = 1, -1
            cur = j
            while len(children[cur]) == 1:
                cur = children[cur][0]
                if cur in sensored:
                    d = cur
                    break
                down += 1
            if a >= 0 and d >= 0:
                s_j.append(j)
                s_a.append(a)
                s_d.append(d)
                s_f.append(up / (up + down))
            elif skeleton.parents[j] >= 0:
                inherit.append(j)
        inherited = set(inherit)
        source = []
        for j in inherit:
            a = skeleton.parents[j]
            while a in inherited:
                a = skeleton.parents[a]
            source.append(a)
        return cls(
            np.array(sensor, dtype=np.intp),
            np.array(s_j, dtype=np.intp),
            np.array(s_a, dtype=np.intp),
            np.array(s_d, dtype=np.intp),
            np.array(s_f),
            np.array(inherit, dtype=np.intp),
            np.array(source, dtype=np.intp),
        )

    def globals_from_segments(self, segment_quats: np.ndarray, n_joints: int, root_quat: np.ndarray | None = None) -> np.ndarray:
        """(joints, 4) global rotations from the (modules, 4) segment orientations."""
        g = np.empty((n_joints, 4))
        g[:] = _IDENTITY
        g[self.sensor_joints] = segment_quats
        if self.slerp_joints.size:
            g[self.slerp_joints] = slerp(g[self.slerp_from], g[self.slerp_to], self.slerp_frac)
        if self.inherit_joints.size:
            g[self.inherit_joints] = g[self.inherit_from]
        return g


@dataclass(slots=True, eq=False)
class SolvedPose:
    """One solved sample: what :meth:`BodySolver.solve` returns.

    Attributes:
        sequence: packet sequence number.
        t: hub time in seconds.
        segments: (modules, 4) sensored segment orientations, global BVH axes.
        globals: (joints, 4) every joint's global rotation.
        positions: (joints, 3) joint positions, cm, global BVH axes.
        values: (channels,) BVH MOTION values.
        calc: one-frame calc data.
        stance: 'left' or 'right'.
    """

    sequence: int
    t: float
    segments: np.ndarray
    globals: np.ndarray
    positions: np.ndarray
    values: np.ndarray
    calc: CalcData
    stance: str


class BodySolver:
    """Sensor packets in, frames of one actor out (see the module docstring).

    Args:
        skeleton: the avatar (default: the Axis Neuron template, 59 joints).
        frame_time: the hub's sample period in seconds (1/120).
        calibrate_seconds: still T-pose time that triggers a calibration.
        facing_deg: the subject's facing in the T-pose, degrees about the
            vertical from the avatar's rest facing (+Z).
        actor: actor name of the frames.
        max_gap: at most this many lost periods are bridged by repetition.
        hip_xz: world X, Z (cm) of the hip at the first solved frame.
        compensate: remove the solved pose's low-frequency linear acceleration from
            the accelerometer before fusion, in the module's axes of the sample fused (keeps the vertical true
            while walking a curve, and while a module turns fast).
        use_mag: fuse the magnetometer of modules whose records carry one (9D); False: 6D only.
        multi_pose: use the still poses held after the T-pose (A, S, side lean, quarter turn) to estimate
            each module's sensor biases and refine the calibration (:class:`.poses.PoseSequence`).
    """

    def __init__(
        self,
        skeleton: Skeleton | None = None,
        frame_time: float = DEFAULT_CALC_FRAME_TIME,
        calibrate_seconds: float = 2.0,
        facing_deg: float = 0.0,
        actor: str = "sensors",
        max_gap: int = 12,
        hip_xz: tuple[float, float] = (0.0, 0.0),
        compensate: bool = True,
        use_mag: bool = True,
        multi_pose: bool = True,
    ) -> None:
        self.skeleton = skeleton if skeleton is not None else axis_neuron_skeleton(name=actor)
        self.frame_time = float(frame_time)
        self.actor = actor
        self.bones: tuple[str, ...] = SENSORED_BONES
        self.module_ids = np.array([SEGMENT_MODULES[b] for b in self.bones], dtype=np.intp)
        self._slot = {int(m): k for k, m in enumerate(self.module_ids)}
        self.plan = SegmentPlan.build(self.skeleton, self.bones)
        self._chain = chain_matrix(self.skeleton)
        feet = foot_joints(self.skeleton)
        if feet is None:
            raise SkeletonMismatchError(
                f"skeleton {self.skeleton.name or 'unnamed'!r} has no LeftFoot / RightFoot: the hip cannot follow the feet"
            )
        self.feet = feet
        names = (self.skeleton.joints[feet[0]], self.skeleton.joints[feet[1]])
        if not all(n in self.bones for n in names):
            raise SkeletonMismatchError(f"the foot joints {names} carry no sensor module")
        self._hip_module = self.bones.index("Hips")  # the pelvis module: its accelerometer helps the stance tracker
        self.calc_bones = calc_bones_for(self.skeleton)
        self._calc_idx = np.array([self.skeleton.index(b) for b in self.calc_bones], dtype=np.intp)
        bone_pos = {b: i for i, b in enumerate(self.calc_bones)}
        self._calc_sensor = np.array([bone_pos[b] for b in self.bones], dtype=np.intp)
        self.use_mag = use_mag
        leg = [b in LEG_BONES for b in self.bones]
        self.fusion = ModuleFusion(
            len(self.bones),
            self.frame_time,
            use_mag=use_mag,
            tau_mag=np.where(leg, TAU_MAG_LEGS, TAU_MAG_BODY),
            mag_gate_deg=np.where(leg, MAG_GATE_DEG_LEGS, np.inf),
        )
        rides_on = [self.bones.index(RIDES_ON[b]) if b in RIDES_ON else -1 for b in self.bones]
        self.calibration = Calibration(
            len(self.bones), self.frame_time, calibrate_seconds, facing_deg, floor_modules=leg, rides_on=rides_on
        )
        self.multi_pose = multi_pose
        self.sequence = PoseSequence(len(self.bones), self.frame_time, self.calibration.needed)
        seq = self.sequence
        self.guide = CalibrationGuide(
            self.frame_time, self.calibration.needed, seq.pose_samples, multi_pose, window_s=seq.window_samples * self.frame_time
        )
        """The calibration steps as they happen (:mod:`.guide`): :meth:`calibration_events` hands them on."""
        self.accel_bias = np.zeros((len(self.bones), 3))
        self.mag_offset = np.zeros((len(self.bones), 3))
        self.stance = StanceTracker(self.skeleton, feet)
        self.stance.reset(hip_xz)
        self.max_gap = max_gap
        self.compensate = compensate
        self._comp_k = max(1, int(round(0.125 / self.frame_time)))
        self._pos_buf = np.zeros((3 * self._comp_k + 1, len(self.bones), 3))  # module positions at t, t-1, ..., t-3k
        self._buf_i = 0
        self._comp: np.ndarray | None = None
        n = len(self.bones)
        self._accel = np.full((n, 3), np.nan)
        self._gyro = np.full((n, 3), np.nan)
        self._mag = np.full((n, 3), np.nan)
        self._seen = np.zeros(n, dtype=bool)
        self._waiting = 0  # packets while some module has not reported yet
        self._absent = np.zeros(n, dtype=np.int64)  # per module: packets in a row without its record (once it has reported)
        self._silent = np.zeros(n, dtype=bool)  # per module: absent for SILENT_MODULE_WARN_S, warned
        self._warn_every = max(1, int(round(MISSING_MODULE_WARN_S / self.frame_time)))  # packets
        self._silent_after = max(1, int(round(SILENT_MODULE_WARN_S / self.frame_time)))  # packets
        self._last_seq: int | None = None
        self._origin: np.ndarray | None = None
        self._prev_X: np.ndarray | None = None
        self._prev_Q: np.ndarray | None = None
        self._prev_points: np.ndarray | None = None
        self.epoch = 0
        """The solved stream's continuity counter (``Frame.epoch``): +1 at a clock reset, a gap not bridged, a new calibration."""
        self.counters: dict[str, int] = {
            "packets": 0,
            "solved": 0,
            "calibrations": 0,
            "unknown_modules": 0,
            "missing_records": 0,
            "bridged_periods": 0,
            "clock_resets": 0,
            "calibration_poses": 0,
            "silent_modules": 0,
        }

    # ------------------------------------------------------------------ state
    @property
    def calibrated(self) -> bool:
        """True once a T-pose calibration has been taken (frames are published from then on)."""
        return self.calibration.calibrated

    @property
    def state(self) -> str:
        """'waiting' (not every module seen), 'calibrating' (waiting for a still T-pose) or 'tracking'."""
        if not self.calibration.calibrated:
            return "calibrating" if bool(np.all(self._seen)) else "waiting"
        return "tracking"

    def recalibrate(self) -> None:
        """Take a new calibration at the next still T-pose (``calibrate_seconds``); tracking continues meanwhile."""
        self.calibration.recalibrate()
        self.sequence.reset()
        if self.guide.state != "waiting":
            self.guide.start()

    def calibration_events(self) -> list[CalibrationEvent]:
        """The calibration steps since the last call, oldest first (:class:`~axisbridge.solver.guide.CalibrationEvent`)."""
        return self.guide.drain()

    def stats(self) -> dict[str, Any]:
        """The solver's state, its counters, the modules seen, the leg modules whose heading came from the calibration
        poses and the modules whose field the fusion currently takes for a disturbance (0 until calibrated: the
        field at the calibration is the reference a disturbance is told against)."""
        out: dict[str, Any] = {
            "solver": self.state,
            **self.counters,
            "modules_seen": int(self._seen.sum()),
            "legs_heading_from_poses": int(self.calibration.heading_from_poses.sum()),
            "mag_disturbed": int(self.fusion.field_disturbed().sum()) if self.calibration.calibrated else 0,
            "calibration": self.guide.progress(),
        }
        return out

    # ------------------------------------------------------------------ input
    def _read(self, packet: SensorPacket) -> np.ndarray:
        """Copy the packet's records into the per-module arrays; returns the presence mask."""
        present = np.zeros(len(self.bones), dtype=bool)
        records = packet.records
        slot = self._slot
        found = [slot.get(r.module_id, -1) for r in records]
        if -1 in found or len(set(found)) < len(found):  # unknown modules are counted; a module twice: its last record
            last: dict[int, int] = {}
            for i, k in enumerate(found):
                if k < 0:
                    self.counters["unknown_modules"] += 1
                else:
                    last[k] = i
            records = [records[i] for i in sorted(last.values())]
            found = [slot[r.module_id] for r in records]
        if records:
            self._accel[found] = np.array([r.accel for r in records], dtype=np.float64).reshape(-1, 3)
            self._gyro[found] = np.array([r.gyro for r in records], dtype=np.float64).reshape(-1, 3)
            self._mag[found] = np.array([_NO_READING if r.mag is None else r.mag for r in records], dtype=np.float64).reshape(-1, 3)
            present[found] = True
        lost = ~present & self._seen
        missing = int(np.count_nonzero(lost))
        if missing:
            self.counters["missing_records"] += missing
        self._seen |= present
        self._absent = (self._absent + 1) * lost  # packets in a row without a record; 0 once one came
        if missing or self._silent.any():
            self._tell_silent()
        return present

    def _tell_silent(self) -> None:
        """Warn once when a module that reported stops for :data:`SILENT_MODULE_WARN_S`, and when it is back."""
        silent = self._absent >= self._silent_after
        for k in np.flatnonzero(silent & ~self._silent):
            self.counters["silent_modules"] += 1
            log.warning(
                "%s: module %d (%s) has sent nothing for %.0f s; its segment holds its last orientation",
                self.actor,
                self.module_ids[k],
                self.bones[k],
                SILENT_MODULE_WARN_S,
            )
        for k in np.flatnonzero(self._silent & (self._absent == 0)):
            log.warning("%s: module %d (%s) reports again", self.actor, self.module_ids[k], self.bones[k])
        self._silent = silent

    def solve(self, packet: SensorPacket) -> SolvedPose | None:
        """Fuse one packet; the solved pose once calibrated, else None.

        The steps, each a method: read the packet's records (:meth:`_read`), wait until every module has
        reported (:meth:`_wait_for_modules`), bridge lost packets (:meth:`_bridge`), fuse the sample and record
        the calibration sequence (:meth:`_fuse`), act on the sequence's events (:meth:`_sequence_event`),
        calibrate at a still T-pose (:meth:`_calibrate_when_still`), then solve the pose and its calc frame
        (:meth:`_track`).
        """
        self.counters["packets"] += 1
        present = self._read(packet)
        if not self._seen.all():
            self._wait_for_modules(packet.sequence)
            return None
        if self.guide.state == "waiting":
            self.guide.start()
        repeats, periods = self._bridge(packet)
        recording = self.sequence.active
        q_fused, event = self._fuse(present, repeats)
        q_fused = self._sequence_event(event, q_fused)
        self._calibrate_when_still(q_fused)
        self._follow_holds(recording)
        if not self.calibration.calibrated:
            return None
        return self._track(packet, q_fused, periods)

    def _wait_for_modules(self, sequence: int) -> None:
        """A packet before every module has reported: nothing is solved; every :data:`MISSING_MODULE_WARN_S` the
        modules still missing are named."""
        self._last_seq = sequence
        self._waiting += 1
        if self._waiting % self._warn_every == 0:
            missing = ", ".join(f"{self.module_ids[k]} ({self.bones[k]})" for k in np.flatnonzero(~self._seen))
            log.warning(
                "%s: no frames yet: waiting for %d of the %d modules, which no packet has carried in %.0f s: %s "
                "(unplugged, a flat battery, or another module id?)",
                self.actor,
                int((~self._seen).sum()),
                len(self.bones),
                self._waiting * self.frame_time,
                missing,
            )

    def _bridge(self, packet: SensorPacket) -> tuple[int, int]:
        """The packet's place in the stream: ``(repeats, periods)``.

        ``repeats``: how many times its sample is fused, 1 plus the periods lost since the previous packet when
        there are at most ``max_gap`` (zero-order hold, counted in ``bridged_periods``). ``periods``: the sample
        periods since the previous packet (the stance tracker's time step). A clock reset, a longer gap or a
        sequence number that went back breaks the solved stream (:meth:`_break`) instead.
        """
        repeats = 1
        periods = 1
        if packet.flags & FLAG_CLOCK_RESET:
            self.counters["clock_resets"] += 1
            self._break()
        elif self._last_seq is not None:
            gap = sequence_delta(self._last_seq, packet.sequence)
            if 0 < gap <= self.max_gap:
                repeats += gap
                self.counters["bridged_periods"] += gap
            elif gap != 0:
                self._break()
            periods += max(0, gap)
        self._last_seq = packet.sequence
        return repeats, periods

    def _fuse(self, present: np.ndarray, repeats: int) -> tuple[np.ndarray, str | None]:
        """Fuse the current sample ``repeats`` times and record it in the calibration sequence while that is active.

        The accelerometer is fused less its bias estimate and the solved pose's linear acceleration
        (:meth:`_compensation`, turned into the module's axes of now: :meth:`_compensation_now`), the
        magnetometer (9D) less its residual offset; the sequence records the raw
        readings. Returns the (modules, 4) fused orientations (global BVH axes, heading per module) and the
        sequence's last event (:meth:`~axisbridge.solver.poses.PoseSequence.append`), or None.
        """
        gyro, accel = self._gyro, self._accel
        fuse_accel = accel - self.accel_bias
        if self._comp is not None:
            fuse_accel -= self._compensation_now(gyro, repeats)
        fuse_mag = self._mag - self.mag_offset if self.use_mag else None
        seq = self.sequence
        event = None
        for _ in range(repeats):
            q_fused = self.fusion.update(gyro, fuse_accel, fuse_mag, present=present)
            if seq.active:
                event = seq.append(gyro, accel, self._mag) or event
        return q_fused, event

    def _sequence_event(self, event: str | None, q_fused: np.ndarray) -> np.ndarray:
        """Act on the calibration sequence's event; returns the fused orientations, re-estimated after a pose.

        ``'tpose_end'``: the gyroscope bias from the T-pose goes to the fusion, and the sequence goes on recording
        the further poses (``multi_pose``) or stops. ``'pose'``: a further pose was held: the calibration is refined
        (:meth:`_refine`) and the solved stream breaks, since the refined calibration may turn the pose.
        """
        seq = self.sequence
        if event == "tpose_end":
            bias = seq.gyro_bias()
            self.fusion.set_bias(bias)
            if self.calibration.calibrated and self.guide.pose == 1:
                self.guide.tpose_result(float(seq.tpose_sway().max()), float(np.degrees(np.abs(bias).max())))
            if self.multi_pose:
                seq.start_poses(bias)
            else:
                seq.finish()
        elif event == "pose":
            taken = seq.holding
            if taken:
                self.guide.taken()
            q_fused = self._refine()
            if not taken:
                q_fused = self._judge_pose(q_fused)
            self.stance.settle()
            self._break()
        return q_fused

    def _judge_pose(self, q_fused: np.ndarray) -> np.ndarray:
        """A further pose's hold ended and refined the calibration: its result for the guide, from its gravity
        residual (:meth:`~axisbridge.solver.poses.PoseSequence.gravity_residuals`); a pose over the guide's limit
        is dropped and the calibration refined without it. Returns the fused orientations."""
        seq = self.sequence
        residual = seq.gravity_residuals(self.accel_bias)[-1]
        kept = self.guide.pose_result(
            float(residual.max()),
            float(np.median(residual)),
            float(np.degrees(np.abs(self.fusion.bias()).max())),
            1e3 * float(np.abs(self.accel_bias).max()),
        )
        if kept:
            return q_fused
        seq.poses.pop()
        return self._refine()

    def _follow_holds(self, recording: bool) -> None:
        """Tell the guide the still run of the pose it waits for (the calibration's for the T-pose, the sequence's
        after it) and the end of the sequence (``recording``: it was active before this packet)."""
        guide, seq = self.guide, self.sequence
        if guide.state != "calibrating":
            return
        if guide.pose == 1:
            if self.calibration.pending:
                guide.still(self.calibration.detector.run)
        elif seq.state == "poses":
            guide.still(seq.detector.run)
        if recording and not seq.active and self.calibration.calibrated:
            guide.done("timeout", 1 + len(seq.poses))

    def _calibrate_when_still(self, q_fused: np.ndarray) -> None:
        """Take the T-pose calibration from ``q_fused`` while the subject holds still for it (:meth:`.Calibration.observe`).

        The first still sample of a pending calibration also breaks the solved stream, gives the fusion the room's
        field as its reference (:meth:`~axisbridge.solver.fusion.ModuleFusion.accept_field`) and is counted; the
        still samples after it retake the calibration, so that the one in force is from the last still instant.
        """
        cal = self.calibration
        first = cal.pending
        if not cal.observe(self._gyro, self._accel):
            return
        cal.calibrate(q_fused, self.fusion.nine_d)
        self.stance.settle()
        self.fusion.set_attitude(q_fused)
        self.fusion.settle(False)
        if first:
            self._break()
            self.fusion.accept_field()
            self.counters["calibrations"] += 1
            self.guide.taken()
            log.info("%s: calibrated from a still T-pose (calibration %d)", self.actor, self.counters["calibrations"])

    def _track(self, packet: SensorPacket, q_fused: np.ndarray, periods: int) -> SolvedPose:
        """The solved pose of the calibrated fused orientations ``q_fused``, ``periods`` sample periods after the
        previous packet; updates the acceleration compensation from it (``compensate``)."""
        cal = self.calibration
        modules = quat_mul(cal.left, q_fused)  # the modules' orientations in global BVH axes
        segments = quat_mul(modules, cal.right)  # = cal.segment_quats(q_fused), sharing the left product
        pose = self._pose(packet, segments, modules[self._hip_module], periods * self.frame_time)
        if self.compensate:
            self._compensation(pose.positions[self.plan.sensor_joints], modules)
        return pose

    def _refine(self) -> np.ndarray:
        """A calibration pose was held: estimate the accelerometer bias, re-run the fusion, recalibrate."""
        seq = self.sequence
        assert seq.t_run is not None
        bias = seq.accel_bias() if seq.poses else np.zeros_like(self.accel_bias)
        start, end = seq.t_run
        gyro, accel, mag = seq.samples(start)
        hard = seq.mag_offset() if self.use_mag else None
        if hard is not None:
            self.mag_offset = hard
        self.fusion.set_bias(seq.gyro_bias())  # from the T-pose and every pose held so far
        q_cal = self.fusion.replay(gyro, accel - bias, (mag - self.mag_offset) if self.use_mag else None, end - start + 1)
        cal = self.calibration
        cal.calibrate(q_cal, self.fusion.nine_d, seq.pose_rotations(bias))
        self.fusion.turn_heading(cal.heading_turn, cal.heading_from_poses)
        self.fusion.set_attitude(q_cal)
        self.fusion.accept_field()
        self.accel_bias = bias
        self.counters["calibration_poses"] = len(seq.poses)
        turned = int(cal.heading_from_poses.sum())
        log.info(
            "%s: calibration refined with %d further pose(s); accelerometer bias up to %.0f mg; facing from %s%s",
            self.actor,
            len(seq.poses),
            1e3 * float(np.abs(bias).max()),
            f"{cal.facing_from_poses} rotation axes" if cal.facing_from_poses else "the modules' mean",
            f"; {turned} leg module(s)' magnetic heading set from the poses (up to "
            f"{np.degrees(np.abs(cal.heading_turn).max()):.1f} deg off at the calibration spot)"
            if turned
            else "",
        )
        return self.fusion.quats()

    def _compensation(self, module_pos_cm: np.ndarray, module_quats: np.ndarray) -> None:
        """Update the low-frequency linear acceleration of each module (g, module axes) removed from its
        accelerometer before fusion, from the solved module positions ``module_pos_cm`` (cm, global BVH axes) and
        orientations ``module_quats``.

        The second difference over ``k`` frames (0.125 s), ``a[t-k] = (p[t] - 2 p[t-k] + p[t-2k]) / (k dt)^2``,
        is the acceleration ``k`` frames ago; it is carried forward over that lag by a straight line through the
        one ``k`` frames before it, ``2 a[t-k] - a[t-2k]``. It removes the sustained centripetal and start / stop
        accelerations, and most of the gait's, that would otherwise tilt the fused vertical.
        """
        k = self._comp_k
        buf = self._pos_buf
        n = buf.shape[0]
        buf[self._buf_i % n] = module_pos_cm
        self._buf_i += 1
        if self._buf_i < 2 * k + 1:
            return
        p = [buf[(self._buf_i - 1 - j * k) % n] for j in range(4)]  # p[t], p[t-k], p[t-2k], p[t-3k] (the last once seen)
        diff = p[0] - 2 * p[1] + p[2]  # a[t-k] (k dt)^2
        if self._buf_i >= n:
            diff = 2 * diff - (p[1] - 2 * p[2] + p[3])  # carried forward: 2 a[t-k] - a[t-2k]
        self._comp = quat_rotate(quat_conj(module_quats), diff / (CM_PER_M * (k * self.frame_time) ** 2) / GRAVITY)

    def _compensation_now(self, gyro: np.ndarray, repeats: int) -> np.ndarray:
        """(modules, 3) the compensation (g) in each module's axes now: the one of the last solved pose
        (:meth:`_compensation`) turned by the gyroscope's rotation over the ``repeats`` sample periods since.

        The acceleration is predicted in the world; expressed in the axes the module had at the last pose, it would
        be off by the module's turn over one period, which at the 1000 deg/s of a swinging hand is 8 deg of a
        several-g vector, a tilt the fusion's inclination correction would follow.
        """
        assert self._comp is not None
        turn = quat_from_rotvec(gyro * (repeats * self.frame_time))  # module axes at the last pose -> now
        return quat_rotate(quat_conj(turn), self._comp)

    def _pose(self, packet: SensorPacket, segments: np.ndarray, hip_module: np.ndarray, dt: float) -> SolvedPose:
        """The solved pose of the (17, 4) sensored segment orientations ``segments`` (global BVH axes).

        ``hip_module`` (4,) is the pelvis module's orientation (global BVH axes): it turns that module's
        accelerometer into the hip's acceleration for the stance tracker (the module's acceleration taken as the
        hip joint's: no lever arm). ``dt`` is the time (s) since the previous packet.
        """
        sk = self.skeleton
        g = self.plan.globals_from_segments(segments, sk.n_joints)
        rel = positions_from_globals(sk, g, self._chain)
        k = self._hip_module
        hip_accel = hip_gyro = None  # a pelvis module that missed this packet holds its last reading: no prediction from it
        if self._absent[k] == 0:
            hip_accel = quat_rotate(hip_module, self._accel[k] - self.accel_bias[k]) * (GRAVITY * CM_PER_M) - GRAVITY_UP_CM_S2
            hip_gyro = self._gyro[k]
        hip = self.stance.update(rel, g, dt, hip_accel, hip_gyro)
        pos = rel + hip
        values = motion_from_pose(sk, g[None], hip[None])[0]
        calc = self._calc(pos, g, self.stance.points_rel + hip, dt)
        self.counters["solved"] += 1
        return SolvedPose(packet.sequence, packet.timestamp_us * 1e-6, segments, g, pos, values, calc, self.stance.stance)

    def _break(self) -> None:
        """A break in the solved stream: the next frame starts new derivatives and a new epoch."""
        self.epoch += 1
        self._prev_X = self._prev_Q = self._prev_points = None

    def _calc(self, pos: np.ndarray, g: np.ndarray, contact_cm: np.ndarray, dt: float) -> CalcData:
        """The calc frame of world joint positions ``pos`` (cm), global rotations ``g`` and the (4, 3) world contact
        points ``contact_cm`` (the stance tracker's, left heel, left toe, right heel, right toe), ``dt`` s after the
        previous frame."""
        idx = self._calc_idx
        n = idx.size
        if self._origin is None:
            self._origin = pos[self.skeleton.parents.index(-1)].copy()
        X = bvh_to_ned(pos[idx] - self._origin)
        V = np.zeros_like(X) if self._prev_X is None else (X - self._prev_X) / dt
        Q = g[idx]  # a copy: signed in place, the hemisphere of the previous frame's (of s >= 0 on the first)
        flip = np.add.reduce(Q * self._prev_Q, axis=-1, keepdims=True) < 0 if self._prev_Q is not None else Q[:, :1] < 0
        np.negative(Q, out=Q, where=flip)
        A = np.zeros((n, 3))
        W = np.zeros((n, 3))
        A[self._calc_sensor] = self._accel
        W[self._calc_sensor] = self._gyro
        points = contact_cm / CM_PER_M  # m
        if self._prev_points is None:
            speeds = np.zeros(4)
        else:
            step = points - self._prev_points
            speeds = np.sqrt(np.add.reduce(step * step, axis=-1)) / dt
        contact = feet_contact(contact_cm[None, :, 1], speeds[None], self.stance.floor_cm)
        self._prev_X, self._prev_Q, self._prev_points = X, Q, points
        return CalcData(
            self.calc_bones, X[None], V[None], Q[None], A[None], W[None], contact, self.frame_time, [], self.actor, self._origin
        )

    def push(self, packet: SensorPacket, stamp_ns: int | None = None) -> Frame | None:
        """One packet in; a hub :class:`Frame` (values and calc filled) once calibrated, else None.

        ``Frame.frame`` is the packet's sequence number, ``Frame.t`` the hub
        clock in seconds; ``Frame.raw["sensors"]`` carries the module ids,
        their raw readings and the stance foot.
        """
        stamp = time.time_ns() if stamp_ns is None else stamp_ns
        pose = self.solve(packet)
        if pose is None:
            return None
        raw: FrameExtras = {
            "sensors": {
                "modules": self.module_ids.tolist(),
                "accel": self._accel.copy(),
                "gyro": self._gyro.copy(),
                "stance": pose.stance,
                "hub_id": packet.hub_id,
            }
        }
        return Frame(self.actor, self.skeleton, pose.sequence, pose.t, stamp, pose.values, pose.calc, raw, self.frame_time, self.epoch)


def segment_quats_from_globals(skeleton: Skeleton, global_quats: np.ndarray, bones: Sequence[str] = SENSORED_BONES) -> np.ndarray:
    """(..., modules, 4) the sensored segments' rows of (..., joints, 4) global rotations."""
    idx = [skeleton.index(b) for b in bones]
    return np.asarray(global_quats)[..., idx, :]
