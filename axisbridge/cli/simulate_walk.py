"""``axisbridge simulate walk``: write a walk whose feet do not slide (a consistent truth for the hip drift).

Registered into the ``simulate`` group by :mod:`axisbridge.cli.simulate`
(its ``TARGETS``). The motion: :func:`axisbridge_simulator.gait.walk_take`
(heel and toe rockers about still points, two-bone leg inverse kinematics,
a straight line or laps of a circle). Feed the file to ``simulate sensors
--file`` to measure the solver's hip drift against a truth that does not
slide its feet, as captured walks do.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from axisbridge.cli import as_usage_error
from axisbridge.cli.outputs import add_overwrite, new_output
from axisbridge.cli.progress import Progress
from axisbridge.errors import ConfigError, UsageError

__all__ = ["register", "run_walk"]

#: walk parameter -> the option that sets it, so an error names what the user typed
_OPTIONS = {"seconds": "--seconds", "seed": "--seed", "speed": "--speed", "cycle_s": "--cycle", "radius_cm": "--radius"}


def register(targets: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    """Add ``simulate walk`` to the ``simulate`` targets."""
    from axisbridge.cli import positive_float, positive_seconds

    p = targets.add_parser(
        "walk",
        help="write a walk whose feet roll on still points (BVH), for the hip drift",
        description=(
            "Write a BVH walk on the Axis Neuron skeleton in which every foot contact is a pure roll: the heel and "
            "toe points the stance tracker pins stay still in the world, so a solver's hip drift is measured against a "
            "truth that does not slide its feet. Straight, or laps of a circle with --radius. Reproducible from --seed."
        ),
    )
    p.add_argument(
        "--out",
        "-o",
        required=True,
        metavar="WALK.bvh",
        help="file to write: .bvh (what simulate sensors --file takes), or .calc, .csv, .mcap by its suffix",
    )
    p.add_argument("--seconds", type=positive_seconds, default=60.0, help="length of the walk (default 60)")
    p.add_argument("--seed", type=int, default=0, help="seed of the per-step variation (default 0)")
    p.add_argument("--speed", type=positive_float, default=1.15, help="walking speed in m/s (default 1.15)")
    p.add_argument("--cycle", type=positive_float, default=1.06, help="gait cycle (two steps) in s (default 1.06)")
    p.add_argument(
        "--radius",
        type=float,
        default=0.0,
        metavar="CM",
        help="walk laps of a circle of this radius in cm (at least 100), turning left (default 0: a straight line)",
    )
    p.add_argument("--skeleton", metavar="AVATAR.bvh", help="avatar whose bone lengths to use (default the Axis Neuron template)")
    add_overwrite(p, "--out")
    p.set_defaults(func=run_walk)
    return p


def run_walk(args: argparse.Namespace) -> int:
    """Write the walk; returns the exit status (0). Bad options raise UsageError (exit 2) naming the option."""
    from axisbridge.formats import WRITE_SUFFIXES, save
    from axisbridge_simulator.gait import WalkParameters, walk_take

    if Path(args.out).suffix.lower() not in WRITE_SUFFIXES:
        raise UsageError(
            f"{args.out}: unsupported suffix {Path(args.out).suffix or '(none)'!r}; use {', '.join(WRITE_SUFFIXES)}", key="--out"
        )
    skeleton = None
    if args.skeleton:
        from axisbridge.cli.simulate import _load_take

        skeleton = _load_take(args.skeleton, option="--skeleton").skeleton
    try:
        params = WalkParameters(speed=args.speed, cycle_s=args.cycle, radius_cm=args.radius)
        take = walk_take(args.seconds, seed=args.seed, params=params, skeleton=skeleton)  # also checks that the strides fit the legs
    except ConfigError as err:  # the same reason, named by the option the user typed
        raise as_usage_error(err, _OPTIONS) from None
    new_output(args.out, args.overwrite, reads=(args.skeleton,))  # once every option is known to be good, before the file is opened
    with Progress("simulate walk", total=take.n_frames, unit="frames") as bar:
        bar.set_stage("writing")
        save(take, args.out, overwrite=args.overwrite, progress=bar.update)
    path = "straight" if args.radius == 0 else f"laps of a {args.radius:g} cm circle"
    print(
        f"axisbridge simulate walk: {take.n_frames} frames at {1 / take.frame_time:g} Hz ({args.seconds:g} s, {path}, "
        f"{args.speed:g} m/s, seed {args.seed}) -> {args.out}",
        file=sys.stderr,
    )
    return 0
