"""Lab Streaming Layer sink ``lsl:[PREFIX]?kinds=bvh,calc&hub=NAME&chunk_size=0&max_buffered=360`` (docs/lsl.md).

One LSL outlet per actor and kind, made when the actor's first frame comes
(the skeleton known then): ``bvh`` (the BVH channel values, cm and degrees)
and ``calc`` (X V Q A W per bone, then the foot contacts), float32, stream
type ``MoCap``, named ``"<prefix> <actor> <kind>"``, with the channel labels,
units and types, the skeleton and the acquisition in the XML description as
the XDF MoCap meta-data convention lays them out
(:mod:`axisbridge.protocols.lsl`). The nominal rate is ``1 / frame_time``
(irregular when the frame time is not known). A frame of another skeleton,
calc bone list or rate (more than 1 % off) for an actor replaces the
outlets whose layout changed: the new one has a new ``source_id``.

Timestamps: each frame's ``stamp_ns`` (``time.time_ns()`` when the hub got
it) on LSL's clock, ``pylsl.local_clock() + (stamp_ns - time.time_ns()) *
1e-9`` as read together once (:class:`~axisbridge.protocols.lsl.StampClock`
keeps it right when the wall clock moves and re-anchors a replayed
recording's old stamps at now), never decreasing per outlet: both kinds of
one frame carry the same time, and the step between two frames' times is
the step between their ``stamp_ns``.

Pushes never wait (liblsl copies the sample into each inlet's queue, which
drops the oldest past ``max_buffered`` seconds); building a layout, making
an outlet and closing one (which waits for its connections to close) run in
a worker thread. Needs
pylsl (``pip install "axisbridge[lsl]"``), whose wheels carry liblsl:
without it the sink is refused as it is built
(:class:`~axisbridge.errors.ExtraNotInstalledError`, exit 2).
"""

from __future__ import annotations

import asyncio
import logging
import socket
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any, ClassVar

import numpy as np

from axisbridge.errors import ConfigError, ExtraNotInstalledError
from axisbridge.model.frame import Frame
from axisbridge.model.messages import Publication
from axisbridge.model.skeleton import Skeleton
from axisbridge.plugin.base import Sink
from axisbridge.plugin.options import Option
from axisbridge.plugin.uri import split_uri
from axisbridge.protocols.lsl import KINDS, STREAM_TYPE, Node, StampClock, StreamLayout, bvh_layout, calc_layout, calc_sample

__all__ = ["LslSink", "INSTALL_HINT", "LSL_MULTICAST_PORT", "import_pylsl"]

log = logging.getLogger(__name__)

INSTALL_HINT = 'pip install "axisbridge[lsl]"'
LSL_MULTICAST_PORT = 16571
"""liblsl's discovery port (UDP, lsl_api.cfg ``[ports] MulticastPort``); each outlet binds a TCP and a UDP port from 16572 up."""
_RATE_CHANGE = 0.01  # a frame time this much (relative) off the outlet's makes a new outlet


def import_pylsl() -> ModuleType:
    """The pylsl module; :class:`ExtraNotInstalledError` naming the extra when it (or its liblsl) cannot be loaded."""
    try:
        import pylsl
    except (ImportError, OSError, RuntimeError) as err:  # RuntimeError: pylsl found no liblsl to load
        raise ExtraNotInstalledError(f"the lsl sink needs pylsl: {INSTALL_HINT} ({err})") from None
    return pylsl


@dataclass
class _Outlet:
    layout: StreamLayout
    outlet: Any  # pylsl.StreamOutlet
    sample: np.ndarray  # (1, channels) float32, refilled for every frame
    last: float = 0.0  # the latest timestamp pushed (LSL clock, s)


@dataclass
class _Actor:
    skeleton: Skeleton
    bones: tuple[str, ...]
    frame_time: float
    clock: StampClock
    outlets: dict[str, _Outlet] = field(default_factory=dict)

    def fits(self, frame: Frame) -> bool:
        """True while ``frame`` has the skeleton, calc bones and rate the outlets were made for."""
        if frame.skeleton is not self.skeleton:
            if frame.skeleton != self.skeleton:
                return False
            self.skeleton = frame.skeleton  # an equal copy: the next frames compare by identity
        if frame.calc is not None and frame.calc.bones is not self.bones:
            if frame.calc.bones != self.bones:  # also the first calc for outlets made without
                return False
            self.bones = frame.calc.bones
        ft = frame.frame_time
        return ft == self.frame_time or abs(ft - self.frame_time) <= _RATE_CHANGE * max(ft, self.frame_time)


class LslSink(Sink):
    """Offer every actor's BVH and calc frames as LSL streams."""

    OPTIONS: ClassVar[dict[str, Option]] = {
        "prefix": Option(str, "axisbridge", "stream names are '<prefix> <actor> <kind>'"),
        "kinds": Option(list, list(KINDS), "the streams to offer per actor: bvh, calc"),
        "hub": Option(str, "", "this hub's name in every stream's source_id (default: the host name)"),
        "chunk_size": Option(int, 0, "samples liblsl sends per network chunk (0: every frame as it comes)", minimum=0),
        "max_buffered": Option(int, 360, "seconds of samples each outlet keeps for an inlet that lags (then the oldest go)", minimum=1),
        "max_lag": Option(
            float,
            2.0,
            "seconds a frame's stamp_ns may lie behind now before its times are anchored at now (a replayed recording)",
            minimum=0.01,
        ),
        "manufacturer": Option(str, "Noitom", "desc/acquisition/manufacturer"),
        "model": Option(str, "Perception Neuron", "desc/acquisition/model"),
    }

    queue_size = 256

    def __init__(
        self,
        prefix: str = "axisbridge",
        kinds: list[str] | None = None,
        hub: str = "",
        chunk_size: int = 0,
        max_buffered: int = 360,
        max_lag: float = 2.0,
        manufacturer: str = "Noitom",
        model: str = "Perception Neuron",
    ) -> None:
        if not prefix.strip():
            raise ConfigError("must not be empty: stream names are '<prefix> <actor> <kind>'", key="prefix")
        chosen = tuple(dict.fromkeys(KINDS if kinds is None else kinds))
        bad = [k for k in chosen if k not in KINDS]
        if bad:
            raise ConfigError(f"unknown stream kind {bad[0]!r} (known: {', '.join(KINDS)})", key="kinds")
        if not chosen:
            raise ConfigError(f"needs at least one stream kind ({', '.join(KINDS)})", key="kinds")
        self.pylsl = import_pylsl()
        self.prefix = prefix.strip()
        self.kinds = chosen
        self.hub = hub or socket.gethostname()
        self.chunk_size = int(chunk_size)
        self.max_buffered = int(max_buffered)
        self.max_lag = float(max_lag)
        self.manufacturer, self.model = manufacturer, model
        self.name = f"lsl:{self.prefix}"
        self._actors: dict[str, _Actor] = {}
        self._closed_rebases = 0  # StampClock.rebased of the actors' clocks that were replaced
        self.counters: dict[str, int] = {"pushed": 0, "skipped": 0, "outlets_made": 0, "outlets_replaced": 0}
        self._skip_logged = False

    @property
    def listens(self) -> list[str]:
        """liblsl binds every interface, with no option to narrow it: its discovery port, and a TCP and a UDP port per outlet."""
        return [f"lsl://0.0.0.0:{LSL_MULTICAST_PORT}"]

    @classmethod
    def options_from_uri(cls, uri: str) -> dict[str, Any]:
        _scheme, rest, query = split_uri(uri)
        rest = rest.strip("/")
        return {"prefix": rest, **query} if rest else dict(query)

    # ---------------------------------------------------------------- outlets
    def layouts(self, frame: Frame) -> dict[str, StreamLayout]:
        """The stream layout of every chosen kind for ``frame``'s actor, skeleton, calc bones and rate."""
        common = {"prefix": self.prefix, "hub": self.hub, "manufacturer": self.manufacturer, "model": self.model}
        out: dict[str, StreamLayout] = {}
        for kind in self.kinds:
            if kind == "bvh":
                out[kind] = bvh_layout(frame.actor, frame.skeleton, frame.frame_time, **common)
            elif frame.calc is not None:
                out[kind] = calc_layout(frame.actor, frame.skeleton, frame.calc.bones, frame.frame_time, **common)
        return out

    def stream_info(self, layout: StreamLayout) -> Any:
        """The ``pylsl.StreamInfo`` of ``layout``, its description filled in."""
        lsl = self.pylsl
        info = lsl.StreamInfo(layout.name, STREAM_TYPE, layout.channel_count, layout.rate, lsl.cf_float32, layout.source_id)
        desc = info.desc()
        for node in layout.desc:
            _append(desc, node)
        return info

    def _make(self, layout: StreamLayout) -> Any:
        return self.pylsl.StreamOutlet(self.stream_info(layout), self.chunk_size, self.max_buffered)

    def _swap(self, old: list[Any], layouts: list[StreamLayout]) -> list[Any]:
        """In a worker thread: close the outlets ``old`` (the list is emptied), then make one per layout."""
        while old:
            old.pop()  # the last reference: pylsl's __del__ destroys the outlet here, off the event loop
        return [self._make(layout) for layout in layouts]

    async def _open(self, frame: Frame, actor: _Actor | None) -> _Actor:
        """The outlets for ``frame``'s actor, keeping those whose layout (source_id) is unchanged.

        The layouts (about 10 ms for 59 joints and bones) are built in a worker thread, as are the outlets.
        """
        layouts = await asyncio.to_thread(self.layouts, frame)
        kept = dict(actor.outlets) if actor is not None else {}
        replaced = [kept.pop(k) for k in list(kept) if k not in layouts or kept[k].layout.source_id != layouts[k].source_id]
        fresh = [layout for k, layout in layouts.items() if k not in kept]
        old = [o.outlet for o in replaced]
        for o in replaced:
            o.outlet = None
        made = await asyncio.to_thread(self._swap, old, fresh)
        for layout, outlet in zip(fresh, made):
            kept[layout.kind] = _Outlet(layout, outlet, np.zeros((1, layout.channel_count), dtype=np.float32))
            log.info("lsl: stream %r (%d channels, %g Hz, source_id %s)", layout.name, layout.channel_count, layout.rate, layout.source_id)
        self.counters["outlets_made"] += len(made)
        self.counters["outlets_replaced"] += len(replaced)
        clock = actor.clock if actor is not None else StampClock(self.pylsl.local_clock, max_lag=self.max_lag)
        bones = frame.calc.bones if frame.calc is not None else ()
        new = _Actor(frame.skeleton, bones, frame.frame_time, clock, {k: kept[k] for k in self.kinds if k in kept})
        self._actors[frame.actor] = new
        return new

    # ---------------------------------------------------------------- publish
    async def publish(self, publication: Publication) -> None:
        frame = publication.frame
        if frame is None:
            return
        actor = self._actors.get(frame.actor)
        if actor is None or not actor.fits(frame):
            actor = await self._open(frame, actor)
        self.push(actor, frame)

    def push(self, actor: _Actor, frame: Frame) -> None:
        """Push ``frame`` into ``actor``'s outlets at its stamp's LSL time (a kind the frame lacks is counted as skipped)."""
        t = actor.clock.to_lsl(frame.stamp_ns)
        for kind, out in actor.outlets.items():
            if kind == "bvh":
                if frame.values is None or frame.values.shape != (out.sample.shape[1],):
                    self._skip(frame, kind)
                    continue
                out.sample[0] = frame.values
            else:
                if frame.calc is None or frame.calc.n_frames != 1:
                    self._skip(frame, kind)
                    continue
                calc_sample(frame.calc, out.sample)
            if t > out.last:
                out.last = t
            out.outlet.push_chunk(out.sample, out.last)
            self.counters["pushed"] += 1

    def _skip(self, frame: Frame, kind: str) -> None:
        self.counters["skipped"] += 1
        if not self._skip_logged:
            self._skip_logged = True
            log.warning("lsl: frame %d of %r has no %s data for its stream; skipped (counted as 'skipped')", frame.frame, frame.actor, kind)

    async def stop(self) -> None:
        old: list[Any] = []
        for actor in self._actors.values():
            self._closed_rebases += actor.clock.rebased
            for out in actor.outlets.values():
                old.append(out.outlet)
                out.outlet = None
        self._actors.clear()
        if old:
            await asyncio.to_thread(self._swap, old, [])

    def stats(self) -> dict[str, Any]:
        outlets = [o for a in self._actors.values() for o in a.outlets.values()]
        return {
            "outlets": len(outlets),
            # streams with at least one inlet (liblsl counts no more): the live line's "subs"
            "subscribers": sum(1 for o in outlets if o.outlet is not None and o.outlet.have_consumers()),
            "rebased": self._closed_rebases + sum(a.clock.rebased for a in self._actors.values()),
            **self.counters,
        }


def _append(parent: Any, node: Node) -> None:
    """Append ``node`` (tag, text or children) under the pylsl XML element ``parent``."""
    tag, body = node
    if isinstance(body, str):
        parent.append_child_value(tag, body)
        return
    child = parent.append_child(tag)
    for sub in body:
        _append(child, sub)
