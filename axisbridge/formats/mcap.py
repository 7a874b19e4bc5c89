"""MCAP recordings of the hub's topics (CONTRACT.md "Recordings").

Layout: one channel per topic (``skeleton/<actor>``, ``bvh/<actor>``,
``calc/<actor>``, ``status``), message encoding ``msgpack``, no schema
(schema id 0, as MCAP specifies for self-describing encodings). Each message
is exactly the ZeroMQ payload (:mod:`axisbridge.protocols.payload`), with
``log_time = stamp_ns`` (when the hub received the source frame) and
``publish_time = pub_ns``. Chunks are zstd compressed and closed at least
once a second (:attr:`RecordingWriter.flush_interval`), so a recorder that is
killed loses at most the last second.

A write that fails (a full disk) closes the file with every message of its
whole chunks and a summary (:class:`RecordingWriter`). :class:`RecordingReader`
walks the file record by record and only uses records that are complete on
disk and whole: a file cut short by a crash reads up to its last complete
chunk (:attr:`RecordingReader.truncated` tells), and a damaged chunk or record
is skipped with a warning naming its byte offset while every other chunk is
read.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import IO, Any, NamedTuple, cast

import numpy as np
from mcap.records import Channel
from mcap.writer import CompressionType, Writer

from axisbridge._version import __version__
from axisbridge.errors import OutputExistsError, ProtocolError, RecordingError, RecordingWriteError, SkeletonMismatchError
from axisbridge.formats import _mcap_scan as scan
from axisbridge.formats._mcap_output import RecordFile, seal
from axisbridge.model.calc import CalcData
from axisbridge.model.frame import Frame
from axisbridge.model.messages import Message
from axisbridge.model.presets import calc_bones_for
from axisbridge.model.skeleton import Skeleton
from axisbridge.protocols import payload as pl
from axisbridge.take import Take, calc_to_take

__all__ = [
    "MESSAGE_ENCODING",
    "RecordedMessage",
    "RecordingWriter",
    "RecordingReader",
    "ReadReport",
    "load_mcap",
    "load_mcap_calc",
    "load_mcap_numbered",
    "save_mcap",
    "TakeRecording",
]

log = logging.getLogger(__name__)

MESSAGE_ENCODING = "msgpack"
MCAP_MAGIC = scan.MAGIC


class RecordedMessage(NamedTuple):
    """One recorded message: its topic, its payload bytes, its log time (ns)."""

    topic: str
    payload: bytes
    log_time_ns: int


class RecordingWriter:
    """Write topic messages to an MCAP file.

    Args:
        path: the ``.mcap`` file to create.
        flush_interval: seconds after which the open chunk is closed and written
            (checked on every write and by :meth:`flush`).
        chunk_size: bytes after which a chunk is closed regardless of time.
        overwrite: replace ``path`` if it exists; False creates it exclusively
            (:class:`~axisbridge.errors.OutputExistsError` if it exists).
        library: the writer named in the file's header.

    A write that fails (a full disk, a file size limit) closes the file with
    every message of its whole chunks and a summary
    (:func:`axisbridge.formats._mcap_output.seal`) and raises
    :class:`~axisbridge.errors.RecordingWriteError` saying so; it is kept in
    :attr:`failed` and raised again by every later write.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        flush_interval: float = 1.0,
        chunk_size: int = 1 << 20,
        *,
        overwrite: bool = True,
        library: str | None = None,
    ) -> None:
        self.path = os.fspath(path)
        self.flush_interval = float(flush_interval)
        self.failed: RecordingWriteError | None = None
        self.messages = 0
        self._channels: dict[str, int] = {}
        try:
            self._file: RecordFile | None = RecordFile(self.path, overwrite)
        except OutputExistsError:
            raise
        except OSError as err:
            raise RecordingError(f"cannot create the recording: {err.strerror}", self.path) from None
        self._writer = Writer(cast(IO[Any], self._file), chunk_size=chunk_size, compression=CompressionType.ZSTD)  # a file-like stream
        self._guarded(self._writer.start, profile="", library=library or f"axisbridge {__version__}")
        self._last_flush = time.monotonic()

    def _guarded(self, step: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """Run a step of the mcap writer; an OSError seals the file (:meth:`_fail`)."""
        if self.failed is not None:
            raise self.failed
        if self._file is None:
            raise RecordingError("write after close", self.path)
        try:
            return step(*args, **kwargs)
        except OSError as err:
            raise self._fail(err) from None

    def _fail(self, err: OSError) -> RecordingWriteError:
        assert self._file is not None
        file, self._file = self._file, None
        sealed = seal(
            file,
            [
                Channel(id=cid, topic=topic, message_encoding=MESSAGE_ENCODING, metadata={}, schema_id=0)
                for topic, cid in self._channels.items()
            ],
        )
        what = err.strerror or str(err)
        self.failed = RecordingWriteError(
            f"{self.path}: writing failed ({what}); {sealed.describe()}, holding the {sealed.messages} messages of its "
            f"{sealed.chunks} whole chunks",
            self.path,
            sealed.messages,
            self.messages - sealed.messages,
            err,
        )
        return self.failed

    def channel(self, topic: str) -> int:
        """The channel id of ``topic``, registered on first use."""
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._channels[topic] = self._guarded(self._writer.register_channel, topic, MESSAGE_ENCODING, 0)
        return cid

    def write(self, message: Message, pub_ns: int | None = None) -> None:
        """Record a hub message, finishing its body with ``pub_ns`` (default: now)."""
        pub = time.time_ns() if pub_ns is None else pub_ns
        self.write_payload(message.topic, pl.finish(message.body, pub), message.stamp_ns, pub)

    def write_payload(self, topic: str, payload: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Record a finished payload with ``log_time_ns`` (its ``stamp_ns``)."""
        channel = self.channel(topic)
        self.messages += 1
        self._guarded(
            self._writer.add_message,
            channel,
            log_time=int(log_time_ns),
            data=payload,
            publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
            sequence=(self.messages - 1) & 0xFFFFFFFF,
        )
        if time.monotonic() - self._last_flush >= self.flush_interval:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk (if it holds messages) and hand it to the OS."""
        if self._file is None:
            return
        self._guarded(self._writer.flush)
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Write the summary and footer; the file is then a complete MCAP. Idempotent (and a no-op after a failure)."""
        if self._file is None:
            return
        self._guarded(self._writer.finish)
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RecordingReader:
    """Iterate the messages of an MCAP recording in file order.

    Yields :class:`RecordedMessage` (topic, payload, log_time_ns). Damage
    costs only what it touches (:mod:`axisbridge.formats._mcap_scan`): a chunk
    that does not decompress or whose CRC fails is skipped (``bad_chunks``);
    records that do not parse are skipped up to the next record that does
    (``damaged_spans``; ``skipped_bytes`` counts both); the messages of every
    other chunk are read, in order, their channels known from the summary
    when the chunk that named them is lost. Each is said in one warning line
    naming its byte offset (the first :data:`MAX_WARNINGS` of a read, then a
    count). A file cut short by a crash reads up to its last complete chunk
    (``truncated`` becomes True, ``truncated_at`` holds the byte offset).
    """

    #: damage warnings a read logs before it only counts them (one more line says how many it did not show)
    MAX_WARNINGS = 5

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = os.fspath(path)
        self.truncated = False
        self.truncated_at: int | None = None
        self.bad_chunks = 0
        self.damaged_spans = 0
        self.skipped_bytes = 0
        self.skipped_records = 0
        self.skipped_messages = 0  # on a channel no readable record names
        self.channels: dict[int, Channel] = {}
        self._passes = 0
        self._warnings = 0
        with open(self.path, "rb") as f:
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise RecordingError("not an MCAP file: no MCAP magic", self.path, 0)

    @property
    def damaged(self) -> int:
        """Damaged chunks and spans the last read skipped."""
        return self.bad_chunks + self.damaged_spans

    def __iter__(self) -> Iterator[RecordedMessage]:
        self.truncated, self.truncated_at = False, None
        self.bad_chunks = self.damaged_spans = self.skipped_bytes = self.skipped_records = self.skipped_messages = 0
        self._passes += 1
        self._warnings = 0 if self._passes == 1 else self.MAX_WARNINGS + 1  # a replay's later passes stay quiet
        unknown: set[int] = set()
        with open(self.path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            limit, summary = scan.data_section(f, size)
            self.channels = {c.id: _channel(c) for c in summary}
            for event in scan.walk(f, size, limit):
                if isinstance(event, scan.Message):
                    channel = self.channels.get(event.channel_id)
                    if channel is not None:
                        yield RecordedMessage(channel.topic, event.data, int(event.log_time))
                        continue
                    self.skipped_messages += 1
                    if event.channel_id not in unknown:
                        unknown.add(event.channel_id)
                        self._warn(
                            "messages on channel %d skipped: no readable channel record names it (first at byte %d)",
                            event.channel_id,
                            event.offset,
                        )
                elif isinstance(event, scan.Channel):
                    self.channels[event.id] = _channel(event)
                elif isinstance(event, scan.Damage):
                    self.skipped_bytes += event.end - event.offset
                    if event.chunk:
                        self.bad_chunks += 1
                        self._warn("damaged chunk at byte %d skipped (%d bytes): %s", event.offset, event.end - event.offset, event.reason)
                    else:
                        self.damaged_spans += 1
                        self._warn("damaged records at bytes %d-%d skipped: %s", event.offset, event.end, event.reason)
                elif isinstance(event, scan.Skipped):
                    self.skipped_records += 1
                    self._warn("record at byte %d skipped: %s", event.offset, event.reason)
                else:
                    self.truncated, self.truncated_at = True, event.offset
                    if self._passes == 1:
                        log.warning(
                            "%s: recording ends without a footer at byte %d (cut short?); read up to its last complete chunk",
                            self.path,
                            event.offset,
                        )
        if self._warnings > self.MAX_WARNINGS and self._passes == 1:
            log.warning(
                "%s: %d more damaged or unreadable parts skipped (%d damaged chunks, %d damaged spans, %d bytes in all)",
                self.path,
                self._warnings - self.MAX_WARNINGS,
                self.bad_chunks,
                self.damaged_spans,
                self.skipped_bytes,
            )

    def _warn(self, msg: str, *args: object) -> None:
        self._warnings += 1
        if self._warnings <= self.MAX_WARNINGS:
            log.warning("%s: " + msg, self.path, *args)


def _channel(c: scan.Channel) -> Channel:
    return Channel(id=c.id, topic=c.topic, message_encoding=c.encoding, metadata={}, schema_id=0)


# ------------------------------------------------------------ Take level
@dataclass
class ReadReport:
    """What reading a recording skipped (:class:`RecordingReader`'s counters), filled by the Take-level readers."""

    damaged_chunks: int = 0
    damaged_spans: int = 0
    skipped_bytes: int = 0
    skipped_messages: int = 0  # on a channel no readable record names
    truncated_at: int | None = None  # where a recording cut short ends

    def take(self, reader: RecordingReader) -> None:
        self.damaged_chunks, self.damaged_spans = reader.bad_chunks, reader.damaged_spans
        self.skipped_bytes, self.skipped_messages, self.truncated_at = reader.skipped_bytes, reader.skipped_messages, reader.truncated_at


class _ActorData:
    def __init__(self) -> None:
        self.info: pl.SkeletonInfo | None = None
        self.values: list[np.ndarray] = []
        self.times: list[float] = []
        self.frames: list[int] = []  # the bvh messages' frame numbers (the source's: a sensor packet's sequence number)
        self.calc: list[dict[str, Any]] = []


_CALC_ARRAYS = ("X", "V", "Q", "A", "W")


def _bvh_entry(d: dict[str, Any], row: int) -> tuple[np.ndarray, float, int]:
    """A bvh message's values, ``t`` and frame number (the row when another producer left it out)."""
    values, frame = d.get("values"), d.get("frame", row)
    if not isinstance(values, np.ndarray) or not isinstance(frame, int):
        raise ProtocolError("a bvh message without float32 values or an integer frame")
    return values, _seconds(d), frame


def _calc_entry(d: dict[str, Any]) -> dict[str, Any]:
    """A calc message whose X V Q A W arrays all have one row per bone."""
    arrays = [d.get(k) for k in _CALC_ARRAYS]
    if not all(isinstance(a, np.ndarray) and a.ndim == 2 for a in arrays) or len({a.shape[0] for a in arrays}) != 1:  # type: ignore[union-attr]
        raise ProtocolError("a calc message without X, V, Q, A and W for the same bones")
    contact = d.get("contact")
    if contact is not None and not (
        isinstance(contact, (list, tuple))
        and len(contact) == 2
        and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in contact)
    ):
        raise ProtocolError("a calc message whose contact is not two numbers")
    if not isinstance(d.get("frame", 0), int):
        raise ProtocolError("a calc message whose frame is not an integer")
    _seconds(d)
    return d


def _seconds(d: dict[str, Any]) -> float:
    t = d.get("t")
    if isinstance(t, bool) or not isinstance(t, (int, float)):
        raise ProtocolError("a frame message without a time t")
    return float(t)


def _read_actors(path: str, report: ReadReport | None = None) -> dict[str, _ActorData]:
    actors: dict[str, _ActorData] = {}
    reader = RecordingReader(path)
    bad = 0
    for topic, payload, _log in reader:
        kind, actor = pl.topic_kind(topic), pl.topic_actor(topic)
        if kind not in ("skeleton", "bvh", "calc") or not actor:
            continue
        a = actors.setdefault(actor, _ActorData())
        try:
            d = pl.decode(payload)
            if kind == "skeleton":
                info = pl.skeleton_from_payload(d)
                if a.info is not None and not a.info.skeleton.same_layout(info.skeleton) and (a.values or a.calc):
                    raise RecordingError(
                        f"the skeleton of actor {actor!r} changes its layout at frame {d.get('frame')}; split the recording", path
                    )
                if a.info is None or not (a.values or a.calc):
                    a.info = info
            elif a.info is None:
                continue  # frames before the actor's first skeleton cannot be read
            elif kind == "bvh":
                values, t, frame = _bvh_entry(d, len(a.frames))
                a.values.append(values)
                a.times.append(t)
                a.frames.append(frame)
            else:
                a.calc.append(_calc_entry(d))
        except RecordingError:
            raise
        except (ProtocolError, KeyError, TypeError, ValueError) as err:  # a message another producer (or damage the CRC missed) made
            bad += 1
            if bad <= RecordingReader.MAX_WARNINGS:
                log.warning("%s: %s message skipped: %s", path, topic, err)
    if bad > RecordingReader.MAX_WARNINGS:
        log.warning("%s: %d more messages that do not decode skipped", path, bad - RecordingReader.MAX_WARNINGS)
    if report is not None:
        report.take(reader)
        report.skipped_messages += bad
    return actors


def _pick(actors: dict[str, _ActorData], actor: str | None, path: str) -> tuple[str, _ActorData]:
    usable = {k: v for k, v in actors.items() if v.info is not None and (v.values or v.calc)}
    if not usable:
        raise RecordingError("no skeleton/bvh/calc messages of any actor (is this an axisbridge recording?)", path)
    if actor is None:
        actor = next(iter(usable))
    if actor not in usable:
        raise RecordingError(f"no actor {actor!r} (actors: {', '.join(usable)})", path)
    return actor, usable[actor]


def _frame_time(a: _ActorData, times: list[float]) -> float:
    assert a.info is not None
    if a.info.frame_time > 0:
        return a.info.frame_time
    if len(times) > 1:
        dt = float(np.median(np.diff(times)))
        if dt > 0:
            return dt
    return 1.0 / 120.0


def load_mcap_calc(path: str | os.PathLike[str], actor: str | None = None, *, report: ReadReport | None = None) -> CalcData:
    """The recorded calc frames of ``actor`` (default: the first actor) as :class:`CalcData`; ``report``: as :func:`load_mcap`."""
    p = os.fspath(path)
    name, a = _pick(_read_actors(p, report), actor, p)
    if not a.calc:
        raise RecordingError(f"actor {name!r} has no calc messages", p)
    assert a.info is not None
    n = {d["X"].shape[0] for d in a.calc}  # rows of the decoded arrays: bounded by the payloads' size
    if len(n) != 1:
        raise RecordingError(f"actor {name!r}: calc bone count changes ({sorted(n)})", p)
    count = n.pop()
    bones = a.info.calc_bones if len(a.info.calc_bones) == count else tuple(f"bone{i + 1:02d}" for i in range(count))
    stack = {k: np.stack([d[k] for d in a.calc]).astype(np.float64) for k in _CALC_ARRAYS}
    contact = np.array([d.get("contact") or (0.0, 0.0) for d in a.calc], dtype=np.float64)
    times = [float(d["t"]) for d in a.calc]
    return CalcData(bones, stack["X"], stack["V"], stack["Q"], stack["A"], stack["W"], contact, _frame_time(a, times), name=name)


def load_mcap(path: str | os.PathLike[str], actor: str | None = None, *, report: ReadReport | None = None) -> Take:
    """The recorded motion of ``actor`` (default: the first actor in the file) as a :class:`Take`.

    Uses the ``bvh/`` messages (float32 on the wire, so values match the
    source to float32 precision); a recording with only ``calc/`` messages is
    solved to BVH with :func:`axisbridge.kinematics.calc_convert.calc_to_take`.
    ``frame_time`` comes from the skeleton message, else from the frames' ``t``.
    A damaged part of the file is skipped with a warning (:class:`RecordingReader`);
    ``report``, when given, is filled with what was skipped.
    """
    return load_mcap_numbered(path, actor, report=report)[0]


def load_mcap_numbered(
    path: str | os.PathLike[str], actor: str | None = None, *, report: ReadReport | None = None
) -> tuple[Take, np.ndarray]:
    """:func:`load_mcap` and the recorded frame number of each of its rows, (frames,) int64.

    The numbers are the payloads' ``frame`` (the source's own count: a sensor
    packet's sequence number, Axis Neuron's frame index), so a recording with
    frames missing or a stream that started late still lines up with another
    take of the same source, such as the truth ``simulate sensors --truth`` writes.
    """
    p = os.fspath(path)
    name, a = _pick(_read_actors(p, report), actor, p)
    assert a.info is not None
    skeleton = a.info.skeleton
    if not a.values:
        take = calc_to_take(load_mcap_calc(p, name), skeleton)
        take.name = name
        return take, np.array([int(d.get("frame", i)) for i, d in enumerate(a.calc)], dtype=np.int64)
    try:
        motion = np.stack(a.values).astype(np.float64)
        return Take(skeleton, motion, _frame_time(a, a.times), name), np.array(a.frames, dtype=np.int64)
    except (ValueError, SkeletonMismatchError) as err:
        raise RecordingError(f"actor {name!r}: bvh frames do not fit its skeleton: {err}", p) from None


def save_mcap(
    take: Take,
    path: str | os.PathLike[str],
    actor: str | None = None,
    start_ns: int | None = None,
    calc: bool = True,
    frame_numbers: Sequence[int] | np.ndarray | None = None,
    overwrite: bool = True,
) -> None:
    """Write ``take`` as a recording, as the hub would publish it (:class:`TakeRecording` fed the whole take).

    One ``skeleton/<actor>`` message at the start and then once per second of
    take time, a ``bvh/<actor>`` per frame and (with ``calc``) a ``calc/<actor>``
    per frame computed causally, as the live pipeline does. ``stamp_ns`` is
    ``start_ns`` (default: now) plus the frame's time; ``pub_ns`` equals it.
    ``frame_numbers``: the ``frame`` each row is published with (a source's
    own count, as :func:`load_mcap_numbered` reads it back); default 0, 1, ...
    ``overwrite`` False refuses a ``path`` that exists (:class:`~axisbridge.errors.OutputExistsError`).
    """
    numbers = None if frame_numbers is None else np.asarray(frame_numbers, dtype=np.int64)
    if numbers is not None and numbers.shape != (take.n_frames,):
        raise ValueError(f"frame_numbers: one per frame ({take.n_frames}), got shape {numbers.shape}")
    calc_data = take.to_calc(causal=True) if calc else None
    bones = calc_data.bones if calc_data is not None else calc_bones_for(take.skeleton)
    name = actor or take.name or take.skeleton.name or "take"
    with TakeRecording(path, take.skeleton, take.frame_time, name, bones, start_ns, overwrite=overwrite) as rec:
        rec.write(take.motion, calc_data, numbers)


class TakeRecording:
    """A take written as a recording frame by frame, fed in blocks of motion rows: :func:`save_mcap`'s file.

    ``name``: the actor; ``bones``: the calc bone order the skeleton messages name; ``start_ns``: the ``stamp_ns`` of
    frame 0 (default: now). Chunks are closed by size alone (``chunk_size`` bytes of messages), not by the clock, so
    the same take gives the same bytes however it is fed and however long it takes.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        skeleton: Skeleton,
        frame_time: float,
        name: str,
        bones: Sequence[str],
        start_ns: int | None = None,
        *,
        overwrite: bool = True,
        chunk_size: int = 1 << 20,
    ) -> None:
        self.skeleton = skeleton
        self.frame_time = frame_time
        self.name = name
        self.bones = tuple(bones)
        self.t0 = time.time_ns() if start_ns is None else int(start_ns)
        self.frames = 0  # rows written so far
        self._every = max(1, round(1.0 / frame_time))  # a skeleton message once per second of take time
        self._seq_skeleton = 0
        self._writer = RecordingWriter(path, flush_interval=math.inf, chunk_size=chunk_size, overwrite=overwrite)

    def write(self, motion: np.ndarray, calc: CalcData | None = None, numbers: np.ndarray | None = None) -> None:
        """The next rows: (frames, channels) ``motion``, their ``calc`` rows (None: no calc messages) and ``frame`` numbers
        (default the row indices from 0)."""
        w, sk, name, ft = self._writer, self.skeleton, self.name, self.frame_time
        for k in range(motion.shape[0]):
            i = self.frames
            number = i if numbers is None else int(numbers[k])
            t = i * ft
            stamp = self.t0 + round(t * 1e9)
            if i % self._every == 0:
                body = pl.encode_skeleton(name, sk, self.bones, self._seq_skeleton, number, t, stamp, frame_time=ft)
                w.write(Message(f"skeleton/{name}", body, stamp), stamp)
                self._seq_skeleton += 1
            frame = Frame(name, sk, number, t, stamp, motion[k], calc.frame(k) if calc is not None else None)
            w.write(Message(f"bvh/{name}", pl.encode_bvh(frame, i), stamp), stamp)
            if calc is not None:
                w.write(Message(f"calc/{name}", pl.encode_calc(frame, i), stamp), stamp)
            self.frames += 1

    def close(self) -> None:
        """Write the summary and footer (see :meth:`RecordingWriter.close`)."""
        self._writer.close()

    def __enter__(self) -> TakeRecording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
