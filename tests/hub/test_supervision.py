"""The hub supervises its sources: an unexpected fault restarts the source, bounded state, the others go on."""

from __future__ import annotations

import asyncio
import socket
from collections import Counter
from pathlib import Path

import msgpack
import numpy as np
import pytest
from _genplugin import CollectSink, GenSource
from _sockets import free_port
from _waiting import wait_until

import axisbridge.protocols.axis_neuron as an
from axisbridge.hub import hub as hub_module
from axisbridge.hub.hub import Hub
from axisbridge.model.skeleton import Skeleton
from axisbridge.model.states import SourceState
from axisbridge.protocols import payload
from axisbridge_plugins.sources.axis import AxisUdpSource


@pytest.fixture(autouse=True)
def quick_restarts(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(hub_module, "RESTART_MIN_S", 0.01)
    monkeypatch.setattr(hub_module, "RESTART_MAX_S", 0.04)


async def test_a_source_that_crashes_is_restarted_and_the_others_keep_publishing() -> None:
    crashing = GenSource(actor="crash", rate=400, crash_after=4)
    steady = GenSource(actor="steady", rate=400, frames=120)
    sink = CollectSink(queue=10000)
    hub = Hub([crashing, steady], [sink])
    running = asyncio.create_task(hub.run())
    await wait_until(lambda: steady.state == SourceState.FINISHED and crashing.passes >= 4, "restarts while the steady source runs")
    status = hub.status()
    hub.stop()
    await running
    restarts = status["source_stats"]["gen:crash"]["restarts"]
    assert restarts >= 3 and crashing.passes in (restarts, restarts + 1)  # the last pass may be under way
    assert status["sources"]["gen:crash"] in (SourceState.RESTARTING, SourceState.STREAMING)
    actors = Counter(p.frame.actor for p in sink.received if p.frame is not None)
    assert actors["steady"] == 120  # every frame of the other source
    assert actors["crash"] >= 4 * crashing.passes - 4  # every pass published its frames before it crashed
    frames = [p.frame.frame for p in sink.received if p.frame is not None and p.frame.actor == "crash"]
    assert frames == sorted(frames)


async def test_an_error_the_user_must_fix_is_not_retried() -> None:
    bad = GenSource(actor="bad", rate=0, fail_after=3)
    good = GenSource(actor="good", rate=200, frames=40)
    hub = Hub([bad, good], [CollectSink()])
    await hub.run()
    assert bad.state == SourceState.FAILED and bad.passes == 1 and hub.status()["source_stats"]["gen:bad"]["restarts"] == 0


class ManyActors(GenSource):
    """Every frame a new actor: what 20 000 distinct avatar indexes in one burst are to the hub."""

    async def frames(self):  # type: ignore[no-untyped-def]
        k = 0
        async for f in super().frames():
            f.actor = f"a{k}"
            k += 1
            yield f


async def test_the_actors_a_source_may_bring_are_capped() -> None:
    src = ManyActors(actor="many", rate=0, frames=500)
    sink = CollectSink(queue=10000)
    hub = Hub([src], [sink], max_actors=8)
    await hub.run()
    got = {p.frame.actor for p in sink.received if p.frame is not None}
    assert got == {f"a{k}" for k in range(8)} and src.counters["refused_actors"] == 492
    assert len(hub.status()["fps"]) == 8
    status_bytes = max(len(m.body) for p in sink.received if p.frame is None for m in p.messages)
    assert status_bytes < 4096


async def test_a_burst_of_20000_avatars_leaves_the_axis_source_and_the_hub_bounded() -> None:
    """One datagram burst naming 20 000 avatar indexes: at most max_avatars actors, a small status, nothing kept per avatar."""
    port = free_port(socket.SOCK_DGRAM)
    src = AxisUdpSource.from_uri(f"axis+udp://127.0.0.1:{port}?frame_time=1/120&queue=30000")
    sink = CollectSink(queue=100000)
    hub = Hub([src], [sink])
    running = asyncio.create_task(hub.run())
    await wait_until(lambda: src.bound is not None, "the UDP source to bind")
    values = [0.0] * 180
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for k in range(20000):
            tx.sendto(an.encode_bvh_binary(values, k, f"p{k}", 1), ("127.0.0.1", port))
            if k % 20 == 0:
                await asyncio.sleep(0.001)  # let the source read (the kernel drops what its buffer cannot hold)
        await wait_until(lambda: src.stats().get("refused_avatars", 0) >= 1000, "a good part of the burst to be read")
        status = hub.status()
    finally:
        tx.close()
        hub.stop()
        await running
    assert len(src._actors) == src.max_avatars == 32 and len(src._skeletons) <= 32 and len(src._counters) <= 32
    assert len(status["fps"]) <= 32
    body = payload.encode_status(
        0, 0, status["fps"], status["dropped"], status["sources"], {"sinks": status["sinks"], "source_stats": status["source_stats"]}
    )
    assert len(body) < 8192 and msgpack.unpackb(payload.finish(body, 0))["v"] == 1


async def test_a_restarted_suit_capture_goes_on_writing_its_file(tmp_path: Path) -> None:
    """hub+udp out=: an unexpected fault restarts the link, the capture file stays open and keeps every frame."""
    from mcap.reader import make_reader

    from axisbridge.protocols.suit_frame import encode_suit_frame
    from axisbridge_plugins.sources.suit_capture import SuitUdpCaptureSource

    out, port = tmp_path / "cap.mcap", free_port(socket.SOCK_DGRAM)
    src = SuitUdpCaptureSource("127.0.0.1", port, out=str(out))
    real = src.decoder.feed_datagram
    calls = {"n": 0}

    def flaky(data: bytes):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("a decoder's bug")
        return real(data)

    src.decoder.feed_datagram = flaky  # type: ignore[method-assign]
    hub = Hub([src], [])
    running = asyncio.create_task(hub.run())
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sent = 0
        for _ in range(200):
            tx.sendto(encode_suit_frame(0x03, sent % 256, 1, 2, b"x"), ("127.0.0.1", port))
            sent += 1
            await asyncio.sleep(0.005)
            (stats,) = hub.status()["source_stats"].values()
            if stats["restarts"] >= 1 and stats.get("recorded", 0) >= 10:
                break
        await wait_until(lambda: src.state == SourceState.STREAMING, "the capture to stream again")
        recorded = src.stats()["recorded"]
    finally:
        tx.close()
        hub.stop()
        await running
    (stats,) = hub.status()["source_stats"].values()
    assert stats["restarts"] == 1 and src.state == SourceState.FINISHED
    with open(out, "rb") as f:
        n = sum(1 for _ in make_reader(f).iter_messages())
    assert n == recorded >= 10  # one file, before and after the restart


def test_a_skeleton_that_changes_with_every_frame_leaves_the_pipeline_bounded() -> None:
    """An upstream whose skeleton differs in value in every message: converters are dropped once no actor is on them."""
    from axisbridge.hub.pipeline import Pipeline
    from axisbridge.model.frame import Frame
    from axisbridge.model.presets import axis_neuron_skeleton

    base = axis_neuron_skeleton()
    pipe = Pipeline()
    values = np.zeros(base.n_channels)
    values[1] = 90.0
    for i in range(300):
        offsets = base.offsets.copy()
        offsets[3, 1] += 0.001 * (i + 1)  # a new skeleton by value every frame
        sk = Skeleton(base.joints, base.parents, offsets, base.channels, base.end_sites, "churn")
        assert pipe.process_many([Frame("a", sk, i, i / 120, 0, values.copy(), frame_time=1 / 120)]) == [None]
    assert len(pipe._calc) == 1 and len(pipe._members) == 1 and len(pipe._canon) == 1
    assert pipe.breaks.get("skeleton", 0) == 299
