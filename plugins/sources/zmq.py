"""ZeroMQ source ``zmq+tcp://HOST:PORT``: subscribe to another axisbridge and re-emit its frames.

The SUB socket connects to the upstream hub's PUB endpoint, subscribes to
``skeleton/``, ``bvh/`` and ``calc/`` (optionally of some actors only) and
rebuilds each upstream frame, values and calc, as a
:class:`~axisbridge.model.frame.Frame` (see
:class:`~axisbridge.protocols.regroup.FrameAssembler`), so hubs chain. The
frames keep the upstream ``frame`` and ``t``; ``stamp_ns`` is the time this
hub received them. Frames of an actor arrive only after its first skeleton
message (the upstream sends one at least once a second). ZeroMQ reconnects
by itself when the upstream restarts; the state is ``waiting`` until frames
flow, and ``stalled`` (counter ``stalls``) after ``idle`` seconds without a
frame, until frames flow again. ZeroMQ heartbeats (every ``heartbeat``
seconds; a peer silent for three of them is dropped and reconnected) notice
an upstream whose host or process died with the TCP link still open.

CURVE (docs/security.md): ``curve_secret`` (this hub's ``NAME.key_secret``)
and ``curve_server`` (the upstream's public ``NAME.key``) encrypt the link
and prove this hub's key to an upstream sink that lists it in its
``curve_clients``.

Counters: ``messages``, ``bad_messages``, ``waiting_skeleton``, ``seq_gaps``
(messages lost upstream or on the way, from ``seq``), ``stalls``, and from the
socket monitor ``connects`` (handshakes completed), ``disconnects``,
``auth_failures`` (the upstream refused this hub's CURVE key) and
``handshake_failures`` (a security mismatch: CURVE on one side only, a wrong
server key).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import AsyncIterator
from typing import Any, ClassVar

import zmq
import zmq.asyncio
from zmq.utils.monitor import parse_monitor_message

from axisbridge.errors import ConfigError
from axisbridge.model.frame import Frame
from axisbridge.model.states import SourceState
from axisbridge.net.curve import read_key_pair, read_public_key
from axisbridge.plugin.base import Source
from axisbridge.plugin.options import Option
from axisbridge.plugin.uri import host_port, split_uri
from axisbridge.protocols.regroup import FrameAssembler

__all__ = ["ZmqSource", "MAX_MESSAGE_BYTES"]

DRAIN_MAX = 256
"""Messages taken in one go before the event loop runs its other tasks (a flood cannot block it)."""

MAX_MESSAGE_BYTES = 1 << 20
"""The largest ZeroMQ message frame taken from an upstream (a 59-bone calc payload is about 4 KB, a skeleton 10 KB)."""

log = logging.getLogger(__name__)

HEARTBEAT_MISSES = 3
"""Heartbeat intervals without any traffic from the upstream after which ZeroMQ drops the connection and reconnects."""

MONITOR_EVERY_S = 0.25
"""Seconds between reads of the socket monitor's events while messages flow (every poll timeout otherwise)."""

_MONITOR_EVENTS = (
    zmq.EVENT_HANDSHAKE_SUCCEEDED
    | zmq.EVENT_DISCONNECTED
    | zmq.EVENT_HANDSHAKE_FAILED_AUTH
    | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
    | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
)


class ZmqSource(Source):
    """Frames from another hub's ZeroMQ output."""

    OPTIONS: ClassVar[dict[str, Option]] = {
        "host": Option(str, "127.0.0.1", "the upstream hub's host"),
        "port": Option(int, 7100, "the upstream hub's ZeroMQ port", minimum=1),
        "actors": Option(list, [], "only these actors (empty: all)"),
        "hwm": Option(int, 1000, "messages buffered before new ones are dropped", minimum=1),
        "pair_timeout": Option(float, 0.02, "seconds to wait for a frame's calc after its bvh", minimum=0.0),
        "idle": Option(float, 2.0, "seconds without a frame after which the state turns to stalled", minimum=0.1),
        "heartbeat": Option(
            float,
            1.0,
            f"seconds between ZeroMQ heartbeats; an upstream silent for {HEARTBEAT_MISSES} is dropped and reconnected; 0: off",
            minimum=0.0,
        ),
        "curve_secret": Option(str, "", "CURVE: this hub's secret key file (NAME.key_secret of 'axisbridge keys NAME'); empty: no CURVE"),
        "curve_server": Option(str, "", "CURVE: the upstream's public key file (its NAME.key)"),
        "max_actors": Option(
            int, 32, "distinct upstream actors taken; messages of further ones are dropped and counted", minimum=1, maximum=4096
        ),
    }

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 7100,
        actors: list[str] | None = None,
        hwm: int = 1000,
        pair_timeout: float = 0.02,
        idle: float = 2.0,
        heartbeat: float = 1.0,
        curve_secret: str = "",
        curve_server: str = "",
        max_actors: int = 32,
    ) -> None:
        super().__init__()
        if not 0 < port <= 65535:
            raise ConfigError(f"port must be 1..65535, got {port}", key="port")
        self.host, self.port = host, int(port)
        self.actors = list(actors or [])
        self.hwm = int(hwm)
        self.pair_timeout = float(pair_timeout)
        self.idle = float(idle)
        self.heartbeat = float(heartbeat)
        self.max_actors = int(max_actors)
        self._upstream: set[str] = set()  # upstream actors taken (at most max_actors)
        if bool(curve_secret) != bool(curve_server):
            missing, given = ("curve_server", "curve_secret") if curve_secret else ("curve_secret", "curve_server")
            raise ConfigError(f"CURVE needs both curve_secret and curve_server ({given} is given)", key=missing)
        #: (public, secret, server public) keys in Z85, when CURVE is on
        self.curve: tuple[bytes, bytes, bytes] | None = None
        if curve_secret:
            public, secret = read_key_pair(curve_secret, "curve_secret")
            self.curve = (public, secret, read_public_key(curve_server, "curve_server"))
        self.name = f"zmq+tcp://{host}:{port}"
        self._ctx: zmq.asyncio.Context | None = None
        self._sock: zmq.asyncio.Socket | None = None
        self._monitor_sock: zmq.asyncio.Socket | None = None
        self._monitor: zmq.Socket[bytes] | None = None

    def _take_actor(self, topic: str) -> bool:
        """False (counted) for a message of an actor beyond the first ``max_actors`` upstream ones."""
        actor = topic.partition("/")[2]
        if actor in self._upstream:
            return True
        if len(self._upstream) >= self.max_actors:
            self.count("refused_actors")
            if self.counters["refused_actors"] == 1:
                log.warning(
                    "%s: more than %d upstream actors; messages of further ones are dropped (max_actors)", self.name, self.max_actors
                )
            return False
        self._upstream.add(actor)
        return True

    @classmethod
    def options_from_uri(cls, uri: str) -> dict[str, Any]:
        _scheme, rest, query = split_uri(uri)
        host, port = host_port(rest, uri, default_port=7100)
        return {"host": host, "port": port, **query}

    @property
    def endpoint(self) -> str:
        return f"tcp://{self.host}:{self.port}"

    def _open(self) -> zmq.asyncio.Socket:
        self._ctx = zmq.asyncio.Context()
        sock = self._ctx.socket(zmq.SUB)
        sock.setsockopt(zmq.RCVHWM, self.hwm)
        sock.setsockopt(zmq.LINGER, 0)
        if self.heartbeat > 0:
            ivl = max(1, round(self.heartbeat * 1000))
            sock.setsockopt(zmq.HEARTBEAT_IVL, ivl)
            sock.setsockopt(zmq.HEARTBEAT_TIMEOUT, HEARTBEAT_MISSES * ivl)
            sock.setsockopt(zmq.HEARTBEAT_TTL, min(HEARTBEAT_MISSES * ivl, 6_553_500))  # the upstream drops us as long after our last ping
        if self.curve is not None:
            sock.curve_publickey, sock.curve_secretkey, sock.curve_serverkey = self.curve
        sock.setsockopt(zmq.MAXMSGSIZE, MAX_MESSAGE_BYTES)  # a larger message drops the peer before it is allocated
        prefixes = [f"{k}/{a}" for a in self.actors for k in ("skeleton", "bvh", "calc")] or ["skeleton/", "bvh/", "calc/"]
        for p in prefixes:
            sock.setsockopt(zmq.SUBSCRIBE, p.encode())
        # the monitor is attached before the connection starts, so it sees the first handshake
        self._monitor_sock = sock.get_monitor_socket(_MONITOR_EVENTS)
        self._monitor = zmq.Socket.shadow(self._monitor_sock.underlying)  # NOBLOCK reads raise Again right away
        self._sock = sock
        try:
            sock.connect(self.endpoint)
        except zmq.ZMQError as err:
            raise ConfigError(f"cannot connect to {self.endpoint}: {err.strerror}", key="host") from None
        return sock

    def _read_monitor(self) -> None:
        """Count the connection events the socket monitor has queued (never waits)."""
        monitor = self._monitor
        if monitor is None:
            return
        while True:
            try:
                event = parse_monitor_message(monitor.recv_multipart(zmq.NOBLOCK))["event"]
            except zmq.Again:
                return
            except (zmq.ZMQError, ValueError):  # the monitor closed, or a message not of its form
                return
            if event == zmq.EVENT_HANDSHAKE_SUCCEEDED:
                self.count("connects")
                log.info("%s: connected", self.name)
            elif event == zmq.EVENT_DISCONNECTED:
                self.count("disconnects")
            elif event == zmq.EVENT_HANDSHAKE_FAILED_AUTH:
                self.count("auth_failures")
                if self.counters["auth_failures"] == 1:
                    log.warning(
                        "%s: the upstream refused this hub's CURVE key (is its public key in the upstream's curve_clients?)", self.name
                    )
            else:
                self.count("handshake_failures")
                if self.counters["handshake_failures"] == 1:
                    log.warning(
                        "%s: the handshake with the upstream failed: %s",
                        self.name,
                        "check curve_server is the upstream's public key"
                        if self.curve
                        else "does the upstream require CURVE (curve_secret, curve_server)?",
                    )

    async def frames(self) -> AsyncIterator[Frame]:
        sock = self._open()
        # the queued messages are drained through a plain shadow of the socket:
        # a NOBLOCK recv raises EAGAIN right away instead of through a Future
        reader: zmq.Socket[bytes] = zmq.Socket.shadow(sock.underlying)
        assembler = FrameAssembler(self.actors or None, eager=True)
        self.state = SourceState.WAITING
        last_frame = last_monitor = time.monotonic()
        messages = 0
        while True:
            timeout = self.pair_timeout if assembler.pending else min(self.idle, 0.5)
            if not await sock.poll(timeout * 1000):
                for frame, _ in assembler.flush():
                    last_frame = time.monotonic()
                    self.state = SourceState.STREAMING
                    yield frame
                self._read_monitor()
                last_monitor = time.monotonic()
                self._check_idle(last_monitor - last_frame)
                continue
            now = time.monotonic()
            if now - last_monitor >= MONITOR_EVERY_S:
                last_monitor = now
                self._read_monitor()
            for _ in range(DRAIN_MAX):  # drain what is queued, a bounded number before the loop runs others
                try:
                    parts = reader.recv_multipart(zmq.NOBLOCK)
                except zmq.Again:
                    break
                messages += 1
                if len(parts) != 2:
                    self.count("bad_messages")
                    continue
                try:
                    topic = parts[0].decode()
                except UnicodeDecodeError:
                    self.count("bad_messages")
                    continue
                if not self._take_actor(topic):
                    continue
                for frame, _ in assembler.feed(topic, parts[1], stamp_ns=time.time_ns()):
                    last_frame = time.monotonic()
                    self.state = SourceState.STREAMING
                    yield frame
                self.counters.update(assembler.counters)
                self.counters["messages"] = messages
            else:
                await asyncio.sleep(0)
            self._check_idle(time.monotonic() - last_frame)  # messages that make no frame do not keep it streaming

    def _check_idle(self, since_frame: float) -> None:
        """``stalled`` (counted once per stall) when no frame came for ``idle`` seconds."""
        if self.state != SourceState.STALLED and since_frame > self.idle:
            self.state = SourceState.STALLED
            self.count("stalls")
            log.warning("%s: stalled: no frame for %.3g s", self.name, self.idle)

    async def close(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(zmq.ZMQError):
                self._sock.disable_monitor()
            self._sock.close(0)
            self._sock = None
        self._monitor = None
        if self._monitor_sock is not None:
            self._monitor_sock.close(0)
            self._monitor_sock = None
        if self._ctx is not None:
            self._ctx.term()
            self._ctx = None
