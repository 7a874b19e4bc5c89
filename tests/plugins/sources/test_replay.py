"""Replay source, pacing, and the end-to-end paths through the real hub:
replay -> Hub -> ZmqSink -> plain pyzmq SUB; record -> replay byte-identical;
a late subscriber gets a skeleton within a second."""

from __future__ import annotations

import asyncio
import os
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest
import zmq
import zmq.asyncio
from _genplugin import CollectSink
from _sockets import free_port

import axisbridge as ab
from axisbridge.errors import ConfigError, RecordingError
from axisbridge.formats.mcap import RecordingReader
from axisbridge.hub.hub import Hub
from axisbridge.model.frame import Frame
from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.plugin.base import Source
from axisbridge.plugin.pacing import Pacer
from axisbridge.protocols import payload as pl
from axisbridge.take import Take
from axisbridge_plugins.sinks.record import RecordSink
from axisbridge_plugins.sinks.zmq import ZmqSink
from axisbridge_plugins.sources.replay import ReplaySource

FT = 1 / 120


def make_take(frames: int = 120, seed: int = 0) -> Take:
    sk = axis_neuron_skeleton()
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None] * FT
    motion = 20 * np.sin(2 * np.pi * (0.5 + rng.uniform(0, 1, sk.n_channels)) * t + rng.uniform(0, 6, sk.n_channels))
    motion[:, 0:3] = [0.0, 95.0, 0.0] + np.concatenate([t * 100, 0 * t, 0 * t], axis=1)
    return Take(sk, np.round(motion, 4), FT, "walk")


@pytest.fixture
def bvh_file(tmp_path: Path) -> Path:
    path = tmp_path / "walk.bvh"
    ab.save(make_take(), str(path))
    return path


async def collect(source: Source, limit: int | None = None) -> list[Frame]:
    out: list[Frame] = []
    async for f in source.frames():
        out.append(f)
        if limit is not None and len(out) >= limit:
            break
    return out


# ------------------------------------------------------------------ pacing
async def test_pacer_uses_absolute_deadlines() -> None:
    p = Pacer(speed=2.0)
    p.start(100.0)
    assert p.deadline(0.0) == 100.0 and p.deadline(1.0) == 100.5
    p.start()
    t0 = p.t0
    assert t0 is not None
    for i in range(1, 6):
        late = await p.wait(i * 0.01)
        assert Pacer.now() >= t0 + i * 0.005 and late >= 0.0
    with pytest.raises(ValueError, match="speed"):
        Pacer(0)


async def test_pacer_reanchors_after_a_stall() -> None:
    p = Pacer(max_lag=0.1)
    p.start(Pacer.now() - 10.0)  # ten seconds behind
    assert await p.wait(0.0) > 9.0 and p.resyncs == 1
    before = Pacer.now()
    await p.wait(0.05)  # due 50 ms after the re-anchor, not in a burst
    assert Pacer.now() - before >= 0.045


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="timerfd is Linux's")
async def test_pacer_wakes_by_a_monotonic_timerfd_never_before_the_deadline_and_releases_it() -> None:
    """The timer is on CLOCK_MONOTONIC: on another clock (CLOCK_REALTIME) every deadline would be long past, so early."""
    before = _open_fds()
    p = Pacer()
    p.start()
    assert p.t0 is not None
    for i in range(1, 41):
        await p.wait(i * 0.002)
        assert Pacer.now() >= p.t0 + i * 0.002
    assert p._timer is not None and p._timer.fd >= 0  # the timerfd path, not asyncio.sleep
    assert _open_fds() == before + 1
    p.close()
    assert _open_fds() == before and p._timer is None
    await p.wait(0.1)  # still works after close(): a new timer
    p.close()


async def test_a_replay_through_the_hub_leaves_no_timer_open(bvh_file: Path) -> None:
    before = _open_fds()
    sink = CollectSink()
    await Hub([ReplaySource(str(bvh_file), speed=20.0), ReplaySource(str(bvh_file), speed=20.0, loop=True)], [sink]).run(0.5)
    assert sink.received and _open_fds() == before


# ------------------------------------------------------------- file sources
async def test_bvh_replay_frames_equal_the_file(bvh_file: Path) -> None:
    take = ab.load(str(bvh_file))
    src = ReplaySource.from_uri(f"replay:{bvh_file}?speed=50")
    frames = await collect(src)
    assert len(frames) == take.n_frames
    assert [f.frame for f in frames] == list(range(take.n_frames))
    np.testing.assert_array_equal(np.stack([f.values for f in frames]), take.motion)
    assert all(f.calc is None and f.actor == "walk" for f in frames)
    assert len({id(f.skeleton) for f in frames}) == 1
    np.testing.assert_allclose([f.t for f in frames], take.times)
    assert src.state == "finished"


async def test_bvh_replay_is_paced(bvh_file: Path) -> None:
    src = ReplaySource(str(bvh_file), speed=4.0)
    t0 = time.monotonic()
    frames = await collect(src)
    elapsed = time.monotonic() - t0
    assert elapsed >= (len(frames) - 1) * FT / 4 * 0.98  # never early; lateness is not asserted


async def test_loop_keeps_t_monotonic_and_restarts_frame(bvh_file: Path) -> None:
    src = ReplaySource(str(bvh_file), speed=100.0, loop=True, start=0.5, actor="bob")
    frames = await collect(src, limit=200)
    idx = [f.frame for f in frames]
    assert idx[0] == 60 and idx[59] == 119 and idx[60] == 60
    t = np.array([f.t for f in frames])
    assert np.all(np.diff(t) > 0)
    np.testing.assert_allclose(np.diff(t), FT, atol=1e-9)
    assert frames[0].actor == "bob" and src.passes >= 2


async def test_calc_replay_carries_calc(tmp_path: Path) -> None:
    take = make_take(30)
    path = tmp_path / "walk.calc"
    ab.save(take, str(path))
    src = ReplaySource(str(path), speed=100.0, frame_time=0.01)
    frames = await collect(src)
    assert len(frames) == 30 and all(f.values is None and f.calc is not None for f in frames)
    assert frames[0].calc.n_bones in (21, 59) and frames[1].t == pytest.approx(0.01)
    assert frames[0].skeleton.joints == take.skeleton.joints


@pytest.mark.parametrize(
    "uri, key",
    [
        ("replay:/no/such/file.bvh", "path"),
        ("replay:notes.txt", "path"),
        ("replay:x.bvh?speed=fast", "speed"),
        ("replay:x.bvh?bogus=1", "bogus"),
    ],
)
def test_bad_replay_options(uri: str, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        ReplaySource.from_uri(uri)
    assert err.value.key == key


async def test_a_start_past_the_end_of_a_file_is_an_error(bvh_file: Path) -> None:
    with pytest.raises(ConfigError) as err:
        await collect(ReplaySource.from_uri(f"replay:{bvh_file}?start=5"))  # the take lasts 1 s
    assert err.value.key == "start" and "past the end" in str(err.value)


async def test_a_file_without_frames_is_an_error(tmp_path: Path) -> None:
    empty = tmp_path / "empty.bvh"
    ab.save(Take(axis_neuron_skeleton(), np.zeros((0, axis_neuron_skeleton().n_channels)), FT, "empty"), str(empty))
    with pytest.raises(ConfigError, match="holds no frames to replay"):
        await collect(ReplaySource(str(empty)))


async def test_a_recording_with_nothing_to_replay_is_an_error(bvh_file: Path, tmp_path: Path) -> None:
    rec = tmp_path / "session.mcap"
    await asyncio.wait_for(Hub([ReplaySource(str(bvh_file), speed=8.0)], [RecordSink(str(rec))]).run(), 60)
    assert len(await collect(ReplaySource(str(rec), speed=50.0))) == make_take().n_frames
    for source, expected in (
        (ReplaySource(str(rec), actor="nobody"), "actor 'nobody'"),
        (ReplaySource(str(rec), start=5.0), "from 5 s on"),
    ):
        with pytest.raises(RecordingError) as err:
            await collect(source)
        assert expected in str(err.value) and str(rec) in str(err.value)


# ------------------------------------------------------------- through the hub
class GatedSource(Source):
    """Test harness: holds a real source back until the subscriber is connected."""

    def __init__(self, inner: Source, gate: asyncio.Event) -> None:
        super().__init__()
        self.inner, self.gate, self.name = inner, gate, inner.name

    async def frames(self) -> AsyncIterator[Frame]:
        await self.gate.wait()
        async for f in self.inner.frames():
            yield f


async def _run_hub_with_subscriber(source: Source, port: int, until: int, duration: float = 60.0) -> list[tuple[str, bytes]]:
    """Run source -> Hub -> ZmqSink(port); a plain SUB gathers messages until ``until`` whole frames (bvh + calc) arrived."""
    gate = asyncio.Event()
    ctx = zmq.asyncio.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.setsockopt(zmq.RCVHWM, 0)
    sub.connect(f"tcp://127.0.0.1:{port}")
    got: list[tuple[str, bytes]] = []
    hub = Hub([GatedSource(source, gate)], [ZmqSink(port=port, hwm=100000)], status_interval=0.05)

    async def listen() -> None:
        bvh = 0
        while bvh < until:
            topic, payload = await sub.recv_multipart()
            if topic == b"status":
                gate.set()  # the subscription is live: let the frames flow
                continue
            got.append((topic.decode(), payload))
            bvh += topic.startswith(b"calc/")  # calc is the last message of a frame
        hub.stop()

    task = asyncio.create_task(listen())
    try:
        await hub.run(duration)
        await asyncio.wait_for(task, 5)
    finally:
        task.cancel()
        sub.close(0)
        ctx.term()
    return got


async def test_replay_through_hub_to_subscriber(bvh_file: Path) -> None:
    take = ab.load(str(bvh_file))
    got = await _run_hub_with_subscriber(ReplaySource(str(bvh_file), speed=8.0), free_port(), until=take.n_frames)
    bvh = [pl.decode(p) for t, p in got if t == "bvh/walk"]
    assert [d["frame"] for d in bvh] == list(range(take.n_frames))
    assert [d["seq"] for d in bvh] == list(range(take.n_frames))
    np.testing.assert_array_equal(np.stack([d["values"] for d in bvh]), take.motion.astype(np.float32))
    first = got[0]
    assert first[0] == "skeleton/walk"  # the skeleton comes first
    info = pl.skeleton_from_payload(pl.decode(first[1]))
    assert info.skeleton == take.skeleton
    calc = [pl.decode(p) for t, p in got if t == "calc/walk"]
    assert len(calc) == take.n_frames and calc[0]["Q"].shape[1] == 4
    for d in bvh:
        assert d["pub_ns"] >= d["stamp_ns"]


async def test_record_then_replay_is_byte_identical(bvh_file: Path, tmp_path: Path) -> None:
    rec = tmp_path / "session.mcap"
    hub = Hub([ReplaySource(str(bvh_file), speed=8.0)], [RecordSink(str(rec))], status_interval=0.1)
    await asyncio.wait_for(hub.run(), 60)  # stops by itself when the file ends
    recorded = {}
    for topic, payload, log_time in RecordingReader(rec):
        d = pl.decode(payload)
        assert log_time == d["stamp_ns"]
        if topic.startswith(("bvh/", "calc/", "skeleton/")):  # status is the replaying hub's own
            recorded[(topic, d["seq"])] = pl.body_of(payload)
    n = make_take().n_frames
    skeletons = sum(1 for topic, _seq in recorded if topic.startswith("skeleton/"))
    assert len(recorded) == 2 * n + skeletons and skeletons >= 2  # at the start and once a second of the take's time

    got = await _run_hub_with_subscriber(ReplaySource(str(rec), speed=8.0), free_port(), until=n)
    replayed = {(t, pl.decode(p)["seq"]): pl.body_of(p) for t, p in got if t.startswith(("bvh/", "calc/", "skeleton/"))}
    assert replayed.keys() == recorded.keys()
    for key, body in recorded.items():
        assert replayed[key] == body, key
    sk = [pl.skeleton_from_payload(pl.decode(p)) for t, p in got if t == "skeleton/walk"]
    assert sk and sk[0].skeleton == ab.load(str(bvh_file)).skeleton


async def test_recording_replays_with_its_own_timing(bvh_file: Path, tmp_path: Path) -> None:
    rec = tmp_path / "s.mcap"
    await asyncio.wait_for(Hub([ReplaySource(str(bvh_file), speed=2.0)], [RecordSink(str(rec))]).run(), 60)
    logs = sorted({m.log_time_ns for m in RecordingReader(rec) if m.topic.startswith("bvh/")})
    t0 = time.monotonic()
    frames = await collect(ReplaySource(str(rec), speed=4.0))
    elapsed = time.monotonic() - t0
    assert len(frames) == len(logs)
    assert [f.stamp_ns for f in frames] == logs and all(f.values is not None and f.calc is not None for f in frames)
    assert elapsed >= (logs[-1] - logs[0]) * 1e-9 / 4 * 0.98


async def test_late_subscriber_gets_a_skeleton_within_a_second(bvh_file: Path) -> None:
    port = free_port()
    hub = Hub([ReplaySource(str(bvh_file), loop=True)], [ZmqSink(port=port)])
    run = asyncio.create_task(hub.run(20))
    ctx = zmq.asyncio.Context()
    sub = ctx.socket(zmq.SUB)
    try:
        await asyncio.sleep(0.3)  # the hub has been publishing for a while
        sub.setsockopt(zmq.SUBSCRIBE, b"bvh/")
        sub.setsockopt(zmq.SUBSCRIBE, b"skeleton/")
        sub.connect(f"tcp://127.0.0.1:{port}")
        bvh_t: list[float] = []  # the timeline (s) of the bvh frames that came before the first skeleton
        while True:
            assert await sub.poll(5000), "nothing received"
            topic, payload = await sub.recv_multipart()
            d = pl.decode(payload)
            if topic.startswith(b"bvh/"):
                bvh_t.append(d["t"])
            if topic.startswith(b"skeleton/"):
                info = pl.skeleton_from_payload(d)
                assert info.skeleton.n_joints == 59
                break
        assert not bvh_t or d["t"] - bvh_t[0] <= 1.0 + 1.5 / 120  # within a second of the stream's own timeline
    finally:
        hub.stop()
        await asyncio.wait_for(run, 10)
        sub.close(0)
        ctx.term()


async def test_subscriber_that_never_reads_does_not_slow_another(bvh_file: Path) -> None:
    port = free_port()
    hub = Hub([ReplaySource(str(bvh_file), loop=True, speed=4.0)], [ZmqSink(port=port)])
    run = asyncio.create_task(hub.run(60))
    ctx = zmq.asyncio.Context()
    stalled = ctx.socket(zmq.SUB)
    stalled.setsockopt(zmq.RCVHWM, 4)
    stalled.setsockopt(zmq.RCVBUF, 4096)
    stalled.setsockopt(zmq.SUBSCRIBE, b"")
    stalled.connect(f"tcp://127.0.0.1:{port}")  # connected, subscribed, never read
    reader = ctx.socket(zmq.SUB)
    reader.setsockopt(zmq.SUBSCRIBE, b"bvh/")
    reader.connect(f"tcp://127.0.0.1:{port}")
    try:
        seqs: list[int] = []
        while len(seqs) < 1200:  # 1200 frames x 2 topics (~3 MB) is more than the stalled one can buffer
            assert await reader.poll(5000), "the reader starved"
            seqs.append(pl.decode((await reader.recv_multipart())[1])["seq"])
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "the reading subscriber lost frames"
        st = hub.status()
        assert st["sources"] and st["dropped"][f"zmq+tcp://127.0.0.1:{port}"] == 0
    finally:
        hub.stop()
        await asyncio.wait_for(run, 10)
        stalled.close(0)
        reader.close(0)
        ctx.term()


def test_aligned_start_puts_pacers_of_one_period_on_one_grid() -> None:
    from axisbridge.plugin.pacing import aligned_start

    period = 0.0123456
    a = aligned_start(period, now=1000.0)
    assert a == 1000.0  # the first call anchors the grid
    for now in (1000.001, 1000.0123456, 1001.5, 1234.56789):
        t = aligned_start(period, now=now)
        assert now - 1e-9 <= t < now + period
        k = (t - 1000.0) / period
        assert abs(k - round(k)) < 1e-6
    assert aligned_start(0.0, now=5.0) == 5.0


async def test_replays_started_apart_wake_together(tmp_path: Path) -> None:
    """A replay started mid-way through another of the same rate ticks on the first one's deadlines."""
    path = tmp_path / "walk.bvh"
    ab.save(make_take(frames=12), str(path))
    speed = 0.125  # 15 frames/s: 66.7 ms apart, so a start 10 ms off the grid is unmistakable
    stamps: dict[str, list[int]] = {"a": [], "b": []}
    started = asyncio.Event()

    async def run(actor: str) -> None:
        if actor == "b":
            await started.wait()
            await asyncio.sleep(0.010)
        src = ReplaySource(str(path), actor=actor, speed=speed)
        async for f in src.frames():
            stamps[actor].append(f.stamp_ns)
            if len(stamps[actor]) == 2:
                started.set()

    await asyncio.gather(run("a"), run("b"))
    assert len(stamps["a"]) == len(stamps["b"]) == 12
    a = np.array(stamps["a"])
    gaps = [int(np.min(np.abs(a - t))) for t in stamps["b"][:8]]  # b's frames that overlap a's in time
    # off the grid, each of b's frames would come 10 ms or more away from every frame of a
    assert float(np.median(gaps)) < 3e6, gaps
