"""One asyncio server for the live view: the page's files over plain HTTP and its WebSocket at ``/ws``.

Built on ``websockets`` (the ``view`` extra): its ``process_request`` hook
answers plain GETs, so one port and one small, well-kept dependency serve both
the page and its live feed on the hub's own event loop, with no thread and no
web framework.

What a browser can do to the hub is bounded:

* Files come from a table built at start from the package's ``static`` folder;
  a request path is only ever a key into it (no file-system path is built from
  it, so ``..`` finds nothing), anything else is 404.
* Bound to a loopback address the server answers only requests whose ``Host``
  names a loopback address with its port (a web page cannot reach it through
  DNS rebinding); a WebSocket whose ``Origin`` is not the server itself is
  refused (403): another site open in the browser cannot read the stream.
* The page sends nothing: a client that sends a message is closed (1008), and
  messages above :data:`MAX_INCOMING` bytes close it before they are read.
* At most :data:`MAX_PENDING` connections that are not (yet) a page's
  WebSocket are open at once: a further one is closed as it is accepted
  (``refused_connections``), so half-open or slow requests cannot take the
  hub's file descriptors; each such connection lives at most
  ``open_timeout`` seconds (the request and the answer; a request's headers
  are capped by websockets: 128 lines of 8 KiB).
* Only GET is answered (405 otherwise); at most ``max_clients`` pages at once (more: 503). Each page has one
  pending slot per kind of message: a newer ``frames`` message replaces one a
  slow page has not taken yet (counted in ``dropped``), so a slow page costs
  a bounded amount of memory and never delays the hub or another page.
"""

from __future__ import annotations

import asyncio
import contextlib
import email.utils
import gzip
import http
import ipaddress
import logging
from dataclasses import dataclass, field
from importlib import resources
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from websockets.asyncio.server import Server, ServerConnection
    from websockets.http11 import Request, Response

__all__ = ["ViewServer", "load_static", "StaticFile", "MAX_INCOMING", "MAX_PENDING", "WS_PATH"]

log = logging.getLogger(__name__)

WS_PATH = "/ws"
"""The WebSocket's path; every other path is a file or 404."""

MAX_INCOMING = 1024
"""Largest WebSocket message (bytes) read from a page; a larger one closes the connection (the page sends none)."""

MAX_PENDING = 32
"""Most connections open at once besides the pages' WebSockets (HTTP requests, handshakes under way)."""

_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".md": "text/plain; charset=utf-8",
    ".png": "image/png",
}
_LOOPBACK_NAMES = ("localhost", "127.0.0.1", "[::1]")


@dataclass(frozen=True, slots=True)
class StaticFile:
    """One file of the page: its MIME type, bytes and gzip-compressed bytes."""

    content_type: str
    body: bytes
    gzipped: bytes


def load_static(package: str = __package__ or "axisbridge_plugins.sinks.view", folder: str = "static") -> dict[str, StaticFile]:
    """URL path -> file, for every file under ``folder`` of ``package`` (``/`` serves ``index.html``)."""
    table: dict[str, StaticFile] = {}

    def walk(node: Any, prefix: str) -> None:
        for child in sorted(node.iterdir(), key=lambda c: c.name):
            if child.is_dir():
                walk(child, f"{prefix}{child.name}/")
            elif child.is_file():
                suffix = "." + child.name.rsplit(".", 1)[-1] if "." in child.name else ""
                body = child.read_bytes()
                kind = _TYPES.get(suffix, "application/octet-stream")
                table[f"{prefix}{child.name}"] = StaticFile(kind, body, gzip.compress(body, 6, mtime=0))

    walk(resources.files(package).joinpath(folder), "/")
    if "/index.html" in table:
        table["/"] = table["/index.html"]
    return table


@dataclass(eq=False)
class _Client:
    """One connected page: the messages waiting for it, one slot per kind."""

    connection: ServerConnection
    skeletons: dict[str, str] = field(default_factory=dict)
    status: str | None = None
    frames: bytes | None = None
    wake: asyncio.Event = field(default_factory=asyncio.Event)


class ViewServer:
    """Serve the page and push messages to every connected page without ever waiting on one.

    ``skeletons`` (actor -> latest skeleton text) and ``status`` (latest status
    text) are what a page gets when it connects; :meth:`push_frames` and friends
    hand a message to every page's slot and return at once.
    """

    def __init__(self, host: str, port: int, max_clients: int = 16, open_timeout: float = 10.0) -> None:
        self.host, self.port, self.max_clients = host, port, max_clients
        self.open_timeout = open_timeout
        self.connections = 0  # TCP connections open now: pages and the rest
        self.skeletons: dict[str, str] = {}
        self.status: str | None = None
        self.files: dict[str, StaticFile] = {}
        self.counters = {"clients_served": 0, "sent": 0, "dropped": 0, "refused": 0, "closed_for_input": 0, "not_found": 0}
        self.counters["refused_connections"] = 0  # connections closed as accepted: MAX_PENDING were open
        self._clients: set[_Client] = set()
        self._server: Server | None = None
        self._loopback = _is_loopback(host)

    @property
    def clients(self) -> int:
        return len(self._clients)

    async def start(self) -> None:
        """Load the page's files and bind; an address that cannot be bound raises OSError."""
        from websockets.asyncio.server import serve

        self.files = await asyncio.to_thread(load_static)
        self._server = await serve(
            self._handle,
            self.host,
            self.port,
            create_connection=_counted_connection(self),
            open_timeout=self.open_timeout,
            process_request=self._process_request,
            compression=None,  # float32 frames do not compress; deflate would cost the hub's loop per page
            max_size=MAX_INCOMING,
            max_queue=4,
            ping_interval=20,
            ping_timeout=20,
            close_timeout=2,
            server_header=None,
            logger=log,
        )
        if self.port == 0:
            self.port = int(self._server.sockets[0].getsockname()[1])

    async def stop(self) -> None:
        if self._server is not None:
            self._server.close(close_connections=True)
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._server.wait_closed(), 3.0)
            self._server = None

    # ------------------------------------------------------------ pushing
    def push_skeleton(self, actor: str, text: str) -> None:
        self.skeletons[actor] = text
        for c in self._clients:
            c.skeletons[actor] = text
            c.wake.set()

    def forget_actors(self) -> None:
        """Drop the known skeletons (a page connecting later learns the current ones only)."""
        self.skeletons.clear()

    def push_status(self, text: str) -> None:
        self.status = text
        for c in self._clients:
            c.status = text
            c.wake.set()

    def push_frames(self, data: bytes) -> None:
        for c in self._clients:
            if c.frames is not None:
                self.counters["dropped"] += 1
            c.frames = data
            c.wake.set()

    # ------------------------------------------------------------ HTTP
    def _host_allowed(self, request: Request) -> bool:
        if not self._loopback:
            return True
        host = request.headers.get("Host", "")
        return host in {f"{name}:{self.port}" for name in _LOOPBACK_NAMES}

    def _process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        """A file, a refusal, or None to go on with the WebSocket handshake at :data:`WS_PATH`."""
        path = request.path.split("?", 1)[0]
        if getattr(request, "method", "GET") != "GET":
            self.counters["refused"] += 1
            return connection.respond(http.HTTPStatus.METHOD_NOT_ALLOWED, "only GET\n")
        if not self._host_allowed(request):
            self.counters["refused"] += 1
            return connection.respond(http.HTTPStatus.FORBIDDEN, "unknown Host\n")
        if path == WS_PATH:
            origin = request.headers.get("Origin")
            if origin is not None and origin != f"http://{request.headers.get('Host', '')}":
                self.counters["refused"] += 1
                return connection.respond(http.HTTPStatus.FORBIDDEN, "cross-origin WebSocket refused\n")
            if len(self._clients) >= self.max_clients:
                self.counters["refused"] += 1
                return connection.respond(http.HTTPStatus.SERVICE_UNAVAILABLE, f"at most {self.max_clients} pages at once\n")
            return None
        file = self.files.get(path)
        if file is None:
            self.counters["not_found"] += 1
            return connection.respond(http.HTTPStatus.NOT_FOUND, "not found\n")
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        gz = "gzip" in request.headers.get("Accept-Encoding", "")
        body = file.gzipped if gz else file.body
        headers = Headers(
            [
                ("Date", email.utils.formatdate(usegmt=True)),
                ("Connection", "close"),
                ("Content-Type", file.content_type),
                ("Content-Length", str(len(body))),
                ("Cache-Control", "no-cache"),
                ("X-Content-Type-Options", "nosniff"),
            ]
        )
        if gz:
            headers["Content-Encoding"] = "gzip"
        return Response(200, "OK", headers, body)

    # ------------------------------------------------------------ WebSocket
    async def _handle(self, connection: ServerConnection) -> None:
        client = _Client(connection, dict(self.skeletons), self.status)
        if self.skeletons or self.status:
            client.wake.set()
        self._clients.add(client)
        self.counters["clients_served"] += 1
        reader = asyncio.create_task(self._refuse_input(client))
        writer = asyncio.create_task(self._feed(client))
        try:
            await asyncio.wait((reader, writer), return_when=asyncio.FIRST_COMPLETED)
        finally:
            self._clients.discard(client)
            for task in (reader, writer):
                task.cancel()
            await asyncio.gather(reader, writer, return_exceptions=True)

    async def _refuse_input(self, client: _Client) -> None:
        """Wait for the page to close; a page that sends anything is closed (the view takes no input)."""
        from websockets.exceptions import ConnectionClosed

        with contextlib.suppress(ConnectionClosed):
            await client.connection.recv()
            self.counters["closed_for_input"] += 1
            await client.connection.close(1008, "this page takes no input")

    async def _feed(self, client: _Client) -> None:
        """Send what waits for one page: skeletons, then the status, then the latest frames."""
        from websockets.exceptions import ConnectionClosed

        conn = client.connection
        with contextlib.suppress(ConnectionClosed):
            while True:
                await client.wake.wait()
                client.wake.clear()
                while client.skeletons:
                    actor = next(iter(client.skeletons))
                    await conn.send(client.skeletons.pop(actor))
                    self.counters["sent"] += 1
                if client.status is not None:
                    text, client.status = client.status, None
                    await conn.send(text)
                    self.counters["sent"] += 1
                if client.frames is not None:
                    data, client.frames = client.frames, None
                    await conn.send(data)
                    self.counters["sent"] += 1


def _counted_connection(view: ViewServer) -> Any:
    """A websockets ``ServerConnection`` class that counts ``view``'s connections and closes one past :data:`MAX_PENDING`."""
    from websockets.asyncio.server import ServerConnection

    class CountedConnection(ServerConnection):
        def connection_made(self, transport: asyncio.BaseTransport) -> None:
            super().connection_made(transport)
            view.connections += 1
            if view.connections - len(view._clients) > MAX_PENDING:
                view.counters["refused_connections"] += 1
                transport.abort()  # before a byte is read: its handler sees the connection lost and ends

        def connection_lost(self, exc: Exception | None) -> None:
            view.connections -= 1
            super().connection_lost(exc)

    return CountedConnection


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False
