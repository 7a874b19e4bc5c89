"""Hip translation from foot contact: pin the still contact point, move the hip.

Inertial sensors give orientations, not positions; double-integrating the
accelerometers drifts by metres within seconds. Instead, as the vendor
describes and as is usual for inertial suits, the skeleton walks on its
feet: each frame, the contact point that is still on the floor stays where
it is in the world and the hip is placed so that the pinned point does not
move.

Per foot there are two contact points, in the foot segment's axes: the toe
(the foot's End Site) and the heel (under the ankle, a quarter of the toe
distance behind it). Which one is still: the one whose pinning moves the hip
the way the hip's own accelerometer says it moves. Per frame, with the pose
solved relative to the hip (``c_k``, cm, the four points' positions relative
to the hip):

* **candidates**: a point still in the world moves the hip by ``-(c_k(t) -
  c_k(t-1))``; so each point implies a hip velocity ``v_k = -dc_k / dt``
  (cm/s);
* **prediction**: the hip velocity the tracker holds, ``v``, plus the hip
  module's linear acceleration at the previous pose (its accelerometer in
  the world, gravity removed) times ``dt``; a swinging foot's points imply
  a velocity off it by the foot's own speed;
* **pinned point**: the candidate with the lowest score, ``|v_k - v_pred|``
  plus ``height_cm_s`` cm/s per cm it stands above the lowest point, among
  those within ``gate_cm`` of the lowest; the pin moves only when another
  point scores lower by more than ``switch_cm_s``, or at once when the
  pinned point rises above the gate (hysteresis, so noise
  does not make it hop between two points that are both still, as a flat
  foot's heel and toe); in a step it rolls from heel to toe, then to the
  other foot's heel, whichever of them the foot rolls on;
* **velocity**: ``v`` follows the pinned point's ``v_k`` with the time
  constant ``tau_s`` (0.25 s) from the prediction (a step of ``dt / tau_s``
  of the difference, at most all of it): the accelerometer carries it over
  a frame, the contact holds it over a step; a calibration zeroes it
  (:meth:`StanceTracker.settle`). Following the
  pinned point alone (no accelerometer) would keep a wrongly pinned
  swinging toe pinned: its own velocity would be the prediction;
* **horizontal**: the hip moves by the pinned point's implied displacement,
  so the pinned point keeps its world X, Z and the hip path is continuous
  when the pin moves;
* **vertical**: the lowest of the four points stands on the floor
  (``floor_cm``, default 0): no vertical drift, continuous in time.

When nothing is planted (:attr:`StanceTracker.mode`, counted in
:attr:`StanceTracker.frames_by_mode`):

* **flight** (a jump, a run's flight phase): the pelvis module's specific
  force (``hip_accel`` plus gravity's reaction), low-passed over 25 ms, is
  under :data:`FREE_FALL_G` (0.4 g): nothing carries the body; or, in a
  hold, the hip has carried the lowest point more than ``gate_cm`` off the
  floor (a take-off whose push still holds the pelvis' force up: the feet
  have left the floor, nothing slides, and the hold's leak would slow the
  flight). The hip moves on at the predicted velocity in 3D (the take-off
  velocity with the accelerometer's free fall added: a ballistic path), the
  pin does not move, and no point goes below the floor. The flight ends when
  the force is back over 1.5 times the limit with the lowest point, flown
  on, within ``gate_cm`` of the floor (the landing), where the pin goes at
  once to the best point and the height the hip stands above its contact
  height decays over :data:`LAND_TAU_S`. A force back high in the air (the
  legs pulling on the pelvis as they tuck or swing) does not end it, for at
  most :data:`AIRBORNE_S` at a time: with the hip near still at the top of a
  jump, a tucked foot still relative to it would otherwise read as planted,
  40 cm up;
* **hold** (a swinging or sliding foot): no point within ``gate_cm`` implies
  a velocity within ``slide_cm_s`` (60 cm/s) of the prediction. The hip
  moves at the predicted velocity, leaking to zero over ``hold_tau_s``
  (2 s), for at most :data:`HOLD_MAX_S` (0.5 s); after that the best point
  is pinned again as if still, until its velocity has set the held one
  (``tau_s``), so that a held velocity gone wrong cannot keep the hip off
  every foot for good;
* **still pelvis** (sitting, kneeling, standing): the pelvis module's
  acceleration under 60 cm/s^2 and its rate (``hip_gyro``) under 0.3 rad/s
  for :data:`STILL_S` (0.2 s): the prediction is zero and a point counts as
  still only under :data:`STILL_POINT_CM_S` (15 cm/s), so that dangling,
  swinging feet do not move a seated subject's hip; it holds however long.

While standing, every point is still, nothing switches and the hip stays
put: zero drift. Walking drift comes only from stride errors (segment
orientation errors) and from frames where no point is still (a foot that
slides). Without the hip's acceleration (``hip_accel`` None) the prediction
is the velocity held and no flight is told; without ``hip_gyro`` no still
pelvis. Limits: the vertical while on the floor is the lowest point's, so a
subject seated with the feet off the floor, or kneeling, has the hip as low
as the lowest foot point allows, not the seat's or the knee's height (it
stays bounded, it does not run away); stairs are not modelled.
"""

from __future__ import annotations

import math

import numpy as np

from axisbridge.kinematics.axes import CM_PER_M, GRAVITY, GRAVITY_UP_CM_S2
from axisbridge.kinematics.calc_convert import contact_points, place_points
from axisbridge.model.skeleton import Skeleton

__all__ = ["StanceTracker", "SLIDE_CM_S", "FREE_FALL_G", "AIRBORNE_S", "HOLD_TAU_S", "HOLD_MAX_S"]

_G_CM_S2 = GRAVITY * CM_PER_M

SLIDE_CM_S = 60.0
"""No contact point is still when the best one's score (its implied hip velocity off the prediction, cm/s, plus the
height term) exceeds this: a swinging or sliding foot."""

FREE_FALL_G = 0.4
"""A flight: the pelvis module's specific force below this (g); it ends above 1.5 times this with the lowest point near
the floor."""

AIRBORNE_S = 0.15
"""A flight goes on with the pelvis' force over the free-fall limit (a take-off's push, the legs pulling on the pelvis in
the air) for at most this long (s) at a time while the lowest point is off the floor; then the force decides."""

HOLD_TAU_S = 2.0
"""While no point is still, the held hip velocity leaks to zero with this time constant (s)."""

HOLD_MAX_S = 0.5
"""A moving pelvis holds its velocity for at most this long (s) while no point is still; then the best point is pinned
again as if it were, until its velocity has set the held one (``tau_s``)."""

HOLD_SHARE, HOLD_SHARE_S = 0.5, 1.0
"""Holds over more than this share of the last ``HOLD_SHARE_S`` seconds distrust the held velocity: the best point is
pinned again, as after a long hold (a walk whose held velocity went to zero would otherwise hold at every step)."""

LAND_TAU_S = 0.15
"""After a landing, the hip's height left above the contact height (a flight's error) decays with this time constant (s)."""

STILL_ACCEL_CM_S2 = 60.0
"""A still pelvis: its acceleration, gravity removed, under this (cm/s^2; a tilt error of a few degrees reads as this)."""

STILL_RATE_RAD_S = 0.3
"""A still pelvis: its angular rate under this (rad/s)."""

STILL_S = 0.2
"""The pelvis held still this long (s): the hip is taken as not moving, and a point as still only under :data:`STILL_POINT_CM_S`."""

STILL_POINT_CM_S = 15.0
"""While the pelvis holds still, a contact point is still only if it implies a hip speed under this (cm/s, plus the height term)."""

FORCE_TAU_S = 0.025
"""Time constant (s) of the low-pass on the pelvis' specific force that tells a flight (capture jitter is not one)."""


class StanceTracker:
    """Places the hip so the still contact point stays pinned (see the module docstring).

    Args:
        skeleton: the avatar.
        feet: (left, right) foot joint indices.
        switch_cm_s: hysteresis for moving the pin to another point (cm/s of score).
        floor_cm: floor height in BVH Y (cm).
        gate_cm: points more than this above the lowest are not pinned (cm).
        height_cm_s: score per cm a point stands above the lowest (cm/s per cm).
        tau_s: time constant of the held hip velocity towards the pinned point's (s).
        slide_cm_s: no point is still when none implies a hip velocity within this of the prediction (cm/s).
        free_fall_g: a flight while the pelvis' specific force is under this (g).
        hold_tau_s: time constant (s) of the held velocity's leak to zero while no point is still.
    """

    def __init__(
        self,
        skeleton: Skeleton,
        feet: tuple[int, int],
        switch_cm_s: float = 2.0,
        floor_cm: float = 0.0,
        gate_cm: float = 3.0,
        height_cm_s: float = 2.0,
        tau_s: float = 0.25,
        slide_cm_s: float = SLIDE_CM_S,
        free_fall_g: float = FREE_FALL_G,
        hold_tau_s: float = HOLD_TAU_S,
    ) -> None:
        for name, value in (("tau_s", tau_s), ("hold_tau_s", hold_tau_s)):
            if not value > 0:
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
        self.joints, self.offsets = contact_points(skeleton, feet)
        self.switch_cm_s = switch_cm_s
        self.floor_cm = floor_cm
        self.gate_cm = gate_cm
        self.height_cm_s = height_cm_s
        self.tau_s = tau_s
        self.slide_cm_s = slide_cm_s
        self.free_fall_cm_s2 = free_fall_g * _G_CM_S2
        self.hold_tau_s = hold_tau_s
        self.mode = "contact"
        """'contact' (a point is pinned), 'flight' (free fall: the hip ballistic) or 'hold' (no point still: the hip
        velocity-held)."""
        self.frames_by_mode = {"contact": 0, "flight": 0, "hold": 0}
        """How many :meth:`update` calls ended in each :attr:`mode`."""
        self.pin: int | None = None
        """0..3: left heel, left toe, right heel, right toe (:func:`contact_points`' order); None before the first frame."""
        self.hip = np.zeros(3)
        self.velocity = np.zeros(3)
        """The hip velocity held (cm/s, BVH axes)."""
        self.points_rel = np.zeros((4, 3))
        """The last :meth:`update`'s contact points relative to the hip (cm): add :attr:`hip` for the world's."""
        self.switches = 0
        self._accel = np.zeros(3)  # the last pose's hip acceleration (cm/s^2): it predicts this pose's velocity
        self._last_points = np.zeros((4, 3))
        self._lift = 0.0  # cm the hip stands above its contact height, left from a flight: decays over LAND_TAU_S
        self._force = GRAVITY_UP_CM_S2.copy()  # the low-passed specific force of the pelvis (cm/s^2, world)
        self._still_s = 0.0  # how long the pelvis has held still (s)
        self._hold_s = 0.0  # how long no point has been still (s)
        self._airborne_s = 0.0  # how long the hip has flown with the pelvis' force over the free-fall limit (s)
        self._hold_share = 0.0  # the share of recent steps held, averaged over HOLD_SHARE_S
        self._trust_s = 0.0  # how long the held velocity has followed a pinned point since a reset or a long hold (s)

    @property
    def stance(self) -> str:
        """'left', 'right' or '' before the first frame."""
        return "" if self.pin is None else ("left" if self.pin < 2 else "right")

    def reset(self, hip_xz: tuple[float, float] = (0.0, 0.0)) -> None:
        """Start again, standing, with the hip above ``hip_xz`` (cm, world X and Z) at the next frame."""
        self.pin = None
        self.hip = np.array([hip_xz[0], 0.0, hip_xz[1]])
        self.velocity = np.zeros(3)
        self._accel = np.zeros(3)
        self.mode = "contact"
        self._lift = 0.0
        self._force = GRAVITY_UP_CM_S2.copy()
        self._still_s = self._hold_s = self._trust_s = self._hold_share = self._airborne_s = 0.0

    def settle(self) -> None:
        """The subject holds still now (a calibration): the held hip velocity is zero; the pin and the hip stay.

        A calibration turns the segments at once; the contact points' jump would otherwise read as a velocity.
        """
        self.velocity[:] = 0.0
        self.mode = "contact"
        self._lift = 0.0

    def points(self, pos_rel: np.ndarray, quats: np.ndarray) -> np.ndarray:
        """(..., 4, 3) contact points (cm, BVH axes) from joint positions (..., joints, 3) and global rotations (..., joints, 4).

        Relative to the hip for a pose solved with the hip at 0; in the world for world positions.
        """
        return place_points(pos_rel, quats, self.joints, self.offsets)

    def update(
        self,
        pos_rel: np.ndarray,
        quats: np.ndarray,
        dt: float,
        hip_accel: np.ndarray | None = None,
        hip_gyro: np.ndarray | None = None,
    ) -> np.ndarray:
        """Hip position (3,) in cm, BVH axes, for one pose.

        Args:
            pos_rel: (joints, 3) joint positions with the hip at 0 (cm).
            quats: (joints, 4) global rotations.
            dt: seconds since the last pose.
            hip_accel: (3,) the hip's linear acceleration at this pose (cm/s^2, world BVH axes,
                gravity removed: the hip module's accelerometer), if known; it predicts the next pose's velocity
                and tells a free fall (flight).
            hip_gyro: (3,) the hip module's angular rate at this pose (rad/s, any axes), if known: with
                ``hip_accel`` it tells a still pelvis (:data:`STILL_S`): the prediction is then zero and a point
                still only under :data:`STILL_POINT_CM_S`.
        """
        c = self.points_rel = self.points(pos_rel, quats)
        y = c[:, 1]
        low = float(y.min())
        accel = None if hip_accel is None else np.asarray(hip_accel, dtype=np.float64)
        if self.pin is None:
            self.pin = int(y.argmin())
            self.hip[1] = self.floor_cm - low
        else:
            predicted = self.velocity + self._accel * dt
            free = accel is not None and self._free_fall(accel, dt)
            if free:
                self._airborne_s = 0.0
                self._fly(predicted, low, dt)
            elif self._airborne(predicted, low, dt):
                self._airborne_s += dt
                self._fly(predicted, low, dt)
            else:
                self._stand(c, low, predicted, dt, accel, hip_gyro)
        self.frames_by_mode[self.mode] += 1
        self._last_points = c
        self._accel = np.zeros(3) if accel is None else accel
        return self.hip.copy()

    def _free_fall(self, accel: np.ndarray, dt: float) -> bool:
        """The specific force (``accel`` plus gravity's reaction, cm/s^2), low-passed over :data:`FORCE_TAU_S`, is
        below the free-fall limit: nothing carries the body; a flight goes on while it stays under 1.5 times the limit."""
        self._force += (accel + GRAVITY_UP_CM_S2 - self._force) * min(1.0, dt / FORCE_TAU_S)
        return _length(self._force) < self.free_fall_cm_s2 * (1.5 if self.mode == "flight" else 1.0)

    def _airborne(self, predicted: np.ndarray, low: float, dt: float) -> bool:
        """In a flight or a hold, the pelvis' force over the free-fall limit: the lowest point, flown on at
        ``predicted`` (cm/s) over ``dt``, is more than ``gate_cm`` above the floor (the feet have left it), for at most
        :data:`AIRBORNE_S` at a time."""
        if self.mode == "contact" or self._airborne_s >= AIRBORNE_S:
            return False
        return float(self.hip[1] + predicted[1] * dt) - (self.floor_cm - low) > self.gate_cm

    def _fly(self, predicted: np.ndarray, low: float, dt: float) -> None:
        """A flight step: the hip moves on at the predicted velocity (the accelerometer's free fall on the held
        take-off velocity), in 3D (:meth:`_coast`)."""
        self.mode = "flight"
        self.velocity = predicted
        self._coast(predicted, low, dt)

    def _coast(self, velocity: np.ndarray, low: float, dt: float) -> None:
        """Move the hip by ``velocity`` (cm/s) over ``dt``, in 3D, but not so far down that the lowest point goes
        below the floor."""
        self.hip += velocity * dt
        ground = self.floor_cm - low
        self.hip[1] = max(self.hip[1], ground)
        self._lift = self.hip[1] - ground

    def _stand(
        self, c: np.ndarray, low: float, predicted: np.ndarray, dt: float, accel: np.ndarray | None, gyro: np.ndarray | None
    ) -> None:
        """A step on the floor: pin the still point and move the hip by its implied displacement ('contact'), or,
        when no point moves within ``slide_cm_s`` of the prediction, hold the predicted velocity ('hold'), leaking
        to zero over ``hold_tau_s``. While the pelvis holds still (:data:`STILL_S`) the prediction is zero and the
        limit :data:`STILL_POINT_CM_S`."""
        landing = self.mode == "flight"
        still = accel is not None and gyro is not None and _still(accel, gyro)
        self._still_s = self._still_s + dt if still else 0.0
        pelvis_still = self._still_s >= STILL_S
        limit = STILL_POINT_CM_S if pelvis_still else self.slide_cm_s
        if pelvis_still:
            predicted = np.zeros(3)
        implied = (self._last_points - c) / dt  # (4, 3) the hip's velocity if point k is still
        above = c[:, 1] - low
        off = implied - predicted
        score = np.sqrt(np.add.reduce(off * off, axis=1))  # per point, cm/s
        score += self.height_cm_s * above
        score[above > self.gate_cm] = np.inf
        best = int(score.argmin())
        pin = self.pin
        assert pin is not None
        if best != pin and (landing or score[best] < score[pin] - self.switch_cm_s):
            self.pin = pin = best
            self.switches += 1
        # the held velocity can judge the points: not in a long hold, not before a pinned point has set it, and not
        # when holds have taken most of the last HOLD_SHARE_S (a held velocity gone wrong holds again at once)
        held = self._hold_s < HOLD_MAX_S and self._trust_s >= self.tau_s and self._hold_share < HOLD_SHARE
        hold = float(score[best]) > limit and (held or pelvis_still)
        self._hold_share += (float(hold) - self._hold_share) * min(1.0, dt / HOLD_SHARE_S)
        if hold:
            self._hold_s += dt
            self.mode = "hold"
            self.velocity = predicted * max(0.0, 1.0 - dt / self.hold_tau_s)
            self._coast(self.velocity, low, dt)
            return
        if self._hold_s >= HOLD_MAX_S:
            self._trust_s = 0.0  # a long hold: the velocity held is no judge until the pinned point has set it again
        self._trust_s += dt
        self._hold_s = self._airborne_s = 0.0
        self.mode = "contact"
        step = implied[pin]
        self.velocity = predicted + (step - predicted) * min(1.0, dt / self.tau_s)
        self.hip[::2] += step[::2] * dt  # X and Z
        self._lift *= max(0.0, 1.0 - dt / LAND_TAU_S)
        self.hip[1] = self.floor_cm - low + self._lift


def _still(accel: np.ndarray, gyro: np.ndarray) -> bool:
    """The pelvis holds still: its acceleration (cm/s^2, gravity removed) and its rate (rad/s) under the limits."""
    return _length(accel) < STILL_ACCEL_CM_S2 and _length(gyro) < STILL_RATE_RAD_S


def _length(v: np.ndarray) -> float:
    """The length of the vector ``v`` (3,), as ``np.linalg.norm(v)`` computes it (the square root of ``v . v``)."""
    return math.sqrt(float(v.dot(v)))
