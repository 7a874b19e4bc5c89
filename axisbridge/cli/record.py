"""``axisbridge record OUT.mcap [--overwrite] [--source URI]... [--duration S]``.

``serve`` with one record sink; with no ``--source`` it records the
embedded default (the demo take in a loop). An existing OUT.mcap is replaced
only with ``--overwrite``; a full disk closes the recording with what it
holds and exits 1.
"""

from __future__ import annotations

import argparse

from axisbridge.cli import as_usage_error
from axisbridge.cli.outputs import add_overwrite
from axisbridge.cli.serve import add_duration, add_source_uris, resolve, run_hub, with_cli_options
from axisbridge.errors import ConfigError
from axisbridge.plugin.registry import load_sink

__all__ = ["register"]


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "record",
        help="record sources to an MCAP file",
        description="Record every topic (skeleton, bvh, calc, status) to OUT.mcap until Ctrl-C, SIGTERM or --duration; "
        "with no --source, the embedded default (the demo take).",
    )
    p.add_argument("out", metavar="OUT.mcap", help="the MCAP file to write (an existing one only with --overwrite)")
    add_overwrite(p, "OUT.mcap")
    add_source_uris(p)
    add_duration(p)
    p.set_defaults(func=_record)
    return p


def _record(args: argparse.Namespace) -> int:
    try:
        sink = load_sink("record").from_options({"path": args.out, "overwrite": args.overwrite})
    except ConfigError as err:  # the plugin's "path" is the positional argument here
        raise as_usage_error(err, {"path": "OUT.mcap"}) from None
    sources, sinks, hub = resolve(None, args.source, (), sinks=[sink])  # type: ignore[list-item]
    return run_hub(
        sources,
        sinks,
        with_cli_options(hub, args),
        args.duration,
        status_line=not args.no_status,
        command="record",
        overwrite_hints={sink: "--overwrite"},
    )
