"""Hostile network input through a running hub: it keeps running, and good input sent afterwards is still published.

Everything is real: a :class:`~axisbridge.hub.hub.Hub` with the real source
(sensors+udp, zmq+tcp, axis+tcp in the string format, hub+udp with a CRC-8)
on loopback, real UDP datagrams, a real upstream ZeroMQ PUB socket, a real
TCP server, and a real ZeroMQ sink whose output a plain SUB socket reads.
Each test sends the hostile input first, then good input, and waits for the
good input's frames (or, for the suit capture that publishes none, for the
status topic's counters) on the sink.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import zmq
import zmq.asyncio
from _hostile import calc_frame_payloads, empty_record_datagram, with_field
from _sockets import tcp_server
from _waiting import DEFAULT_TIMEOUT, wait_until

from axisbridge.data import demo_path
from axisbridge.formats.bvh import read_bvh
from axisbridge.hub.hub import Hub
from axisbridge.model.states import SourceState
from axisbridge.plugin.base import Source
from axisbridge.plugin.registry import source_from_uri
from axisbridge.protocols import axis_neuron as an
from axisbridge.protocols import payload as pl
from axisbridge.protocols.crc import make_crc8
from axisbridge.protocols.suit_frame import encode_suit_frame
from axisbridge_plugins.sinks.zmq import ZmqSink
from axisbridge_simulator.sensors import SensorSimulation
from axisbridge_simulator.sensors_wire import send_udp, send_udp_bytes

TIMEOUT = 30.0


@contextlib.asynccontextmanager
async def publishing_hub(*sources: Source) -> AsyncIterator[zmq.asyncio.Socket]:
    """A running hub over ``sources`` with a ZeroMQ sink; yields a SUB socket subscribed to everything it publishes."""
    sink = ZmqSink.from_uri("zmq+tcp://127.0.0.1:0")
    assert isinstance(sink, ZmqSink)
    hub = Hub(list(sources), [sink], status_interval=0.2)
    running = asyncio.create_task(hub.run())
    ctx = zmq.asyncio.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.setsockopt(zmq.LINGER, 0)
    try:
        await wait_until(lambda: bool(sink.port) or running.done(), "the sink to bind")
        sub.connect(f"tcp://127.0.0.1:{sink.port}")
        yield sub
        assert not running.done(), "the hub stopped"
    finally:
        sub.close(0)
        ctx.term()
        hub.stop()
        await asyncio.wait_for(running, TIMEOUT)


async def received(sub: zmq.asyncio.Socket, done: Callable[[str, dict[str, Any]], bool], timeout: float = TIMEOUT) -> dict[str, Any]:
    """The first published message for which ``done(topic, payload)`` holds."""

    async def read() -> dict[str, Any]:
        while True:
            topic, body = await sub.recv_multipart()
            d = pl.decode(body)
            if done(topic.decode(), d):
                return d

    return await asyncio.wait_for(read(), timeout)


async def send_datagram(data: bytes, port: int) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(data, ("127.0.0.1", port))
    await asyncio.sleep(0)


# ---------------------------------------------------------------- 1: sensors+udp
async def test_sensor_datagram_without_record_bytes_then_good_packets_are_published() -> None:
    sim = SensorSimulation(read_bvh(demo_path()).slice(0, 60), noise="realistic", seed=4, tpose_seconds=2.5, transition_seconds=0.5)
    src = source_from_uri("sensors+udp://127.0.0.1:0?calibrate_seconds=1.5&actor=suit")
    await src.start()  # type: ignore[attr-defined]
    host, port = src.address  # type: ignore[attr-defined]
    async with publishing_hub(src) as sub:
        await send_datagram(empty_record_datagram(), port)
        await wait_until(lambda: src.stats()["bad_packets"] == 1, "the damaged datagram to be counted")
        sender = asyncio.create_task(send_udp(sim.packets(), host, port))
        try:
            d = await received(sub, lambda topic, d: topic == "bvh/suit")
        finally:
            sender.cancel()
            await asyncio.gather(sender, return_exceptions=True)
        assert d["values"].shape == (read_bvh(demo_path()).skeleton.n_channels,)
        stats = src.stats()
        assert stats["bad_packets"] == 1 and stats["packets"] > 0 and src.state == SourceState.STREAMING


# ---------------------------------------------------------------- 2: zmq+tcp from an upstream hub
async def test_type_confused_upstream_messages_then_good_frames_are_published() -> None:
    ctx = zmq.asyncio.Context()
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    src = source_from_uri(f"zmq+tcp://127.0.0.1:{port}")
    try:
        async with publishing_hub(src) as sub:
            good = calc_frame_payloads(3)
            hostile = [
                ("bvh", "t", "x"),
                ("bvh", "frame", 1.5),
                ("bvh", "frame", float("inf")),
                ("bvh", "stamp_ns", [1]),
                ("calc", "bones", 2**40),
                ("calc", "contact", "ab"),
                ("calc", "contact", [1e308, float("nan")]),
                ("skeleton", "joints", [1, 2]),
                ("skeleton", "frame_time", float("inf")),
                ("skeleton", "parents", "x"),
                ("skeleton", "calc_bones", 7),
                ("skeleton", "end_sites", {"Hips": "abc"}),
                ("bvh", "actor", {"a": 1}),
            ]
            frame = 100

            async def upstream() -> None:
                nonlocal frame
                while True:  # the hostile messages, then a good frame, over and over (the SUB joins late)
                    await pub.send_multipart([b"skeleton/alice", good["skeleton"]])
                    for kind, key, value in hostile:
                        await pub.send_multipart([f"{kind}/alice".encode(), with_field(good[kind], key, value)])
                    later = calc_frame_payloads(frame)
                    await pub.send_multipart([b"bvh/alice", later["bvh"]])
                    await pub.send_multipart([b"calc/alice", later["calc"]])
                    frame += 1
                    await asyncio.sleep(0.02)

            sending = asyncio.create_task(upstream())
            try:
                d = await received(sub, lambda topic, d: topic == "calc/alice" and d["frame"] >= 100)
            finally:
                sending.cancel()
                await asyncio.gather(sending, return_exceptions=True)
            assert d["bones"] == 21
            stats = src.stats()
            assert stats["bad_messages"] >= len(hostile) - 4 and src.state == SourceState.STREAMING
    finally:
        pub.close(0)
        ctx.term()


# ---------------------------------------------------------------- 3: axis+tcp string format
async def test_string_frame_with_a_5000_digit_index_then_good_frames_are_published() -> None:
    values = np.linspace(-30, 30, 180)
    good = [an.encode_string(values + i, 0, "walker") for i in range(400)]
    hostile = b"1" * 5000 + b" walker " + good[0].split(b" ", 2)[2]

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        with contextlib.suppress(ConnectionError):
            writer.write(hostile + b"\x07garbage" + good[0])
            for frame in good[1:]:
                writer.write(b"#!" + frame)  # garbage glued in front of every frame
                await writer.drain()
                await asyncio.sleep(0.005)
        writer.close()

    async with tcp_server(serve) as (_server, port):
        src = source_from_uri(f"axis+tcp://127.0.0.1:{port}?format=string&frame_time={1 / 120}")
        async with publishing_hub(src) as sub:
            d = await received(sub, lambda topic, d: topic == "bvh/walker" and d["frame"] >= 20)
            np.testing.assert_allclose(d["values"][3:], (values + d["frame"])[3:], atol=1e-4)  # good frame i is avatar 0's i-th
            stats = src.stats()
            assert stats["bad_packets"] == 0 and stats["skipped_bytes"] >= 5000 - 10 and src.state == SourceState.STREAMING


# ---------------------------------------------------------------- 5: hub+udp with a CRC-8
async def test_64_kb_datagram_of_fd_fe_with_crc8_does_not_block_the_hub(tmp_path: Path) -> None:
    out = tmp_path / "cap.mcap"
    src = source_from_uri(f"hub+udp://127.0.0.1:0?out={out}&crc8=0x07")
    async with publishing_hub(src) as sub:
        await wait_until(lambda: src.address is not None and src.address[1] != 0, "the socket to bind")  # type: ignore[attr-defined]
        port = src.address[1]  # type: ignore[attr-defined]

        def counted(topic: str, d: dict[str, Any]) -> bool:  # the status of the one source shows both datagrams decoded
            stats = list(d.get("source_stats", {}).values()) if topic == "status" else []
            return bool(stats) and stats[0].get("frames") == 1 and stats[0].get("skipped_bytes") == 65506

        async with asyncio.timeout(DEFAULT_TIMEOUT):  # from before the datagram: a loop it blocks misses the deadline
            await send_datagram(b"\xfd\xfe" * 32753, port)  # 65506 bytes, the largest loopback datagram
            good = encode_suit_frame(0x01, 1, 0xA0, 0xC0, b"\x10\xfe\x20", crc_check=make_crc8(0x07))
            await send_udp_bytes([good], "127.0.0.1", port)
            d = await received(sub, counted)
        (stats,) = d["source_stats"].values()
        assert stats["recorded"] == 1 and stats["framing_errors"] > 0 and list(d["sources"].values()) == [SourceState.STREAMING]
    reader_msgs = _read_raw(out)
    assert [m["payload"] for m in reader_msgs] == [b"\x10\xfe\x20"] and reader_msgs[0]["crc_ok"] is True


def _read_raw(path: Path) -> list[dict[str, Any]]:
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return [msgpack.unpackb(msg.data, raw=False) for _s, _c, msg in make_reader(fh).iter_messages()]
