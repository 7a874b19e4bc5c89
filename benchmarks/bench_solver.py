"""Sensor solver accuracy and cost: simulated IMU packets of real takes -> BodySolver -> compare with the truth.

    python benchmarks/bench_solver.py [--seeds 5] [--modes 9d,6d,...] [--e2e SEEDS] [--latency] [--plot docs/img]
                                      [--json benchmarks/results/bench_solver.json]

Takes: the bundled demo walk (meredith_walk retargeted with its contacts
kept: the heel or toe the capture planted stays still in 3D, and the ground
levelled), the same capture with its hip path only scaled
(``scaled retarget``: its planted points slide), and the
other two real takes of ../shared/data retargeted onto the Axis skeleton with
axisbridge.retarget (neither is a walk: mixamo_zyx is a short
in-place motion at 30 Hz, mocapbank_zxy a bending / crouching motion at 30 Hz;
both are resampled to 120 Hz by the simulator), and mixamo_zyx once more,
resampled to 120 Hz first and retargeted with its planted point still in 3D
(``planted in 3D``, as ``simulate sensors --keep-contacts`` does); and two minutes of
``axisbridge_simulator.gait`` walks (seed 100, which no test uses), one
straight and one in laps of a 2.5 m circle, whose feet roll on still points,
so their hip drift is the solver's, not the capture's foot sliding. Noise: ``realistic``
(simulator/sensors.py), seeds 0..N-1. Metrics over the take (after the
T-pose and the transition):

* orientation error: angle between solved and true global rotation of the
  21 body segments, mean and 95th percentile over frames x segments (deg);
* end-effector error: head top, hands, toes relative to the hip (cm);
* hip drift: change of the horizontal hip error from the start to the end
  of the take, per minute of take (cm/min), against the truth and against
  the same solver on noise-free packets (what the sensor errors add);
* targets table (issue 22; ``contact_scores``): the 17 sensored and 4
  interpolated segments apart, end effectors, hip drift in contact beyond
  the least-moving-point oracle (benchmarks/_contact.py) and its two parts,
  the solved and the oracle's drift from the truth, landings per flight;
* solver cost: BodySolver.solve per packet (us of the process's CPU time, in-process, no wire: the
  time other jobs on the machine take from it is not counted);
* live latency (--latency): `axisbridge simulate sensors --udp` into
  `axisbridge serve --source sensors+udp:// --sink zmq+tcp://`, a pyzmq
  subscriber: pub_ns - stamp_ns (packet decoded -> frame published) and
  receive time - stamp_ns;
* end to end (--e2e N): the real CLI processes, `simulate sensors --truth`
  into `serve --source sensors+udp://` and `serial:` (over pseudo-terminals)
  with a `record:` MCAP sink; published bvh frames scored against the truth.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import signal
import socket
import subprocess
import sys
import threading
import time
from importlib.metadata import version
from pathlib import Path

import numpy as np
from _contact import contact_frames, contact_offsets, flights_of, oracle_hip, truth_steps  # benchmarks/_contact.py
from _motion_set import motion_takes  # benchmarks/_motion_set.py
from _results import DETERMINISTIC_NOTE, add_json_option, write_results  # benchmarks/_results.py
from _timing import free_port

from axisbridge.data import demo_path
from axisbridge.formats.bvh import read_bvh, write_bvh
from axisbridge.kinematics.fk import forward_kinematics, motion_from_pose
from axisbridge.model.presets import CALC_BONES_21, INTERPOLATED_BONES, SENSORED_BONES
from axisbridge.retarget import retarget_to_axis
from axisbridge.solver.accuracy import hip_drift, pose_errors
from axisbridge.solver.body import BodySolver
from axisbridge.take import Take
from axisbridge_simulator.gait import WalkParameters, walk_take
from axisbridge_simulator.sensors import CALIBRATION_POSES, NOISE_PROFILES, RATE_HZ, SensorSimulation, resample_take

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"  # the provided captures; a clone on its own has copies in tests/data
if not DATA.is_dir():
    DATA = ROOT / "tests" / "data"


WALK_SEED = 100
"""The generated walks' seed: no test uses it."""


SETS = ("walking", "motion", "all")
"""``--set``: the walking takes below, the non-walking captures (benchmarks/_motion_set.py), or both."""


def takes(which: str = "walking", motion_data: Path = DATA) -> dict[str, Take]:
    """Label -> take of the set ``which`` (:data:`SETS`); the non-walking captures are read from ``motion_data``."""
    out = walking_takes() if which in ("walking", "all") else {}
    if which == "motion":
        out.update(motion_takes(motion_data))
    elif which == "all":
        try:
            out.update(motion_takes(motion_data))
        except FileNotFoundError as e:  # CMU's terms keep the captures out of this repository
            print(f"bench_solver: the walking set only: {e}; --motion-data DIR names another folder", file=sys.stderr)
    return out


def walking_takes() -> dict[str, Take]:
    """The walking set: the demo walk, the shared captures, the generated walks."""
    meredith, mixamo, mocapbank = (read_bvh(DATA / f) for f in ("meredith_walk.bvh", "mixamo_zyx.bvh", "mocapbank_zxy.bvh"))
    out = {
        "demo_walk (meredith, 120 Hz)": read_bvh(demo_path()),
        # the same capture with the hip path only scaled: its planted points slide
        "demo walk, scaled retarget (meredith, 120 Hz)": retarget_to_axis(meredith),
        "mixamo_zyx (30 Hz)": retarget_to_axis(mixamo),
        "mocapbank_zxy (30 Hz)": retarget_to_axis(mocapbank),
        # its feet slide in the capture; here the planted point still in 3D, at 120 Hz
        "mixamo_zyx, planted in 3D (30 Hz)": retarget_to_axis(resample_take(mixamo, 1.0 / RATE_HZ), keep_contacts=True),
    }
    out["walk, straight (no foot slide, 1.15 m/s)"] = walk_take(60.0, seed=WALK_SEED)
    out["walk, laps of a 2.5 m circle (no foot slide)"] = walk_take(60.0, seed=WALK_SEED, params=WalkParameters(radius_cm=250.0))
    return out


_SENSORED = [CALC_BONES_21.index(b) for b in SENSORED_BONES]
_INTERPOLATED = [CALC_BONES_21.index(b) for b in INTERPOLATED_BONES]


def contact_scores(
    truth: Take, truth_fk: tuple[np.ndarray, np.ndarray], solved_hip: np.ndarray, solved_offsets: np.ndarray
) -> dict[str, object]:
    """Hip drift beyond the least-moving-point oracles while in contact (cm/min) and each flight's landing error (cm).

    ``truth``: the truth frames the solved hip positions ``solved_hip`` (frames, 3) are of, ``truth_fk`` their
    forward kinematics; ``solved_offsets`` (frames, 4, 2): the solved pose's contact points relative to its hip (X, Z,
    cm). Beyond an oracle: the change of one hip path's horizontal offset from the oracle's hip
    (benchmarks/_contact.py) summed over the steps in contact, per minute in contact. ``beyond_oracle``: the solved
    hip beyond the oracle that knows every orientation (the issue's score); ``drift_in_contact`` and
    ``oracle_drift_in_contact``: the solved hip and that oracle's against the truth's, the same way (on a capture
    whose feet skate the oracle's path is not the truth's, and a solved hip can be nearer the truth than it);
    ``orientation_part``: the oracle's pins on the solved orientations beyond the first oracle (what the orientation
    errors cost a contact model that pins the oracle's points); ``tracker_part``: the solved hip beyond that (what
    the stance tracker's own pins add). The two parts add up to ``beyond_oracle`` as vectors, not as lengths, and
    neither is a floor: the oracle moves its pin some 15-45 times a second, and each move adds the difference of two
    points' orientation errors, where the tracker's pin, held through a stance, lets them cancel. Landing: per
    flight, the solved hip's displacement from the last frame in contact to the first one again, less the truth's
    (3D): the truth's hip is the ballistic path.
    """
    steps, heights, hip = truth_steps(truth, truth_fk)
    contact = contact_frames(heights, truth.frame_time)
    oracle = oracle_hip(steps, hip, contact, contact_offsets(truth, *truth_fk))
    on_solved = oracle_hip(steps, hip, contact, solved_offsets)
    both = contact[1:] & contact[:-1]
    minutes = both.sum() * truth.frame_time / 60

    def beyond(path: np.ndarray, reference: np.ndarray) -> float:
        change = np.diff(path - reference, axis=0)[both].sum(axis=0)
        return float(np.linalg.norm(change) / minutes) if minutes > 0 else 0.0

    true_hip = truth_fk[0][:, 0]
    landings = [
        float(np.linalg.norm((solved_hip[b] - solved_hip[a - 1]) - (true_hip[b] - true_hip[a - 1]))) for a, b in flights_of(contact)
    ]
    return {
        "beyond_oracle": beyond(solved_hip[:, [0, 2]], oracle),
        "drift_in_contact": beyond(solved_hip[:, [0, 2]], hip),
        "oracle_drift_in_contact": beyond(oracle, hip),
        "orientation_part": beyond(on_solved, oracle),
        "tracker_part": beyond(solved_hip[:, [0, 2]], on_solved),
        "contact_fraction": float(contact.mean()),
        "landings": landings,
    }


def score(sk, truth_motion: np.ndarray, frames: np.ndarray, g: np.ndarray, pos: np.ndarray, frame_time: float) -> dict[str, object]:
    """Errors of solved global rotations ``g`` and positions ``pos`` (len(frames), joints, ...) against the truth frames."""
    truth_fk = forward_kinematics(sk, truth_motion)
    orient, ee = pose_errors(sk, truth_motion, frames, g, pos, truth_fk=truth_fk)
    drift = hip_drift(pos[:, 0], truth_fk[0][frames, 0], (frames[-1] - frames[0] + 1) * frame_time)
    truth = Take(sk, truth_motion[frames], frame_time)
    scored_fk = (truth_fk[0][frames], truth_fk[1][frames])
    return {
        **contact_scores(truth, scored_fk, pos[:, 0], contact_offsets(truth, pos, g)),
        "orient": orient,
        "ee": ee,
        "drift": drift,
        "per_bone": orient.mean(axis=0),
        "hip": pos[:, 0],
        "seconds": len(frames) * frame_time,
    }


def evaluate(
    take: Take,
    seed: int,
    magnetometer: bool = True,
    noise: str = "realistic",
    poses: tuple[str, ...] = CALIBRATION_POSES,
    reference: np.ndarray | None = None,
) -> dict[str, object]:
    """Simulate, solve in-process, score. ``reference``: a hip path (noise-free solve) for the sensor-induced drift."""
    sim = SensorSimulation(take, noise=noise, seed=seed, magnetometer=magnetometer, calibration_poses=poses)
    sk = sim.truth.skeleton
    packets = list(sim.packets())
    solver = BodySolver(sk)
    poses_ = {}
    t0 = time.process_time()
    for p in packets:
        pose = solver.solve(p)
        if pose is not None:
            poses_[pose.sequence] = pose
    cost_us = (time.process_time() - t0) / len(packets) * 1e6
    frames = np.arange(sim.take_start, sim.n_frames)
    g = np.stack([poses_[i].globals for i in frames])
    pos = np.stack([poses_[i].positions for i in frames])
    out = score(sk, sim.truth.motion, frames, g, pos, sim.frame_time)
    if reference is not None:
        d = out["hip"][:, [0, 2]] - reference[:, [0, 2]]  # type: ignore[index]
        out["sensor_drift"] = float(np.linalg.norm(d[-1] - d[0]) / (len(frames) * sim.frame_time / 60))
    out.update(
        cost=cost_us, solved=Take(sk, motion_from_pose(sk, g, pos[:, 0]), sim.frame_time, "solved"), truth=sim.truth.slice(sim.take_start)
    )
    return out


def _doc_link(path: Path) -> str:
    """A plot's link in the printed markdown: relative to docs/ when the plot is in there, else its absolute path."""
    path = path.resolve()
    try:
        return path.relative_to(ROOT / "docs").as_posix()
    except ValueError:
        return path.as_posix()


HIP_DRIFT_TARGET = 10.0
"""The issue's hip drift target, cm per minute of walking."""


def _drift_by_seed(label: str, drift: list[float]) -> str:
    """One markdown bullet: the median, how many seeds are within the target, every seed's value."""
    within = sum(d <= HIP_DRIFT_TARGET for d in drift)
    return f"* {label}: median {np.median(drift):.1f}, {within} of {len(drift)} within {HIP_DRIFT_TARGET:g}; " + " ".join(
        f"{d:.1f}" for d in drift
    )


def latency(n: int = 1200) -> tuple[np.ndarray, np.ndarray]:
    import zmq

    from axisbridge.protocols import payload

    udp, zport = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM)
    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"calc/")
    sub.connect(f"tcp://127.0.0.1:{zport}")
    py = sys.executable
    serve = subprocess.Popen(
        [
            py,
            "-m",
            "axisbridge",
            "serve",
            "--source",
            f"sensors+udp://127.0.0.1:{udp}",
            "--sink",
            f"zmq+tcp://127.0.0.1:{zport}",
            "--duration",
            "120",
        ],
        stderr=subprocess.DEVNULL,
    )
    time.sleep(1.5)
    sim = subprocess.Popen(
        [py, "-m", "axisbridge", "simulate", "sensors", "--udp", f"127.0.0.1:{udp}", "--loop", "--duration", "60"],
        stderr=subprocess.DEVNULL,
    )
    pub, recv = [], []
    try:
        end = time.monotonic() + 60
        while len(pub) < n and time.monotonic() < end:
            if sub.poll(200):
                _topic, body = sub.recv_multipart()
                now = time.time_ns()
                d = payload.decode(body)
                pub.append((d["pub_ns"] - d["stamp_ns"]) / 1e3)
                recv.append((now - d["stamp_ns"]) / 1e3)
    finally:
        for proc in (sim, serve):
            proc.terminate()
            proc.wait(20)
        sub.close()
        ctx.term()
    return np.array(pub), np.array(recv)


def _relay(src_fd: int, dst_fd: int, stop: threading.Event) -> None:
    """Copy bytes between two pty masters (the simulator's serial device -> serve's serial device)."""
    import select

    while not stop.is_set():
        r, _, _ = select.select([src_fd], [], [], 0.1)
        if r:
            try:
                data = os.read(src_fd, 65536)
            except OSError:
                return
            if data:
                os.write(dst_fd, data)


def e2e(take: Take, seed: int, transport: str = "udp", magnetometer: bool = True, workdir: Path | None = None) -> dict[str, object]:
    """The issue's "Done when": the real CLI processes, `simulate sensors --truth` into `serve --source ... --sink record:`.

    Published bvh frames (frame = packet sequence = truth frame index) are read back from the
    MCAP recording and scored against the truth the simulator wrote. ``transport``: "udp"
    (sensors+udp://) or "serial" (two pseudo-terminal pairs bridged here: the simulator writes
    one, serve reads the other with serial:).
    """
    import tempfile
    import tty

    from axisbridge.formats.mcap import load_mcap_numbered

    work = Path(tempfile.mkdtemp(prefix="bench_solver_e2e_", dir=workdir))
    take_path, truth_path, rec = work / "take.bvh", work / "truth.bvh", work / "out.mcap"
    write_bvh(take, take_path)
    py = sys.executable
    stop = threading.Event()
    fds: list[int] = []
    relay = None
    if transport == "udp":
        port = free_port(socket.SOCK_DGRAM)
        src, dst = f"sensors+udp://127.0.0.1:{port}", ["--udp", f"127.0.0.1:{port}"]
    else:
        m_sim, s_sim = os.openpty()
        m_srv, s_srv = os.openpty()
        fds = [m_sim, s_sim, m_srv, s_srv]
        for fd in fds:
            tty.setraw(fd)
        src, dst = f"serial:{os.ttyname(s_srv)}", ["--serial", os.ttyname(s_sim)]
        relay = threading.Thread(target=_relay, args=(m_sim, m_srv, stop), daemon=True)
        relay.start()
    src += f"{'&' if '?' in src else '?'}skeleton={take_path}"
    serve = subprocess.Popen(
        [py, "-m", "axisbridge", "serve", "--no-status", "--source", src, "--sink", f"record:{rec}", "--duration", "600"],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        time.sleep(1.5)
        cmd = [
            py,
            "-m",
            "axisbridge",
            "simulate",
            "sensors",
            *dst,
            "--file",
            str(take_path),
            "--truth",
            str(truth_path),
            "--seed",
            str(seed),
        ] + ([] if magnetometer else ["--no-mag"])
        sim_proc = subprocess.run(cmd, stderr=subprocess.PIPE, text=True, timeout=600)
        if sim_proc.returncode != 0:
            raise RuntimeError(f"simulate sensors failed: {sim_proc.stderr}")
        time.sleep(1.0)
    finally:
        serve.send_signal(signal.SIGINT)
        err = serve.communicate(timeout=30)[1]
        stop.set()
        if relay is not None:
            relay.join(2)
        for fd in fds:
            os.close(fd)
    if serve.returncode != 0:
        raise RuntimeError(f"serve failed: {err}")
    truth = read_bvh(truth_path)
    sk = truth.skeleton
    solved, numbers = load_mcap_numbered(rec)  # the published bvh frames, by frame number (= packet = truth frame)
    values = dict(zip(numbers.tolist(), solved.motion, strict=True))
    # the simulator's timing of the same options (deterministic): where the take starts
    ref = SensorSimulation(take, noise="none", seed=seed, magnetometer=False)
    frames = np.array([f for f in range(ref.take_start, truth.n_frames) if f in values])
    motion = np.stack([values[f] for f in frames])
    pos, g = forward_kinematics(sk, motion)
    out = score(sk, truth.motion, frames, g, pos, truth.frame_time)
    out.update(published=int(frames.size), expected=truth.n_frames - ref.take_start, first_frame=min(values) if values else -1)
    return out


def _per_seed(r: dict[str, object]) -> dict[str, float]:
    """One seed's scores, each with its unit in its name (the sensor-induced drift only when a reference was given)."""
    out = {
        "orientation_mean_deg": float(r["orient"].mean()),  # type: ignore[union-attr]
        "orientation_p95_deg": float(np.percentile(r["orient"], 95)),  # type: ignore[arg-type]
        "end_effector_mean_cm": float(r["ee"].mean()),  # type: ignore[union-attr]
        "end_effector_p95_cm": float(np.percentile(r["ee"], 95)),  # type: ignore[arg-type]
        "hip_drift_cm_per_min": float(r["drift"]),
        "sensored_mean_deg": float(r["orient"][:, _SENSORED].mean()),  # type: ignore[index]
        "sensored_p95_deg": float(np.percentile(r["orient"][:, _SENSORED], 95)),  # type: ignore[index]
        "interpolated_mean_deg": float(r["orient"][:, _INTERPOLATED].mean()),  # type: ignore[index]
        "interpolated_p95_deg": float(np.percentile(r["orient"][:, _INTERPOLATED], 95)),  # type: ignore[index]
        "hip_drift_beyond_oracle_cm_per_min": float(r["beyond_oracle"]),  # type: ignore[arg-type]
        "hip_drift_in_contact_cm_per_min": float(r["drift_in_contact"]),  # type: ignore[arg-type]
        "oracle_drift_in_contact_cm_per_min": float(r["oracle_drift_in_contact"]),  # type: ignore[arg-type]
        "hip_drift_over_the_oracles_cm_per_min": float(r["drift_in_contact"]) - float(r["oracle_drift_in_contact"]),  # type: ignore[arg-type]
        "hip_drift_orientation_part_cm_per_min": float(r["orientation_part"]),  # type: ignore[arg-type]
        "hip_drift_tracker_part_cm_per_min": float(r["tracker_part"]),  # type: ignore[arg-type]
        "landing_worst_cm": max(r["landings"], default=0.0),  # type: ignore[call-overload]
        "flights": len(r["landings"]),  # type: ignore[arg-type]
        "contact_fraction": float(r["contact_fraction"]),  # type: ignore[arg-type]
    }  # type: ignore[arg-type]
    if "sensor_drift" in r:
        out["hip_drift_vs_noise_free_cm_per_min"] = float(r["sensor_drift"])  # type: ignore[arg-type]
    if "cost" in r:
        out["solver_us_per_packet"] = float(r["cost"])  # type: ignore[arg-type]
    return out


def _summary(rows: list[dict[str, object]]) -> dict[str, dict[str, float]]:
    """Each score's mean and worst over the seeds (what a table row shows), the hip drift's median and seeds within target."""
    seeds = [_per_seed(r) for r in rows]
    out = {k: {"mean": float(np.mean([s[k] for s in seeds])), "worst": max(s[k] for s in seeds)} for k in seeds[0]}
    drift = [s["hip_drift_cm_per_min"] for s in seeds]
    out["hip_drift_cm_per_min"].update(median=float(np.median(drift)), seeds_within_target=sum(d <= HIP_DRIFT_TARGET for d in drift))
    return out


TARGETS = {
    "sensored_mean_deg": 2.0,
    "sensored_p95_deg": 6.0,
    "end_effector_mean_cm": 2.0,
    "hip_drift_beyond_oracle_cm_per_min": 10.0,
    "landing_worst_cm": 5.0,
}
"""Issue 22's targets, on every take and every seed: at most these."""

TARGETS_HEADER = [
    "| take | sensored mean (deg) <= 2 | sensored p95 (deg) <= 6 | end effector mean (cm) <= 2 | "
    "hip drift beyond oracle, in contact (cm/min) <= 10 | landing, worst flight (cm) <= 5 | "
    "interpolated mean / p95 (deg) | hip drift vs truth (cm/min) | in contact | flights | "
    "part: orientation errors on the oracle's pins (cm/min) | part: the tracker's pins (cm/min; the parts add as vectors) | "
    "in contact against the truth (cm/min): solved / oracle | solved over the oracle's (cm/min) |",
    "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
]


def _verdicts(summary: dict[str, dict[str, float]]) -> dict[str, bool | None]:
    """Target -> met by the worst seed (None: no flight to land from)."""
    out: dict[str, bool | None] = {k: summary[k]["worst"] <= t for k, t in TARGETS.items()}
    if summary["flights"]["worst"] == 0:
        out["landing_worst_cm"] = None
    return out


def _targets_row(label: str, rows: list[dict[str, object]]) -> str:
    """One row of the targets table: mean over seeds (worst seed) and PASS / FAIL of the worst seed per target."""
    m = _summary(rows)
    verdict = _verdicts(m)
    cells = ["-" if verdict[k] is None else f"{m[k]['mean']:.2f} ({m[k]['worst']:.2f}) {'PASS' if verdict[k] else 'FAIL'}" for k in TARGETS]
    interp = f"{m['interpolated_mean_deg']['mean']:.2f} / {m['interpolated_p95_deg']['mean']:.2f}"
    dr = m["hip_drift_cm_per_min"]
    contact = f"{100 * m['contact_fraction']['mean']:.0f} %"
    parts = " | ".join(
        f"{m[k]['mean']:.2f} ({m[k]['worst']:.2f})" for k in ("hip_drift_orientation_part_cm_per_min", "hip_drift_tracker_part_cm_per_min")
    )
    own, oracle, over = (
        m[k] for k in ("hip_drift_in_contact_cm_per_min", "oracle_drift_in_contact_cm_per_min", "hip_drift_over_the_oracles_cm_per_min")
    )
    parts += f" | {own['mean']:.2f} ({own['worst']:.2f}) / {oracle['mean']:.2f} | {over['mean']:.2f} ({over['worst']:.2f})"
    return (
        f"| {label} | {' | '.join(cells)} | {interp} | {dr['mean']:.1f} ({dr['worst']:.1f}) | {contact} | "
        f"{m['flights']['worst']:.0f} | {parts} |"
    )


def _row(label: str, rows: list[dict[str, object]], extra: str = "") -> str:
    m = _summary(rows)
    sd = m.get("hip_drift_vs_noise_free_cm_per_min")
    sd_text = f"{sd['mean']:.1f} ({sd['worst']:.1f})" if sd else "-"
    cells = [
        f"{m[k]['mean']:.2f} ({m[k]['worst']:.2f})"
        for k in ("orientation_mean_deg", "orientation_p95_deg", "end_effector_mean_cm", "end_effector_p95_cm")
    ]
    dr = m["hip_drift_cm_per_min"]
    return f"| {label} | {rows[0]['seconds']:.1f} | {' | '.join(cells)} | {dr['mean']:.1f} ({dr['worst']:.1f}) | {sd_text} |{extra}"


def _take_results(rows: list[dict[str, object]]) -> dict[str, object]:
    """The JSON record of one take in one mode: its length, the summary over seeds and every seed's scores."""
    summary = _summary(rows)
    return {
        "seconds": rows[0]["seconds"],
        "summary": summary,
        "targets_met": _verdicts(summary),
        "by_seed": [{"seed": s, **_per_seed(r)} for s, r in enumerate(rows)],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--latency", action="store_true")
    ap.add_argument("--plot", type=Path, help="folder for the plots (axisbridge plot + matplotlib); replaces the plots there")
    add_json_option(ap)
    ap.add_argument(
        "--modes",
        default="9d,6d",
        help="comma separated: 9d (magnetometer, poses T,A,S,L,Q), 6d, 9d-tasl / 6d-tasl "
        "(T,A,S,L: no quarter turn), 9d-tas / 6d-tas (the vendor's T,A,S only), 9d-tpose / 6d-tpose (T-pose only; 6d-tpose is the previous solver), "
        "9d-sway / 6d-sway / 9d-tpose-sway / 6d-tpose-sway (noise realistic-sway: the subject sways in the poses), "
        "9d-sloppy / 6d-sloppy (noise realistic-sloppy: the A, S, L poses taken up to 5 deg off at every joint), "
        "9d-stable / 6d-stable (noise realistic-stable: a tenth of the gyro bias random walk), "
        "9d-trimmed / 6d-trimmed / 9d-tpose-trimmed / 6d-tpose-trimmed (noise realistic-trimmed: accelerometer bias 10 mg)",
    )
    ap.add_argument("--e2e", type=int, default=0, metavar="SEEDS", help="also run the CLI end to end (UDP and serial) for this many seeds")
    ap.add_argument("--takes", default="", help="comma separated words; only the takes whose label contains one (default all)")
    ap.add_argument("--set", default="all", choices=SETS, help="the walking takes, the non-walking captures or both (default)")
    ap.add_argument("--motion-data", type=Path, default=DATA, help=f"folder of the non-walking captures (default {DATA})")
    args = ap.parse_args()
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    header = (
        "| take | seconds | orientation mean (deg) | orientation p95 (deg) | end effector mean (cm) | end effector p95 (cm) | "
        "hip drift vs truth (cm/min) | hip drift vs noise-free solve (cm/min) |"
    )
    lines = [
        "## Sensor solver accuracy",
        "",
        f"`python benchmarks/bench_solver.py --seeds {args.seeds} --modes {args.modes}{f' --set {args.set}' if args.set != 'all' else ''}"
        f"{f' --e2e {args.e2e}' if args.e2e else ''}{f' --takes {args.takes}' if args.takes else ''}"
        f"{' --latency' if args.latency else ''}{f' --plot {args.plot}' if args.plot else ''}` on {platform.machine()} / "
        f"Python {platform.python_version()}, {datetime.date.today()}. Simulated 17-module suit "
        "(`simulator/sensors.py`, noise `realistic`: gyro bias sigma 0.5 deg/s + random walk of 0.01 deg/s per sqrt(s) "
        "(`realistic-stable`, the `-stable` modes: 0.001), MPU-9250-class white noise, "
        "accel bias sigma 40 mg (`realistic-trimmed`, the `-trimmed` modes: 10 mg), mounting misalignment up to 15 deg "
        "about a random axis; magnetometer 0.4 uT noise, "
        "residual hard iron sigma 1 uT, soft iron sigma 2 %, floor disturbance 2 uT), calibration sequence 3 s T-pose, "
        "then the other poses of the mode held 2 s each (1 s transitions), 1 s transition, then the take; errors over the take only. "
        "Mean over seeds; in brackets the worst seed. Hip drift vs noise-free solve: the same solver on noise-free "
        "packets is the reference (what the sensor errors add; the truth's own foot sliding cancels).",
        "",
    ]
    per_bone: dict[str, np.ndarray] = {}
    first: dict[str, object] = {}
    costs: dict[str, float] = {}
    numbers: dict[str, object] = {"seeds": args.seeds, "hip_drift_target_cm_per_min": HIP_DRIFT_TARGET, "modes": {}}
    try:
        all_takes = takes(args.set, args.motion_data)
    except FileNotFoundError as e:
        raise SystemExit(f"bench_solver: {e}") from None
    if args.takes:
        words = [w.strip() for w in args.takes.split(",") if w.strip()]
        all_takes = {k: v for k, v in all_takes.items() if any(w in k for w in words)}
    mode_args = {
        "9d": (True, CALIBRATION_POSES),
        "6d": (False, CALIBRATION_POSES),
        "6d-tpose": (False, ("T",)),
        "9d-tpose": (True, ("T",)),
        "9d-tas": (True, ("T", "A", "S")),
        "6d-tas": (False, ("T", "A", "S")),
        "9d-tasl": (True, ("T", "A", "S", "L")),
        "6d-tasl": (False, ("T", "A", "S", "L")),
        "9d-sway": (True, CALIBRATION_POSES),
        "6d-sway": (False, CALIBRATION_POSES),
        "9d-tpose-sway": (True, ("T",)),
        "6d-tpose-sway": (False, ("T",)),
        "9d-sloppy": (True, CALIBRATION_POSES),
        "6d-sloppy": (False, CALIBRATION_POSES),
        "9d-stable": (True, CALIBRATION_POSES),
        "6d-stable": (False, CALIBRATION_POSES),
        "9d-trimmed": (True, CALIBRATION_POSES),
        "6d-trimmed": (False, CALIBRATION_POSES),
        "9d-tpose-trimmed": (True, ("T",)),
        "6d-tpose-trimmed": (False, ("T",)),
    }
    for mode in modes:
        mag, poses = mode_args[mode]
        variant = f"realistic-{mode.rsplit('-', 1)[-1]}"  # the -sway, -sloppy, -stable modes' noise profiles
        noise = variant if variant in NOISE_PROFILES else "realistic"
        lines += [
            f"**{mode}** ({'magnetometer fused' if mag else 'no magnetometer'}, calibration poses {','.join(poses)}, noise {noise}):",
            "",
            header,
            "|---|---:|---:|---:|---:|---:|---:|---:|",
        ]
        mode_numbers: dict[str, object] = {"magnetometer": mag, "calibration_poses": list(poses), "noise": noise, "takes": {}}
        numbers["modes"][mode] = mode_numbers  # type: ignore[index]
        by_seed = []
        targets = [""] + [f"Targets, {mode} (issue 22; mean over seeds, in brackets the worst seed, which PASS / FAIL judges):", ""]
        targets += TARGETS_HEADER
        for label, take in all_takes.items():
            ref = evaluate(take, 0, magnetometer=mag, noise="none", poses=poses)["hip"]
            rows = [evaluate(take, s, magnetometer=mag, poses=poses, reference=ref, noise=noise) for s in range(args.seeds)]  # type: ignore[arg-type]
            first.setdefault(label, rows[0])
            costs[mode] = float(np.median([r["cost"] for r in rows]))
            per_bone[f"{label}, {mode}"] = np.mean([r["per_bone"] for r in rows], axis=0)
            lines.append(_row(label, rows))
            mode_numbers["takes"][label] = {
                **_take_results(rows),
                "solver_us_per_packet_median": costs[mode],  # type: ignore[index]
                "orientation_mean_deg_by_segment": dict(zip(CALC_BONES_21, per_bone[f"{label}, {mode}"], strict=True)),
            }
            print(lines[-1], flush=True)
            targets.append(_targets_row(label, rows))
            by_seed.append(_drift_by_seed(label, [float(r["drift"]) for r in rows]))  # type: ignore[arg-type]
        lines += targets
        lines += ["", f"Hip drift vs truth by seed, {mode} (cm/min, seeds 0-{args.seeds - 1}):", ""] + by_seed + [""]
    lines.append(
        "Solver cost (in-process `BodySolver.solve`, CPU time, median us/packet): "
        + ", ".join(f"{m} {c:.0f}" for m, c in costs.items())
        + "."
    )
    if args.e2e:
        lines += [
            "",
            "**End to end** (`axisbridge simulate sensors --file TAKE --truth T.bvh --seed N` into `axisbridge serve --source "
            "sensors+udp://...` or `serial:` over a pseudo-terminal, `--sink record:OUT.mcap`; the published bvh frames, "
            "frame = packet sequence = truth frame, scored against the truth file; mocapbank_zxy is a take the tests never use):",
            "",
            header + " frames published / expected |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for label in [k for k in all_takes if not k.startswith("mixamo")]:
            for transport in ("udp", "serial"):
                for mag in (True, False):
                    rows = [e2e(all_takes[label], s, transport, mag) for s in range(args.e2e)]
                    extra = f" {sum(r['published'] for r in rows)} / {sum(r['expected'] for r in rows)} |"  # type: ignore[misc]
                    lines.append(_row(f"{label}, {transport}, {'9d' if mag else '6d'}", rows, extra))
                    numbers.setdefault("end_to_end", []).append(  # type: ignore[union-attr]
                        {
                            "take": label,
                            "transport": transport,
                            "mode": "9d" if mag else "6d",
                            **_take_results(rows),
                            "frames_published": sum(r["published"] for r in rows),
                            "frames_expected": sum(r["expected"] for r in rows),
                        }
                    )  # type: ignore[misc]
                    print(lines[-1], flush=True)
    lines += [
        "",
        "Mean orientation error per segment (deg, mean over seeds):",
        "",
        "| take | " + " | ".join(CALC_BONES_21) + " |",
        "|---|" + "---:|" * len(CALC_BONES_21),
    ]
    for label, pb in per_bone.items():
        lines.append(f"| {label} | " + " | ".join(f"{v:.1f}" for v in pb) + " |")
    if args.latency:
        pub, recv = latency()
        lines += [
            "",
            f"Live latency over UDP -> hub -> ZeroMQ ({pub.size} calc messages): packet decoded -> published "
            f"(`pub_ns - stamp_ns`, solver + pipeline + encoding) p50 {np.median(pub):.0f} us, p99 {np.percentile(pub, 99):.0f} us; "
            f"-> received by a pyzmq subscriber p50 {np.median(recv):.0f} us, p99 {np.percentile(recv, 99):.0f} us.",
        ]
        print(lines[-1])
        numbers["latency"] = {
            "calc_messages": pub.size,
            "published_p50_us": np.median(pub),
            "published_p99_us": np.percentile(pub, 99),
            "received_p50_us": np.median(recv),
            "received_p99_us": np.percentile(recv, 99),
        }
    if args.json is not None:  # before the plots, so that a failed plot loses no results
        write_results(
            args.json,
            numbers,
            DETERMINISTIC_NOTE + " End to end: the real CLI processes, deterministic too when "
            "every frame is published (frames_published = frames_expected).",
            vqf=version("vqf"),
        )
    if args.plot is not None:
        args.plot.mkdir(parents=True, exist_ok=True)
        demo = first[next(iter(first))]
        for kind in ("solved", "truth"):
            path = Path("/tmp") / f"bench_solver_{kind}.bvh"
            write_bvh(demo[kind], path)  # type: ignore[index]
            out = args.plot / f"solver_demo_{kind}.png"
            subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "axisbridge",
                    "plot",
                    str(path),
                    "--bones",
                    "LeftLeg,LeftArm,Hips",
                    "--quantity",
                    "rotation",
                    "--out",
                    str(out),
                    "--overwrite",
                ],
                check=True,
            )
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(8, 3.5))
        o = demo["orient"]  # type: ignore[index]
        t = np.arange(o.shape[0]) / 120.0
        ax.plot(t, o.mean(axis=1), label="mean over 21 segments")
        ax.plot(t, np.percentile(o, 95, axis=1), label="95th percentile over segments")
        ax.set_xlabel("time in the take (s)")
        ax.set_ylabel("orientation error (deg)")
        ax.set_title("demo walk, realistic noise, seed 0")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.plot / "solver_error.png", dpi=100)
        lines += [
            "",
            f"![solver error over time]({_doc_link(args.plot / 'solver_error.png')}) (matplotlib)",
            "",
            f"Solved vs true local rotations of LeftLeg, LeftArm, Hips (`axisbridge plot`): "
            f"![solved]({_doc_link(args.plot / 'solver_demo_solved.png')}) "
            f"![truth]({_doc_link(args.plot / 'solver_demo_truth.png')})",
        ]
    text = "\n".join(lines) + "\n"
    print(text)


if __name__ == "__main__":
    main()
