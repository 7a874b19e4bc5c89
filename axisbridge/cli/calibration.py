"""The calibration steps of a sensor source in words: one line per step (``serve`` prints them), a short state for the live line.

The steps are :class:`axisbridge.solver.guide.CalibrationEvent` values; the progress is the ``calibration`` map of
the source's stats (docs/protocol.md "status").
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from axisbridge.solver.guide import POSE_HINTS, SEQUENCE, CalibrationEvent

__all__ = ["describe_step", "calibration_state"]


def _s(seconds: float) -> str:
    """Seconds in few digits: ``2 s``, ``0.68 s``."""
    return f"{seconds:.2g} s" if seconds < 10 else f"{seconds:.0f} s"


def _of(event: CalibrationEvent) -> str:
    return f"pose {event.pose} of {event.poses}"


def _again(event: CalibrationEvent) -> str:
    return f"hold the {event.name} again, still for {_s(event.hold_s)}"


def describe_step(event: CalibrationEvent) -> str:
    """One line for a calibration step: what to do, or what happened and what to do next."""
    name = event.name
    if event.kind == "hold":
        hint = POSE_HINTS.get(name, "any still posture turned from the last one")
        if event.pose == 1:
            sequence = ", ".join(SEQUENCE[: event.poses])
            return f"calibration: hold the {name} still for {_s(event.hold_s)} ({_of(event)}: {sequence}): {hint}"
        return (
            f"calibration: hold the {name} still for {_s(event.hold_s)}, {_s(event.least_s)} at least ({_of(event)}, "
            f"within {_s(event.window_s or 0.0)} of the last): {hint}"
        )
    if event.kind == "taken":
        return f"calibration: {name} taken ({_of(event)})"
    if event.kind == "result":
        gyro = f"gyroscope bias up to {event.gyro_bias_deg_s:.2f} deg/s"
        if event.pose == 1:
            return (
                f"calibration: {name} result: sway {event.sway_deg:.2f} deg (the largest turn of a module's vertical over the hold), {gyro}"
            )
        return (
            f"calibration: {name} result: residual {event.residual_deg:.2f} deg (the largest over the modules of the angle "
            f"between gravity by the accelerometer and by the gyroscope's turn since the T-pose; median "
            f"{event.median_deg:.2f} deg), accelerometer bias up to {event.accel_bias_mg:.0f} mg, {gyro}"
        )
    if event.kind == "failed":
        if event.reason == "residual":
            return (
                f"calibration: {name} failed ({_of(event)}): residual {event.residual_deg:.2f} deg over the "
                f"{event.limit_deg:g} deg limit (the gyroscope and the accelerometer disagree on the pose: a module "
                f"knocked or moving during the hold); the pose is not used: {_again(event)}"
            )
        return (
            f"calibration: {name} failed ({_of(event)}): moved after {_s(event.held_s or 0.0)} still, "
            f"{_s(event.least_s)} needed: {_again(event)}"
        )
    if event.kind == "done":
        if event.reason == "single":
            return "calibration: done with the T-pose alone (calibration_poses=false): tracking"
        if event.reason == "timeout":
            return (
                f"calibration: done with {event.pose} of {event.poses} poses (none held within {_s(event.window_s or 0.0)} "
                f"of the last): tracking; to calibrate again, kill -USR1 the serve process and start from the T-pose"
            )
        return f"calibration: done with {event.pose} of {event.poses} poses: tracking"
    return f"calibration: {event.kind} {name}"


def calibration_state(progress: Mapping[str, Any]) -> str:
    """``calibrating (pose 2 of 5)``, ``tracking`` or ``waiting for modules`` from a source's ``calibration`` stats."""
    state = progress.get("state")
    if state == "calibrating":
        return f"calibrating (pose {progress.get('pose')} of {progress.get('poses')})"
    if state == "waiting":
        return "waiting for modules"
    return str(state)
