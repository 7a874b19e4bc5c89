"""How much hip drift the takes' own sliding feet cause: oracle pinning rules, and the noise-free solver's pins.

An inertial solver places the hip so that a contact point of the stance
foot does not move (axisbridge.solver.stance). Where the captured truth
lets that point slide, the solved hip departs from the truth's by exactly
the slide, however good the sensors. Every frame step t-1 -> t, a rule picks
one of the four contact points (left heel, left toe, right heel, right toe)
and is charged that point's world motion over the same step in the truth;
the sum of the charges is how far its hip ends from the truth's. Rules:

* oracles with the exact truth orientations: the slower foot's lower point,
  and the point that moves least over the step (the least each step can
  cost, not a bound on the sum: charges of different steps can cancel);
* ``--solver``: the points the BodySolver's stance tracker pinned on
  noise-free simulated packets, split into the steps where its foot was the
  one moving less and the others (double support: it keeps the pinned
  point until another is clearly closer to the hip velocity it predicts).

Reported per take: total horizontal path of the charged points (cm), end
error |sum| (cm) and per minute of take (the issue's hip drift unit), and
the hip's own horizontal path (cm).

With ``--solver``, a second table says whether a causal tracker could pick
the least-moving point: over the steps in contact (benchmarks/_contact.py)
how often the oracle and the tracker move their pin (per second), the share
of steps where the tracker pins another point than the oracle, how much
faster that point moves in the truth (median, cm/s), how far the tracker's
own hip velocity is from the truth's (median, cm/s: what it judges the
points by), and the share of those steps where the first is below the
second (the oracle's pick not visible in the tracker's data).

    python benchmarks/bench_drift_floor.py [--solver] [--set walking|motion|all] [--motion-data DIR]
                                           [--json benchmarks/results/bench_drift_floor.json]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _contact import charge, contact_frames, least_moving, oracle_rules, slower_foot, truth_steps  # benchmarks/_contact.py
from _results import DETERMINISTIC_NOTE, add_json_option, write_results  # benchmarks/_results.py
from bench_solver import DATA, SETS, takes

from axisbridge.solver.body import BodySolver
from axisbridge.take import Take
from axisbridge_simulator.sensors import SensorSimulation


def solver_pins(take: Take) -> tuple[np.ndarray, np.ndarray, Take, float]:
    """Stance tracker pins and held hip velocities (cm/s, BVH axes) of the take frames (after its calibration) on
    noise-free packets, the truth and its frame time."""
    sim = SensorSimulation(take, noise="none", seed=0)
    solver = BodySolver(sim.truth.skeleton)
    pins: dict[int, tuple[int, np.ndarray]] = {}
    for packet in sim.packets():
        pose = solver.solve(packet)
        if pose is not None and solver.stance.pin is not None:
            pins[pose.sequence] = (solver.stance.pin, solver.stance.velocity.copy())
    frames = np.arange(sim.take_start, sim.n_frames)
    return (
        np.array([pins[i][0] for i in frames]),
        np.stack([pins[i][1] for i in frames]),
        sim.truth.slice(sim.take_start),
        sim.frame_time,
    )


def pin_choice(
    pins: np.ndarray, velocity: np.ndarray, truth: Take, steps: np.ndarray, heights: np.ndarray, hip: np.ndarray
) -> dict[str, float]:
    """The second table's row (module docstring): ``pins`` (frames,) and ``velocity`` (frames, 3) of the tracker over
    the ``truth`` frames, whose :func:`truth_steps` are ``steps``, ``heights``, ``hip``; each step t-1 -> t is judged by
    the pin in force at t and the velocity held at t-1."""
    dt = truth.frame_time
    contact = contact_frames(heights, dt)
    both = contact[1:] & contact[:-1]
    n = steps.shape[0]
    speed = np.linalg.norm(steps, axis=-1) / dt
    oracle, pinned = least_moving(steps), pins[1:]
    held_error = np.linalg.norm(velocity[:-1, [0, 2]] - np.diff(hip, axis=0) / dt, axis=1)
    other = both & (pinned != oracle)
    gap = speed[np.arange(n), pinned] - speed[np.arange(n), oracle]
    seconds = both.sum() * dt
    return {
        "oracle_switches_per_s": float(np.count_nonzero(np.diff(oracle[both])) / seconds),
        "tracker_switches_per_s": float(np.count_nonzero(np.diff(pinned[both])) / seconds),
        "other_point_share": float(other.sum() / both.sum()),
        "speed_gap_median_cm_s": float(np.median(gap[other])) if other.any() else 0.0,
        "held_velocity_error_median_cm_s": float(np.median(held_error[both])),
        "gap_below_error_share": float(np.mean(gap[other] < held_error[other])) if other.any() else 0.0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--solver", action="store_true", help="also the noise-free solver's pins (simulates and solves each take)")
    ap.add_argument("--set", default="walking", choices=SETS, help="the takes of bench_solver.py (default the walking set)")
    ap.add_argument("--motion-data", type=Path, default=DATA, help=f"folder of the non-walking captures (default {DATA})")
    add_json_option(ap)
    args = ap.parse_args()
    numbers: list[dict[str, object]] = []
    choices: list[dict[str, object]] = []
    print("| take | seconds | hip path (cm) | pins | charged points' path (cm) | end error (cm) | per minute (cm/min) |")
    print("|---|---:|---:|---|---:|---:|---:|")
    try:
        all_takes = takes(args.set, args.motion_data)
    except FileNotFoundError as e:
        raise SystemExit(f"bench_drift_floor: {e}") from None
    for name, take in all_takes.items():
        steps, heights, hip = truth_steps(take)
        seconds = take.n_frames * take.frame_time
        hip_path = float(np.linalg.norm(np.diff(hip, axis=0), axis=1).sum())
        rows = {label: charge(steps, pins, seconds) for label, pins in oracle_rules(steps, heights).items()}
        if args.solver:
            pins, velocity, truth, frame_time = solver_pins(take)
            steps, heights, truth_hip = truth_steps(truth)
            choices.append({"take": name, **pin_choice(pins, velocity, truth, steps, heights, truth_hip)})
            seconds = truth.n_frames * frame_time
            pins = pins[1:]  # the pin in force at frame t carries the hip over step t-1 -> t
            slower = (pins // 2) == slower_foot(np.linalg.norm(steps, axis=-1))
            rows["solver, noise-free"] = charge(steps, pins, seconds)
            for label, mask in (("solver, steps its foot moves less", slower), ("solver, steps its foot moves more", ~slower)):
                rows[f"{label} ({100 * mask.mean():.0f} %)"] = charge(steps[mask], pins[mask], seconds)
        for label, r in rows.items():
            print(f"| {name} | {seconds:.1f} | {hip_path:.0f} | {label} | {r['slide']:.1f} | {r['end']:.1f} | {r['per_min']:.1f} |")
            numbers.append(
                {
                    "take": name,
                    "seconds": seconds,
                    "hip_path_cm": hip_path,
                    "pins": label,
                    "charged_points_path_cm": r["slide"],
                    "end_error_cm": r["end"],
                    "end_error_cm_per_min": r["per_min"],
                }
            )
    if choices:
        print()
        print(
            "| take | oracle switches /s | tracker switches /s | steps on another point | its extra speed, median (cm/s) | "
            "tracker's hip velocity error, median (cm/s) | extra speed below that error |"
        )
        print("|---|---:|---:|---:|---:|---:|---:|")
        for c in choices:
            print(
                f"| {c['take']} | {c['oracle_switches_per_s']:.1f} | {c['tracker_switches_per_s']:.1f} | "
                f"{100 * c['other_point_share']:.0f} % | {c['speed_gap_median_cm_s']:.1f} | "
                f"{c['held_velocity_error_median_cm_s']:.1f} | {100 * c['gap_below_error_share']:.0f} % |"
            )
    if args.json is not None:
        write_results(args.json, {"rules": numbers, "pin_choice": choices}, DETERMINISTIC_NOTE)


if __name__ == "__main__":
    main()
