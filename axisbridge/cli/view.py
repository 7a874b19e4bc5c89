"""``axisbridge view [ENDPOINT] [--host HOST] [--port PORT]``: a running hub, live, in a browser.

Subscribes to a hub's ZeroMQ output (default tcp://127.0.0.1:7100) and serves
the live view page at http://127.0.0.1:7180/ (the same page and code as
``axisbridge serve --view``: the ``view`` sink, fed here with the upstream's
frames and its ``status``, so the page shows that hub's fps, drops and
sources). Needs the view extra: pip install "axisbridge[view]". A hub whose
ZeroMQ sink requires CURVE takes ``--curve-secret`` and ``--curve-server`` as
``listen`` does (docs/security.md). Runs until Ctrl-C, SIGTERM or
``--duration``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys
import time
from typing import Any, Protocol, runtime_checkable

from axisbridge.cli import description, positive_seconds
from axisbridge.cli.listen import DEFAULT_ENDPOINT, QUIET_S, curve_keys, normalize_endpoint
from axisbridge.cli.serve import add_view_options, open_to_all, view_sink
from axisbridge.model.frame import Frame

__all__ = ["register", "run", "ViewFeed", "DRAIN_MAX", "MAX_MESSAGE_BYTES"]

DRAIN_MAX = 256
"""Messages taken in one go before the event loop serves the pages (a flood cannot starve them)."""

MAX_MESSAGE_BYTES = 1 << 20
"""The largest ZeroMQ message frame taken from the hub (a 59-bone calc payload is about 4 KB)."""


@runtime_checkable
class ViewFeed(Protocol):
    """What ``view`` feeds: the ``view`` sink's two inputs besides the hub's publications."""

    def take_frame(self, frame: Frame) -> None: ...

    def take_status(self, status: dict[str, Any]) -> None: ...


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "view",
        help="show a running hub live in a browser (needs the view extra)",
        description=description(__doc__),
    )
    p.add_argument(
        "endpoint",
        nargs="?",
        default=DEFAULT_ENDPOINT,
        type=normalize_endpoint,
        help=f"the hub's ZeroMQ PUB endpoint (default {DEFAULT_ENDPOINT})",
    )
    add_view_options(p, flag=False)
    p.add_argument("--duration", type=positive_seconds, default=None, metavar="SECONDS", help="stop after this many seconds")
    p.add_argument("--curve-secret", metavar="NAME.key_secret", help="CURVE: this client's secret key file (axisbridge keys NAME)")
    p.add_argument("--curve-server", metavar="SERVER.key", help="CURVE: the hub's public key file")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Serve the page fed from ``args.endpoint`` until Ctrl-C, SIGTERM or ``--duration`` (exit 0)."""
    sink = view_sink(args, option="view")
    curve = curve_keys(args)
    if not isinstance(sink, ViewFeed):
        raise TypeError(f"the installed 'view' sink ({type(sink).__name__}) cannot be fed from ZeroMQ")
    return asyncio.run(_watch(sink, sink, args.endpoint, curve, args.duration))


def _say(line: str) -> None:
    print(f"axisbridge view: {line}", file=sys.stderr, flush=True)


async def _watch(sink: Any, feed: ViewFeed, endpoint: str, curve: tuple[bytes, bytes, bytes] | None, duration: float | None) -> int:
    import zmq
    import zmq.asyncio

    from axisbridge.errors import ProtocolError
    from axisbridge.protocols import payload as pl
    from axisbridge.protocols.regroup import FrameAssembler

    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    installed = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
            installed.append(sig)
    ctx = zmq.asyncio.Context()
    sock = ctx.socket(zmq.SUB)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.MAXMSGSIZE, MAX_MESSAGE_BYTES)
    sock.setsockopt(zmq.RCVHWM, 1000)
    if curve is not None:
        sock.curve_publickey, sock.curve_secretkey, sock.curve_serverkey = curve
    sock.setsockopt(zmq.SUBSCRIBE, b"")
    reader: zmq.Socket[bytes] = zmq.Socket.shadow(sock.underlying)  # plain recv with NOBLOCK raises Again here, not in a Future
    assembler = FrameAssembler(eager=True)
    received = bad = 0
    try:
        async with sink:
            sock.connect(endpoint)
            _say(f"{sink.url} shows {endpoint} (Ctrl-C stops){open_to_all([sink])}")
            start = loop.time()
            end = None if duration is None else start + duration
            quiet_said = False
            while not stop.is_set() and (end is None or loop.time() < end):
                if not await sock.poll(200):
                    if not received and not quiet_said and loop.time() - start >= QUIET_S:
                        quiet_said = True
                        _say(
                            f"nothing received from {endpoint} in {QUIET_S:g} s: is a hub publishing there (axisbridge serve)? still waiting"
                        )
                    continue
                for _ in range(DRAIN_MAX):
                    try:
                        parts = reader.recv_multipart(zmq.NOBLOCK)
                    except zmq.Again:
                        break
                    received += 1
                    if len(parts) != 2:
                        bad += 1
                        continue
                    topic = bytes(parts[0]).decode("utf-8", errors="replace")
                    payload = bytes(parts[1])
                    if topic == "status":
                        try:
                            feed.take_status(pl.decode(payload))
                        except ProtocolError:
                            bad += 1
                        continue
                    for frame, _log_ns in assembler.feed(topic, payload, stamp_ns=time.time_ns()):
                        feed.take_frame(frame)
                await asyncio.sleep(0)
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
        sock.close(0)
        ctx.term()
    skipped = bad + sum(assembler.counters.values())
    _say(f"stopped: received {received} messages" + (f", {skipped} skipped or incomplete" if skipped else ""))
    return 0
