"""``axisbridge simulate``: stand-ins for the hardware.

``simulate axis`` broadcasts a take as Axis Neuron does (SPEC section 6,
:class:`axisbridge_simulator.AxisNeuronSimulator`). Further targets register
themselves: a module ``axisbridge.cli.simulate_<name>`` for each name in
:data:`TARGETS` with ``register(targets) -> argparse.ArgumentParser`` is
added to the ``simulate`` subcommands when it exists: ``sensors`` (raw IMU packets)
and ``walk`` (a walk whose feet do not slide, written to a BVH file).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import importlib
import signal
import sys
from pathlib import Path
from typing import Any

from axisbridge.cli import positive_float, positive_int, positive_seconds
from axisbridge.errors import ConfigError, UsageError

__all__ = ["register", "TARGETS", "run_axis"]

#: optional simulator targets living in their own modules ``axisbridge.cli.simulate_<name>``
TARGETS = ("sensors", "walk")


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    """Add ``simulate`` with its targets to the top-level subcommands."""
    parser = subparsers.add_parser(
        "simulate",
        help="stand-ins for Axis Neuron and the sensors",
        description="Stand-ins for the hardware: an Axis Neuron broadcaster (axis), the raw packets of 17 IMU modules (sensors), and a walk whose feet do not slide for measuring the hip drift (walk).",
    )
    targets = parser.add_subparsers(dest="target", metavar="TARGET")
    targets.required = True
    register_axis(targets)
    for name in TARGETS:
        module_name = f"axisbridge.cli.simulate_{name}"
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as err:
            if err.name == module_name:
                continue
            raise
        module.register(targets)
    return parser


def _port(text: str) -> int:
    if not text.isdigit() or not 0 <= int(text) <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port from 0 to 65535, got {text!r}")
    return int(text)


MAX_AVATARS = 64
"""Axis Neuron streams a handful of avatars; more would only flood the socket."""


def _avatar_count(text: str) -> int:
    n = positive_int(text)
    if n > MAX_AVATARS:
        raise argparse.ArgumentTypeError(f"{text!r}: at most {MAX_AVATARS} avatars")
    return n


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT with a port from 1 to 65535, got {text!r}")
    return host or "127.0.0.1", int(port)


def register_axis(targets: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    p = targets.add_parser(
        "axis",
        help="broadcast a take as Axis Neuron does (BVH / calc, TCP server or UDP sender)",
        description=(
            "A stand-in Axis Neuron broadcaster speaking SPEC section 6. By default it serves the bundled demo take "
            "over TCP (BVH on 7001, calc on 7003) to every client that connects, looping at the take's rate; with "
            "--udp it sends datagrams instead. Stop it with Ctrl-C."
        ),
    )
    p.add_argument("--file", "-f", help="take to play: .bvh, .calc or .mcap (default: the bundled demo take)")
    p.add_argument("--host", default="127.0.0.1", help="address the TCP servers bind to (default 127.0.0.1)")
    p.add_argument("--bvh-port", type=_port, default=7001, help="TCP port of the BVH stream (default 7001; 0 picks one)")
    p.add_argument("--calc-port", type=_port, default=7003, help="TCP port of the calc stream (default 7003; 0 picks one)")
    p.add_argument("--no-calc", action="store_true", help="do not compute or serve the calc stream")
    p.add_argument("--format", choices=("binary", "string"), default="binary", help="broadcast format (default binary)")
    p.add_argument("--udp", type=_host_port, metavar="HOST:PORT", help="send BVH datagrams to HOST:PORT instead of serving TCP")
    p.add_argument("--calc-udp", type=_host_port, metavar="HOST:PORT", help="send calc datagrams to HOST:PORT (UDP mode)")
    p.add_argument(
        "--avatars", type=_avatar_count, default=1, help=f"copies of the avatar to send, 1 m apart (default 1, at most {MAX_AVATARS})"
    )
    p.add_argument("--duration", type=positive_seconds, metavar="SECONDS", help="stop after this many seconds")
    p.add_argument("--speed", type=positive_float, default=1.0, help="playback speed factor (default 1)")
    p.add_argument("--once", action="store_true", help="play the take once instead of looping")
    p.add_argument("--name", help="avatar name (default: the take's name)")
    p.add_argument("--with-disp", action="store_true", help="send displacement: 6 values per joint (354 for 59 joints)")
    p.add_argument("--with-reference", action="store_true", help="prepend the 6 reference values (WithReference)")
    p.set_defaults(func=run_axis)
    return p


def _load_take(path: str | None, option: str = "--file") -> Any:
    """The take at ``path`` (.bvh, .calc, .mcap; None: the bundled demo); errors name ``option``."""
    from axisbridge.data import demo_path

    if path is None:
        demo = demo_path()
        if not demo.is_file():
            raise ConfigError(f"the bundled demo take is missing ({demo}); pass a take with {option}", key=option)
        path = str(demo)
    if not Path(path).is_file():
        raise UsageError(f"no such file {path!r}", key=option)
    if path.lower().endswith(".bvh"):
        from axisbridge.formats.bvh import read_bvh

        return read_bvh(path)
    import axisbridge

    return axisbridge.load(path)


def run_axis(args: argparse.Namespace) -> int:
    from axisbridge_simulator.axis import AxisNeuronSimulator

    take = _load_take(args.file)
    if args.calc_udp and not args.udp and args.no_calc:
        raise UsageError("--calc-udp with --no-calc sends nothing", key="--calc-udp")
    udp_mode = args.udp is not None or args.calc_udp is not None
    sim = AxisNeuronSimulator(
        take,
        host=args.host,
        bvh_port=None if udp_mode else args.bvh_port,
        calc_port=None if (udp_mode or args.no_calc) else args.calc_port,
        fmt=args.format,
        udp=args.udp,
        calc_udp=None if args.no_calc else args.calc_udp,
        avatars=args.avatars,
        with_disp=args.with_disp,
        with_reference=args.with_reference,
        loop=not args.once,
        speed=args.speed,
        name=args.name,
    )
    asyncio.run(_run(sim, args.duration))
    return 0


async def _run(sim: Any, duration: float | None) -> None:
    """Run until the duration ends, the take ends (``--once``), or SIGINT / SIGTERM."""
    await sim.start()
    print(f"axisbridge simulate axis: {sim.describe()}", file=sys.stderr, flush=True)
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    streaming = asyncio.create_task(sim.run(duration))
    stopping = asyncio.create_task(stop.wait())
    try:
        await asyncio.wait({streaming, stopping}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in (streaming, stopping):
            task.cancel()
        await asyncio.gather(streaming, stopping, return_exceptions=True)
        await sim.stop()
    if streaming.done() and not streaming.cancelled() and streaming.exception() is not None:
        raise streaming.exception()  # type: ignore[misc]
    print(f"axisbridge simulate axis: sent {sim.frames_sent} frames", file=sys.stderr)
