"""The per-frame pipeline: every frame leaves with both BVH values and calc data.

* values but no calc: calc is computed causally with
  :class:`axisbridge.kinematics.streaming.LiveCalc` (X, V in N-E-D metres,
  Q global, A in g and W in rad/s in the sensor axes);
* calc but no values: the BVH MOTION line is solved with
  :class:`axisbridge.kinematics.streaming.LiveBvh` (inverse kinematics into
  each joint's own rotation order, cm and degrees);
* both: the frame passes untouched (a replayed recording, a source that
  computes both itself).

Continuity (docs/protocol.md "Breaks"): per actor the pipeline keeps the
last frame's number, ``t`` and source epoch. A frame breaks the stream when
its source's epoch changed (a loop, a reconnect), its frame number does not
increase, its step ``t - t_previous`` is not positive or longer than
:func:`max_step` (a gap no derivative should span), its root moved faster
than :data:`MAX_ROOT_SPEED_M_S` (a jump in the motion itself: a loop seam, a
reset), or the frame before it was dropped as non-finite. At a break the
causal derivatives start again (no velocity or acceleration is computed
across it) and the published ``Frame.epoch`` increases; between breaks each
derivative takes the actual step between the frames' ``t``. A frame holding
a NaN or an infinity, read or computed, is dropped
(:class:`~axisbridge.errors.NonFiniteFrameError`, counted per source by the
hub) and never reaches a sink; so is one with a value beyond float32's range
(the payloads' number type).

Frames are processed in batches (:meth:`Pipeline.process_many`): the frames of
all actors that share a skeleton are converted in one vectorised call, so 8
avatars of one Axis Neuron stream cost about what one costs. Skeletons are
grouped by value (equal joints, channels, offsets and end sites; names may
differ), so actors of separate sources with equal skeletons (eight replays
of one file, say) share one converter and one vectorised call. One
:class:`LiveCalc` per skeleton holds each actor's causal state (the last
frames for the derivatives, the hip origin of X); an actor whose skeleton
object changes starts a fresh history.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from axisbridge.errors import AxisBridgeError, NonFiniteFrameError, SkeletonMismatchError
from axisbridge.hub.frame import Frame
from axisbridge.kinematics.axes import CM_PER_M
from axisbridge.kinematics.streaming import LiveBvh, LiveCalc
from axisbridge.presets import calc_bones_for
from axisbridge.skeleton import POSITION_CHANNELS, Skeleton
from axisbridge.take import DEFAULT_CALC_FRAME_TIME, CalcData

__all__ = ["Pipeline", "MAX_GAP_S", "MAX_ROOT_SPEED_M_S", "max_step"]

log = logging.getLogger(__name__)

MAX_GAP_S = 0.1
"""Seconds: the longest step between two frames that derivatives still span (lost frames in between)."""

MAX_ROOT_SPEED_M_S = 20.0
"""m/s: a root faster than this between two frames (no body moves so) is a jump in the motion: a break."""

_CALC_KEYS = ("X", "V", "Q", "A", "W", "contact")


def max_step(frame_time: float) -> float:
    """The longest step (s) derivatives span on a stream of ``frame_time`` s per frame: 0.1 s, or 2.5 frames if longer."""
    return max(MAX_GAP_S, 2.5 * frame_time)


@dataclass(slots=True, eq=False)
class _Stream:
    """One actor's continuity: the last frame kept and the epochs."""

    source_epoch: int
    epoch: int
    frame: int
    t: float
    root: np.ndarray | None
    broken: str | None = None  # why the next frame breaks the stream (a dropped frame, a new skeleton)


F32_MAX = float(np.finfo(np.float32).max)
"""The payloads carry float32: a value beyond this (or NaN, or infinite) is not publishable."""


def _publishable(values: np.ndarray) -> bool:
    """True when every value is finite and fits a float32 (NaN fails the comparison too)."""
    return bool((np.abs(values) <= F32_MAX).all())


def _finite_calc(calc: CalcData) -> bool:
    return all(_publishable(getattr(calc, key)) for key in _CALC_KEYS)


class Pipeline:
    """Fills the missing half of each frame, per actor, causally.

    Args:
        frame_time: seconds per frame for frames whose source does not know
            its rate (``Frame.frame_time`` 0); default the calc default, 1/120 s.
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
        self._calc: dict[Skeleton, LiveCalc] = {}
        self._bvh: dict[Skeleton, LiveBvh] = {}
        self._skeleton_of: dict[str, Skeleton] = {}
        self._streams: dict[str, _Stream] = {}
        self._canon: dict[Skeleton, Skeleton] = {}  # skeleton object (by identity) -> the first equal one seen
        self._canon_list: list[Skeleton] = []
        self._root_columns: dict[Skeleton, np.ndarray] = {}
        #: breaks seen, by cause (``epoch``, ``frame``, ``step``, ``jump``, ``nonfinite``, ``skeleton``)
        self.breaks: dict[str, int] = {}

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

    def converter(self, skeleton: Skeleton) -> LiveCalc:
        """The BVH -> calc converter for this ``skeleton`` object (created on first use).

        :meth:`process_many` converts each frame with the converter of the
        first skeleton it saw that equals the frame's (see :meth:`_canonical`).
        """
        conv = self._calc.get(skeleton)
        if conv is None:
            bones = self.calc_bones
            if bones is None and self.body_only:
                bones = calc_bones_for(skeleton, 21)
            conv = self._calc[skeleton] = LiveCalc(skeleton, bones=bones, frame_time=self.frame_time or DEFAULT_CALC_FRAME_TIME)
        return conv

    def process(self, frame: Frame) -> Frame:
        """Fill one frame (see :meth:`process_many`); raises its error, if any."""
        err = self.process_many([frame])[0]
        if err is not None:
            raise err
        return frame

    def process_many(self, frames: Sequence[Frame]) -> list[AxisBridgeError | None]:
        """Fill ``frame.values`` or ``frame.calc`` of every frame in place and set its published ``epoch``.

        Returns one entry per frame: None, or the error that made it
        unpublishable: a :class:`SkeletonMismatchError` (a frame with neither
        half, or values that do not fit its skeleton) or a
        :class:`NonFiniteFrameError`; the hub counts and skips those. Each
        actor's frames are taken in order.
        """
        errors: list[AxisBridgeError | None] = [None] * len(frames)
        to_calc: dict[Skeleton, list[int]] = {}
        to_bvh: dict[Skeleton, list[int]] = {}
        steps: dict[int, tuple[float, bool]] = {}  # frame index -> (step since the actor's previous frame, starts a history)
        for i, frame in enumerate(frames):
            self._note_skeleton(frame)
            values, calc = frame.values, frame.calc
            if values is not None:
                values = frame.values = np.asarray(values, dtype=np.float64)
                if values.shape != (frame.skeleton.n_channels,):
                    errors[i] = SkeletonMismatchError(
                        f"actor {frame.actor!r} frame {frame.frame}: {values.size} values, skeleton needs {frame.skeleton.n_channels}"
                    )
                    continue
            elif calc is None:
                errors[i] = SkeletonMismatchError(f"actor {frame.actor!r} frame {frame.frame}: the frame has neither BVH values nor calc data")
                continue
            if not (np.isfinite(frame.t) and (values is None or _publishable(values)) and (calc is None or _finite_calc(calc))):
                errors[i] = self._drop(frame, "its input")
                continue
            skeleton = self._canonical(frame.skeleton)
            steps[i] = self._continue(frame, skeleton)
            if values is not None and calc is not None:
                continue
            if values is not None:
                to_calc.setdefault(skeleton, []).append(i)
            else:
                to_bvh.setdefault(skeleton, []).append(i)
        with np.errstate(all="ignore"):  # a huge input overflows to inf: found below, dropped, counted
            self._convert(frames, errors, steps, to_calc, to_bvh)
        return errors

    def _convert(self, frames: Sequence[Frame], errors: list[AxisBridgeError | None], steps: dict[int, tuple[float, bool]],
                 to_calc: dict[Skeleton, list[int]], to_bvh: dict[Skeleton, list[int]]) -> None:
        """Compute the missing halves (see :meth:`process_many`)."""
        for skeleton, idx in to_calc.items():
            conv = self.converter(skeleton)
            for batch in _rounds(frames, idx):
                dt = np.array([steps[i][0] for i in batch])
                restart = np.array([steps[i][1] for i in batch])
                calc = conv.push_many([frames[i].actor for i in batch], np.stack([frames[i].values for i in batch]), dt, restart)  # type: ignore[misc]
                for k, i in enumerate(batch):
                    f = frames[i]
                    c = f.calc = calc.frame(k)
                    c.name = f.skeleton.name
                    c.frame_time = self._frame_time(f)
                    if not _finite_calc(c):
                        f.calc = None
                        errors[i] = self._drop(f, "the calc computed from it")
                        conv.reset(f.actor)  # the window holds the non-finite record: a new history
        for skeleton, idx in to_bvh.items():
            self._fill_values(skeleton, [frames[i] for i in idx], errors, idx)
            for i in idx:
                f = frames[i]
                if errors[i] is None and not _publishable(f.values):  # type: ignore[arg-type]
                    f.values = None
                    errors[i] = self._drop(f, "the BVH values solved from it")

    def _frame_time(self, frame: Frame) -> float:
        ft = frame.frame_time
        return ft if ft > 0 else (self.frame_time or DEFAULT_CALC_FRAME_TIME)

    def _continue(self, frame: Frame, skeleton: Skeleton) -> tuple[float, bool]:
        """Track ``frame``'s actor's continuity; (its step in s, True at a break), and set ``frame.epoch``."""
        ft = self._frame_time(frame)
        root = self._root(frame, skeleton)
        st = self._streams.get(frame.actor)
        if st is None:
            self._streams[frame.actor] = _Stream(frame.epoch, frame.epoch, frame.frame, frame.t, root)
            return ft, True
        dt = frame.t - st.t
        limit = max_step(ft)
        cause = None
        if st.broken is not None:
            cause = st.broken
        elif frame.epoch != st.source_epoch:
            cause = "epoch"
        elif frame.frame <= st.frame or (frame.frame - st.frame) * ft > limit + 0.5 * ft:
            cause = "frame"
        elif not 0.0 < dt <= limit:
            cause = "step"
        elif root is not None and st.root is not None and float(np.linalg.norm(root - st.root)) > MAX_ROOT_SPEED_M_S * CM_PER_M * dt:
            cause = "jump"
        if cause is not None:
            self.breaks[cause] = self.breaks.get(cause, 0) + 1
            st.epoch = max(st.epoch + 1, frame.epoch)
            log.debug("actor %r: break at frame %d (%s): epoch %d", frame.actor, frame.frame, cause, st.epoch)
        st.source_epoch, st.frame, st.t, st.root, st.broken = frame.epoch, frame.frame, frame.t, root, None
        frame.epoch = st.epoch
        return (ft if cause is not None else dt), cause is not None

    def _root(self, frame: Frame, skeleton: Skeleton) -> np.ndarray | None:
        """The root's position channels (cm) of a frame with BVH values, None without."""
        if frame.values is None:
            return None
        cols = self._root_columns.get(skeleton)
        if cols is None:
            root = skeleton.parents.index(-1)
            start = sum(len(c) for c in skeleton.channels[:root])
            cols = self._root_columns[skeleton] = np.array(
                [start + k for k, name in enumerate(skeleton.channels[root]) if name in POSITION_CHANNELS], dtype=np.intp)
        return frame.values[cols] if cols.size else None

    def _drop(self, frame: Frame, what: str) -> NonFiniteFrameError:
        """A non-finite frame: its actor's next frame starts new derivatives."""
        st = self._streams.get(frame.actor)
        if st is not None:
            st.broken = "nonfinite"
        return NonFiniteFrameError(f"actor {frame.actor!r} frame {frame.frame}: {what} holds NaN or infinity; frame dropped")

    def _note_skeleton(self, frame: Frame) -> None:
        """Start a fresh history when an actor's skeleton object changes."""
        old = self._skeleton_of.get(frame.actor)
        if old is not frame.skeleton:
            if old is not None:
                log.info("actor %r: new skeleton %r, restarting its converters", frame.actor, frame.skeleton)
                conv = self._calc.get(self._canonical(old))
                if conv is not None:
                    conv.reset(frame.actor)
                st = self._streams.get(frame.actor)
                if st is not None:
                    st.broken = "skeleton"
            self._skeleton_of[frame.actor] = frame.skeleton

    def _fill_values(self, skeleton: Skeleton, frames: list[Frame], errors: list[AxisBridgeError | None], idx: list[int]) -> None:
        conv = self._bvh.get(skeleton)
        if conv is None:
            conv = self._bvh[skeleton] = LiveBvh(skeleton)
        calcs = [f.calc for f in frames]
        first = calcs[0]
        assert first is not None
        if all(c is not None and c.bones == first.bones and c.n_frames == 1 for c in calcs):
            X, V, Q, A, W, contact = (np.concatenate([getattr(c, key) for c in calcs]) for key in _CALC_KEYS)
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
        self._streams.pop(actor, None)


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
