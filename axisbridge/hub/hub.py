"""The asyncio hub: several sources and actors in, one fan-out to every sink.

docs/architecture.md walks one frame through the files, step by step; this
module is its steps 6 to 9.

Each source runs as a task iterating ``source.frames()``; each frame goes
through the :class:`~axisbridge.hub.pipeline.Pipeline` (so it has both BVH
values and calc), is encoded once (:mod:`axisbridge.protocols.payload`) into
``skeleton/<actor>`` (at start, on a new skeleton and at least every
``skeleton_interval`` seconds, of the source's timeline ``t`` and of the
hub's clock alike, so that a replay sends it with the frames the recording
did), ``bvh/<actor>`` and ``calc/<actor>``
messages, and the resulting :class:`~axisbridge.model.messages.Publication` is
put, without waiting, into every sink's bounded queue (or, for a sink that
can never block, such as the ZeroMQ PUB sink, handed to its ``publish_now``
right away: no queue, no task switch). A full queue drops its
OLDEST publication and counts it for that sink only; a sink whose ``publish``
raises is logged and counted and keeps receiving, unless it has declared
itself failed (``Sink.failed``: a recording that could not be written), which
then receives nothing more (``undelivered`` counts what it missed). A
``status`` publication (fps per actor, drops per sink, source states) goes
out every ``status_interval`` seconds on absolute deadlines.

Sources are supervised: one that raises an error the user must fix is
``failed``; one that raises anything else is restarted after a capped
back-off. Each brings at most ``max_actors`` actors (docs/plugins.md).

The hub stops when :meth:`Hub.stop` is called (the CLI wires SIGINT/SIGTERM to
it), when ``duration`` elapses, or by itself when every source has finished.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import time
from collections.abc import AsyncGenerator, AsyncIterator, Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from axisbridge.errors import AxisBridgeError, NonFiniteFrameError
from axisbridge.hub.pipeline import Pipeline
from axisbridge.hub.profile import DEQUEUE, ENCODE, FILL, StageProfile
from axisbridge.model.frame import Frame
from axisbridge.model.messages import Message, Publication
from axisbridge.model.states import SourceState
from axisbridge.plugin.base import Plugin, Sink, Source
from axisbridge.protocols import payload

__all__ = ["Hub", "HubStatus"]

log = logging.getLogger(__name__)

#: frames a source may hand over without suspending before the hub lets other tasks run
_BURST = 64
#: frames waiting for the pipeline before the oldest is dropped (counted as the "hub" drop)
INGEST_QUEUE_SIZE = 1024
MAX_ACTORS_PER_SOURCE = 32
"""Distinct actors a source may bring (frames of further ones are dropped and counted as ``refused_actors``)."""
RESTART_MIN_S = 0.1
"""Seconds before the first restart of a source that failed unexpectedly (doubling per failure)."""
RESTART_MAX_S = 10.0
"""The longest restart back-off; a source that ran at least this long before failing restarts after RESTART_MIN_S."""

HubStatus = dict[str, Any]
"""What :meth:`Hub.status` returns: ``fps`` {actor: Hz}, ``dropped`` {sink: n},
``sources`` {name: state}, ``sinks`` {name: counters and the sink's stats()},
``source_stats`` {name: the source's stats()}, ``ingest_dropped`` (frames the
pipeline could not keep up with), ``breaks`` {cause: n} (docs/protocol.md "Breaks")."""


class _RateLimitedLog:
    """Log a repeating fault at most once per ``interval`` seconds per key, with a count."""

    def __init__(self, interval: float = 5.0) -> None:
        self.interval = interval
        self._last: dict[str, tuple[float, int]] = {}

    def __call__(self, key: str, msg: str, *args: object, exc_info: bool | BaseException = False) -> None:
        now = time.monotonic()
        last, suppressed = self._last.get(key, (-1e18, 0))
        if now - last >= self.interval:
            extra = f" ({suppressed} more since the last report)" if suppressed else ""
            log.warning(msg + extra, *args, exc_info=exc_info)
            self._last[key] = (now, 0)
        else:
            self._last[key] = (last, suppressed + 1)


@dataclass(slots=True, eq=False)
class _SinkSlot:
    name: str
    sink: Sink
    queue: asyncio.Queue[Publication]
    dropped: int = 0
    errors: int = 0
    published: int = 0
    undelivered: int = 0  # publications not given to a sink that has failed (Sink.failed)
    task: asyncio.Task[None] | None = None
    inline: bool = False


@dataclass(slots=True, eq=False)
class _SourceSlot:
    name: str
    source: Source
    task: asyncio.Task[None] | None = None
    actors: set[str] = field(default_factory=set)
    restarts: int = 0


@dataclass(slots=True, eq=False)
class _Actor:
    """Per-actor publishing state: topics, sequence numbers, skeleton schedule, frame count."""

    name: str
    topic_skeleton: str
    topic_bvh: str
    topic_calc: str
    skeleton: Any = None
    skeleton_sent: float = -1e18  # hub clock (s) of the last skeleton message
    skeleton_t: float = float("-inf")  # the source timeline's t (s) of that message's frame
    seq_skeleton: int = 0
    seq_bvh: int = 0
    seq_calc: int = 0
    frames: int = 0
    fps_frames: int = 0
    fps: float = 0.0


def _freeze_gc(generation: int = 2) -> None:
    """Collect (up to ``generation``), then move every surviving object to the collector's permanent generation."""
    gc.collect(generation)
    gc.freeze()


def _unique_names(plugins: Sequence[Plugin]) -> list[str]:
    names: list[str] = []
    for p in plugins:
        base = p.name or p.plugin_name or type(p).__name__
        name, k = base, 2
        while name in names:
            name, k = f"{base}#{k}", k + 1
        names.append(name)
    return names


def _plain(value: Any) -> Any:
    """A msgpack-safe copy of a stats value (numpy scalars -> Python numbers)."""
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "item"):
        return value.item()
    return str(value)


class Hub:
    """Runs sources into sinks.

    Args:
        sources: the frame producers (each becomes one task).
        sinks: the consumers (each gets its own queue of ``sink.queue_size``).
        status_interval: seconds between ``status`` publications (at most 1).
        skeleton_interval: the longest gap between two ``skeleton/<actor>`` messages.
        drain_timeout: seconds a stopping hub waits for sinks to empty their queues.
        on_status: called with :meth:`status` after every status tick (the terminal line).
        pipeline: the frame filler; a fresh :class:`Pipeline` by default.
        freeze_gc: collect once and :func:`gc.freeze` every object alive when the
            hub starts and again after its first status tick (the loaded takes,
            skeletons, converters, modules), so the cyclic garbage collector's
            full passes only walk what was allocated since: they otherwise stall
            the loop for milliseconds. Process-wide; ``axisbridge serve`` sets it.
        max_actors: distinct actors each source may bring; frames of further ones
            are dropped and counted (``refused_actors``), so no input grows the
            hub's state (converters, sequence numbers, the status) without bound.
        profile: mark every frame's way through the hub
            (:class:`~axisbridge.hub.profile.StageProfile`, :attr:`profile`);
            each status then carries ``profile``, the stage times of the frames
            since the last one.

    A source that raises an :class:`~axisbridge.errors.AxisBridgeError` is
    ``failed`` for good; one that raises anything else is closed and started
    again after a back-off doubling from :data:`RESTART_MIN_S` to
    :data:`RESTART_MAX_S` (state ``restarting``, ``restarts`` in its status),
    while every other source keeps running.
    """

    def __init__(
        self,
        sources: Sequence[Source],
        sinks: Sequence[Sink],
        *,
        status_interval: float = 1.0,
        skeleton_interval: float = 1.0,
        drain_timeout: float = 2.0,
        on_status: Callable[[HubStatus], None] | None = None,
        pipeline: Pipeline | None = None,
        freeze_gc: bool = False,
        max_actors: int = MAX_ACTORS_PER_SOURCE,
        profile: bool = False,
    ) -> None:
        if not sources:
            raise ValueError("a hub needs at least one source")
        if not (0 < status_interval <= 1.0):
            raise ValueError(f"status_interval must be in (0, 1] seconds, got {status_interval!r}")
        if not (0 < skeleton_interval <= 1.0):
            raise ValueError(f"skeleton_interval must be in (0, 1] seconds, got {skeleton_interval!r}")
        self.status_interval = float(status_interval)
        self.skeleton_interval = float(skeleton_interval)
        self.drain_timeout = float(drain_timeout)
        self.on_status = on_status
        self.pipeline = pipeline or Pipeline()
        self.freeze_gc = bool(freeze_gc)
        self.max_actors = int(max_actors)
        self._sources = [_SourceSlot(n, s) for n, s in zip(_unique_names(sources), sources)]
        self._sink_list = list(sinks)
        self._sinks: list[_SinkSlot] = []
        self._actors: dict[str, _Actor] = {}
        self._status_seq = 0
        self._fps_time = time.monotonic()
        self._stop_requested = False
        self._stop_event: asyncio.Event | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._sources_left = 0
        self._last_failure: BaseException | None = None  # when every source failed, run() raises this one
        self._ratelog = _RateLimitedLog()
        self._ingest: asyncio.Queue[tuple[_SourceSlot, Frame, int]] | None = None
        self._ingest_dropped = 0
        self._process_task: asyncio.Task[None] | None = None
        self._profiling = bool(profile)
        #: the stage profile of this run (None unless ``profile``); set when :meth:`run` starts the sinks
        self.profile: StageProfile | None = None
        self.running = False

    # ------------------------------------------------------------ control
    def stop(self) -> None:
        """Ask the hub to stop gracefully; safe from a signal handler or another thread."""
        self._stop_requested = True
        if self._loop is not None and self._stop_event is not None:
            try:
                running = asyncio.get_running_loop()
            except RuntimeError:
                running = None
            if running is self._loop:
                self._stop_event.set()
            else:
                self._loop.call_soon_threadsafe(self._stop_event.set)

    async def run(self, duration: float | None = None) -> None:
        """Start the sinks, run until stopped / ``duration`` seconds / every source finished, then shut down.

        Raises the first sink ``start()`` error, or, when every source failed,
        the first source's error (after a clean shutdown).
        """
        if duration is not None and not duration > 0:
            raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
        self._loop = asyncio.get_running_loop()
        self._stop_event = asyncio.Event()
        if self._stop_requested:
            self._stop_event.set()
        names = _unique_names(self._sink_list)
        started: list[_SinkSlot] = []
        self.running = True
        status_task: asyncio.Task[None] | None = None
        try:
            for name, sink in zip(names, self._sink_list):
                slot = _SinkSlot(name, sink, asyncio.Queue(maxsize=max(1, int(sink.queue_size))), inline=bool(sink.inline))
                await sink.start()
                started.append(slot)
            self._sinks = started
            if self._profiling:
                self.profile = StageProfile([s.name for s in started])
            for slot in started:
                if not slot.inline:
                    slot.task = asyncio.create_task(self._consume(slot), name=f"sink {slot.name}")
            self._fps_time = time.monotonic()
            self._sources_left = len(self._sources)
            self._last_failure = None
            self._ingest = asyncio.Queue(maxsize=INGEST_QUEUE_SIZE)
            self._process_task = asyncio.create_task(self._process_loop(), name="hub pipeline")
            for src in self._sources:
                src.task = asyncio.create_task(self._run_source(src), name=f"source {src.name}")
            status_task = asyncio.create_task(self._status_loop(), name="hub status")
            if self.freeze_gc:
                _freeze_gc()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stop_event.wait(), duration)
        finally:
            await self._shutdown(started, status_task)
            self.running = False
        failed = [s for s in self._sources if s.source.state == SourceState.FAILED]
        if failed and len(failed) == len(self._sources) and self._last_failure is not None:
            raise self._last_failure

    async def _shutdown(self, started: list[_SinkSlot], status_task: asyncio.Task[None] | None) -> None:
        tasks = [s.task for s in self._sources if s.task is not None]
        for t in tasks:
            t.cancel()
        if status_task is not None:
            status_task.cancel()
            tasks.append(status_task)
        await asyncio.gather(*tasks, return_exceptions=True)
        for src in self._sources:
            try:
                await src.source.close()
            except Exception:
                log.exception("source %s: close failed", src.name)
        process = self._process_task
        if process is not None:
            if self._ingest is not None and not process.done():
                # frames already received still go out
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._ingest.join(), self.drain_timeout)
            process.cancel()
            await asyncio.gather(process, return_exceptions=True)
        if started:
            self._publish_status()  # a last status, so recordings end with the final counters
        joins = [asyncio.create_task(s.queue.join()) for s in started if s.task is not None]
        if joins:
            _done, pending = await asyncio.wait(joins, timeout=self.drain_timeout)
            for t in pending:
                t.cancel()
            if pending:
                log.warning("%d sink(s) still had queued publications after %.1f s; discarding them", len(pending), self.drain_timeout)
        consumers = [s.task for s in started if s.task is not None]
        for t in consumers:
            t.cancel()
        await asyncio.gather(*consumers, *joins, return_exceptions=True)
        for slot in started:
            try:
                await slot.sink.stop()
            except Exception:
                log.exception("sink %s: stop failed", slot.name)

    # ------------------------------------------------------------ sources
    async def _run_source(self, slot: _SourceSlot) -> None:
        """Run a source until it finishes or fails for good, restarting it after unexpected faults (capped back-off)."""
        src = slot.source
        ingest = self._ingest
        assert ingest is not None
        delay = RESTART_MIN_S
        try:
            while True:
                started = time.monotonic()
                fault = await self._source_pass(slot)
                if fault is None:
                    if src.state != SourceState.FAILED:
                        src.state = SourceState.FINISHED
                    log.info("source %s finished", slot.name)
                    return
                if isinstance(fault, AxisBridgeError):  # the user's to fix: said once, not retried
                    src.state = SourceState.FAILED
                    self._last_failure = fault
                    if all(s.source.state == SourceState.FAILED for s in self._sources):  # the last one: run() raises it
                        log.debug("source %s failed: %s", slot.name, fault)
                    else:
                        log.error("source %s failed: %s", slot.name, fault)
                    return
                if time.monotonic() - started >= RESTART_MAX_S:
                    delay = RESTART_MIN_S
                slot.restarts += 1
                self._ratelog(
                    f"restart:{slot.name}",
                    "source %s failed (%s: %s); restarting in %.3g s (restart %d)",
                    slot.name,
                    type(fault).__name__,
                    fault,
                    delay,
                    slot.restarts,
                    exc_info=fault if slot.restarts == 1 else False,
                )
                try:
                    await src.restart()
                except Exception as err:
                    self._ratelog(f"close:{slot.name}", "source %s: restart failed to release: %s", slot.name, err)
                src.state = SourceState.RESTARTING
                await asyncio.sleep(delay)
                delay = min(delay * 2, RESTART_MAX_S)
        finally:
            self._sources_left -= 1
            if self._sources_left <= 0:
                # let the pipeline empty the ingest queue before the hub stops
                await ingest.join()
                if self._stop_event is not None:
                    self._stop_event.set()

    async def _source_pass(self, slot: _SourceSlot) -> BaseException | None:
        """Iterate the source's frames into the ingest queue once; the exception that ended it, None at its end."""
        src, ingest = slot.source, self._ingest
        assert ingest is not None
        frames: AsyncIterator[Frame] | None = None
        try:
            frames = src.frames()
            burst = 0
            async for frame in frames:
                if frame.frame_time <= 0:  # a source that states its rate on itself only (read per frame: never stale)
                    ft = src.frame_time
                    if isinstance(ft, (int, float)) and ft > 0:
                        frame.frame_time = float(ft)
                if frame.actor not in slot.actors:
                    if len(slot.actors) >= self.max_actors:
                        src.count("refused_actors")
                        self._ratelog(
                            f"actors:{slot.name}",
                            "source %s: frame of a further actor %.40r refused: at most %d actors a source",
                            slot.name,
                            frame.actor,
                            self.max_actors,
                        )
                        continue
                    slot.actors.add(frame.actor)
                if ingest.full():
                    ingest.get_nowait()
                    self._ingest_dropped += 1
                prof = self.profile
                ingest.put_nowait((slot, frame, -1 if prof is None else prof.begin(frame.due_ns, frame.stamp_ns)))
                burst += 1
                if burst >= _BURST:
                    # a source that is behind (a fast replay, a TCP backlog) yields frames
                    # without ever suspending: let the pipeline, sinks and signals run
                    burst = 0
                    await asyncio.sleep(0)
            return None
        except asyncio.CancelledError:
            raise
        except Exception as err:
            return err
        finally:
            if isinstance(frames, AsyncGenerator):  # an async generator's finally blocks run now, not at garbage collection
                with contextlib.suppress(Exception):
                    await frames.aclose()

    async def _process_loop(self) -> None:
        """Take every frame the sources have queued, run them through the pipeline as one batch, publish."""
        ingest = self._ingest
        assert ingest is not None
        while True:
            batch = [await ingest.get()]
            while not ingest.empty():
                batch.append(ingest.get_nowait())
            if self.profile is not None:
                self.profile.mark_many([row for _s, _f, row in batch], DEQUEUE)
            try:
                self._process_batch(batch)
            except Exception as fault:  # no frame may stop the pipeline: count, log, go on
                for slot, _frame, _row in batch:
                    slot.source.count("bad_frames")
                self._ratelog("batch", "%d frame(s) not published: %s: %s", len(batch), type(fault).__name__, fault, exc_info=fault)
            finally:
                for _ in batch:
                    ingest.task_done()

    def _process_batch(self, batch: list[tuple[_SourceSlot, Frame, int]]) -> None:
        frames = [f for _s, f, _r in batch]
        try:
            errors: Sequence[BaseException | None] = self.pipeline.process_many(frames)
        except Exception as fault:  # a converter fault must not take the hub down: count, log, skip the batch
            errors = [fault] * len(batch)
            self._ratelog("pipeline", "pipeline failed on %d frame(s): %s", len(batch), fault, exc_info=True)
        good = [entry for entry, err in zip(batch, errors) if err is None]
        for (slot, _frame, _row), err in zip(batch, errors):
            if err is not None:
                slot.source.count("nonfinite_frames" if isinstance(err, NonFiniteFrameError) else "bad_frames")
                self._ratelog(f"frame:{slot.name}", "source %s: frame skipped: %s", slot.name, err)
        prof = self.profile
        if prof is not None:
            prof.mark_many([row for _s, _f, row in good], FILL)
        bodies = self._encode_bodies([f for _s, f, _r in good])
        publications: list[Publication] = []
        now = time.monotonic()
        for k, (slot, frame, row) in enumerate(good):
            pub = self._on_frame(slot, frame, now, None if bodies is None else bodies[k])
            if pub is not None:
                pub.trace = row
                publications.append(pub)
        if prof is not None:
            prof.mark_many([p.trace for p in publications], ENCODE)
        # encode the whole batch first, then hand it over sink by sink: an inline ZeroMQ sink's
        # sends wake its I/O thread once per batch, and a later sink's work waits for them
        self._fan_out(publications)

    def describe(self) -> str:
        """``sources -> sinks`` by the names the status uses, e.g. ``replay:demo_walk.bvh -> zmq+tcp://127.0.0.1:7100, osc``."""
        sinks = ", ".join(_unique_names(self._sink_list)) or "no sinks (the sources' own captures only)"
        return f"{', '.join(s.name for s in self._sources)} -> {sinks}"

    def _actor(self, name: str) -> _Actor:
        actor = self._actors.get(name)
        if actor is None:
            actor = _Actor(name, f"skeleton/{name}", f"bvh/{name}", f"calc/{name}")
            self._actors[name] = actor
        return actor

    def _encode_bodies(self, frames: list[Frame]) -> list[tuple[int, int, bytes, bytes]] | None:
        """The bvh and calc bodies of a batch in one go, with the sequence numbers they were encoded with.

        None when something does not encode (then every frame is encoded, and
        any fault counted, by :meth:`_on_frame`).
        """
        next_seq: dict[str, tuple[int, int]] = {}
        seqs = []
        for f in frames:
            seq = next_seq.get(f.actor)
            if seq is None:
                actor = self._actors.get(f.actor)
                seq = (0, 0) if actor is None else (actor.seq_bvh, actor.seq_calc)
            seqs.append(seq)
            next_seq[f.actor] = (seq[0] + 1, seq[1] + 1)
        try:
            bodies = payload.encode_frames(frames, seqs)
        except (AxisBridgeError, ValueError, TypeError, OverflowError):
            return None
        return [(sb, sc, b, c) for (sb, sc), (b, c) in zip(seqs, bodies)]

    def _on_frame(
        self,
        slot: _SourceSlot,
        frame: Frame,
        now: float,
        bodies: tuple[int, int, bytes, bytes] | None,
    ) -> Publication | None:
        """Encode a filled frame once into its publication; a frame that cannot be encoded is counted and skipped (None).

        ``bodies`` (seq_bvh, seq_calc, bvh body, calc body) were encoded
        ahead for the batch; they are used when the sequence numbers still match.
        """
        try:
            actor = self._actor(frame.actor)
            stamp = frame.stamp_ns
            messages: list[Message] = []
            period = frame.frame_time
            since = frame.t - actor.skeleton_t
            # on the source's timeline, a frame early so that no gap exceeds the interval, and so that a replay at its
            # recorded speed sends it with the frames the recording did; the hub's clock as well, for a timeline that
            # stalls or a slowed replay, one frame period early so that the frame carrying it still comes within the
            # interval (on a timeline that moves the timeline's rule comes first: the clock's would need its frame to
            # lag a whole period more than the last skeleton's did)
            skeleton_due = (
                frame.skeleton is not actor.skeleton
                or not 0.0 <= since < self.skeleton_interval - 1.5 * period
                or now - actor.skeleton_sent >= self.skeleton_interval - period
            )
            if skeleton_due:
                assert frame.calc is not None
                body = payload.encode_skeleton(
                    frame.actor,
                    frame.skeleton,
                    frame.calc.bones,
                    actor.seq_skeleton,
                    frame.frame,
                    frame.t,
                    stamp,
                    frame_time=frame.frame_time,
                )
                messages.append(Message(actor.topic_skeleton, body, stamp))
            if bodies is not None and bodies[0] == actor.seq_bvh and bodies[1] == actor.seq_calc:
                bvh, calc = bodies[2], bodies[3]
            else:
                bvh, calc = payload.encode_bvh(frame, actor.seq_bvh), payload.encode_calc(frame, actor.seq_calc)
            messages.append(Message(actor.topic_bvh, bvh, stamp))
            messages.append(Message(actor.topic_calc, calc, stamp))
        except (AxisBridgeError, ValueError, TypeError, OverflowError) as err:
            slot.source.count("bad_frames")
            self._ratelog(f"frame:{slot.name}", "source %s: frame skipped: %s", slot.name, err)
            return None
        if skeleton_due:
            actor.seq_skeleton += 1
            actor.skeleton = frame.skeleton
            actor.skeleton_sent = now
            actor.skeleton_t = frame.t
        actor.seq_bvh += 1
        actor.seq_calc += 1
        actor.frames += 1
        return Publication(messages, frame)

    # ------------------------------------------------------------ sinks
    def _fan_out(self, publications: Sequence[Publication]) -> None:
        """Hand ``publications`` to every sink in turn: all of them to the first sink, then to the next."""
        prof = self.profile
        for k, slot in enumerate(self._sinks):
            if slot.sink.failed is not None:  # it takes no more (Plugin.failed): count what it misses
                slot.undelivered += len(publications)
                continue
            if not slot.inline:
                q = slot.queue
                for publication in publications:
                    if q.full():
                        q.get_nowait()
                        q.task_done()
                        slot.dropped += 1
                    q.put_nowait(publication)
                continue
            column = -1 if prof is None else prof.sink_column(k)
            for publication in publications:
                try:
                    slot.sink.publish_now(publication)
                    slot.published += 1
                    if prof is not None:
                        prof.mark(publication.trace, column)
                except Exception as err:
                    slot.errors += 1
                    self._ratelog(
                        f"sink:{slot.name}",
                        "sink %s: publish failed (%d so far): %s",
                        slot.name,
                        slot.errors,
                        err,
                        exc_info=slot.errors == 1,
                    )

    async def _consume(self, slot: _SinkSlot) -> None:
        q, sink = slot.queue, slot.sink
        prof = self.profile
        column = -1 if prof is None else prof.sink_column(self._sinks.index(slot))  # its column in the stage profile
        while True:
            publication = await q.get()
            try:
                if sink.failed is None:
                    await sink.publish(publication)
                    slot.published += 1
                    if prof is not None:
                        prof.mark(publication.trace, column)
                else:
                    slot.undelivered += 1
            except asyncio.CancelledError:
                raise
            except Exception as err:
                if sink.failed is not None:  # it failed for good and has said so
                    slot.undelivered += 1
                    continue
                slot.errors += 1
                self._ratelog(
                    f"sink:{slot.name}", "sink %s: publish failed (%d so far): %s", slot.name, slot.errors, err, exc_info=slot.errors == 1
                )
            finally:
                q.task_done()

    # ------------------------------------------------------------ status
    def _update_fps(self) -> None:
        now = time.monotonic()
        dt = now - self._fps_time
        if dt <= 0:
            return
        for actor in self._actors.values():
            actor.fps = (actor.frames - actor.fps_frames) / dt
            actor.fps_frames = actor.frames
        self._fps_time = now

    def status(self) -> HubStatus:
        """Current counters (fps as measured at the last status tick)."""
        sinks: dict[str, Any] = {}
        for s in self._sinks:
            try:
                extra = dict(s.sink.stats())
            except Exception as err:
                self._ratelog(f"stats:{s.name}", "sink %s: stats() failed: %s", s.name, err)
                extra = {}
            sinks[s.name] = {
                **extra,
                "dropped": s.dropped,
                "errors": s.errors,
                "published": s.published,
                "queued": s.queue.qsize(),
                "undelivered": s.undelivered,
            }
        source_stats: dict[str, Any] = {}
        for src in self._sources:
            try:
                source_stats[src.name] = dict(src.source.stats())
            except Exception as err:
                self._ratelog(f"stats:{src.name}", "source %s: stats() failed: %s", src.name, err)
                source_stats[src.name] = {"state": src.source.state}
            source_stats[src.name]["restarts"] = src.restarts
        return {
            "fps": {a.name: round(a.fps, 2) for a in self._actors.values()},
            "dropped": {s.name: s.dropped for s in self._sinks},
            "sources": {s.name: s.source.state for s in self._sources},
            "ingest_dropped": self._ingest_dropped,
            "breaks": dict(self.pipeline.breaks),
            "sinks": _plain(sinks),
            "source_stats": _plain(source_stats),
        }

    def _publish_status(self) -> HubStatus:
        self._update_fps()
        st = self.status()
        stamp = time.time_ns()
        extra = {"sinks": st["sinks"], "source_stats": st["source_stats"], "ingest_dropped": st["ingest_dropped"], "breaks": st["breaks"]}
        if self.profile is not None:
            st["profile"] = extra["profile"] = self.profile.report()
        try:
            body = payload.encode_status(self._status_seq, stamp, st["fps"], st["dropped"], st["sources"], extra)
        except Exception as err:  # a stats value that does not encode: this tick is lost, the hub goes on
            self._ratelog("status", "status message not encoded: %s", err)
            return st
        self._status_seq += 1
        self._fan_out([Publication([Message("status", body, stamp)], None)])
        return st

    async def _status_loop(self) -> None:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        i = 1
        while True:
            deadline = t0 + i * self.status_interval
            await asyncio.sleep(max(0.0, deadline - loop.time()))
            st = self._publish_status()
            if self.freeze_gc and i == 1:
                _freeze_gc(1)  # what the first second built: converters, actors (young objects only: a short pause)
            if self.on_status is not None:
                try:
                    self.on_status(st)
                except Exception:
                    log.exception("status callback failed")
            # absolute deadlines; after a stall skip the missed ticks instead of bursting
            i = max(i + 1, int((loop.time() - t0) / self.status_interval) + 1)
