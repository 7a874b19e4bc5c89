"""Contact with the floor in a truth take: the contact points' motion, the least-moving-point oracle, flights.

Shared by bench_solver.py and bench_drift_floor.py. The four contact points
are the stance tracker's (left heel, left toe, right heel, right toe:
axisbridge.kinematics.calc_convert.contact_points). Every frame step
t-1 -> t, an oracle rule pins one point and is charged that point's world
motion over the step in the truth: a hip placed so that the pinned point
stays still ends the step that far from the truth's hip, however exact the
orientations.
"""

from __future__ import annotations

import numpy as np

from axisbridge.kinematics.calc_convert import contact_points, foot_joints, place_points
from axisbridge.kinematics.fk import forward_kinematics
from axisbridge.take import Take

FLOOR_CM = 5.0
"""A frame is in contact when its lowest contact point is at most this high (cm above y = 0, the retarget's floor)."""
MIN_FLIGHT_S = 0.1
"""Runs of frames without contact shorter than this are not flights (a foot's roll-off, capture noise)."""


def truth_steps(take: Take, fk: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(frames - 1, 4, 2) world X, Z motion (cm) of the 4 contact points over each step, (frames, 4) their heights
    and (frames, 2) the hip's world X, Z; ``fk``: the take's forward kinematics, if at hand."""
    pos, quat = forward_kinematics(take.skeleton, take.motion) if fk is None else fk
    points = _points(take, pos, quat)
    return np.diff(points[..., [0, 2]], axis=0), points[..., 1], pos[:, 0, [0, 2]]


def _points(take: Take, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """(frames, 4, 3) the contact points (cm) of joint positions (frames, joints, 3) and rotations (frames, joints, 4)."""
    feet = foot_joints(take.skeleton)
    if feet is None:
        raise SystemExit(f"{take.name}: no feet")
    return place_points(pos, quat, *contact_points(take.skeleton, feet))


def charge(steps: np.ndarray, pins: np.ndarray, seconds: float) -> dict[str, float]:
    """Path, end error (cm) and end error per minute of the points ``pins`` (one per step) over ``steps``."""
    motion = steps[np.arange(steps.shape[0]), pins]
    end = float(np.linalg.norm(motion.sum(axis=0)))
    return {"slide": float(np.linalg.norm(motion, axis=1).sum()), "end": end, "per_min": end / (seconds / 60)}


def slower_foot(moved: np.ndarray) -> np.ndarray:
    """Per step, the foot (0 left, 1 right) whose better contact point moves less; ``moved``: (steps, 4) cm."""
    return moved.reshape(-1, 2, 2).min(axis=2).argmin(axis=1)


def least_moving(steps: np.ndarray) -> np.ndarray:
    """Per step, the contact point that moves least (``steps``: (steps, 4, 2) cm)."""
    return np.linalg.norm(steps, axis=-1).argmin(axis=1)


def oracle_rules(steps: np.ndarray, heights: np.ndarray) -> dict[str, np.ndarray]:
    """Per step, the point each oracle pins."""
    n = steps.shape[0]
    foot = slower_foot(np.linalg.norm(steps, axis=-1))
    lower = heights[1:].reshape(n, 2, 2)[np.arange(n), foot].argmin(axis=1)
    return {"slower foot, lower point": 2 * foot + lower, "least-moving point": least_moving(steps)}


def contact_frames(heights: np.ndarray, frame_time: float) -> np.ndarray:
    """(frames,) True where a contact point is near the floor; runs without one shorter than a flight count as contact."""
    contact = heights.min(axis=1) <= FLOOR_CM
    for a, b in flights_of(contact):
        if (b - a) * frame_time < MIN_FLIGHT_S:
            contact[a:b] = True
    return contact


def flights_of(contact: np.ndarray) -> list[tuple[int, int]]:
    """(first frame without contact, first frame with contact again) of each run without contact that ends in a landing."""
    edges = np.flatnonzero(np.diff(np.r_[1, contact.astype(np.int8), 1]))
    return [(int(a), int(b)) for a, b in edges.reshape(-1, 2) if a > 0 and b < contact.size]


def contact_offsets(take: Take, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """(frames, 4, 2) X, Z (cm) of the 4 contact points relative to the hip, of the take's (or a solved pose's) world
    joint positions ``pos`` (frames, joints, 3) and global rotations ``quat`` (frames, joints, 4)."""
    return _points(take, pos - pos[:, :1], quat)[..., [0, 2]]


def oracle_hip(steps: np.ndarray, hip: np.ndarray, contact: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(frames, 2) hip X, Z of the least-moving-point oracle over a pose whose contact points sit at ``offsets``
    (frames, 4, 2) from the hip: over each contact step (both frames in contact) the hip moves so that the point
    that moves least in the truth (``steps``) holds still in that pose; over the other steps it follows the truth's
    ``hip`` (a ballistic hip).

    With the truth's own offsets this is the truth's hip less the pinned points' world motion: the oracle that knows
    every orientation. With a solver's offsets it is that oracle's pins on the solver's orientations: how far their
    errors carry a hip pinned the oracle's way (not a floor: a pin held through a stance lets them cancel).
    """
    n = steps.shape[0]
    moved = np.diff(offsets, axis=0)[np.arange(n), least_moving(steps)]
    both = (contact[1:] & contact[:-1])[:, None]
    return hip[0] + np.vstack([np.zeros((1, 2)), np.cumsum(np.where(both, -moved, np.diff(hip, axis=0)), axis=0)])
