"""Who may connect: ZeroMQ CURVE on the zmq+tcp sink and source, the UDP sources' sender allow-lists,
``axisbridge keys``, and the start-up line naming what listens on every interface.

Real sockets throughout: a CURVE PUB with pyzmq's authenticator and subscribers
with the right key, a wrong key and no CURVE; UDP datagrams on loopback sent
from 127.0.0.1 (allowed) and from a socket bound to 127.0.0.2 (not allowed).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import stat
import sys
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zmq
import zmq.asyncio
import zmq.auth
from _paths import ROOT
from _sockets import free_port
from _waiting import wait_until
from hypothesis import given, settings
from hypothesis import strategies as st

from axisbridge.cli.main import main
from axisbridge.cli.serve import run_hub
from axisbridge.errors import ConfigError
from axisbridge.hub.config import load_config
from axisbridge.model.frame import Frame
from axisbridge.model.messages import Message, Publication
from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.model.states import SourceState
from axisbridge.net.allow import SenderAllowList
from axisbridge.net.curve import write_key_pair
from axisbridge.net.listen import on_every_interface
from axisbridge.plugin.base import Plugin
from axisbridge.plugin.registry import sink_from_uri, source_from_uri
from axisbridge.protocols import axis_neuron as an
from axisbridge.protocols import payload as pl
from axisbridge.protocols.sensor_packet import encode_packet
from axisbridge.protocols.suit_frame import encode_suit_frame
from axisbridge_plugins.sinks.zmq import ZmqSink
from axisbridge_plugins.sources.zmq import ZmqSource

SKEL = axis_neuron_skeleton(name="up")


# -------------------------------------------------------------------- CURVE
@pytest.fixture
def keys(tmp_path: Path) -> dict[str, Path]:
    """A server pair, an admitted client (its public key in clients/) and a stranger."""
    out: dict[str, Path] = {}
    for name, folder in (("server", "server"), ("good", "good"), ("stranger", "stranger")):
        public, secret = write_key_pair(tmp_path / folder, name)
        out[name], out[f"{name}_secret"] = public, secret
    clients = tmp_path / "clients"
    clients.mkdir()
    (clients / "good.key").write_bytes(out["good"].read_bytes())
    out["clients"] = clients
    return out


def _publication(i: int) -> Publication:
    f = Frame("up", SKEL, i, i / 100, time.time_ns(), np.zeros(SKEL.n_channels))
    msgs = [Message("bvh/up", pl.encode_bvh(f, i), f.stamp_ns)]
    if i % 10 == 0:
        msgs.insert(0, Message("skeleton/up", pl.encode_skeleton("up", SKEL, (), i, i, f.t, f.stamp_ns, frame_time=0.01), f.stamp_ns))
    return Publication(msgs, f)


async def _drain(sock: zmq.asyncio.Socket) -> int:
    n = 0
    while await sock.poll(0):
        await sock.recv_multipart()
        n += 1
    return n


async def test_curve_admits_the_listed_subscriber_only(keys: dict[str, Path]) -> None:
    sink = sink_from_uri(f"zmq+tcp://127.0.0.1:0?curve_secret={keys['server_secret']}&curve_clients={keys['clients']}")
    assert isinstance(sink, ZmqSink) and sink.curve is not None
    await sink.start()
    good = ZmqSource.from_options({"port": sink.port, "curve_secret": str(keys["good_secret"]), "curve_server": str(keys["server"])})
    stranger = ZmqSource.from_options(
        {"port": sink.port, "curve_secret": str(keys["stranger_secret"]), "curve_server": str(keys["server"])}
    )
    assert isinstance(good, ZmqSource) and isinstance(stranger, ZmqSource)
    ctx = zmq.asyncio.Context()
    plain = ctx.socket(zmq.SUB)  # no CURVE at all
    plain.setsockopt(zmq.SUBSCRIBE, b"")
    plain.setsockopt(zmq.LINGER, 0)
    plain.connect(sink.endpoint)
    got: dict[str, list[Frame]] = {"good": [], "stranger": []}

    async def consume(src: ZmqSource, out: list[Frame]) -> None:
        async with contextlib.aclosing(src.frames()) as frames:
            async for f in frames:
                out.append(f)

    tasks = [asyncio.create_task(consume(good, got["good"])), asyncio.create_task(consume(stranger, got["stranger"]))]
    plain_got = 0
    try:
        i = 0

        async def publish_until(cond: Callable[[], bool], what: str) -> None:
            nonlocal i, plain_got
            loop = asyncio.get_running_loop()
            end = loop.time() + 15.0
            while not cond():
                sink.publish_now(_publication(i))
                i += 1
                plain_got += await _drain(plain)
                await asyncio.sleep(0.005)
                assert loop.time() < end, f"timed out waiting for {what}"

        await publish_until(lambda: len(got["good"]) >= 3 and sink.rejected >= 2, "the admitted frames and two refusals")
        await publish_until(lambda: stranger.counters.get("auth_failures", 0) >= 1, "the stranger to be told it is refused")
        n = len(got["good"])
        await publish_until(lambda: len(got["good"]) >= n + 10, "ten more frames for the admitted subscriber")
        plain_got += await _drain(plain)
        assert got["stranger"] == [] and plain_got == 0
        assert sink.clients is not None and sink.clients.refused >= 1  # the stranger's key, refused by the ZAP handler
        await publish_until(lambda: good.counters.get("connects", 0) >= 1, "the admitted handshake, counted")
        assert good.counters["connects"] == 1 and "auth_failures" not in good.counters
        assert good.state == SourceState.STREAMING and stranger.state != SourceState.STREAMING
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await good.close()
        await stranger.close()
        plain.close(0)
        ctx.term()
        await sink.stop()


async def test_curve_client_with_the_wrong_server_key_gets_nothing(keys: dict[str, Path]) -> None:
    sink = ZmqSink.from_options({"port": 0, "curve_secret": str(keys["server_secret"]), "curve_clients": [str(keys["good"])]})
    await sink.start()
    # the admitted client, but it takes the stranger's public key for the server's
    src = ZmqSource.from_options(
        {"port": sink.port, "curve_secret": str(keys["good_secret"]), "curve_server": str(keys["stranger"]), "idle": 0.2}
    )
    got: list[Frame] = []

    async def consume() -> None:
        async for f in src.frames():
            got.append(f)

    task = asyncio.create_task(consume())
    try:
        for i in range(2000):
            sink.publish_now(_publication(i))
            await asyncio.sleep(0.005)
            if sink.rejected >= 1 and src.counters.get("handshake_failures", 0) >= 1 and src.state == SourceState.STALLED:
                break
        assert sink.rejected >= 1 and src.counters.get("handshake_failures", 0) >= 1, (sink.rejected, src.counters)
        assert got == [] and src.counters.get("connects", 0) == 0
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        await src.close()
        await sink.stop()


async def test_listen_subscribes_with_curve_keys(keys: dict[str, Path]) -> None:
    sink = ZmqSink.from_options({"port": 0, "curve_secret": str(keys["server_secret"]), "curve_clients": [str(keys["clients"])]})
    await sink.start()
    try:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "axisbridge",
            "listen",
            sink.endpoint,
            "--count",
            "5",
            "--json",
            "--curve-secret",
            str(keys["good_secret"]),
            "--curve-server",
            str(keys["server"]),
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
        )
        i = 0
        while proc.returncode is None and i < 3000:  # publish until the listener has had enough
            sink.publish_now(_publication(i))
            i += 1
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(proc.wait(), 0.01)
        out, err = await asyncio.wait_for(proc.communicate(), 30)
    finally:
        await sink.stop()
    assert proc.returncode == 0, err.decode()
    assert len(out.decode().splitlines()) == 5
    assert main(["listen", "--curve-secret", str(keys["good_secret"]), "--count", "1"]) == 2
    assert main(["listen", "--curve-secret", str(keys["good"]), "--curve-server", str(keys["server"]), "--count", "1"]) == 2


def _one_line_error(build: Callable[[], Any]) -> str:
    with pytest.raises(ConfigError) as info:
        build()
    text = str(info.value)
    assert "\n" not in text
    return text


def test_misconfigured_key_files_are_one_line_config_errors_naming_option_and_file(keys: dict[str, Path], tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.key_secret"
    garbage.write_text("this is not a certificate\n")
    short = tmp_path / "short.key"
    short.write_text('curve\n    public-key = "tooShort"\n')
    empty = tmp_path / "empty"
    empty.mkdir()
    missing = tmp_path / "nope.key_secret"
    cases: list[tuple[Callable[[], Any], str, Path]] = [
        (lambda: ZmqSink(port=0, curve_secret=str(missing), curve_clients=[str(keys["clients"])]), "curve_secret", missing),
        (lambda: ZmqSink(port=0, curve_secret=str(keys["server"]), curve_clients=[str(keys["clients"])]), "curve_secret", keys["server"]),
        (lambda: ZmqSink(port=0, curve_secret=str(garbage), curve_clients=[str(keys["clients"])]), "curve_secret", garbage),
        (lambda: ZmqSink(port=0, curve_secret=str(keys["server_secret"]), curve_clients=[str(empty)]), "curve_clients", empty),
        (lambda: ZmqSink(port=0, curve_secret=str(keys["server_secret"]), curve_clients=[str(short)]), "curve_clients", short),
        (
            lambda: ZmqSink(port=0, curve_secret=str(keys["server_secret"]), curve_clients=[str(keys["good_secret"])]),
            "curve_clients",
            keys["good_secret"],
        ),
        (lambda: ZmqSource(curve_secret=str(keys["good"]), curve_server=str(keys["server"])), "curve_secret", keys["good"]),
        (lambda: ZmqSource(curve_secret=str(keys["good_secret"]), curve_server=str(missing)), "curve_server", missing),
        (lambda: ZmqSource(curve_secret=str(keys["good_secret"]), curve_server=str(tmp_path)), "curve_server", tmp_path),
    ]
    for build, option, path in cases:
        text = _one_line_error(build)
        assert option in text and str(path) in text, text
    assert "curve_server" in _one_line_error(lambda: ZmqSource(curve_secret=str(keys["good_secret"])))
    assert "curve_clients" in _one_line_error(lambda: ZmqSink(port=0, curve_secret=str(keys["server_secret"])))
    assert "curve_secret" in _one_line_error(lambda: ZmqSink(port=0, curve_clients=[str(keys["clients"])]))


def test_a_config_file_names_its_path_the_table_the_option_and_the_key_file(keys: dict[str, Path], tmp_path: Path) -> None:
    cfg = tmp_path / "hub.toml"
    cfg.write_text(
        f'[[sources]]\ntype = "replay"\npath = "@demo"\n\n[[sinks]]\ntype = "zmq+tcp"\nport = 0\n'
        f'curve_secret = "{keys["server"]}"\ncurve_clients = ["{keys["clients"]}"]\n'
    )
    text = _one_line_error(lambda: load_config(cfg))
    assert text.startswith(f"{cfg}: sinks[0].curve_secret: ") and str(keys["server"]) in text and "secret" in text


def test_keys_writes_a_pair_zmq_auth_reads_and_refuses_to_overwrite(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "k"
    assert main(["keys", "hub", "--dir", str(folder)]) == 0
    out = capsys.readouterr().out
    public, secret = folder / "hub.key", folder / "hub.key_secret"
    assert str(public) in out and str(secret) in out and "curve_secret" in out and "curve_clients" in out and "curve_server" in out
    assert stat.S_IMODE(secret.stat().st_mode) == 0o600
    pub_key, none = zmq.auth.load_certificate(public)
    pub_again, sec_key = zmq.auth.load_certificate(secret)
    assert none is None and pub_key == pub_again and sec_key is not None
    assert zmq.curve_public(sec_key) == pub_key
    before = (public.read_bytes(), secret.read_bytes())
    assert main(["keys", "hub", "--dir", str(folder)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--overwrite" in err and "exists" in err
    assert (public.read_bytes(), secret.read_bytes()) == before
    assert main(["keys", "hub", "--dir", str(folder), "--overwrite"]) == 0
    assert zmq.auth.load_certificate(public)[0] != pub_key
    assert stat.S_IMODE(secret.stat().st_mode) == 0o600
    assert sorted(p.name for p in folder.iterdir()) == ["hub.key", "hub.key_secret"]  # no temporary file left
    assert main(["keys", "../escape", "--dir", str(folder)]) == 2


def test_zmq_sink_and_source_need_no_keys_by_default() -> None:
    sink = sink_from_uri("zmq+tcp://127.0.0.1:7100")
    src = source_from_uri("zmq+tcp://127.0.0.1:7100")
    assert isinstance(sink, ZmqSink) and sink.curve is None and sink.clients is None
    assert isinstance(src, ZmqSource) and src.curve is None


# --------------------------------------------------------------- UDP allow
def _axis_datagram(tag: int) -> bytes:
    return an.encode_bvh_binary(np.zeros(180, dtype=np.float32), 0, "A", tag)


def _sensor_datagram(tag: int) -> bytes:
    from axisbridge.data import demo_path
    from axisbridge.formats.bvh import read_bvh
    from axisbridge_simulator.sensors import SensorSimulation

    sim = SensorSimulation(read_bvh(demo_path()).slice(0, 3), seed=tag)
    return encode_packet(next(iter(sim.packets())))


def _suit_datagram(tag: int) -> bytes:
    return encode_suit_frame(0x10, tag % 256, 1, 2, b"payload")


def _accepted(uri: str, stats: dict[str, Any]) -> int:
    """Datagrams the source decoded: frames (axis), packets (sensors) or suit frames (hub+udp, suit+udp)."""
    return int(stats.get("frames", 0) if not uri.startswith("sensors") else stats.get("packets", 0))


UDP_CASES = [
    ("axis+udp://127.0.0.1:PORT?frame_time=1/120&", _axis_datagram),
    ("sensors+udp://127.0.0.1:PORT?suit_id=1&", _sensor_datagram),
    ("hub+udp://127.0.0.1:PORT?", _suit_datagram),
    ("suit+udp://127.0.0.1:PORT?", _suit_datagram),
]


@pytest.mark.parametrize("allow", ["127.0.0.1", "127.0.0.0/31,fd00::/8"])
@pytest.mark.parametrize("uri,datagram", UDP_CASES, ids=[u.split(":")[0] for u, _ in UDP_CASES])
async def test_udp_datagrams_from_senders_not_allowed_are_counted_and_never_decoded(
    uri: str, datagram: Callable[[int], bytes], allow: str
) -> None:
    port = free_port(socket.SOCK_DGRAM)
    src = source_from_uri(uri.replace("PORT", str(port)) + f"allow={allow}")
    got: list[Frame] = []

    async def consume() -> None:
        async for f in src.frames():
            got.append(f)

    task = asyncio.create_task(consume())
    outsider = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    insider = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        outsider.bind(("127.0.0.2", 0))
        insider.bind(("127.0.0.1", 0))
        await wait_until(lambda: src.state == SourceState.WAITING, "the source to bind")
        bad, good = datagram(666), datagram(7)
        for _ in range(3):
            outsider.sendto(bad, ("127.0.0.1", port))
        insider.sendto(good, ("127.0.0.1", port))
        await wait_until(lambda: _accepted(uri, src.stats()) >= 1, "the allowed sender's datagram")
        stats = src.stats()
        assert stats["rejected_datagrams"] == 3 and _accepted(uri, stats) == 1, stats
        if uri.startswith("axis"):
            assert [f.frame for f in got] == [7]
        else:
            assert stats["bytes"] == len(good) and stats["chunks"] == 1  # the rejected ones never reached the decoder
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        await src.close()
        outsider.close()
        insider.close()


async def test_udp_source_without_allow_takes_every_sender() -> None:
    port = free_port(socket.SOCK_DGRAM)
    src = source_from_uri(f"axis+udp://127.0.0.1:{port}?frame_time=1/120")
    got: list[Frame] = []

    async def consume() -> None:
        async for f in src.frames():
            got.append(f)

    task = asyncio.create_task(consume())
    outsider = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        outsider.bind(("127.0.0.2", 0))
        await wait_until(lambda: src.state == SourceState.WAITING, "the source to bind")
        outsider.sendto(_axis_datagram(5), ("127.0.0.1", port))
        await wait_until(lambda: len(got) == 1, "the datagram")
        assert src.stats().get("rejected_datagrams", 0) == 0
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        await src.close()
        outsider.close()


@pytest.mark.parametrize("scheme", ["axis+udp", "sensors+udp", "hub+udp"])
@pytest.mark.parametrize(
    "entry,why",
    [("10.0.0.300", "not an IP address"), ("10.0.0.5/24", "host bits"), ("suit.local", "not an IP"), ("fe80::/200", "not an IP")],
)
def test_a_bad_allow_entry_is_a_one_line_config_error_naming_the_key(scheme: str, entry: str, why: str) -> None:
    text = _one_line_error(lambda: source_from_uri(f"{scheme}://127.0.0.1:0?allow=127.0.0.1,{entry}"))
    assert "allow" in text and entry in text and why in text, text


def test_allow_list_semantics_ipv4_ipv6_mapped_and_scoped() -> None:
    allow = SenderAllowList.parse(["192.168.1.20", "10.0.0.0/24", "fd00::/8", "fe80::/10"])
    assert allow.admits("192.168.1.20") and not allow.admits("192.168.1.21")
    assert allow.admits("10.0.0.255") and not allow.admits("10.0.1.0")
    assert allow.admits("::ffff:10.0.0.7")  # an IPv4 sender on a dual-stack socket
    assert allow.admits("fd12::1") and not allow.admits("2001:db8::1")
    assert allow.admits("fe80::1%eth0")  # a link-local sender with its scope
    assert not allow.admits("not an address") and not allow.admits("")
    everyone = SenderAllowList.parse([])
    assert not everyone and everyone.admits("203.0.113.9")


@settings(max_examples=300, deadline=None)
@given(st.lists(st.text(max_size=40), max_size=5), st.text(max_size=60))
def test_allow_list_takes_any_text_to_a_list_or_a_config_error(entries: list[str], host: str) -> None:
    try:
        allow = SenderAllowList.parse(entries)
    except ConfigError as err:
        assert err.key == "allow"
        return
    assert isinstance(allow.admits(host), bool)


def test_allow_list_cache_stays_bounded() -> None:
    allow = SenderAllowList.parse(["10.0.0.0/8"])
    for i in range(5000):
        allow.admits(f"172.16.{i // 256}.{i % 256}")
    assert len(allow._verdicts) <= 256


# --------------------------------------------------------- listening where
def test_builtins_declare_what_they_bind() -> None:
    binds = {
        "sensors+udp://0.0.0.0:7010": "sensors+udp://0.0.0.0:7010",
        "hub+udp://:7009": "hub+udp://0.0.0.0:7009",
        "suit+udp://:7009": "suit+udp://0.0.0.0:7009",
        "axis+udp://[::]:7002": "axis+udp://[::]:7002",
        "axis+udp://127.0.0.1:7002": "axis+udp://127.0.0.1:7002",
    }
    for uri, listens in binds.items():
        assert source_from_uri(uri).listens == [listens]
    assert sink_from_uri("zmq+tcp://*:7100").listens == ["zmq+tcp://0.0.0.0:7100"]
    assert sink_from_uri("view://*:7180").listens == ["http://0.0.0.0:7180"]
    assert sink_from_uri("view://127.0.0.1:7180").listens == ["http://127.0.0.1:7180"]
    for client in ("axis+tcp://10.0.0.5:7001", "zmq+tcp://10.0.0.5:7100", "replay:@demo"):
        assert source_from_uri(client).listens == []
    assert sink_from_uri("osc://127.0.0.1:39539").listens == []
    assert on_every_interface(["a://0.0.0.0:1", "b://[::]:2", "c://127.0.0.1:3", "d://[::1]:4", "e://*:5"]) == [
        "a://0.0.0.0:1",
        "b://[::]:2",
        "e://*:5",
    ]
    assert isinstance(Plugin.__dict__["listens"], property)  # declared on the base: every plugin answers


def test_serve_start_line_names_what_listens_on_every_interface(capsys: pytest.CaptureFixture[str]) -> None:
    wide = source_from_uri("sensors+udp://0.0.0.0:0")  # 0: any free port
    narrow = source_from_uri(f"axis+udp://127.0.0.1:{free_port(socket.SOCK_DGRAM)}")  # (0 is Axis Neuron's 7002 here)
    assert run_hub([wide, narrow], [], {}, 0.3, status_line=False) == 0
    first = capsys.readouterr().err.splitlines()[0]
    assert first.endswith("(Ctrl-C stops); listening on all interfaces: sensors+udp://0.0.0.0:0 (see docs/security.md)"), first
    assert run_hub([source_from_uri(f"axis+udp://127.0.0.1:{free_port(socket.SOCK_DGRAM)}")], [], {}, 0.3, status_line=False) == 0
    first = capsys.readouterr().err.splitlines()[0]
    assert "all interfaces" not in first and first.endswith("(Ctrl-C stops)")


def test_docs_security_lists_every_builtin_and_is_linked() -> None:
    root = ROOT
    text = (root / "docs" / "security.md").read_text()
    project = tomllib.loads((root / "pyproject.toml").read_text())["project"]["entry-points"]
    builtins = [*project["axisbridge.sources"], *project["axisbridge.sinks"]]
    assert len(builtins) >= 12
    for name in builtins:
        assert f"`{name}`" in text, name
    assert "docs/security.md" in (root / "README.md").read_text()
    for option in ("curve_secret", "curve_clients", "curve_server", "allow", "axisbridge keys"):
        assert option in text
    assert os.path.exists(root / "configs" / "zmq-sink.toml")
    for cfg, options in (("zmq-sink.toml", ("curve_secret", "curve_clients")), ("zmq-source.toml", ("curve_secret", "curve_server"))):
        body = (root / "configs" / cfg).read_text()
        assert all(o in body for o in options), cfg
