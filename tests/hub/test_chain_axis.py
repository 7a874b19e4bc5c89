"""The whole live chain: Axis Neuron simulator -> axis+tcp or axis+udp sources (binary and string) -> Hub -> ZeroMQ sink -> plain pyzmq SUB.

Everything is real: loopback TCP between the simulator and the sources, a
bound PUB socket, a SUB socket decoding with ``axisbridge.protocols.payload``.
"""

from __future__ import annotations

import asyncio
import socket

import numpy as np
import pytest
import zmq
import zmq.asyncio
from _sockets import free_port

from axisbridge.hub.hub import Hub
from axisbridge.model.presets import CALC_BONES_59, axis_neuron_skeleton
from axisbridge.protocols import payload
from axisbridge.take import Take
from axisbridge_plugins.sinks.zmq import ZmqSink
from axisbridge_plugins.sources.axis import AxisTcpSource, AxisUdpSource
from axisbridge_simulator import AxisNeuronSimulator

TIMEOUT = 30.0


def _take(frames: int = 60, frame_time: float = 1 / 120) -> Take:
    sk = axis_neuron_skeleton()
    t = np.arange(frames)[:, None] * frame_time
    motion = 15 * np.sin(2 * np.pi * 0.7 * t + np.linspace(0, 6, sk.n_channels)[None])
    motion[:, 0:3] = np.hstack([30 * t, 95 + np.sin(5 * t), 5 * t])
    return Take(sk, motion, frame_time, "walker")


def _row_of(rows: Take | np.ndarray, values: np.ndarray) -> int:
    """The row of a take's motion (or of a 2-D array) that equals ``values``."""
    table = rows.motion if isinstance(rows, Take) else rows
    err = np.abs(table - np.asarray(values, dtype=np.float64).ravel()[None]).max(axis=1)
    assert err.min() < 1e-4, f"no row of the file equals the first frame (closest differs by {err.min()})"
    return int(err.argmin())


@pytest.mark.parametrize("transport", ["tcp", "udp"])
@pytest.mark.parametrize("fmt", ["binary", "string"])
async def test_simulator_to_zmq_subscriber(transport: str, fmt: str) -> None:
    take = _take()
    calc = take.to_calc()
    ft = take.frame_time
    if transport == "tcp":  # Axis Neuron is the server, the sources connect
        sim = AxisNeuronSimulator(take, bvh_port=0, calc_port=0, fmt=fmt, speed=2.0)
        await sim.start()
        bvh_src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{sim.ports['bvh']}?format={fmt}&frame_time={ft}")
        calc_src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{sim.ports['calc']}?format={fmt}&data=calc&actor=solver&frame_time={ft}")
    else:  # Axis Neuron sends datagrams, the sources listen
        bvh_udp, calc_udp = ("127.0.0.1", free_port(socket.SOCK_DGRAM)), ("127.0.0.1", free_port(socket.SOCK_DGRAM))
        sim = AxisNeuronSimulator(take, bvh_port=None, calc_port=None, fmt=fmt, udp=bvh_udp, calc_udp=calc_udp, speed=2.0)
        bvh_src = AxisUdpSource.from_uri(f"axis+udp://127.0.0.1:{bvh_udp[1]}?format={fmt}&frame_time={ft}")
        calc_src = AxisUdpSource.from_uri(f"axis+udp://127.0.0.1:{calc_udp[1]}?format={fmt}&data=calc&actor=solver&frame_time={ft}")
    sink = ZmqSink.from_uri("zmq+tcp://127.0.0.1:0")
    hub = Hub([bvh_src, calc_src], [sink], status_interval=0.2)
    running = asyncio.create_task(hub.run(duration=TIMEOUT))
    if transport == "udp":
        for _ in range(int(TIMEOUT / 0.005)):
            if bvh_src.bound and calc_src.bound:
                break
            await asyncio.sleep(0.005)
    streaming = asyncio.create_task(sim.stream() if transport == "tcp" else sim.run())
    ctx = zmq.asyncio.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    seen: dict[str, list[dict]] = {}
    try:
        for _ in range(int(TIMEOUT / 0.01)):
            if sink.port:
                break
            await asyncio.sleep(0.01)
        sub.connect(f"tcp://127.0.0.1:{sink.port}")

        def enough() -> bool:
            return all(
                len(seen.get(t, [])) >= n
                for t, n in (
                    ("skeleton/walker", 1),
                    ("bvh/walker", 20),
                    ("calc/walker", 5),
                    ("calc/solver", 20),
                    ("bvh/solver", 5),
                    ("status", 1),
                )
            )

        async def receive() -> None:
            while not enough():
                topic, body = await sub.recv_multipart()
                seen.setdefault(topic.decode(), []).append(payload.decode(body))

        await asyncio.wait_for(receive(), TIMEOUT)
    finally:
        sub.close(0)
        ctx.term()
        hub.stop()
        await asyncio.wait_for(running, TIMEOUT)
        streaming.cancel()
        await asyncio.gather(streaming, return_exceptions=True)
        await sim.stop()

    skel = seen["skeleton/walker"][0]
    assert skel["joints"] == list(take.skeleton.joints) and skel["rotation_order"] == "YXZ"
    assert skel["calc_bones"] == list(CALC_BONES_59)
    bvh = seen["bvh/walker"]
    seqs = [m["seq"] for m in bvh]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # no drops on an idle loopback
    # binary frames carry Axis Neuron's FrameIndex; string frames have none, so the source counts from
    # the first frame it read: there the stream must be the file from some row on, in order
    shift = 0 if fmt == "binary" else _row_of(take, bvh[0]["values"]) - bvh[0]["frame"]
    for m in bvh:
        assert m["actor"] == "walker"
        row = _row_of(take, m["values"]) if fmt == "string" and transport == "udp" else (m["frame"] + shift) % take.n_frames
        np.testing.assert_allclose(m["values"], take.motion[row], rtol=1e-6, atol=5e-6)
        assert abs(m["t"] - m["frame"] * ft) < 1e-9
    for m in seen["calc/walker"]:  # computed by the hub from the BVH values
        assert m["bones"] == 59 and m["Q"].shape == (59, 4)
    solver = seen["calc/solver"]
    shift = 0 if fmt == "binary" else _row_of(calc.X.reshape(take.n_frames, -1), solver[0]["X"]) - solver[0]["frame"]
    for m in solver:  # the simulator's calc, passed through
        assert m["bones"] == len(CALC_BONES_59)
        row = (m["frame"] + shift) % take.n_frames
        if fmt == "string" and transport == "udp":  # no FrameIndex, and a datagram a loaded machine drops shifts the count
            row = _row_of(calc.X.reshape(take.n_frames, -1), m["X"])
        np.testing.assert_allclose(m["Q"], calc.Q[row], atol=5e-6)
        np.testing.assert_allclose(m["X"], calc.X[row], atol=5e-6)
        np.testing.assert_allclose(m["contact"], calc.contact[row], atol=5e-6)
    assert all(m["values"].shape == (180,) for m in seen["bvh/solver"])  # solved back to BVH by the hub
    status = seen["status"][-1]
    assert set(status["sources"].values()) <= {"streaming", "waiting", "connecting"}
