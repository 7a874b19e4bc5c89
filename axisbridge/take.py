"""A take: BVH motion over a skeleton, with its world pose and calc data.

Units and axes (SPEC section 1): ``motion`` is (frames, channels) float64,
exactly BVH MOTION rows: positions in cm, angles in degrees, global BVH axes
for the root (X north, Y up, Z east), parent-local for the others. The
conversions are :mod:`axisbridge.kinematics` on arrays; this module wraps
them for takes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from axisbridge.errors import SkeletonMismatchError
from axisbridge.kinematics.calc_convert import calc_to_motion, motion_to_calc
from axisbridge.kinematics.fk import end_site_positions, forward_kinematics
from axisbridge.kinematics.sensor import SensorModel
from axisbridge.model.calc import CalcData
from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.model.skeleton import Skeleton

__all__ = ["Take", "take_to_calc", "calc_to_take"]


@dataclass(eq=False)
class Take:
    """A skeleton and its motion.

    Attributes:
        skeleton: the hierarchy, offsets and channel layout.
        motion: (frames, channels) float64 BVH MOTION values (cm, degrees).
        frame_time: seconds between frames.
        name: actor / take name (for example the file stem).
    """

    skeleton: Skeleton
    motion: np.ndarray
    frame_time: float
    name: str = ""

    def __post_init__(self) -> None:
        self.motion = np.asarray(self.motion, dtype=np.float64)
        if self.motion.ndim == 1:
            self.motion = self.motion.reshape(1, -1)
        if self.motion.ndim != 2 or self.motion.shape[1] != self.skeleton.n_channels:
            raise SkeletonMismatchError(
                f"motion has shape {self.motion.shape}, skeleton {self.skeleton.name!r} needs (frames, {self.skeleton.n_channels})"
            )
        if not (np.isfinite(self.frame_time) and self.frame_time > 0):
            raise ValueError(f"frame_time must be a positive number of seconds, got {self.frame_time!r}")
        if not self.name:
            self.name = self.skeleton.name

    @property
    def n_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to one past the last frame (frames x frame_time)."""
        return self.n_frames * self.frame_time

    @property
    def times(self) -> np.ndarray:
        """(frames,) seconds of each frame from the first."""
        return np.arange(self.n_frames) * self.frame_time

    def world(self) -> tuple[np.ndarray, np.ndarray]:
        """Global positions (frames, joints, 3) in cm and rotations (frames, joints, 4) s, x, y, z."""
        return forward_kinematics(self.skeleton, self.motion)

    def end_sites(self) -> dict[str, np.ndarray]:
        """Global End Site positions, joint name -> (frames, 3) cm."""
        pos, quat = forward_kinematics(self.skeleton, self.motion)
        return end_site_positions(self.skeleton, pos, quat)

    def to_calc(self, bones: Sequence[str] | None = None, sensor: SensorModel | None = None, causal: bool = False) -> CalcData:
        """Calc data of this take (central differences unless ``causal``)."""
        return take_to_calc(self, bones=bones, sensor=sensor, causal=causal)

    @classmethod
    def from_calc(cls, calc: CalcData, skeleton: Skeleton | None = None) -> Take:
        """The take of calc frames (see :func:`calc_to_take`)."""
        return calc_to_take(calc, skeleton)

    def slice(self, start: int = 0, stop: int | None = None) -> Take:
        return Take(self.skeleton, self.motion[start:stop], self.frame_time, self.name)


def take_to_calc(take: Take, bones: Sequence[str] | None = None, sensor: SensorModel | None = None, causal: bool = False) -> CalcData:
    """Calc data of a whole take (central differences unless ``causal``; see
    :func:`axisbridge.kinematics.calc_convert.motion_to_calc`)."""
    return motion_to_calc(take.skeleton, take.motion, take.frame_time, bones, sensor, causal, take.name)


def calc_to_take(calc: CalcData, skeleton: Skeleton | None = None) -> Take:
    """BVH take from calc data: local angles in each joint's order, hip position from X.

    ``skeleton`` gives offsets and channel layout (default: the Axis Neuron
    template of SPEC section 3, YXZ, hip displacement only).
    """
    sk = skeleton if skeleton is not None else axis_neuron_skeleton(name=calc.name)
    return Take(sk, calc_to_motion(calc, sk), calc.frame_time, calc.name or sk.name)
