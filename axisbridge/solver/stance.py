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

While standing, every point is still, nothing switches and the hip stays
put: zero drift. Walking drift comes only from stride errors (segment
orientation errors) and from frames where no point is still (a foot that
slides). Without the hip's acceleration (``hip_accel`` None) the prediction
is the velocity held. Limits: running (flight phases), jumps, stairs and
sitting are not modelled.
"""

from __future__ import annotations

import numpy as np

from axisbridge.kinematics.calc_convert import contact_points, place_points
from axisbridge.model.skeleton import Skeleton

__all__ = ["StanceTracker"]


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
    ) -> None:
        if not tau_s > 0:
            raise ValueError(f"tau_s must be a positive number of seconds, got {tau_s!r}")
        self.joints, self.offsets = contact_points(skeleton, feet)
        self.switch_cm_s = switch_cm_s
        self.floor_cm = floor_cm
        self.gate_cm = gate_cm
        self.height_cm_s = height_cm_s
        self.tau_s = tau_s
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

    def settle(self) -> None:
        """The subject holds still now (a calibration): the held hip velocity is zero; the pin and the hip stay.

        A calibration turns the segments at once; the contact points' jump would otherwise read as a velocity.
        """
        self.velocity[:] = 0.0

    def points(self, pos_rel: np.ndarray, quats: np.ndarray) -> np.ndarray:
        """(..., 4, 3) contact points (cm, BVH axes) from joint positions (..., joints, 3) and global rotations (..., joints, 4).

        Relative to the hip for a pose solved with the hip at 0; in the world for world positions.
        """
        return place_points(pos_rel, quats, self.joints, self.offsets)

    def update(self, pos_rel: np.ndarray, quats: np.ndarray, dt: float, hip_accel: np.ndarray | None = None) -> np.ndarray:
        """Hip position (3,) in cm, BVH axes, for one pose.

        Args:
            pos_rel: (joints, 3) joint positions with the hip at 0 (cm).
            quats: (joints, 4) global rotations.
            dt: seconds since the last pose.
            hip_accel: (3,) the hip's linear acceleration at this pose (cm/s^2, world BVH axes,
                gravity removed: the hip module's accelerometer), if known; it predicts the next pose's velocity.
        """
        c = self.points_rel = self.points(pos_rel, quats)
        y = c[:, 1]
        low = float(np.min(y))
        if self.pin is None:
            self.pin = int(np.argmin(y))
        else:
            implied = (self._last_points - c) / dt  # (4, 3) the hip's velocity if point k is still
            predicted = self.velocity + self._accel * dt
            above = y - low
            score = np.linalg.norm(implied - predicted, axis=1) + self.height_cm_s * above
            score[above > self.gate_cm] = np.inf
            best = int(np.argmin(score))
            pin = self.pin
            if best != pin and score[best] < score[pin] - self.switch_cm_s:
                self.pin = pin = best
                self.switches += 1
            pinned = implied[pin]
            self.velocity = predicted + (pinned - predicted) * min(1.0, dt / self.tau_s)
            self.hip[[0, 2]] += pinned[[0, 2]] * dt
        self.hip[1] = self.floor_cm - low
        self._last_points = c
        self._accel = np.zeros(3) if hip_accel is None else np.asarray(hip_accel, dtype=np.float64)
        return self.hip.copy()
