"""``axisbridge simulate sensors``: a take sent as the raw packets of 17 IMU modules.

Registered into the ``simulate`` group by :mod:`axisbridge.cli.simulate`
(its ``TARGETS``). Packet content: :class:`axisbridge_simulator.sensors.SensorSimulation`
(a still T-pose, a transition, the take; virtual sensors with realistic
errors); the wire: :mod:`axisbridge_simulator.sensors_wire` (UDP datagrams
or a serial port, paced at 120 Hz on absolute deadlines).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import signal
import sys
from collections.abc import Iterator
from typing import Any

from axisbridge.cli.progress import Progress
from axisbridge.errors import UsageError

__all__ = ["register", "run_sensors"]

NOISE_CHOICES = ("realistic", "none", "realistic-sway", "realistic-sloppy", "realistic-stable", "realistic-trimmed")
"""``--noise`` choices: the simulator's ``NOISE_PROFILES``, listed here so that parsing does not import numpy."""


def register(targets: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    from axisbridge.cli import positive_seconds
    from axisbridge.cli.outputs import add_overwrite
    from axisbridge.cli.simulate import _host_port

    p = targets.add_parser(
        "sensors",
        help="send a take as raw IMU packets of 17 sensor modules (UDP or serial)",
        description=(
            "Turn a take into the open sensor packets (docs/sensor-protocol.md) of 17 modules strapped to the "
            "body: the calibration sequence (a still T-pose, then the A, S, L and Q poses), a transition, then the take at "
            "120 Hz, with realistic MEMS errors (accelerometer, gyroscope, magnetometer) unless --noise none. Send them to an axisbridge sensors+udp:// or serial: source."
        ),
    )
    p.add_argument(
        "--file",
        "-f",
        help="take to encode (.bvh, .calc, .mcap; default: the bundled demo); a take on another skeleton is retargeted onto the Axis Neuron template by joint names",
    )
    dest = p.add_mutually_exclusive_group(required=True)
    dest.add_argument("--udp", type=_host_port, metavar="HOST:PORT", help="send one packet per UDP datagram to HOST:PORT")
    dest.add_argument("--serial", metavar="DEVICE", help="write the packets to this serial device (e.g. a pty)")
    p.add_argument("--baudrate", type=int, default=921600, help="serial bit rate (default 921600)")
    p.add_argument(
        "--noise",
        choices=NOISE_CHOICES,
        default="realistic",
        help="sensor errors (default realistic; realistic-sway: also a subject swaying while holding the poses; "
        "realistic-sloppy: also a subject taking the A, S, L, Q poses up to 5 deg off at every joint; "
        "realistic-stable: a tenth of the gyro bias drift, modules at a steady temperature; "
        "realistic-trimmed: accelerometer bias 10 mg instead of 40, factory-trimmed modules)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed: the same seed sends the same packets (default 0)")
    p.add_argument("--truth", metavar="OUT.bvh", help="also write the exact motion encoded (frame i = packet sequence i)")
    p.add_argument("--tpose-seconds", type=float, default=3.0, help="still T-pose before the take (default 3)")
    p.add_argument(
        "--transition-seconds", type=float, default=1.0, help="blend from one calibration pose to the next and into the take (default 1)"
    )
    p.add_argument(
        "--calibration-poses",
        default="T,A,S,L,Q",
        metavar="POSES",
        help="the calibration sequence held before the take, comma separated, starting with T: T (T-pose), "
        "A (steady pose: arms down), S (half squat on the balls of the feet, arms forward), L (side lean, "
        "arms down), Q (a quarter turn on the spot, arms down, stepped round one planted foot at a time); default T,A,S,L,Q (the vendor's T, A, S, "
        "then a side lean and a quarter turn); T alone: the T-pose only",
    )
    p.add_argument("--pose-seconds", type=float, default=2.0, help="hold of each pose after the T-pose (default 2)")
    p.add_argument(
        "--moved-hold",
        metavar="POSE",
        help="a pose of --calibration-poses after T whose first hold the subject breaks: still 0.7 s, a movement back "
        "towards the previous pose and back, then the full hold (a failed hold, to see the calibration guidance)",
    )
    p.add_argument("--no-mag", action="store_true", help="6-axis modules: no magnetometer in the records")
    p.add_argument(
        "--keep-contacts",
        action="store_true",
        help="a take retargeted from another skeleton keeps its contacts: the hip follows the heel or toe the "
        "take planted, which stays still in 3D as a foot on the ground does, and the take is levelled onto the "
        "floor as a whole (as the bundled demo is built; walking, standing; not for jumps), at the packet rate "
        "(a take at another rate is resampled first); by default its hip path is scaled by the leg lengths, and "
        "its planted feet may slide",
    )
    p.add_argument("--loop", action="store_true", help="repeat (back to the T-pose after each pass) until stopped")
    p.add_argument("--duration", type=positive_seconds, metavar="SECONDS", help="stop after this many seconds")
    p.add_argument(
        "--suit-id", "--hub-id", dest="suit_id", type=int, default=1, help="suit id in the packet headers (default 1; --hub-id is the same)"
    )
    add_overwrite(p, "the --truth file")
    p.set_defaults(func=run_sensors)
    return p


def run_sensors(args: argparse.Namespace) -> int:
    from axisbridge.cli.outputs import new_output
    from axisbridge.cli.simulate import _load_take
    from axisbridge.model.presets import SENSORED_BONES
    from axisbridge_simulator.sensors import POSES, RATE_HZ, SensorSimulation, resample_take

    for key in ("tpose_seconds", "transition_seconds", "pose_seconds"):
        value = getattr(args, key)
        if not (math.isfinite(value) and value >= 0):
            raise UsageError(f"must be a number of seconds of at least 0, got {value}", key="--" + key.replace("_", "-"))
    if args.seed < 0:
        raise UsageError(f"must be a whole number of at least 0, got {args.seed}", key="--seed")
    if args.baudrate < 1:
        raise UsageError(f"must be a positive bit rate, got {args.baudrate}", key="--baudrate")
    poses = tuple(p.strip().upper() for p in args.calibration_poses.split(",") if p.strip())
    if not poses or poses[0] != "T" or any(p not in POSES for p in poses):
        raise UsageError(
            f"expected T followed by any of A, S, L, Q (e.g. T,A,S,L,Q), got {args.calibration_poses!r}", key="--calibration-poses"
        )
    moved = args.moved_hold.strip().upper() if args.moved_hold else None
    if moved is not None and moved not in poses[1:]:
        raise UsageError(
            f"expected one of the poses after T in --calibration-poses ({','.join(poses[1:]) or 'none'}), got {args.moved_hold!r}",
            key="--moved-hold",
        )
    if not 0 <= args.suit_id <= 0xFFFF:
        raise UsageError(f"must be 0..65535, got {args.suit_id}", key="--suit-id/--hub-id")
    take = _load_take(args.file)
    if args.truth:
        new_output(args.truth, args.overwrite, reads=(args.file,))  # after the options and the take are checked, before anything is sent
    if any(bone not in take.skeleton.joints for bone in SENSORED_BONES):
        from axisbridge.retarget import retarget_to_axis

        if args.keep_contacts:  # at the packet rate first, so the planted point is still in every packet's frame
            take = resample_take(take, 1.0 / RATE_HZ)
        take = retarget_to_axis(take, keep_contacts=args.keep_contacts)  # SkeletonMismatchError names the joints it could not match
        kept = ", its contacts kept" if args.keep_contacts else ""
        print(
            f"axisbridge simulate sensors: {args.file}: not an Axis Neuron skeleton, retargeted onto the Axis template "
            f"by joint names{kept} (--truth writes the retargeted take)",
            file=sys.stderr,
            flush=True,
        )
    sim = SensorSimulation(
        take,
        noise=args.noise,
        seed=args.seed,
        tpose_seconds=args.tpose_seconds,
        transition_seconds=args.transition_seconds,
        loop=args.loop,
        hub_id=args.suit_id,
        magnetometer=not args.no_mag,
        calibration_poses=poses,
        pose_seconds=args.pose_seconds,
        moved_hold=moved,
    )
    if args.truth:
        from axisbridge.formats.bvh import write_bvh

        with Progress("simulate sensors: --truth", total=sim.truth.n_frames, unit="frames") as bar:
            write_bvh(sim.truth, args.truth, overwrite=args.overwrite, progress=bar.update)
    where = f"UDP {args.udp[0]}:{args.udp[1]}" if args.udp else f"serial {args.serial}"
    print(
        f"axisbridge simulate sensors: {sim.n_frames} frames a pass ({sim.tpose_frames} T-pose, poses {','.join(poses)}, "
        f"take from frame {sim.take_start}, its own frame {sim.take_offset} on, {'6' if args.no_mag else '9'}-axis"
        f"{f', the {moved} hold broken once' if moved else ''}), noise {args.noise}, "
        f"seed {args.seed}, to {where}{' (looping)' if args.loop else ''}",
        file=sys.stderr,
        flush=True,
    )
    sent = asyncio.run(_send(sim, args))
    print(f"axisbridge simulate sensors: {'stopped' if sent < 0 else f'sent {sent} packets'}", file=sys.stderr)
    return 0


async def _send(sim: Any, args: argparse.Namespace) -> int:
    """Send the packets; a finite job (one pass, or ``--duration``) shows a bar of the packets sent."""
    from axisbridge_simulator.sensors import RATE_HZ

    total = None if args.loop else sim.n_frames
    if args.duration is not None:
        limit = math.ceil(args.duration * RATE_HZ)
        total = limit if total is None else min(total, limit)
    if total is None:  # looping until stopped: nothing to count down
        return await _paced(args, sim.packets())
    with Progress("simulate sensors", total=total, unit="packets") as bar:
        bar.set_stage("sending")
        return await _paced(args, _counted(sim.packets(), bar))


def _counted(packets: Iterator[Any], bar: Progress) -> Iterator[Any]:
    """``packets``, advancing ``bar`` by one for each taken."""
    for packet in packets:
        yield packet
        bar.advance()


async def _paced(args: argparse.Namespace, packets: Iterator[Any]) -> int:
    from axisbridge_simulator.sensors_wire import send_serial, send_udp

    if args.udp:
        job = send_udp(packets, args.udp[0], args.udp[1], duration=args.duration)
    else:
        job = send_serial(packets, args.serial, args.baudrate, duration=args.duration)
    loop = asyncio.get_running_loop()
    task = asyncio.ensure_future(job)
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, task.cancel)
    try:
        code: int = await task
        return code
    except asyncio.CancelledError:
        return -1
