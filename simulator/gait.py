"""A walk whose feet do not slide: a physically consistent truth for the hip drift.

Captured walks slide their planted feet (the demo walk's least-sliding heel or
toe point moves 84 cm over its 16 m, docs/benchmarks.md), so no solver that
walks on its feet can follow their hip to better than that slide. This module
builds a walk in which every contact is a pure roll, on the Axis Neuron
skeleton (or any avatar with its body joint names), along a straight line or
round a circle (``radius_cm``: laps of a capture room, turning left):

* **feet**: each foot's stance is a heel rocker (the foot lands toe up by
  ``heel_strike_deg`` and turns down about its heel point), a flat phase,
  and a toe rocker (it turns heel up about its toe point to ``toe_off_deg``);
  the pivot of each phase does not move, so the heel or toe point that is
  on the floor is still in the world. In double support both feet roll on
  still points. Each step's foot faces along the path where it lands and
  turns only in the air. The swing foot goes from its toe-off pose to the next heel
  strike on a minimum-jerk path, lifted by ``clearance_cm``;
* **contact points**: the toe is the foot's End Site, the heel the point a
  quarter of the toe's distance behind the ankle at the toe's height
  (:func:`axisbridge.solver.stance.contact_points`, the foot model the stance
  tracker assumes; a real heel is rounded and rolls, which this walk does
  not model);
* **legs**: two-bone inverse kinematics from the hip joint to the ankle, the
  knee bending forward; the pelvis height is the highest a bobbing pelvis
  can have with both legs reaching, less ``knee_margin_cm``;
* **pelvis**: forward at ``speed`` m/s, a vertical bob of ``bob_cm``
  (lowest in double support), a lateral sway toward the stance foot of
  ``sway_cm`` and a yaw of ``pelvis_yaw_deg`` with the swing leg;
* **upper body**: the trunk turns against the pelvis, the arms hang (the
  A-pose of the calibration table) and swing against the legs by
  ``arm_swing_deg``, elbows bent 20 deg.

Per-step variation (step length, step width, cadence) is drawn from
``numpy.random.Generator(PCG64(seed))``, so a seed reproduces the walk bit
for bit. Axes: BVH, Y up, starting along +Z (the avatar's rest facing), the
avatar's left +X; cm, degrees, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from axisbridge.errors import ConfigError, SkeletonMismatchError
from axisbridge.kinematics.fk import motion_from_pose
from axisbridge.kinematics.rotations import matrix_to_quat, quat_from_axis_angle, quat_mul, quat_rotate, slerp
from axisbridge.presets import axis_neuron_skeleton
from axisbridge.skeleton import Skeleton
from axisbridge.solver.stance import contact_points
from axisbridge.take import Take

__all__ = ["WalkParameters", "walk_take"]

_X = np.array([1.0, 0.0, 0.0])
_Y = np.array([0.0, 1.0, 0.0])
_Z = np.array([0.0, 0.0, 1.0])

#: stance phases as fractions of the gait cycle (heel strike at 0)
_HEEL_ROCKER_END = 0.10
_TOE_ROCKER_START = 0.28
_TOE_OFF = 0.62


@dataclass(frozen=True)
class WalkParameters:
    """The walk's shape (SI-style units named in each field)."""

    speed: float = 1.15
    """mean walking speed, m/s"""
    cycle_s: float = 1.06
    """gait cycle (two steps), s"""
    step_jitter: float = 0.03
    """relative standard deviation of each step's length and duration"""
    width_cm: float = 4.0
    """extra step width beyond the hip joints' spacing, cm (each side)"""
    width_jitter_cm: float = 1.0
    heel_strike_deg: float = 15.0
    toe_off_deg: float = 40.0
    clearance_cm: float = 7.0
    bob_cm: float = 2.5
    sway_cm: float = 2.0
    pelvis_yaw_deg: float = 4.0
    arm_swing_deg: float = 15.0
    knee_margin_cm: float = 1.5
    """how far from straight the longest leg of the walk stays, cm"""
    radius_cm: float = 0.0
    """0: a straight line; else round a circle of this radius (cm, turning left)"""
    rate_hz: float = 120.0

    def __post_init__(self) -> None:
        for name in ("speed", "cycle_s", "rate_hz", "clearance_cm"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"walk {name} must be a positive number, got {value!r}", key=name)
        for name in ("step_jitter", "width_jitter_cm", "knee_margin_cm", "bob_cm", "sway_cm", "radius_cm"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError(f"walk {name} must not be negative, got {value!r}", key=name)


def _smooth(x: np.ndarray) -> np.ndarray:
    """Minimum-jerk ramp 0 -> 1 on [0, 1] (zero rate and acceleration at both ends)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)


def _rot_x(deg: np.ndarray) -> np.ndarray:
    return quat_from_axis_angle(np.broadcast_to(_X, np.shape(deg) + (3,)), np.radians(deg))


def _bone_frames(direction: np.ndarray, hinge: np.ndarray) -> np.ndarray:
    """(n, 4) global rotations of bones whose rest direction is -Y and rest hinge (lateral) axis +X."""
    y = -direction / np.linalg.norm(direction, axis=-1, keepdims=True)
    x = hinge - np.sum(hinge * y, axis=-1, keepdims=True) * y
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    z = np.cross(x, y)
    return matrix_to_quat(np.stack([x, y, z], axis=-1))


def _rot_y(deg: np.ndarray) -> np.ndarray:
    return quat_from_axis_angle(np.broadcast_to(_Y, np.shape(deg) + (3,)), np.radians(deg))


class _Path:
    """The walk's centre line by arc length ``s`` (cm): position (n, 3) on the floor and heading (deg about +Y)."""

    def __init__(self, radius_cm: float) -> None:
        self.radius = radius_cm

    def heading(self, s: np.ndarray) -> np.ndarray:
        return np.degrees(s / self.radius) if self.radius > 0 else np.zeros_like(s)

    def at(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=np.float64)
        if self.radius > 0:
            a = s / self.radius
            return np.stack([self.radius * (1.0 - np.cos(a)), np.zeros_like(s), self.radius * np.sin(a)], axis=-1)
        return np.stack([np.zeros_like(s), np.zeros_like(s), s], axis=-1)


class _Foot:
    """One foot's steps: heel strikes (s), each step's flat-foot ankle (world cm) and heading (deg), heel and toe (foot axes)."""

    def __init__(self, strikes: np.ndarray, flat_ankle: np.ndarray, heading: np.ndarray, heel: np.ndarray, toe: np.ndarray,
                 params: WalkParameters) -> None:
        self.strikes, self.cycles, self.flat_ankle, self.heading = strikes, np.diff(strikes), flat_ankle, heading
        self.heel, self.toe, self.p = heel, toe, params

    def _stance(self, k: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ankle (n, 3) and rotation (n, 4) of step ``k`` at cycle fraction ``u`` (0 <= u <= toe off)."""
        p = self.p
        pitch = np.where(u < _HEEL_ROCKER_END, -p.heel_strike_deg * (1.0 - _smooth(u / _HEEL_ROCKER_END)), 0.0)
        pitch = np.where(u > _TOE_ROCKER_START, p.toe_off_deg * _smooth((u - _TOE_ROCKER_START) / (_TOE_OFF - _TOE_ROCKER_START)), pitch)
        pivot = np.where((u > _TOE_ROCKER_START)[:, None], self.toe, self.heel)
        yaw = _rot_y(self.heading[k])
        q = quat_mul(yaw, _rot_x(pitch))
        ground = self.flat_ankle[k] + quat_rotate(yaw, pivot)  # the pivot's world position: on the floor, still
        return ground - quat_rotate(q, pivot), q

    def pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ankle positions (n, 3) and foot rotations (n, 4) at times ``t`` (s)."""
        k = _step(self, t)
        u = (t - self.strikes[k]) / self.cycles[k]
        ankle, q = self._stance(k, np.minimum(u, _TOE_OFF))
        swing = u > _TOE_OFF
        ks = k[swing]
        s = (u[swing] - _TOE_OFF) / (1.0 - _TOE_OFF)
        a0, q0 = self._stance(ks, np.full(ks.shape, _TOE_OFF))
        a1, q1 = self._stance(ks + 1, np.zeros(ks.shape))
        m = _smooth(s)
        ankle[swing] = a0 + (a1 - a0) * m[:, None] + _Y * (self.p.clearance_cm * np.sin(np.pi * s) ** 2)[:, None]
        q[swing] = slerp(q0, q1, m)
        return ankle, q


def _step(foot: _Foot, t: np.ndarray) -> np.ndarray:
    """Index of the step (heel strike) each time ``t`` belongs to."""
    return np.clip(np.searchsorted(foot.strikes, t, side="right") - 1, 0, len(foot.cycles) - 1)


def _smoothed_path(t: np.ndarray, knots_t: np.ndarray, knots: np.ndarray, window_s: float) -> np.ndarray:
    """The piecewise-linear path through ``knots`` at times ``t`` (evenly spaced), averaged over a Hann window of ``window_s``."""
    dt = float(t[1] - t[0]) if t.size > 1 else 1.0
    width = max(3, int(round(window_s / dt)))
    w = np.hanning(width + 2)[1:-1]
    wide = t[0] + (np.arange(t.size + width - 1) - width // 2) * dt
    return np.convolve(np.interp(wide, knots_t, knots), w / w.sum(), mode="valid")


def walk_take(seconds: float = 60.0, seed: int = 0, params: WalkParameters | None = None,
              skeleton: Skeleton | None = None) -> Take:
    """A straight walk of ``seconds`` (see the module docstring), starting and ending mid-stride.

    Args:
        seconds: length of the take (s).
        seed: seed of the per-step variation.
        params: the walk's shape.
        skeleton: the avatar (default the Axis Neuron template); needs the Axis body joint names.
    """
    p = params or WalkParameters()
    sk = skeleton or axis_neuron_skeleton(name="walk")
    if not (np.isfinite(seconds) and seconds > 0):
        raise ConfigError(f"walk seconds must be a positive number, got {seconds!r}", key="seconds")
    need = ("Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot", "Spine", "Neck",
            "LeftArm", "RightArm", "LeftForeArm", "RightForeArm")
    missing = [n for n in need if n not in sk.joints]
    if missing:
        raise SkeletonMismatchError(f"walk needs the Axis Neuron body joints; skeleton {sk.name!r} has no {', '.join(missing)}")
    rng = np.random.Generator(np.random.PCG64(seed))
    idx = {n: sk.index(n) for n in need}
    legs = {side: (idx[f"{side}UpLeg"], idx[f"{side}Leg"], idx[f"{side}Foot"]) for side in ("Left", "Right")}
    l_thigh = {s: float(np.linalg.norm(sk.offsets[legs[s][1]])) for s in legs}
    l_shank = {s: float(np.linalg.norm(sk.offsets[legs[s][2]])) for s in legs}
    _, c_offsets = contact_points(sk, (legs["Left"][2], legs["Right"][2]))

    # step timing: the left heel strikes at cycle starts, the right half a cycle later; step lengths and widths jittered
    n = int(round(seconds * p.rate_hz))
    t = np.arange(n) / p.rate_hz
    n_cycles = int(np.ceil(seconds / p.cycle_s)) + 4
    cycles = p.cycle_s * (1.0 + p.step_jitter * rng.standard_normal(n_cycles)).clip(0.8, 1.2)
    left_strikes = -1.5 * p.cycle_s + np.concatenate([[0.0], np.cumsum(cycles)])
    steps = 0.5 * p.speed * 100.0 * cycles[:, None] * (1.0 + p.step_jitter * rng.standard_normal((n_cycles, 2))).clip(0.8, 1.2)
    left_z = np.concatenate([[0.0], np.cumsum(steps.sum(axis=1))])
    strikes = {"Left": left_strikes, "Right": np.concatenate([left_strikes[:-1] + 0.5 * cycles, [left_strikes[-1] + 0.5 * cycles[-1]]])}
    along = {"Left": left_z, "Right": np.concatenate([left_z[:-1] + steps[:, 0], [left_z[-1] + steps[-1, 0]]])}
    path = _Path(p.radius_cm)
    feet: dict[str, _Foot] = {}
    for j, side in enumerate(("Left", "Right")):
        hip_x = float(sk.offsets[legs[side][0]][0])
        heading = path.heading(along[side])
        lateral = hip_x + np.sign(hip_x) * (p.width_cm + p.width_jitter_cm * rng.standard_normal(n_cycles + 1))
        flat = path.at(along[side]) + quat_rotate(_rot_y(heading), lateral[:, None] * _X)
        flat[:, 1] = -c_offsets[2 * j + 1][1]  # toe (and heel) on the floor
        feet[side] = _Foot(strikes[side], flat, heading, c_offsets[2 * j], c_offsets[2 * j + 1], p)
    # pelvis: over each stance ankle at a quarter of its cycle (mid-stance), smoothed; bob, sway, yaw
    mids = sorted((float(strikes[side][i] + 0.25 * feet[side].cycles[i]), float(along[side][i])) for side in feet
                  for i in range(len(feet[side].cycles)))
    mid_t, mid_s = np.array(mids).T
    pelvis_s = _smoothed_path(t, mid_t, mid_s, 0.3)
    left = feet["Left"]
    k = _step(left, t)
    phase = 2 * np.pi * (t - left.strikes[k]) / left.cycles[k]  # 0 at the left heel strike
    yaw = p.pelvis_yaw_deg * np.cos(phase)  # about -Y: the left hip forward at the left heel strike
    sway = p.sway_cm * np.sin(phase - 0.12 * np.pi)  # toward the left foot (+X) in its single support
    bob = -p.bob_cm * np.cos(2 * phase)  # lowest at the heel strikes, highest in mid-stance
    heading_q = _rot_y(path.heading(pelvis_s))
    pelvis_q = quat_mul(heading_q, _rot_y(-yaw))
    pelvis = path.at(pelvis_s) + quat_rotate(heading_q, sway[:, None] * _X)
    # ankles, then the highest bobbing pelvis both legs reach
    ankles = {s: feet[s].pose(t) for s in feet}
    hip_rel = {s: quat_rotate(pelvis_q, np.broadcast_to(sk.offsets[legs[s][0]], (n, 3))) for s in legs}
    allowed = np.full(n, np.inf)
    stance = {s: (t - feet[s].strikes[_step(feet[s], t)]) / feet[s].cycles[_step(feet[s], t)] <= _TOE_OFF for s in feet}
    for s in legs:  # the stance legs set the pelvis height; a swing leg that cannot reach pulls its ankle in (below)
        reach = l_thigh[s] + l_shank[s] - p.knee_margin_cm
        on = stance[s]
        d = ankles[s][0][on] - pelvis[on] - hip_rel[s][on]
        horizontal = d[:, 0] ** 2 + d[:, 2] ** 2
        if np.any(horizontal >= reach * reach):
            raise ConfigError("walk strides are longer than the legs reach: lower speed or a shorter cycle", key="speed")
        room = ankles[s][0][on, 1] + np.sqrt(reach * reach - horizontal) - hip_rel[s][on, 1] - bob[on]
        allowed[on] = np.minimum(allowed[on], room)
    pelvis[:, 1] = float(np.min(allowed)) + bob

    g = np.zeros((n, sk.n_joints, 4))
    g[..., 0] = 1.0
    local = g.copy()
    local[:, idx["Hips"]] = pelvis_q
    # trunk counter-rotation, head facing the walk, arms hanging and swinging
    local[:, idx["Spine"]] = quat_from_axis_angle(np.broadcast_to(_Y, (n, 3)), np.radians(1.5 * yaw))
    local[:, idx["Neck"]] = quat_from_axis_angle(np.broadcast_to(_Y, (n, 3)), np.radians(-0.5 * yaw))
    for side, sign in (("Left", -1.0), ("Right", 1.0)):
        swing = p.arm_swing_deg * np.cos(phase) * (-sign)  # the left arm forward while the right foot leads
        hang = quat_from_axis_angle(np.broadcast_to(_Z, (n, 3)), np.full(n, np.radians(80.0 * sign)))
        local[:, idx[f"{side}Arm"]] = quat_mul(_rot_x(swing), hang)
        local[:, idx[f"{side}ForeArm"]] = quat_from_axis_angle(np.broadcast_to(_Y, (n, 3)), np.full(n, np.radians(20.0 * sign)))
    for j, parent in enumerate(sk.parents):  # parents come first in a BVH
        g[:, j] = local[:, j] if parent < 0 else quat_mul(g[:, parent], local[:, j])
    forward = quat_rotate(pelvis_q, np.broadcast_to(_Z, (n, 3)))
    for s, (thigh, shank, foot) in legs.items():
        ankle, foot_q = ankles[s]
        hip = pelvis + hip_rel[s]
        d = ankle - hip
        dist = np.linalg.norm(d, axis=-1)
        reach = l_thigh[s] + l_shank[s] - p.knee_margin_cm
        short = dist > reach  # a swing foot left behind: pulled toward the hip, off the floor
        ankle[short] = hip[short] + d[short] * (reach / dist[short])[:, None]
        d, dist = ankle - hip, np.minimum(dist, reach)
        a = d / dist[:, None]
        b = forward - np.sum(forward * a, axis=-1, keepdims=True) * a
        b /= np.linalg.norm(b, axis=-1, keepdims=True)
        cos_h = np.clip((l_thigh[s] ** 2 + dist ** 2 - l_shank[s] ** 2) / (2 * l_thigh[s] * dist), -1.0, 1.0)
        knee = hip + l_thigh[s] * (cos_h[:, None] * a + np.sqrt(1.0 - cos_h ** 2)[:, None] * b)
        hinge = np.cross(b, a)
        g[:, thigh] = _bone_frames(knee - hip, hinge)
        g[:, shank] = _bone_frames(ankle - knee, hinge)
        g[:, foot] = foot_q
    return Take(sk, motion_from_pose(sk, g, pelvis), 1.0 / p.rate_hz, f"walk_seed{seed}")
