"""Test plugins: a source of generated Axis Neuron frames and a few sinks.

Registered through real entry points by ``tests/conftest_plugins`` helpers
(a temporary ``*.dist-info/entry_points.txt`` on ``sys.path``), so the hub,
the registry and the CLI find them exactly as they find installed plugins.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from typing import Any

import numpy as np

from axisbridge.errors import ProtocolError
from axisbridge.model.calc import CalcData
from axisbridge.model.frame import Frame
from axisbridge.model.messages import Publication
from axisbridge.model.presets import CALC_BONES_21, axis_neuron_skeleton
from axisbridge.model.skeleton import Skeleton
from axisbridge.model.states import SourceState
from axisbridge.plugin.base import Sink, Source
from axisbridge.plugin.options import Option


def generated_motion(skeleton: Skeleton, n_frames: int, frame_time: float) -> np.ndarray:
    """A walk-like motion: hips drift north and bob, every rotation swings a few degrees (cm, degrees)."""
    t = np.arange(n_frames)[:, None] * frame_time
    motion = np.zeros((n_frames, skeleton.n_channels))
    rot = skeleton.rotation_columns
    cols = rot[rot >= 0]
    phase = np.linspace(0, np.pi, cols.size)[None, :]
    motion[:, cols] = 12.0 * np.sin(2 * np.pi * 1.1 * t + phase)
    pos = skeleton.position_columns[0]
    motion[:, pos[0]] = 50.0 * t[:, 0]
    motion[:, pos[1]] = 95.0 + 2.0 * np.sin(2 * np.pi * 2.2 * t[:, 0])
    return motion


def synthetic_calc(frame_time: float, bones: tuple[str, ...] = CALC_BONES_21) -> CalcData:
    n = len(bones)
    q = np.zeros((1, n, 4))
    q[..., 0] = 1.0
    z = np.zeros((1, n, 3))
    return CalcData(bones, z, z, q, z, z, np.zeros((1, 2)), frame_time)


class GenSource(Source):
    """Generated frames of one actor, paced on absolute deadlines (``rate`` 0 = as fast as possible)."""

    OPTIONS = {
        "actor": Option(str, "gen", "actor name"),
        "rate": Option(float, 120.0, "frames per second; 0 = unpaced", minimum=0.0),
        "frames": Option(int, 0, "frames to yield; 0 = endless", minimum=0),
        "calc": Option(bool, True, "attach synthetic calc (else the pipeline computes it)"),
        "skeleton_every": Option(int, 0, "a new skeleton object every N frames; 0 = never", minimum=0),
        "fail_after": Option(int, 0, "raise a ProtocolError after N frames; 0 = never", minimum=0),
        "crash_after": Option(int, 0, "raise an IndexError (a decoder's bug) after N frames of every pass; 0 = never", minimum=0),
        "t_scale": Option(float, 1.0, "timeline seconds per frame time (0: t stands still, a stalled timeline)", minimum=0.0),
    }

    def __init__(
        self,
        actor: str = "gen",
        rate: float = 120.0,
        frames: int = 0,
        calc: bool = True,
        skeleton_every: int = 0,
        fail_after: int = 0,
        t_scale: float = 1.0,
        crash_after: int = 0,
    ) -> None:
        super().__init__()
        self.crash_after = crash_after
        self.passes = 0
        self.actor, self.rate, self.n_frames, self.with_calc, self.t_scale = actor, rate, frames, calc, t_scale
        self.skeleton_every, self.fail_after = skeleton_every, fail_after
        self.name = f"gen:{actor}"
        self.frame_time = 1.0 / rate if rate > 0 else 1.0 / 120.0
        self.skeleton = axis_neuron_skeleton(name=actor)
        self.motion = generated_motion(self.skeleton, 240, self.frame_time)
        self.yielded = 0
        self.closed = False

    @classmethod
    def options_from_uri(cls, uri: str) -> dict[str, Any]:
        from axisbridge.plugin.uri import split_uri

        _scheme, rest, query = split_uri(uri)
        return {"actor": rest, **query} if rest else dict(query)

    async def frames(self) -> AsyncIterator[Frame]:
        loop = asyncio.get_running_loop()
        self.state = SourceState.STREAMING
        t0 = loop.time()
        skeleton = self.skeleton
        self.passes += 1
        first = i = self.yielded  # a restarted pass goes on with the frame numbers
        while self.n_frames == 0 or i < self.n_frames:
            if self.fail_after and i >= self.fail_after:
                raise ProtocolError(f"generated failure after {i} frames", offset=i)
            if self.crash_after and i - first >= self.crash_after:
                raise IndexError(f"generated decoder fault after {i - first} frames of pass {self.passes}")
            if self.rate > 0:
                delay = t0 + (i - first) * self.frame_time - loop.time()
                if delay > 0:
                    await asyncio.sleep(delay)
            else:
                await asyncio.sleep(0)
            if self.skeleton_every and i and i % self.skeleton_every == 0:
                skeleton = axis_neuron_skeleton(name=self.actor)
            calc = synthetic_calc(self.frame_time) if self.with_calc else None
            yield Frame.now(
                self.actor,
                skeleton,
                i,
                i * self.frame_time * self.t_scale,
                values=self.motion[i % len(self.motion)].copy(),
                calc=calc,
                frame_time=self.frame_time,
            )
            self.yielded += 1
            i += 1

    async def close(self) -> None:
        self.closed = True


class CollectSink(Sink):
    """Keeps every publication it gets (in memory); ``delay`` seconds of sleep per publish."""

    OPTIONS = {
        "delay": Option(float, 0.0, "seconds to sleep in every publish", minimum=0.0),
        "queue": Option(int, 256, "queue size", minimum=1),
        "fail": Option(bool, False, "raise in every publish"),
    }

    def __init__(self, delay: float = 0.0, queue: int = 256, fail: bool = False) -> None:
        self.name = "collect"  # the same display name whether built directly or through the registry
        self.delay, self.fail = delay, fail
        self.queue_size = queue
        self.received: list[Publication] = []
        self.received_ns: list[int] = []
        self.attempts = 0
        self.started = self.stopped = False

    async def start(self) -> None:
        self.started = True

    async def publish(self, publication: Publication) -> None:
        self.attempts += 1
        if self.delay:
            await asyncio.sleep(self.delay)
        if self.fail:
            raise RuntimeError("this sink always fails")
        self.received.append(publication)
        if publication.frame is not None:
            self.received_ns.append(time.time_ns())

    async def stop(self) -> None:
        self.stopped = True

    def stats(self) -> dict[str, Any]:
        return {"subscribers": 1}
