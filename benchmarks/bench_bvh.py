"""BVH load + forward kinematics: axisbridge vs pybvh 0.9 and bvhio, same files, same run.

    python benchmarks/bench_bvh.py [--frames 10000] [--repeat 5] [--json benchmarks/results/bench_bvh.json]

Generates a smooth random take on the Axis Neuron 59-joint template (YXZ,
values written with 6 decimals as exporters do) in two kinds of file:

* hips-only positions (root 6 channels, others 3; like the bundled demo);
* every-joint positions (6 channels a joint, X Y Z position first, each
  joint's offset plus noise of 0.01 cm as the value: Axis Neuron's export
  "with displacement"; the same rotations and frames).

Then times, best of ``--repeat``, the libraries interleaved in one run:

* axisbridge: ``read_bvh`` + ``Take.world()`` (world positions and
  quaternions) and ``read_bvh`` + ``fk.world_positions`` (positions only);
* pybvh 0.9: ``read_bvh_file`` + ``Bvh.joint_positions()`` (parse, degrees
  to radians, world positions of every joint: no world rotations). pybvh
  refuses position channels on joints other than the root, so for the
  every-joint kind it loads the hips-only file of the same take;
* bvhio: ``readAsHierarchy`` + per frame ``loadPose`` and ``PositionWorld``
  of every joint (on a shorter file: it is per-frame Python).

Ratios are pybvh's time over axisbridge's. Also: peak memory of ``read_bvh``
(tracemalloc) against the float64 motion array, and how the cost grows with
frames (1k, 10k, 50k) and joints (~20, 59, 120; random trees for 20 and
120). ``--json PATH`` also writes the numbers to PATH.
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


def with_displacement(skeleton: Skeleton) -> Skeleton:
    """``skeleton`` with X Y Z position channels first on every joint, as Axis Neuron writes with displacement on."""
    pos = ("Xposition", "Yposition", "Zposition")
    channels = [pos + tuple(c for c in chans if c.endswith("rotation")) for chans in skeleton.channels]
    return Skeleton(skeleton.joints, skeleton.parents, skeleton.offsets, channels, skeleton.end_sites, skeleton.name + "_disp")


def write_displaced_take(take: Take, folder: Path, seed: int = 2) -> Path:
    """``take`` with every joint's position channels: the root's motion, the others their offset plus 0.01 cm noise."""
    sk, src = with_displacement(take.skeleton), take.skeleton
    rng = np.random.default_rng(seed)
    motion = np.empty((take.n_frames, sk.n_channels))
    for j in range(sk.n_joints):
        a, b = sk.channel_starts[j], sk.channel_starts[j + 1]
        rot = [src.channel_starts[j] + k for k, c in enumerate(src.channels[j]) if c.endswith("rotation")]
        motion[:, a + 3 : b] = take.motion[:, rot]
        root_cols = src.position_columns[j]
        if (root_cols >= 0).all():
            motion[:, a : a + 3] = take.motion[:, root_cols]
        else:
            motion[:, a : a + 3] = src.offsets[j] + rng.normal(0.0, 0.01, (take.n_frames, 3))
    path = folder / f"{sk.name}_{take.n_frames}.bvh"
    write_bvh(Take(sk, motion, take.frame_time, sk.name), path, precision=6)
    return path


def interleaved(repeat: int, fns: dict[str, Callable[[], object]]) -> dict[str, float]:
    """Best seconds of each function over ``repeat`` rounds, one call of each per round (load drifts hit all alike)."""
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(repeat):
        for key, fn in fns.items():
            gc.collect()
            t0 = time.perf_counter()
            fn()
            best[key] = min(best[key], time.perf_counter() - t0)
    return best


def measure_kind(path: Path, pybvh_path: Path, repeat: int) -> dict[str, float]:
    """Seconds (best of ``repeat``): axisbridge's load, load + positions, load + positions and rotations; pybvh's."""
    import pybvh

    def pybvh_load() -> object:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return pybvh.read_bvh_file(pybvh_path, world_up="+y")

    return interleaved(
        repeat,
        {
            "ours_load": lambda: read_bvh(path),
            "ours_positions": lambda: ours_positions(path),
            "ours_world": lambda: ours_world(path),
            "pybvh_load": pybvh_load,
            "pybvh_positions": lambda: pybvh_positions(pybvh_path),
        },
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=10000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--bvhio-frames", type=int, default=1000, help="frames of the (slow) bvhio run")
    add_json_option(ap)
    args = ap.parse_args()

    lines: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        axis = axis_neuron_skeleton(name="axis59")
        path, take = write_take(axis, args.frames, folder)
        disp_path = write_displaced_take(take, folder)
        disp = read_bvh(disp_path)
        size_mb, disp_mb = path.stat().st_size / 1e6, disp_path.stat().st_size / 1e6
        print(
            f"files: {axis.n_joints} joints, {args.frames} frames; hips-only {axis.n_channels} channels {size_mb:.1f} MB, "
            f"every-joint {disp.skeleton.n_channels} channels {disp_mb:.1f} MB"
        )

        # correctness first: the libraries agree on the positions
        ours = ours_positions(path)
        theirs = pybvh_positions(path)
        assert np.allclose(ours, theirs, atol=1e-6), np.abs(ours - theirs).max()
        short, short_take = write_take(axis, args.bvhio_frames, folder)
        bvhio_pos = bvhio_positions(short)
        assert np.allclose(ours_positions(short), bvhio_pos, atol=1e-3), np.abs(ours_positions(short) - bvhio_pos).max()
        short_disp = write_displaced_take(short_take, folder)
        bvhio_disp = bvhio_positions(short_disp)
        assert np.allclose(ours_positions(short_disp), bvhio_disp, atol=1e-3), np.abs(ours_positions(short_disp) - bvhio_disp).max()
        drift = np.abs(ours_positions(disp_path) - ours).max()  # 0.01 cm noise on every offset, along chains
        assert drift < 1.0, drift

        kinds = {"hips": measure_kind(path, path, args.repeat), "every_joint": measure_kind(disp_path, path, args.repeat)}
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
            f"Generated Axis Neuron take: {axis.n_joints} joints (YXZ), {args.frames} frames, 6 decimals; hips-only "
            f"positions {axis.n_channels} channels ({size_mb:.1f} MB), every-joint positions {disp.skeleton.n_channels} "
            f"channels ({disp_mb:.1f} MB). Best of {args.repeat}, interleaved; frames per second (higher is better). "
            "Positions agree with pybvh to 1e-6 cm and bvhio to 1e-3 cm (both kinds for bvhio; pybvh refuses position "
            "channels on non-root joints and loads the hips-only file of the same take for the every-joint row)."
        )
        lines.append("")
        lines.append(
            "| kind | axisbridge load + positions and rotations | load + positions | pybvh 0.9.0 load + positions | ratio (both) | ratio (positions) |"
        )
        lines.append("|---|---:|---:|---:|---:|---:|")
        for kind, t in kinds.items():
            lines.append(
                f"| {kind} | {fps(t['ours_world']):,.0f} | {fps(t['ours_positions']):,.0f} | {fps(t['pybvh_positions']):,.0f} | "
                f"{t['pybvh_positions'] / t['ours_world']:.2f}x | {t['pybvh_positions'] / t['ours_positions']:.2f}x |"
            )
        hips = kinds["hips"]
        lines.append("")
        lines.append(
            f"bvhio 1.5.4 (`readAsHierarchy` + `loadPose` / `PositionWorld` per frame, {args.bvhio_frames} frames): "
            f"{fps(t_bvhio, args.bvhio_frames):,.0f} frames/s, {fps(hips['ours_positions']) / fps(t_bvhio, args.bvhio_frames):.0f}x "
            "slower than axisbridge's load + positions. "
            f"Split (hips-only): axisbridge {hips['ours_load'] * 1e3:.0f} ms load + "
            f"{(hips['ours_world'] - hips['ours_load']) * 1e3:.0f} ms FK with rotations; pybvh {hips['pybvh_load'] * 1e3:.0f} ms load + "
            f"{(hips['pybvh_positions'] - hips['pybvh_load']) * 1e3:.0f} ms FK. Peak memory of `read_bvh` (tracemalloc): "
            f"{peak / 1e6:.1f} MB = {ratio_mem:.2f}x the float64 motion array ({take.motion.nbytes / 1e6:.1f} MB). "
            f"Load average while measuring: {os.getloadavg()[0]:.1f} (2 cores)."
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
            "take": {"joints": axis.n_joints, "frames": args.frames},
            "files": {
                "hips": {"channels": axis.n_channels, "file_mb": size_mb},
                "every_joint": {"channels": disp.skeleton.n_channels, "file_mb": disp_mb, "pybvh_reads": "the hips-only file"},
            },
            "kinds": {
                kind: {
                    "axisbridge_load_positions_rotations_frames_per_s": fps(t["ours_world"]),
                    "axisbridge_load_positions_frames_per_s": fps(t["ours_positions"]),
                    "axisbridge_load_frames_per_s": fps(t["ours_load"]),
                    "pybvh_load_positions_frames_per_s": fps(t["pybvh_positions"]),
                    "pybvh_load_frames_per_s": fps(t["pybvh_load"]),
                    "pybvh_positions_over_axisbridge_positions_rotations": t["pybvh_positions"] / t["ours_world"],
                    "pybvh_positions_over_axisbridge_positions": t["pybvh_positions"] / t["ours_positions"],
                    "split_ms": {
                        "axisbridge_load": t["ours_load"] * 1e3,
                        "axisbridge_fk_positions": (t["ours_positions"] - t["ours_load"]) * 1e3,
                        "axisbridge_fk_positions_rotations": (t["ours_world"] - t["ours_load"]) * 1e3,
                        "pybvh_load": t["pybvh_load"] * 1e3,
                        "pybvh_fk": (t["pybvh_positions"] - t["pybvh_load"]) * 1e3,
                    },
                }
                for kind, t in kinds.items()
            },
            "bvhio_frames": args.bvhio_frames,
            "bvhio_load_positions_frames_per_s": fps(t_bvhio, args.bvhio_frames),
            "bvhio_over_axisbridge_positions": fps(hips["ours_positions"]) / fps(t_bvhio, args.bvhio_frames),
            "read_bvh_peak_mb": peak / 1e6,
            "motion_mb": take.motion.nbytes / 1e6,
            "read_bvh_peak_over_motion": ratio_mem,
            "growth": growth,
        }

    if args.json is not None:
        write_results(
            args.json,
            results,
            f"{TIMING_NOTE} Best of {args.repeat} runs per case, the libraries interleaved; bvhio once.",
            pybvh=version("pybvh"),
            bvhio=version("bvhio"),
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
