"""The asyncio hub with real plugins: generated Axis Neuron frames in, collecting sinks out.

No test doubles of the hub's parts: the sources are real Source plugins
yielding frames of a generated Axis take on absolute deadlines, the sinks
real Sink plugins with their own queues; payloads are decoded with the real
codec.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import Counter

import numpy as np
import pytest
from _genplugin import CollectSink, GenSource

from axisbridge.errors import ProtocolError, SkeletonMismatchError
from axisbridge.hub.hub import Hub
from axisbridge.hub.pipeline import Pipeline
from axisbridge.model.frame import Frame
from axisbridge.model.messages import Publication
from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.model.states import SourceState
from axisbridge.protocols import payload


def decoded(pubs: list[Publication], kind: str | None = None) -> list[tuple[str, dict]]:
    out = []
    for pub in pubs:
        for m in pub.messages:
            if kind is None or m.kind == kind:
                out.append((m.topic, payload.decode(payload.finish(m.body, time.time_ns()))))
    return out


async def run(hub: Hub, duration: float | None = None) -> float:
    t0 = time.monotonic()
    await asyncio.wait_for(hub.run(duration), timeout=60)
    return time.monotonic() - t0


async def test_frames_flow_and_hub_stops_when_sources_finish() -> None:
    src = GenSource(actor="alice", rate=0, frames=30)
    sink = CollectSink()
    hub = Hub([src], [sink])
    await run(hub)
    frames = [p for p in sink.received if p.frame is not None]
    assert [p.frame.frame for p in frames] == list(range(30))
    assert sink.started and sink.stopped and src.closed
    assert src.state == SourceState.FINISHED
    first = [m.topic for m in frames[0].messages]
    assert first == ["skeleton/alice", "bvh/alice", "calc/alice"]
    bvh = decoded(frames, "bvh")
    assert [d["seq"] for _, d in bvh] == list(range(30))
    np.testing.assert_allclose(bvh[7][1]["values"], src.motion[7], atol=1e-3)
    skel = decoded(frames[:1], "skeleton")[0][1]
    assert skel["joints"] == list(src.skeleton.joints) and skel["rotation_order"] == "YXZ"
    assert skel["frame_time"] == pytest.approx(1 / 120)
    calc = decoded(frames, "calc")
    assert calc[0][1]["bones"] == 21 and calc[0][1]["Q"].shape == (21, 4)
    # the final status arrives after the last frame and says the source finished
    status = decoded(sink.received, "status")
    assert status and status[-1][1]["sources"] == {"gen:alice": "finished"}
    assert status[-1][1]["dropped"] == {"collect": 0}


async def test_several_sources_and_actors_have_their_own_seq() -> None:
    a, b = GenSource(actor="a", rate=400, frames=40), GenSource(actor="b", rate=300, frames=25)
    sink = CollectSink(queue=1000)
    await run(Hub([a, b], [sink]))
    per_topic: dict[str, list[int]] = {}
    for topic, d in decoded(sink.received):
        per_topic.setdefault(topic, []).append(d["seq"])
    assert per_topic["bvh/a"] == list(range(40))
    assert per_topic["calc/b"] == list(range(25))
    assert per_topic["status"] == list(range(len(per_topic["status"])))
    assert {d["actor"] for t, d in decoded(sink.received, "bvh")} == {"a", "b"}


async def test_slow_sink_drops_its_own_oldest_frames_and_does_not_delay_a_fast_sink() -> None:
    n = 200
    src = GenSource(actor="walk", rate=400, frames=n)  # 0.5 s of frames
    slow = CollectSink(delay=0.05, queue=4)
    fast = CollectSink(queue=1000)
    slow.name, fast.name = "slow", "fast"
    hub = Hub([src], [slow, fast])
    await run(hub)
    fast_frames = [p for p in fast.received if p.frame is not None]
    slow_frames = [p for p in slow.received if p.frame is not None]
    assert len(fast_frames) == n
    st = hub.status()
    assert st["dropped"]["fast"] == 0
    dropped = st["dropped"]["slow"]
    assert dropped > 100
    assert len(slow.received) + dropped == len(fast.received)  # every publication delivered or counted
    # the oldest are dropped: the slow sink still ends with the newest frame
    assert slow_frames[-1].frame.frame == n - 1
    idx = [p.frame.frame for p in slow_frames]
    assert idx == sorted(idx)
    # the fast sink got frames as they came, not at the slow sink's pace
    lat = sorted((p_ns - p.frame.stamp_ns) for p, p_ns in zip(fast_frames, fast.received_ns))
    assert lat[len(lat) // 2] < 25e6


async def test_a_failing_sink_is_counted_and_keeps_getting_frames(caplog: pytest.LogCaptureFixture) -> None:
    src = GenSource(actor="x", rate=0, frames=50)
    bad, good = CollectSink(fail=True, queue=1000), CollectSink(queue=1000)
    bad.name, good.name = "bad", "good"
    hub = Hub([src], [bad, good])
    await run(hub)
    assert len([p for p in good.received if p.frame is not None]) == 50
    st = hub.status()
    assert st["sinks"]["bad"]["errors"] == bad.attempts >= 50
    assert st["sinks"]["good"]["errors"] == 0
    assert bad.stopped
    assert any("sink bad: publish failed" in r.getMessage() for r in caplog.records)


class InlineSink(CollectSink):
    """A sink that never blocks: the hub calls publish_now() from its pipeline step."""

    inline = True

    def __init__(self, fail: bool = False) -> None:
        super().__init__(fail=fail, queue=1)  # a queue of 1 would drop nearly everything if it were used
        self.tasks: set[str] = set()

    async def publish(self, publication: Publication) -> None:
        raise AssertionError("an inline sink gets publish_now(), not publish()")

    def publish_now(self, publication: Publication) -> None:
        self.attempts += 1
        task = asyncio.current_task()
        self.tasks.add(task.get_name() if task is not None else "")
        if self.fail:
            raise RuntimeError("this sink always fails")
        self.received.append(publication)


async def test_inline_sinks_are_called_from_the_pipeline_step_without_a_queue(caplog: pytest.LogCaptureFixture) -> None:
    src = GenSource(actor="x", rate=0, frames=300)
    fast, bad, queued = InlineSink(), InlineSink(fail=True), CollectSink(queue=1000)
    fast.name, bad.name = "fast", "bad"
    hub = Hub([src], [fast, bad, queued])
    await run(hub)
    frames = [p.frame.frame for p in fast.received if p.frame is not None]
    assert frames == list(range(300))  # every frame, in order, although its queue holds one
    assert "hub pipeline" in fast.tasks and not any(t.startswith("sink ") for t in fast.tasks)  # no consumer task
    assert [p.frame.frame for p in queued.received if p.frame is not None] == frames
    st = hub.status()
    assert st["sinks"]["fast"]["dropped"] == 0 and st["sinks"]["fast"]["published"] == len(fast.received)
    assert st["sinks"]["bad"]["errors"] == bad.attempts >= 300 and st["sinks"]["bad"]["published"] == 0
    assert fast.stopped and bad.stopped
    assert any("sink bad: publish failed" in r.getMessage() for r in caplog.records)


async def test_skeleton_sent_at_start_on_change_and_periodically() -> None:
    src = GenSource(actor="s", rate=0, frames=35, skeleton_every=10)
    sink = CollectSink(queue=1000)
    await run(Hub([src], [sink]))
    frames_with_skeleton = [p.frame.frame for p in sink.received if p.frame is not None and p.messages[0].kind == "skeleton"]
    assert frames_with_skeleton == [0, 10, 20, 30]
    # periodic: a steady skeleton is repeated every skeleton_interval
    src = GenSource(actor="p", rate=100, frames=100)
    sink = CollectSink(queue=1000)
    await run(Hub([src], [sink], skeleton_interval=0.2))
    t_skel = [p.frame.t for p in sink.received if p.frame is not None and p.messages[0].kind == "skeleton"]
    assert len(t_skel) >= 4 and t_skel[0] == 0.0
    assert max(np.diff(t_skel)) <= 0.2 + 0.1  # on the source's timeline (s): at least one skeleton per interval
    seqs = [d["seq"] for _, d in decoded(sink.received, "skeleton")]
    assert seqs == list(range(len(seqs)))


async def test_status_measures_fps_per_actor_on_a_steady_interval() -> None:
    a, b = GenSource(actor="a", rate=100, frames=150), GenSource(actor="b", rate=50, frames=75)
    sink = CollectSink(queue=1000)
    ticks: list[dict] = []
    hub = Hub([a, b], [sink], status_interval=0.25, on_status=ticks.append)
    await run(hub)
    # Each status reports the frames of each actor the hub published since the one before, per second of the
    # interval; count them in the sink, which gets frames and status ticks in the hub's order.
    counted: list[dict[str, int]] = []
    since: dict[str, int] = {"a": 0, "b": 0}
    for pub in sink.received:
        if pub.frame is not None:
            since[pub.frame.actor] += 1
        elif any(m.kind == "status" for m in pub.messages):
            counted.append(since)
            since = {"a": 0, "b": 0}
    status = [d for _, d in decoded(sink.received, "status")]
    assert len(status) >= 5 and len(counted) == len(status)
    assert [s["seq"] for s in status] == list(range(len(status))) and all(s["frame"] == s["seq"] for s in status)
    for prev, cur, n in list(zip(status, status[1:], counted[1:], strict=False))[:3]:  # full intervals while both stream
        seconds = (cur["stamp_ns"] - prev["stamp_ns"]) / 1e9
        for actor in ("a", "b"):  # the tick's own interval, on the hub's monotonic clock, against the stamps' one
            assert abs(cur["fps"][actor] * seconds - n[actor]) <= 1.0 + 0.01 * n[actor], (actor, cur["fps"], n, seconds)
    mid = status[1:4]
    assert mid[0]["sources"] == {"gen:a": "streaming", "gen:b": "streaming"}
    assert mid[0]["sinks"]["collect"]["subscribers"] == 1
    assert len(ticks) >= 4 and "fps" in ticks[0]
    assert np.all(np.diff([s["stamp_ns"] for s in status]) > 0)


async def test_duration_and_stop_end_an_endless_run() -> None:
    src = GenSource(actor="e", rate=120)
    sink = CollectSink(queue=2000)
    elapsed = await run(Hub([src], [sink]), duration=0.4)
    assert elapsed >= 0.4 and src.closed and sink.stopped  # not before the duration (later on a loaded machine)
    n = len([p for p in sink.received if p.frame is not None])
    assert 1 <= n <= 0.4 * 120 + 2  # paced at 120 Hz: no more frames than the duration holds

    src = GenSource(actor="e", rate=120)
    hub = Hub([src], [CollectSink()])
    asyncio.get_running_loop().call_later(0.3, hub.stop)
    await run(hub)  # an endless source: only stop() ends the run (run() fails after 60 s)
    assert src.closed


async def test_stop_before_run_returns_at_once() -> None:
    hub = Hub([GenSource(rate=120)], [CollectSink()])
    hub.stop()
    assert await run(hub) < 2.0


async def test_the_skeleton_comes_at_least_once_a_second_of_wall_time_and_of_the_timeline() -> None:
    # CONTRACT: "at least once a second, so a late subscriber can decode within a second"
    for rate, frames in ((120.0, 300), (0.0, 600)):  # paced: 2.5 s; unpaced, 5 s of the timeline in a blink
        sink = CollectSink(queue=2000)
        await run(Hub([GenSource(actor="s", rate=rate, frames=frames)], [sink]))
        sent = [
            (p.frame.stamp_ns, p.frame.t) for p in sink.received if p.frame is not None and any(m.topic == "skeleton/s" for m in p.messages)
        ]
        assert len(sent) >= 3, sent
        wall = np.diff([s[0] for s in sent]) / 1e9
        timeline = np.diff([s[1] for s in sent])
        assert wall.max() <= 1.0 + 0.5 / 120 and timeline.max() <= 1.0, (wall, timeline)  # half a frame for the hub's jitter
        assert timeline.min() > 0.95 or rate == 120.0, timeline  # unpaced: set by the timeline, not every frame
    # a timeline that stands still (a source whose t does not move): the hub's clock alone brings it
    sink = CollectSink(queue=2000)
    await run(Hub([GenSource(actor="s", rate=120.0, frames=300, t_scale=0.0)], [sink]))
    stamps = [p.frame.stamp_ns for p in sink.received if p.frame is not None and any(m.topic == "skeleton/s" for m in p.messages)]
    assert len(stamps) >= 3, stamps  # 2.5 s: at the start, after 1 s and after 2 s
    # the clock's rule is due a frame period before the second: the frame that carries it comes within the second
    # (the stamps are the source's, so half a frame of the hub's jitter, as above)
    assert (np.diff(stamps) / 1e9).max() <= 1.0 + 0.5 / 120


async def test_a_failing_source_stops_only_itself() -> None:
    bad, good = GenSource(actor="bad", rate=200, fail_after=5), GenSource(actor="good", rate=200, frames=60)
    sink = CollectSink(queue=1000)
    hub = Hub([bad, good], [sink])
    await run(hub)  # does not raise: one source still worked
    assert bad.state == SourceState.FAILED and good.state == SourceState.FINISHED
    actors = Counter(p.frame.actor for p in sink.received if p.frame is not None)
    assert actors == {"bad": 5, "good": 60}


async def test_when_every_source_fails_run_raises_its_error_after_a_clean_shutdown(caplog: pytest.LogCaptureFixture) -> None:
    src = GenSource(actor="bad", rate=0, fail_after=3)
    sink = CollectSink()
    with pytest.raises(ProtocolError, match="generated failure after 3 frames"):
        await run(Hub([src], [sink]))
    assert sink.stopped and src.closed
    # raised to the caller, who reports it: not logged as well (a user saw every such error twice)
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR], caplog.records


async def test_when_sources_fail_one_after_another_each_error_is_told_once(caplog: pytest.LogCaptureFixture) -> None:
    first, last = GenSource(actor="first", rate=0, fail_after=2), GenSource(actor="last", rate=200, fail_after=40)
    with pytest.raises(ProtocolError, match="after 40 frames"):  # the last one standing is raised
        await run(Hub([first, last], [CollectSink()]))
    logged = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(logged) == 1 and "after 2 frames" in logged[0], logged  # while the other still ran


async def test_bad_frames_are_skipped_and_counted() -> None:
    class Mixed(GenSource):
        async def frames(self):  # every third frame has the wrong number of values
            async for f in super().frames():
                if f.frame % 3 == 2:
                    f.values = f.values[:-1]
                    f.calc = None
                yield f

    src = Mixed(actor="m", rate=0, frames=30)
    sink = CollectSink(queue=1000)
    hub = Hub([src], [sink])
    await run(hub)
    assert src.counters["bad_frames"] == 10
    assert len([p for p in sink.received if p.frame is not None]) == 20
    assert hub.status()["source_stats"]["gen:m"]["bad_frames"] == 10


async def test_sink_start_failure_stops_the_hub_and_the_started_sinks() -> None:
    class Broken(CollectSink):
        async def start(self) -> None:
            raise OSError("port in use")

    ok, broken = CollectSink(), Broken()
    with pytest.raises(OSError, match="port in use"):
        await run(Hub([GenSource(rate=120)], [ok, broken]))
    assert ok.started and ok.stopped


# ------------------------------------------------------------------ pipeline
def test_pipeline_fills_calc_from_values_causally() -> None:
    src = GenSource(actor="c", calc=False)
    pipe = Pipeline(frame_time=src.frame_time)
    sk = src.skeleton
    frames = [Frame.now("c", sk, i, i * src.frame_time, values=src.motion[i].copy()) for i in range(5)]
    for f in frames:
        pipe.process(f)
    calc = frames[-1].calc
    assert calc is not None and calc.n_frames == 1
    assert calc.X.shape == (1, calc.n_bones, 3) and calc.Q.shape == (1, calc.n_bones, 4)
    np.testing.assert_allclose(np.linalg.norm(calc.Q, axis=-1), 1.0, atol=1e-9)
    assert calc.bones[0] == "Hips"
    np.testing.assert_allclose(frames[0].calc.X[0, 0], 0.0, atol=1e-9)  # origin = hip at the first frame


def test_pipeline_fills_values_from_calc_and_round_trips() -> None:
    src = GenSource(actor="c", calc=False)
    sk = src.skeleton
    to_calc, to_bvh = Pipeline(frame_time=src.frame_time), Pipeline()
    for i in range(3):
        f = to_calc.process(Frame.now("c", sk, i, i * src.frame_time, values=src.motion[i].copy()))
        back = to_bvh.process(Frame.now("c", sk, i, f.t, calc=f.calc))
        assert back.values is not None and back.values.shape == (sk.n_channels,)
        rot = sk.rotation_columns[:, :]
        body = [sk.index(b) for b in f.calc.bones]
        cols = rot[body].ravel()
        np.testing.assert_allclose(back.values[cols], src.motion[i][cols], atol=1e-3)


def test_pipeline_keeps_one_history_per_actor_and_skeleton() -> None:
    pipe = Pipeline()
    sk1, sk2 = axis_neuron_skeleton(name="a"), axis_neuron_skeleton(name="a")
    v0 = np.zeros(sk1.n_channels)
    v1 = v0.copy()
    v1[0] = 12.0  # the hip moves 12 cm north
    a0, b0 = Frame.now("a", sk1, 0, 0.0, values=v0.copy()), Frame.now("b", sk1, 0, 0.0, values=v1.copy())
    assert pipe.process_many([a0, b0]) == [None, None]
    conv = pipe.converter(sk1)
    assert conv.slot("a") != conv.slot("b")
    # each actor's X is relative to its own first hip
    np.testing.assert_allclose(b0.calc.X[0, 0], 0.0)
    a1 = pipe.process(Frame.now("a", sk1, 1, 0.01, values=v1.copy()))
    np.testing.assert_allclose(a1.calc.X[0, 0], [0.12, 0.0, 0.0], atol=1e-12)
    # a new skeleton object for "a" restarts its history: a new origin (its hip moved on, yet X starts at 0 again)
    v2 = v0.copy()
    v2[0] = 30.0
    a2 = pipe.process(Frame.now("a", sk2, 2, 0.02, values=v2))
    np.testing.assert_allclose(a2.calc.X[0, 0], 0.0, atol=1e-12)
    assert pipe.converter(sk2) is not conv


def test_pipeline_batch_equals_one_by_one() -> None:
    src = GenSource(actor="c", calc=False)
    sk = src.skeleton
    one, many = Pipeline(frame_time=src.frame_time), Pipeline(frame_time=src.frame_time)
    singles = [one.process(Frame.now(a, sk, i, 0.0, values=src.motion[i + k].copy())) for i in range(4) for k, a in enumerate("xyz")]
    batch = [Frame.now(a, sk, i, 0.0, values=src.motion[i + k].copy()) for i in range(4) for k, a in enumerate("xyz")]
    assert many.process_many(batch) == [None] * len(batch)
    for f1, f2 in zip(singles, batch):
        np.testing.assert_allclose(f1.calc.X, f2.calc.X, atol=1e-12)
        np.testing.assert_allclose(f1.calc.A, f2.calc.A, atol=1e-9)


def test_pipeline_converts_equal_skeletons_of_separate_sources_in_one_call(monkeypatch: pytest.MonkeyPatch) -> None:
    """Eight actors, each with its own (equal) skeleton object, go through one vectorised converter call."""
    from axisbridge.kinematics.streaming import LiveCalc

    pushes: list[tuple[LiveCalc, int]] = []
    push_many = LiveCalc.push_many

    def counting(self: LiveCalc, actors, *args):  # type: ignore[no-untyped-def]
        pushes.append((self, len(actors)))
        return push_many(self, actors, *args)

    monkeypatch.setattr(LiveCalc, "push_many", counting)
    src = GenSource(actor="c", calc=False)
    skeletons = [src.skeleton.with_name(f"s{k}") for k in range(8)]
    shared, alone = Pipeline(frame_time=src.frame_time), [Pipeline(frame_time=src.frame_time) for _ in range(8)]
    calls = []
    for i in range(3):
        batch = [Frame.now(f"a{k}", sk, i, i * src.frame_time, values=src.motion[i + k].copy()) for k, sk in enumerate(skeletons)]
        assert shared.process_many(batch) == [None] * 8
        conv = shared.converter(skeletons[0])
        calls.append(len(shared._calc))
        for k, f in enumerate(batch):
            ref = alone[k].process(Frame.now(f"a{k}", skeletons[k], i, i * src.frame_time, values=src.motion[i + k].copy()))
            for key in ("X", "V", "Q", "A", "W", "contact"):
                np.testing.assert_allclose(getattr(f.calc, key), getattr(ref.calc, key), atol=1e-12)
            assert f.calc.name == f"s{k}"
        assert sorted(conv._slots) == [f"a{k}" for k in range(8)]
    assert calls == [1, 1, 1]
    assert [n for c, n in pushes if c is conv] == [8, 8, 8]  # one call of all eight actors per batch


def test_pipeline_refuses_frames_it_cannot_fill() -> None:
    sk = axis_neuron_skeleton()
    with pytest.raises(SkeletonMismatchError, match="neither BVH values nor calc"):
        Pipeline().process(Frame.now("a", sk, 0, 0.0))
    with pytest.raises(SkeletonMismatchError, match="179 values, skeleton needs 180"):
        Pipeline().process(Frame.now("a", sk, 0, 0.0, values=np.zeros(179)))


async def test_freeze_gc_moves_the_startup_objects_out_of_the_collectors_reach() -> None:
    import gc

    gc.unfreeze()
    try:
        hub = Hub([GenSource(actor="g", rate=0, frames=20)], [CollectSink(queue=1000)])
        await run(hub)
        assert gc.get_freeze_count() == 0  # off by default: a library call leaves the collector alone
        hub = Hub([GenSource(actor="g", rate=0, frames=20)], [CollectSink(queue=1000)], freeze_gc=True)
        await run(hub)
        assert gc.get_freeze_count() > 1000
    finally:
        gc.unfreeze()
