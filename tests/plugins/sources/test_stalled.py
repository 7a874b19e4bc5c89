"""A dead upstream is noticed: ``axis+tcp`` and ``zmq+tcp`` sources against real loopback sockets.

The upstreams are real: asyncio TCP servers that accept and then send nothing, or
send a few packets and fall silent with the socket left open; a ZeroMQ PUB that
stops publishing; a ZeroMQ PUB in a child process frozen with SIGSTOP (its
kernel keeps the TCP link up, its ZeroMQ answers no heartbeat). The tests wait
for states and counts, never for durations.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Callable

import numpy as np
from _sockets import tcp_server
from _waiting import wait_until

from axisbridge.model.frame import Frame
from axisbridge.model.messages import Message, Publication
from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.model.states import SourceState
from axisbridge.protocols import axis_neuron as an
from axisbridge.protocols import payload as pl
from axisbridge_plugins.sinks.zmq import ZmqSink
from axisbridge_plugins.sources.axis import KEEPALIVE_IDLE_S, AxisTcpSource
from axisbridge_plugins.sources.zmq import ZmqSource

SKEL = axis_neuron_skeleton(name="up")


def _packet(frame_index: int) -> bytes:
    return an.encode_bvh_binary(np.zeros(180, dtype=np.float32), 0, "A", frame_index)


class _Upstream:
    """A TCP server standing in for Axis Neuron; each connection runs ``script(number, writer)`` then holds the socket open."""

    def __init__(self) -> None:
        self.connections = 0
        self.resume = asyncio.Event()  # set by the test: connections made from then on stream
        self.server: asyncio.AbstractServer | None = None
        self.port = 0

    async def __aenter__(self) -> _Upstream:
        self._stack = contextlib.AsyncExitStack()
        self.server, self.port = await self._stack.enter_async_context(tcp_server(self._handle))
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self._stack.aclose()

    async def script(self, number: int, writer: asyncio.StreamWriter) -> None:
        raise NotImplementedError

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        number = self.connections
        self.connections += 1
        try:
            await self.script(number, writer)
            await reader.read()  # silent, the socket open, until the client leaves
        except (ConnectionError, OSError):
            pass
        finally:
            writer.close()

    async def stream(self, number: int, writer: asyncio.StreamWriter) -> None:
        """Packets numbered 1000 * number + i every 10 ms, once :attr:`resume` is set, until the client leaves."""
        await self.resume.wait()
        for i in range(100_000):
            writer.write(_packet(1000 * number + i))
            await writer.drain()
            await asyncio.sleep(0.01)


class _NeverSends(_Upstream):
    async def script(self, number: int, writer: asyncio.StreamWriter) -> None:
        if self.resume.is_set():
            await self.stream(number, writer)


class _StopsMidStream(_Upstream):
    async def script(self, number: int, writer: asyncio.StreamWriter) -> None:
        if number == 0:
            writer.write(b"".join(_packet(i) for i in range(3)))
            await writer.drain()
        else:
            await self.stream(number, writer)


async def _consume(src: AxisTcpSource | ZmqSource, got: list[Frame]) -> None:
    async for frame in src.frames():
        got.append(frame)


@contextlib.asynccontextmanager
async def _running(src: AxisTcpSource | ZmqSource, got: list[Frame]) -> AsyncIterator[asyncio.Task[None]]:
    task = asyncio.create_task(_consume(src, got))
    try:
        yield task
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        await src.close()


# ---------------------------------------------------------------- axis+tcp
async def test_axis_upstream_that_accepts_and_never_sends_is_stalled_then_streams_when_data_resumes() -> None:
    got: list[Frame] = []
    async with _NeverSends() as up:
        src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{up.port}?idle=0.2&reconnect_min=0.05&reconnect_max=0.2&frame_time=1/120")
        assert isinstance(src, AxisTcpSource)
        async with _running(src, got) as task:
            await wait_until(lambda: src.state == SourceState.STALLED, "the silent connection to be stalled")
            assert src.counters["stalls"] >= 1 and got == []
            await wait_until(lambda: up.connections >= 2, "a reconnection after the stall")
            up.resume.set()
            await wait_until(lambda: len(got) >= 3, "frames once the upstream sends")
            assert src.state == SourceState.STREAMING and not task.done()
    stats = src.stats()
    assert stats["stalls"] >= 1 and stats["connects"] >= 2 and stats.get("disconnects", 0) == 0
    assert {f.frame // 1000 for f in got} <= set(range(1, up.connections)), "frames come from a later connection"


async def test_axis_upstream_that_stops_mid_stream_is_stalled_reconnected_and_streams_again() -> None:
    got: list[Frame] = []
    async with _StopsMidStream() as up:
        src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{up.port}?idle=0.2&reconnect_min=0.05&reconnect_max=0.2&frame_time=1/120")
        async with _running(src, got):
            await wait_until(lambda: len(got) == 3, "the first connection's three frames")
            await wait_until(lambda: src.state == SourceState.STALLED, "the connection gone silent to be stalled")
            assert src.counters["stalls"] == 1 and len(got) == 3
            up.resume.set()
            await wait_until(lambda: len(got) >= 6, "frames from the new connection")
            assert src.state == SourceState.STREAMING
    assert [f.frame for f in got[:3]] == [0, 1, 2]
    assert all(f.frame >= 1000 for f in got[3:])
    assert src.stats()["connects"] >= 2


async def test_axis_stalls_back_off_like_lost_connections() -> None:
    async with _NeverSends() as up:
        src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{up.port}?idle=0.05&reconnect_min=0.01&reconnect_max=0.04")
        async with _running(src, []):
            await wait_until(lambda: src.counters.get("stalls", 0) >= 4, "four stalls")
            assert src.retry_delay == 0.04  # 0.01 doubled per stall, capped
            assert src.state == SourceState.STALLED  # still: no frame came since


async def test_axis_idle_zero_never_stalls_a_silent_upstream() -> None:
    async with _NeverSends() as up:
        src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{up.port}?idle=0&reconnect_min=0.01")
        async with _running(src, []):
            await wait_until(lambda: src.state == SourceState.WAITING, "the connection")
            # a source with idle=0.05 on a second connection stalls several times meanwhile; this one must not
            other = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{up.port}?idle=0.05&reconnect_min=0.01")
            async with _running(other, []):
                await wait_until(lambda: other.counters.get("stalls", 0) >= 3, "the other source's stalls")
            assert src.state == SourceState.WAITING and "stalls" not in src.counters and src.counters["connects"] == 1


async def test_axis_connection_has_tcp_keepalive() -> None:
    async with _NeverSends() as up:
        src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{up.port}?idle=0")
        async with _running(src, []):
            await wait_until(lambda: src._writer is not None, "the connection")
            sock = src._writer.get_extra_info("socket")
            assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE) == 1
            if hasattr(socket, "TCP_KEEPIDLE"):
                assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_KEEPIDLE) == int(KEEPALIVE_IDLE_S)
            if hasattr(socket, "TCP_KEEPCNT"):
                assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_KEEPCNT) == 3


# ------------------------------------------------------------------ zmq+tcp
def _publication(i: int, skeleton: bool) -> Publication:
    f = Frame("up", SKEL, i, i / 100, time.time_ns(), np.zeros(SKEL.n_channels))
    msgs = []
    if skeleton:
        msgs.append(Message("skeleton/up", pl.encode_skeleton("up", SKEL, (), i, i, f.t, f.stamp_ns, frame_time=0.01), f.stamp_ns))
    msgs.append(Message("bvh/up", pl.encode_bvh(f, i), f.stamp_ns))
    return Publication(msgs, f)


async def _publish_until(sink: ZmqSink, start: int, cond: Callable[[], bool]) -> int:
    """Publish frames start, start + 1, ... (a skeleton every 10) every 5 ms until ``cond()``; returns the next index."""
    i = start
    while not cond():
        await sink.publish(_publication(i, skeleton=(i - start) % 10 == 0))
        i += 1
        await asyncio.sleep(0.005)
        assert i - start < 4000, "the subscriber never got the frames"
    return i


async def test_zmq_source_is_stalled_when_frames_stop_and_streams_when_they_resume() -> None:
    sink = ZmqSink.from_uri("zmq+tcp://127.0.0.1:0")
    assert isinstance(sink, ZmqSink)
    await sink.start()
    got: list[Frame] = []
    src = ZmqSource(port=sink.port, idle=0.5)
    try:
        async with _running(src, got):
            i = await _publish_until(sink, 0, lambda: len(got) >= 3)
            assert src.state == SourceState.STREAMING
            await wait_until(lambda: src.state == SourceState.STALLED, "stalled once the frames stop")
            assert src.counters["stalls"] == 1
            n = len(got)
            await _publish_until(sink, i, lambda: len(got) >= n + 3)
            assert src.state == SourceState.STREAMING
            await wait_until(lambda: src.state == SourceState.STALLED, "stalled again")
            assert src.counters["stalls"] == 2
            assert src.counters["connects"] == 1 and src.counters.get("disconnects", 0) == 0  # one link all along
    finally:
        await sink.stop()


async def test_zmq_source_whose_upstream_never_publishes_is_stalled_once() -> None:
    sink = ZmqSink.from_uri("zmq+tcp://127.0.0.1:0")
    await sink.start()
    src = ZmqSource(port=sink.port, idle=0.1)
    try:
        async with _running(src, []):
            await wait_until(lambda: src.state == SourceState.STALLED, "stalled with no frame at all")
            await wait_until(lambda: src.counters.get("connects", 0) == 1, "the handshake, counted")
            assert src.counters["stalls"] == 1
            await asyncio.sleep(0.3)  # several idle periods pass: the one stall is counted once
            assert src.counters["stalls"] == 1
    finally:
        await sink.stop()


_FROZEN_PUB = r"""
import sys, time
import numpy as np, zmq
from axisbridge.model.frame import Frame
from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.protocols import payload as pl

skel = axis_neuron_skeleton(name="up")
ctx = zmq.Context()
pub = ctx.socket(zmq.PUB)
port = pub.bind_to_random_port("tcp://127.0.0.1")
print(port, flush=True)
for i in range(10**9):
    f = Frame("up", skel, i, i / 100, time.time_ns(), np.zeros(skel.n_channels))
    if i % 10 == 0:
        pub.send_multipart([b"skeleton/up", pl.finish(pl.encode_skeleton("up", skel, (), i, i, f.t, f.stamp_ns, frame_time=0.01), 0)])
    pub.send_multipart([b"bvh/up", pl.finish(pl.encode_bvh(f, i), 0)])
    time.sleep(0.01)
"""


async def test_zmq_heartbeats_notice_an_upstream_frozen_with_its_link_open() -> None:
    proc = subprocess.Popen([sys.executable, "-c", _FROZEN_PUB], stdout=subprocess.PIPE, text=True)
    got: list[Frame] = []
    try:
        assert proc.stdout is not None
        port = int(await asyncio.to_thread(proc.stdout.readline))
        src = ZmqSource(port=port, idle=0.2, heartbeat=0.1)
        async with _running(src, got):
            await wait_until(lambda: len(got) >= 3, "frames from the child's PUB")
            os.kill(proc.pid, signal.SIGSTOP)  # its kernel still holds the link; nothing answers the pings
            await wait_until(lambda: src.counters.get("disconnects", 0) >= 1, "the heartbeat timeout to drop the link")
            assert src.state == SourceState.STALLED and src.counters["stalls"] >= 1
            n = len(got)
            os.kill(proc.pid, signal.SIGCONT)
            await wait_until(lambda: len(got) >= n + 3, "frames after the upstream wakes")
            assert src.state == SourceState.STREAMING
            await wait_until(lambda: src.counters["connects"] >= 2, "the new handshake, counted")
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGCONT)
        proc.kill()
        proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()


async def test_zmq_source_whose_upstream_sends_only_undecodable_messages_is_stalled() -> None:
    """Messages that make no frame (garbage bvh/ payloads) do not keep the source streaming."""
    sink = ZmqSink.from_uri("zmq+tcp://127.0.0.1:0")
    assert isinstance(sink, ZmqSink)
    await sink.start()
    got: list[Frame] = []
    src = ZmqSource(port=sink.port, idle=0.3)
    try:
        async with _running(src, got):
            await _publish_until(sink, 0, lambda: len(got) >= 3)
            assert src.state == SourceState.STREAMING
            assert sink._sock is not None
            for _ in range(400):
                await sink._sock.send_multipart([b"bvh/alice", b"\x81\xa1v\x01garbage"])
                await asyncio.sleep(0.005)
                if src.state == SourceState.STALLED:
                    break
            assert src.state == SourceState.STALLED and src.counters["bad_messages"] > 10 and src.counters["stalls"] == 1
    finally:
        await sink.stop()
