"""Instructions per call of the hub's per-frame compute, counted by valgrind's callgrind (repeatable on a loaded machine).

Workloads (demo skeleton, 59 joints; ``--actors`` frames a call, one per actor):

* ``livecalc``: ``LiveCalc.push_many`` (59 calc bones; ``livecalc21``: the 21 body segments);
* ``pipeline``: ``Pipeline.process_many`` of frames of BVH values (calc computed, continuity tracked);
* ``encode``: ``payload.encode_frames`` of frames that carry both halves (bvh and calc bodies).

Each workload runs under callgrind twice, with ``--calls`` and 5 x ``--calls`` calls after the same
set-up; the difference of the two totals over the extra calls is the count per call (start-up,
imports and set-up cancel out; the garbage collector is frozen, as the hub freezes it, and off, so that
no collection lands in one run and not the other).

    python benchmarks/count_calc.py                       # every workload, 8 actors
    python benchmarks/count_calc.py livecalc --actors 1 8
"""

from __future__ import annotations

import argparse
import gc
import re
import subprocess
import sys
import tempfile
from collections.abc import Callable

WORKLOADS = ("livecalc", "livecalc21", "pipeline", "encode")


def _workload(name: str, actors: int) -> Callable[[int], None]:
    """A function of the call index that runs one call of ``name`` (set-up and warm-up done here)."""
    import numpy as np

    from axisbridge.data import demo_path
    from axisbridge.formats.bvh import read_bvh
    from axisbridge.hub.pipeline import Pipeline
    from axisbridge.kinematics.streaming import LiveCalc
    from axisbridge.model.frame import Frame
    from axisbridge.model.presets import calc_bones_for
    from axisbridge.protocols import payload

    take = read_bvh(demo_path())
    names = [f"actor{k}" for k in range(actors)]
    n = take.n_frames
    rows = [np.stack([take.motion[(i + 37 * k) % n] for k in range(actors)]) for i in range(64)]
    if name.startswith("livecalc"):
        bones = calc_bones_for(take.skeleton, 21) if name == "livecalc21" else None
        live = LiveCalc(take.skeleton, bones=bones, frame_time=take.frame_time)

        def call(i: int) -> None:
            live.push_many(names, rows[i & 63])

    elif name == "pipeline":
        pipe = Pipeline()
        ft = take.frame_time

        def call(i: int) -> None:
            pipe.process_many([Frame(a, take.skeleton, i, i * ft, 0, rows[i & 63][k], None, None, ft) for k, a in enumerate(names)])

    elif name == "encode":
        calc = take.to_calc()
        frames = [
            [Frame(a, take.skeleton, i, i * take.frame_time, 0, rows[i][k], calc.frame((i + 37 * k) % n)) for k, a in enumerate(names)]
            for i in range(64)
        ]

        def call(i: int) -> None:
            payload.encode_frames(frames[i & 63], [(i, i)] * actors)

    else:
        raise SystemExit(f"unknown workload {name!r}; choose from {', '.join(WORKLOADS)}")
    for i in range(300):  # warm: slots created, histories full, caches filled
        call(i)
    return call


def _child(name: str, actors: int, calls: int) -> None:
    call = _workload(name, actors)
    gc.freeze()  # as the hub runs (freeze_gc)
    gc.disable()  # and no collection in one run and not in the other
    for i in range(calls):
        call(300 + i)


def _collected(name: str, actors: int, calls: int) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            "valgrind",
            "--tool=callgrind",
            f"--callgrind-out-file={tmp}/out",
            sys.executable,
            __file__,
            "--child",
            name,
            "--actors",
            str(actors),
            "--calls",
            str(calls),
        ]
        done = subprocess.run(cmd, capture_output=True, text=True, check=True)
    found = re.search(r"Collected : (\d+)", done.stderr)
    if found is None:
        raise SystemExit(f"no callgrind total in:\n{done.stderr[-2000:]}")
    return int(found.group(1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("workloads", nargs="*", default=list(WORKLOADS))
    ap.add_argument("--actors", type=int, nargs="+", default=[8])
    ap.add_argument("--calls", type=int, default=50)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        _child(args.workloads[0], args.actors[0], args.calls)
        return
    print("| workload | actors | instructions / call | / actor |")
    print("|---|---:|---:|---:|")
    for name in args.workloads:
        for a in args.actors:
            small, big = _collected(name, a, args.calls), _collected(name, a, 5 * args.calls)
            per = (big - small) / (4 * args.calls)
            print(f"| {name} | {a} | {per / 1e3:.0f} k | {per / a / 1e3:.0f} k |", flush=True)


if __name__ == "__main__":
    main()
