"""BVH load + forward kinematics: axisbridge vs pybvh 0.9 and bvhio, same files, same run.

    python benchmarks/bench_bvh.py [--frames 10000] [--repeat 3] [--json benchmarks/results/bench_bvh.json]

Generates a smooth random take on the Axis Neuron 59-joint template (YXZ,
root 6 channels, others 3; values written with 6 decimals as exporters do),
writes it to a temporary BVH file, then times, best of ``--repeat``:

* axisbridge: ``read_bvh`` + ``world_positions`` (FK, positions only) and
  ``read_bvh`` + ``Take.world()`` (positions and quaternions);
* pybvh 0.9: ``read_bvh_file`` + ``Bvh.joint_positions()``;
* bvhio: ``readAsHierarchy`` + per frame ``loadPose`` and ``PositionWorld``
  of every joint (on a shorter file: it is per-frame Python).

Also: peak memory of ``read_bvh`` (tracemalloc) against the float64 motion
array, and how the cost grows with frames (1k, 10k, 50k) and joints (~20,
59, 120; random trees for 20 and 120). ``--json PATH`` also writes the
numbers to PATH.
"""

from __future__ import annotations

import argparse
import datetime
import gc
import os
import platform
import sys
import tempfile
import time
import tracemalloc
import warnings
from collections.abc import Callable
from importlib.metadata import version
from pathlib import Path

import numpy as np
from _results import TIMING_NOTE, add_json_option, write_results  # benchmarks/_results.py

from axisbridge.formats.bvh import read_bvh, write_bvh
from axisbridge.kinematics.fk import world_positions
from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.model.skeleton import Skeleton
from axisbridge.take import Take


def smooth_motion(skeleton: Skeleton, n_frames: int, frame_time: float = 1 / 120, seed: int = 0) -> np.ndarray:
    """(frames, channels): every channel a sum of two sinusoids (up to ~35 deg); the hip walks north."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames)[:, None] * frame_time
    c = skeleton.n_channels
    amp, freq, phase = rng.uniform(2, 20, (2, c)), rng.uniform(0.3, 2.0, (2, c)), rng.uniform(0, 2 * np.pi, (2, c))
    motion = amp[0] * np.sin(2 * np.pi * freq[0] * t + phase[0]) + amp[1] * np.sin(2 * np.pi * freq[1] * t + phase[1])
    pos = skeleton.position_columns[0]
    motion[:, pos[0]] = 100.0 * t[:, 0]
    motion[:, pos[1]] = skeleton.offsets[0, 1] + 2.0 * np.sin(2 * np.pi * 1.8 * t[:, 0])
    motion[:, pos[2]] = 0.0
    return motion


def random_tree(n_joints: int, seed: int = 1) -> Skeleton:
    """A random recursive tree (parent uniform among earlier joints): root 6 channels, others 3 YXZ."""
    rng = np.random.default_rng(seed)
    parents = [-1] + [int(rng.integers(0, j)) for j in range(1, n_joints)]
    offsets = rng.uniform(-15, 15, (n_joints, 3))
    offsets[0] = (0, 95, 0)
    rot = ("Yrotation", "Xrotation", "Zrotation")
    channels = [("Xposition", "Yposition", "Zposition") + rot] + [rot] * (n_joints - 1)
    # BVH order must be depth-first for the writer to keep the column order: renumber depth-first
    kids: list[list[int]] = [[] for _ in range(n_joints)]
    for j, p in enumerate(parents):
        if p >= 0:
            kids[p].append(j)
    order, stack = [], [0]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(kids[j]))
    new = {old: i for i, old in enumerate(order)}
    leaves = {f"J{new[j]}": rng.uniform(-5, 5, 3) for j in range(n_joints) if not kids[j]}
    return Skeleton(
        tuple(f"J{i}" for i in range(n_joints)),
        tuple(-1 if parents[o] < 0 else new[parents[o]] for o in order),
        offsets[order],
        channels,
        leaves,
        f"tree{n_joints}",
    )


def depth(skeleton: Skeleton) -> int:
    d = [0] * skeleton.n_joints
    for j, p in enumerate(skeleton.parents):
        d[j] = 0 if p < 0 else d[p] + 1
    return max(d) + 1


def best_of(repeat: int, fn: Callable[[], object]) -> float:
    best = float("inf")
    for _ in range(repeat):
        gc.collect()
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def ours_positions(path: Path) -> np.ndarray:
    take = read_bvh(path)
    return world_positions(take.skeleton, take.motion)


def ours_world(path: Path) -> tuple[np.ndarray, np.ndarray]:
    return read_bvh(path).world()


def pybvh_positions(path: Path) -> np.ndarray:
    import pybvh

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bvh = pybvh.read_bvh_file(path, world_up="+y")
    return bvh.joint_positions()


def bvhio_positions(path: Path) -> np.ndarray:
    import bvhio

    root = bvhio.readAsHierarchy(str(path))
    joints = [j for j, _, _ in root.layout()]
    n = len(root.Keyframes)
    out = np.empty((n, len(joints), 3))
    for f in range(n):
        root.loadPose(f)
        for k, j in enumerate(joints):
            p = j.PositionWorld
            out[f, k] = (p.x, p.y, p.z)
    return out


def write_take(skeleton: Skeleton, frames: int, folder: Path) -> tuple[Path, Take]:
    take = Take(skeleton, smooth_motion(skeleton, frames), 1 / 120, skeleton.name)
    path = folder / f"{skeleton.name}_{frames}.bvh"
    write_bvh(take, path, precision=6)
    return path, take


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=10000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--bvhio-frames", type=int, default=1000, help="frames of the (slow) bvhio run")
    add_json_option(ap)
    args = ap.parse_args()

    lines: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        axis = axis_neuron_skeleton(name="axis59")
        path, take = write_take(axis, args.frames, folder)
        size_mb = path.stat().st_size / 1e6
        print(f"file: {axis.n_joints} joints, {axis.n_channels} channels, {args.frames} frames, {size_mb:.1f} MB")

        # correctness first: all three agree on the positions
        ours = ours_positions(path)
        theirs = pybvh_positions(path)
        assert np.allclose(ours, theirs, atol=1e-6), np.abs(ours - theirs).max()
        short, _ = write_take(axis, args.bvhio_frames, folder)
        bvhio_pos = bvhio_positions(short)
        assert np.allclose(ours_positions(short), bvhio_pos, atol=1e-3), np.abs(ours_positions(short) - bvhio_pos).max()

        t_load = best_of(args.repeat, lambda: read_bvh(path))
        t_ours = best_of(args.repeat, lambda: ours_positions(path))
        t_ours_world = best_of(args.repeat, lambda: ours_world(path))
        t_pybvh = best_of(args.repeat, lambda: pybvh_positions(path))
        import pybvh

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t_pybvh_load = best_of(args.repeat, lambda: pybvh.read_bvh_file(path, world_up="+y"))
        t_bvhio = best_of(1, lambda: bvhio_positions(short))
        fps = lambda t, n=args.frames: n / t  # noqa: E731

        gc.collect()
        tracemalloc.start()
        read_bvh(path)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        ratio_mem = peak / take.motion.nbytes

        lines.append(
            f"`python benchmarks/bench_bvh.py --frames {args.frames} --repeat {args.repeat}` on {platform.machine()} / "
            f"Python {platform.python_version()}, numpy {np.__version__}, {datetime.date.today().isoformat()}. "
            f"Generated Axis Neuron take: {axis.n_joints} joints, {axis.n_channels} channels (YXZ), {args.frames} frames, "
            f"6 decimals, {size_mb:.1f} MB. Best of {args.repeat}; frames per second (higher is better). "
            "All three libraries' positions agree (pybvh to 1e-6 cm, bvhio to 1e-3 cm)."
        )
        lines.append("")
        lines.append("| library | load + world positions | frames/s | axisbridge is |")
        lines.append("|---|---|---:|---:|")
        lines.append(f"| axisbridge | `read_bvh` + `fk.world_positions` | {fps(t_ours):,.0f} | 1.0x |")
        lines.append(f"| axisbridge | `read_bvh` + `Take.world()` (positions and quaternions) | {fps(t_ours_world):,.0f} | - |")
        lines.append(f"| pybvh 0.9.0 | `read_bvh_file` + `joint_positions()` | {fps(t_pybvh):,.0f} | {t_pybvh / t_ours:.1f}x faster |")
        lines.append(
            f"| bvhio 1.5.4 | `readAsHierarchy` + `loadPose` / `PositionWorld` per frame ({args.bvhio_frames} frames) "
            f"| {fps(t_bvhio, args.bvhio_frames):,.0f} | {fps(t_ours) / fps(t_bvhio, args.bvhio_frames):.0f}x faster |"
        )
        lines.append("")
        lines.append(
            f"Load alone: axisbridge `read_bvh` {fps(t_load):,.0f} frames/s, pybvh `read_bvh_file` {fps(t_pybvh_load):,.0f} "
            f"frames/s ({t_pybvh_load / t_load:.1f}x). Peak memory of `read_bvh` (tracemalloc): {peak / 1e6:.1f} MB = "
            f"{ratio_mem:.2f}x the float64 motion array ({take.motion.nbytes / 1e6:.1f} MB). "
            f"Split (total minus load): axisbridge {t_load * 1e3:.0f} ms load + {(t_ours - t_load) * 1e3:.0f} ms FK; "
            f"pybvh {t_pybvh_load * 1e3:.0f} ms load + {(t_pybvh - t_pybvh_load) * 1e3:.0f} ms FK. Both parse MOTION with "
            "numpy's C `loadtxt`, so loading is near parity; the margin comes from forward kinematics "
            "(`axisbridge.kinematics.fk`: structure-of-arrays, one vectorised step per tree depth, not per joint). "
            f"Load average while measuring: {os.getloadavg()[0]:.1f} (2 cores); timings of both libraries move "
            "together with load, the ratio less so."
        )
        print("\n".join(lines))

        # growth with frames and joints
        grow = [
            "",
            "Growth (axisbridge `read_bvh` + `world_positions`, and pybvh, best of "
            f"{args.repeat}; joints ~20 and 120 are random trees, 59 is the Axis template):",
            "",
            "| joints (depth) | frames | axisbridge ms | axisbridge frames/s | pybvh ms | ratio | read_bvh peak / motion |",
            "|---|---:|---:|---:|---:|---:|---:|",
        ]
        print("\n".join(grow))
        cases = [(axis, n) for n in (1000, 10000, 50000)] + [(random_tree(20), 10000), (random_tree(120), 10000)]
        growth: list[dict[str, float]] = []
        for sk, n in cases:
            p, tk = write_take(sk, n, folder)
            t_a = best_of(args.repeat, lambda p=p: ours_positions(p))
            t_b = best_of(args.repeat, lambda p=p: pybvh_positions(p))
            gc.collect()
            tracemalloc.start()
            read_bvh(p)
            pk = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            row = (
                f"| {sk.n_joints} ({depth(sk)}) | {n:,} | {t_a * 1e3:.0f} | {n / t_a:,.0f} | {t_b * 1e3:.0f} | "
                f"{t_b / t_a:.1f}x | {pk / tk.motion.nbytes:.2f}x |"
            )
            print(row)
            growth.append(
                {
                    "joints": sk.n_joints,
                    "depth": depth(sk),
                    "frames": n,
                    "axisbridge_ms": t_a * 1e3,
                    "axisbridge_frames_per_s": n / t_a,
                    "pybvh_ms": t_b * 1e3,
                    "pybvh_over_axisbridge": t_b / t_a,
                    "read_bvh_peak_over_motion": pk / tk.motion.nbytes,
                }
            )
            p.unlink()

        results = {
            "take": {"joints": axis.n_joints, "channels": axis.n_channels, "frames": args.frames, "file_mb": size_mb},
            "load_and_world_positions_frames_per_s": {
                "axisbridge": fps(t_ours),
                "pybvh": fps(t_pybvh),
                "bvhio": fps(t_bvhio, args.bvhio_frames),
            },
            "load_and_world_positions_and_rotations_frames_per_s": {"axisbridge": fps(t_ours_world)},
            "bvhio_frames": args.bvhio_frames,
            "pybvh_over_axisbridge": t_pybvh / t_ours,
            "pybvh_positions_over_axisbridge_positions_and_rotations": t_pybvh / t_ours_world,
            "bvhio_over_axisbridge": fps(t_ours) / fps(t_bvhio, args.bvhio_frames),
            "load_only_frames_per_s": {"axisbridge": fps(t_load), "pybvh": fps(t_pybvh_load)},
            "split_ms": {
                "axisbridge_load": t_load * 1e3,
                "axisbridge_fk": (t_ours - t_load) * 1e3,
                "pybvh_load": t_pybvh_load * 1e3,
                "pybvh_fk": (t_pybvh - t_pybvh_load) * 1e3,
            },
            "read_bvh_peak_mb": peak / 1e6,
            "motion_mb": take.motion.nbytes / 1e6,
            "read_bvh_peak_over_motion": ratio_mem,
            "growth": growth,
        }

    if args.json is not None:
        write_results(
            args.json,
            results,
            f"{TIMING_NOTE} Best of {args.repeat} runs per case; bvhio once.",
            pybvh=version("pybvh"),
            bvhio=version("bvhio"),
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
