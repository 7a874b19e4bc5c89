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
last frame's number, ``t`` and source epoch. A frame whose calc the pipeline
computes breaks the stream when its source's epoch changed (a loop, a
reconnect), its frame number does not increase, its step ``t - t_previous``
is not positive or longer than :func:`max_step` (a gap no derivative should
span), its root moved faster than :data:`MAX_ROOT_SPEED_M_S` or a bone turned
faster than :data:`MAX_ANGULAR_SPEED_RAD_S` (a jump in the motion itself: a
loop seam, a reset), or the frame before it was dropped. At a break the
causal derivatives start again (no velocity or acceleration is computed
across it; X's origin and the floor stay) and the published ``Frame.epoch``
increases; between breaks each derivative takes the actual step between the
frames' ``t``. A frame that brings its own calc (the sensor solver, a
replayed recording, an upstream hub) carries its source's derivatives and
breaks: its epoch is only renumbered so that it increases. A frame holding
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
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from axisbridge.errors import AxisBridgeError, NonFiniteFrameError, SkeletonMismatchError
from axisbridge.kinematics.axes import CM_PER_M
from axisbridge.kinematics.streaming import LiveBvh, LiveCalc
from axisbridge.model.calc import DEFAULT_CALC_FRAME_TIME, CalcData
from axisbridge.model.frame import Frame
from axisbridge.model.presets import calc_bones_for
from axisbridge.model.skeleton import POSITION_CHANNELS, Skeleton

__all__ = ["Pipeline", "MAX_GAP_S", "MAX_ROOT_SPEED_M_S", "MAX_ANGULAR_SPEED_RAD_S", "max_step"]

log = logging.getLogger(__name__)

MAX_GAP_S = 0.1
"""Seconds: the longest step between two frames that derivatives still span (lost frames in between)."""

MAX_ROOT_SPEED_M_S = 20.0
"""m/s: a root faster than this between two frames (no body moves so) is a jump in the motion: a break."""

MAX_ANGULAR_SPEED_RAD_S = 60.0
"""rad/s: a bone turning faster than this between two frames (a hand peaks near 30) is a jump in the motion: a break."""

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
    return bool(_publishable_rows(calc).all())


def _publishable_rows(calc: CalcData) -> np.ndarray:
    """(frames,) bool: each frame's X, V, Q, A, W and contact all publishable (see :func:`_publishable`).

    One check of every frame's values side by side: the largest magnitude
    per frame, which is NaN when any value is (and NaN fails the comparison).
    """
    n = calc.n_frames
    block = np.concatenate([getattr(calc, key).reshape(n, -1) for key in _CALC_KEYS], axis=1)
    ok: np.ndarray = np.abs(block, out=block).max(axis=1) <= F32_MAX
    return ok


def _distance(a: np.ndarray, b: np.ndarray) -> float:
    """``np.linalg.norm(a - b)`` of two vectors, without its checks (the same dot product and square root)."""
    d = a - b
    return math.sqrt(d.dot(d))


class _ValueBlocks:
    """The BVH values of a wave's frames stacked per channel count, each frame's row checked once (see :func:`_publishable`)."""

    def __init__(self, frames: Sequence[Frame], idx: list[int]) -> None:
        groups: dict[int, list[int]] = {}
        for i in idx:
            groups.setdefault(frames[i].values.shape[0], []).append(i)  # type: ignore[union-attr]
        self._where: dict[int, tuple[np.ndarray, int]] = {}  # frame index -> (its block, its row)
        self.ok: dict[int, bool] = {}  # frame index -> its values are publishable
        for members in groups.values():
            block = np.concatenate([frames[i].values for i in members]).reshape(len(members), -1)
            fine = (np.abs(block) <= F32_MAX).all(axis=1).tolist()
            for row, i in enumerate(members):
                self._where[i] = (block, row)
                self.ok[i] = fine[row]
        self._roots: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # (block, columns) by id -> both, the roots

    def root(self, i: int, cols: np.ndarray) -> np.ndarray | None:
        """Frame ``i``'s root position channels ``cols`` (cm; rows of one gather per block, not views of its values), None without any."""
        if not cols.size:
            return None
        block, row = self._where[i]
        kept = self._roots.get((id(block), id(cols)))  # the entry holds both, so neither id is reused while it lives
        if kept is None:
            kept = self._roots[(id(block), id(cols))] = (block, cols, block[:, cols])
        root: np.ndarray = kept[2][row]
        return root

    def rows(self, idx: list[int]) -> np.ndarray:
        """The (len(idx), channels) values of frames ``idx`` (of one skeleton: one channel count, so one block)."""
        block = self._where[idx[0]][0]
        rows = [self._where[i][1] for i in idx]
        return block if rows == list(range(block.shape[0])) else block[rows]


def _calcs_publishable(frames: Sequence[Frame], idx: list[int]) -> dict[int, bool]:
    """Per frame index, whether its calc is publishable (:func:`_finite_calc`): one check per field for one-frame calcs of equal bones."""
    groups: dict[tuple[tuple[int, ...], ...], list[int]] = {}
    ok: dict[int, bool] = {}
    for i in idx:
        calc = frames[i].calc
        assert calc is not None
        if calc.n_frames == 1:
            groups.setdefault((calc.X.shape, calc.V.shape, calc.Q.shape, calc.A.shape, calc.W.shape, calc.contact.shape), []).append(i)
        else:
            ok[i] = _finite_calc(calc)
    for members in groups.values():
        if len(members) == 1:
            ok[members[0]] = _finite_calc(frames[members[0]].calc)  # type: ignore[arg-type]
            continue
        fine = np.ones(len(members), dtype=bool)
        for key in _CALC_KEYS:
            block = np.concatenate([getattr(frames[i].calc, key) for i in members])
            fine &= (np.abs(block) <= F32_MAX).reshape(len(members), -1).all(axis=1)
        ok.update(zip(members, fine.tolist()))
    return ok


class Pipeline:
    """Fills the missing half of each frame, per actor, causally.

    Args:
        frame_time: seconds per frame for frames whose source does not know
            its rate (``Frame.frame_time`` 0); default the calc default, 1/120 s.
        calc_bones: calc bone order to produce from BVH values; None picks
            the skeleton's default (:func:`axisbridge.model.presets.calc_bones_for`).
        body_only: with ``calc_bones`` None, an Axis-Neuron-like skeleton gets
            the 21 body segments only (SPEC section 4, no fingers): about half
            the conversion's work and a third of the calc payload; other
            skeletons keep every joint. Calc frames a source delivers are not
            touched.

    State is kept per skeleton (by value) only while some actor uses it: an
    actor that moves to another skeleton leaves the old one's converter to be
    dropped once no actor is on it, so skeletons that change with every frame
    cost time, not memory.
    """

    def __init__(self, frame_time: float | None = None, calc_bones: tuple[str, ...] | None = None, body_only: bool = False) -> None:
        self.frame_time = frame_time
        self.calc_bones = calc_bones
        self.body_only = bool(body_only)
        self._calc: dict[Skeleton, LiveCalc] = {}  # per canonical skeleton
        self._bvh: dict[Skeleton, LiveBvh] = {}
        self._root_columns: dict[Skeleton, np.ndarray] = {}
        self._canon: dict[Skeleton, Skeleton] = {}  # skeleton object (by identity) -> the first equal one seen
        self._members: dict[Skeleton, list[Skeleton]] = {}  # canonical -> the objects that map to it
        self._users: dict[Skeleton, set[str]] = {}  # canonical -> the actors whose current skeleton equals it
        self._skeleton_of: dict[str, Skeleton] = {}
        self._streams: dict[str, _Stream] = {}
        #: breaks seen, by cause (``epoch``, ``frame``, ``step``, ``jump``, ``nonfinite``, ``skeleton``)
        self.breaks: dict[str, int] = {}

    def _canonical(self, skeleton: Skeleton) -> Skeleton:
        """The first skeleton seen that equals ``skeleton`` (itself if it is the first)."""
        canon = self._canon.get(skeleton)
        if canon is None:
            canon = next((c for c in self._members if c is skeleton or c == skeleton), None)
            if canon is None:
                canon = skeleton
                self._members[canon] = []
                self._users[canon] = set()
            self._members[canon].append(skeleton)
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
        actor's frames are taken in order, in waves of at most one frame per
        actor, so that a frame dropped in one wave breaks the next.
        """
        errors: list[AxisBridgeError | None] = [None] * len(frames)
        with np.errstate(all="ignore"):  # a huge input overflows to inf: found, dropped, counted
            for wave in _rounds(frames, list(range(len(frames)))):
                self._wave(frames, wave, errors)
        return errors

    def _wave(self, frames: Sequence[Frame], wave: list[int], errors: list[AxisBridgeError | None]) -> None:
        """Check, track and fill the frames of one wave (each actor at most once)."""
        shaped: list[int] = []  # the frames whose halves fit their skeletons, in wave order
        for i in wave:
            frame = frames[i]
            self._note_skeleton(frame)
            values = frame.values
            if values is not None:
                values = frame.values = np.asarray(values, dtype=np.float64)
                if values.shape != (frame.skeleton.n_channels,):
                    errors[i] = SkeletonMismatchError(
                        f"actor {frame.actor!r} frame {frame.frame}: {values.size} values, skeleton needs {frame.skeleton.n_channels}"
                    )
                    continue
            elif frame.calc is None:
                errors[i] = SkeletonMismatchError(
                    f"actor {frame.actor!r} frame {frame.frame}: the frame has neither BVH values nor calc data"
                )
                continue
            shaped.append(i)
        blocks = _ValueBlocks(frames, [i for i in shaped if frames[i].values is not None])
        calc_ok = _calcs_publishable(frames, [i for i in shaped if frames[i].calc is not None])
        to_calc: dict[Skeleton, list[int]] = {}
        to_bvh: dict[Skeleton, list[int]] = {}
        steps: dict[int, tuple[float, bool]] = {}  # frame index -> (step since the actor's previous frame, starts a history)
        for i in shaped:
            frame = frames[i]
            values, calc = frame.values, frame.calc
            if not (math.isfinite(frame.t) and (values is None or blocks.ok[i]) and (calc is None or calc_ok[i])):
                errors[i] = self._drop(frame, "its input")
                continue
            skeleton = self._canonical(frame.skeleton)
            own = values is not None and calc is not None
            root = None if own or values is None else blocks.root(i, self._root_columns_of(skeleton))
            steps[i] = self._continue(frame, skeleton, own, root)
            if own:
                continue
            (to_calc if values is not None else to_bvh).setdefault(skeleton, []).append(i)
        for skeleton, idx in to_calc.items():
            self._fill_calc(skeleton, frames, idx, steps, errors, blocks.rows(idx))
        for skeleton, idx in to_bvh.items():
            self._fill_values(skeleton, [frames[i] for i in idx], errors, idx)
            for i in idx:
                f = frames[i]
                if errors[i] is None and not _publishable(f.values):  # type: ignore[arg-type]
                    f.values = None
                    errors[i] = self._drop(f, "the BVH values solved from it")

    def _fill_calc(
        self,
        skeleton: Skeleton,
        frames: Sequence[Frame],
        idx: list[int],
        steps: dict[int, tuple[float, bool]],
        errors: list[AxisBridgeError | None],
        values: np.ndarray,
    ) -> None:
        """Causal calc of the frames ``idx`` (one per actor, ``values`` their rows) of one skeleton; a bone turning too fast restarts its actor."""
        conv = self.converter(skeleton)
        actors = [frames[i].actor for i in idx]
        dt = np.array([steps[i][0] for i in idx])
        restart = np.array([steps[i][1] for i in idx])
        calc = conv.push_many(actors, values, dt, restart)
        spin = np.einsum("abi,abi->ab", calc.W, calc.W).max(axis=1) > MAX_ANGULAR_SPEED_RAD_S**2
        if spin.any() and (jumped := spin & ~restart).any():  # a jump in the rotations: this frame starts new derivatives after all
            rows = np.flatnonzero(jumped)
            redo = conv.push_many([actors[j] for j in rows], values[rows], dt[rows], np.ones(rows.size, dtype=bool))
            for n, j in enumerate(rows.tolist()):
                for key in _CALC_KEYS:
                    getattr(calc, key)[j] = getattr(redo, key)[n]
                self._rebreak(frames[idx[j]], "jump")
        publishable = _publishable_rows(calc).tolist()  # one check of the batch, not one a frame
        # each frame's row as one-frame calc data: views of the batch's arrays, each with its frame axis
        views = [list(getattr(calc, key)[:, None]) for key in _CALC_KEYS]
        bones, origin = calc.bones, calc.origin
        for k, (i, X, V, Q, A, W, contact) in enumerate(zip(idx, *views)):
            f = frames[i]
            if not publishable[k]:
                f.calc = None
                errors[i] = self._drop(f, "the calc computed from it")
                continue
            f.calc = CalcData.trusted(bones, X, V, Q, A, W, contact, self._frame_time(f), [], f.skeleton.name, origin)

    def _frame_time(self, frame: Frame) -> float:
        ft = frame.frame_time
        return ft if ft > 0 else (self.frame_time or DEFAULT_CALC_FRAME_TIME)

    def _continue(self, frame: Frame, skeleton: Skeleton, own: bool, root: np.ndarray | None) -> tuple[float, bool]:
        """Track ``frame``'s actor's continuity; (its step in s, True at a break), and set ``frame.epoch``.

        ``own``: the frame brings its own calc, so only its source's epoch can break it.
        ``root``: the root's position channels (cm) of a frame with BVH values, None without.
        """
        ft = self._frame_time(frame)
        st = self._streams.get(frame.actor)
        if st is None:
            self._streams[frame.actor] = _Stream(frame.epoch, frame.epoch, frame.frame, frame.t, root)
            return ft, True
        dt = frame.t - st.t
        limit = max_step(ft)
        cause = None
        if frame.epoch != st.source_epoch:
            cause = "epoch"
        elif own:
            pass
        elif st.broken is not None:
            cause = st.broken
        elif frame.frame <= st.frame or (frame.frame - st.frame) * ft > limit + 0.5 * ft:
            cause = "frame"
        elif not 0.0 < dt <= limit:
            cause = "step"
        elif root is not None and st.root is not None and _distance(root, st.root) > MAX_ROOT_SPEED_M_S * CM_PER_M * dt:
            cause = "jump"
        if cause is not None:
            self._count_break(cause)
            st.epoch = max(st.epoch + 1, frame.epoch)
            log.debug("actor %r: break at frame %d (%s): epoch %d", frame.actor, frame.frame, cause, st.epoch)
        st.source_epoch, st.frame, st.t, st.root, st.broken = frame.epoch, frame.frame, frame.t, root, None
        frame.epoch = st.epoch
        return (ft if cause is not None else dt), cause is not None

    def _count_break(self, cause: str) -> None:
        self.breaks[cause] = self.breaks.get(cause, 0) + 1

    def _rebreak(self, frame: Frame, cause: str) -> None:
        """``frame``, already tracked, starts a new epoch after all."""
        st = self._streams[frame.actor]
        self._count_break(cause)
        st.epoch += 1
        frame.epoch = st.epoch

    def _root_columns_of(self, skeleton: Skeleton) -> np.ndarray:
        """The value columns of ``skeleton``'s root position channels (cached; empty without any)."""
        cols = self._root_columns.get(skeleton)
        if cols is None:
            root = skeleton.parents.index(-1)
            start = sum(len(c) for c in skeleton.channels[:root])
            cols = self._root_columns[skeleton] = np.array(
                [start + k for k, name in enumerate(skeleton.channels[root]) if name in POSITION_CHANNELS], dtype=np.intp
            )
        return cols

    def _drop(self, frame: Frame, what: str) -> NonFiniteFrameError:
        """A non-publishable frame: its actor's next frame starts new derivatives."""
        st = self._streams.get(frame.actor)
        if st is not None:
            st.broken = "nonfinite"
        return NonFiniteFrameError(
            f"actor {frame.actor!r} frame {frame.frame}: {what} holds NaN, infinity or a value beyond float32; frame dropped"
        )

    def _note_skeleton(self, frame: Frame) -> None:
        """Start a fresh history when an actor's skeleton object changes; drop what no actor uses any more."""
        actor, new = frame.actor, frame.skeleton
        old = self._skeleton_of.get(actor)
        if old is new:
            return
        canon = self._canonical(new)
        self._skeleton_of[actor] = new
        self._users[canon].add(actor)
        if old is None:
            return
        log.info("actor %r: new skeleton %r, restarting its converters", actor, new)
        old_canon = self._canon[old]
        conv = self._calc.get(old_canon)
        if conv is not None:
            conv.reset(actor)
        st = self._streams.get(actor)
        if st is not None:
            st.broken = "skeleton"
        if old_canon is not canon:
            self._users[old_canon].discard(actor)
            if not self._users[old_canon]:
                self._evict(old_canon)
                return
        if not any(s is old for s in self._skeleton_of.values()):
            self._members[old_canon] = [m for m in self._members[old_canon] if m is not old]
            del self._canon[old]

    def _evict(self, canon: Skeleton) -> None:
        """Forget a skeleton no actor is on: its converters and every object that mapped to it."""
        for member in self._members.pop(canon):
            self._canon.pop(member, None)
        self._users.pop(canon, None)
        self._calc.pop(canon, None)
        self._bvh.pop(canon, None)
        self._root_columns.pop(canon, None)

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
        old = self._skeleton_of.pop(actor, None)
        if old is not None:
            canon = self._canon[old]
            self._users[canon].discard(actor)
            if not self._users[canon]:
                self._evict(canon)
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
