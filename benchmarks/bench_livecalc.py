"""Hot cost of the live causal BVH -> calc conversion (``LiveCalc.push_many``).

One call per tick converts one new frame of each of 1..8 actors of the
59-joint demo skeleton (what the hub's pipeline does for BVH-only sources).
Reported: microseconds per call (best of ``--repeats`` means of ``--calls``
calls, hot: the same converter called in a tight loop), the median of
single calls made each after a 1/120 s sleep (as the hub calls it), and the number of
Python-visible calls per push (Python functions + C functions and methods,
counted with ``sys.setprofile``; numpy operators such as ``a * b`` are not
function calls and are not counted).

    python benchmarks/bench_livecalc.py
    python benchmarks/bench_livecalc.py --actors 1 4 8 --calls 2000
    python benchmarks/bench_livecalc.py --bones 21   # the 21 body bones: forward kinematics skips the fingers
    python benchmarks/bench_livecalc.py --json benchmarks/results/bench_livecalc.json
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter

import numpy as np
from _results import TIMING_NOTE, add_json_option, write_results  # benchmarks/_results.py

from axisbridge.data import demo_path
from axisbridge.formats.bvh import read_bvh
from axisbridge.kinematics.streaming import LiveCalc
from axisbridge.model.presets import calc_bones_for


def _count_calls(fn) -> tuple[int, int]:
    """(Python calls, C calls) made by one ``fn()``."""
    counts: Counter[str] = Counter()

    def prof(frame, event, arg):  # noqa: ANN001
        if event in ("call", "c_call"):
            counts[event] += 1

    sys.setprofile(prof)
    try:
        fn()
    finally:
        sys.setprofile(None)
    return counts["call"], counts["c_call"]


def measure(take, actors: int, calls: int, repeats: int, bones: tuple[str, ...] | None = None) -> dict[str, float]:
    live = LiveCalc(take.skeleton, bones=bones, frame_time=take.frame_time)
    names = [f"actor{k}" for k in range(actors)]
    n = take.n_frames
    rows = [np.stack([take.motion[(i + 37 * k) % n] for k in range(actors)]) for i in range(64)]
    for i in range(200):  # warm: slots created, histories full
        live.push_many(names, rows[i % 64])
    best = float("inf")
    i = 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            live.push_many(names, rows[i & 63])
            i += 1
        best = min(best, (time.perf_counter() - t0) / calls)
    py, c = _count_calls(lambda: live.push_many(names, rows[0]))
    # after an idle wait, as in the hub (one call per 120 Hz tick): median over 240 ticks
    cold = []
    for _ in range(240):
        time.sleep(1 / 120)
        t0 = time.perf_counter()
        live.push_many(names, rows[i & 63])
        cold.append(time.perf_counter() - t0)
        i += 1
    return {"us": 1e6 * best, "cold_us": 1e6 * float(np.median(cold)), "py_calls": py, "c_calls": c}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--actors", type=int, nargs="+", default=[1, 8])
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--bones", type=int, choices=(21, 59), help="calc bones (default: the skeleton's, 59 for the demo take)")
    add_json_option(ap)
    args = ap.parse_args()
    take = read_bvh(demo_path())
    bones = None if args.bones is None else calc_bones_for(take.skeleton, args.bones)
    print(
        f"numpy {np.__version__}, Python {sys.version.split()[0]}, demo take ({take.skeleton.n_joints} joints, {len(bones or calc_bones_for(take.skeleton))} calc bones); best of {args.repeats} x {args.calls} calls"
    )
    print("| actors | us / push_many (hot) | us / actor (hot) | us / push_many after an 8 ms sleep (median) | Python calls | C calls |")
    print("|---:|---:|---:|---:|---:|---:|")
    rows = []
    for a in args.actors:
        r = measure(take, a, args.calls, args.repeats, bones)
        print(f"| {a} | {r['us']:.0f} | {r['us'] / a:.0f} | {r['cold_us']:.0f} | {r['py_calls']} | {r['c_calls']} |")
        rows.append(
            {
                "actors": a,
                "hot_us_per_call": r["us"],
                "hot_us_per_actor": r["us"] / a,
                "after_8_ms_sleep_median_us_per_call": r["cold_us"],
                "python_calls": r["py_calls"],
                "c_calls": r["c_calls"],
            }
        )
    if args.json is not None:
        write_results(
            args.json,
            {"calc_bones": len(bones or calc_bones_for(take.skeleton)), "push_many": rows},
            f"{TIMING_NOTE} Hot: best of {args.repeats} means of {args.calls} calls; after a sleep: median of 240 calls.",
        )


if __name__ == "__main__":
    main()
