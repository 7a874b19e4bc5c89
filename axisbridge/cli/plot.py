"""``axisbridge plot FILE --bones Hips,RightFoot --quantity rotation --out plot.png``.

One panel per quantity and bone, against time in seconds. Quantities:
rotation (deg, local), position (cm, global BVH axes), X (m, N-E-D),
V (m/s, N-E-D), Q (s x y z, global), A (g, sensor axes), W (rad/s, sensor
axes). Needs matplotlib: pip install 'axisbridge[plot]'. An existing image
is replaced only with ``--overwrite``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from axisbridge.cli import description, existing_file, input_file, positive_float
from axisbridge.cli.outputs import add_overwrite, new_output
from axisbridge.cli.progress import Progress

__all__ = ["register", "run"]

_QUANTITIES = ("rotation", "position", "X", "V", "Q", "A", "W")


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if value != value or value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be zero or more seconds")
    return value


def _quantities(text: str) -> list[str]:
    names = [name.strip() for name in text.split(",") if name.strip()]
    bad = [name for name in names if name not in _QUANTITIES]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"{text!r}: choose from {', '.join(_QUANTITIES)}")
    return names


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "plot",
        help="plot BVH or calc quantities of bones over time (PNG)",
        description=description(__doc__),
    )
    parser.add_argument("file", metavar="FILE", type=input_file, help=".bvh, .calc or .mcap file (@demo: the bundled demo take)")
    parser.add_argument("--bones", metavar="A,B", help="comma-separated joint / calc bone names (default: the root)")
    parser.add_argument(
        "--quantity",
        "-q",
        action="append",
        type=_quantities,
        metavar="Q[,Q]",
        help=f"what to plot, repeatable or comma-separated: {', '.join(_QUANTITIES)} (default: rotation and position for BVH, X and Q for calc)",
    )
    parser.add_argument("--out", "-o", metavar="PLOT.png", help="output image (default: FILE's stem + .png in the current folder)")
    parser.add_argument("--start", type=_seconds, metavar="S", help="first second to plot")
    parser.add_argument("--end", type=_seconds, metavar="S", help="last second to plot")
    parser.add_argument(
        "--skeleton", metavar="AVATAR.bvh", help="avatar for a calc file's rotation/position (default: Axis Neuron template)"
    )
    parser.add_argument("--frame-time", type=positive_float, metavar="S", help="seconds per frame for a calc file (default 1/120)")
    add_overwrite(parser, "the --out image")
    parser.set_defaults(func=run)
    return parser


PLOT_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")
"""Image formats ``--out`` may name (matplotlib writes each without extra packages)."""


def run(args: argparse.Namespace) -> int:
    from axisbridge.plot import plot_file

    path = Path(args.file)
    suffix = path.suffix.lower()
    if suffix not in (".bvh", ".calc", ".mcap"):
        args.command_parser.error(f"FILE {path}: unsupported suffix {path.suffix or '(none)'!r}; use .bvh, .calc or .mcap")
    existing_file(args.file)
    if args.start is not None and args.end is not None and args.start >= args.end:
        args.command_parser.error(f"--start {args.start} must be before --end {args.end}")
    quantities = [q for group in args.quantity for q in group] if args.quantity else None
    quantities = quantities or (["X", "Q"] if suffix == ".calc" else ["rotation", "position"])
    bones = [b.strip() for b in args.bones.split(",") if b.strip()] if args.bones is not None else None
    if bones == []:
        args.command_parser.error("--bones needs at least one name")
    out = Path(args.out) if args.out else Path(path.stem + ".png")
    if out.suffix.lower() not in PLOT_SUFFIXES:
        args.command_parser.error(f"--out {out}: unsupported suffix {out.suffix or '(none)'!r}; use {', '.join(PLOT_SUFFIXES)}")
    new_output(out, args.overwrite, reads=(args.file, args.skeleton))
    with Progress("plot", total=1, unit="plots") as bar:
        bar.set_stage(f"reading {path.name} and drawing")
        plot_file(
            path, bones, quantities, out, args.start, args.end, skeleton=args.skeleton, frame_time=args.frame_time, overwrite=args.overwrite
        )
        bar.advance()
    print(f"wrote {out}")
    return 0
