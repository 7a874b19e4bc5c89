"""``axisbridge compare SOLVED TRUTH``: how far a solved take is from the truth it was made from.

The measure of docs/benchmarks.md ("Sensor solver accuracy"), for your own
runs: ``simulate sensors --truth truth.bvh`` into ``serve --sink
record:out.mcap``, then ``compare out.mcap truth.bvh``. Rows are matched by
frame number: a recording's bvh messages carry theirs (a sensor packet's
sequence number = the truth's frame index, so frames lost on the way or
published only after the calibration line up); a .bvh or .calc SOLVED is
row i = frame ``--first-frame`` + i. Both must be on the same skeleton layout.

Reported: the orientation error of the 21 calc segments (angle between the
solved and the true global rotation, degrees: mean, 95th percentile and
the worst segments), the end-effector error (Head, hands and feet End
Sites relative to the hip, cm), and the hip drift (how far the horizontal
hip error moved from the first compared frame to the last, cm per minute),
against the targets of the sensor solver (3 deg, 8 deg, 3 cm, 10 cm/min).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from axisbridge.cli import description, existing_file, input_file
from axisbridge.cli.progress import Progress
from axisbridge.errors import UsageError
from axisbridge.solver.accuracy import TARGETS

__all__ = ["register", "run"]

MISALIGNED_DEG = 30.0
"""A mean orientation error above this for a file without frame numbers is most likely rows that do not line up."""


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "compare",
        help="score a solved take (.mcap, .bvh, .calc) against its truth",
        description=description(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("solved", metavar="SOLVED", type=input_file, help="the solved take: a recording (.mcap) or a .bvh / .calc")
    parser.add_argument(
        "truth", metavar="TRUTH", type=input_file, help="the truth (.bvh, .calc or .mcap; @demo: the bundled demo take), frame i = row i"
    )
    parser.add_argument("--actor", help="which actor of an .mcap SOLVED (default: the first)")
    parser.add_argument(
        "--start", type=int, default=0, metavar="FRAME", help="compare from this truth frame on (default 0: every frame both have)"
    )
    parser.add_argument(
        "--first-frame",
        type=int,
        default=0,
        metavar="FRAME",
        help="the truth frame of a .bvh / .calc SOLVED's first row (default 0; a recording carries its own numbers)",
    )
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from axisbridge.formats import load
    from axisbridge.formats.mcap import load_mcap_numbered
    from axisbridge.solver.accuracy import score_take

    existing_file(args.solved, "SOLVED")
    existing_file(args.truth, "TRUTH")
    for key, value in (("--start", args.start), ("--first-frame", args.first_frame)):
        if value < 0:
            raise UsageError(f"must be a frame number of at least 0, got {value}", key=key)
    recording = Path(args.solved).suffix.lower() == ".mcap"
    if recording and args.first_frame:
        raise UsageError("a recording's frames carry their own numbers; --first-frame is for a .bvh / .calc SOLVED", key="--first-frame")
    with Progress("compare", total=3, unit="steps") as bar:
        bar.set_stage("reading the truth")
        truth = load(args.truth)
        bar.advance()
        bar.stage_name("reading the solved take")
        if recording:
            solved, numbers = load_mcap_numbered(args.solved, actor=args.actor)
        else:
            solved = load(args.solved, skeleton=truth.skeleton)
            numbers = args.first_frame + np.arange(solved.n_frames)
        bar.advance()
        bar.stage_name("scoring")
        result = score_take(solved, numbers, truth, start=args.start)
        bar.advance()
    print(json.dumps(result, indent=2) if args.json else _text(result, args.solved, args.truth))
    if not recording and result["orientation_mean_deg"] > MISALIGNED_DEG:
        print(
            f"axisbridge compare: note: {result['orientation_mean_deg']:.0f} deg off on average: do the rows line up? "
            f"A .bvh / .calc SOLVED is row i = TRUTH frame --first-frame + i (a file converted from a recording starts "
            f"at its first published frame); the .mcap recording lines up by itself",
            file=sys.stderr,
        )
    return 0


def _text(r: dict[str, Any], solved: str, truth: str) -> str:
    met = r["targets_met"]

    def mark(key: str) -> str:
        return f"(target <= {TARGETS[key]:g}: {'met' if met[key] else 'NOT met'})"

    worst = ", ".join(f"{b} {r['orientation_by_segment_deg'][b]:.2f}" for b in r["worst_segments"])
    return "\n".join(
        [
            f"{solved} against {truth}: {r['frames']} frames, {r['first_frame']}-{r['last_frame']} "
            f"({r['seconds']:.1f} s; {r['missing_frames']} missing)",
            f"orientation (21 segments): mean {r['orientation_mean_deg']:.2f} deg {mark('orientation_mean_deg')}, "
            f"p95 {r['orientation_p95_deg']:.2f} deg {mark('orientation_p95_deg')}, max {r['orientation_max_deg']:.1f} deg",
            f"worst segments (mean deg): {worst}",
            f"end effectors (head, hands, feet; relative to the hip): mean {r['end_effector_mean_cm']:.2f} cm "
            f"{mark('end_effector_mean_cm')}, p95 {r['end_effector_p95_cm']:.2f} cm",
            f"hip drift: {r['hip_drift_cm_per_min']:.1f} cm/min {mark('hip_drift_cm_per_min')}",
        ]
    )
