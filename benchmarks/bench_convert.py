"""`axisbridge convert` on long takes: peak memory and wall time, 1 and 5 minutes at 120 Hz; compare and plot too.

    python benchmarks/bench_convert.py [--minutes 1,5] [--json benchmarks/results/bench_convert.json]

Inputs, in a temporary folder: the bundled demo's motion rows repeated to
N minutes at 120 Hz (the demo skeleton: 59 joints, 180 channels), and the
demo's calc file (59 bones, 946 columns) with its rows repeated the same way.
Each conversion runs as its own `python -m axisbridge convert IN OUT`
process under a fresh parent that reads the child's peak resident memory
(`RUSAGE_CHILDREN` maxrss) and its wall time (process start included).
Memory is flat in the take's length when the 5-minute peak is the 1-minute
one (`peak_ratio_5_over_1` near 1). `compare IN IN` and `plot IN` run the
same way on the longest BVH. The split of a conversion's time: the cost of
formatting one value with the output's row format (`format_rows`), measured
on a block of 1024 rows, times the values written.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _results import TIMING_NOTE, add_json_option, write_results  # benchmarks/_results.py

import axisbridge as ab
from axisbridge.data import resolve_demo_token
from axisbridge.formats._text import ExactDecimals, format_rows
from axisbridge.formats.bvh import read_bvh
from axisbridge.formats.calc import calc_matrix, read_calc

RATE_HZ = 120
PAIRS = [("bvh", "calc"), ("bvh", "csv"), ("bvh", "bvh"), ("bvh", "mcap"), ("calc", "calc"), ("calc", "bvh"), ("calc", "mcap")]
"""(input, output) suffixes converted."""

_PEAK = (
    "import resource, subprocess, sys\n"
    "proc = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)\n"
    "sys.stderr.buffer.write(proc.stderr)\n"
    "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"  # kB on Linux: the child's peak
    "raise SystemExit(proc.returncode)\n"
)


def repeated(src: Path, dst: Path, frames: int, first_row: int, frames_line: int | None) -> Path:
    """``src``'s rows from line ``first_row`` (0-based) on, repeated to ``frames``; line ``frames_line`` gets the count."""
    lines = src.read_text().splitlines()
    head, rows = lines[:first_row], [row for row in lines[first_row:] if row.strip()]
    if frames_line is not None:
        head[frames_line] = f"Frames: {frames}"
    with open(dst, "w") as fh:
        fh.write("\n".join(head) + "\n")
        for start in range(0, frames, len(rows)):
            fh.write("\n".join(rows[: min(len(rows), frames - start)]) + "\n")
    return dst


def inputs(folder: Path, frames: int) -> dict[str, Path]:
    """The demo BVH and the demo's calc file, rows repeated to ``frames``."""
    demo = Path(resolve_demo_token("@demo"))
    lines = demo.read_text().splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("Frames:"))
    calc = folder / "demo.calc"
    if not calc.exists():
        ab.save(read_bvh(demo).to_calc(), calc)
    calc_lines = calc.read_text().splitlines()
    calc_at = next(i for i, line in enumerate(calc_lines) if line.startswith("01-X-x")) + 1
    return {
        "bvh": repeated(demo, folder / f"take{frames}.bvh", frames, at + 2, at),
        "calc": repeated(calc, folder / f"take{frames}.calc", frames, calc_at, None),
    }


def peak_and_wall(args: list[str], cwd: Path) -> tuple[float, float]:
    """The peak resident memory (MB) and wall time (s) of the command ``args``."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _PEAK, *args], cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed: {proc.stderr.strip()}")
    return int(proc.stdout.split()[-1]) / 1024, wall


def format_us_per_value(values: np.ndarray, sep: str) -> float:
    """Microseconds to format one value of ``values`` (rows, columns) with its exact row format (best of 3)."""
    acc = ExactDecimals()
    acc.update(values)
    fmt = acc.row_format(sep, values.shape[1])
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _line in format_rows(values, fmt):
            pass
        best = min(best, time.perf_counter() - t0)
    return best / values.size * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", default="1,5", help="take lengths in minutes, comma separated (the ratio uses the first and last)")
    add_json_option(ap)
    args = ap.parse_args()
    minutes = [float(m) for m in args.minutes.split(",")]
    cli = [sys.executable, "-m", "axisbridge"]

    runs: list[dict[str, object]] = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        files = {m: inputs(folder, round(m * 60 * RATE_HZ)) for m in minutes}
        print("| convert | minutes | frames | input MB | peak RSS MB | wall s |")
        print("|---|---:|---:|---:|---:|---:|")
        for src, out in PAIRS:
            for m in minutes:
                path = files[m][src]
                target = folder / f"out.{out}"
                target.unlink(missing_ok=True)
                peak, wall = peak_and_wall([*cli, "convert", str(path), str(target)], folder)
                frames = round(m * 60 * RATE_HZ)
                size = path.stat().st_size / 1e6
                runs.append(
                    {"input": src, "output": out, "minutes": m, "frames": frames, "input_mb": size, "peak_rss_mb": peak, "wall_s": wall}
                )
                print(f"| {src} -> {out} | {m:g} | {frames:,} | {size:.1f} | {peak:.1f} | {wall:.1f} |", flush=True)
                target.unlink(missing_ok=True)
        longest = files[minutes[-1]]["bvh"]
        others: dict[str, dict[str, float]] = {}
        for name, extra in (("compare", ["compare", str(longest), str(longest)]), ("plot", ["plot", str(longest), "--out", "p.png"])):
            peak, wall = peak_and_wall([*cli, *extra], folder)
            others[name] = {"minutes": minutes[-1], "peak_rss_mb": peak, "wall_s": wall}
            print(f"| {name} {longest.suffix} | {minutes[-1]:g} | | | {peak:.1f} | {wall:.1f} |", flush=True)

        demo = Path(resolve_demo_token("@demo"))
        take = read_bvh(demo)
        calc_block = calc_matrix(read_calc(folder / "demo.calc").slice(0, 1024))
        per_value = {"calc": format_us_per_value(calc_block, "\t"), "bvh": format_us_per_value(take.motion[:1024], " ")}

    ratios = {}
    for src, out in PAIRS:
        peaks = [r["peak_rss_mb"] for r in runs if r["input"] == src and r["output"] == out]
        ratios[f"{src}_to_{out}"] = float(peaks[-1]) / float(peaks[0])  # type: ignore[arg-type]
    longest_frames = round(minutes[-1] * 60 * RATE_HZ)
    calc_values = longest_frames * calc_block.shape[1]
    results = {
        "rate_hz": RATE_HZ,
        "runs": runs,
        "peak_ratio_longest_over_shortest": ratios,
        "compare_and_plot": others,
        "format_us_per_value": per_value,
        "bvh_to_calc_format_s_estimate": calc_values * per_value["calc"] / 1e6,
        "bvh_to_calc_values_written": calc_values,
    }
    print()
    print("peak ratio, longest / shortest: " + ", ".join(f"{k} {v:.2f}" for k, v in ratios.items()))
    print(
        f"formatting: {per_value['calc']:.2f} us a calc value (shortest repr), {per_value['bvh']:.2f} us a BVH value "
        f"(fixed decimals); {calc_values / 1e6:.1f} M calc values in {minutes[-1]:g} min: ~{results['bvh_to_calc_format_s_estimate']:.0f} s"
    )
    if args.json is not None:
        write_results(args.json, results, f"{TIMING_NOTE} Peak memory (maxrss) varies little with load; each run once.")
    return 0


if __name__ == "__main__":
    os.environ.pop("AXISBRIDGE_DEBUG", None)
    sys.exit(main())
