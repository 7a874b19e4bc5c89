"""ZeroMQ sink and source with real sockets on loopback (no mocks)."""

from __future__ import annotations

import asyncio
import gc
import subprocess
import sys
import time
import warnings
from collections.abc import Awaitable, Callable

import numpy as np
import pytest
import zmq
import zmq.asyncio
from _paths import ROOT
from _sockets import free_port
from _waiting import wait_until

from axisbridge.cli.listen import QUIET_S
from axisbridge.errors import ConfigError
from axisbridge.model.calc import CalcData
from axisbridge.model.frame import Frame
from axisbridge.model.messages import Message, Publication
from axisbridge.model.presets import CALC_BONES_21, axis_neuron_skeleton
from axisbridge.protocols import payload as pl
from axisbridge_plugins.sinks.zmq import ZmqSink
from axisbridge_plugins.sources.zmq import ZmqSource

SKEL = axis_neuron_skeleton(name="alice")


def make_frame(i: int, actor: str = "alice") -> Frame:
    rng = np.random.default_rng(i)
    q = rng.normal(size=(1, 21, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    calc = CalcData(
        CALC_BONES_21,
        rng.normal(size=(1, 21, 3)),
        rng.normal(size=(1, 21, 3)),
        q,
        rng.normal(size=(1, 21, 3)),
        rng.normal(size=(1, 21, 3)),
        [[1.0, 0.0]],
        1 / 120,
    )
    return Frame(actor, SKEL, i, i / 120, time.time_ns(), rng.uniform(-90, 90, SKEL.n_channels), calc)


def publication(i: int, actor: str = "alice", skeleton: bool = False) -> Publication:
    f = make_frame(i, actor)
    msgs = []
    if skeleton:
        msgs.append(
            Message(
                f"skeleton/{actor}", pl.encode_skeleton(actor, SKEL, CALC_BONES_21, i, i, f.t, f.stamp_ns, frame_time=1 / 120), f.stamp_ns
            )
        )
    msgs.append(Message(f"bvh/{actor}", pl.encode_bvh(f, i), f.stamp_ns))
    msgs.append(Message(f"calc/{actor}", pl.encode_calc(f, i), f.stamp_ns))
    return Publication(msgs, f)


async def subscribed(sink: ZmqSink, sub: zmq.asyncio.Socket, probe: Callable[[], Awaitable[None]]) -> None:
    """Beat the slow-joiner: publish probes until the subscriber sees one, then drain."""
    for _ in range(500):
        await probe()
        if await sub.poll(20):
            while await sub.poll(50):
                await sub.recv_multipart()
            return
    raise AssertionError("subscriber never received a probe")


@pytest.fixture
async def sink() -> ZmqSink:
    s = ZmqSink.from_uri("zmq+tcp://127.0.0.1:0?hwm=256")
    assert isinstance(s, ZmqSink)
    await s.start()
    yield s
    await s.stop()


async def test_subscriber_gets_finished_payloads(sink: ZmqSink) -> None:
    ctx = zmq.asyncio.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.connect(sink.endpoint)
    try:
        await wait_until(lambda: sink.stats()["subscribers"] == 1, "the monitor to count the subscriber")
        await subscribed(sink, sub, lambda: sink.publish(Publication([Message("status", pl.encode_status(0, 1, {}, {}, {}), 1)])))
        pubs = [publication(i, skeleton=(i == 0)) for i in range(50)]
        before = time.time_ns()
        for p in pubs:
            await sink.publish(p)
        expected = [(m.topic, m.body) for p in pubs for m in p.messages]
        got = []
        while len(got) < len(expected):
            assert await sub.poll(5000), f"only {len(got)} of {len(expected)} messages arrived"
            got.append(await sub.recv_multipart())
        assert [(t.decode(), pl.body_of(p)) for t, p in got] == expected
        pub_ns = [pl.decode(p)["pub_ns"] for _, p in got]
        assert all(before <= x <= time.time_ns() for x in pub_ns) and pub_ns == sorted(pub_ns)
        assert sink.stats()["sent"] >= len(expected) and sink.stats()["dropped"] == 0
    finally:
        sub.close(0)
        ctx.term()
    await wait_until(lambda: sink.stats()["subscribers"] == 0, "the monitor to see the disconnect")


async def test_topic_kinds_option() -> None:
    s = ZmqSink(port=0, topics=["bvh"])
    await s.start()
    ctx = zmq.asyncio.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.connect(s.endpoint)
    try:
        await subscribed(s, sub, lambda: s.publish(publication(0)))
        for i in range(5):
            await s.publish(publication(i, skeleton=True))
        topics = []
        while await sub.poll(300):
            topics.append((await sub.recv_multipart())[0])
        assert topics == [b"bvh/alice"] * 5
    finally:
        sub.close(0)
        ctx.term()
        await s.stop()
    with pytest.raises(ConfigError, match="topic kind"):
        ZmqSink(topics=["bogus"])


async def test_stalled_subscriber_drops_its_own_frames_only(sink: ZmqSink) -> None:
    ctx = zmq.asyncio.Context()
    stalled = ctx.socket(zmq.SUB)
    stalled.setsockopt(zmq.RCVHWM, 16)
    stalled.setsockopt(zmq.RCVBUF, 4096)
    stalled.setsockopt(zmq.SUBSCRIBE, b"")
    stalled.connect(sink.endpoint)
    reader = ctx.socket(zmq.SUB)
    reader.setsockopt(zmq.SUBSCRIBE, b"bvh/")
    reader.connect(sink.endpoint)
    try:
        await subscribed(sink, reader, lambda: sink.publish(publication(0)))
        while await stalled.poll(100):  # empty the probes, then never read again
            await stalled.recv_multipart()
        n = 4000
        body = publication(1)
        seqs: list[int] = []

        async def read() -> None:
            while len(seqs) < n:
                if not await reader.poll(10_000):
                    return
                seqs.append(pl.decode((await reader.recv_multipart())[1])["seq"])

        task = asyncio.create_task(read())
        for i in range(n):
            await sink.publish(Publication([Message("bvh/alice", pl.encode_bvh(body.frame, i), 0)] + body.messages[1:], body.frame))
            if i % 50 == 49:
                await wait_until(lambda i=i: len(seqs) >= i - 40, f"the reader to reach {i - 40}")
        await asyncio.wait_for(task, 30)
        assert seqs == list(range(n)), "the reading subscriber lost frames"
        stalled_got = 0
        while await stalled.poll(200):
            await stalled.recv_multipart()
            stalled_got += 1
        assert stalled_got < 2 * n, "the stalled subscriber should have dropped its own frames"
    finally:
        stalled.close(0)
        reader.close(0)
        ctx.term()


async def test_bind_conflict_is_a_config_error(sink: ZmqSink) -> None:
    other = ZmqSink(host="127.0.0.1", port=sink.port)
    with pytest.raises(ConfigError, match=f"cannot bind tcp://127.0.0.1:{sink.port}"):
        await other.start()


def test_the_default_port_is_the_contracts_7100() -> None:
    # CONTRACT: published on ZeroMQ tcp://127.0.0.1:7100 unless a port is given
    from axisbridge.plugin.registry import from_table

    assert ZmqSink().port == 7100
    assert ZmqSink.from_uri("zmq+tcp://127.0.0.1").port == 7100
    sink = from_table("sink", {"type": "zmq+tcp"}, "sinks[0]")
    assert isinstance(sink, ZmqSink) and (sink.host, sink.port) == ("127.0.0.1", 7100)


def test_uri_options() -> None:
    s = ZmqSink.from_uri("zmq+tcp://*:7200?hwm=8")
    assert isinstance(s, ZmqSink) and (s.host, s.port, s.hwm) == ("0.0.0.0", 7200, 8)
    with pytest.raises(ConfigError, match="hwm"):
        ZmqSink.from_uri("zmq+tcp://127.0.0.1:7200?hwm=lots")
    src = ZmqSource.from_uri("zmq+tcp://127.0.0.1:7300?actors=a,b")
    assert isinstance(src, ZmqSource) and src.actors == ["a", "b"] and src.port == 7300


async def test_source_rebuilds_upstream_frames(sink: ZmqSink) -> None:
    source = ZmqSource(port=sink.port)
    got: list[Frame] = []

    async def consume() -> None:
        async for f in source.frames():
            got.append(f)

    task = asyncio.create_task(consume())
    try:
        sent: list[Publication] = []
        i = 0
        # the source sees frames only after a skeleton; the hub sends one each second, here every 20 frames
        while len(got) < 30:
            p = publication(i, skeleton=(i % 20 == 0))
            sent.append(p)
            await sink.publish(p)
            i += 1
            await asyncio.sleep(0.005)
            assert i < 2000, "no frames came through"
        by_frame = {p.frame.frame: p.frame for p in sent}
        for f in got[1:]:  # the very first frame may come without its calc half
            src = by_frame[f.frame]
            assert f.actor == "alice" and f.t == src.t and f.skeleton == SKEL
            np.testing.assert_array_equal(f.values, src.values.astype(np.float32))
            assert f.calc is not None and f.calc.bones == CALC_BONES_21
            np.testing.assert_array_equal(f.calc.Q, src.calc.Q.astype(np.float32))
        assert len({id(f.skeleton) for f in got}) == 1, "an unchanged skeleton must stay the same object"
        assert source.state == "streaming" and source.stats()["messages"] > 0
        assert all(b.frame > a.frame for a, b in zip(got, got[1:]))
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        await source.close()


async def test_source_skips_garbage_and_counts_gaps() -> None:
    ctx = zmq.asyncio.Context()
    pub = ctx.socket(zmq.PUB)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    source = ZmqSource(port=port)
    got: list[Frame] = []

    async def consume() -> None:
        async for f in source.frames():
            got.append(f)

    task = asyncio.create_task(consume())
    try:
        sk = pl.finish(pl.encode_skeleton("bob", SKEL, CALC_BONES_21, 0, 0, 0.0, 1), 1)
        i = 0
        while len(got) < 3:
            pub.send_multipart([b"skeleton/bob", sk])
            pub.send_multipart([b"bvh/bob", b"\xc1 not msgpack"])
            pub.send_multipart([b"bvh/bob", b"x", b"three frames"])
            f = make_frame(i, "bob")
            pub.send_multipart([b"bvh/bob", pl.finish(pl.encode_bvh(f, i * 3), 0)])  # seq jumps by 3: 2 lost each time
            i += 1
            await asyncio.sleep(0.02)
            assert i < 500
        st = source.stats()
        assert st["bad_messages"] >= 2 and st["seq_gaps"] >= 2
        assert got[-1].calc is None and got[-1].values is not None  # upstream sends no calc: bvh-only frames
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        await source.close()
        pub.close(0)
        ctx.term()


# ------------------------------------------------------------------ listen
async def _run_listen(sink: ZmqSink, *args: str) -> tuple[int, str, str]:
    import sys

    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "axisbridge",
        "listen",
        sink.endpoint,
        *args,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    i = 0
    while proc.returncode is None and i < 3000:  # publish until the listener has had enough
        await sink.publish(publication(i, skeleton=(i % 10 == 0)))
        i += 1
        try:
            await asyncio.wait_for(proc.wait(), 0.01)
        except TimeoutError:
            pass
    out, err = await asyncio.wait_for(proc.communicate(), 30)
    return proc.returncode or 0, out.decode(), err.decode()


async def test_listen_prints_json_lines(sink: ZmqSink) -> None:
    import json

    rc, out, err = await _run_listen(sink, "--topic", "bvh/", "--topic", "skeleton/", "--count", "12", "--json")
    assert rc == 0, err
    lines = [json.loads(line) for line in out.splitlines()]
    assert len(lines) == 12 and {d["topic"] for d in lines} <= {"bvh/alice", "skeleton/alice"}
    bvh = [d for d in lines if d["topic"] == "bvh/alice"]
    src = make_frame(bvh[0]["frame"])
    np.testing.assert_array_equal(np.float32(bvh[0]["values"]), src.values.astype(np.float32))
    assert all(d["pub_ns"] >= d["stamp_ns"] for d in lines)


async def test_listen_summary_lines(sink: ZmqSink) -> None:
    rc, out, err = await _run_listen(sink, "--count", "30")
    assert rc == 0, err
    lines = out.splitlines()
    assert len(lines) == 30
    calc = next(line for line in lines if line.startswith("calc/alice "))
    assert "bones=21" in calc and " hub=" in calc and " wire=" in calc
    skel = next(line for line in lines if line.startswith("skeleton/alice "))
    assert "joints=59" in skel and "channels=180" in skel and "order=YXZ" in skel
    bvh = next(line for line in lines if line.startswith("bvh/alice "))
    assert "values=180" in bvh


def test_listen_bad_arguments() -> None:
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "axisbridge", "listen", "--count", "0"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "must be at least 1" in r.stderr and "Traceback" not in r.stderr


async def test_protocol_doc_example_subscriber_runs(sink: ZmqSink) -> None:
    """The Python subscriber in docs/protocol.md decodes real payloads (run for a bounded number of messages)."""
    import re
    import sys

    doc = (ROOT / "docs" / "protocol.md").read_text()
    code = re.search(r"```python\n(.*?)```", doc, re.S)
    assert code is not None
    src = code.group(1).replace("tcp://127.0.0.1:7100", sink.endpoint).replace("while True:", "for _ in range(60):")
    proc = await asyncio.create_subprocess_exec(sys.executable, "-c", src, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    i = 0
    while proc.returncode is None and i < 5000:
        await sink.publish(publication(i, skeleton=(i % 5 == 0)))
        i += 1
        try:
            await asyncio.wait_for(proc.wait(), 0.005)
        except TimeoutError:
            pass
    out, err = await asyncio.wait_for(proc.communicate(), 30)
    assert proc.returncode == 0, err.decode()
    lines = out.decode().splitlines()
    assert lines and all(line.startswith("alice ") and "Hips.Xposition" in line and line.endswith(" ms") for line in lines)


async def test_a_sink_stopped_right_after_start_closes_every_socket() -> None:
    """The monitor task has not run a step yet: stop() still closes its socket, so the context's term() returns."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ResourceWarning)
        for _ in range(3):
            sink = ZmqSink(port=0)
            await sink.start()
            await sink.stop()  # in this task: the monitor task has not run a step yet
        del sink
        gc.collect()
    assert not [w for w in caught if "Unclosed socket" in str(w.message)]


def _zmq_io_threads() -> dict[str, int]:
    """ZeroMQ I/O threads of this process: thread id -> scheduling policy."""
    import os

    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                stat = f.read()
        except OSError:
            continue
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        if name.startswith("ZMQbg/IO"):
            out[tid] = int(stat[stat.rindex(")") + 2 :].split()[38])  # field 41: policy
    return out


@pytest.mark.skipif(not hasattr(__import__("os"), "SCHED_OTHER"), reason="Linux scheduling policy")
async def test_sink_io_thread_keeps_the_normal_policy_so_a_send_wakes_it_at_once() -> None:
    """Under SCHED_BATCH the I/O thread waited for a free core behind the hub's own work (benchmarks/bench_latency.py)."""
    import os

    before = set(_zmq_io_threads())
    sink = ZmqSink(port=0)
    await sink.start()
    try:
        deadline = time.monotonic() + 2.0
        while True:  # libzmq starts its I/O thread from the context: give it a moment
            new = {tid: policy for tid, policy in _zmq_io_threads().items() if tid not in before}
            if new or time.monotonic() > deadline:
                break
            await asyncio.sleep(0.01)
        assert new and all(policy == os.SCHED_OTHER for policy in new.values()), new
    finally:
        await sink.stop()


def test_listen_says_what_it_waits_on_when_nothing_comes_and_what_it_received() -> None:
    port = free_port()
    r = subprocess.run(
        [sys.executable, "-m", "axisbridge", "listen", f"127.0.0.1:{port}", "--topic", "bvh/", "--duration", str(QUIET_S + 1.5)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0 and r.stdout == "", r.stderr
    lines = r.stderr.splitlines()
    assert lines[0] == f"axisbridge listen: waiting on tcp://127.0.0.1:{port} (bvh/; Ctrl-C stops)"
    assert lines[1].startswith(f"axisbridge listen: nothing received from tcp://127.0.0.1:{port} in {QUIET_S:g} s")
    assert lines[2:] == ["axisbridge listen: received 0 messages"]


async def test_listen_at_exit_counts_what_it_received_per_topic_kind(sink: ZmqSink) -> None:
    rc, out, err = await _run_listen(sink, "--topic", "bvh/", "--topic", "skeleton/", "--count", "12")
    assert rc == 0, err
    lines = out.splitlines()
    counts = {k: sum(line.startswith(k + "/") for line in lines) for k in ("bvh", "skeleton")}
    said = ", ".join(f"{k} {n}" for k, n in sorted(counts.items()) if n)
    assert err.splitlines()[-1] == f"axisbridge listen: received 12 messages ({said})" and "nothing received" not in err
