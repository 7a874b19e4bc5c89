"""A walk whose feet do not slide: a physically consistent truth for the hip drift.

A captured walk retargeted onto another skeleton slides its planted feet, so no
solver that walks on its feet can follow its hip to better than that slide. This
module builds a walk in which every contact is a pure roll, on the Axis Neuron
skeleton (or any avatar with its body joint names and an End Site on each
foot), along a straight line or round a circle (``radius_cm``: laps of a
capture room, turning left):

* **feet**: each foot's stance is a heel rocker (the foot lands toe up by
  ``heel_strike_deg`` and turns down about its heel point), a flat phase,
  and a toe rocker (it turns heel up about its toe point to ``toe_off_deg``);
  the pivot of each phase does not move, so the heel or toe point that is
  on the floor is still in the world. In double support both feet roll on
  still points. Each step's foot faces along the path where it lands and
  turns only in the air. The swing foot goes from its toe-off pose to the
  next heel strike on a minimum-jerk path, lifted by ``clearance_cm``;
* **contact points**: the toe is the foot's End Site, the heel the point a
  quarter of the toe's distance behind the ankle at the toe's height
  (:func:`axisbridge.kinematics.calc_convert.contact_points`, the foot model the stance
  tracker assumes; a real heel is rounded and rolls, which this walk does
  not model);
* **legs**: two-bone inverse kinematics from the hip joint to the ankle, the
  knee bending forward about the leg's lateral axis; the pelvis height is
  the highest a bobbing pelvis can have with both legs reaching their
  planned ankles all the time (stance and swing), less ``knee_margin_cm``.
  It is one value for the take, so it depends a little on the take's
  length and seed (the longest step sets it). The template's right leg is
  1.6 cm shorter than its left (SPEC section 3), so the left knee stays a
  little more bent;
* **pelvis**: forward at ``speed`` m/s, a vertical bob of +-``bob_cm``
  (lowest at the heel strikes), a lateral sway of +-``sway_cm`` toward the
  stance foot and a yaw of +-``pelvis_yaw_deg`` with the swing leg;
* **upper body**: the trunk turns against the pelvis, the head faces the
  path, the arms hang 80 deg down from the T-pose and swing against the
  legs by +-``arm_swing_deg``, elbows bent 20 deg.

Per-step variation (step length, step width, cadence) is drawn from
``numpy.random.Generator(PCG64(seed))``, so a seed reproduces the walk bit
for bit. Axes: BVH, Y up, starting along +Z (the avatar's rest facing), the
avatar's left +X; cm, degrees, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from axisbridge.errors import ConfigError, SkeletonMismatchError
from axisbridge.kinematics.calc_convert import contact_points
from axisbridge.kinematics.fk import global_rotations, motion_from_pose
from axisbridge.kinematics.rotations import matrix_to_quat, quat_from_axis_angle, quat_identity, quat_mul, quat_rotate, slerp
from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.model.skeleton import Skeleton
from axisbridge.take import Take

__all__ = ["MIN_RADIUS_CM", "MAX_PELVIS_DROP", "WalkParameters", "walk_take"]

_X = np.array([1.0, 0.0, 0.0])
_Y = np.array([0.0, 1.0, 0.0])
_Z = np.array([0.0, 0.0, 1.0])

#: stance phases as fractions of the gait cycle (heel strike at 0)
_HEEL_ROCKER_END = 0.10
_TOE_ROCKER_START = 0.28
_TOE_OFF = 0.62

MIN_RADIUS_CM = 100.0
"""The tightest circle walked (cm): about 35 deg of turn a step at the default stride."""
MAX_PELVIS_DROP = 0.15
"""The lowest mean pelvis, below standing, as a fraction of the leg's length: deeper is a crouch, not a walk."""


@dataclass(frozen=True)
class WalkParameters:
    """The walk's shape; each field's unit is in its name or its note."""

    speed: float = 1.15
    """mean walking speed, m/s"""
    cycle_s: float = 1.06
    """gait cycle (two steps), s"""
    step_jitter: float = 0.03
    """relative standard deviation of each step's length and of each cycle's duration"""
    width_cm: float = 4.0
    """step width beyond the hip joints' spacing, each side, cm"""
    width_jitter_cm: float = 1.0
    """standard deviation of each step's width, cm"""
    heel_strike_deg: float = 15.0
    """the foot's toe-up pitch when the heel lands, deg (0..30)"""
    toe_off_deg: float = 40.0
    """the foot's heel-up pitch when the toe leaves, deg (0..60)"""
    clearance_cm: float = 7.0
    """how high the swing ankle is lifted above its straight path at mid-swing, cm"""
    bob_cm: float = 2.5
    """amplitude of the pelvis' vertical bob (half of peak to peak), cm"""
    sway_cm: float = 2.0
    """amplitude of the pelvis' lateral sway toward the stance foot, cm"""
    pelvis_yaw_deg: float = 4.0
    """amplitude of the pelvis' turn with the swing leg, deg"""
    arm_swing_deg: float = 15.0
    """amplitude of the arms' swing, deg"""
    knee_margin_cm: float = 1.5
    """how much shorter than fully stretched the longest hip-to-ankle distance of the walk is, cm"""
    radius_cm: float = 0.0
    """0: a straight line; else round a circle of this radius (cm, turning left; at least MIN_RADIUS_CM)"""
    rate_hz: float = 120.0
    """frames per second of the take"""

    def __post_init__(self) -> None:
        for name in ("speed", "cycle_s", "rate_hz", "clearance_cm"):
            _check(name, getattr(self, name), low=0.0, low_open=True)
        for name in ("width_cm", "width_jitter_cm", "knee_margin_cm", "bob_cm", "sway_cm", "pelvis_yaw_deg", "arm_swing_deg", "radius_cm"):
            _check(name, getattr(self, name), low=0.0)
        _check("heel_strike_deg", self.heel_strike_deg, low=0.0, high=30.0)
        _check("toe_off_deg", self.toe_off_deg, low=0.0, high=60.0)
        _check("step_jitter", self.step_jitter, low=0.0, high=0.1)
        if 0 < self.radius_cm < MIN_RADIUS_CM:
            raise ConfigError(
                f"must be 0 (straight) or at least {MIN_RADIUS_CM:g} cm (a walk, not a spin), got {self.radius_cm!r}", key="radius_cm"
            )


def _check(name: str, value: float, low: float, high: float = np.inf, low_open: bool = False) -> None:
    """ConfigError naming ``name`` unless ``value`` is a finite number in [low, high] (or (low, high] with ``low_open``)."""
    if not np.isfinite(value):
        raise ConfigError(f"must be a finite number, got {value!r}", key=name)
    if value < low or (low_open and value == low) or value > high:
        if low_open and high == np.inf:
            rule = f"more than {low:g}"
        elif high == np.inf:
            rule = f"at least {low:g}"
        else:
            rule = f"from {low:g} to {high:g}"
        raise ConfigError(f"must be {rule}, got {value!r}", key=name)


def _smooth(x: np.ndarray) -> np.ndarray:
    """Minimum-jerk ramp 0 -> 1 on [0, 1] (zero rate and acceleration at both ends)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)


def _turn(axis: np.ndarray, deg: np.ndarray | float) -> np.ndarray:
    """Quaternions (..., 4) turning by ``deg`` degrees about the unit ``axis``."""
    return quat_from_axis_angle(axis, np.radians(deg))


def _frames(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(..., 3, 3) right-handed orthonormal frames with columns x (orthogonalised), y, x cross y."""
    y = y / np.linalg.norm(y, axis=-1, keepdims=True)
    x = x - np.sum(x * y, axis=-1, keepdims=True) * y
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    return np.stack([x, y, np.cross(x, y)], axis=-1)


def _bone_rotations(direction: np.ndarray, hinge: np.ndarray, rest_offset: np.ndarray) -> np.ndarray:
    """(n, 4) global rotations turning a bone's rest offset (3,) onto ``direction`` (n, 3), its lateral +X onto ``hinge``.

    The rest frame (lateral X, along the bone) maps onto the target frame (the hinge, along
    ``direction``), so any rest offset works, not only one along -Y.
    """
    rest = _frames(_X, -np.asarray(rest_offset, dtype=np.float64))
    target = _frames(hinge, -direction)
    return matrix_to_quat(target @ rest.T)


class _Path:
    """The walk's centre line by arc length (cm): positions on the floor and headings (deg about +Y, 0 = +Z)."""

    def __init__(self, radius_cm: float) -> None:
        self.radius = radius_cm

    def heading(self, arc: np.ndarray) -> np.ndarray:
        return np.degrees(arc / self.radius) if self.radius > 0 else np.zeros_like(arc)

    def at(self, arc: np.ndarray) -> np.ndarray:
        """(n, 3) points of the centre line, cm; the circle turns left about (radius, 0, 0)."""
        arc = np.asarray(arc, dtype=np.float64)
        zero = np.zeros_like(arc)
        if self.radius > 0:
            a = arc / self.radius
            return np.stack([self.radius * (1.0 - np.cos(a)), zero, self.radius * np.sin(a)], axis=-1)
        return np.stack([zero, zero, arc], axis=-1)


class _Foot:
    """One foot's steps: heel strikes (s), each step's flat-foot ankle (world cm) and heading (deg), heel and toe (foot axes, cm)."""

    def __init__(
        self, strikes: np.ndarray, flat_ankle: np.ndarray, heading: np.ndarray, heel: np.ndarray, toe: np.ndarray, params: WalkParameters
    ) -> None:
        self.strikes, self.cycles, self.flat_ankle, self.heading = strikes, np.diff(strikes), flat_ankle, heading
        self.heel, self.toe, self.params = heel, toe, params

    def cycle_fraction(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Step index (the heel strike each time ``t``, s, belongs to) and fraction of its cycle (0 at the heel strike)."""
        k = np.clip(np.searchsorted(self.strikes, t, side="right") - 1, 0, len(self.cycles) - 1)
        return k, (t - self.strikes[k]) / self.cycles[k]

    def _stance(self, k: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ankle (n, 3) and rotation (n, 4) of step ``k`` at cycle fraction ``u`` (0 <= u <= toe off)."""
        walk = self.params
        pitch = np.where(u < _HEEL_ROCKER_END, -walk.heel_strike_deg * (1.0 - _smooth(u / _HEEL_ROCKER_END)), 0.0)
        toe_rocker = (u - _TOE_ROCKER_START) / (_TOE_OFF - _TOE_ROCKER_START)
        pitch = np.where(u > _TOE_ROCKER_START, walk.toe_off_deg * _smooth(toe_rocker), pitch)
        pivot = np.where((u > _TOE_ROCKER_START)[:, None], self.toe, self.heel)
        yaw = _turn(_Y, self.heading[k])
        q = quat_mul(yaw, _turn(_X, pitch))  # positive pitch about the foot's lateral axis: heel up
        ground = self.flat_ankle[k] + quat_rotate(yaw, pivot)  # the pivot's world position: on the floor, still
        return ground - quat_rotate(q, pivot), q

    def pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ankle positions (n, 3) and foot rotations (n, 4) at times ``t`` (s)."""
        k, u = self.cycle_fraction(t)
        ankle, q = self._stance(k, np.minimum(u, _TOE_OFF))
        swing = u > _TOE_OFF
        ks = k[swing]
        progress = (u[swing] - _TOE_OFF) / (1.0 - _TOE_OFF)
        a0, q0 = self._stance(ks, np.full(ks.shape, _TOE_OFF))
        a1, q1 = self._stance(ks + 1, np.zeros(ks.shape))
        m = _smooth(progress)
        ankle[swing] = a0 + (a1 - a0) * m[:, None] + _Y * (self.params.clearance_cm * np.sin(np.pi * progress) ** 2)[:, None]
        q[swing] = slerp(q0, q1, m)
        return ankle, q


def _smoothed_path(t: np.ndarray, knots_t: np.ndarray, knots: np.ndarray, window_s: float) -> np.ndarray:
    """The piecewise-linear path through ``knots`` at times ``t`` (evenly spaced), averaged over a Hann window of ``window_s``."""
    dt = float(t[1] - t[0])
    width = max(3, int(round(window_s / dt)))
    w = np.hanning(width + 2)[1:-1]
    wide = t[0] + (np.arange(t.size + width - 1) - width // 2) * dt
    return np.convolve(np.interp(wide, knots_t, knots), w / w.sum(), mode="valid")


_BODY_JOINTS = (
    "Hips",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
    "Spine",
    "Neck",
    "LeftArm",
    "RightArm",
    "LeftForeArm",
    "RightForeArm",
)


def _check_skeleton(sk: Skeleton) -> None:
    missing = [n for n in _BODY_JOINTS if n not in sk.joints]
    if missing:
        raise SkeletonMismatchError(f"walk needs the Axis Neuron body joints; skeleton {sk.name!r} has no {', '.join(missing)}")
    for foot in ("LeftFoot", "RightFoot"):
        below = [sk.joints[j] for j, parent in enumerate(sk.parents) if parent == sk.index(foot)]
        if below or foot not in sk.end_sites:
            raise SkeletonMismatchError(
                f"walk needs {foot} to end in an End Site (its toe); skeleton {sk.name!r} has "
                f"{'joints ' + ', '.join(below) if below else 'no End Site'} below it"
            )


def walk_take(seconds: float = 60.0, seed: int = 0, params: WalkParameters | None = None, skeleton: Skeleton | None = None) -> Take:
    """A walk of ``seconds``, straight or in laps (see the module docstring), starting and ending mid-stride.

    Args:
        seconds: length of the take (s); at least two frames.
        seed: seed of the per-step variation (0 or more).
        params: the walk's shape.
        skeleton: the avatar (default the Axis Neuron template); needs the Axis body joint names.
    """
    walk = params or WalkParameters()
    sk = skeleton or axis_neuron_skeleton(name="walk")
    _check("seconds", seconds, low=0.0, low_open=True)
    n = int(round(seconds * walk.rate_hz))
    if n < 2:
        raise ConfigError(f"must be at least two frames ({2 / walk.rate_hz:g} s), got {seconds!r}", key="seconds")
    if not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise ConfigError(f"must be a whole number of at least 0, got {seed!r}", key="seed")
    _check_skeleton(sk)
    rng = np.random.Generator(np.random.PCG64(seed))
    idx = {name: sk.index(name) for name in _BODY_JOINTS}
    sides = ("Left", "Right")
    legs = {side: (idx[f"{side}UpLeg"], idx[f"{side}Leg"], idx[f"{side}Foot"]) for side in sides}
    thigh_cm = {side: float(np.linalg.norm(sk.offsets[legs[side][1]])) for side in sides}
    shank_cm = {side: float(np.linalg.norm(sk.offsets[legs[side][2]])) for side in sides}
    reach = {side: thigh_cm[side] + shank_cm[side] - walk.knee_margin_cm for side in sides}
    _, heel_toe = contact_points(sk, (legs["Left"][2], legs["Right"][2]))  # left heel, left toe, right heel, right toe

    # steps: the left heel strikes at cycle starts, the right half a cycle later; lengths, widths and cycles jittered
    t = np.arange(n) / walk.rate_hz
    n_cycles = int(np.ceil(seconds / walk.cycle_s)) + 4
    cycles = walk.cycle_s * (1.0 + walk.step_jitter * rng.standard_normal(n_cycles)).clip(0.8, 1.2)
    left_strikes = -1.5 * walk.cycle_s + np.concatenate([[0.0], np.cumsum(cycles)])
    steps = 0.5 * walk.speed * 100.0 * cycles[:, None] * (1.0 + walk.step_jitter * rng.standard_normal((n_cycles, 2))).clip(0.8, 1.2)
    left_arc = np.concatenate([[0.0], np.cumsum(steps.sum(axis=1))])  # along the centre line, cm
    strikes = {"Left": left_strikes, "Right": left_strikes + 0.5 * np.append(cycles, cycles[-1])}
    arc = {"Left": left_arc, "Right": left_arc + np.append(steps[:, 0], steps[-1, 0])}
    path = _Path(walk.radius_cm)
    feet: dict[str, _Foot] = {}
    for j, side in enumerate(sides):
        hip_x = float(sk.offsets[legs[side][0]][0])
        heading = path.heading(arc[side])
        lateral = hip_x + np.sign(hip_x) * (walk.width_cm + walk.width_jitter_cm * rng.standard_normal(n_cycles + 1))
        flat = path.at(arc[side]) + quat_rotate(_turn(_Y, heading), lateral[:, None] * _X)
        flat[:, 1] = -heel_toe[2 * j + 1][1]  # toe (and heel) on the floor
        feet[side] = _Foot(strikes[side], flat, heading, heel_toe[2 * j], heel_toe[2 * j + 1], walk)

    # pelvis: over each stance ankle at a quarter of its cycle (mid-stance), smoothed; bob, sway, yaw
    mids = sorted(
        (float(strikes[side][i] + 0.25 * feet[side].cycles[i]), float(arc[side][i]))
        for side in sides
        for i in range(len(feet[side].cycles))
    )
    mid_t, mid_arc = np.array(mids).T
    pelvis_arc = _smoothed_path(t, mid_t, mid_arc, 0.3)
    _, left_u = feet["Left"].cycle_fraction(t)
    phase = 2 * np.pi * left_u  # 0 at the left heel strike
    yaw = walk.pelvis_yaw_deg * np.cos(phase)  # about -Y: the left hip forward at the left heel strike
    sway = walk.sway_cm * np.sin(phase - 0.12 * np.pi)  # toward the left foot (+X) in its single support
    bob = -walk.bob_cm * np.cos(2 * phase)  # lowest at the heel strikes, highest in mid-stance
    heading_q = _turn(_Y, path.heading(pelvis_arc))
    pelvis_q = quat_mul(heading_q, _turn(_Y, -yaw))
    pelvis = path.at(pelvis_arc) + quat_rotate(heading_q, sway[:, None] * _X)

    # the highest bobbing pelvis from which both legs reach their planned ankles in every frame
    ankles = {side: feet[side].pose(t) for side in sides}
    hip_offset = {side: quat_rotate(pelvis_q, sk.offsets[legs[side][0]]) for side in sides}
    height = np.inf
    for side in sides:
        d = ankles[side][0] - pelvis - hip_offset[side]
        horizontal = d[:, 0] ** 2 + d[:, 2] ** 2
        if np.any(horizontal >= reach[side] ** 2):
            raise ConfigError("walk strides are longer than the legs reach: lower the speed or shorten the cycle", key="speed")
        room = ankles[side][0][:, 1] + np.sqrt(reach[side] ** 2 - horizontal) - hip_offset[side][:, 1] - bob
        height = min(height, float(room.min()))
    standing = min(
        -(sk.offsets[legs[side][0]][1] + sk.offsets[legs[side][1]][1] + sk.offsets[legs[side][2]][1] + heel_toe[2 * j + 1][1])
        for j, side in enumerate(sides)
    )
    drop = standing - height
    if drop > MAX_PELVIS_DROP * min(reach.values()):
        raise ConfigError(
            f"walking this fast crouches the pelvis {drop:.0f} cm below standing: lower the speed or shorten the cycle", key="speed"
        )
    pelvis[:, 1] = height + bob

    # upper body: trunk counter-rotation, head facing the walk, arms hanging and swinging
    local = quat_identity((n, sk.n_joints))
    local[:, idx["Hips"]] = pelvis_q
    local[:, idx["Spine"]] = _turn(_Y, 1.5 * yaw)
    local[:, idx["Neck"]] = _turn(_Y, -0.5 * yaw)
    for side, sign in (("Left", -1.0), ("Right", 1.0)):
        swing = -sign * walk.arm_swing_deg * np.cos(phase)  # about +X: the left arm back while the left leg leads
        local[:, idx[f"{side}Arm"]] = quat_mul(_turn(_X, swing), _turn(_Z, 80.0 * sign))
        local[:, idx[f"{side}ForeArm"]] = _turn(_Y, 20.0 * sign)  # elbow bent forward
    g = global_rotations(sk, local)
    # legs: two-bone IK from each hip joint to its planned ankle, the knee forward; the foot as planned
    forward = quat_rotate(pelvis_q, _Z)
    for side, (thigh, shank, foot) in legs.items():
        ankle, foot_q = ankles[side]
        hip = pelvis + hip_offset[side]
        d = ankle - hip
        dist = np.linalg.norm(d, axis=-1)
        along = d / dist[:, None]
        ahead = forward - np.sum(forward * along, axis=-1, keepdims=True) * along
        ahead /= np.linalg.norm(ahead, axis=-1, keepdims=True)
        cos_hip = np.clip((thigh_cm[side] ** 2 + dist**2 - shank_cm[side] ** 2) / (2 * thigh_cm[side] * dist), -1.0, 1.0)
        knee = hip + thigh_cm[side] * (cos_hip[:, None] * along + np.sqrt(1.0 - cos_hip**2)[:, None] * ahead)
        hinge = np.cross(ahead, along)  # the knee's axis: +X (the avatar's left) when standing
        g[:, thigh] = _bone_rotations(knee - hip, hinge, sk.offsets[shank])
        g[:, shank] = _bone_rotations(ankle - knee, hinge, sk.offsets[foot])
        g[:, foot] = foot_q
    return Take(sk, motion_from_pose(sk, g, pelvis), 1.0 / walk.rate_hz, f"walk_seed{seed}")
