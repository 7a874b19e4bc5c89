"""The hub's stage profile: marks along a frame's way, their summary, ``serve --profile``.

Real parts: a replay of the bundled demo into a real ZeroMQ PUB sink and a
real OSC sink on loopback, status read back from the hub; the CLI test runs
the real ``axisbridge serve`` process.
"""

from __future__ import annotations

import asyncio
import re
import socket
import subprocess
import sys

import numpy as np
import pytest
from _sockets import free_port

from axisbridge.data import demo_path
from axisbridge.formats.bvh import read_bvh
from axisbridge.hub.hub import Hub
from axisbridge.hub.profile import DEQUEUE, DUE, ENCODE, FILL, INGEST, STAMP, StageProfile, format_summary
from axisbridge_plugins.sinks.osc import OscSink
from axisbridge_plugins.sinks.zmq import ZmqSink
from axisbridge_plugins.sources.replay import ReplaySource

FIXED_STAGES = ["wake-up", "to hub", "queue", "pipeline", "encode"]


def test_the_summary_is_the_time_between_consecutive_marks() -> None:
    prof = StageProfile(["a", "b"], capacity=8)
    gaps = np.array([10, 20, 30, 40, 50]) * 1_000  # ns from each mark to the next: due -> stamp, ..., fill -> encode
    for k in range(5):  # row k's gaps are (k + 1) times those; sink a 10 us and sink b 25 us after the encode
        r = prof.begin(0, 0)
        base = 1_000_000_000 + k * 1_000_000
        prof.marks[r, : ENCODE + 1] = base + np.r_[0, np.cumsum(gaps * (k + 1))]
        encode = int(prof.marks[r, ENCODE])
        prof.mark(r, prof.sink_column(0), encode + 10_000)
        prof.mark(r, prof.sink_column(1), encode + 25_000)
    stages = prof.summary()["stages_us"]
    assert list(stages) == [*FIXED_STAGES, "a", "b", "stamp -> a", "stamp -> b"]
    for name, gap in zip(FIXED_STAGES, gaps, strict=True):
        d = gap * np.arange(1, 6) / 1e3  # us, the five rows
        p50, p99 = np.percentile(d, (50, 99))
        assert stages[name] == {"n": 5, "p50": round(p50, 1), "p99": round(p99, 1), "max": round(d.max(), 1)}, name
    assert stages["a"]["p50"] == 10.0 and stages["b"]["p50"] == 25.0
    to_encode = (gaps[1:].sum() * np.arange(1, 6)) / 1e3  # stamp -> encode, us
    assert stages["stamp -> a"]["p50"] == round(float(np.median(to_encode)) + 10.0, 1)
    assert stages["stamp -> b"]["max"] == round(float(to_encode.max()) + 25.0, 1)


def test_unset_marks_and_other_timelines_are_not_counted_and_the_ring_keeps_the_newest() -> None:
    prof = StageProfile(["sink"], capacity=4)
    now = 2_000_000_000_000
    r = prof.begin(0, now - 5_000_000_000)  # a replayed recording's stamp: 5 s old, not a stage
    prof.marks[r, INGEST:] = now
    assert "to hub" not in prof.summary()["stages_us"]
    assert "wake-up" not in prof.summary()["stages_us"]  # not paced: due 0
    assert prof.summary()["stages_us"]["stamp -> sink"]["p50"] == 0.0  # from the ingest mark instead
    for k in range(6):
        r = prof.begin(now, now + 1000 * k)
    summary = prof.summary()
    assert summary["frames"] == 4
    assert sorted(prof.marks[:, STAMP] - now) == [2000, 3000, 4000, 5000]
    assert "queue" not in summary["stages_us"]  # never dequeued


def test_report_covers_the_rows_since_the_last_report() -> None:
    prof = StageProfile([], capacity=16)
    for _ in range(3):
        prof.begin(1, 2)
    assert prof.report()["frames"] == 3
    prof.begin(1, 2)
    assert prof.report()["frames"] == 1
    assert prof.report()["frames"] == 0
    assert format_summary(prof.report()) == ["no frame went through the hub"]


@pytest.mark.asyncio
async def test_a_profiled_hub_marks_every_stage_in_order_and_reports_it_in_status() -> None:
    statuses: list[dict] = []
    port = free_port()
    zmq_sink = ZmqSink(port=port)
    osc_sink = OscSink(port=free_port(socket.SOCK_DGRAM))
    hub = Hub(
        [ReplaySource(str(demo_path()), loop=True)], [zmq_sink, osc_sink], status_interval=0.25, on_status=statuses.append, profile=True
    )
    await hub.run(1.2)
    prof = hub.profile
    assert prof is not None and prof.rows > 100  # 120 Hz for 1.2 s
    m = prof.marks[: prof.rows]
    done = m[:, prof.sink_column(1)] > 0
    assert done.sum() > 100
    m = m[done]
    order = [DUE, STAMP, INGEST, DEQUEUE, FILL, ENCODE, prof.sink_column(0)]
    assert np.all(np.diff(m[:, order], axis=1) >= 0), "a mark earlier than the one before it"
    assert np.all(m[:, prof.sink_column(1)] >= m[:, prof.sink_column(0)])  # the inline OSC sink, after ZeroMQ's send
    # the replay's deadlines are 1/120 s apart: the due marks keep that step exactly (to rounding)
    steps = np.diff(m[:, DUE]) / 1e9
    assert np.median(steps) == pytest.approx(1 / 120, abs=2e-6)
    reported = [s["profile"] for s in statuses if "profile" in s]
    assert reported and sum(r["frames"] for r in reported) <= prof.rows
    stages = reported[-1]["stages_us"]
    names = [f"zmq+tcp://127.0.0.1:{port}", osc_sink.name]  # as the hub named its sinks when it was built
    assert list(stages) == [*FIXED_STAGES, *names, *(f"stamp -> {n}" for n in names)]
    assert all(s["p50"] <= s["p99"] <= s["max"] for s in stages.values())


def test_serve_profile_prints_the_stage_table_at_exit() -> None:
    port, udp = free_port(), free_port(socket.SOCK_DGRAM)
    out = subprocess.run(
        [sys.executable, "-m", "axisbridge", "serve", "--no-status", "--profile", "--duration", "1.5",
         "--sink", f"zmq+tcp://127.0.0.1:{port}", "--sink", f"osc://127.0.0.1:{udp}"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    lines = out.stderr.splitlines()
    head = next(i for i, line in enumerate(lines) if "profile of the last" in line)
    rows = [re.fullmatch(r"\s*(.*?)\s+(\d+)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)", line) for line in lines[head + 2 :]]
    table = {r.group(1): int(r.group(2)) for r in rows if r is not None}
    for stage in ["wake-up", "to hub", "queue", "pipeline", "encode", f"zmq+tcp://127.0.0.1:{port}", f"osc://127.0.0.1:{udp}"]:
        assert table.get(stage, 0) > 100, (stage, out.stderr)


def test_every_frame_of_a_replay_gets_a_complete_row() -> None:
    n_frames = read_bvh(demo_path()).n_frames

    async def main() -> tuple[StageProfile | None, int]:
        sink = ZmqSink(port=free_port())
        hub = Hub([ReplaySource(str(demo_path()), speed=4.0)], [sink], profile=True)
        await hub.run(60)
        return hub.profile, sink.sent

    prof, sent = asyncio.run(main())
    assert prof is not None and prof.rows == n_frames
    assert sent >= 2 * n_frames  # bvh + calc of every frame (plus skeletons)
    assert np.all(prof.marks[:n_frames] > 0), "a frame with a mark missing"


@pytest.mark.asyncio
async def test_a_batch_goes_to_the_first_sink_whole_before_the_next_sink_starts() -> None:
    """Two actors on one deadline grid make one batch: both ZeroMQ sends come before the (inline) OSC encode of either."""
    sources = [ReplaySource(str(demo_path()), loop=True, actor=a) for a in ("a", "b")]
    hub = Hub(sources, [ZmqSink(port=free_port()), OscSink(port=free_port(socket.SOCK_DGRAM))], profile=True)
    await hub.run(2.0)
    prof = hub.profile
    assert prof is not None
    m = prof.marks[: prof.rows]
    m = m[m[:, prof.sink_column(1)] > 0]
    batches = [m[m[:, DEQUEUE] == d] for d in np.unique(m[:, DEQUEUE])]
    pairs = [b for b in batches if len(b) >= 2]
    assert len(pairs) >= 20  # most of the 240 ticks carry both actors' frames (fewer on a loaded machine)
    for b in pairs:
        assert b[:, prof.sink_column(0)].max() <= b[:, prof.sink_column(1)].min()
