"""The calibration sequence as steps a person takes: which pose to hold, when it was taken, its result or failure.

:class:`CalibrationGuide` turns what the body solver sees (the still runs of its stillness detectors, the T-pose
calibration, the sequence's ``'tpose_end'`` / ``'pose'`` events, the residual of each refinement) into
:class:`CalibrationEvent` values, kept in a bounded queue for the source to hand on, and into the progress the
source reports (:meth:`CalibrationGuide.progress`). It says nothing itself: the CLI words and prints the events.

Poses are numbered from 1, the T-pose; the sequence is :data:`SEQUENCE` (docs/solver.md, "Calibration
procedure"), or the T-pose alone when the further poses are not used. The solver cannot tell which posture a
still hold is (only stillness and a change of attitude matter), so the names are what the person is asked for.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

__all__ = ["CalibrationEvent", "CalibrationGuide", "SEQUENCE", "POSE_HINTS", "RESIDUAL_LIMIT_DEG", "PARTIAL_HOLD_FRACTION"]

SEQUENCE = ("T-pose", "A-pose", "S-pose", "side lean", "quarter turn")
"""The poses asked for, in order (docs/solver.md); a hold beyond them is used too and named ``pose N``."""

POSE_HINTS = {
    "T-pose": "arms straight out, palms down, feet under the hips",
    "A-pose": "arms down at the sides",
    "S-pose": "half squat on the balls of the feet, trunk and arms forward",
    "side lean": "stand up, arms down, hips sideways, lean pelvis, trunk and head to one side",
    "quarter turn": "stand up straight, arms down, turn on the spot by about a quarter",
}
"""How to stand in each pose of :data:`SEQUENCE`, in a few words."""

RESIDUAL_LIMIT_DEG = 3.0
"""A further pose whose gravity residual (deg, the largest over the modules: :meth:`~axisbridge.solver.poses.PoseSequence.
gravity_residuals`) is above this is not used: the gyroscope's turn into it and the accelerometer disagree."""

PARTIAL_HOLD_FRACTION = 0.5
"""A still run that reached this fraction of the hold a pose needs and then broke is reported as a failed hold."""

KINDS = ("hold", "taken", "result", "failed", "done")


@dataclass(frozen=True, slots=True)
class CalibrationEvent:
    """One step of the calibration sequence.

    Attributes:
        kind: ``'hold'`` (hold ``name`` still for ``hold_s``), ``'taken'`` (the pose was held long enough),
            ``'result'`` (what the pose gave), ``'failed'`` (the pose was not taken or not used: ``reason``),
            ``'done'`` (the sequence is over: ``pose`` poses were used; tracking).
        pose: the pose's number, 1 the T-pose (``'done'``: how many poses were used).
        poses: how many poses the sequence asks for.
        name: the pose's name (:data:`SEQUENCE`, or ``pose N`` beyond it).
        hold_s: how long (s) the pose is to be held still.
        least_s: the least still time (s) that counts as the pose.
        residual_deg: ``'result'`` of a further pose: the largest angle (deg) over the modules between gravity as
            the accelerometer reads it in the pose and the T-pose's gravity turned by the gyroscope's rotation into
            the pose, both less the accelerometer bias estimate; ``'failed'`` for ``reason`` ``'residual'``: the same.
        median_deg: the median of that angle over the modules.
        sway_deg: ``'result'`` of the T-pose: the largest turn (deg) of a module's vertical over the hold.
        gyro_bias_deg_s: ``'result'``: the largest gyroscope bias estimate (deg/s) over the modules and axes.
        accel_bias_mg: ``'result'`` of a further pose: the largest accelerometer bias estimate (mg).
        reason: ``'failed'``: ``'moved'`` (a still run of ``held_s`` broke before ``least_s``) or ``'residual'``
            (``residual_deg`` over ``limit_deg``: the pose is dropped); ``'done'``: ``'complete'``, ``'timeout'``
            (no pose within ``window_s`` of the last) or ``'single'`` (the further poses are not used).
        held_s: ``'failed'`` ``'moved'``: how long (s) the run was still.
        limit_deg: ``'failed'`` ``'residual'``: the limit it is over (:data:`RESIDUAL_LIMIT_DEG` by default).
        window_s: the most time (s) between two poses.
    """

    kind: str
    pose: int
    poses: int
    name: str
    hold_s: float
    least_s: float
    residual_deg: float | None = None
    median_deg: float | None = None
    sway_deg: float | None = None
    gyro_bias_deg_s: float | None = None
    accel_bias_mg: float | None = None
    reason: str | None = None
    held_s: float | None = None
    limit_deg: float | None = None
    window_s: float | None = None


def pose_name(pose: int) -> str:
    """The name of pose number ``pose`` (1: the T-pose)."""
    return SEQUENCE[pose - 1] if 1 <= pose <= len(SEQUENCE) else f"pose {pose}"


class CalibrationGuide:
    """The calibration steps of one body solver (see the module docstring).

    Args:
        frame_time: sample period (s).
        tpose_samples: still samples the T-pose needs (the calibration's).
        pose_samples: still samples a further pose needs (the sequence's).
        multi_pose: the further poses are used; False: the T-pose alone.
        window_s: the most time (s) between two poses before the sequence ends.
        hold_s: how long (s) a further pose is asked to be held (longer than it needs, so it is not cut short).
        max_events: events kept until :meth:`drain` (the oldest are dropped and counted in ``dropped``).
        residual_limit_deg: a further pose whose residual is over this is a failure (:data:`RESIDUAL_LIMIT_DEG`).
    """

    def __init__(
        self,
        frame_time: float,
        tpose_samples: int,
        pose_samples: int,
        multi_pose: bool = True,
        window_s: float = 8.0,
        hold_s: float = 2.0,
        max_events: int = 64,
        residual_limit_deg: float = RESIDUAL_LIMIT_DEG,
    ) -> None:
        self.residual_limit_deg = residual_limit_deg
        self.frame_time = frame_time
        self.tpose_samples = tpose_samples
        self.pose_samples = pose_samples
        self.poses = len(SEQUENCE) if multi_pose else 1
        self.window_s = window_s
        self.pose_hold_s = max(hold_s, pose_samples * frame_time)
        self.events: deque[CalibrationEvent] = deque(maxlen=max_events)
        self.dropped = 0
        self.failures = 0
        self.state = "waiting"
        self.pose = 1
        self.last: CalibrationEvent | None = None
        self._run = 0

    # ------------------------------------------------------------------ what the solver tells
    def start(self) -> None:
        """Every module has reported (or a recalibration was asked for): hold the T-pose."""
        self.state = "calibrating"
        self.pose = 1
        self._run = 0
        self._prompt()

    def still(self, run: int) -> None:
        """The current still run (samples) of the pose waited for; a run that broke after
        :data:`PARTIAL_HOLD_FRACTION` of the hold it needs but before all of it is a failed hold."""
        if self.state != "calibrating":
            return
        needed = self.tpose_samples if self.pose == 1 else self.pose_samples
        if run < self._run and PARTIAL_HOLD_FRACTION * needed <= self._run < needed:
            self.failures += 1
            self._emit("failed", reason="moved", held_s=self._run * self.frame_time)
        self._run = run

    def taken(self) -> None:
        """The pose waited for was held long enough."""
        if self.state != "calibrating":
            return
        self._run = 0
        self._emit("taken")

    def tpose_result(self, sway_deg: float, gyro_bias_deg_s: float) -> None:
        """The T-pose hold ended: its result; then the next pose (or the end, with the T-pose alone)."""
        if self.state != "calibrating":
            return
        self._emit("result", sway_deg=sway_deg, gyro_bias_deg_s=gyro_bias_deg_s)
        if self.poses == 1:
            self.done("single", 1)
            return
        self._next()

    def pose_result(self, residual_deg: float, median_deg: float, gyro_bias_deg_s: float, accel_bias_mg: float) -> bool:
        """A further pose's hold ended; False when its residual is over ``residual_limit_deg`` (a failure:
        the solver drops it and the same pose is asked for again)."""
        if self.state != "calibrating":
            return True
        if residual_deg > self.residual_limit_deg:
            self.failures += 1
            self._emit("failed", reason="residual", residual_deg=residual_deg, median_deg=median_deg, limit_deg=self.residual_limit_deg)
            return False
        self._emit("result", residual_deg=residual_deg, median_deg=median_deg, gyro_bias_deg_s=gyro_bias_deg_s, accel_bias_mg=accel_bias_mg)
        self._next()
        return True

    def done(self, reason: str, used: int) -> None:
        """The sequence is over with ``used`` poses (the T-pose included): tracking."""
        if self.state == "tracking":
            return
        self.state = "tracking"
        if len(self.events) == self.events.maxlen:
            self.dropped += 1
        self.events.append(CalibrationEvent("done", used, self.poses, "", 0.0, 0.0, reason=reason, window_s=self.window_s))

    # ------------------------------------------------------------------ what the source reads
    def drain(self) -> list[CalibrationEvent]:
        """The events since the last call, oldest first."""
        out = list(self.events)
        self.events.clear()
        return out

    def progress(self) -> dict[str, Any]:
        """The calibration's progress as plain values (the source's ``calibration`` stats; docs/protocol.md "status")."""
        waiting = self.state == "calibrating"
        return {
            "state": self.state,
            "pose": self.pose if waiting else 0,
            "poses": self.poses,
            "pose_name": pose_name(self.pose) if waiting else "",
            "hold_s": self._hold_s() if waiting else 0.0,
            "residual_deg": self._last_residual(),
            "failures": self.failures,
        }

    # ------------------------------------------------------------------ inside
    def _hold_s(self) -> float:
        return self.tpose_samples * self.frame_time if self.pose == 1 else self.pose_hold_s

    def _least_s(self) -> float:
        return (self.tpose_samples if self.pose == 1 else self.pose_samples) * self.frame_time

    def _last_residual(self) -> float | None:
        last = self.last
        return last.residual_deg if last is not None and last.kind in ("result", "failed") else None

    def _next(self) -> None:
        """On to the next pose, or the end after the last one of the sequence."""
        self.pose += 1
        self._run = 0
        if self.pose > self.poses:
            self.done("complete", self.poses)
        else:
            self._prompt()

    def _prompt(self) -> None:
        self._emit("hold")

    def _event(self, kind: str, pose: int | None = None, **values: Any) -> CalibrationEvent:
        n = self.pose if pose is None else pose
        return CalibrationEvent(
            kind, n, self.poses, pose_name(self.pose), self._hold_s(), self._least_s(), window_s=self.window_s, **values
        )

    def _emit(self, kind: str, **values: Any) -> None:
        if len(self.events) == self.events.maxlen:
            self.dropped += 1
        event = self._event(kind, **values)
        self.events.append(event)
        if kind in ("result", "failed"):
            self.last = event
