"""Replay source ``replay:PATH?speed=1&loop=1&start=SECONDS`` for .bvh, .calc and .mcap files.

Pacing is by absolute deadlines (:class:`axisbridge.plugin.pacing.Pacer`):
frame ``k`` after the start is due at ``t0 + k * frame_time / speed``, with
``t0`` on a process-wide grid of ``frame_time / speed``
(:func:`~axisbridge.plugin.pacing.aligned_start`), at most one frame after the
source starts, so replays of the same rate wake the hub together.

* ``.bvh``: frames carry ``values`` (the MOTION rows); the hub's pipeline
  computes calc. ``.calc``: frames carry ``calc``; the pipeline solves BVH on
  the ``skeleton`` option's avatar (default: the Axis Neuron template).
  The actor is the ``actor`` option, default the file stem.
* ``.mcap``: a recording replays with its own timing (log times), its own
  actors and skeletons (from the recorded ``skeleton/`` messages) and its own
  payload content: frames carry the recorded ``frame``, ``t``, ``stamp_ns``,
  values and calc, so the hub re-encodes byte-identical bodies (only
  ``pub_ns`` is new), ``skeleton/`` ones included at ``speed`` 1 and
  faster: the hub sends those on the frames' own timeline (once a second of
  ``t``), so with the frames the recording sent them with (slowed down, it
  adds some, to send one at least every second of its own clock). ``status`` is the replaying hub's own (its
  sources, its rates), not the recorded one. ``actor`` limits the replay to
  one actor.

Loop: ``frame`` is the file row (for .mcap the recorded frame index), so it
restarts at every pass; ``t`` keeps increasing (each pass adds the length of
the looped span) so consumers see one monotonic timeline; ``epoch`` is the
pass (for .mcap the recorded epoch, shifted past the recording's highest at
every pass), so each pass starts new derivatives (docs/protocol.md
"Breaks"). A loop replays from ``start`` to the end.
"""

from __future__ import annotations

import asyncio
import logging
import os
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any, ClassVar

from axisbridge.data import resolve_demo_token
from axisbridge.errors import ConfigError, RecordingError
from axisbridge.formats.bvh import read_bvh
from axisbridge.formats.calc import read_calc
from axisbridge.formats.mcap import RecordingReader
from axisbridge.model.calc import DEFAULT_CALC_FRAME_TIME
from axisbridge.model.frame import Frame
from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.model.states import SourceState
from axisbridge.plugin.base import Source
from axisbridge.plugin.options import Option
from axisbridge.plugin.pacing import Pacer, aligned_start
from axisbridge.plugin.uri import split_uri
from axisbridge.protocols.regroup import FrameAssembler

__all__ = ["ReplaySource"]

log = logging.getLogger(__name__)

_SUFFIXES = (".bvh", ".calc", ".mcap")
_BATCH = 256


def _next_batch(it: Iterator[Any], n: int) -> list[Any]:
    out = []
    for item in it:
        out.append(item)
        if len(out) >= n:
            break
    return out


class ReplaySource(Source):
    """Play a file in real time (or ``speed`` times faster)."""

    OPTIONS: ClassVar[dict[str, Option]] = {
        "path": Option(str, None, "the .bvh, .calc or .mcap file to replay (@demo: the bundled demo take)", required=True),
        "speed": Option(float, 1.0, "playback speed (2 = twice as fast)", minimum=1e-3),
        "loop": Option(bool, False, "start again at the end"),
        "start": Option(float, 0.0, "seconds into the file to start at", minimum=0.0),
        "actor": Option(str, None, ".bvh/.calc: the actor name (default: file stem); .mcap: replay only this actor"),
        "frame_time": Option(float, None, ".calc only: seconds per frame (the file stores none; default 1/120)", minimum=1e-6),
        "skeleton": Option(str, None, ".calc only: a BVH file whose skeleton the calc is solved onto (default: the Axis Neuron template)"),
    }

    def __init__(
        self,
        path: str,
        speed: float = 1.0,
        loop: bool = False,
        start: float = 0.0,
        actor: str | None = None,
        frame_time: float | None = None,
        skeleton: str | None = None,
    ) -> None:
        super().__init__()
        path = str(resolve_demo_token(path or ""))
        self.path = os.path.expanduser(path)
        suffix = Path(self.path).suffix.lower()
        if suffix not in _SUFFIXES:
            raise ConfigError(f"{path!r} is not a .bvh, .calc or .mcap file", key="path")
        if not os.path.isfile(self.path):
            raise ConfigError(f"no such file {path!r}", key="path")
        if skeleton is not None and not os.path.isfile(os.path.expanduser(skeleton)):
            raise ConfigError(f"no such skeleton file {skeleton!r}", key="skeleton")
        if not speed > 0:
            raise ConfigError(f"speed must be positive, got {speed!r}", key="speed")
        self.suffix = suffix
        self.speed = float(speed)
        self.loop = bool(loop)
        self.start = float(start)
        self.actor = actor
        self.frame_time = frame_time
        self.skeleton_path = None if skeleton is None else os.path.expanduser(skeleton)
        self.name = f"replay:{Path(self.path).name}"
        self.passes = 0
        self.pacer = Pacer(self.speed)

    @classmethod
    def options_from_uri(cls, uri: str) -> dict[str, Any]:
        _scheme, rest, query = split_uri(uri)
        rest = rest.removeprefix("//")
        return {"path": rest, **query}

    @property
    def input_paths(self) -> tuple[str, ...]:
        return (self.path,) if self.skeleton_path is None else (self.path, self.skeleton_path)

    def frames(self) -> AsyncIterator[Frame]:
        return self._paced(self._mcap_frames() if self.suffix == ".mcap" else self._file_frames())

    async def _paced(self, frames: AsyncIterator[Frame]) -> AsyncIterator[Frame]:
        """``frames``, with the pacer's timer released when they end, fail or are closed."""
        try:
            async for frame in frames:
                yield frame
        finally:
            self.pacer.close()

    async def close(self) -> None:
        self.pacer.close()

    # ------------------------------------------------------------ bvh / calc
    async def _file_frames(self) -> AsyncIterator[Frame]:
        actor = self.actor or Path(self.path).stem
        values = calc = None
        if self.suffix == ".bvh":
            take = await asyncio.to_thread(read_bvh, self.path, actor)
            skeleton, n, ft, values = take.skeleton, take.n_frames, take.frame_time, take.motion
        else:
            calc = await asyncio.to_thread(read_calc, self.path, self.frame_time or DEFAULT_CALC_FRAME_TIME, actor)
            if self.skeleton_path is not None:
                skeleton = (await asyncio.to_thread(read_bvh, self.skeleton_path)).skeleton
            else:
                skeleton = axis_neuron_skeleton(name=actor)
            n, ft = calc.n_frames, calc.frame_time
        if n == 0:  # as for a recording with nothing to play: said, not a silent end
            raise ConfigError(f"{self.path} holds no frames to replay", key="path")
        self.frame_time = ft
        if round(self.start / ft) >= n:
            raise ConfigError(f"{self.start:g} s is past the end of {self.path} ({n} frames, {n * ft:g} s)", key="start")
        i0 = round(self.start / ft)
        span = (n - i0) * ft
        self.state = SourceState.STREAMING
        self.pacer.start(aligned_start(ft / self.speed))
        k = 0
        while True:
            for i in range(i0, n):
                late = await self.pacer.wait(k * ft)
                t = i * ft + self.passes * span
                stamp = time.time_ns()
                yield Frame(
                    actor,
                    skeleton,
                    i,
                    t,
                    stamp,
                    values[i] if values is not None else None,
                    calc.frame(i) if calc is not None else None,
                    None,
                    ft,
                    self.passes,
                    stamp - round(late * 1e9),
                )
                k += 1
            if not self.loop:
                break
            self.passes += 1
        self.state = SourceState.FINISHED

    # ------------------------------------------------------------ mcap
    async def _mcap_frames(self) -> AsyncIterator[Frame]:

        reader = RecordingReader(self.path)
        assembler = FrameAssembler(actors=[self.actor] if self.actor else None)
        start_ns = round(self.start * 1e9)
        first_log: int | None = None
        sent = 0  # frames yielded in the first pass
        last_rel = 0
        span_ns = 0
        top_epoch = 0  # the highest recorded epoch: each later pass shifts the epochs past it (a loop is a break)
        epoch_span = 0
        self.state = SourceState.STREAMING
        # recordings' frame times are known only once their skeleton messages are read; 120 Hz is Axis Neuron's usual rate
        self.pacer.start(aligned_start(DEFAULT_CALC_FRAME_TIME / self.speed))
        while True:
            it = iter(reader)
            shift_ns = self.passes * span_ns
            shift_epoch = self.passes * epoch_span
            while True:
                batch = await asyncio.to_thread(_next_batch, it, _BATCH)
                # decode lazily, message by message between the frames' deadlines: decoding a
                # whole batch at once would stall the event loop for milliseconds
                ready = (
                    (r for topic, payload, log_time in batch for r in assembler.feed(topic, payload, log_time))
                    if batch
                    else iter(assembler.flush())
                )
                for frame, log_time in ready:
                    if first_log is None:
                        first_log = log_time
                    rel = log_time - first_log - start_ns
                    if rel < 0:
                        continue
                    sent += 1
                    last_rel = max(last_rel, rel)
                    top_epoch = max(top_epoch, frame.epoch)
                    frame.epoch += shift_epoch
                    late = await self.pacer.wait((rel + shift_ns) * 1e-9)
                    frame.due_ns = time.time_ns() - round(late * 1e9)
                    if shift_ns:
                        frame.t += shift_ns * 1e-9
                        frame.stamp_ns += shift_ns
                    yield frame
                    # let the hub publish this frame before the next one's messages are decoded
                    await asyncio.sleep(0)
                if not batch:
                    break
            self.counters.update(assembler.counters)
            if reader.truncated:
                self.count("truncated_files")
            if sent == 0:
                who = f"actor {self.actor!r}" if self.actor else "any actor"
                raise RecordingError(
                    f"no skeleton/bvh/calc messages of {who} to replay"
                    + (f" from {self.start:g} s on" if self.start else "")
                    + " (is this an axisbridge recording?)",
                    self.path,
                )
            if not self.loop:
                break
            if self.passes == 0:
                gap = min((i.frame_time for i in assembler.infos.values() if i.frame_time > 0), default=DEFAULT_CALC_FRAME_TIME)
                span_ns = last_rel + round(gap * 1e9)
                epoch_span = top_epoch + 1
            self.passes += 1
        self.state = SourceState.FINISHED
