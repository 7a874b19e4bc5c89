"""``axisbridge serve``: run the hub; also the shared code path of ``replay`` and ``record``.

``serve [-c CONFIG.toml] [--source URI]... [--sink URI]... [--view] [--duration S]``.
With no config and no URIs it runs the embedded default
(:mod:`axisbridge.cli.defaults`). ``--source`` replaces the configured or
default sources, ``--sink`` the sinks. SIGINT / SIGTERM stop it gracefully
(exit 0). SIGUSR1 (POSIX) asks every source that can be recalibrated (the
sensor sources: ``serial:``, ``usb:``, ``sensors+udp://``) to calibrate again
at the subject's next still T-pose: ``kill -USR1 <pid of axisbridge serve>``.
``--view`` adds the live view sink (``view://``, the ``view`` extra): a web
page at ``http://127.0.0.1:7180/`` (``--view-host``, ``--view-port``) showing
the hub's actors, status and calc plots live.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from axisbridge.cli import positive_seconds
from axisbridge.errors import ConfigError, UnknownPluginError, UsageError
from axisbridge.hub.config import HUB_OPTIONS, HubConfig, load_config
from axisbridge.hub.profile import StageProfile, format_summary
from axisbridge.plugin.base import CalibrationGuided, Plugin, Recalibrating, Sink, Source

__all__ = [
    "register",
    "with_cli_options",
    "add_duration",
    "add_sink_uris",
    "add_source_uris",
    "add_view_options",
    "view_sink",
    "open_to_all",
    "recalibrate_sources",
    "resolve",
    "run_hub",
]

DEFAULT_VIEW_PORT = 7180
"""The live view's TCP port (the ``view`` sink's default)."""


def add_duration(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--duration", type=positive_seconds, metavar="SECONDS", help="stop after this many seconds (default: run until Ctrl-C)"
    )
    parser.add_argument("--no-status", action="store_true", help="do not draw the live status line on the terminal")
    parser.add_argument(
        "--calc-bones",
        choices=HUB_OPTIONS["calc_bones"].choices,
        default=None,
        help="calc computed from BVH frames: all bones (default; 59 with fingers for Axis Neuron) or the 21 body segments "
        "(overrides [hub] calc_bones)",
    )
    parser.add_argument(
        "--profile",
        action="store_true",
        default=None,
        help="time every frame's way through the hub (source wake-up, pipeline, encode, each sink's send); status "
        "messages carry the stage times and a table of them is printed at exit (as [hub] profile = true)",
    )


def add_source_uris(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--source",
        action="append",
        default=[],
        metavar="URI",
        help="a source URI, repeatable; replaces the configured / default sources "
        "(replay:PATH?speed=1&loop=1, axis+tcp://HOST:PORT, axis+udp://BIND:PORT, serial:DEVICE, usb:VID:PID, sensors+udp://BIND:PORT, zmq+tcp://HOST:PORT)",
    )


def add_sink_uris(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--sink",
        action="append",
        default=[],
        metavar="URI",
        help="a sink URI, repeatable; replaces the configured / default sinks (zmq+tcp://HOST:PORT, osc://HOST:PORT?profile=vmc|native, record:PATH.mcap, lsl:[PREFIX])",
    )


def add_view_options(parser: argparse.ArgumentParser, flag: bool = True) -> None:
    """``--view-host`` and ``--view-port`` (``--host`` / ``--port`` when not ``flag``), and ``--view`` when ``flag``."""
    prefix = "--view-" if flag else "--"
    if flag:
        parser.add_argument(
            "--view", action="store_true", help='also serve the live view page (needs the view extra: pip install "axisbridge[view]")'
        )
    parser.add_argument(
        f"{prefix}host",
        dest="view_host",
        default="127.0.0.1",
        metavar="HOST",
        help='interface the page binds (default 127.0.0.1; "*" or 0.0.0.0 for all, see docs/security.md)',
    )
    parser.add_argument(
        f"{prefix}port", dest="view_port", type=int, default=DEFAULT_VIEW_PORT, metavar="PORT", help="TCP port of the page (default 7180)"
    )


def view_sink(args: argparse.Namespace, option: str = "--view") -> Sink:
    """The live view sink of ``args.view_host`` / ``args.view_port``; a bad option is a usage error and a missing extra
    an :class:`~axisbridge.errors.ExtraNotInstalledError` (both exit 2)."""
    from axisbridge.cli import as_usage_error
    from axisbridge.plugin.registry import load_sink

    try:
        return load_sink("view").from_options({"host": args.view_host, "port": args.view_port})  # type: ignore[return-value]
    except ConfigError as err:
        prefix = "--view-" if option == "--view" else "--"
        raise as_usage_error(err, {"host": f"{prefix}host", "port": f"{prefix}port"}) from None


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "serve",
        help="run the hub (default: the demo take to ZeroMQ :7100 and VMC :39539)",
        description="Run the streaming hub until Ctrl-C, SIGTERM or --duration; SIGUSR1 recalibrates the sensor sources "
        "(at the next still T-pose). With no config and no URIs: "
        "the bundled demo take in a loop, to ZeroMQ tcp://127.0.0.1:7100 and VMC over OSC to 127.0.0.1:39539.",
    )
    p.add_argument(
        "-c", "--config", metavar="CONFIG.toml", help="a TOML config with [[sources]], [[sinks]] and [hub] tables (see configs/)"
    )
    add_source_uris(p)
    add_sink_uris(p)
    add_view_options(p)
    add_duration(p)
    p.set_defaults(func=_serve)
    return p


def _serve(args: argparse.Namespace) -> int:
    if args.config and not Path(args.config).exists():
        raise UsageError("no such config file", args.config)
    view = [view_sink(args)] if args.view else []
    config = load_config(args.config) if args.config else None
    sources, sinks, hub = resolve(config, args.source, args.sink)
    sinks += view
    return run_hub(sources, sinks, with_cli_options(hub, args), args.duration, status_line=not args.no_status)


def with_cli_options(hub: dict[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    """``hub`` options with those given on the command line (:func:`add_duration`'s flags) put over them."""
    if getattr(args, "calc_bones", None) is not None:
        hub = {**hub, "calc_bones": args.calc_bones}
    if getattr(args, "profile", None):
        hub = {**hub, "profile": True}
    return hub


def resolve(
    config: HubConfig | None,
    source_uris: Sequence[str] = (),
    sink_uris: Sequence[str] = (),
    sources: Sequence[Source] | None = None,
    sinks: Sequence[Sink] | None = None,
) -> tuple[list[Source], list[Sink], dict[str, Any]]:
    """Choose sources and sinks: explicit objects, else URIs, else the config, else the embedded default."""
    from axisbridge.plugin.registry import sink_from_uri, source_from_uri

    try:
        if sources is None and source_uris:
            sources = [source_from_uri(u) for u in source_uris]
        if sinks is None and sink_uris:
            sinks = [sink_from_uri(u) for u in sink_uris]
    except (ConfigError, UnknownPluginError) as err:  # the command line is wrong: exit 2
        raise UsageError(str(err)) from None
    if config is not None:
        sources = sources if sources is not None else config.sources
        sinks = sinks if sinks is not None else config.sinks
    missing = tuple(k for k, v in (("sources", sources), ("sinks", sinks)) if v is None)
    hub = dict(config.hub) if config is not None else None
    if missing:
        from axisbridge.cli.defaults import default_config

        default = default_config(missing)
        sources = sources if sources is not None else default.sources
        sinks = sinks if sinks is not None else default.sinks
        hub = hub if hub is not None else dict(default.hub)
    if hub is None:
        from axisbridge.hub.config import HUB_OPTIONS

        hub = {k: o.default for k, o in HUB_OPTIONS.items()}
    assert sources is not None and sinks is not None
    if not sources:
        raise ConfigError("no sources: give --source URI or [[sources]] in the config")
    return list(sources), list(sinks), hub


def recalibrate_sources(sources: Sequence[Source]) -> int:
    """Call ``recalibrate()`` on every source that has one (SIGUSR1); returns how many."""
    count = 0
    for src in sources:
        if isinstance(src, Recalibrating):
            src.recalibrate()
            count += 1
    what = f"{count} source(s) will calibrate again at the next still T-pose" if count else "no source can be recalibrated"
    print(f"axisbridge serve: recalibrate requested: {what}", file=sys.stderr, flush=True)
    return count


def open_to_all(plugins: Sequence[Source | Sink]) -> str:
    """``; listening on all interfaces: URI, ... (see docs/security.md)`` for what binds every interface, else ""."""
    from axisbridge.net.listen import on_every_interface

    wide = on_every_interface([uri for p in plugins for uri in p.listens])
    return f"; listening on all interfaces: {', '.join(wide)} (see docs/security.md)" if wide else ""


def run_hub(
    sources: Sequence[Source],
    sinks: Sequence[Sink],
    hub_options: dict[str, Any],
    duration: float | None,
    status_line: bool = True,
    command: str = "serve",
    overwrite_hints: Mapping[Plugin, str] | None = None,
) -> int:
    """Run a hub to completion in a fresh event loop; SIGINT / SIGTERM stop it gracefully.

    First refuses a run whose plugins would destroy a file
    (:func:`~axisbridge.cli.outputs.check_plugin_files`, ``overwrite_hints``
    naming how this command asks for an overwrite). Says on stderr what it
    connects when it starts and what each sink published when it stops, as
    ``axisbridge COMMAND: ...`` (the live status line only draws on a
    terminal). Returns 0, or 1 when a plugin lost data it was to keep
    (:attr:`~axisbridge.plugin.base.Plugin.failed`: a recording's disk filled
    up), after a line saying what was lost.
    """
    from axisbridge.cli.outputs import check_plugin_files

    check_plugin_files([*sources, *sinks], overwrite_hints)
    return asyncio.run(_run(list(sources), list(sinks), hub_options, duration, status_line, command))


async def _run(
    sources: list[Source], sinks: list[Sink], opts: dict[str, Any], duration: float | None, status_line: bool, command: str
) -> int:
    from axisbridge.cli.outputs import label
    from axisbridge.cli.status import StatusLine
    from axisbridge.hub.hub import Hub
    from axisbridge.hub.pipeline import Pipeline

    line = StatusLine(enabled=None if (status_line and opts.get("status_line", True)) else False)
    _print_calibration(sources, line, command)
    hub = Hub(
        sources,
        sinks,
        status_interval=opts.get("status_interval", 1.0),
        skeleton_interval=opts.get("skeleton_interval", 1.0),
        drain_timeout=opts.get("drain_timeout", 2.0),
        on_status=line.update,
        pipeline=Pipeline(body_only=opts.get("calc_bones", "all") == "body"),
        freeze_gc=True,
        max_actors=opts.get("max_actors", 32),
        profile=opts.get("profile", False),
    )
    loop = asyncio.get_running_loop()
    installed: list[signal.Signals] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, hub.stop)
            installed.append(sig)
    if hasattr(signal, "SIGUSR1"):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(signal.SIGUSR1, recalibrate_sources, sources)
            installed.append(signal.SIGUSR1)
    print(f"axisbridge {command}: {hub.describe()} (Ctrl-C stops){open_to_all([*sources, *sinks])}", file=sys.stderr, flush=True)
    try:
        await hub.run(duration)
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
        line.close()
    sink_stats = hub.status()["sinks"]
    sent = ", ".join(
        f"{name} {info['published']} published, {info['dropped']} dropped"
        + (f", {info['undelivered']} not delivered (failed)" if info.get("undelivered") else "")
        for name, info in sink_stats.items()
    )
    print(f"axisbridge {command}: stopped ({sent or 'no sinks'})", file=sys.stderr, flush=True)
    if hub.profile is not None:
        _print_profile(hub.profile, command)
    losses = [_loss(name, sink, info) for sink, (name, info) in zip(sinks, sink_stats.items()) if sink.failed is not None]
    losses += [f"{label(src)} failed: {src.failed}" for src in sources if src.failed is not None]
    if losses:
        print(f"axisbridge {command}: error: {'; '.join(losses)}", file=sys.stderr, flush=True)
        return 1
    return 0


def _print_calibration(sources: Sequence[Source], line: Any, command: str) -> None:
    """Have every source with a calibration sequence print its steps as they happen (``axisbridge COMMAND: NAME: ...``)."""
    from axisbridge.cli.calibration import describe_step
    from axisbridge.cli.outputs import label

    def printer(prefix: str) -> Callable[[Any], None]:
        return lambda event: line.message(prefix + describe_step(event))

    for src in sources:
        if isinstance(src, CalibrationGuided):
            src.on_calibration(printer(f"axisbridge {command}: {label(src)}: "))


def _loss(name: str, sink: Sink, info: dict[str, Any]) -> str:
    """One sink's failure and what it cost: the messages it had taken and lost, the publications it was not given."""
    lost = [
        f"{info['lost']} messages it had taken" if info.get("lost") else "",
        f"{info['undelivered']} publications after the failure" if info.get("undelivered") else "",
    ]
    text = ", ".join(part for part in lost if part)
    return f"{name} failed: {sink.failed}" + (f"; not recorded: {text}" if text else "")


def _print_profile(profile: StageProfile, command: str) -> None:
    """The stage table of the frames the ring still holds (``--profile``), on stderr."""
    summary = profile.summary(0)
    head = f"axisbridge {command}: profile of the last {summary['frames']} frames (us between marks; docs/benchmarks.md 'Stages'):"
    print("\n".join([head, *("  " + line for line in format_summary(summary))]), file=sys.stderr, flush=True)
