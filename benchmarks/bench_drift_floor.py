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

    python benchmarks/bench_drift_floor.py [--solver] [--json benchmarks/results/bench_drift_floor.json]
"""

from __future__ import annotations

import argparse

import numpy as np
from _contact import charge, oracle_rules, slower_foot, truth_steps  # benchmarks/_contact.py
from _results import DETERMINISTIC_NOTE, add_json_option, write_results  # benchmarks/_results.py
from bench_solver import takes

from axisbridge.take import Take


def solver_pins(take: Take) -> tuple[np.ndarray, Take, float]:
    """Stance tracker pins of the take frames (after its calibration) on noise-free packets, the truth and its frame time."""
    from axisbridge.solver.body import BodySolver
    from axisbridge_simulator.sensors import SensorSimulation

    sim = SensorSimulation(take, noise="none", seed=0)
    solver = BodySolver(sim.truth.skeleton)
    pins: dict[int, int] = {}
    for packet in sim.packets():
        pose = solver.solve(packet)
        if pose is not None and solver.stance.pin is not None:
            pins[pose.sequence] = solver.stance.pin
    frames = np.arange(sim.take_start, sim.n_frames)
    return np.array([pins[i] for i in frames]), sim.truth.slice(sim.take_start), sim.frame_time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--solver", action="store_true", help="also the noise-free solver's pins (simulates and solves each take)")
    add_json_option(ap)
    args = ap.parse_args()
    numbers: list[dict[str, object]] = []
    print("| take | seconds | hip path (cm) | pins | charged points' path (cm) | end error (cm) | per minute (cm/min) |")
    print("|---|---:|---:|---|---:|---:|---:|")
    for name, take in takes().items():
        steps, heights, hip = truth_steps(take)
        seconds = take.n_frames * take.frame_time
        hip_path = float(np.linalg.norm(np.diff(hip, axis=0), axis=1).sum())
        rows = {label: charge(steps, pins, seconds) for label, pins in oracle_rules(steps, heights).items()}
        if args.solver:
            pins, truth, frame_time = solver_pins(take)
            steps, heights, _ = truth_steps(truth)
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
    if args.json is not None:
        write_results(args.json, {"rules": numbers}, DETERMINISTIC_NOTE)


if __name__ == "__main__":
    main()
