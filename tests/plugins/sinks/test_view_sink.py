"""The live view sink's server with real sockets: its files over HTTP, its WebSocket messages from a real hub, hostile pages.

The hub replays the bundled demo take (real frames through the real pipeline);
pages are the websockets client or raw TCP on loopback.
"""

from __future__ import annotations

import asyncio
import contextlib
import gzip
import json
import math
import struct
from collections.abc import AsyncIterator, Iterator
from importlib import resources
from typing import Any

import numpy as np
import pytest
from _calcdata import random_calc
from _genplugin import CollectSink
from _waiting import wait_until
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed, InvalidStatus

from axisbridge.hub.hub import Hub
from axisbridge.model.presets import CALC_BONES_21, axis_neuron_skeleton
from axisbridge.plugin.registry import from_table, sink_from_uri, source_from_uri
from axisbridge_plugins.sinks.view import ViewSink
from axisbridge_plugins.sinks.view.messages import MAX_STATUS_VALUES, bone_parents, frames_message, status_message
from axisbridge_plugins.sinks.view.server import MAX_PENDING, ViewServer

STATIC = resources.files("axisbridge_plugins.sinks.view").joinpath("static")


def parse_frames(data: bytes) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """A ``frames`` message as its header and, per actor, its (n, 6) float32 block split as X (n, 3) and |V| |A| |W| (3, n)."""
    (size,) = struct.unpack_from("<I", data)
    assert size % 4 == 0
    header = json.loads(data[4 : 4 + size])
    offset = 4 + size
    out = {}
    for item in header["actors"]:
        n = item["bones"]
        block = np.frombuffer(data, dtype="<f4", count=6 * n, offset=offset)
        offset += 24 * n
        out[item["actor"]] = block
    assert offset == len(data)
    return header, out


# ------------------------------------------------------------------ messages


def test_frames_message_holds_x_and_magnitudes_as_aligned_float32() -> None:
    a, b = random_calc(21, 1, contact=(1.0, 0.0)), random_calc(5, 2, contact=(1.0, 0.0))
    data = frames_message([("alice", 7, 0.5, 2, a), ("bob-with-a-longer-name", 9, 1.5, 0, b)])
    header, blocks = parse_frames(data)
    assert [h["actor"] for h in header["actors"]] == ["alice", "bob-with-a-longer-name"]
    assert header["actors"][0] == {"actor": "alice", "frame": 7, "t": 0.5, "epoch": 2, "bones": 21}
    for name, calc in (("alice", a), ("bob-with-a-longer-name", b)):
        n = len(calc.bones)
        block = blocks[name]
        np.testing.assert_array_equal(block[: 3 * n].reshape(n, 3), calc.X[0].astype(np.float32))
        for k, key in enumerate("VAW"):
            np.testing.assert_allclose(block[3 * n + k * n : 3 * n + (k + 1) * n], np.linalg.norm(getattr(calc, key)[0], axis=1), rtol=1e-6)


def test_bone_parents_are_the_nearest_calc_ancestors() -> None:
    sk = axis_neuron_skeleton()
    parents = bone_parents(CALC_BONES_21, sk)
    named = {CALC_BONES_21[k]: (CALC_BONES_21[p] if p >= 0 else None) for k, p in enumerate(parents)}
    assert named["Hips"] is None
    assert named["RightUpLeg"] == "Hips" and named["RightFoot"] == "RightLeg"
    assert named["LeftForeArm"] == "LeftArm" and named["Head"] == "Neck"
    # every parent is a skeleton ancestor of its bone
    for bone, parent in named.items():
        if parent is None:
            continue
        j = sk.joints.index(bone)
        chain = []
        while j >= 0:
            j = sk.parents[j]
            if j >= 0:
                chain.append(sk.joints[j])
        assert parent in chain
    assert bone_parents(["Hips", "NotAJoint"], sk) == [-1, -1]


def test_status_message_is_strict_json_and_stays_small() -> None:
    status = {"v": 1, "seq": 3, "fps": {"a": math.nan, "b": 120.0}, "dropped": {"zmq": 1}, "sources": {"s": "streaming"}}
    status["source_stats"] = {
        "s": {"solver": "calibrating", "odd": b"\x00", "deep": {"x": {"y": {"z": {"w": {"v": {"u": {"t": {"s": 1}}}}}}}}}
    }
    text = status_message(status, {"subscribers": 1})
    d = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert d["type"] == "status" and d["fps"] == {"a": None, "b": 120.0} and "seq" not in d and "v" not in d
    assert d["source_stats"]["s"]["solver"] == "calibrating" and d["source_stats"]["s"]["odd"] is None
    assert d["view"] == {"subscribers": 1}
    huge = {**status, "source_stats": {f"s{k}": {"x": "y" * 1000} for k in range(400)}}
    d = json.loads(status_message(huge, {}))
    assert d["truncated"] is True and "source_stats" not in d and d["dropped"] == {"zmq": 1}


def test_a_huge_status_costs_a_bounded_number_of_values() -> None:
    # an upstream hub's status (axisbridge view) may hold a million values: the page gets the small status, read in bounded work
    read = 0

    class Counted(list[int]):
        def __iter__(self) -> Iterator[int]:
            nonlocal read
            for v in super().__iter__():
                read += 1
                yield v

    status = {"fps": {"a": 120.0}, "dropped": {"zmq": 0}, "sources": {"s": "streaming"}, "source_stats": {"s": Counted([1] * 1_000_000)}}
    d = json.loads(status_message(status, {"subscribers": 1}))
    assert d["truncated"] is True and d["fps"] == {"a": 120.0} and d["view"] == {"subscribers": 1} and "source_stats" not in d
    assert read <= MAX_STATUS_VALUES
    status = {"fps": Counted([1] * 1_000_000)}
    d = json.loads(status_message(status, {}))
    assert d == {"type": "status", "view": {}, "truncated": True}


# ------------------------------------------------------------------ the server


@pytest.fixture
async def view() -> AsyncIterator[ViewSink]:
    sink = sink_from_uri("view://127.0.0.1:0?rate=60")
    assert isinstance(sink, ViewSink)
    async with sink:
        yield sink


async def http_get(port: int, path: str, headers: dict[str, str] | None = None, method: str = "GET") -> tuple[int, dict[str, str], bytes]:
    """One raw HTTP/1.1 request (the path sent byte for byte) and its status, headers and body."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    lines = [f"{method} {path} HTTP/1.1", *(f"{k}: {v}" for k, v in {"Host": f"127.0.0.1:{port}", **(headers or {})}.items()), "", ""]
    writer.write("\r\n".join(lines).encode())
    await writer.drain()
    raw = await asyncio.wait_for(reader.read(), 10)
    writer.close()
    with contextlib.suppress(ConnectionError):
        await writer.wait_closed()
    if not raw:
        return 0, {}, b""
    head, _, body = raw.partition(b"\r\n\r\n")
    status_line, *header_lines = head.decode("latin-1").split("\r\n")
    fields = {k.lower(): v.strip() for k, _, v in (h.partition(":") for h in header_lines)}
    return int(status_line.split()[1]), fields, body


async def test_the_page_files_are_served_from_the_package(view: ViewSink) -> None:
    code, headers, body = await http_get(view.port, "/")
    assert code == 200 and headers["content-type"].startswith("text/html")
    assert body == STATIC.joinpath("index.html").read_bytes()
    code, headers, body = await http_get(view.port, "/three/three.module.js", {"Accept-Encoding": "gzip, deflate"})
    assert code == 200 and headers["content-encoding"] == "gzip" and headers["content-type"].startswith("text/javascript")
    assert gzip.decompress(body) == STATIC.joinpath("three", "three.module.js").read_bytes()
    for name in ("view.js", "view.css", "three/three.core.js", "three/OrbitControls.js", "three/LICENSE"):
        code, _h, body = await http_get(view.port, f"/{name}?v=1")
        assert code == 200 and body == STATIC.joinpath(*name.split("/")).read_bytes(), name


@pytest.mark.parametrize(
    "path",
    [
        "/../__init__.py",
        "/../../../../etc/passwd",
        "/three/../../server.py",
        "/%2e%2e/__init__.py",
        "/..%2f..%2fpyproject.toml",
        "//etc/passwd",
        "/static/index.html",
        "/three/",
        "/index.html/",
        "/\\..\\__init__.py",
        "/three/%00",
    ],
)
async def test_path_traversal_finds_nothing(view: ViewSink, path: str) -> None:
    code, _h, body = await http_get(view.port, path)
    assert code == 404, (path, body[:80])


async def test_a_foreign_host_or_origin_is_refused(view: ViewSink) -> None:
    code, _h, _b = await http_get(view.port, "/", {"Host": f"rebound.example:{view.port}"})
    assert code == 403  # DNS rebinding: a page of another site reaching the loopback
    code, _h, _b = await http_get(view.port, "/", {"Host": "localhost:1"})
    assert code == 403
    with pytest.raises(InvalidStatus) as err:
        async with connect(f"ws://127.0.0.1:{view.port}/ws", origin="http://evil.example"):  # type: ignore[arg-type]
            pass
    assert err.value.response.status_code == 403
    code, _h, _b = await http_get(view.port, "/", method="POST")
    assert code == 405
    assert view.stats()["refused"] == 4
    # the server still serves the page
    assert (await http_get(view.port, "/"))[0] == 200


async def demo_hub(view: ViewSink) -> tuple[Hub, CollectSink, asyncio.Task[None]]:
    collect = CollectSink(queue=100000)
    hub = Hub([source_from_uri("replay:@demo?loop=1")], [view, collect], status_interval=0.2)
    task = asyncio.create_task(hub.run(30))
    return hub, collect, task


async def stop_hub(hub: Hub, task: asyncio.Task[None]) -> None:
    hub.stop()
    await asyncio.wait_for(task, 20)


async def test_websocket_messages_carry_the_hubs_frames() -> None:
    view = ViewSink(port=0, rate=30.0)
    hub, collect, task = await demo_hub(view)
    try:
        await wait_until(lambda: view.server._server is not None, "the view to start")
        async with connect(f"ws://127.0.0.1:{view.port}/ws") as ws:
            kinds: dict[str, Any] = {}
            # the first status may come before the replay has read its file (a loaded machine): the status
            # taken is the first that has the source streaming, which a status once a second soon brings
            while not {"skeleton", "status", "frames"} <= set(kinds):
                msg = await asyncio.wait_for(ws.recv(), 10)
                if isinstance(msg, bytes):
                    kinds.setdefault("frames", msg)
                else:
                    d = json.loads(msg)
                    if d["type"] != "status" or "streaming" in d["sources"].values():
                        kinds.setdefault(d["type"], d)
        skeleton, status, data = kinds["skeleton"], kinds["status"], kinds["frames"]
        header, blocks = parse_frames(data)
        (item,) = header["actors"]
        assert item["actor"] == skeleton["actor"] == "demo_walk"
        frames = {(p.frame.epoch, p.frame.frame): p.frame for p in collect.received if p.frame is not None}
        frame = frames[(item["epoch"], item["frame"])]
        assert frame.calc is not None
        calc = frame.calc
        n = len(calc.bones)
        assert skeleton["bones"] == list(calc.bones) and item["bones"] == n == 59
        assert skeleton["parents"] == bone_parents(calc.bones, frame.skeleton)
        block = blocks["demo_walk"]
        np.testing.assert_array_equal(block[: 3 * n].reshape(n, 3), calc.X[0].astype(np.float32))
        np.testing.assert_allclose(block[3 * n : 4 * n], np.linalg.norm(calc.V[0], axis=1), rtol=1e-5)
        assert item["t"] == pytest.approx(frame.t)
        assert status["sources"] == {"replay:demo_walk.bvh": "streaming"}
        assert "view:http://127.0.0.1:0/" in status["dropped"] and status["fps"]["demo_walk"] >= 0  # named as the hub was built
        assert status["view"]["subscribers"] == 1
    finally:
        await stop_hub(hub, task)


async def test_hostile_pages_are_closed_and_the_others_keep_receiving() -> None:
    view = ViewSink(port=0, rate=30.0)
    hub, collect, task = await demo_hub(view)
    try:
        await wait_until(lambda: view.server._server is not None, "the view to start")
        url = f"ws://127.0.0.1:{view.port}/ws"
        async with connect(url) as good, connect(url) as chatty, connect(url, max_size=None) as big:
            await chatty.send("hello hub")
            await big.send(b"\x00" * 100_000)
            for ws, code in ((chatty, 1008), (big, 1009)):
                with pytest.raises(ConnectionClosed):
                    while True:
                        await asyncio.wait_for(ws.recv(), 10)
                assert ws.close_code == code
            before = len(collect.received)
            frames = 0
            while frames < 5:
                if isinstance(await asyncio.wait_for(good.recv(), 10), bytes):
                    frames += 1
            assert len(collect.received) > before  # the hub went on
        assert view.stats()["closed_for_input"] == 1
        await wait_until(lambda: view.server.clients == 0, "every page to be gone")
    finally:
        await stop_hub(hub, task)
    assert hub.status()["sinks"]["view:http://127.0.0.1:0/"]["errors"] == 0


async def test_a_page_that_stops_reading_loses_frames_not_the_hub(view: ViewSink) -> None:
    # a raw client: the WebSocket handshake, then never a byte read
    reader, writer = await asyncio.open_connection("127.0.0.1", view.port)
    writer.write(
        (
            f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{view.port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    assert (await reader.readuntil(b"\r\n\r\n")).startswith(b"HTTP/1.1 101")
    await wait_until(lambda: view.server.clients == 1, "the page to connect")
    message = b"\x00" * 65536
    pushes = 0

    def pushed_until_dropped() -> bool:
        nonlocal pushes
        view.server.push_frames(message)  # returns at once, whatever the page does
        pushes += 1
        return view.stats()["dropped"] > 0

    await wait_until(pushed_until_dropped, "a frames message replaced before the stalled page took it", timeout=30)
    (client,) = view.server._clients
    assert client.frames is message  # one message waits, whatever was pushed
    assert view.stats()["sent"] < pushes
    writer.close()
    await wait_until(lambda: view.server.clients == 0, "the page to be gone")


async def test_pages_past_max_clients_are_refused() -> None:
    sink = sink_from_uri("view://127.0.0.1:0?max_clients=1")
    assert isinstance(sink, ViewSink)
    async with sink:
        url = f"ws://127.0.0.1:{sink.port}/ws"
        async with connect(url):
            await wait_until(lambda: sink.server.clients == 1, "the first page")
            with pytest.raises(InvalidStatus) as err:
                async with connect(url):
                    pass
            assert err.value.response.status_code == 503


def test_the_view_sink_builds_from_a_config_table() -> None:
    sink = from_table("sink", {"type": "view", "host": "*", "port": 7181, "rate": 10}, "sinks[0]", "hub.toml")
    assert isinstance(sink, ViewSink)
    assert sink.url == "http://0.0.0.0:7181/" and sink.name == "view:http://0.0.0.0:7181/" and sink.rate == 10
    assert sink.listens == ["http://0.0.0.0:7181"]
    with pytest.raises(ValueError, match="rate"):
        from_table("sink", {"type": "view", "rate": 0}, "sinks[0]", "hub.toml")


async def test_half_open_connections_past_max_pending_are_closed_as_accepted() -> None:
    # slowloris: each connection sends half a request and waits; unbounded, they would take the hub's file descriptors
    server = ViewServer("127.0.0.1", 0, open_timeout=300.0)
    await server.start()
    conns: list[tuple[asyncio.StreamReader, asyncio.StreamWriter]] = []
    try:
        extra = 5
        for _ in range(MAX_PENDING + extra):
            reader, writer = await asyncio.open_connection("127.0.0.1", server.port)
            writer.write(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n")
            conns.append((reader, writer))
        reads = [asyncio.create_task(reader.read()) for reader, _w in conns]
        await wait_until(lambda: sum(t.done() for t in reads) == extra, "the connections past MAX_PENDING to be closed", timeout=30)
        assert server.counters["refused_connections"] == extra
        assert server.connections == MAX_PENDING  # the others wait for their request, up to open_timeout
        for _r, writer in conns:
            writer.close()
        await wait_until(lambda: server.connections == 0, "the half-open connections to be gone")
        async with connect(f"ws://127.0.0.1:{server.port}/ws"):  # a page connects once they are gone
            await wait_until(lambda: server.clients == 1, "the page")
        for t in reads:
            t.cancel()
        await asyncio.gather(*reads, return_exceptions=True)
    finally:
        await server.stop()
