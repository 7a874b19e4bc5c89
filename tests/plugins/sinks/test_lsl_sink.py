"""The lsl sink, checked with real pylsl inlets on loopback: discovery, channels, description, values and timestamps.

liblsl reads its configuration once per process, on first use: the ``lsl_config`` fixture points
``LSLAPICFG`` at a file that keeps discovery on this machine (ResolveScope machine, KnownPeers
127.0.0.1) in a session of its own (SessionID), so no stream of another test process or hub is seen;
every test also gives its streams a prefix of its own.
"""

from __future__ import annotations

import asyncio
import subprocess
import sys
import time
import uuid
import xml.etree.ElementTree as ET
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pylsl
import pytest
from _entrypoints import ROOT, subprocess_env
from _genplugin import CollectSink
from hypothesis import given, settings
from hypothesis import strategies as st

from axisbridge.data import demo_path
from axisbridge.errors import ConfigError, ExtraNotInstalledError
from axisbridge.formats import load
from axisbridge.hub.hub import Hub
from axisbridge.model.calc import CalcData
from axisbridge.model.frame import Frame
from axisbridge.model.messages import Publication
from axisbridge.model.presets import axis_neuron_skeleton, calc_bones_for
from axisbridge.model.skeleton import Skeleton
from axisbridge.model.states import SourceState
from axisbridge.plugin.base import Source
from axisbridge.plugin.registry import sink_from_uri, source_from_uri
from axisbridge.protocols.lsl import StampClock, bvh_layout, calc_layout, calc_sample, xml_text
from axisbridge_plugins.sinks.lsl import INSTALL_HINT, LslSink

DEMO = load(demo_path())
DEMO_ACTOR = demo_path().stem

pytestmark = pytest.mark.timeout(60)


@pytest.fixture(scope="module", autouse=True)
def lsl_config(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """An lsl_api.cfg for this process (and the hubs it starts): this machine only, a session of its own."""
    cfg = tmp_path_factory.mktemp("lsl") / "lsl_api.cfg"
    cfg.write_text(
        "[ports]\nIPv6 = disable\n"
        "[multicast]\nResolveScope = machine\n"
        f"[lab]\nKnownPeers = {{127.0.0.1}}\nSessionID = axisbridge-test-{uuid.uuid4().hex}\n"
        "[log]\nlevel = -2\n",
        encoding="utf-8",
    )
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("LSLAPICFG", str(cfg))
        yield cfg


# INLETS_FIRST: each test destroys its inlets while their outlets are still up. An inlet whose outlet has gone engages
# liblsl's stream recovery, and destroying it then can abort the whole process (sccn/liblsl#220, fixed upstream by
# sccn/liblsl#289); a pytest worker died so once, in this file's demo test.


def unique(tag: str) -> str:
    return f"t{tag}{uuid.uuid4().hex[:10]}"


async def resolve(name: str, timeout: float = 8.0) -> Any:
    """The StreamInfo of the stream called ``name`` (resolved in a thread: the hub keeps running)."""
    found = await asyncio.to_thread(pylsl.resolve_byprop, "name", name, 1, timeout)
    assert found, f"no LSL stream {name!r}"
    return found[0]


async def pull(inlet: Any, n: int, timeout: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
    """At least ``n`` samples (and their timestamps) from ``inlet``."""

    def run() -> tuple[np.ndarray, np.ndarray]:
        rows: list[list[float]] = []
        stamps: list[float] = []
        deadline = time.monotonic() + timeout
        while len(rows) < n and time.monotonic() < deadline:
            chunk, ts = inlet.pull_chunk(timeout=0.2)
            rows += chunk
            stamps += ts
        return np.asarray(rows, dtype=np.float32), np.asarray(stamps)

    rows, stamps = await asyncio.to_thread(run)
    assert len(rows) >= n, f"{len(rows)} samples of {n}"
    return rows, stamps


def clock_offset() -> float:
    """``local_clock() - time.time_ns() * 1e-9`` from the tightest of a few back-to-back reads."""
    best = (np.inf, 0.0)
    for _ in range(20):
        w0 = time.time_ns()
        t = pylsl.local_clock()
        w1 = time.time_ns()
        best = min(best, (w1 - w0, t - (w0 + w1) * 0.5e-9))
    return best[1]


def desc_xml(info: Any) -> ET.Element:
    return ET.fromstring(info.as_xml())


# ------------------------------------------------------------------ layouts
def test_bvh_layout_is_one_channel_per_bvh_channel_in_skeleton_order() -> None:
    sk = DEMO.skeleton
    lay = bvh_layout("alice", sk, DEMO.frame_time, prefix="lab", hub="host1")
    assert lay.name == "lab alice bvh"
    assert lay.source_id.startswith("lab@host1/alice/bvh/")
    assert lay.rate == pytest.approx(1 / DEMO.frame_time)
    assert lay.labels == list(sk.channel_names)
    by_channel = {c.label.split(".")[1]: (c.type, c.unit) for c in lay.channels}
    assert by_channel == {
        "Xposition": ("PositionX", "centimeters"),
        "Yposition": ("PositionY", "centimeters"),
        "Zposition": ("PositionZ", "centimeters"),
        "Xrotation": ("OrientationP", "degrees"),
        "Yrotation": ("OrientationH", "degrees"),
        "Zrotation": ("OrientationR", "degrees"),
    }
    assert [c.object for c in lay.channels] == [j for j, chans in zip(sk.joints, sk.channels) for _ in chans]


def test_calc_layout_is_sixteen_channels_a_bone_then_the_contacts() -> None:
    sk = axis_neuron_skeleton(name="a")
    bones = calc_bones_for(sk, 21)
    lay = calc_layout("a", sk, bones, 1 / 120)
    assert lay.channel_count == 21 * 16 + 2
    first = [(c.label, c.type, c.unit) for c in lay.channels[:16]]
    assert first[0] == ("Hips.X.x", "PositionX", "meters")
    assert first[3] == ("Hips.V.x", "VelocityX", "meters/second")
    assert [c[0] for c in first[6:10]] == ["Hips.Q.s", "Hips.Q.x", "Hips.Q.y", "Hips.Q.z"]
    assert first[6][1:] == ("OrientationA", "normalized")
    assert first[10] == ("Hips.A.x", "AccelerationX", "g")
    assert first[15] == ("Hips.W.z", "AngularVelocityZ", "radians/second")
    assert lay.channels[16].label == f"{bones[1]}.X.x"
    assert [c.label for c in lay.channels[-2:]] == ["contact.left", "contact.right"]


def test_source_id_is_stable_and_follows_the_layout() -> None:
    sk = DEMO.skeleton
    a = bvh_layout("alice", sk, 1 / 120, hub="h")
    assert bvh_layout("alice", Skeleton(sk.joints, sk.parents, sk.offsets, sk.channels, sk.end_sites, sk.name), 1 / 120, hub="h") == a
    assert bvh_layout("alice", sk.with_rotation_order("ZXY"), 1 / 120, hub="h").source_id != a.source_id
    assert bvh_layout("alice", sk, 1 / 60, hub="h").source_id != a.source_id
    assert bvh_layout("alice", sk, 1 / 120, hub="other").source_id != a.source_id
    other = Skeleton(sk.joints, sk.parents, sk.offsets * 1.1, sk.channels, sk.end_sites, sk.name)
    assert bvh_layout("alice", other, 1 / 120, hub="h").source_id != a.source_id


def test_calc_sample_follows_the_calc_layout() -> None:
    rng = np.random.default_rng(4)
    bones = ("Hips", "Spine", "Head")
    n = len(bones)
    calc = CalcData(
        bones, rng.normal(size=(1, n, 3)), rng.normal(size=(1, n, 3)), rng.normal(size=(1, n, 4)), rng.normal(size=(1, n, 3)),
        rng.normal(size=(1, n, 3)), rng.uniform(size=(1, 2)),
    )  # fmt: skip
    out = calc_sample(calc, np.zeros((1, n * 16 + 2), np.float32))
    lay = calc_layout("a", axis_neuron_skeleton(), bones, 1 / 120)
    got = dict(zip(lay.labels, out[0]))
    for b, bone in enumerate(bones):
        for q, comps in (("X", "xyz"), ("V", "xyz"), ("Q", "sxyz"), ("A", "xyz"), ("W", "xyz")):
            for k, comp in enumerate(comps):
                assert got[f"{bone}.{q}.{comp}"] == np.float32(getattr(calc, q)[0, b, k])
    assert got["contact.left"] == np.float32(calc.contact[0, 0]) and got["contact.right"] == np.float32(calc.contact[0, 1])


@settings(max_examples=40, deadline=None)
@given(actor=st.text(max_size=30), joint=st.text(min_size=1, max_size=20))
def test_any_actor_or_joint_name_gives_a_readable_description(actor: str, joint: str) -> None:
    """Names come from the network and from files: whatever they hold, the stream's XML parses and keeps every other character."""
    sk = Skeleton(("Hips", joint if joint != "Hips" else "Hips2"), (-1, 0), np.zeros((2, 3)), (("Yrotation",), ("Xrotation",)))
    sink = LslSink(prefix="p", hub="h")
    for lay in (bvh_layout(actor, sk, 0.01), calc_layout(actor, sk, sk.joints, 0.01)):
        root = desc_xml(sink.stream_info(lay))
        assert root.findtext("name") == xml_text(lay.name)
        assert root.findtext("desc/setup/name") == xml_text(actor)
        labels = [c.findtext("label") for c in root.iterfind("desc/channels/channel")]
        assert labels == lay.labels and len(labels) == lay.channel_count
    assert xml_text("a\x00b\x1fc\ud800d\te\r\n") == "a\ufffdb\ufffdc\ufffdd\te\ufffd\n"


# ------------------------------------------------------------------ the clock
def test_stamp_clock_maps_receipt_times_onto_the_lsl_clock_and_keeps_their_steps() -> None:
    clock = StampClock(pylsl.local_clock)
    offset = clock_offset()
    stamps = [time.time_ns() - 3_000_000 + k * 8_333_333 // 10 for k in range(5)]  # received in the last few ms
    times = [clock.to_lsl(s) for s in stamps]
    assert clock.rebased == 0
    for s, t in zip(stamps, times):
        assert t - s * 1e-9 == pytest.approx(offset, abs=2e-3)
    np.testing.assert_allclose(np.diff(times), np.diff(stamps) * 1e-9, atol=1e-6)


def test_stamp_clock_anchors_old_stamps_at_now_and_keeps_their_steps() -> None:
    clock = StampClock(pylsl.local_clock, max_lag=2.0)
    recorded = time.time_ns() - 86_400 * 10**9  # a recording made a day ago, replayed now
    before = pylsl.local_clock()
    first = clock.to_lsl(recorded)
    after = pylsl.local_clock()
    assert before <= first <= after and clock.anchored and clock.rebased == 1
    steps = [clock.to_lsl(recorded + k * 10_000_000) for k in range(1, 4)]
    np.testing.assert_allclose(np.diff([first, *steps]), 0.01, atol=1e-6)
    assert clock.rebased == 1
    # live frames again: back on the wall clock
    live = time.time_ns()
    t = clock.to_lsl(live)
    assert not clock.anchored and clock.rebased == 2
    assert t - live * 1e-9 == pytest.approx(clock_offset(), abs=2e-3)


def test_stamp_clock_follows_a_wall_clock_that_is_set() -> None:
    jump = [0]
    wall = lambda: time.time_ns() + jump[0]  # noqa: E731 - the system clock, set forward by ``jump``
    clock = StampClock(pylsl.local_clock, wall_ns=wall, check_every=0.0)
    before = clock.to_lsl(wall())
    jump[0] = 3_600 * 10**9  # the wall clock is set an hour ahead
    after = clock.to_lsl(wall())
    assert clock.rebased == 1
    assert 0 <= after - before < 0.5  # LSL time goes on; it does not jump the hour


# ------------------------------------------------------------------ options
def test_options_from_uri_and_their_errors() -> None:
    sink = sink_from_uri("lsl:lab?kinds=bvh&hub=rig1&chunk_size=4&max_buffered=30")
    assert isinstance(sink, LslSink)
    assert (sink.prefix, sink.kinds, sink.hub, sink.chunk_size, sink.max_buffered) == ("lab", ("bvh",), "rig1", 4, 30)
    assert sink.name == "lsl:lab"
    default = sink_from_uri("lsl:")
    assert isinstance(default, LslSink) and default.prefix == "axisbridge" and default.kinds == ("bvh", "calc") and default.hub
    for uri, key in (
        ("lsl:?kinds=bvh,quats", "kinds"),
        ("lsl:?kinds=", "kinds"),
        ("lsl:?chunk_size=-1", "chunk_size"),
        ("lsl:?max_buffered=x", "max_buffered"),
        ("lsl:?prefix=%20", "prefix"),
        ("lsl:?rate=120", "rate"),
    ):
        with pytest.raises(ConfigError) as info:
            sink_from_uri(uri)
        assert info.value.key == key, uri
        assert f"{key}:" in str(info.value)


def _cli_without_pylsl(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    # sys.modules["pylsl"] = None makes "import pylsl" raise ImportError, as when it is not installed
    code = f"import sys; sys.modules['pylsl'] = None\nfrom axisbridge.cli.main import main\nraise SystemExit(main({args!r}))\n"
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("how", ["uri", "config"])
def test_without_pylsl_the_sink_exits_2_with_the_install_line(tmp_path: Path, how: str) -> None:
    args = ["serve", "--sink", "lsl:", "--duration", "5"] if how == "uri" else ["serve", "-c", str(ROOT / "configs" / "lsl.toml")]
    proc = _cli_without_pylsl(args + ["--no-status"], tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and INSTALL_HINT in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_without_pylsl_building_the_sink_raises_the_typed_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pylsl", None)
    with pytest.raises(ExtraNotInstalledError, match=r"axisbridge\[lsl\]") as info:
        LslSink()
    assert isinstance(info.value, ImportError)


# ------------------------------------------------------------------ a real hub, real inlets
async def test_hub_on_the_demo_streams_every_frame_with_labels_values_and_times() -> None:
    prefix = unique("demo")
    sink = LslSink(prefix=prefix, hub="testhub")
    collect = CollectSink(queue=4096)
    hub = Hub([source_from_uri("replay:@demo")], [sink, collect])
    run = asyncio.create_task(hub.run(duration=6.0))
    try:
        bvh_info = await resolve(f"{prefix} {DEMO_ACTOR} bvh")
        calc_info = await resolve(f"{prefix} {DEMO_ACTOR} calc")
        bvh_in, calc_in = pylsl.StreamInlet(bvh_info, max_buflen=30), pylsl.StreamInlet(calc_info, max_buflen=30)
        bvh_full = await asyncio.to_thread(bvh_in.info, 5.0)
        calc_full = await asyncio.to_thread(calc_in.info, 5.0)
        await asyncio.to_thread(bvh_in.open_stream, 5.0)
        await asyncio.to_thread(calc_in.open_stream, 5.0)
        bvh_rows, bvh_ts = await pull(bvh_in, 120)
        calc_rows, calc_ts = await pull(calc_in, 120)
        live = sink.stats()
        del bvh_in, calc_in  # before the outlets go (see INLETS_FIRST)
    finally:
        hub.stop()
        await asyncio.wait_for(run, 20)
    sk = DEMO.skeleton

    # the stream: name, type, source_id, rate, channels
    assert bvh_full.type() == calc_full.type() == "MoCap"
    assert bvh_full.source_id().startswith(f"{prefix}@testhub/{DEMO_ACTOR}/bvh/")
    assert bvh_full.nominal_srate() == pytest.approx(1 / DEMO.frame_time)
    assert bvh_full.channel_count() == sk.n_channels
    assert bvh_full.get_channel_labels() == list(sk.channel_names)
    assert set(bvh_full.get_channel_units()) == {"centimeters", "degrees"}
    assert bvh_full.get_channel_types()[:6] == ["PositionX", "PositionY", "PositionZ", "OrientationH", "OrientationP", "OrientationR"]
    bones = collect.received[0].frame.calc.bones  # type: ignore[union-attr]
    assert calc_full.channel_count() == len(bones) * 16 + 2
    assert calc_full.get_channel_labels()[:4] == [f"{bones[0]}.X.x", f"{bones[0]}.X.y", f"{bones[0]}.X.z", f"{bones[0]}.V.x"]

    # the skeleton and the acquisition in the description
    for full in (bvh_full, calc_full):
        root = desc_xml(full)
        objects = root.findall("desc/setup/objects/object")
        assert [o.findtext("label") for o in objects] == list(sk.joints)
        assert [int(o.findtext("parent_index") or "") for o in objects] == list(sk.parents)
        offsets = [[float(o.findtext(f"offset/{a}") or "nan") for a in "XYZ"] for o in objects]
        np.testing.assert_array_equal(offsets, sk.offsets)
        assert [o.findtext("channels") for o in objects] == [" ".join(c) for c in sk.channels]
        assert root.findtext("desc/setup/name") == DEMO_ACTOR
        assert root.findtext("desc/setup/rotation_order") == sk.rotation_order
        assert root.findtext("desc/acquisition/manufacturer") == "Noitom"

    # every sample is a frame's values (float32), at its stamp_ns on the LSL clock
    frames = [p.frame for p in collect.received if p.frame is not None]
    by_bvh = {np.asarray(f.values, np.float32).tobytes(): f for f in frames}
    by_calc = {calc_sample(f.calc, np.zeros((1, len(bones) * 16 + 2), np.float32)).tobytes(): f for f in frames}  # type: ignore[arg-type]
    offset = clock_offset()
    for rows, ts, table in ((bvh_rows, bvh_ts, by_bvh), (calc_rows, calc_ts, by_calc)):
        matched = [table.get(row.tobytes()) for row in rows]
        assert all(f is not None for f in matched), sum(f is None for f in matched)
        stamps = np.array([f.stamp_ns for f in matched], dtype=np.int64)  # type: ignore[union-attr]
        assert np.all(np.diff([f.frame for f in matched]) == 1)  # type: ignore[union-attr]
        np.testing.assert_allclose(np.diff(ts), np.diff(stamps) * 1e-9, atol=1e-6)
        np.testing.assert_allclose(ts - stamps * 1e-9, offset, atol=5e-3)
    assert sink.counters["skipped"] == 0 and sink.counters["outlets_made"] == 2
    assert live["outlets"] == 2 and live["subscribers"] == 2 and live["rebased"] == 0


class _SwitchSource(Source):
    """Frames of one actor on ``first``, then on ``second`` (another skeleton): the hub and pipeline run them for real."""

    def __init__(self, first: Skeleton, second: Skeleton, n: int, values: list[np.ndarray]) -> None:
        super().__init__()
        self.first, self.second, self.n, self.values = first, second, n, values
        self.switched = asyncio.Event()
        self.go_on = asyncio.Event()

    async def frames(self) -> AsyncIterator[Frame]:
        self.state = SourceState.STREAMING
        for i in range(4 * self.n):
            if i == self.n:
                self.switched.set()
                await self.go_on.wait()
            sk = self.first if i < self.n else self.second
            yield Frame.now("sw", sk, i, i / 100, values=self.values[i], frame_time=0.01)
            await asyncio.sleep(0.01)
        self.state = SourceState.FINISHED


async def test_a_new_skeleton_for_an_actor_makes_a_new_stream() -> None:
    prefix = unique("sw")
    first = axis_neuron_skeleton(name="sw")
    second = axis_neuron_skeleton(with_displacement=True, name="sw")
    assert second.n_channels != first.n_channels
    rng = np.random.default_rng(3)
    n = 40
    values = [rng.uniform(-40, 40, first.n_channels) for _ in range(n)] + [rng.uniform(-40, 40, second.n_channels) for _ in range(3 * n)]
    source = _SwitchSource(first, second, n, values)
    sink = LslSink(prefix=prefix, kinds=["bvh"], hub="h")
    hub = Hub([source], [sink], drain_timeout=5.0)
    run = asyncio.create_task(hub.run(duration=20.0))
    try:
        old = await resolve(f"{prefix} sw bvh")
        await asyncio.wait_for(source.switched.wait(), 10)
        source.go_on.set()

        async def new_stream() -> Any:
            while True:
                found = await asyncio.to_thread(pylsl.resolve_byprop, "name", f"{prefix} sw bvh", 1, 1.0)
                fresh = [s for s in found if s.source_id() != old.source_id()]
                if fresh:
                    return fresh[0]

        new = await asyncio.wait_for(new_stream(), 10)
        inlet = pylsl.StreamInlet(new)
        await asyncio.to_thread(inlet.open_stream, 5.0)
        rows, _ts = await pull(inlet, 10)
        del inlet  # before the outlets go (see INLETS_FIRST)
    finally:
        await asyncio.wait_for(run, 30)
    assert old.channel_count() == first.n_channels and new.channel_count() == second.n_channels
    assert new.source_id().startswith(f"{prefix}@h/sw/bvh/")
    known = {np.asarray(v, np.float32).tobytes() for v in values[n:]}
    assert all(r.tobytes() in known for r in rows)
    assert sink.counters["outlets_made"] == 2 and sink.counters["outlets_replaced"] == 1
    # the old stream is gone
    names = await asyncio.to_thread(pylsl.resolve_byprop, "source_id", old.source_id(), 1, 1.0)
    assert names == []


async def test_a_replayed_recording_gets_times_at_now_with_its_own_steps() -> None:
    """Frames whose stamp_ns is a day old (an MCAP replay keeps the recorded ones) are anchored at now."""
    prefix = unique("old")
    sk = axis_neuron_skeleton(name="rec")
    sink = LslSink(prefix=prefix, kinds=["bvh"], hub="h")
    await sink.start()
    try:
        day_ago = time.time_ns() - 86_400 * 10**9
        frames = [
            Frame("rec", sk, i, i / 100, day_ago + i * 10_000_000, values=np.full(sk.n_channels, float(i)), frame_time=0.01)
            for i in range(60)
        ]
        await sink.publish(Publication([], frames[0]))
        info = await resolve(f"{prefix} rec bvh")
        inlet = pylsl.StreamInlet(info)
        await asyncio.to_thread(inlet.open_stream, 5.0)
        before = pylsl.local_clock()
        for f in frames[1:]:
            await sink.publish(Publication([], f))
        after = pylsl.local_clock()
        rows, ts = await pull(inlet, 59)
        del inlet  # before the outlets go (see INLETS_FIRST)
    finally:
        await sink.stop()
    np.testing.assert_array_equal(rows[:, 0], np.arange(1, 60, dtype=np.float32))
    np.testing.assert_allclose(np.diff(ts), 0.01, atol=1e-6)  # the recorded steps
    assert ts[0] >= before - 1.0 and ts[0] <= after
    assert sink.stats()["rebased"] == 1  # once, at the first frame


def test_serve_with_the_example_config_offers_both_streams(tmp_path: Path, lsl_config: Path) -> None:
    """``axisbridge serve -c configs/lsl.toml`` (a real process) on the demo: an inlet here resolves and reads both streams."""
    env = {**subprocess_env(), "LSLAPICFG": str(lsl_config)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "axisbridge", "serve", "-c", str(ROOT / "configs" / "lsl.toml"), "--duration", "8", "--no-status"],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        for kind in ("bvh", "calc"):
            found = pylsl.resolve_byprop("name", f"axisbridge {DEMO_ACTOR} {kind}", 1, 8.0)
            assert found, kind
            inlet = pylsl.StreamInlet(found[0])
            inlet.open_stream(5.0)
            sample, ts = inlet.pull_sample(timeout=5.0)
            assert sample is not None and len(sample) == found[0].channel_count()
            assert ts == pytest.approx(pylsl.local_clock(), abs=1.0)
            del inlet  # before the outlets go (see INLETS_FIRST)
    finally:
        proc.terminate()
        _out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    start = err.splitlines()[0]
    assert "lsl:axisbridge" in start
    assert "listening on all interfaces: lsl://0.0.0.0:16571" in start  # liblsl binds every interface (docs/security.md)


async def test_a_hub_started_again_resumes_the_same_stream_for_a_recovering_inlet() -> None:
    """LabRecorder's inlets recover a lost stream by its source_id: a new sink with the same options offers the same one."""
    prefix = unique("again")
    sk = axis_neuron_skeleton(name="rec")
    name = f"{prefix} again bvh"

    async def serve(first: int, enough: asyncio.Event, up: asyncio.Event) -> str:
        """A sink's life: frames ``first``, ``first + 1``, ... every 10 ms until ``enough`` (at most 5 s)."""
        sink = LslSink(prefix=prefix, kinds=["bvh"], hub="h")
        await sink.start()
        try:
            for i in range(first, first + 500):
                values = np.full(sk.n_channels, float(i))
                await sink.publish(Publication([], Frame.now("again", sk, i, i / 100, values=values, frame_time=0.01)))
                up.set()
                if enough.is_set():
                    break
                await asyncio.sleep(0.01)
            return str(sink._actors["again"].outlets["bvh"].layout.source_id)
        finally:
            await sink.stop()

    enough_a, up_a = asyncio.Event(), asyncio.Event()
    first_run = asyncio.create_task(serve(0, enough_a, up_a))
    await asyncio.wait_for(up_a.wait(), 10)
    info = await resolve(name)
    inlet = pylsl.StreamInlet(info, recover=True)
    await asyncio.to_thread(inlet.open_stream, 5.0)
    rows_a, _ = await pull(inlet, 20)
    enough_a.set()
    id_a = await first_run

    enough_b, up_b = asyncio.Event(), asyncio.Event()
    second_run = asyncio.create_task(serve(1000, enough_b, up_b))

    async def resumed() -> np.ndarray:
        while True:
            rows, _ = await asyncio.to_thread(inlet.pull_chunk, 0.5)
            fresh = [r for r in rows if r[0] >= 1000]
            if fresh:
                return np.asarray(fresh, np.float32)

    try:
        rows_b = await asyncio.wait_for(resumed(), 10)
        inlet = None  # destroyed before its outlet goes (see INLETS_FIRST): it recovered once on purpose, not again
    finally:
        enough_b.set()
        id_b = await second_run
    assert id_a == id_b == info.source_id()
    assert np.all(rows_a[:, 0] < 1000)
    assert np.all(rows_b == rows_b[:, :1])
