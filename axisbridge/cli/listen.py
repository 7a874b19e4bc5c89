"""``axisbridge listen [ENDPOINT] [--topic PREFIX] [--count N] [--json]``: subscribe and print.

One line per message: the topic, ``seq``, ``frame``, ``t`` and a summary of
the payload, with two latencies: ``hub`` = ``pub_ns - stamp_ns`` (source
frame received -> sent) and ``wire`` = receipt here - ``pub_ns`` (same clock
only on the same machine). ``--json`` prints each decoded payload as one JSON
object instead (arrays as lists, plus ``topic``). A payload that does not
decode is reported on stderr and skipped. A hub whose ZeroMQ sink requires
CURVE takes ``--curve-secret`` (this client's ``NAME.key_secret``, its public
key listed in the sink's ``curve_clients``) and ``--curve-server`` (the hub's
public ``NAME.key``); see docs/security.md.

On stderr it says what it waits on, once when nothing has come after
:data:`QUIET_S` seconds, and at exit what it received (messages per topic
kind, skipped payloads), so stdout holds only the messages.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import IO, Any

import numpy as np
import zmq

from axisbridge.cli import description, positive_int, positive_seconds
from axisbridge.errors import ConfigError, ProtocolError, UsageError
from axisbridge.protocols import payload as pl

__all__ = ["register", "run", "summarize", "to_json", "normalize_endpoint", "curve_keys"]

DEFAULT_ENDPOINT = "tcp://127.0.0.1:7100"
QUIET_S = 3.0
"""Seconds without a message after which ``listen`` says that nothing is publishing there."""


def normalize_endpoint(text: str) -> str:
    """``tcp://H:P`` from ``tcp://H:P``, ``zmq+tcp://H:P`` or ``H:P``; ``*`` is not allowed to connect."""
    text = text.removeprefix("zmq+")
    if "://" not in text:
        text = "tcp://" + text
    scheme, rest = text.split("://", 1)
    bad = argparse.ArgumentTypeError(f"{text!r} is not an endpoint like tcp://127.0.0.1:7100")
    if scheme not in ("tcp", "ipc", "inproc") or not rest:
        raise bad
    if scheme == "tcp":
        host, _, port = rest.rpartition(":")
        if not host or any(c.isspace() for c in host) or host == "*" or not port.isdigit() or not 0 < int(port) < 65536:
            raise bad
    return text


def _ms(ns: int) -> str:
    return f"{ns / 1e6:.2f}ms"


def _vec(a: Any, n: int = 3) -> str:
    return "[" + " ".join(f"{x:.3f}" for x in np.asarray(a).ravel()[:n]) + "]"


def summarize(topic: str, d: dict[str, Any], received_ns: int | None = None) -> str:
    """The one-line summary ``listen`` prints for a decoded payload (a field of the wrong type is named, not raised)."""
    try:
        return _summary(topic, d, received_ns)
    except (TypeError, ValueError, KeyError, IndexError, AttributeError, OverflowError) as err:
        return f"{topic} seq={d.get('seq')!r:.20} malformed payload ({type(err).__name__}: {str(err)[:80]})"


def _summary(topic: str, d: dict[str, Any], received_ns: int | None) -> str:
    kind = pl.topic_kind(topic)
    head = f"{topic} seq={d.get('seq')} frame={d.get('frame')} t={float(d.get('t', 0.0)):.3f}"
    if kind == "skeleton":
        body = (
            f"joints={len(d.get('joints', []))} channels={sum(len(c) for c in d.get('channels', []))} "
            f"order={d.get('rotation_order')} frame_time={float(d.get('frame_time', 0.0)):.5f} calc_bones={len(d.get('calc_bones', []))}"
        )
    elif kind == "bvh":
        values = d.get("values", np.zeros(0))
        body = f"values={values.size} root={_vec(values)}"
    elif kind == "calc":
        body = f"bones={d.get('bones')} X0={_vec(d['X'][0]) if 'X' in d and len(d['X']) else '[]'} contact={_vec(d['contact'], 2) if d.get('contact') is not None else '-'}"
    elif kind == "status":
        body = f"fps={d.get('fps')} dropped={d.get('dropped')} sources={d.get('sources')}"
    else:
        body = "keys=" + ",".join(k for k in d if k not in ("v", "actor", "seq", "frame", "t", "stamp_ns", "pub_ns"))
    lat = ""
    if isinstance(d.get("pub_ns"), int) and isinstance(d.get("stamp_ns"), int):
        lat = f" hub={_ms(d['pub_ns'] - d['stamp_ns'])}"
        if received_ns is not None:
            lat += f" wire={_ms(received_ns - d['pub_ns'])}"
    return f"{head} {body}{lat}"


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, bytes):
        return value.hex()
    return value


def to_json(topic: str, d: dict[str, Any]) -> str:
    """One JSON line: ``topic`` then the decoded payload with arrays as lists."""
    return json.dumps({"topic": topic, **_plain(d)}, separators=(",", ":"))


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "listen",
        help="subscribe to a hub's ZeroMQ output and print one line per message",
        description=description(__doc__),
    )
    p.add_argument(
        "endpoint",
        nargs="?",
        default=DEFAULT_ENDPOINT,
        type=normalize_endpoint,
        help=f"PUB endpoint to connect to (default {DEFAULT_ENDPOINT})",
    )
    p.add_argument(
        "--topic",
        action="append",
        default=None,
        metavar="PREFIX",
        help="topic prefix to subscribe to, e.g. bvh/ or skeleton/alice (repeatable; default all)",
    )
    p.add_argument("--count", type=positive_int, default=None, metavar="N", help="exit after N messages")
    p.add_argument("--duration", type=positive_seconds, default=None, metavar="SECONDS", help="exit after this many seconds")
    p.add_argument("--json", action="store_true", help="print each decoded payload as a JSON line")
    p.add_argument("--curve-secret", metavar="NAME.key_secret", help="CURVE: this client's secret key file (axisbridge keys NAME)")
    p.add_argument("--curve-server", metavar="SERVER.key", help="CURVE: the hub's public key file")
    p.set_defaults(func=run)
    return p


def curve_keys(args: argparse.Namespace) -> tuple[bytes, bytes, bytes] | None:
    """(public, secret, server public) from ``--curve-secret`` and ``--curve-server``; None when neither is given."""
    secret, server = getattr(args, "curve_secret", None), getattr(args, "curve_server", None)
    if not secret and not server:
        return None
    if not (secret and server):
        raise UsageError("CURVE needs both --curve-secret and --curve-server", key="--curve-server" if secret else "--curve-secret")
    from axisbridge.net.curve import read_key_pair, read_public_key

    try:
        public, own = read_key_pair(secret, "--curve-secret")
        return public, own, read_public_key(server, "--curve-server")
    except ConfigError as err:
        raise UsageError(err.reason, key=err.key) from None


def run(args: argparse.Namespace, out: IO[str] | None = None) -> int:
    """Subscribe and print until ``--count`` messages, ``--duration`` seconds or Ctrl-C (exit 0)."""
    out = out or sys.stdout
    curve = curve_keys(args)
    ctx = zmq.Context()
    sock = ctx.socket(zmq.SUB)
    sock.setsockopt(zmq.LINGER, 0)
    if curve is not None:
        sock.curve_publickey, sock.curve_secretkey, sock.curve_serverkey = curve
    for prefix in args.topic or [""]:
        sock.setsockopt(zmq.SUBSCRIBE, prefix.encode())
    sock.connect(args.endpoint)
    topics = ", ".join(args.topic) if args.topic else "all topics"
    _say(f"waiting on {args.endpoint} ({topics}; Ctrl-C stops)")
    start = time.monotonic()
    end = None if args.duration is None else start + args.duration
    seen = bad = 0
    kinds: dict[str, int] = {}
    quiet_said = False
    try:
        while args.count is None or seen < args.count:
            wait = 200 if end is None else max(0, min(200, int((end - time.monotonic()) * 1000)))
            if end is not None and time.monotonic() >= end:
                break
            if not sock.poll(wait):
                if not seen and not quiet_said and time.monotonic() - start >= QUIET_S:
                    quiet_said = True
                    _say(
                        f"nothing received from {args.endpoint} in {QUIET_S:g} s: is a hub publishing there (axisbridge serve)? still waiting"
                    )
                continue
            parts = sock.recv_multipart()
            received = time.time_ns()
            seen += 1
            topic = parts[0].decode(errors="replace")
            kind = topic.split("/", 1)[0][:32]
            if kind in kinds or len(kinds) < 64:  # a hostile publisher's topics cannot grow the count table
                kinds[kind] = kinds.get(kind, 0) + 1
            try:
                if len(parts) != 2:
                    raise ProtocolError(f"{len(parts)} message frames, expected 2 (topic, payload)")
                d = pl.decode(parts[1])
            except ProtocolError as err:
                bad += 1
                print(f"axisbridge listen: {topic}: skipped: {err}", file=sys.stderr)
                continue
            out.write((to_json(topic, d) if args.json else summarize(topic, d, received)) + "\n")
            out.flush()
    except KeyboardInterrupt:
        pass
    except BrokenPipeError:  # `axisbridge listen | head`
        return 0
    finally:
        sock.close(0)
        ctx.term()
    per_kind = ", ".join(f"{k} {n}" for k, n in sorted(kinds.items()))
    _say(f"received {seen} messages" + (f" ({per_kind})" if per_kind else "") + (f", {bad} skipped" if bad else ""))
    return 0


def _say(line: str) -> None:
    """One line on stderr (stdout holds only the messages)."""
    print(f"axisbridge listen: {line}", file=sys.stderr, flush=True)
