"""The live view sink ``view://HOST:PORT``: a web page showing the hub's actors, status and calc plots.

``axisbridge serve --view`` adds it to the hub; ``axisbridge view`` feeds the
same sink from a running hub's ZeroMQ output (:meth:`ViewSink.take_frame`,
:meth:`ViewSink.take_status`), so both serve the same page from the same
code. Open ``http://HOST:PORT/`` (default ``http://127.0.0.1:7180/``).

The page (``static/``: plain HTML and ES modules, no build step) draws every
actor's calc ``X`` positions as a 3D skeleton with three.js (vendored in
``static/three/``, MIT, see its NOTICE.md), several actors side by side,
orbit and zoom with the mouse; it lists fps, drops per sink, source states
and, for the sensor sources, the solver's state; and it plots |V|, |A|, |W|
or the height of a chosen bone over the last seconds.

Cost to the hub: :meth:`ViewSink.publish_now` (``inline``) only keeps a
reference to each actor's latest frame; at most ``rate`` times a second a
tick encodes the latest frames of all actors into one binary message
(:mod:`.messages`) and hands it to every page's slot
(:class:`.server.ViewServer`); a page that is slower than that loses frames
(``dropped``), never delays the hub. Nothing is encoded while no page is open.

Needs ``websockets`` (``pip install "axisbridge[view]"``): the sink refuses to
be built without it (:class:`~axisbridge.errors.ExtraNotInstalledError`, exit 2).

``stats()``: ``subscribers`` (pages connected), ``sent`` messages,
``dropped`` (frames messages a slow page never took), ``refused`` (requests
refused: foreign Host or Origin, too many pages), ``closed_for_input`` (pages
closed because they sent something), ``not_found`` (HTTP paths that are no
file of the page), ``refused_connections`` (connections closed as they were accepted:
:data:`~.server.MAX_PENDING` requests were under way), ``refused_actors`` (actors past :data:`MAX_VIEW_ACTORS`), ``encode_errors``
(ticks whose frames message could not be built).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
from dataclasses import dataclass
from typing import Any, ClassVar

from axisbridge.errors import ConfigError, ExtraNotInstalledError, ProtocolError
from axisbridge.model.frame import Frame
from axisbridge.model.messages import Publication
from axisbridge.model.skeleton import Skeleton
from axisbridge.net.listen import bound_uri
from axisbridge.plugin.base import Sink
from axisbridge.plugin.options import Option
from axisbridge.plugin.uri import host_port, split_uri
from axisbridge.protocols import payload as pl
from axisbridge_plugins.sinks.view.messages import frames_message, skeleton_message, status_message
from axisbridge_plugins.sinks.view.server import ViewServer

__all__ = ["ViewSink", "DEFAULT_PORT", "MAX_VIEW_ACTORS", "INSTALL_HINT", "require_websockets"]

log = logging.getLogger(__name__)

DEFAULT_PORT = 7180
MAX_VIEW_ACTORS = 64
"""Actors the view follows; frames of further ones are counted (``refused_actors``) and not shown."""

INSTALL_HINT = 'the live view needs websockets: pip install "axisbridge[view]"'


def require_websockets() -> None:
    """Raise :class:`ExtraNotInstalledError` naming the ``view`` extra unless websockets (13 or later) imports."""
    try:
        import websockets.asyncio.server  # noqa: F401  (the API of websockets 13 and later)
    except ImportError:
        raise ExtraNotInstalledError(INSTALL_HINT) from None


@dataclass(slots=True, eq=False)
class _Actor:
    skeleton: Skeleton
    bones: tuple[str, ...]
    frame: Frame


class ViewSink(Sink):
    """Serve the live view page and feed it the latest frame of every actor, ``rate`` times a second."""

    OPTIONS: ClassVar[dict[str, Option]] = {
        "host": Option(str, "127.0.0.1", 'interface to bind ("*" or 0.0.0.0 for all)'),
        "port": Option(int, DEFAULT_PORT, "TCP port of the page (0 picks a free port)", minimum=0),
        "rate": Option(float, 30.0, "most frames messages a second sent to each page", minimum=1.0, maximum=120.0),
        "max_clients": Option(int, 16, "most pages open at once", minimum=1, maximum=256),
    }
    inline = True

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, rate: float = 30.0, max_clients: int = 16) -> None:
        if not 0 <= port <= 65535:
            raise ConfigError(f"port must be 0..65535, got {port}", key="port")
        require_websockets()
        self.host = "0.0.0.0" if host == "*" else host
        self.rate = float(rate)
        self.server = ViewServer(self.host, int(port), int(max_clients))
        self.name = f"view:{self.url}"
        self.refused_actors = 0
        self.encode_errors = 0
        self._actors: dict[str, _Actor] = {}
        self._fresh = False
        self._tick_task: asyncio.Task[None] | None = None

    @classmethod
    def options_from_uri(cls, uri: str) -> dict[str, Any]:
        _scheme, rest, query = split_uri(uri)
        host, port = host_port(rest or "//127.0.0.1", uri, default_port=DEFAULT_PORT)
        return {"host": host, "port": port, **query}

    @property
    def port(self) -> int:
        return self.server.port

    @property
    def url(self) -> str:
        """The page's address, ``http://HOST:PORT/`` (the real port once started)."""
        return bound_uri("http", self.host, self.server.port) + "/"

    @property
    def listens(self) -> list[str]:
        return [bound_uri("http", self.host, self.server.port)]

    async def start(self) -> None:
        try:
            await self.server.start()
        except OSError as err:
            reason = os.strerror(err.errno) if err.errno else str(err)
            raise ConfigError(
                f"cannot bind {self.url}: {reason} (another program has that port, or it needs privileges?)", key="port"
            ) from None
        self.name = f"view:{self.url}"
        self._tick_task = asyncio.create_task(self._tick(), name=f"{self.name} tick")
        log.info("live view on %s", self.url)

    async def stop(self) -> None:
        if self._tick_task is not None:
            self._tick_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._tick_task
            self._tick_task = None
        await self.server.stop()

    # ------------------------------------------------------------ input
    async def publish(self, publication: Publication) -> None:
        self.publish_now(publication)

    def publish_now(self, publication: Publication) -> None:
        frame = publication.frame
        if frame is not None:
            self.take_frame(frame)
            return
        for message in publication.messages:
            if message.kind == "status":
                try:
                    self.take_status(pl.decode(pl.finish(message.body, 0)))
                except ProtocolError as err:  # the hub's own status: a fault here is a bug, reported as a publish error
                    raise RuntimeError(f"status payload does not decode: {err}") from None

    def take_frame(self, frame: Frame) -> None:
        """Keep ``frame`` as its actor's latest (a frame without calc is skipped); a new skeleton goes to the pages now."""
        calc = frame.calc
        if calc is None:
            return
        actor = self._actors.get(frame.actor)
        if actor is None and len(self._actors) >= MAX_VIEW_ACTORS:
            self.refused_actors += 1
            return
        if actor is None or actor.skeleton is not frame.skeleton or actor.bones != calc.bones:
            self.server.push_skeleton(frame.actor, skeleton_message(frame.actor, calc.bones, frame.skeleton))
            self._actors[frame.actor] = _Actor(frame.skeleton, calc.bones, frame)
        else:
            actor.frame = frame
        self._fresh = True

    def take_status(self, status: dict[str, Any]) -> None:
        """Pass a decoded ``status`` payload (the hub's or an upstream hub's) on to the pages, with the view's counters."""
        self.server.push_status(status_message(status, self.stats()))

    # ------------------------------------------------------------ output
    def frames_now(self) -> bytes:
        """The ``frames`` message of every actor's latest frame."""
        rows = [
            (name, a.frame.frame, a.frame.t, a.frame.epoch, a.frame.calc) for name, a in self._actors.items() if a.frame.calc is not None
        ]
        return frames_message(rows)

    async def _tick(self) -> None:
        """At most ``rate`` times a second, on absolute deadlines: the latest frames to every page, when any came."""
        loop = asyncio.get_running_loop()
        period = 1.0 / self.rate
        t0 = loop.time()
        i = 1
        while True:
            await asyncio.sleep(max(0.0, t0 + i * period - loop.time()))
            i = max(i + 1, int((loop.time() - t0) / period) + 1)  # after a stall: skip the missed ticks
            if self._fresh and self.server.clients:
                self._fresh = False
                try:
                    self.server.push_frames(self.frames_now())
                except Exception:  # a frame the encoder cannot take must not end the view
                    self.encode_errors += 1
                    if self.encode_errors == 1:
                        log.exception("%s: frames message not built (further failures are counted: encode_errors)", self.name)

    def stats(self) -> dict[str, Any]:
        c = self.server.counters
        return {
            "subscribers": self.server.clients,
            "sent": c["sent"],
            "dropped": c["dropped"],
            "refused": c["refused"],
            "closed_for_input": c["closed_for_input"],
            "not_found": c["not_found"],
            "refused_connections": c["refused_connections"],
            "refused_actors": self.refused_actors,
            "encode_errors": self.encode_errors,
        }
