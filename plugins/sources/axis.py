"""Axis Neuron broadcast sources: ``axis+tcp`` (a TCP client) and ``axis+udp`` (a UDP listener).

URIs (CONTRACT.md)::

    axis+tcp://HOST:PORT?format=binary|string&data=bvh|calc&skeleton=PATH.bvh&actor=NAME
    axis+udp://BIND:PORT?...            (same options)

Default ports: TCP 7001 (BVH) / 7003 (calc), UDP 7002 / 7006 (Axis Neuron's
broadcast panel; SPEC section 6).

* Each avatar in the stream is its own actor: the avatar name, or
  ``avatar<index>`` when the name is empty. ``actor=NAME`` renames avatar 0
  to NAME and avatar k > 0 to ``NAME_k``.
* Skeleton: offsets and hierarchy from ``skeleton=PATH.bvh`` (the avatar's
  own BVH export) or the Axis Neuron template; the channel layout follows the
  stream's WithDisp flag (6 channels per joint with displacement, else root 6
  and 3 per joint). The 6 WithReference values are stripped from the BVH
  values and kept in ``Frame.raw["reference"]``.
* ``data=calc`` frames carry one-frame :class:`~axisbridge.take.CalcData`
  (bones by count: 21 or 59, SPEC section 4); the hub fills the BVH half.
* Time: the wire has no timestamp. ``Frame.frame`` is the FrameIndex (binary)
  or a per-avatar frame counter (string format, which has no index), and
  ``Frame.t = Frame.frame * frame_time``, so ``t`` follows Axis Neuron's own
  clock without network jitter (and restarts with its counter when Axis Neuron
  restarts). ``frame_time``: the option when given (it always wins; a rate
  that the arrivals contradict is warned about once); otherwise the source
  measures it: it holds the frames of the first second
  (:data:`~axisbridge_plugins.sources._rate.RATE_WINDOW_S`), fits the
  arrival rate, takes the nearest common capture rate within 3 % (50, 60,
  90, 96, 100, 120, 180, 200, 240 Hz) or the measured rate otherwise, says so
  in one log line, and then publishes the held frames and every later one
  with it, so the first published frame already has the true ``t``.
* Breaks: every new TCP connection starts a new ``epoch`` (docs/protocol.md
  "Breaks"); a FrameIndex that goes back (a restarted Axis Neuron) is a
  break the hub's pipeline detects.
* TCP: reconnects after a refused or lost connection with capped exponential
  back-off (``reconnect_min`` doubling to ``reconnect_max`` seconds); state
  goes connecting -> waiting (connected, no data yet) -> streaming ->
  reconnecting. A connection that brings no frame for ``idle`` seconds
  (default 3; 0: never), whether it never sent or stopped mid-stream, is
  closed as ``stalled`` (counter ``stalls``) and reconnected with the same
  back-off; the state stays ``stalled`` until frames flow again or a
  connection attempt fails. TCP keepalive (probes after
  :data:`KEEPALIVE_IDLE_S` s of silence) lets the kernel drop a half-open link.
* UDP: ``allow=ADDR,NET/BITS,...`` admits datagrams from those senders only
  (IPv4 or IPv6 addresses and CIDR networks; empty: anyone); the others are
  counted (``rejected_datagrams``) and dropped before they are decoded.
* Bad input never stops the source: skipped bytes and bad packets are
  counted (``skipped_bytes``, ``bad_packets``) and logged, rate-limited.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import AsyncIterator, Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from axisbridge.errors import ConfigError
from axisbridge.formats.bvh import read_bvh
from axisbridge.model.frame import Frame, FrameExtras
from axisbridge.model.presets import axis_neuron_skeleton, calc_bones_for
from axisbridge.model.skeleton import Skeleton
from axisbridge.model.states import SourceState
from axisbridge.net.allow import SenderAllowList
from axisbridge.net.keepalive import enable_keepalive
from axisbridge.net.listen import bound_uri
from axisbridge.plugin.base import Source
from axisbridge.plugin.options import Option
from axisbridge.plugin.uri import host_port, split_uri
from axisbridge.protocols.axis_neuron import (
    DEFAULT_PORTS,
    AxisPacket,
    StreamDecoder,
    StringStreamDecoder,
    bvh_value_count,
    calc_layout,
    values_to_calc,
)
from axisbridge_plugins.sources._rate import RateMeter, snap_rate
from axisbridge_plugins.sources._udp import ALLOW_OPTION

__all__ = ["AxisTcpSource", "AxisUdpSource", "DEFAULT_FRAME_TIME"]

log = logging.getLogger(__name__)

DEFAULT_FRAME_TIME = 1.0 / 60.0
"""Seconds per frame of a calc packet's CalcData while the rate is measured (60 Hz: 18 or more sensors)."""

RATE_GIVE_UP_S = 2.5
"""Seconds of held frames after which an unmeasurable rate (frame numbers that do not advance) is taken as 1/60 s."""

MAX_HELD_FRAMES = 8192
"""Frames held while the rate is measured, at most (the oldest beyond are dropped and counted)."""

_READ_SIZE = 1 << 16

RATE_CHECK_S = 2.0
"""Seconds of frames after which the source compares their arrival rate with the ``frame_time`` option (once)."""


def _common_options(transport: str) -> dict[str, Option]:
    where = "host to connect to" if transport == "tcp" else "address to listen on (0.0.0.0 for all interfaces)"
    return {
        "host": Option(str, "127.0.0.1", where),
        "port": Option(
            int,
            0,
            f"port; 0 picks Axis Neuron's default ({transport.upper()} "
            f"{DEFAULT_PORTS[(transport, 'bvh')]} BVH, {DEFAULT_PORTS[(transport, 'calc')]} calc)",
            minimum=0,
        ),
        "format": Option(str, "binary", "Axis Neuron's broadcast format", choices=("binary", "string")),
        "data": Option(str, "bvh", "which stream: BVH motion or calculation data", choices=("bvh", "calc")),
        "skeleton": Option(str, "", "the avatar's BVH file (offsets and channel layout); empty: the Axis Neuron template"),
        "actor": Option(str, "", "actor name for avatar 0 (avatar k > 0 becomes NAME_k); empty: the avatar names"),
        "frame_time": Option(float, 0.0, "seconds per frame (e.g. 1/120); 0: measured from the first second of arrivals", minimum=0.0),
        "max_avatars": Option(
            int, 32, "distinct avatars taken from the stream; packets of further ones are dropped and counted", minimum=1, maximum=4096
        ),
    }


class _AxisSource(Source):
    """What the TCP and UDP sources share: options, skeletons, actors, packet -> Frame."""

    TRANSPORT: ClassVar[str] = "tcp"
    SCHEME: ClassVar[str] = "axis+tcp"

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        format: str = "binary",  # noqa: A002 - the option's name
        data: str = "bvh",
        skeleton: str = "",
        actor: str = "",
        frame_time: float = 0.0,
        max_avatars: int = 32,
    ) -> None:
        super().__init__()
        self.host = host
        self.port = port or DEFAULT_PORTS[(self.TRANSPORT, data)]
        if not 0 < self.port < 65536:
            raise ConfigError(f"expected a port from 1 to 65535, got {self.port}", key="port")
        self.format = format
        self.data = data
        self.actor = actor
        self.name = f"{self.SCHEME}://{self.host}:{self.port}"
        if skeleton:
            self._base = _read_skeleton(skeleton)
        else:
            self._base = axis_neuron_skeleton(with_displacement=False)
        self._from_file = bool(skeleton)
        #: seconds per frame: the option, or measured from the first second of arrivals (None until then)
        self.frame_time: float | None = frame_time or None
        n = self._base.n_joints
        bone_counts = sorted({len(calc_bones_for(self._base, 21)), len(calc_bones_for(self._base))})
        if format == "binary":
            self.decoder: StreamDecoder | StringStreamDecoder = StreamDecoder(n, bone_counts, label=self.name)
        else:
            self.decoder = StringStreamDecoder(data, n, bone_counts, label=self.name)  # type: ignore[arg-type]
        self._skeletons: dict[tuple[str, bool], Skeleton] = {}
        self._counters: dict[int, int] = {}  # string format: frames seen per avatar index
        self.max_avatars = max_avatars
        self._actors: set[str] = set()  # the actors taken so far (at most max_avatars)
        self._rate_ref: tuple[int, int, str] | None = None  # (stamp_ns, frame, actor) of the first frame, for the rate check
        self._meters: dict[str, RateMeter] = {}  # per avatar, while the rate is measured (at most max_avatars)
        self._held: list[Frame] = []  # frames received while the rate is measured
        self._held_since = 0  # stamp_ns of the first frame held
        self.epoch = 0
        """The stream's continuity counter: +1 at every new connection and after damaged bytes (``Frame.epoch``)."""
        self._faults_seen = 0  # the decoder's bad packets + skipped bytes when frames were last made
        self.arrival_hz: float | None = None
        """The frame rate measured from the arrivals (None before)."""

    # --------------------------------------------------------------- options
    @classmethod
    def options_from_uri(cls, uri: str) -> dict[str, Any]:
        scheme, rest, query = split_uri(uri)
        if not rest.startswith("//"):
            raise ConfigError(f"{uri!r}: expected {cls.SCHEME}://HOST:PORT?format=...&data=...")
        data = query.get("data", "bvh")
        host, port = host_port(rest, uri, default_port=DEFAULT_PORTS.get((cls.TRANSPORT, data), 0))
        return {"host": host, "port": port, **query}

    # ------------------------------------------------------------- skeletons
    def actor_name(self, avatar_index: int, avatar_name: str) -> str:
        """The actor of an avatar: the ``actor`` option (suffixed for k > 0), else the avatar name."""
        if self.actor:
            return self.actor if avatar_index == 0 else f"{self.actor}_{avatar_index}"
        return avatar_name or f"avatar{avatar_index}"

    def skeleton_for(self, actor: str, with_disp: bool) -> Skeleton:
        """The actor's skeleton for the stream layout (one object per actor and layout)."""
        key = (actor, with_disp)
        skel = self._skeletons.get(key)
        if skel is None:
            base = self._base
            if not (self._from_file and base.n_channels == bvh_value_count(base.n_joints, with_disp)):
                if self._from_file:
                    order = base.rotation_order
                    rot = tuple(f"{a}rotation" for a in order)
                    pos = ("Xposition", "Yposition", "Zposition")
                    base = base.with_channels([pos + rot if (p < 0 or with_disp) else rot for p in base.parents])
                else:
                    base = axis_neuron_skeleton(with_displacement=with_disp)
            skel = base.with_name(actor)
            self._skeletons[key] = skel
        return skel

    def to_frame(self, packet: AxisPacket, stamp_ns: int) -> Frame | None:
        """A hub frame from a decoded packet (None, counted, if its kind is not this source's data)."""
        if packet.kind != self.data:
            self.count("wrong_kind_packets")
            log.debug("%s: %s packet ignored on a data=%s source", self.name, packet.kind, self.data)
            return None
        actor = self.actor_name(packet.avatar_index, packet.avatar_name)
        if actor not in self._actors:
            if len(self._actors) >= self.max_avatars:
                self.count("refused_avatars")
                if self.counters["refused_avatars"] == 1:
                    log.warning(
                        "%s: more than %d avatars in the stream; packets of further ones are dropped (max_avatars)",
                        self.name,
                        self.max_avatars,
                    )
                return None
            self._actors.add(actor)
        if packet.frame_index is None:
            index = self._counters.get(packet.avatar_index, 0)
            self._counters[packet.avatar_index] = index + 1
        else:
            index = packet.frame_index
        ft = self.frame_time or 0.0  # 0 while the rate is measured: t and the frame time are set when it is known
        t = index * ft
        raw: FrameExtras = {"avatar_index": packet.avatar_index}
        if packet.kind == "bvh":
            skeleton = self.skeleton_for(actor, packet.with_disp)
            ref = packet.reference
            if ref is not None:
                raw["reference"] = np.asarray(ref, dtype=np.float64)
            values = np.asarray(packet.bvh_values, dtype=np.float64)
            return Frame(actor, skeleton, index, t, stamp_ns, values=values, raw=raw, frame_time=ft, epoch=self.epoch)
        skeleton = self.skeleton_for(actor, False)
        try:
            n_bones, _contact = calc_layout(packet.values.size, self.decoder.calc_bone_counts)
            calc = values_to_calc(packet.values, calc_bones_for(skeleton, n_bones), ft or DEFAULT_FRAME_TIME, name=actor)
        except ValueError as err:  # ProtocolError and SkeletonMismatchError are ValueErrors
            self.count("bad_packets")
            log.warning("%s: calc packet of %s skipped: %s", self.name, actor, err)
            return None
        return Frame(actor, skeleton, index, t, stamp_ns, calc=calc, raw=raw, frame_time=ft, epoch=self.epoch)

    def _frames_of(self, packets: list[AxisPacket], stamp_ns: int) -> list[Frame]:
        faults = self.decoder.bad_packets + self.decoder.skipped_bytes
        if faults != self._faults_seen:  # damage on the wire: what follows starts new derivatives
            self._faults_seen = faults
            self.epoch += 1
        out = []
        for p in packets:
            frame = self.to_frame(p, stamp_ns)
            if frame is not None:
                out.append(frame)
        if out:
            self.count("frames", len(out))
            if self.state != SourceState.STREAMING:
                self.state = SourceState.STREAMING
                log.info("%s: streaming (%s %s)", self.name, self.format, self.data)
            if self.frame_time is None:
                return self._measure(out, stamp_ns)
            if self.arrival_hz is None:
                actor = out[0].actor if self._rate_ref is None else self._rate_ref[2]  # one avatar's frame numbers
                last = next((f for f in reversed(out) if f.actor == actor), None)
                if last is not None:
                    self._check_rate(last, stamp_ns)
        return out

    def _measure(self, frames: list[Frame], stamp_ns: int) -> list[Frame]:
        """Hold ``frames`` while the rate is measured; once it is known, every held frame and these, with true ``t``.

        Every avatar's frame numbers are measured; the first avatar whose arrivals span the window gives the rate.
        When none has after :data:`RATE_GIVE_UP_S` (frame numbers that do not advance), 1/60 s is taken, and said.
        """
        hz = None
        for f in frames:
            meter = self._meters.get(f.actor)
            if meter is None:
                meter = self._meters[f.actor] = RateMeter()
            hz = meter.add(stamp_ns, f.frame) or hz
        held = self._held
        if not held:
            self._held_since = stamp_ns
        held.extend(frames)
        if len(held) > MAX_HELD_FRAMES:
            self.count("held_frames_dropped", len(held) - MAX_HELD_FRAMES)
            del held[: len(held) - MAX_HELD_FRAMES]
        if hz is not None:
            rate, snapped = snap_rate(hz)
            self.arrival_hz = hz
            log.warning(
                "%s: no frame_time given; frames arrive at %.2f Hz: frame_time 1/%s s (%s; frame_time= sets it)",
                self.name,
                hz,
                f"{rate:g}" if snapped else f"{rate:.2f}",
                "the nearest common rate" if snapped else "as measured",
            )
        elif (stamp_ns - self._held_since) * 1e-9 >= RATE_GIVE_UP_S:
            rate = 1.0 / DEFAULT_FRAME_TIME
            self.count("rate_unmeasured")
            log.warning(
                "%s: no frame_time given and the rate cannot be measured (the frame numbers do not advance); "
                "frame_time 1/60 s assumed: set frame_time= in the source",
                self.name,
            )
        else:
            return []
        self.frame_time = ft = 1.0 / rate
        self._meters.clear()
        for f in held:
            f.frame_time = ft
            f.t = f.frame * ft
            if f.calc is not None:
                f.calc.frame_time = ft
        self._held = []
        return held

    def _check_rate(self, frame: Frame, stamp_ns: int) -> None:
        """Once, after :data:`RATE_CHECK_S` of frames: warn if they arrive at a rate other than the ``frame_time`` option.

        The wire carries no time, so ``t`` (and the calc's V and A the hub computes from it) rests on ``frame_time``;
        Axis Neuron runs at 120 Hz with fewer than 18 sensors and 60 Hz otherwise (SPEC section 6).
        """
        if self._rate_ref is None:
            self._rate_ref = (stamp_ns, frame.frame, frame.actor)
            return
        seconds = (stamp_ns - self._rate_ref[0]) * 1e-9
        frames = frame.frame - self._rate_ref[1]
        if seconds < RATE_CHECK_S:
            return
        if frames <= 0:  # the counter restarted: measure again
            self._rate_ref = None
            return
        self.arrival_hz = frames / seconds
        ft = self.frame_time or DEFAULT_FRAME_TIME
        ratio = self.arrival_hz * ft
        if not 0.8 < ratio < 1.25:
            nearest, _snapped = snap_rate(self.arrival_hz)
            log.warning(
                "%s: frames arrive at about %.0f Hz but frame_time is 1/%.0f s (frame_time option): t runs %.2fx real time, "
                "the V and A computed from it %.2fx and %.2fx; set frame_time=1/%g in the source, or leave it out to measure it",
                self.name,
                self.arrival_hz,
                1.0 / ft,
                ratio,
                1.0 / ratio,
                1.0 / ratio**2,
                round(nearest),
            )
            self.count("frame_time_mismatch")

    def new_epoch(self) -> None:
        """A break in the stream (a new connection): frames from now on start new derivatives downstream."""
        self.decoder.reset()
        self.epoch += 1

    def stats(self) -> dict[str, Any]:
        dec = self.decoder
        out: dict[str, Any] = {"state": self.state, **self.counters}
        out["bad_packets"] = dec.bad_packets + self.counters.get("bad_packets", 0)
        out["skipped_bytes"] = dec.skipped_bytes
        return out


def _read_skeleton(path: str) -> Skeleton:

    if not Path(path).is_file():
        raise ConfigError(f"no such BVH file {path!r} (the avatar's skeleton)", key="skeleton")
    try:
        take = read_bvh(path)
    except OSError as err:
        raise ConfigError(f"cannot read {path!r}: {err.strerror or err}", key="skeleton") from None
    return take.skeleton


KEEPALIVE_IDLE_S = 5.0
"""Seconds of silence on a TCP connection before the kernel sends keepalive probes (1 s apart, 3 unanswered drop it)."""


class AxisTcpSource(_AxisSource):
    """``axis+tcp``: a TCP client of Axis Neuron's broadcast (BVH 7001, calc 7003).

    Reconnects forever with capped exponential back-off; the stream decoder
    reassembles packets across reads and resynchronises after garbage.
    """

    TRANSPORT = "tcp"
    SCHEME = "axis+tcp"
    OPTIONS: ClassVar[Mapping[str, Option]] = {
        **_common_options("tcp"),
        "reconnect_min": Option(float, 0.1, "first reconnect delay, seconds (doubles per failure)", minimum=0.001),
        "reconnect_max": Option(float, 5.0, "longest reconnect delay, seconds", minimum=0.001),
        "connect_timeout": Option(float, 3.0, "seconds to wait for a TCP connection", minimum=0.01),
        "idle": Option(float, 3.0, "seconds without a frame after which the connection is stalled and reconnected; 0: never", minimum=0.0),
    }

    def __init__(
        self, reconnect_min: float = 0.1, reconnect_max: float = 5.0, connect_timeout: float = 3.0, idle: float = 3.0, **options: Any
    ) -> None:
        super().__init__(**options)
        if reconnect_max < reconnect_min:
            raise ConfigError(f"must be at least reconnect_min ({reconnect_min}), got {reconnect_max}", key="reconnect_max")
        self.reconnect_min = reconnect_min
        self.reconnect_max = reconnect_max
        self.connect_timeout = connect_timeout
        self.idle = idle
        #: seconds before the next connection attempt (doubles per failure, back to the minimum once frames flow)
        self.retry_delay = reconnect_min
        self._writer: asyncio.StreamWriter | None = None

    async def frames(self) -> AsyncIterator[Frame]:
        self.retry_delay = self.reconnect_min
        first = True
        loop = asyncio.get_running_loop()
        while True:
            if self.state != SourceState.STALLED:
                self.state = SourceState.CONNECTING if first else SourceState.RECONNECTING
            try:
                reader, writer = await asyncio.wait_for(asyncio.open_connection(self.host, self.port), self.connect_timeout)
            except (OSError, TimeoutError) as err:
                self.state = SourceState.CONNECTING if first else SourceState.RECONNECTING
                self.count("connect_failures")
                level = logging.WARNING if self.counters["connect_failures"] == 1 else logging.DEBUG
                log.log(level, "%s: cannot connect (%s); retrying every %.3g s or less", self.name, _reason(err), self.reconnect_max)
                await self._back_off()
                continue
            first = False
            self._writer = writer
            sock = writer.get_extra_info("socket")
            if sock is not None:
                enable_keepalive(sock, KEEPALIVE_IDLE_S)
            self.count("connects")
            if self.state != SourceState.STALLED:
                self.state = SourceState.WAITING
            log.info("%s: connected", self.name)
            reason = "closed by the server"
            stalled = False
            framed = False  # frames came on this connection
            deadline = loop.time() + self.idle if self.idle else None  # a stall when no frame came by then
            try:
                while True:
                    try:
                        async with asyncio.timeout_at(deadline):
                            chunk = await reader.read(_READ_SIZE)
                    except TimeoutError:
                        stalled = True
                        break
                    if not chunk:
                        break
                    stamp = time.time_ns()
                    frames = self._frames_of(self.decoder.feed(chunk), stamp)
                    if frames or self._held:  # frames, published or held while the rate is measured
                        self.retry_delay = self.reconnect_min
                        framed = True
                        if deadline is not None:
                            deadline = loop.time() + self.idle
                    for frame in frames:
                        yield frame
            except OSError as err:
                reason = _reason(err)
            finally:
                writer.close()
                self._writer = None
            for frame in self._frames_of(self.decoder.flush(), time.time_ns()):  # what the closed stream completed
                yield frame
            self.new_epoch()
            if stalled:
                self.count("stalls")
                self.state = SourceState.STALLED
                level = logging.WARNING if framed or self.counters["stalls"] == 1 else logging.DEBUG
                log.log(level, "%s: stalled: no frame for %.3g s; reconnecting in %.3g s", self.name, self.idle, self.retry_delay)
            else:
                self.count("disconnects")
                self.state = SourceState.RECONNECTING
                log.warning("%s: connection lost (%s); reconnecting in %.3g s", self.name, reason, self.retry_delay)
            await self._back_off()

    async def _back_off(self) -> None:
        """Sleep the current retry delay, then double it (capped at ``reconnect_max``)."""
        await asyncio.sleep(self.retry_delay)
        self.retry_delay = min(self.retry_delay * 2, self.reconnect_max)

    async def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


class _DatagramQueue(asyncio.DatagramProtocol):
    """Datagrams into a bounded queue; when it is full the oldest is dropped and counted."""

    def __init__(self, source: AxisUdpSource, maxsize: int) -> None:
        self.source = source
        self.queue: asyncio.Queue[tuple[bytes, int]] = asyncio.Queue(maxsize)

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        allow = self.source.allow
        if allow and not allow.admits(addr[0] if addr else ""):
            self.source.count("rejected_datagrams")
            return
        item = (data, time.time_ns())
        try:
            self.queue.put_nowait(item)
        except asyncio.QueueFull:
            self.queue.get_nowait()
            self.queue.put_nowait(item)
            self.source.count("dropped_datagrams")

    def error_received(self, exc: Exception) -> None:
        self.source.count("socket_errors")
        log.warning("%s: socket error: %s", self.source.name, exc)


class AxisUdpSource(_AxisSource):
    """``axis+udp``: listens for Axis Neuron's UDP broadcast (one or more packets per datagram)."""

    TRANSPORT = "udp"
    SCHEME = "axis+udp"
    OPTIONS: ClassVar[Mapping[str, Option]] = {
        **_common_options("udp"),
        "queue": Option(int, 256, "datagrams held while the hub is busy (the oldest are dropped)", minimum=1),
        "allow": ALLOW_OPTION,
    }

    def __init__(self, queue: int = 256, allow: list[str] | None = None, **options: Any) -> None:
        super().__init__(**options)
        self.queue_size = queue
        #: the senders admitted (empty: anyone)
        self.allow = SenderAllowList.parse(allow or (), key="allow")
        self._transport: asyncio.DatagramTransport | None = None
        #: the bound (host, port), known once frames() has started
        self.bound: tuple[str, int] | None = None

    @property
    def listens(self) -> list[str]:
        return [bound_uri(self.SCHEME, self.host, self.port)]

    async def frames(self) -> AsyncIterator[Frame]:
        loop = asyncio.get_running_loop()
        self.state = SourceState.CONNECTING
        try:
            transport, protocol = await loop.create_datagram_endpoint(
                lambda: _DatagramQueue(self, self.queue_size), local_addr=(self.host, self.port)
            )
        except OSError as err:
            raise ConfigError(f"{self.name}: cannot listen on UDP {self.host}:{self.port}: {_reason(err)}", key="port") from None
        self._transport = transport
        self.bound = transport.get_extra_info("sockname")[:2]
        self.state = SourceState.WAITING
        log.info("%s: listening", self.name)
        decoder = self.decoder
        try:
            while True:
                data, stamp = await protocol.queue.get()
                for frame in self._frames_of(decoder.decode_datagram(data), stamp):
                    yield frame
        finally:
            transport.close()
            self._transport = None

    async def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None


def _reason(err: BaseException) -> str:
    if isinstance(err, TimeoutError):
        return "timed out"
    if isinstance(err, OSError) and err.strerror:
        return err.strerror
    return str(err) or type(err).__name__
