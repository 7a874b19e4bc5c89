"""``axisbridge replay FILE [--speed X] [--loop] [--sink URI]... [--duration S]``.

``serve`` with one replay source (FILE: .bvh, .calc or .mcap); without
``--sink`` it publishes to the default sinks (ZeroMQ :7100, VMC :39539).
"""

from __future__ import annotations

import argparse

from axisbridge.cli import as_usage_error
from axisbridge.cli.serve import add_duration, add_sink_uris, resolve, run_hub, with_cli_options
from axisbridge.errors import ConfigError
from axisbridge.plugin.registry import load_source

__all__ = ["register"]


def _speed(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number (1 = the recorded rate), got {text!r}")
    return value


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "replay",
        help="replay a .bvh, .calc or .mcap file through the hub",
        description="Replay FILE (.bvh, .calc or .mcap) at its recorded rate (times --speed) to the sinks; "
        "a recording reproduces its original pacing and payloads.",
    )
    p.add_argument("file", metavar="FILE", help="a .bvh, .calc or .mcap file")
    p.add_argument("--speed", type=_speed, default=1.0, help="playback speed factor (default 1 = the recorded rate)")
    p.add_argument("--loop", action="store_true", help="start over at the end (default: stop after one pass)")
    add_sink_uris(p)
    add_duration(p)
    p.set_defaults(func=_replay)
    return p


def _replay(args: argparse.Namespace) -> int:
    try:
        source = load_source("replay").from_options({"path": args.file, "speed": args.speed, "loop": args.loop})
    except ConfigError as err:  # the plugin's "path" is the positional argument here
        raise as_usage_error(err, {"path": "FILE"}) from None
    sources, sinks, hub = resolve(None, (), args.sink, sources=[source])  # type: ignore[list-item]
    return run_hub(sources, sinks, with_cli_options(hub, args), args.duration, status_line=not args.no_status, command="replay")
