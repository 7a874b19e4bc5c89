"""Hip and foot drift of the BodySolver against the field's foot-mounted dead reckoning, on the same packets.

The peer is x-io Technologies' Gait-Tracking (github.com/xioTechnologies/
Gait-Tracking, MIT), the usual open reference for walking with an IMU on
the foot: its Fusion AHRS (``imufusion``, gain 0.5, acceleration rejection
10 deg, 5 s rejection timeout, gyroscope offset from its ``Bias``) turns each
foot module's readings into earth acceleration; a sample is "moving" when
that acceleration exceeds 3 m/s^2 (widened by 0.1 s each side); velocity is
integrated only while moving, each moving period's end velocity is ramped
back to zero over the period (zero-velocity update), and the velocity is
integrated to the foot's path. The algorithm is re-implemented here from
its description (``peer_foot_path``); its published accuracy on its own
captures is 8.2 cm over ~25 m and 42.1 cm over ~60 m (0.3-0.7 %).

Both run on the same simulated packets of a take (``SensorSimulation``,
``--noise``, by default ``realistic`` over seeds 0..N-1 and ``none`` for seed 0): the peer reads the two foot modules
only, the BodySolver all 17. The peer's heading is its own (no magnetometer
in 6d; NWU from the magnetometer in 9d), so its path is turned about the
vertical to the truth's direction over the take's first 10 s; the solver's
path is scored as published and turned the same way (``aligned``). Drift:
change of the horizontal error from the take's first frame to its last, per
minute of take (cm/min), as ``axisbridge.solver.accuracy.hip_drift``; for
the feet the mean of the two ankles (the foot module's own point).

    python benchmarks/bench_drift_peer.py [--seeds 5] [--modes 6d,9d] [--takes straight,laps,demo]
                                          [--json benchmarks/results/bench_drift_peer.json]
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import platform

import imufusion
import numpy as np
from _results import DETERMINISTIC_NOTE, add_json_option, write_results  # benchmarks/_results.py
from bench_solver import takes

from axisbridge.kinematics.fk import forward_kinematics
from axisbridge.kinematics.rotations import quat_rotate
from axisbridge.kinematics.sensor import virtual_imu
from axisbridge.model.presets import SENSORED_BONES
from axisbridge.protocols.sensor_packet import SEGMENT_MODULES, SensorPacket
from axisbridge.solver.accuracy import hip_drift
from axisbridge.solver.body import BodySolver
from axisbridge.take import Take
from axisbridge_simulator.sensors import SensorSimulation

FEET = ("LeftFoot", "RightFoot")
ALIGN_SECONDS = 10.0
"""The stretch at the start of the take whose direction of travel sets each path's heading."""


def peer_foot_path(gyro_rad_s: np.ndarray, accel_g: np.ndarray, mag_ut: np.ndarray | None, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Gait-Tracking's foot path, (frames, 3) cm in the AHRS's NWU earth frame (x north, y west, z up), and its
    (frames,) "moving" flags.

    ``gyro_rad_s``, ``accel_g``, ``mag_ut``: (frames, 3) one module's readings in its own axes.
    """
    n = gyro_rad_s.shape[0]
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(
        imufusion.AhrsSettings(
            sample_rate=rate_hz,
            convention=imufusion.CONVENTION_NWU,
            gain=0.5,
            gyroscope_range=2000.0,
            acceleration_rejection=10.0,
            magnetic_rejection=0.0 if mag_ut is None else 10.0,
            rejection_timeout=5.0,
        )
    )
    bias = imufusion.Bias()
    bias.set_settings(imufusion.BiasSettings(sample_rate=rate_hz))
    gyro_deg_s = np.degrees(gyro_rad_s)
    earth = np.empty((n, 3))
    for i in range(n):
        g = bias.update(np.ascontiguousarray(gyro_deg_s[i]))
        a = np.ascontiguousarray(accel_g[i])
        if mag_ut is None:
            ahrs.update_no_magnetometer(g, a)
        else:
            ahrs.update(g, a, np.ascontiguousarray(mag_ut[i]))
        earth[i] = ahrs.get_earth_acceleration()
    earth *= 9.81  # g -> m/s^2
    dt = 1.0 / rate_hz
    fast = np.linalg.norm(earth, axis=1) > 3.0
    margin = int(0.1 * rate_hz)
    kernel = np.ones(2 * margin + 1)
    moving = np.convolve(fast.astype(float), kernel, mode="same") > 0  # widened by the margin each side
    velocity = np.zeros((n, 3))
    for i in range(1, n):
        if moving[i]:
            velocity[i] = velocity[i - 1] + dt * earth[i]
    edges = np.diff(moving.astype(np.int8), prepend=0, append=0)
    for start, stop in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1, strict=True):
        ramp = np.linspace(0.0, 1.0, stop - start + 1)[:, None]
        velocity[start : stop + 1] -= velocity[start] + ramp * (velocity[stop] - velocity[start])
    return np.cumsum(velocity, axis=0) * dt * 100.0, moving


def nwu_to_world(path_nwu: np.ndarray) -> np.ndarray:
    """NWU (x north, y west, z up) -> the BVH world's (X, Y up, Z), right-handed both: north -> +Z, west -> +X."""
    return path_nwu[:, [1, 2, 0]]


def align_heading(path: np.ndarray, truth: np.ndarray, frames: int) -> np.ndarray:
    """``path`` (frames, 3) cm turned about the vertical (Y) so its horizontal travel over its first ``frames``
    matches the direction of ``truth``'s, and shifted to start where the truth does."""
    d_path = path[frames, [0, 2]] - path[0, [0, 2]]
    d_truth = truth[frames, [0, 2]] - truth[0, [0, 2]]
    turn = np.arctan2(d_truth[1], d_truth[0]) - np.arctan2(d_path[1], d_path[0])
    c, s = np.cos(turn), np.sin(turn)
    rel = path - path[0]
    out = rel.copy()
    out[:, 0] = c * rel[:, 0] - s * rel[:, 2]
    out[:, 2] = s * rel[:, 0] + c * rel[:, 2]
    return out + truth[0]


def module_readings(packets: list[SensorPacket], module_id: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(frames, 3) accel g, gyro rad/s and mag uT (None without a magnetometer) of one module."""
    records = [p.by_module()[module_id] for p in packets]
    mag = None if records[0].mag is None else np.array([r.mag for r in records])
    return np.array([r.accel for r in records]), np.array([r.gyro for r in records]), mag


def instep_accel(sim: SensorSimulation, accel_g: np.ndarray, foot: str, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """The foot module's readings (g) as if it sat on the instep, halfway from the ankle to the toe tip, where a
    foot-mounted tracker is worn: the same noise, plus the lever arm's specific force (the gyroscope is the same
    anywhere on a rigid segment). ``pos``, ``quat``: the truth's global joint positions (cm) and rotations."""
    sk = sim.truth.skeleton
    j = sk.index(foot)
    toe_tip = sk.end_sites[foot]  # the Axis skeleton's foot ends in an End Site at the toes
    point = pos[:, j] + quat_rotate(quat[:, j], 0.5 * toe_tip)
    k = SENSORED_BONES.index(foot)
    mounting = sim.mounting[k : k + 1]
    at_instep, _ = virtual_imu(point[:, None], quat[:, j : j + 1], sim.frame_time, mounting)
    at_ankle, _ = virtual_imu(pos[:, j : j + 1], quat[:, j : j + 1], sim.frame_time, mounting)
    return accel_g + (at_instep - at_ankle)[:, 0]


def evaluate(take: Take, seed: int, magnetometer: bool, noise: str = "realistic") -> dict[str, float]:
    """Drift (cm/min) of the solver's hip and feet and of the peer's feet on one simulated take, and the share
    of the take's frames the peer takes as still (%)."""
    sim = SensorSimulation(take, noise=noise, seed=seed, magnetometer=magnetometer)
    sk = sim.truth.skeleton
    packets = list(sim.packets())
    solver = BodySolver(sk)
    positions = {}
    for p in packets:
        pose = solver.solve(p)
        if pose is not None:
            positions[pose.sequence] = pose.positions
    frames = np.arange(sim.take_start, sim.n_frames)
    seconds = len(frames) * sim.frame_time
    window = min(int(round(ALIGN_SECONDS * sim.rate_hz)), len(frames) - 1)
    solved = np.stack([positions[i] for i in frames])
    truth_pos, truth_quat = forward_kinematics(sk, sim.truth.motion)
    truth = truth_pos[frames]
    out = {
        "hip": hip_drift(solved[:, 0], truth[:, 0], seconds),
        "hip aligned": hip_drift(align_heading(solved[:, 0], truth[:, 0], window), truth[:, 0], seconds),
    }
    ours, ours_aligned = [], []
    peer: dict[str, list[float]] = {"ankle": [], "instep": []}
    still: dict[str, list[float]] = {"ankle": [], "instep": []}
    for foot in FEET:
        j = sk.index(foot)
        accel, gyro, mag = module_readings(packets, SEGMENT_MODULES[foot])
        for place, readings in (("ankle", accel), ("instep", instep_accel(sim, accel, foot, truth_pos, truth_quat))):
            path_nwu, moving = peer_foot_path(gyro, readings, mag, sim.rate_hz)
            path = nwu_to_world(path_nwu)[frames]
            still[place].append(100.0 * (1.0 - moving[frames].mean()))
            # the instep's path and the ankle's differ by the foot's turn at the two ends: on these takes 1-2 cm
            peer[place].append(hip_drift(align_heading(path, truth[:, j], window), truth[:, j], seconds))
        ours.append(hip_drift(solved[:, j], truth[:, j], seconds))
        ours_aligned.append(hip_drift(align_heading(solved[:, j], truth[:, j], window), truth[:, j], seconds))
    out.update(
        {
            "feet": float(np.mean(ours)),
            "feet aligned": float(np.mean(ours_aligned)),
            **{f"peer {place}": float(np.mean(v)) for place, v in peer.items()},
            **{f"peer {place} still %": float(np.mean(v)) for place, v in still.items()},
            "path m": float(np.linalg.norm(np.diff(truth[:, 0, [0, 2]], axis=0), axis=1).sum() / 100),
        }
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--modes", default="6d,9d", help="comma separated: 6d (no magnetometer), 9d (magnetometer fused by both)")
    ap.add_argument("--takes", default="straight,laps,demo", help="comma separated words; the takes whose label contains one")
    ap.add_argument("--noise", default="realistic,none", help="comma separated noise profiles (simulator/sensors.py)")
    add_json_option(ap)
    args = ap.parse_args()
    numbers: list[dict[str, object]] = []
    chosen = {k: v for k, v in takes().items() if any(w in k for w in _words(args.takes))}
    print(
        f"`python benchmarks/bench_drift_peer.py --seeds {args.seeds} --modes {args.modes} --takes {args.takes} --noise {args.noise}` on "
        f"{platform.machine()} / Python {platform.python_version()}, imufusion {imufusion_version()}, {datetime.date.today()}. "
        "Drift in cm/min, mean over seeds (worst seed; noise none: seed 0 only); ratio = solver's feet aligned / the peer's on the instep.\n"
    )
    print(
        "| take | mode | noise | path (m) | solver hip | solver hip aligned | solver feet | solver feet aligned | "
        "peer, module at the ankle | its still frames (%) | peer, module on the instep | its still frames (%) | ratio |"
    )
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for mode, noise, (label, take) in itertools.product(_words(args.modes), _words(args.noise), chosen.items()):
        seeds = range(args.seeds) if noise != "none" else range(1)
        rows = [evaluate(take, s, magnetometer=mode == "9d", noise=noise) for s in seeds]

        def cell(key: str, rows: list[dict[str, float]] = rows) -> str:
            v = [r[key] for r in rows]
            return f"{np.mean(v):.1f} ({max(v):.1f})"

        ratio = np.mean([r["feet aligned"] for r in rows]) / np.mean([r["peer instep"] for r in rows])
        print(
            f"| {label} | {mode} | {noise} | {rows[0]['path m']:.0f} | {cell('hip')} | {cell('hip aligned')} | {cell('feet')} | "
            f"{cell('feet aligned')} | {cell('peer ankle')} | {cell('peer ankle still %')} | {cell('peer instep')} | "
            f"{cell('peer instep still %')} | {ratio:.2f} |",
            flush=True,
        )
        numbers.append(
            {
                "take": label,
                "mode": mode,
                "noise": noise,
                "path_m": rows[0]["path m"],
                "mean": _units({k: float(np.mean([r[k] for r in rows])) for k in rows[0]}),
                "worst": _units({k: max(r[k] for r in rows) for k in rows[0]}),
                "solver_feet_aligned_over_peer_instep": ratio,
                "by_seed": [{"seed": s, **_units(r)} for s, r in zip(seeds, rows, strict=True)],
            }
        )
    if args.json is not None:
        write_results(args.json, {"align_seconds": ALIGN_SECONDS, "cases": numbers}, DETERMINISTIC_NOTE, imufusion=imufusion_version())


_UNITS = {
    "hip": "solver_hip_cm_per_min",
    "hip aligned": "solver_hip_aligned_cm_per_min",
    "feet": "solver_feet_cm_per_min",
    "feet aligned": "solver_feet_aligned_cm_per_min",
    "peer ankle": "peer_ankle_cm_per_min",
    "peer instep": "peer_instep_cm_per_min",
    "peer ankle still %": "peer_ankle_still_frames_pct",
    "peer instep still %": "peer_instep_still_frames_pct",
}
"""The JSON names of :func:`evaluate`'s numbers, each with its unit ("path m" is reported once per case)."""


def _units(row: dict[str, float]) -> dict[str, float]:
    return {_UNITS[k]: v for k, v in row.items() if k in _UNITS}


def _words(text: str) -> list[str]:
    return [w.strip() for w in text.split(",") if w.strip()]


def imufusion_version() -> str:
    from importlib.metadata import version

    return version("imufusion")


if __name__ == "__main__":
    main()
