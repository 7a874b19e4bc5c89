"""BVH -> calc block by block, giving exactly the numbers of the whole-take conversion.

:func:`~axisbridge.kinematics.calc_convert.motion_to_calc` needs the whole
take in memory; :class:`BlockCalc` takes the motion in blocks of any size
and hands back calc rows as soon as they are final, holding a bounded window
whatever the take's length:

* forward kinematics runs on the same blocks of
  :data:`~axisbridge.kinematics.fk.FK_BLOCK_FRAMES` frames from frame 0 as on
  a whole take, so positions and rotations are the same to the bit;
* derivatives (central or causal) reach at most two frames back and two
  ahead, ends included, so each row is computed by
  :func:`~axisbridge.kinematics.calc_convert.calc_arrays` on a window of its
  frames with two frames of context either side (fewer only at the take's
  real ends, where the whole-take conversion has them too);
* Q's sign continuity is carried across blocks (the previous frame and the
  running flip), with the first frame's sign chosen as on a whole take
  (scalar part >= 0, then continuous);
* the take-wide values are given: ``origin`` (the hip at frame 0, cm) and
  ``floor_cm`` (the lowest foot point of the whole take), found by a first
  pass with :func:`take_extent`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from axisbridge.errors import SkeletonMismatchError
from axisbridge.kinematics.calc_convert import calc_arrays, contact_point_positions, foot_joints
from axisbridge.kinematics.fk import FK_BLOCK_FRAMES, forward_kinematics
from axisbridge.kinematics.sensor import SensorModel
from axisbridge.model.calc import CalcData
from axisbridge.model.presets import calc_bones_for
from axisbridge.model.skeleton import Skeleton

__all__ = ["BlockCalc", "take_extent"]

CONTEXT = 2
"""Frames each row's derivatives reach on either side (central and causal, the take's ends included)."""


def take_extent(skeleton: Skeleton, blocks: Iterable[np.ndarray]) -> tuple[np.ndarray | None, float | None]:
    """The hip at frame 0 (cm, None for no frames) and the lowest foot contact point of all frames (cm, None without feet).

    The take-wide values :func:`~axisbridge.kinematics.calc_convert.motion_to_calc` finds, from the motion in blocks.
    """
    root = skeleton.parents.index(-1)
    feet = foot_joints(skeleton)
    origin: np.ndarray | None = None
    floor: float | None = None
    pending = _FkBlocks(skeleton)
    for block in blocks:
        for pos, quat in pending.push(block):
            origin, floor = _extent(skeleton, pos, quat, feet, root, origin, floor)
    for pos, quat in pending.finish():
        origin, floor = _extent(skeleton, pos, quat, feet, root, origin, floor)
    return origin, floor


def _extent(
    skeleton: Skeleton,
    pos: np.ndarray,
    quat: np.ndarray,
    feet: tuple[int, int] | None,
    root: int,
    origin: np.ndarray | None,
    floor: float | None,
) -> tuple[np.ndarray | None, float | None]:
    if origin is None and pos.shape[0]:
        origin = pos[0, root].copy()
    if feet is not None and pos.shape[0]:
        low = float(np.min(contact_point_positions(skeleton, pos, quat, feet)[..., 1]))
        floor = low if floor is None else min(floor, low)
    return origin, floor


class _FkBlocks:
    """Forward kinematics of motion fed in any blocks, run on the whole-take blocks of FK_BLOCK_FRAMES from frame 0."""

    def __init__(self, skeleton: Skeleton) -> None:
        self.skeleton = skeleton
        self._motion: list[np.ndarray] = []
        self._frames = 0

    def push(self, motion: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        out = []
        motion = np.asarray(motion, dtype=np.float64)
        while motion.shape[0]:
            take = min(motion.shape[0], FK_BLOCK_FRAMES - self._frames)
            self._motion.append(motion[:take])
            self._frames += take
            motion = motion[take:]
            if self._frames == FK_BLOCK_FRAMES:
                out.append(self._run())
        return out

    def finish(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return [self._run()] if self._frames else []

    def _run(self) -> tuple[np.ndarray, np.ndarray]:
        block = np.ascontiguousarray(np.concatenate(self._motion)) if len(self._motion) > 1 else np.ascontiguousarray(self._motion[0])
        self._motion.clear()
        self._frames = 0
        return forward_kinematics(self.skeleton, block)


class BlockCalc:
    """Calc data of a take whose motion comes in blocks (see the module notes); rows come out in order.

    Args:
        skeleton: the take's skeleton.
        frame_time: seconds per frame.
        origin: the hip at frame 0 (cm, BVH axes), from :func:`take_extent`.
        floor_cm: the lowest foot point of the take (cm), from :func:`take_extent` (None: no feet).
        bones: calc bone order (default :func:`~axisbridge.model.presets.calc_bones_for`).
        sensor: virtual sensor mounting (default identity).
        causal: backward differences (as live frames) instead of central ones (files).
        name: the calc data's name.
    """

    def __init__(
        self,
        skeleton: Skeleton,
        frame_time: float,
        origin: np.ndarray,
        floor_cm: float | None,
        bones: Sequence[str] | None = None,
        sensor: SensorModel | None = None,
        causal: bool = False,
        name: str = "",
    ) -> None:
        self.skeleton = skeleton
        self.bones = tuple(bones) if bones is not None else calc_bones_for(skeleton)
        missing = [b for b in self.bones if b not in skeleton.joints]
        if missing:
            raise SkeletonMismatchError(f"calc bones not in skeleton {skeleton.name!r}: {', '.join(missing[:5])}")
        self.frame_time = frame_time
        self.origin = np.asarray(origin, dtype=np.float64)
        self.floor = floor_cm
        self.sensor = sensor
        self.causal = causal
        self.name = name
        self._idx = [skeleton.index(b) for b in self.bones]
        self._fk = _FkBlocks(skeleton)
        # the frames held: positions, rotations and signed calc rotations of frames [start, start + len)
        self._pos = np.zeros((0, skeleton.n_joints, 3))
        self._quat = np.zeros((0, skeleton.n_joints, 4))
        self._q = np.zeros((0, len(self.bones), 4))
        self._start = 0  # the first frame held
        self._emitted = 0  # rows handed out so far
        self._last: np.ndarray | None = None  # the previous frame's bone rotations as FK gave them
        self._flip: np.ndarray | None = None  # its running sign flip (bones, 1), the first frame's sign included

    def push(self, motion: np.ndarray) -> CalcData:
        """Take in the next (frames, channels) motion rows; returns the calc rows now final (maybe none)."""
        for pos, quat in self._fk.push(motion):
            self._add(pos, quat)
        return self._rows(final=False)

    def finish(self) -> CalcData:
        """The remaining calc rows (after the last :meth:`push`)."""
        for pos, quat in self._fk.finish():
            self._add(pos, quat)
        return self._rows(final=True)

    def _add(self, pos: np.ndarray, quat: np.ndarray) -> None:
        q = quat[:, self._idx]
        if self._last is None:  # frame 0 keeps its rotation, turned to s >= 0 (then continuous)
            self._flip = np.where(q[:1, :, :1] < 0, -1.0, 1.0)[0]
            steps = np.empty(q.shape[:2] + (1,))
            steps[0] = 1.0
            if q.shape[0] > 1:
                steps[1:, :, 0] = np.where(np.sum(q[1:] * q[:-1], axis=-1) < 0, -1.0, 1.0)
        else:
            both = np.concatenate([self._last[None], q])
            steps = np.where(np.sum(both[1:] * both[:-1], axis=-1) < 0, -1.0, 1.0)[..., None]
        assert self._flip is not None
        flips = np.cumprod(np.concatenate([self._flip[None], steps]), axis=0)[1:]
        self._flip = flips[-1]
        self._last = q[-1].copy()
        self._pos = np.concatenate([self._pos, pos])
        self._quat = np.concatenate([self._quat, quat])
        self._q = np.concatenate([self._q, q * flips])

    def _rows(self, final: bool) -> CalcData:
        held_end = self._start + self._pos.shape[0]
        stop = held_end if final else held_end - CONTEXT
        begin = self._emitted
        if stop <= begin:
            n = len(self.bones)
            vec = np.zeros((0, n, 3))
            return self._calc(vec, vec, np.zeros((0, n, 4)), vec, vec, np.zeros((0, 2)))
        lo = max(self._start, begin - CONTEXT)
        hi = held_end if final else min(held_end, stop + CONTEXT)
        w = slice(lo - self._start, hi - self._start)
        X, V, Q, A, W, contact = calc_arrays(
            self.skeleton,
            self._pos[w],
            self._quat[w],
            self.bones,
            self.frame_time,
            self.origin,
            self.sensor,
            self.causal,
            floor_cm=self.floor if self.floor is not None else 0.0,
            bone_quats=self._q[w],
        )
        rows = slice(begin - lo, stop - lo)
        out = self._calc(X[rows], V[rows], Q[rows], A[rows], W[rows], contact[rows])
        self._emitted = stop
        keep = max(self._start, stop - CONTEXT) - self._start  # the context the next rows need
        self._pos, self._quat, self._q = self._pos[keep:], self._quat[keep:], self._q[keep:]
        self._start += keep
        return out

    def _calc(self, X: np.ndarray, V: np.ndarray, Q: np.ndarray, A: np.ndarray, W: np.ndarray, contact: np.ndarray) -> CalcData:
        return CalcData(self.bones, X, V, Q, A, W, contact, self.frame_time, [], self.name, self.origin)
