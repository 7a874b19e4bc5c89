"""The per-frame pipeline: every frame leaves with both BVH values and calc data.

* values but no calc: calc is computed causally with
  :class:`axisbridge.kinematics.streaming.LiveCalc` (X, V in N-E-D metres,
  Q global, A in g and W in rad/s in the sensor axes);
* calc but no values: the BVH MOTION line is solved with
  :class:`axisbridge.kinematics.streaming.LiveBvh` (inverse kinematics into
  each joint's own rotation order, cm and degrees);
* both: the frame passes untouched (a replayed recording, a source that
  computes both itself).

Frames are processed in batches (:meth:`Pipeline.process_many`): the frames of
all actors that share a skeleton are converted in one vectorised call, so 8
avatars of one Axis Neuron stream cost about what one costs. Skeletons are
grouped by value (equal joints, channels, offsets and end sites; names may
differ), so actors of separate sources with equal skeletons (eight replays
of one file, say) share one converter and one vectorised call. One
:class:`LiveCalc` per (skeleton, frame time) holds each actor's causal
state (the last frames for the derivatives, the hip origin of X); an actor
whose skeleton object changes starts a fresh history.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np

from axisbridge.errors import SkeletonMismatchError
from axisbridge.hub.frame import Frame
from axisbridge.kinematics.streaming import LiveBvh, LiveCalc
from axisbridge.presets import calc_bones_for
from axisbridge.skeleton import Skeleton
from axisbridge.take import DEFAULT_CALC_FRAME_TIME, CalcData

__all__ = ["Pipeline"]

log = logging.getLogger(__name__)


class Pipeline:
    """Fills the missing half of each frame, per actor, causally.

    Args:
        frame_time: nominal seconds between frames for the causal calc
            converter's derivatives, when the source does not give one.
        calc_bones: calc bone order to produce from BVH values; None picks
            the skeleton's default (:func:`axisbridge.presets.calc_bones_for`).
        body_only: with ``calc_bones`` None, an Axis-Neuron-like skeleton gets
            the 21 body segments only (SPEC section 4, no fingers): about half
            the conversion's work and a third of the calc payload; other
            skeletons keep every joint. Calc frames a source delivers are not
            touched.
    """

    def __init__(self, frame_time: float | None = None, calc_bones: tuple[str, ...] | None = None, body_only: bool = False) -> None:
        self.frame_time = frame_time
        self.calc_bones = calc_bones
        self.body_only = bool(body_only)
        self._calc: dict[tuple[Skeleton, float], LiveCalc] = {}
        self._bvh: dict[Skeleton, LiveBvh] = {}
        self._skeleton_of: dict[str, Skeleton] = {}
        self._canon: dict[Skeleton, Skeleton] = {}  # skeleton object (by identity) -> the first equal one seen
        self._canon_list: list[Skeleton] = []

    def _canonical(self, skeleton: Skeleton) -> Skeleton:
        """The first skeleton seen that equals ``skeleton`` (itself if it is the first)."""
        canon = self._canon.get(skeleton)
        if canon is None:
            canon = next((c for c in self._canon_list if c is skeleton or c == skeleton), None)
            if canon is None:
                canon = skeleton
                self._canon_list.append(skeleton)
            self._canon[skeleton] = canon
        return canon

    def converter(self, skeleton: Skeleton, frame_time: float | None = None) -> LiveCalc:
        """The BVH -> calc converter for this ``skeleton`` object at ``frame_time`` (created on first use).

        :meth:`process_many` converts each frame with the converter of the
        first skeleton it saw that equals the frame's (see :meth:`_canonical`).
        """
        ft = frame_time or self.frame_time or DEFAULT_CALC_FRAME_TIME
        key = (skeleton, ft)
        conv = self._calc.get(key)
        if conv is None:
            bones = self.calc_bones
            if bones is None and self.body_only:
                bones = calc_bones_for(skeleton, 21)
            conv = self._calc[key] = LiveCalc(skeleton, bones=bones, frame_time=ft)
        return conv

    def process(self, frame: Frame, frame_time: float | None = None) -> Frame:
        """Fill one frame (see :meth:`process_many`); raises its error, if any."""
        err = self.process_many([frame], [frame_time])[0]
        if err is not None:
            raise err
        return frame

    def process_many(self, frames: Sequence[Frame], frame_times: Sequence[float | None] | None = None) -> list[SkeletonMismatchError | None]:
        """Fill ``frame.values`` or ``frame.calc`` of every frame in place.

        ``frame_times[i]`` (s) is frame i's source's nominal frame interval
        when it knows one. Returns one entry per frame: None, or the
        :class:`SkeletonMismatchError` that made it unfillable (a frame with
        neither half, or values that do not fit its skeleton); the hub counts
        and skips those. Each actor's frames are taken in order.
        """
        errors: list[SkeletonMismatchError | None] = [None] * len(frames)
        times = list(frame_times) if frame_times is not None else [None] * len(frames)
        to_calc: dict[tuple[Skeleton, float | None], list[int]] = {}
        to_bvh: dict[Skeleton, list[int]] = {}
        for i, frame in enumerate(frames):
            if frame.values is not None and frame.calc is not None:
                continue
            self._note_skeleton(frame)
            if frame.values is not None:
                values = np.asarray(frame.values, dtype=np.float64)
                if values.shape != (frame.skeleton.n_channels,):
                    errors[i] = SkeletonMismatchError(
                        f"actor {frame.actor!r} frame {frame.frame}: {values.size} values, skeleton needs {frame.skeleton.n_channels}"
                    )
                    continue
                frame.values = values
                to_calc.setdefault((self._canonical(frame.skeleton), times[i]), []).append(i)
            elif frame.calc is not None:
                to_bvh.setdefault(self._canonical(frame.skeleton), []).append(i)
            else:
                errors[i] = SkeletonMismatchError(f"actor {frame.actor!r} frame {frame.frame}: the frame has neither BVH values nor calc data")
        for (skeleton, ft), idx in to_calc.items():
            conv = self.converter(skeleton, ft)
            for batch in _rounds(frames, idx):
                calc = conv.push_many([frames[i].actor for i in batch], np.stack([frames[i].values for i in batch]))  # type: ignore[misc]
                for k, i in enumerate(batch):
                    c = frames[i].calc = calc.frame(k)
                    c.name = frames[i].skeleton.name
        for skeleton, idx in to_bvh.items():
            self._fill_values(skeleton, [frames[i] for i in idx], errors, idx)
        return errors

    def _note_skeleton(self, frame: Frame) -> None:
        """Start a fresh history when an actor's skeleton object changes."""
        old = self._skeleton_of.get(frame.actor)
        if old is not frame.skeleton:
            if old is not None:
                log.info("actor %r: new skeleton %r, restarting its converters", frame.actor, frame.skeleton)
                old_canon = self._canonical(old)
                for (sk, _ft), conv in self._calc.items():
                    if sk is old_canon:
                        conv.reset(frame.actor)
            self._skeleton_of[frame.actor] = frame.skeleton

    def _fill_values(self, skeleton: Skeleton, frames: list[Frame], errors: list[SkeletonMismatchError | None], idx: list[int]) -> None:
        conv = self._bvh.get(skeleton)
        if conv is None:
            conv = self._bvh[skeleton] = LiveBvh(skeleton)
        calcs = [f.calc for f in frames]
        first = calcs[0]
        assert first is not None
        if all(c is not None and c.bones == first.bones and c.n_frames == 1 for c in calcs):
            X, V, Q, A, W, contact = (np.concatenate([getattr(c, key) for c in calcs]) for key in ("X", "V", "Q", "A", "W", "contact"))
            stacked = CalcData.trusted(first.bones, X, V, Q, A, W, contact, first.frame_time, [], first.name, first.origin)
            try:
                values = conv.push_many(stacked)
            except SkeletonMismatchError as err:
                for i in idx:
                    errors[i] = err
                return
            for k, f in enumerate(frames):
                f.values = values[k]
            return
        for f, i in zip(frames, idx):  # mixed bone sets: one at a time
            try:
                f.values = np.asarray(conv.push(f.calc), dtype=np.float64)  # type: ignore[arg-type]
            except SkeletonMismatchError as err:
                errors[i] = err

    def forget(self, actor: str) -> None:
        """Drop an actor's converter state (its next frame starts afresh)."""
        for conv in self._calc.values():
            conv.reset(actor)
        self._skeleton_of.pop(actor, None)


def _rounds(frames: Sequence[Frame], idx: list[int]) -> list[list[int]]:
    """Split frame indices into rounds with each actor at most once, keeping each actor's order."""
    rounds: list[list[int]] = []
    depth: dict[str, int] = {}
    for i in idx:
        actor = frames[i].actor
        r = depth.get(actor, 0)
        depth[actor] = r + 1
        if r == len(rounds):
            rounds.append([])
        rounds[r].append(i)
    return rounds
