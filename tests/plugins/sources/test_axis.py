"""``axis+tcp`` / ``axis+udp`` sources against real sockets on loopback.

The servers here are plain asyncio TCP servers (or UDP senders) writing
hand-made byte streams, so the tests control exactly what goes on the wire:
split packets, garbage, wrong counts, dropped connections.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re
import socket
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from _sockets import Handler, free_port, tcp_server

from axisbridge.errors import ConfigError
from axisbridge.model.frame import Frame
from axisbridge.model.presets import CALC_BONES_21, CALC_BONES_59, axis_neuron_skeleton
from axisbridge.model.states import SourceState
from axisbridge.plugin.registry import source_from_uri
from axisbridge.protocols import axis_neuron as an
from axisbridge_plugins.sources.axis import AxisTcpSource, AxisUdpSource

TIMEOUT = 20.0


def _values(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-90, 90, n).astype(np.float32)


async def _collect(source: AxisTcpSource | AxisUdpSource, n: int, until: Callable[[list[Frame]], bool] | None = None) -> list[Frame]:
    """The first ``n`` frames of ``source`` (or until ``until(frames)``), within TIMEOUT."""
    out: list[Frame] = []

    async def run() -> None:
        async with contextlib.aclosing(source.frames()) as frames:
            async for frame in frames:
                out.append(frame)
                if len(out) >= n or (until is not None and until(out)):
                    return

    try:
        await asyncio.wait_for(run(), TIMEOUT)
    finally:
        await source.close()
    return out


def _writer_of(chunks: list[bytes], close: bool = False, pause: float = 0.0) -> Handler:
    async def handler(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        for chunk in chunks:
            writer.write(chunk)
            await writer.drain()
            if pause:
                await asyncio.sleep(pause)
        if close:
            writer.close()
        else:
            await reader.read()  # hold the connection until the client leaves
            writer.close()

    return handler


# ------------------------------------------------------------------ options
def test_uri_options_and_defaults() -> None:
    src = source_from_uri("axis+tcp://10.0.0.5?data=calc&format=string&actor=bob")
    assert isinstance(src, AxisTcpSource)
    assert (src.host, src.port, src.data, src.format, src.actor) == ("10.0.0.5", 7003, "calc", "string", "bob")
    assert AxisTcpSource.from_uri("axis+tcp://127.0.0.1").port == 7001
    assert AxisTcpSource.from_options({"port": 0, "data": "calc"}).port == 7003  # 0: the default
    udp = source_from_uri("axis+udp://0.0.0.0:9000?frame_time=0.01")
    assert isinstance(udp, AxisUdpSource) and (udp.host, udp.port, udp.frame_time) == ("0.0.0.0", 9000, 0.01)
    assert AxisUdpSource.from_uri("axis+udp://127.0.0.1?data=calc").port == 7006
    assert src.frame_time is None  # no frame_time option: measured from the first second of arrivals


@pytest.mark.parametrize(
    "uri,key",
    [
        ("axis+tcp://127.0.0.1:7001?format=xml", "format"),
        ("axis+tcp://127.0.0.1:7001?data=imu", "data"),
        ("axis+tcp://127.0.0.1:7001?colour=red", "colour"),
        ("axis+tcp://127.0.0.1:70000", "port"),
        ("axis+tcp://127.0.0.1:7001?skeleton=/no/such/avatar.bvh", "skeleton"),
    ],
)
def test_bad_options_are_config_errors_naming_the_key(uri: str, key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        source_from_uri(uri)


# ---------------------------------------------------------------- TCP, BVH
async def test_binary_bvh_frames_per_avatar_split_across_reads() -> None:
    packets = []
    for i in range(6):
        for k, name in enumerate(("Alice", "")):
            packets.append(an.encode_bvh_binary(_values(180, 10 * i + k), k, name, 1000 + i))
    data = b"".join(packets)
    chunks = [data[j : j + 333] for j in range(0, len(data), 333)]  # every packet split across writes
    async with tcp_server(_writer_of(chunks, pause=0.001)) as (_srv, port):
        src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{port}?frame_time=0.01")
        frames = await _collect(src, 12)
    assert [(f.actor, f.frame) for f in frames] == [(a, 1000 + i) for i in range(6) for a in ("Alice", "avatar1")]
    for j, f in enumerate(frames):
        np.testing.assert_array_equal(f.values, _values(180, 10 * (j // 2) + j % 2))
        assert f.values.dtype == np.float64
        assert f.t == pytest.approx(f.frame * 0.01)
        assert f.calc is None and f.raw == {"avatar_index": j % 2}
        assert f.skeleton.same_layout(axis_neuron_skeleton()) and f.skeleton.name == f.actor
    assert frames[0].skeleton is frames[2].skeleton  # one skeleton object per actor
    assert src.stats()["state"] == SourceState.STREAMING and src.stats()["frames"] == 12


async def test_displacement_and_reference_give_the_6_channel_layout_without_reference() -> None:
    v = _values(360)
    pkt = an.encode_bvh_binary(v, 0, "Ref", 5, with_disp=True, with_reference=True)
    async with tcp_server(_writer_of([pkt])) as (_srv, port):
        (frame,) = await _collect(AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{port}?actor=stage&frame_time=1/120"), 1)
    assert frame.actor == "stage" and frame.skeleton.n_channels == 354
    assert frame.skeleton.same_layout(axis_neuron_skeleton(with_displacement=True))
    np.testing.assert_array_equal(frame.values, v[6:])
    np.testing.assert_array_equal(frame.raw["reference"], v[:6])  # type: ignore[index]


async def test_garbage_in_the_tcp_stream_is_skipped_and_counted() -> None:
    garbage = [b"\x00\x01 hello \x7f" * 7, bytes(range(0, 250)), b"\xfe" * 31]
    good = [an.encode_bvh_binary(_values(180, i), 0, "A", i) for i in range(5)]
    wrong = an.encode_bvh_binary(_values(99), 0, "A", 99)
    cut = good[2][:200]
    stream = garbage[0] + good[0] + garbage[1] + good[1] + cut + good[2] + wrong + garbage[2] + good[3] + good[4]
    chunks = [stream[j : j + 97] for j in range(0, len(stream), 97)]
    async with tcp_server(_writer_of(chunks, pause=0.001)) as (_srv, port):
        src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{port}?frame_time=1/120")
        frames = await _collect(src, 5)
    assert [f.frame for f in frames] == [0, 1, 2, 3, 4]
    for f in frames:
        np.testing.assert_array_equal(f.values, _values(180, f.frame))
    stats = src.stats()
    assert stats["skipped_bytes"] == sum(map(len, garbage))
    assert stats["bad_packets"] == 2  # the cut packet and the wrong count


async def test_string_bvh_over_tcp_counts_frames_per_avatar() -> None:
    frames_txt = [an.encode_string(_values(354, i), i % 2, f"S{i % 2}") for i in range(6)]
    data = b"".join(frames_txt)
    async with tcp_server(_writer_of([data[:1000], data[1000:5000], data[5000:]], pause=0.001)) as (_srv, port):
        src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{port}?format=string&frame_time=0.5")
        frames = await _collect(src, 6)
    assert [(f.actor, f.frame, f.t) for f in frames] == [(f"S{i % 2}", i // 2, 0.5 * (i // 2)) for i in range(6)]
    assert frames[0].skeleton.n_channels == 354
    for i, f in enumerate(frames):
        np.testing.assert_allclose(f.values, _values(354, i), atol=5e-5)


# ---------------------------------------------------------------- TCP, calc
def _calc_values(n_bones: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v = rng.normal(size=an.calc_value_count(n_bones)).astype(np.float32)
    return v


@pytest.mark.parametrize("fmt,n_bones", [("binary", 59), ("binary", 21), ("string", 59)])
async def test_calc_stream_gives_one_frame_calc_data(fmt: str, n_bones: int) -> None:
    vals = [_calc_values(n_bones, i) for i in range(3)]
    if fmt == "binary":
        data = b"".join(an.encode_calc_binary(v, 0, "Calc", 50 + i) for i, v in enumerate(vals))
    else:
        data = b"".join(an.encode_string(v, 0, "Calc") for v in vals)
    async with tcp_server(_writer_of([data])) as (_srv, port):
        src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{port}?data=calc&format={fmt}&frame_time=0.008")
        frames = await _collect(src, 3)
    for i, f in enumerate(frames):
        assert f.values is None and f.calc is not None
        assert f.calc.n_frames == 1 and f.calc.frame_time == 0.008
        assert f.calc.bones == (CALC_BONES_59 if n_bones == 59 else CALC_BONES_21)
        assert f.frame == (50 + i if fmt == "binary" else i)
        np.testing.assert_allclose(an.calc_to_values(f.calc, 0), vals[i], atol=5e-6)


async def test_bvh_packets_on_a_calc_source_are_ignored_and_counted() -> None:
    data = an.encode_bvh_binary(_values(180), 0, "A", 1) + an.encode_calc_binary(_calc_values(21, 0), 0, "A", 2)
    async with tcp_server(_writer_of([data])) as (_srv, port):
        src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{port}?data=calc&frame_time=1/120")
        (frame,) = await _collect(src, 1)
    assert frame.frame == 2 and src.stats()["wrong_kind_packets"] == 1


# -------------------------------------------------------------- reconnection
async def test_reconnects_after_the_server_drops_the_connection() -> None:
    connection = 0

    async def handler(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        nonlocal connection
        base = 100 * connection
        connection += 1
        writer.write(b"".join(an.encode_bvh_binary(_values(180, i), 0, "A", base + i) for i in range(3)))
        writer.write(an.encode_bvh_binary(_values(180), 0, "A", 0)[:150])  # a partial packet, then EOF
        await writer.drain()
        writer.close()

    async with tcp_server(handler) as (_srv, port):
        src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{port}?reconnect_min=0.02&frame_time=1/120")
        frames = await _collect(src, 9)
    assert [f.frame for f in frames] == [0, 1, 2, 100, 101, 102, 200, 201, 202]
    stats = src.stats()
    assert stats["connects"] == 3 and stats["disconnects"] >= 2
    assert stats["skipped_bytes"] == 2 * 150 and stats["bad_packets"] == 0


async def test_the_last_packet_before_the_server_closes_is_not_lost() -> None:
    # its last value's bytes read as a start token (FF DD), so the decoder holds it for a header that might begin
    # there; the closed connection completes it
    values = _values(180)
    values[-1] = np.frombuffer(b"\x00\x00\xff\xdd", dtype="<f4")[0]
    last = an.encode_bvh_binary(values, 0, "A", 7)
    async with tcp_server(_writer_of([an.encode_bvh_binary(_values(180, 1), 0, "A", 6), last], close=True)) as (_srv, port):
        src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{port}?reconnect_min=0.5&frame_time=1/120")
        frames = await _collect(src, 2)
    assert [f.frame for f in frames] == [6, 7]
    assert src.stats()["skipped_bytes"] == 0 and src.stats()["bad_packets"] == 0


async def test_waits_with_backoff_for_a_server_that_is_not_there_yet() -> None:
    port = free_port()
    src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{port}?reconnect_min=0.01&reconnect_max=0.05&frame_time=1/120")
    states: list[str] = []
    task = asyncio.create_task(_collect(src, 2))
    for _ in range(400):
        states.append(src.state)
        if src.counters.get("connect_failures", 0) >= 3:
            break
        await asyncio.sleep(0.01)
    assert src.counters["connect_failures"] >= 3
    assert SourceState.CONNECTING in states and set(states) <= {SourceState.STARTING, SourceState.CONNECTING}
    assert src.retry_delay == pytest.approx(0.04) or src.retry_delay == pytest.approx(0.05)  # 0.01 doubled, capped
    packets = b"".join(an.encode_bvh_binary(_values(180, i), 0, "Late", i) for i in range(2))
    async with tcp_server(_writer_of([packets]), port=port):
        frames = await task
    assert [f.actor for f in frames] == ["Late", "Late"]


async def test_server_restart_is_survived() -> None:
    port = free_port()
    first = b"".join(an.encode_bvh_binary(_values(180, i), 0, "A", i) for i in range(2))
    second = b"".join(an.encode_bvh_binary(_values(180, i), 0, "A", i) for i in range(500, 502))
    src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{port}?reconnect_min=0.02&reconnect_max=0.1&frame_time=1/120")
    got: list[Frame] = []
    task = asyncio.create_task(_collect(src, 4, until=lambda fr: got.extend(fr[len(got) :]) or False))
    async with tcp_server(_writer_of([first], close=True), port=port):
        for _ in range(1000):
            if len(got) >= 2:
                break
            await asyncio.sleep(0.01)
    assert [f.frame for f in got] == [0, 1]
    await asyncio.sleep(0.1)  # the server is gone: the source keeps retrying
    assert src.state == SourceState.RECONNECTING
    async with tcp_server(_writer_of([second]), port=port):
        frames = await task
    assert [f.frame for f in frames] == [0, 1, 500, 501]


# ---------------------------------------------------------------------- UDP
async def _udp_send(port: int, datagrams: list[bytes]) -> None:
    loop = asyncio.get_running_loop()
    transport, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol, remote_addr=("127.0.0.1", port))
    try:
        for d in datagrams:
            transport.sendto(d)
            await asyncio.sleep(0.002)
    finally:
        transport.close()


async def _udp_frames(uri: str, datagrams: list[bytes], n: int) -> tuple[list[Frame], AxisUdpSource]:
    src = source_from_uri(uri.replace("PORT", str(free_port(socket.SOCK_DGRAM))))
    assert isinstance(src, AxisUdpSource)
    task = asyncio.create_task(_collect(src, n))
    for _ in range(1000):
        if src.bound is not None:
            break
        await asyncio.sleep(0.005)
    assert src.state == SourceState.WAITING
    await _udp_send(src.bound[1], datagrams)  # type: ignore[index]
    return await task, src


async def test_udp_binary_bvh_with_garbage_datagrams() -> None:
    good = [an.encode_bvh_binary(_values(180, i), i % 2, f"U{i % 2}", i) for i in range(4)]
    datagrams = [good[0], b"not a packet", good[1] + good[2], good[3][:100], good[3]]
    frames, src = await _udp_frames("axis+udp://127.0.0.1:PORT?frame_time=1/120", datagrams, 4)
    assert [(f.actor, f.frame) for f in frames] == [("U0", 0), ("U1", 1), ("U0", 2), ("U1", 3)]
    for f in frames:
        np.testing.assert_array_equal(f.values, _values(180, f.frame))
    stats = src.stats()
    assert stats["skipped_bytes"] >= len(b"not a packet") and stats["bad_packets"] == 1


async def test_udp_calc_lines_without_prefix() -> None:
    vals = [_calc_values(59, i) for i in range(3)]
    frames, _src = await _udp_frames(
        "axis+udp://127.0.0.1:PORT?data=calc&format=string&frame_time=1/120", [an.encode_calc_line(v) for v in vals], 3
    )
    assert [f.actor for f in frames] == ["avatar0"] * 3 and [f.frame for f in frames] == [0, 1, 2]
    for f, v in zip(frames, vals):
        np.testing.assert_allclose(an.calc_to_values(f.calc, 0), v, atol=5e-6)  # type: ignore[arg-type]


async def test_udp_port_in_use_is_a_config_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        src = AxisUdpSource.from_uri(f"axis+udp://127.0.0.1:{s.getsockname()[1]}?frame_time=1/120")
        with pytest.raises(ConfigError, match="cannot listen"):
            await _collect(src, 1)


# ------------------------------------------------------------ avatar skeleton
async def test_skeleton_file_gives_offsets_and_layout(tmp_path: Path, shared_data: Path) -> None:
    from axisbridge.formats.bvh import read_bvh

    path = shared_data / "meredith_walk.bvh"
    take = read_bvh(path)
    n = take.skeleton.n_joints
    rows = take.motion[:3].astype(np.float32)
    data = b"".join(an.encode_bvh_binary(r, 0, "Meredith", i) for i, r in enumerate(rows))
    async with tcp_server(_writer_of([data])) as (_srv, port):
        src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{port}?skeleton={path}&frame_time=1/120")
        frames = await _collect(src, 3)
    sk = frames[0].skeleton
    assert sk.n_joints == n and sk.channels == take.skeleton.channels
    np.testing.assert_array_equal(sk.offsets, take.skeleton.offsets)
    for f, r in zip(frames, rows):
        np.testing.assert_array_equal(f.values, r)
    # displacement on: the same hierarchy with 6 channels per joint
    disp = an.encode_bvh_binary(_values(6 * n), 0, "Meredith", 9, with_disp=True)
    async with tcp_server(_writer_of([disp])) as (_srv, port):
        (f,) = await _collect(AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{port}?skeleton={path}&frame_time=1/120"), 1)
    assert f.skeleton.n_channels == 6 * n and f.skeleton.joint_rotation_orders[3] == take.skeleton.rotation_order


def _paced_writer(rate_hz: float, seconds: float) -> Handler:
    """A stand-in Axis Neuron sending one binary BVH packet every 1/rate_hz s (absolute deadlines)."""

    async def handler(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        for i in range(int(rate_hz * seconds)):
            await asyncio.sleep(max(0.0, t0 + i / rate_hz - loop.time()))
            writer.write(an.encode_bvh_binary(_values(180, i), 0, "Alice", i))
            await writer.drain()
        await reader.read()
        writer.close()

    return handler


@pytest.mark.parametrize(
    "option, warned", [("?frame_time=1/60", True), ("?frame_time=1/120", False)], ids=["frame_time-1/60", "frame_time-1/120"]
)
async def test_frames_arriving_at_another_rate_than_frame_time_are_told(
    option: str, warned: bool, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    # an explicit frame_time wins; a 120 Hz stream said to be 1/60 s would have t run twice as fast, V and A off: told once
    monkeypatch.setattr("axisbridge_plugins.sources.axis.RATE_CHECK_S", 0.5)
    async with tcp_server(_paced_writer(120.0, 1.0)) as (_srv, port):
        src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{port}{option}")
        frames = await _collect(src, 110)
    assert src.arrival_hz is not None and 100 < src.arrival_hz < 140, src.arrival_hz
    assert frames[0].frame_time == src.frame_time == pytest.approx(1 / 60 if warned else 1 / 120)
    told = [r.getMessage() for r in caplog.records if "frames arrive at about" in r.getMessage()]
    if warned:
        assert len(told) == 1 and re.search(
            r"but frame_time is 1/60 s \(frame_time option\): t runs (1\.[89]\d|2\.[01]\d)x real time", told[0]
        ), told
        assert "set frame_time=1/120" in told[0] and src.stats()["frame_time_mismatch"] == 1
    else:
        assert told == [] and "frame_time_mismatch" not in src.stats()


@pytest.mark.parametrize("rate_hz, want_hz", [(120.0, 120.0), (60.0, 60.0), (75.0, None)], ids=["120", "60", "75-as-measured"])
async def test_without_frame_time_the_rate_is_measured_and_every_frame_has_it(
    rate_hz: float, want_hz: float | None, caplog: pytest.LogCaptureFixture
) -> None:
    """The first second is held and measured; the first published frame already has the true t (frame / rate)."""
    caplog.set_level(logging.INFO, logger="axisbridge_plugins.sources.axis")
    async with tcp_server(_paced_writer(rate_hz, 1.6)) as (_srv, port):
        src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{port}")
        frames = await _collect(src, int(rate_hz * 1.2))
    ft = src.frame_time
    assert ft is not None
    if want_hz is not None:
        assert ft == 1 / want_hz  # snapped to the common rate
    else:
        assert abs(1 / ft - rate_hz) < 0.03 * rate_hz and all(abs(1 / ft - r) > 0.03 * r for r in (60, 90))  # as measured
    assert [f.frame for f in frames] == list(range(len(frames)))  # nothing held back is lost, in order
    for f in frames:
        assert f.frame_time == ft and f.t == f.frame * ft
    told = [r.getMessage() for r in caplog.records if "frames arrive at" in r.getMessage()]
    assert len(told) == 1 and ("the nearest common rate" if want_hz else "as measured") in told[0], told


def test_a_measured_rate_snaps_to_a_common_rate_within_3_percent() -> None:
    from axisbridge_plugins.sources._rate import snap_rate

    assert snap_rate(118.0) == (120.0, True) and snap_rate(96.9) == (96.0, True) and snap_rate(51.4) == (50.0, True)
    assert snap_rate(112.0) == (112.0, False) and snap_rate(30.0) == (30.0, False)
