"""Orientation fusion per sensor module with VQF (Laidig & Seel, Information Fusion 2023).

One :class:`vqf.VQF` filter (C++) per module, fed one sample at a time in the
module's own axes (SPEC section 1: X the button, Y the USB port, Z down
through the LED face): gyroscope in rad/s, accelerometer converted from g to
m/s^2 (specific force, gravity included: about +9.81 m/s^2 along the axis
pointing up at rest), magnetometer (any unit) when the packets carry one.

Frames and conventions:

* VQF returns the rotation from the module axes to its earth frame E, whose
  z axis points up. With a magnetometer (9D) E is East-North-Up. Without one
  (6D, the default here) the heading of E is *arbitrary per module*: VQF
  starts from the identity and only corrects inclination, so E's heading is
  whatever the module's own heading was at start-up.
* :data:`EARTH_TO_BVH` re-expresses E in global BVH axes (X north, Y up,
  Z east): ``x_E`` (east) -> BVH Z, ``y_E`` (north) -> BVH X, ``z_E`` (up)
  -> BVH Y. So ``q_bvh = EARTH_TO_BVH * q_vqf``
  is the module orientation in BVH axes, exact in 9D, and exact up to a
  heading rotation about BVH Y per module in 6D. That heading is fixed by
  the T-pose calibration (:mod:`axisbridge.solver.calibration`).
* The gyroscope bias: VQF's own estimate at rest is switched off. It takes
  the low-passed rate of a sensor lying still as the bias, but a person
  standing still sways (0.1-0.3 Hz, a few tenths of a degree), and that
  rate is not bias. The body solver instead estimates each module's bias
  from the still calibration holds
  (:meth:`axisbridge.solver.poses.PoseSequence.gyro_bias`: the mean rate
  less the tilt the accelerometer saw over each hold) and sets it
  (:meth:`ModuleFusion.set_bias`); VQF's estimate in motion (the axes that
  are horizontal at the time) refines it from there.

* The magnetometer near the calibration attitude only (``mag_gate_deg``, the
  body solver's leg modules): a module's residual hard and soft iron turn its
  magnetic heading by an amount that depends on its attitude. The
  calibration absorbs the amount of the T-pose attitude; a walking leg swings
  through others, and a filter fusing every sample settles on their mean, so
  its stance heading errs by the difference. So a gated module fuses the
  magnetometer only while its vertical (the earth's up in module axes) is
  within ``mag_gate_deg`` of the one it had at the calibration
  (:meth:`ModuleFusion.set_attitude`) and follows the gyroscope between (the
  stance leg passes near it every step). A module kept away from it for
  :data:`MAG_GATE_GAP_S` (a subject who sits or crouches) fuses every sample
  again until it comes back.

* The field at the calibration is VQF's undisturbed reference (:meth:`ModuleFusion.accept_field`).
  VQF flags every field as a disturbance until it has a reference (its norm and dip), and it
  takes the first one only from 5 s of samples turning faster than 20 deg/s, which a subject
  holding still poses never does and a pelvis or head walking in a line seldom does; until then
  it fuses every field at half gain, disturbed or not, and rejects none. The field the modules
  read while the subject holds the T-pose is the room's, so the calibration gives it to VQF as
  the reference. From then on a field whose norm is 10 % off it or whose dip is 10 deg off (a
  steel cabinet, a magnet) is not fused for up to 60 s (VQF's defaults), and an undisturbed
  field is fused at full gain.

* A module's heading set from the calibration (:meth:`ModuleFusion.turn_heading`): in 9D the
  floor's field at the calibration spot turns a leg module's magnetic heading by several
  degrees, and the field along the path averages it out; the calibration gives such a module its
  heading from the body's geometry instead (:mod:`axisbridge.solver.calibration`), and the fusion
  turns VQF's heading correction to it and ends VQF's start-up average, so that the magnetometer
  corrects it only through ``tau_mag`` from there.

Until :meth:`ModuleFusion.settle` is switched off the accelerometer time
constant is short (``tau_acc_settle``) so the inclination converges within
the first second of the calibration pose; afterwards VQF's default (3 s)
rejects the accelerations of movement.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from axisbridge.errors import SkeletonMismatchError
from axisbridge.kinematics.axes import GRAVITY
from axisbridge.kinematics.rotations import matrix_to_quat, quat_conj, quat_mul, quat_rotate, wrap_angle

__all__ = ["ModuleFusion", "EARTH_TO_BVH", "MAG_GATE_GAP_S"]

_UP = np.array([0.0, 0.0, 1.0])
"""The earth frame's up (VQF's z)."""


def _per_module(name: str, value: float | Sequence[float] | np.ndarray, n_modules: int) -> np.ndarray:
    """``value`` as (n_modules,) float64: one value for all, or one per module."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim > 1 or arr.size not in (1, n_modules):
        raise ValueError(f"{name}: one value or {n_modules} (one per module), got shape {arr.shape}")
    return np.broadcast_to(arr.reshape(-1), (n_modules,)).copy()


EARTH_TO_BVH = matrix_to_quat(np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]))
"""Rotation re-expressing VQF's z-up earth frame (E-N-U in 9D) in global BVH axes: x_E -> Z, y_E -> X, z_E -> Y."""

TAU_ACC = 3.0
"""VQF's default accelerometer time constant (s), used once settled."""

TAU_MAG = 9.0
"""VQF's default magnetometer time constant (s)."""

MAG_GATE_GAP_S = 10.0
"""Seconds a gated module may stay away from its calibration attitude before it fuses every magnetometer sample again."""

_NO_MAG = np.zeros(3)
"""A magnetometer sample VQF skips (it ignores [0, 0, 0]): the update of a gated module."""

BIAS_SIGMA = np.radians(0.1)
"""Standard deviation (rad/s) VQF is given for a bias set by :meth:`ModuleFusion.set_bias` (the calibration holds' estimate)."""


def _accept_reference(f: Any) -> None:
    """Take the field the VQF filter ``f`` reads now as its undisturbed reference (:meth:`ModuleFusion.accept_field`)."""
    state = f.state
    norm, dip = (float(x) for x in state["magNormDip"])
    if not (norm > 0.0 and np.isfinite(dip)):
        return
    state.update(
        magRefNorm=norm,
        magRefDip=dip,
        magDistDetected=False,
        magRejectT=0.0,
        magUndisturbedT=float(f.params["magMinUndisturbedTime"]),
        kMagInit=0.0,
    )
    f.state = state


class ModuleFusion:
    """VQF filters for a fixed set of modules, updated together each sample.

    Args:
        n_modules: number of modules (one filter each).
        frame_time: sample period in seconds (1/120 for a v1 hub).
        tau_acc_settle: accelerometer time constant (s) while settling.
        use_mag: fuse the magnetometer when a sample carries one (9D).
        tau_mag: magnetometer time constant (s), one for all modules or one per module: how
            slowly the heading follows the magnetometer (longer: a field disturbance the module
            moves through is averaged over more of the path, while the residual gyro bias turns
            the heading by about bias x tau_mag). VQF starts every filter with a 1/n gain (the
            mean of the headings seen so far) until that falls below frame_time / tau_mag.
        mag_gate_deg: per module (or one for all), how far (deg) its vertical may be from the one at
            the calibration (:meth:`set_attitude`) for a magnetometer sample to be fused; inf (the
            default) fuses every sample. See the module docstring.
    """

    def __init__(
        self,
        n_modules: int,
        frame_time: float,
        tau_acc_settle: float = 0.3,
        use_mag: bool = False,
        tau_mag: float | Sequence[float] | np.ndarray = TAU_MAG,
        mag_gate_deg: float | Sequence[float] | np.ndarray = np.inf,
    ) -> None:
        from vqf import VQF

        if not (np.isfinite(frame_time) and frame_time > 0):
            raise ValueError(f"frame_time must be a positive number of seconds, got {frame_time!r}")
        taus = _per_module("tau_mag", tau_mag, n_modules)
        if not np.all(np.isfinite(taus) & (taus > 0)):
            raise ValueError(f"tau_mag must be positive seconds (one, or one per module), got {tau_mag!r}")
        gates = _per_module("mag_gate_deg", mag_gate_deg, n_modules)
        if not np.all(gates > 0):  # NaN fails too
            raise ValueError(f"mag_gate_deg must be positive degrees or inf (one, or one per module), got {mag_gate_deg!r}")
        self.n_modules = n_modules
        self.frame_time = float(frame_time)
        self.tau_acc_settle = tau_acc_settle
        self.use_mag = use_mag
        self.tau_mag = taus.copy()
        self._filters = [VQF(self.frame_time, tauAcc=tau_acc_settle, tauMag=float(t)) for t in self.tau_mag]
        for f in self._filters:
            f.setRestBiasEstEnabled(False)  # a standing subject sways: see the module docstring
        self.mag_gate_deg = gates
        """Per module: the gate of its magnetometer around the calibration attitude (deg; inf: every sample fused)."""
        self._gate_cos = np.where(np.isfinite(gates), np.cos(np.radians(np.minimum(gates, 180.0))), -2.0)
        self._gated = bool(np.any(np.isfinite(gates)))
        self._up_ref: np.ndarray | None = None  # the earth's up in module axes at the calibration, (modules, 3)
        self._near_at = np.zeros(n_modules)  # the last sample each module was near that attitude
        self._gap_samples = MAG_GATE_GAP_S / self.frame_time
        self._bias: np.ndarray | None = None
        self._delta_at_cal = np.full(n_modules, np.nan)  # VQF's heading correction at the last replay's calibration instant
        self._replayed = False  # no update since the last replay: its calibration instant's heading still applies
        self._settling = True
        self._quats = np.zeros((n_modules, 4))
        self._quats[:, 0] = 1.0
        self.nine_d = np.zeros(n_modules, dtype=bool)
        """Per module: its last update had a magnetometer sample (heading in the common E-N-U frame), fused or gated."""
        self.mag_fused = np.zeros(n_modules, dtype=np.int64)
        """Per module: magnetometer samples fused by :meth:`update` (a gated one counts only those near its calibration attitude)."""
        self.samples = 0

    @property
    def settling(self) -> bool:
        """True while the short accelerometer time constant is in use."""
        return self._settling

    def settle(self, on: bool) -> None:
        """Switch the fast inclination convergence on (calibrating) or off (tracking)."""
        if on == self._settling:
            return
        self._settling = on
        tau = self.tau_acc_settle if on else TAU_ACC
        for f in self._filters:
            f.setTauAcc(tau)

    def set_bias(self, bias: np.ndarray) -> None:
        """Give every filter the gyroscope bias (modules, 3) in rad/s, module axes (kept by :meth:`replay` too).

        VQF then refines the components that motion observes (the axes that are horizontal at the time).
        """
        self._bias = np.array(bias, dtype=np.float64).reshape(self.n_modules, 3)
        for f, b in zip(self._filters, self._bias):
            f.setBiasEstimate(b, BIAS_SIGMA)

    def set_attitude(self, q_bvh: np.ndarray) -> None:
        """The calibration attitude: (modules, 4) orientations in BVH axes (as :meth:`update` returns them), for the gate."""
        q = quat_mul(quat_conj(EARTH_TO_BVH), np.asarray(q_bvh, dtype=np.float64))
        self._up_ref = quat_rotate(quat_conj(q), _UP)
        self._near_at[:] = self.samples

    def reset(self) -> None:
        """Forget every filter's state (orientation, bias) and the calibration attitude; back to settling."""
        self._bias = None
        self._up_ref = None
        self._delta_at_cal[:] = np.nan
        self._replayed = False
        for f in self._filters:
            f.resetState()
        self._settling = False
        self.settle(True)
        self.nine_d[:] = False
        self.mag_fused[:] = 0
        self.samples = 0

    def update(
        self, gyro: np.ndarray, accel_g: np.ndarray, mag: np.ndarray | None = None, present: Sequence[bool] | np.ndarray | None = None
    ) -> np.ndarray:
        """Fuse one sample of every module; return (modules, 4) orientations in BVH axes.

        Args:
            gyro: (modules, 3) rad/s, module axes.
            accel_g: (modules, 3) specific force in g, module axes.
            mag: (modules, 3) magnetic field (any unit) or None; rows of NaN are skipped.
            present: per module, whether it has a sample this period (missing
                modules keep their last orientation).
        """
        gyro = np.ascontiguousarray(gyro, dtype=np.float64)
        acc = np.ascontiguousarray(accel_g, dtype=np.float64) * GRAVITY
        if gyro.shape != (self.n_modules, 3) or acc.shape != (self.n_modules, 3):
            raise SkeletonMismatchError(f"fusion expects ({self.n_modules}, 3) gyro and accel, got {gyro.shape} and {acc.shape}")
        out = self._quats
        n = self.n_modules
        mask = np.ones(n, dtype=bool) if present is None else np.asarray(present, dtype=bool).reshape(n)
        fuse = mask.tolist()
        kind = np.ones(n, dtype=np.intp)  # per module: 1 6D, 2 9D with the magnetometer fused, 3 9D gated (a zero field)
        rows_m: list[np.ndarray] = []
        if self.use_mag and mag is not None:
            m = np.ascontiguousarray(mag, dtype=np.float64)
            nine = np.isfinite(m).all(axis=1)
            kind[nine] = 2
            if self._gated and self._up_ref is not None:
                kind[nine & self._gate(out)] = 3
            rows_m = list(m)
        kinds = kind.tolist()
        rows_g, rows_a = list(gyro), list(acc)
        quats: list[np.ndarray] = []
        for k, f in enumerate(self._filters):
            if not fuse[k]:
                continue
            c = kinds[k]
            if c == 1:
                f.update(rows_g[k], rows_a[k])
                quats.append(f.getQuat6D())
            else:
                f.update(rows_g[k], rows_a[k], _NO_MAG if c == 3 else rows_m[k])
                quats.append(f.getQuat9D())
        if quats:
            fused = slice(None) if len(quats) == n else mask  # every module: a plain store
            out[fused] = quats
            self.nine_d[fused] = kind[fused] != 1
            self.mag_fused[fused] += kind[fused] == 2
        self.samples += 1
        self._replayed = False
        return quat_mul(EARTH_TO_BVH, out)

    def _gate(self, q_vqf: np.ndarray) -> np.ndarray:
        """Per module: skip this magnetometer sample (away from the calibration attitude, and not for long)."""
        up = quat_rotate(quat_conj(q_vqf), _UP)  # the last orientation's vertical, module axes
        near = np.einsum("ij,ij->i", up, self._up_ref) > self._gate_cos  # type: ignore[arg-type]
        self._near_at[near] = self.samples
        return np.asarray(~near & (self.samples - self._near_at < self._gap_samples))

    def replay(self, gyro: np.ndarray, accel_g: np.ndarray, mag: np.ndarray | None, settle_samples: int) -> np.ndarray:
        """Run every filter again from scratch over buffered samples; returns the orientations after ``settle_samples``.

        ``gyro``, ``accel_g``, ``mag`` are (samples, modules, 3) (mag rows of NaN: 6D for that
        module). The first ``settle_samples`` use the settling time constant, the rest VQF's;
        afterwards the filters are in the state of the last sample (tracking, settled), and the
        returned (modules, 4) BVH-axes orientations are those of sample ``settle_samples - 1``
        (the calibration instant). The compiled batch update makes this a few milliseconds.
        """
        n = gyro.shape[0]
        k = max(1, min(int(settle_samples), n))
        at = np.zeros((self.n_modules, 4))
        use_mag = self.use_mag and mag is not None
        for j, f in enumerate(self._filters):
            f.resetState()
            if self._bias is not None:
                f.setBiasEstimate(self._bias[j], BIAS_SIGMA)
            f.setTauAcc(self.tau_acc_settle)
            g = np.ascontiguousarray(gyro[:, j], dtype=np.float64)
            a = np.ascontiguousarray(accel_g[:, j], dtype=np.float64) * GRAVITY
            m = None
            if use_mag:
                mj = np.ascontiguousarray(mag[:, j], dtype=np.float64)  # type: ignore[index]
                m = mj if np.all(np.isfinite(mj)) else None
            key = "quat9D" if m is not None else "quat6D"
            out = f.updateBatch(g[:k], a[:k], m[:k] if m is not None else None)
            at[j] = out[key][-1]
            self._delta_at_cal[j] = out["delta"][-1] if m is not None else np.nan
            if m is not None:
                _accept_reference(f)  # the calibration instant's field, for the rest of the sequence too
            last = at[j]
            f.setTauAcc(TAU_ACC)
            if k < n:
                out = f.updateBatch(g[k:], a[k:], m[k:] if m is not None else None)  # row slices: contiguous
                last = out[key][-1]
            self._quats[j] = last
            self.nine_d[j] = m is not None
        self._settling = False
        self._replayed = True
        return quat_mul(EARTH_TO_BVH, at)

    def turn_heading(self, turn_rad: np.ndarray, modules: np.ndarray | None = None) -> None:
        """Turn 9D modules' fused heading about the vertical, as the calibration asks (its ``heading_turn``).

        Right after a :meth:`replay` only. Per selected module (``modules``, a (modules,) bool mask; default
        where ``turn_rad`` is not 0), ``turn_rad`` (rad about BVH Y) is applied to its heading as it was at the
        replay's calibration instant (VQF's magnetic heading correction ``delta`` set to the one it had then, plus
        the turn; what the gyroscope turned it since is kept), and VQF's start-up averaging of the magnetometer (a
        1/n gain over every heading seen) ends for it, so that from here its heading follows the magnetometer only
        through ``tau_mag``, away from the field at the calibration spot. Nothing is changed unless every selected
        module can be turned.

        Raises:
            ValueError: a turn that is not finite, for a module that the replay fused without a magnetometer, or
                not right after a replay (an :meth:`update` since, or none yet).
        """
        turn = np.asarray(turn_rad, dtype=np.float64).reshape(self.n_modules)
        selected = turn != 0.0 if modules is None else np.asarray(modules, dtype=bool).reshape(self.n_modules)
        chosen = np.flatnonzero(selected)
        if chosen.size and not self._replayed:
            raise ValueError("turn_heading: only right after a replay (the calibration instant's heading is gone)")
        for j in chosen:
            if not np.isfinite(turn[j]):
                raise ValueError(f"module {j}: the heading turn must be a finite angle, got {turn[j]!r}")
            if not np.isfinite(self._delta_at_cal[j]):
                raise ValueError(f"module {j}: no magnetic heading to turn (fused without a magnetometer in the replay)")
        for j in chosen:
            f = self._filters[j]
            state = f.state
            state["delta"] = float(wrap_angle(self._delta_at_cal[j] + turn[j]))
            state["kMagInit"] = 0.0
            f.state = state
            self._quats[j] = f.getQuat9D()

    def accept_field(self) -> None:
        """Take the field each 9D module reads now as its undisturbed reference (VQF's ``magRefNorm``, ``magRefDip``).

        Called at the calibration, while the subject holds still in the room's own field (module docstring). The
        reference is the field's norm and dip now (VQF low-passes them over 0.05 s: 0.3 % and 0.2 deg of noise against
        its 10 % and 10 deg thresholds); not VQF's candidate, a 20 s average since the field last changed, which
        could still hold the field of where the subject walked in from. VQF's start-up average of the heading (a 1/n gain, which
        would override the rejection) ends too, as in :meth:`turn_heading`. A module with no magnetometer sample
        fused yet is left as it is; VQF then goes on finding its reference itself.
        """
        for j, f in enumerate(self._filters):
            if self.nine_d[j]:
                _accept_reference(f)

    def field_disturbed(self) -> np.ndarray:
        """(modules,) bool: VQF currently takes the module's field for a disturbance (not fused, or at half gain).

        False for a module without a magnetometer.
        """
        return np.array([bool(d) and bool(f.getMagDistDetected()) for f, d in zip(self._filters, self.nine_d)])

    def quats(self) -> np.ndarray:
        """(modules, 4) the orientations after the last sample fused (update or replay), BVH axes."""
        return quat_mul(EARTH_TO_BVH, self._quats)

    def bias(self) -> np.ndarray:
        """(modules, 3) current gyroscope bias estimates, rad/s, module axes."""
        return np.array([f.getBiasEstimate()[0] for f in self._filters])
