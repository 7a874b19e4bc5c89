"""What a compiled path (numba ``@njit``) would give the two per-frame stages numpy cannot bring under target.

Measured, in one run, each numpy stage against an ``@njit(cache=False)`` kernel that computes the same numbers
(checked equal before anything is timed; the first call, which compiles, is timed apart as the JIT compile time):

* ``fk``: :meth:`axisbridge.kinematics.fk.SmallBatchFk.transforms`, the global 4 x 4 transforms of the 59 joints
  of the demo take for 1 and 8 frames (the largest part of ``LiveCalc.push_many``). The kernel covers the same
  work: degrees -> radians, each joint's Euler matrix in its own rotation order, the position channels replacing
  offsets, then ``T = T_parent @ T_local`` in depth order, into a reused (frames, joints, 4, 4) buffer. It does
  NOT cover the rest of ``push_many`` (bone gathers, Shepperd quaternions, sign continuity, X / V / A / W
  differences, foot contacts): that stays numpy. Hot ``push_many`` is timed in the same run, and with it
  ``push_many`` minus numpy FK plus the kernel: what compiling FK alone would give.
* ``solver``: the sensor solver's globals -> positions -> BVH values step of ``BodySolver._pose``
  (``SegmentPlan.globals_from_segments``, ``positions_from_globals``, ``motion_from_pose``) for one packet of
  17 segment orientations. The kernel covers exactly those three calls (slerp of the interpolated joints,
  inherited globals, rotated offsets summed down the chains, local rotations, quaternion -> Euler in each
  joint's order with the gimbal-lock branch, root position); the fusion, calibration, stance tracker and calc
  frame of ``solve`` stay numpy.

Rotations must agree to 1e-12 (matrix entries, quaternions), positions to 1e-9 cm, Euler angles to 1e-9 deg.
Reported: microseconds per call (best of ``--repeats`` means of ``--calls`` calls, hot) and numpy / kernel. The
kernels run on one thread, no ``fastmath``, no cache (``cache=False``: each process compiles them again).

    python benchmarks/bench_compiled.py
    python benchmarks/bench_compiled.py --json benchmarks/results/bench_compiled.json
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numba
import numpy as np
from _results import TIMING_NOTE, add_json_option, write_results  # benchmarks/_results.py
from _timing import best_of  # benchmarks/_timing.py
from numba import njit

from axisbridge.data import demo_path
from axisbridge.formats.bvh import read_bvh
from axisbridge.kinematics.fk import SmallBatchFk, chain_matrix, forward_kinematics, motion_from_pose, positions_from_globals
from axisbridge.kinematics.streaming import LiveCalc
from axisbridge.model.presets import SENSORED_BONES, axis_neuron_skeleton
from axisbridge.model.skeleton import Skeleton
from axisbridge.solver.body import SegmentPlan

_AXIS = {"X": 0, "Y": 1, "Z": 2}
_RAD_PER_DEG = np.pi / 180.0

ROT_TOL = 1e-12
POS_TOL_CM = 1e-9
DEG_TOL = 1e-9


# ----------------------------------------------------------------------------------------------- FK kernel


def fk_tables(skeleton: Skeleton, fk: SmallBatchFk) -> dict[str, np.ndarray]:
    """The kernel's per-joint tables in ``fk``'s depth order (buffer row r is skeleton joint ``fk.joints[r]``).

    ``cols`` (n, 3): MOTION column of each rotation angle (-1: no channel, angle 0); ``axes`` (n, 3): the axis
    (0..2) of each factor of ``R_i(a0) R_j(a1) R_k(a2)``, 1-2 channel orders completed with the missing axes;
    ``parent`` (n,): the parent's row, -1 for a root; ``offset`` (n, 3) cm; ``pos_cols`` (n, 3): the MOTION
    column that replaces each offset component, -1 for none.
    """
    joints = list(fk.joints)
    n = len(joints)
    cols = np.full((n, 3), -1, dtype=np.int64)
    axes = np.zeros((n, 3), dtype=np.int64)
    parent = np.full(n, -1, dtype=np.int64)
    offset = np.zeros((n, 3))
    pos_cols = np.full((n, 3), -1, dtype=np.int64)
    for r, j in enumerate(joints):
        order = skeleton.joint_rotation_orders[j]
        full = order + "".join(a for a in "XYZ" if a not in order) if order else "XYZ"
        axes[r] = [_AXIS[a] for a in full]
        cols[r, : len(order)] = skeleton.rotation_columns[j, : len(order)]
        p = skeleton.parents[j]
        parent[r] = fk.rank[p] if p >= 0 else -1
        offset[r] = skeleton.offsets[j]
        pos_cols[r] = skeleton.position_columns[j]
    assert all(parent[r] < r for r in range(n)), "depth order: parents before children"
    return {"cols": cols, "axes": axes, "parent": parent, "offset": offset, "pos_cols": pos_cols}


@njit(cache=False)
def _axis_rotate_right(m: np.ndarray, axis: int, c: float, s: float) -> None:
    """``m = m @ R_axis(angle)`` in place (3 x 3), ``R_axis`` right-handed: [b, b] = [d, d] = c, [d, b] = s, [b, d] = -s."""
    b = (axis + 1) % 3
    d = (axis + 2) % 3
    for r in range(3):
        mb = m[r, b]
        md = m[r, d]
        m[r, b] = mb * c + md * s
        m[r, d] = md * c - mb * s


@njit(cache=False)
def fk_kernel(
    motion: np.ndarray,
    cols: np.ndarray,
    axes: np.ndarray,
    parent: np.ndarray,
    offset: np.ndarray,
    pos_cols: np.ndarray,
    rad_per_deg: float,
    out: np.ndarray,
) -> None:
    """Global transforms (frames, joints, 4, 4) cm of ``motion`` (frames, channels) into ``out``, joints in depth order."""
    frames = motion.shape[0]
    n = cols.shape[0]
    loc = np.empty((3, 3))
    for f in range(frames):
        for r in range(n):
            for a in range(3):
                for b in range(3):
                    loc[a, b] = 1.0 if a == b else 0.0
            for k in range(3):
                col = cols[r, k]
                if col >= 0:
                    angle = motion[f, col] * rad_per_deg
                    _axis_rotate_right(loc, axes[r, k], np.cos(angle), np.sin(angle))
            t0 = offset[r, 0] if pos_cols[r, 0] < 0 else motion[f, pos_cols[r, 0]]
            t1 = offset[r, 1] if pos_cols[r, 1] < 0 else motion[f, pos_cols[r, 1]]
            t2 = offset[r, 2] if pos_cols[r, 2] < 0 else motion[f, pos_cols[r, 2]]
            g = out[f, r]
            p = parent[r]
            if p < 0:
                for a in range(3):
                    for b in range(3):
                        g[a, b] = loc[a, b]
                g[0, 3] = t0
                g[1, 3] = t1
                g[2, 3] = t2
            else:
                gp = out[f, p]
                for a in range(3):
                    for b in range(3):
                        g[a, b] = gp[a, 0] * loc[0, b] + gp[a, 1] * loc[1, b] + gp[a, 2] * loc[2, b]
                    g[a, 3] = gp[a, 0] * t0 + gp[a, 1] * t1 + gp[a, 2] * t2 + gp[a, 3]
            g[3, 0] = 0.0
            g[3, 1] = 0.0
            g[3, 2] = 0.0
            g[3, 3] = 1.0


# ------------------------------------------------------------------------------------------- solver kernel


def solver_tables(skeleton: Skeleton, plan: SegmentPlan) -> dict[str, Any]:
    """The kernel's tables of the solver step: the segment plan, parents, offsets, the IK column layout."""
    n = skeleton.n_joints
    rot_cols = np.full((n, 3), -1, dtype=np.int64)
    axes = np.zeros((n, 3), dtype=np.int64)
    root_pos_cols = np.full((n, 3), -1, dtype=np.int64)  # root joints: the column of each axis of the hip position
    off_pos_cols = np.full((n, 3), -1, dtype=np.int64)  # other joints: offsets written into their position channels
    for j, order in enumerate(skeleton.joint_rotation_orders):
        full = order + "".join(a for a in "XYZ" if a not in order) if order else "XYZ"
        axes[j] = [_AXIS[a] for a in full]
        rot_cols[j, : len(order)] = skeleton.rotation_columns[j, : len(order)]
        target = root_pos_cols if skeleton.parents[j] < 0 else off_pos_cols
        target[j] = skeleton.position_columns[j]
    return {
        "sensor_joints": plan.sensor_joints.astype(np.int64),
        "slerp_joints": plan.slerp_joints.astype(np.int64),
        "slerp_from": plan.slerp_from.astype(np.int64),
        "slerp_to": plan.slerp_to.astype(np.int64),
        "slerp_frac": plan.slerp_frac.astype(np.float64),
        "inherit_joints": plan.inherit_joints.astype(np.int64),
        "inherit_from": plan.inherit_from.astype(np.int64),
        "parents": np.asarray(skeleton.parents, dtype=np.int64),
        "offsets": np.ascontiguousarray(skeleton.offsets, dtype=np.float64),
        "rot_cols": rot_cols,
        "axes": axes,
        "root_pos_cols": root_pos_cols,
        "off_pos_cols": off_pos_cols,
    }


@njit(cache=False)
def _normalize4(q: np.ndarray) -> None:
    n = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if n > 0.0:
        for i in range(4):
            q[i] /= n
    else:
        q[0], q[1], q[2], q[3] = 1.0, 0.0, 0.0, 0.0


@njit(cache=False)
def solver_kernel(
    segments: np.ndarray,
    hip: np.ndarray,
    sensor_joints: np.ndarray,
    slerp_joints: np.ndarray,
    slerp_from: np.ndarray,
    slerp_to: np.ndarray,
    slerp_frac: np.ndarray,
    inherit_joints: np.ndarray,
    inherit_from: np.ndarray,
    parents: np.ndarray,
    offsets: np.ndarray,
    rot_cols: np.ndarray,
    axes: np.ndarray,
    root_pos_cols: np.ndarray,
    off_pos_cols: np.ndarray,
    g: np.ndarray,
    rel: np.ndarray,
    values: np.ndarray,
) -> None:
    """Globals ``g`` (joints, 4), root-relative positions ``rel`` (joints, 3) cm and BVH ``values`` (channels,) of
    the (modules, 4) ``segments`` and hip position ``hip`` (3,) cm, into the given buffers (BVH joint order)."""
    n = parents.shape[0]
    values[:] = 0.0
    for j in range(n):
        g[j, 0], g[j, 1], g[j, 2], g[j, 3] = 1.0, 0.0, 0.0, 0.0
    for m in range(sensor_joints.shape[0]):
        for i in range(4):
            g[sensor_joints[m], i] = segments[m, i]
    q0 = np.empty(4)
    q1 = np.empty(4)
    for k in range(slerp_joints.shape[0]):  # slerp(g[from], g[to], frac), the shorter way (rotations.slerp)
        for i in range(4):
            q0[i] = g[slerp_from[k], i]
            q1[i] = g[slerp_to[k], i]
        _normalize4(q0)
        _normalize4(q1)
        dot = q0[0] * q1[0] + q0[1] * q1[1] + q0[2] * q1[2] + q0[3] * q1[3]
        if dot < 0:
            for i in range(4):
                q1[i] = -q1[i]
        dot = abs(dot)
        theta = np.arccos(min(max(dot, -1.0), 1.0))
        sin_t = np.sin(theta)
        t = slerp_frac[k]
        if sin_t < 1e-9:
            w0, w1 = 1.0 - t, t
        else:
            w0 = np.sin((1.0 - t) * theta) / sin_t
            w1 = np.sin(t * theta) / sin_t
        j = slerp_joints[k]
        for i in range(4):
            g[j, i] = w0 * q0[i] + w1 * q1[i]
        _normalize4(g[j])
    for k in range(inherit_joints.shape[0]):
        for i in range(4):
            g[inherit_joints[k], i] = g[inherit_from[k], i]
    # positions: p_j = p_parent + R(g_parent) offset_j (parents come before children in BVH order), the root at 0
    for j in range(n):
        p = parents[j]
        if p < 0:
            rel[j, 0], rel[j, 1], rel[j, 2] = 0.0, 0.0, 0.0
            continue
        w, x, y, z = g[p, 0], g[p, 1], g[p, 2], g[p, 3]
        v0, v1, v2 = offsets[j, 0], offsets[j, 1], offsets[j, 2]
        t0 = 2.0 * (y * v2 - z * v1)
        t1 = 2.0 * (z * v0 - x * v2)
        t2 = 2.0 * (x * v1 - y * v0)
        rel[j, 0] = rel[p, 0] + v0 + w * t0 + (y * t2 - z * t1)
        rel[j, 1] = rel[p, 1] + v1 + w * t1 + (z * t0 - x * t2)
        rel[j, 2] = rel[p, 2] + v2 + w * t2 + (x * t1 - y * t0)
    # BVH values: local = conj(g_parent) g_j, normalised, to a matrix, to Euler angles in the joint's order
    q = np.empty(4)
    m = np.empty((3, 3))
    for j in range(n):
        p = parents[j]
        if p < 0:
            for i in range(4):
                q[i] = g[j, i]
        else:
            aw, ax, ay, az = g[p, 0], -g[p, 1], -g[p, 2], -g[p, 3]
            bw, bx, by, bz = g[j, 0], g[j, 1], g[j, 2], g[j, 3]
            q[0] = aw * bw - ax * bx - ay * by - az * bz
            q[1] = aw * bx + ax * bw + ay * bz - az * by
            q[2] = aw * by - ax * bz + ay * bw + az * bx
            q[3] = aw * bz + ax * by - ay * bx + az * bw
        _normalize4(q)
        w, x, y, z = q[0], q[1], q[2], q[3]
        m[0, 0] = 1 - 2 * (y * y + z * z)
        m[0, 1] = 2 * (x * y - w * z)
        m[0, 2] = 2 * (x * z + w * y)
        m[1, 0] = 2 * (x * y + w * z)
        m[1, 1] = 1 - 2 * (x * x + z * z)
        m[1, 2] = 2 * (y * z - w * x)
        m[2, 0] = 2 * (x * z - w * y)
        m[2, 1] = 2 * (y * z + w * x)
        m[2, 2] = 1 - 2 * (x * x + y * y)
        i, jj, k = axes[j, 0], axes[j, 1], axes[j, 2]
        sign = 1.0 if (jj - i) % 3 == 1 else -1.0
        cos_b = np.hypot(m[i, i], m[i, jj])
        b = np.arctan2(sign * m[i, k], cos_b)
        if cos_b < 1e-9:
            a = np.arctan2(sign * m[k, jj], m[jj, jj])
            c = 0.0
        else:
            a = np.arctan2(-sign * m[jj, k], m[k, k])
            c = np.arctan2(-sign * m[i, jj], m[i, i])
        angles = (np.degrees(a), np.degrees(b), np.degrees(c))
        for e in range(3):
            col = rot_cols[j, e]
            if col >= 0:
                values[col] = angles[e]
        for e in range(3):
            if root_pos_cols[j, e] >= 0:
                values[root_pos_cols[j, e]] = hip[e]
            if off_pos_cols[j, e] >= 0:
                values[off_pos_cols[j, e]] = offsets[j, e]


# ---------------------------------------------------------------------------------------------------- runs


def _timed_first(fn: Any) -> float:
    """Seconds of one call of ``fn`` (the first call of a kernel: numba compiles it for these argument types)."""
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def measure_fk(take: Any, frames: int, calls: int, repeats: int) -> dict[str, float]:
    """SmallBatchFk.transforms against fk_kernel on ``frames`` frames of ``take`` (checked equal first)."""
    sk = take.skeleton
    fk = SmallBatchFk(sk)
    tab = fk_tables(sk, fk)
    motion = np.ascontiguousarray(take.motion[:: max(1, take.n_frames // frames)][:frames])
    out = np.empty((frames, len(fk.joints), 4, 4))
    args = (motion, tab["cols"], tab["axes"], tab["parent"], tab["offset"], tab["pos_cols"], _RAD_PER_DEG, out)
    compile_s = _timed_first(lambda: fk_kernel(*args))
    # the check, on every frame of the take (in batches of ``frames``), before any timing
    worst_rot = worst_pos = 0.0
    for a in range(0, take.n_frames - frames + 1, frames):
        block = np.ascontiguousarray(take.motion[a : a + frames])
        ref = fk.transforms(block)
        fk_kernel(block, *args[1:])
        worst_rot = max(worst_rot, float(np.abs(out[..., :3, :3] - ref[..., :3, :3]).max()))
        worst_pos = max(worst_pos, float(np.abs(out[..., :3, 3] - ref[..., :3, 3]).max()))
        if not np.array_equal(out[..., 3, :], ref[..., 3, :]):
            raise SystemExit("fk kernel: the last rows of the transforms differ from SmallBatchFk's")
    if worst_rot > ROT_TOL or worst_pos > POS_TOL_CM:
        raise SystemExit(f"fk kernel differs from SmallBatchFk: rotation {worst_rot:.3g}, position {worst_pos:.3g} cm")
    numpy_s = best_of(lambda: fk.transforms(motion), calls, repeats)
    kernel_s = best_of(lambda: fk_kernel(*args), calls, repeats)
    push_s = measure_push_many(take, frames, calls, repeats)
    return {
        "push_many_us": push_s * 1e6,
        "push_many_fk_compiled_us": (push_s - numpy_s + kernel_s) * 1e6,
        "frames": frames,
        "joints": len(fk.joints),
        "numpy_us": numpy_s * 1e6,
        "kernel_us": kernel_s * 1e6,
        "ratio": numpy_s / kernel_s,
        "jit_compile_ms": compile_s * 1e3,  # 0 after the first batch size: the same argument types, compiled once
        "max_rotation_diff": worst_rot,
        "max_position_diff_cm": worst_pos,
    }


def measure_push_many(take: Any, actors: int, calls: int, repeats: int) -> float:
    """Seconds per hot ``LiveCalc.push_many`` of ``actors`` actors (as bench_livecalc.py: warm histories, varied rows)."""
    live = LiveCalc(take.skeleton, frame_time=take.frame_time)
    names = [f"actor{k}" for k in range(actors)]
    n = take.n_frames
    rows = [np.stack([take.motion[(i + 37 * k) % n] for k in range(actors)]) for i in range(64)]
    for i in range(200):
        live.push_many(names, rows[i % 64])
    state = {"i": 0}

    def call() -> None:
        state["i"] += 1
        live.push_many(names, rows[state["i"] & 63])

    return best_of(call, calls, repeats)


def _solver_inputs(take: Any, sk: Skeleton, plan: SegmentPlan, count: int) -> tuple[np.ndarray, np.ndarray]:
    """(count, modules, 4) segment orientations and (count, 3) hip positions cm from ``count`` frames of ``take``."""
    idx = np.linspace(0, take.n_frames - 1, count).astype(int)
    pos, quats = forward_kinematics(take.skeleton, take.motion[idx])
    bones = [take.skeleton.index(sk.joints[j]) for j in plan.sensor_joints]
    root = take.skeleton.parents.index(-1)
    return np.ascontiguousarray(quats[:, bones]), np.ascontiguousarray(pos[:, root])


def _solver_numpy(sk: Skeleton, plan: SegmentPlan, chain: np.ndarray, segments: np.ndarray, hip: np.ndarray) -> tuple[np.ndarray, ...]:
    """The numpy step of ``BodySolver._pose``: globals, root-relative positions, BVH values."""
    g = plan.globals_from_segments(segments, sk.n_joints)
    rel = positions_from_globals(sk, g, chain)
    values = motion_from_pose(sk, g[None], hip[None])[0]
    return g, rel, values


def measure_solver(take: Any, calls: int, repeats: int) -> dict[str, float]:
    """The solver's globals -> positions -> BVH values step in numpy against solver_kernel (checked equal first)."""
    sk = axis_neuron_skeleton()
    plan = SegmentPlan.build(sk, SENSORED_BONES)
    chain = chain_matrix(sk)
    tab = solver_tables(sk, plan)
    all_segments, all_hips = _solver_inputs(take, sk, plan, 400)
    g = np.empty((sk.n_joints, 4))
    rel = np.empty((sk.n_joints, 3))
    values = np.empty(sk.n_channels)
    tables = tuple(tab.values())

    def kernel(segments: np.ndarray, hip: np.ndarray) -> None:
        solver_kernel(segments, hip, *tables, g, rel, values)

    segments, hip = all_segments[0], all_hips[0]
    compile_s = _timed_first(lambda: kernel(segments, hip))
    worst = {"rot": 0.0, "pos": 0.0, "deg": 0.0}
    for s, h in zip(all_segments, all_hips):
        rg, rr, rv = _solver_numpy(sk, plan, chain, s, h)
        kernel(s, h)
        worst["rot"] = max(worst["rot"], float(np.abs(g - rg).max()))
        worst["pos"] = max(worst["pos"], float(np.abs(rel - rr).max()))
        worst["deg"] = max(worst["deg"], float(np.abs(values - rv).max()))  # angles deg, hip and offsets cm
    if worst["rot"] > ROT_TOL or worst["pos"] > POS_TOL_CM or worst["deg"] > DEG_TOL:
        raise SystemExit(f"solver kernel differs from numpy: {worst}")
    numpy_s = best_of(lambda: _solver_numpy(sk, plan, chain, segments, hip), calls, repeats)
    kernel_s = best_of(lambda: kernel(segments, hip), calls, repeats)
    return {
        "joints": sk.n_joints,
        "modules": len(SENSORED_BONES),
        "numpy_us": numpy_s * 1e6,
        "kernel_us": kernel_s * 1e6,
        "ratio": numpy_s / kernel_s,
        "jit_compile_ms": compile_s * 1e3,
        "max_rotation_diff": worst["rot"],
        "max_position_diff_cm": worst["pos"],
        "max_value_diff": worst["deg"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[1, 8], help="frames per FK call (one per actor)")
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=7)
    add_json_option(ap)
    args = ap.parse_args()
    take = read_bvh(demo_path())
    rows: list[tuple[str, dict[str, float]]] = []
    for frames in args.frames:
        rows.append((f"SmallBatchFk.transforms, {frames} frame(s)", measure_fk(take, frames, args.calls, args.repeats)))
    rows.append(("solver globals -> positions -> BVH values", measure_solver(take, args.calls, args.repeats)))
    print(f"numba {numba.__version__}, numpy {np.__version__}; us per call, best of {args.repeats} x {args.calls} calls")
    print()
    print("| stage | numpy (us) | numba kernel (us) | numpy / kernel | JIT compile (ms) |")
    print("|---|---:|---:|---:|---:|")
    for name, r in rows:
        compile_ms = f"{r['jit_compile_ms']:.0f}" if r["jit_compile_ms"] >= 1 else "(compiled above)"
        print(f"| {name} | {r['numpy_us']:.1f} | {r['kernel_us']:.2f} | {r['ratio']:.0f} x | {compile_ms} |")
    fk_rows = [r for _, r in rows[:-1]]
    print()
    print(
        f"checked before timing, every frame of the demo take: FK rotation entries within "
        f"{max(r['max_rotation_diff'] for r in fk_rows):.1e}, positions {max(r['max_position_diff_cm'] for r in fk_rows):.1e} cm; "
        f"solver globals {rows[-1][1]['max_rotation_diff']:.1e}, positions {rows[-1][1]['max_position_diff_cm']:.1e} cm, "
        f"BVH values {rows[-1][1]['max_value_diff']:.1e} (deg, cm) over 400 poses"
    )
    print()
    print("| actors | push_many, numpy (us) | of which FK (us) | push_many with the FK kernel (us) |")
    print("|---:|---:|---:|---:|")
    for _, r in rows[:-1]:
        print(f"| {r['frames']} | {r['push_many_us']:.1f} | {r['numpy_us']:.1f} | {r['push_many_fk_compiled_us']:.1f} |")
    if args.json:
        results = {"fk": [r for n, r in rows if n.startswith("SmallBatchFk")], "solver": rows[-1][1]}
        write_results(
            args.json,
            results,
            TIMING_NOTE + " JIT compile times: the first call of each kernel, once per process.",
            numba=numba.__version__,
            calls=args.calls,
            repeats=args.repeats,
        )


if __name__ == "__main__":
    main()
