"""ZeroMQ sink ``zmq+tcp://HOST:PORT``: a bound PUB socket (CONTRACT.md "ZeroMQ").

Every message goes out as two frames ``[topic, payload]``, the payload being
the hub's encoded body finished with ``pub_ns = time.time_ns()`` just before
the send. Sends never block: the PUB socket keeps at most ``hwm`` messages
per subscriber and drops the rest *for that subscriber only* (it sees a gap
in ``seq``), so a subscriber that stops reading slows nobody. ``LINGER`` is 0
while running; :meth:`ZmqSink.stop` gives queued messages at most ``linger``
milliseconds to leave, then drops them.

The hub calls :meth:`ZmqSink.publish_now` straight from its pipeline step
(``inline``: a PUB send never waits). The context's I/O thread keeps the
normal scheduling policy, so a send wakes it at once: it writes to the
subscribers while the hub goes on with the other sinks.

CURVE (docs/security.md): with ``curve_secret`` (the server's
``NAME.key_secret``) the socket is a CURVE server: every link is encrypted
and only the subscribers whose public keys ``curve_clients`` lists (key
files, or folders of ``*.key`` files) are admitted, checked by pyzmq's ZAP
authenticator on the hub's event loop; a subscriber with another key, or
none, receives nothing.

``stats()`` reports ``subscribers`` (TCP peers connected, from the socket
monitor), ``sent`` messages, ``dropped`` (sends refused with ``EAGAIN``) and
``rejected`` (handshakes refused: a key not listed, no CURVE, a bad greeting).
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import time
from typing import Any, ClassVar

import zmq
import zmq.asyncio
from zmq.utils.monitor import parse_monitor_message

from axisbridge.errors import ConfigError
from axisbridge.model.messages import Publication
from axisbridge.net.curve import ClientKeys, read_client_keys, read_key_pair, start_authenticator
from axisbridge.net.listen import bound_uri
from axisbridge.plugin.base import Sink
from axisbridge.plugin.options import Option
from axisbridge.plugin.uri import host_port, split_uri
from axisbridge.protocols.payload import finish

__all__ = ["ZmqSink", "DEFAULT_PORT"]

log = logging.getLogger(__name__)

DEFAULT_PORT = 7100

_NOBLOCK = int(zmq.NOBLOCK)
_MORE_NOBLOCK = int(zmq.SNDMORE) | int(zmq.NOBLOCK)


class ZmqSink(Sink):
    """Publish every message on a bound PUB socket."""

    OPTIONS: ClassVar[dict[str, Option]] = {
        "host": Option(str, "127.0.0.1", 'interface to bind ("*" or 0.0.0.0 for all)'),
        "port": Option(int, DEFAULT_PORT, "TCP port to bind (0 picks a free port)", minimum=0),
        "hwm": Option(int, 256, "messages queued per subscriber before that subscriber's frames drop", minimum=1),
        "topics": Option(list, [], "topic kinds to send (skeleton, bvh, calc, status); empty sends all"),
        "linger": Option(int, 200, "milliseconds stop() waits for messages still queued to go out", minimum=0),
        "curve_secret": Option(str, "", "CURVE: the server's secret key file (NAME.key_secret of 'axisbridge keys NAME'); empty: no CURVE"),
        "curve_clients": Option(list, [], "CURVE: the subscribers admitted: their public key files, or folders of *.key files"),
    }

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        hwm: int = 256,
        topics: list[str] | None = None,
        linger: int = 200,
        curve_secret: str = "",
        curve_clients: list[str] | None = None,
    ) -> None:
        if not 0 <= port <= 65535:
            raise ConfigError(f"port must be 0..65535, got {port}", key="port")
        self.host = "0.0.0.0" if host == "*" else host
        self.port = int(port)
        self.hwm = int(hwm)
        self.linger = int(linger)
        kinds = tuple(topics or ())
        bad = [k for k in kinds if k not in ("skeleton", "bvh", "calc", "status")]
        if bad:
            raise ConfigError(f"unknown topic kind {bad[0]!r} (known: skeleton, bvh, calc, status)", key="topics")
        self.kinds = kinds
        #: (public, secret) of the CURVE server, and the client keys it admits; None: no CURVE
        self.curve: tuple[bytes, bytes] | None = None
        self.clients: ClientKeys | None = None
        if curve_clients and not curve_secret:
            raise ConfigError("needs curve_secret, the server's own secret key file", key="curve_clients")
        if curve_secret:
            self.curve = read_key_pair(curve_secret, "curve_secret")
            if not curve_clients:
                raise ConfigError("required with curve_secret: the subscribers' public key files or a folder of them", key="curve_clients")
            self.clients = ClientKeys(read_client_keys(curve_clients, "curve_clients"))
        self._auth: Any = None
        self.rejected = 0
        self.name = f"zmq+tcp://{self.host}:{self.port}"
        self.sent = 0
        self.dropped = 0
        self.subscribers = 0
        self._ctx: zmq.asyncio.Context | None = None
        self._sock: zmq.asyncio.Socket | None = None
        self._sender: zmq.Socket[bytes] | None = None
        self._monitor_task: asyncio.Task[None] | None = None
        self._monitor: zmq.asyncio.Socket | None = None
        self._topics: dict[str, bytes] = {}

    @classmethod
    def options_from_uri(cls, uri: str) -> dict[str, Any]:
        _scheme, rest, query = split_uri(uri)
        host, port = host_port(rest, uri, default_port=DEFAULT_PORT)
        return {"host": host, "port": port, **query}

    @property
    def endpoint(self) -> str:
        """The bound endpoint, ``tcp://HOST:PORT`` (the real port once started)."""
        return f"tcp://{self.host}:{self.port}"

    async def start(self) -> None:
        self._ctx = zmq.asyncio.Context()
        if self.clients is not None:
            self._auth = start_authenticator(self._ctx, self.clients)
        sock = self._ctx.socket(zmq.PUB)
        sock.setsockopt(zmq.SNDHWM, self.hwm)
        sock.setsockopt(zmq.LINGER, 0)
        if self.curve is not None:
            sock.curve_publickey, sock.curve_secretkey = self.curve
            sock.curve_server = True
        # attached before the bind, so it sees the first subscriber's connection too
        monitor = sock.get_monitor_socket(
            zmq.EVENT_ACCEPTED
            | zmq.EVENT_DISCONNECTED
            | zmq.EVENT_HANDSHAKE_FAILED_AUTH
            | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
            | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
        )
        try:
            if self.port == 0:
                self.port = sock.bind_to_random_port(f"tcp://{self.host}")
            else:
                sock.bind(self.endpoint)
        except zmq.ZMQError as err:
            with contextlib.suppress(zmq.ZMQError):
                sock.disable_monitor()
            monitor.close(0)
            sock.close(0)
            self._stop_auth()
            self._ctx.term()
            self._ctx = None
            in_use = err.errno in (zmq.EADDRINUSE, errno.EACCES)  # taken, or below 1024 without the right
            reason = str(err.strerror).split(" (addr=")[0]  # pyzmq appends the endpoint, which the message names already
            why = (
                f"{reason} (another program has that port, or it needs privileges?)"
                if in_use
                else f"{reason} (check the host, {self.host!r})"
            )
            raise ConfigError(f"cannot bind {self.endpoint}: {why}", key="port" if in_use else "host") from None
        self._sock = sock
        # sends go through a plain (synchronous) shadow of the same socket: a PUB
        # send with NOBLOCK never waits, and this way EAGAIN raises right here
        # instead of landing in a Future nobody awaits
        self._sender = zmq.Socket.shadow(sock.underlying)
        self.name = f"zmq+tcp://{self.host}:{self.port}"
        self._monitor = monitor
        self._monitor_task = asyncio.create_task(self._watch(monitor), name=f"{self.name} monitor")
        log.info("publishing on %s%s", self.endpoint, " (CURVE)" if self.curve else "")

    @property
    def listens(self) -> list[str]:
        return [bound_uri("zmq+tcp", self.host, self.port)]

    def _stop_auth(self) -> None:
        if self._auth is not None:
            self._auth.stop()
            self._auth = None

    async def _watch(self, monitor: zmq.asyncio.Socket) -> None:
        """Count connected subscribers from the socket monitor's events."""
        try:
            while True:
                event = parse_monitor_message(await monitor.recv_multipart())
                if event["event"] == zmq.EVENT_ACCEPTED:
                    self.subscribers += 1
                elif event["event"] == zmq.EVENT_DISCONNECTED:
                    self.subscribers = max(0, self.subscribers - 1)
                else:  # a handshake refused (the connection is then closed: DISCONNECTED follows)
                    self.rejected += 1
        except asyncio.CancelledError:
            raise
        except zmq.ZMQError as err:
            if err.errno not in (zmq.ETERM, zmq.ENOTSOCK):
                log.warning("%s: subscriber monitor stopped: %s", self.name, err)
        finally:
            monitor.close(0)

    #: PUB sends with NOBLOCK never wait: the hub calls publish_now() from its pipeline step
    inline = True

    async def publish(self, publication: Publication) -> None:
        self.publish_now(publication)

    def publish_now(self, publication: Publication) -> None:
        sock = self._sender
        if sock is None:
            raise RuntimeError(f"{self.name}: publish() before start()")
        kinds = self.kinds
        topics = self._topics
        send = sock.send
        for message in publication.messages:
            if kinds and message.kind not in kinds:
                continue
            topic = topics.get(message.topic)
            if topic is None:
                topic = topics[message.topic] = message.topic.encode()
                if len(topics) > 4096:
                    topics.clear()
            try:
                # two frames [topic, payload]; plain int flags (the IntFlag arithmetic of
                # send_multipart costs more than the send itself)
                send(topic, _MORE_NOBLOCK)
                send(finish(message.body, time.time_ns()), _NOBLOCK)
                self.sent += 1
            except zmq.Again:
                self.dropped += 1

    async def stop(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(zmq.ZMQError):
                self._sock.disable_monitor()
            self._sender = None
            # LINGER stays 0 while running; on stop the last frames get a bounded
            # moment to leave (a stalled subscriber cannot hold the exit longer)
            self._sock.close(linger=self.linger)
            self._sock = None
        if self._monitor_task is not None:
            self._monitor_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._monitor_task
            self._monitor_task = None
        if self._monitor is not None:
            # closed here too: a task cancelled before its first step never runs its finally,
            # and an open socket would hold the context's term() forever
            self._monitor.close(0)
            self._monitor = None
        self._stop_auth()
        if self._ctx is not None:
            await asyncio.to_thread(self._ctx.term)
            self._ctx = None

    def stats(self) -> dict[str, Any]:
        return {"subscribers": self.subscribers, "sent": self.sent, "dropped": self.dropped, "rejected": self.rejected}
