"""The calibration sequence recorded for the sensor biases: a still T-pose, then further still poses.

:class:`PoseSequence` keeps the raw samples of the sequence and integrates the gyroscope from the end of the
T-pose; from the still holds it estimates each module's gyroscope bias, accelerometer bias and residual
magnetometer offset, and the rotation of each module into each pose.
"""

from __future__ import annotations

import numpy as np

from axisbridge.kinematics.rotations import quat_between, quat_conj, quat_from_rotvec, quat_mul, quat_rotate, quat_to_dcm
from axisbridge.solver.stillness import StillnessDetector

__all__ = ["PoseSequence", "accel_bias_from_pairs", "GRAVITY_REF_SECONDS"]

GRAVITY_REF_SECONDS = 0.25
"""The end of the T-pose (s) whose mean specific force is gravity's direction in module axes at the instant the gyroscope
integration of the poses starts from (:meth:`PoseSequence.pose_rotations`): short enough that a subject's sway
(0.1-0.3 Hz) has not moved the modules meanwhile, long enough to average the accelerometer's noise."""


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
    """Records the calibration sequence (T-pose, then further still poses) for the sensor biases and the pose rotations.

    Fed every fused sample (raw gyro rad/s, accel g, mag or NaN) while active. The T-pose is
    the first still run of ``tpose_samples``; after it, every still run of ``pose_samples``
    within ``window_seconds`` of the previous one is a calibration pose (the vendor's A / S
    poses, or any other still posture: only stillness and a change of attitude matter). Recording
    stops when no pose follows within ``window_seconds``, once more than ``max_poses`` poses were
    held, or ``max_seconds`` after the T-pose; while it waits for the T-pose it keeps the last
    ``max_seconds`` of samples. The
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
    def holding(self) -> bool:
        """True while a further pose's still run that was taken goes on (the next ``'pose'`` event is its end)."""
        return self._pose_run is not None

    @property
    def active(self) -> bool:
        """True until the recording stops (:meth:`finish`)."""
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
        self._record(gyro, accel, mag)
        run = self.detector.update(self.gyro[-1], self.accel[-1])
        if self.state == "tpose":
            return self._tpose_step(i, run)
        return self._pose_step(i, run)

    def _record(self, gyro: np.ndarray, accel: np.ndarray, mag: np.ndarray) -> None:
        """Buffer one sample and its integrated rotation; while waiting for the T-pose, keep at most ``max_seconds``."""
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

    def _tpose_step(self, i: int, run: int) -> str | None:
        """Sample ``i`` while waiting for the T-pose, ``run`` samples into a still run: 'tpose_end' when a still run
        of ``tpose_samples`` or more has just ended."""
        if run >= self.tpose_samples:
            self.t_run = (i - run + 1, i)
        elif self.t_run is not None:
            return "tpose_end"
        return None

    def _pose_step(self, i: int, run: int) -> str | None:
        """Sample ``i`` after the T-pose, ``run`` samples into a still run: 'pose' when a still run reaches
        ``pose_samples`` and again when it ends; stops the recording when no pose follows in time."""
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
        return np.asarray(np.mean(data[a:b], axis=0))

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
        return np.asarray(m / np.linalg.norm(m, axis=-1, keepdims=True))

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
        gives its direction more closely than the gyroscope's integration, whose residual bias tilts the rotation
        more the longer the sequence. The turn about the vertical is left to the gyroscope. ``gravity_seconds``
        None: the gyroscope's rotation alone.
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

    def gravity_residuals(self, accel_bias: np.ndarray) -> np.ndarray:
        """(poses, modules) per pose recorded so far, the angle (deg) between gravity as the accelerometer reads it
        in the pose and the T-pose's gravity (its last :data:`GRAVITY_REF_SECONDS`) turned into the pose by the
        gyroscope's integrated rotation (:meth:`_mean_rot`), both less ``accel_bias`` (g): how far the two sensors
        disagree on the pose's attitude, the angle :meth:`pose_rotations` corrects."""
        if not self.poses:
            return np.zeros((0, self.n))
        assert self.t_run is not None
        end = self.t_run[1]
        start = max(self.t_run[0], end - max(1, int(round(GRAVITY_REF_SECONDS / self.dt))) + 1)
        ref = self._mean(self.accel, (start, end), skip=0) - accel_bias
        out = []
        for run in self.poses:
            a = quat_rotate(self._mean_rot(run), self._mean(self.accel, run) - accel_bias)  # in the T-pose's module axes
            cos = np.einsum("ij,ij->i", a, ref) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(ref, axis=-1))
            out.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
        return np.asarray(out)

    def tpose_sway(self, edge_seconds: float = 0.25) -> np.ndarray:
        """(modules,) the angle (deg) each module's vertical turned by over the T-pose hold: between the mean
        specific force of its first and last ``edge_seconds``."""
        assert self.t_run is not None
        first, last = self.t_run
        start, end = max(first - self.offset, 0), last - self.offset + 1
        accel = np.asarray(self.accel[start:end])
        k = max(1, min(int(round(edge_seconds / self.dt)), len(accel) // 2))
        a0, a1 = accel[:k].mean(axis=0), accel[-k:].mean(axis=0)
        cos = np.einsum("ij,ij->i", a0, a1) / (np.linalg.norm(a0, axis=-1) * np.linalg.norm(a1, axis=-1))
        return np.asarray(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))

    def accel_bias(self) -> np.ndarray:
        """(modules, 3) bias estimate from the T-pose and the poses recorded so far."""
        assert self.t_run is not None
        return accel_bias_from_pairs(self._pairs(self.accel))

    def _pairs(self, data: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, float]]:
        """Every pair of still windows (T-pose, pose 1, pose 2, ...): mean readings, the gyro rotation between them, a weight.

        The weight falls with the square of the time between the two windows (1 up to 3 s apart, as consecutive
        poses are): a residual gyro bias turns the integrated rotation by an angle growing with that time, so
        close pairs count most.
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
