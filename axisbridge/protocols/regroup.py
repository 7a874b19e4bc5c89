"""Topic messages back into :class:`~axisbridge.model.frame.Frame` objects.

A hub publishes each source frame as ``bvh/<actor>`` then ``calc/<actor>``
(after a ``skeleton/<actor>`` when one is due). :class:`FrameAssembler`
reverses that for the replay of a recording and for a hub that subscribes to
another hub: it keeps the latest skeleton per actor (the same
:class:`~axisbridge.model.skeleton.Skeleton` object while it does not change, so the
hub downstream sees no spurious change), pairs the bvh and calc messages of
one source frame (same actor, ``frame`` and ``stamp_ns``) and hands out
frames that carry the recorded ``frame``, ``t`` and ``stamp_ns``.

A frame is complete when both halves arrived; otherwise it is handed out when
the next unrelated message arrives, on :meth:`FrameAssembler.flush`, or (in
``eager`` mode, for live streams) as soon as the kinds its actor sends arrived.
Bad payloads and frames of an actor whose skeleton is not yet known are
skipped and counted, never raised; so are the skeletons of actors beyond
``max_actors`` (the state kept per actor is bounded whatever the input).
A dropped bvh or calc message is a break in its actor's stream: the actor's
next frame carries an ``epoch`` one higher, so no derivative spans the loss.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Any

from axisbridge.errors import ProtocolError
from axisbridge.limits import MAX_ACTORS
from axisbridge.model.frame import Frame
from axisbridge.protocols import payload as pl

__all__ = ["FrameAssembler", "MAX_SEQ_GAP"]

log = logging.getLogger(__name__)

WARNING_INTERVAL_S = 5.0
"""Seconds between two warnings about skipped input from one assembler (hostile input must not flood the log)."""

MAX_SEQ_GAP = 1 << 20
"""A ``seq`` jump of at least this many messages (2.4 hours at 120 Hz) is a restart, not a loss: counters stay bounded."""


@dataclass(slots=True, eq=False)
class _Pending:
    actor: str
    frame: int
    stamp_ns: int
    log_time_ns: int
    restamp: int | None
    parts: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def key(self) -> tuple[str, int, int]:
        return (self.actor, self.frame, self.stamp_ns)


class FrameAssembler:
    """Rebuild frames from ``(topic, payload)`` messages.

    Args:
        actors: only these actors (None or empty: all).
        eager: hand a frame out as soon as every kind its actor has sent so far
            arrived (live streams: no added latency; the very first frame of an
            actor goes out with its bvh half only). Otherwise (files) a frame
            waits for both halves or for the next unrelated message.
        max_actors: most actors followed; skeletons of further actors are skipped.

    ``counters``: ``bad_messages``, ``bad_frames``, ``waiting_skeleton``
    (frames before their actor's first skeleton), ``seq_gaps`` (messages
    missing upstream, from ``seq``; a jump of :data:`MAX_SEQ_GAP` or more is
    counted in ``seq_resets`` instead), ``late_halves`` (a calc that came
    after its frame was handed out), ``too_many_actors`` (skeletons of actors
    past ``max_actors``).
    """

    def __init__(self, actors: Collection[str] | None = None, eager: bool = False, max_actors: int = MAX_ACTORS) -> None:
        self.eager = eager
        self.max_actors = max_actors
        self.actors = None if not actors else frozenset(actors)
        self.infos: dict[str, pl.SkeletonInfo] = {}
        self.counters: dict[str, int] = {}
        self._kinds: dict[str, set[str]] = {}
        self._breaks: dict[str, int] = {}  # per actor: frames dropped so far, added to the frames' epoch (each drop is a break)
        self._last_seq: dict[str, int] = {}
        self._last_key: dict[str, tuple[str, int, int]] = {}
        self._pending: _Pending | None = None
        self._last_warning = -1e9

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def _warn(self, message: str, *args: object) -> None:
        """Log a skipped skeleton or frame: a warning at most every :data:`WARNING_INTERVAL_S`, the rest at debug level."""
        now = time.monotonic()
        if now - self._last_warning >= WARNING_INTERVAL_S:
            self._last_warning = now
            log.warning(message + " [counters: %s]", *args, self.counters)
        else:
            log.debug(message, *args)

    def feed(self, topic: str, payload: bytes, log_time_ns: int = 0, stamp_ns: int | None = None) -> list[tuple[Frame, int]]:
        """Take one message; return the frames it completes, each with its log time (ns).

        ``stamp_ns`` replaces the payloads' stamp (a live subscriber stamps on receipt).
        """
        kind, actor = pl.topic_kind(topic), pl.topic_actor(topic)
        if kind not in ("skeleton", "bvh", "calc") or not actor or (self.actors is not None and actor not in self.actors):
            return []
        try:
            d = pl.decode(payload)
        except ProtocolError as err:
            self.count("bad_messages")
            if kind != "skeleton" and actor in self.infos:
                self._break(actor)
            log.debug("%s: message skipped: %s", topic, err)
            return []
        self._check_seq(topic, d)
        if kind == "skeleton":
            if actor not in self.infos and len(self.infos) >= self.max_actors:
                self.count("too_many_actors")
                return []
            out = self.flush()
            try:
                info = pl.skeleton_from_payload(d)
            except ProtocolError as err:
                self.count("bad_messages")
                self._warn("%s: skeleton skipped: %s", topic, err)
                return out
            if not info.same_as(self.infos.get(actor)):
                self.infos[actor] = info
            return out
        if actor not in self.infos:
            self.count("waiting_skeleton")
            return []
        try:
            key = (actor, int(d["frame"]), int(d["stamp_ns"]))
        except (KeyError, TypeError, ValueError):
            self.count("bad_messages")
            return []
        kinds = self._kinds.setdefault(actor, set())
        kinds.add(kind)
        if self._last_key.get(actor) == key:
            self.count("late_halves")
            return []
        out = []
        p = self._pending
        if p is None or p.key != key or kind in p.parts:
            out = self.flush()
            p = self._pending = _Pending(actor, key[1], key[2], log_time_ns, stamp_ns)
        p.parts[kind] = d
        if len(p.parts) == 2 or (self.eager and kinds.issubset(p.parts)):
            out += self.flush()
        return out

    def _check_seq(self, topic: str, d: dict[str, Any]) -> None:
        seq = d.get("seq")
        if not isinstance(seq, int):
            return
        last = self._last_seq.get(topic)
        if last is not None and seq > last + 1:
            if seq - last - 1 < MAX_SEQ_GAP:
                self.count("seq_gaps", seq - last - 1)
            else:  # no upstream loses that many: it restarted its count, or the seq is garbage
                self.count("seq_resets")
        if last is not None or len(self._last_seq) < 3 * self.max_actors:  # three topics per actor
            self._last_seq[topic] = seq

    def flush(self) -> list[tuple[Frame, int]]:
        """Hand out the frame being assembled, if any (a half that never came stays None)."""
        p = self._pending
        self._pending = None
        if p is None:
            return []
        self._last_key[p.actor] = p.key
        try:
            frame = pl.frame_from_payloads(self.infos[p.actor], p.parts.get("bvh"), p.parts.get("calc"), p.restamp)
        except ProtocolError as err:
            self.count("bad_frames")
            self._break(p.actor)
            self._warn("%s frame %d skipped: %s", p.actor, p.frame, err)
            return []
        frame.epoch += self._breaks.get(p.actor, 0)
        return [(frame, p.log_time_ns)]

    def _break(self, actor: str) -> None:
        """A frame of ``actor`` was lost to damage: its next frame starts a new epoch (docs/protocol.md "Breaks")."""
        self._breaks[actor] = self._breaks.get(actor, 0) + 1

    @property
    def pending(self) -> bool:
        """True while a frame waits for its other half."""
        return self._pending is not None
