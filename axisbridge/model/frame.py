"""The one representation of a frame that flows through the hub.

Sources produce :class:`Frame` objects; the pipeline makes sure each has both
its BVH values and its calc data; sinks consume them (wrapped in a
:class:`~axisbridge.model.messages.Publication`). No sink knows which source
made a frame.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TypedDict

import numpy as np

from axisbridge.model.calc import CalcData
from axisbridge.model.skeleton import Skeleton

__all__ = ["Frame", "FrameExtras", "SensorReadings"]


class SensorReadings(TypedDict):
    """The raw readings behind a frame the sensor solver made, in module axes."""

    modules: list[int]  # module ids, the order of the rows below
    accel: np.ndarray  # (modules, 3) specific force, g
    gyro: np.ndarray  # (modules, 3) angular velocity, rad/s
    stance: str  # the stance tracker's planted foot ("left", "right" or "none")
    hub_id: int  # the sensor hub the packet came from


class FrameExtras(TypedDict, total=False):
    """What a source may attach to a frame besides its pose (``Frame.raw``); sinks may ignore it."""

    avatar_index: int  # Axis Neuron: the avatar's index in the stream
    reference: np.ndarray  # Axis Neuron WithReference: the 6 values (cm, degrees) of the virtual parent of Hips
    sensors: SensorReadings  # the sensor solver: its input readings


@dataclass(slots=True, eq=False)
class Frame:
    """One instant of one actor.

    Attributes:
        actor: actor name (avatar name from the stream, the file name, or config).
        skeleton: the actor's skeleton; the same object while it does not change.
        frame: the source's frame index (Axis Neuron ``FrameIndex``, file row,
            sensor packet sequence number).
        t: seconds on the source's timeline.
        stamp_ns: ``time.time_ns()`` when the hub received the source frame.
        values: (channels,) float64 BVH MOTION line (cm, degrees), or None
            until the pipeline fills it.
        calc: one-frame :class:`CalcData`, or None until the pipeline fills it.
        raw: optional source-specific extras (:class:`FrameExtras`) that sinks
            may ignore.
        frame_time: the stream's nominal seconds per frame (0.0 when unknown);
            it travels with every frame, so no component reads a stale rate.
            The derivatives use the actual step between frames' ``t``.
        epoch: the stream's continuity counter. A source increases it at every
            break it knows of (a loop, a reconnect); the pipeline makes it the
            published epoch, which increases at every break in the actor's
            stream, the source's or one the pipeline detects (docs/protocol.md
            "Breaks"). No velocity or acceleration is computed across a change.
        due_ns: ``time.time_ns()`` at which a paced source's frame was due (a
            replay's deadline: the wall clock at the wake-up less its lateness), 0
            for a source that is not paced. Only the hub's stage profile reads it.
    """

    actor: str
    skeleton: Skeleton
    frame: int
    t: float
    stamp_ns: int
    values: np.ndarray | None = None
    calc: CalcData | None = None
    raw: FrameExtras | None = None
    frame_time: float = 0.0
    epoch: int = 0
    due_ns: int = 0

    @classmethod
    def now(cls, actor: str, skeleton: Skeleton, frame: int, t: float, **kw: object) -> Frame:
        """A frame stamped with the current wall clock."""
        return cls(actor, skeleton, frame, t, time.time_ns(), **kw)  # type: ignore[arg-type]
