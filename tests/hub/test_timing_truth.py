"""Published t, V and A are the input's own: checked against the numbers in the files, not against our code.

Every expectation here is computed from the BVH text itself (its root's
position columns and its ``Frame Time``), with plain finite differences:
V_i = (x_i - x_{i-1}) / dt (the causal backward difference, in N-E-D
metres), |A_i| = |(x_i - 2 x_{i-1} + x_{i-2}) / dt^2 + g up| / g (the
specific force's magnitude, which no axis convention changes). At a break
(docs/protocol.md "Breaks") a new epoch starts: V is 0 on its first frame
and A gravity alone on its first two, and no derivative spans the seam.
"""

from __future__ import annotations

import asyncio
import contextlib
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zmq
from _paths import TESTS
from _sockets import free_port, tcp_server
from _waiting import wait_until

import axisbridge as ab
from axisbridge.data import demo_path
from axisbridge.hub.hub import Hub
from axisbridge.model.frame import Frame
from axisbridge.protocols import payload
from axisbridge_plugins.sinks.zmq import ZmqSink
from axisbridge_plugins.sources.zmq import ZmqSource

PY = sys.executable
GRAVITY = 9.80665


def root_positions(path: Path) -> tuple[np.ndarray, float]:
    """The root's (x, y, z) position columns (cm, BVH axes) and the Frame Time, read from the file's text."""
    lines = path.read_text().splitlines()
    root = next(i for i, ln in enumerate(lines) if ln.strip().startswith("ROOT"))
    chans = next(ln.split() for ln in lines[root:] if ln.strip().startswith("CHANNELS"))[2:]
    cols = [chans.index(c) for c in ("Xposition", "Yposition", "Zposition")]
    k = next(i for i, ln in enumerate(lines) if ln.startswith("Frame Time:"))
    dt = float(lines[k].split(":")[1])
    rows = np.array([[float(v) for v in ln.split()] for ln in lines[k + 1 :] if ln.strip()])
    return rows[:, cols], dt


def expected_root(x_cm: np.ndarray, dt: float, rows: np.ndarray, age: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """V (N-E-D m/s) and |A| (g) of the root at file ``rows``, ``age`` frames into their epochs (0: the first)."""
    x = x_cm / 100.0
    v = (x[rows] - x[rows - 1]) / dt
    a = (x[rows] - 2 * x[rows - 1] + x[rows - 2]) / dt**2 + np.array([0.0, GRAVITY, 0.0])
    v_ned = np.stack([v[:, 0], v[:, 2], -v[:, 1]], axis=-1)
    v_ned[age < 1] = 0.0
    a_norm = np.linalg.norm(a, axis=-1) / GRAVITY
    a_norm[age < 2] = 1.0
    return v_ned, a_norm


def file_maxima(x_cm: np.ndarray, dt: float) -> tuple[float, float]:
    """The largest root speed (m/s) and specific force (g) anywhere inside the file."""
    rows = np.arange(2, len(x_cm))
    v, a = expected_root(x_cm, dt, rows, rows)
    return float(np.linalg.norm(v, axis=-1).max()), float(a.max())


def epoch_ages(epochs: np.ndarray) -> np.ndarray:
    """Frames since the start of each message's epoch (the messages being consecutive)."""
    age = np.zeros(len(epochs), dtype=np.int64)
    for i in range(1, len(epochs)):
        age[i] = 0 if epochs[i] != epochs[i - 1] else age[i - 1] + 1
    return age


@pytest.fixture
def sub() -> Iterator[zmq.Socket]:
    ctx = zmq.Context()
    s = ctx.socket(zmq.SUB)
    s.setsockopt(zmq.SUBSCRIBE, b"calc/")
    s.setsockopt(zmq.SUBSCRIBE, b"skeleton/")
    s.setsockopt(zmq.LINGER, 0)
    s.setsockopt(zmq.RCVHWM, 100000)
    s.setsockopt(zmq.RECONNECT_IVL, 10)  # connected before the hub binds: join within milliseconds of its start
    yield s
    s.close()
    ctx.term()


def run_and_receive(args: list[str], s: zmq.Socket, timeout: float = 60) -> tuple[list[dict], list[dict]]:
    """Run the CLI to its end, reading every calc/ and skeleton/ message it publishes meanwhile."""
    proc = subprocess.Popen([PY, "-m", "axisbridge", *args], stderr=subprocess.PIPE, text=True)
    calc, skel = [], []
    end = time.monotonic() + timeout
    try:
        while time.monotonic() < end:
            if s.poll(100):
                topic, body = s.recv_multipart()
                (calc if topic.startswith(b"calc/") else skel).append(payload.decode(body))
            elif proc.poll() is not None:
                break
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    return calc, skel


def hips_vectors(calc: list[dict], bones: list[str]) -> tuple[np.ndarray, np.ndarray]:
    k = bones.index(next(b for b in bones if b.lower().endswith("hips")))
    return np.array([m["V"][k] for m in calc], dtype=np.float64), np.array([np.linalg.norm(m["A"][k]) for m in calc])


def test_a_30_hz_replay_publishes_its_own_steps_and_speeds(sub: zmq.Socket) -> None:
    """mixamo_zyx is 30 Hz: t steps its Frame Time, the hips' V is the file's own (the bug: 3.8x, from a stale 1/120)."""
    path = TESTS / "data" / "mixamo_zyx.bvh"
    port = free_port()
    sub.connect(f"tcp://127.0.0.1:{port}")
    time.sleep(0.3)
    calc, skel = run_and_receive(["serve", "--source", f"replay:{path}", "--sink", f"zmq+tcp://127.0.0.1:{port}", "--no-status"], sub)
    x, dt = root_positions(path)
    assert skel and skel[0]["frame_time"] == pytest.approx(dt, rel=1e-12)
    frames = np.array([m["frame"] for m in calc])
    assert frames.tolist() == list(range(frames[0], len(x))) and frames[0] < 15  # the subscriber joined within the first frames
    np.testing.assert_allclose(np.diff([m["t"] for m in calc]), dt, rtol=1e-9)
    assert {m["epoch"] for m in calc} == {0}
    rows = frames[frames >= 2]
    V, A = hips_vectors([m for m in calc if m["frame"] >= 2], skel[0]["calc_bones"])
    want_v, want_a = expected_root(x, dt, rows, rows)
    np.testing.assert_allclose(V, want_v, atol=2e-4)
    np.testing.assert_allclose(A, want_a, atol=2e-4)
    speed = np.linalg.norm(V, axis=-1)
    assert 0.5 < np.median(speed) < 1.5  # the file's own walking speed, about 0.9 m/s (not 3.4)


def test_a_looped_replay_breaks_at_the_seam_without_a_spike(sub: zmq.Socket) -> None:
    """The default serve's take in a loop: each pass is a new epoch; V and A never span the seam (the bug: 45 m/s, 1147 g)."""
    demo = demo_path()
    port = free_port()
    sub.connect(f"tcp://127.0.0.1:{port}")
    time.sleep(0.3)
    calc, skel = run_and_receive(
        ["replay", "@demo", "--loop", "--speed", "4", "--duration", "3.4", "--no-status", "--sink", f"zmq+tcp://127.0.0.1:{port}"], sub
    )
    x, dt = root_positions(demo)
    n = len(x)
    frames = np.array([m["frame"] for m in calc])
    epochs = np.array([m["epoch"] for m in calc])
    seam = int(np.flatnonzero(np.diff(frames) < 0)[0]) + 1
    assert frames[seam] == 0 and frames[seam - 1] == n - 1 and (np.diff(frames) != 1).sum() == 1  # one seam, nothing lost
    assert set(epochs[:seam]) == {0} and set(epochs[seam:]) == {1}  # the second pass is a new epoch
    t = np.array([m["t"] for m in calc])
    assert np.all(np.diff(t) > 0)  # t keeps increasing across the seam: one timeline
    V, A = hips_vectors(calc, skel[0]["calc_bones"])
    want_v, want_a = expected_root(x, dt, np.maximum(frames, 2), frames)  # each pass's epoch starts at its row 0
    rows = frames
    sel = rows >= 2
    np.testing.assert_allclose(V[sel], want_v[sel], atol=2e-4)
    np.testing.assert_allclose(A[sel], want_a[sel], atol=5e-4)
    assert np.all(V[rows == 0] == 0) and np.allclose(A[rows <= 1], 1.0, atol=1e-6)  # a new epoch: rest values, no spike
    vmax, amax = file_maxima(x, dt)
    assert np.linalg.norm(V, axis=-1).max() <= vmax + 1e-3 and A.max() <= amax + 1e-3  # nothing beyond the file's own


def _short_take(tmp_path: Path, frames: int = 180) -> Path:
    out = tmp_path / "short.bvh"
    ab.save(ab.load(demo_path()).slice(0, frames), out)
    return out


def _read_recording(path: Path) -> tuple[list[dict], list[dict]]:
    """calc/ and skeleton/ messages of an MCAP file, read with the mcap package and msgpack alone."""
    from mcap.reader import make_reader

    calc, skel = [], []
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            if channel.topic.startswith(("calc/", "skeleton/")):
                d = msgpack.unpackb(message.data, raw=False)
                for key in ("V", "A"):
                    if key in d:
                        d[key] = np.frombuffer(d[key], "<f4").reshape(-1, 3)
                (calc if channel.topic.startswith("calc/") else skel).append(d)
    return calc, skel


def test_the_record_recipe_beside_simulate_axis_records_true_t_v_and_a(tmp_path: Path) -> None:
    """README: ``axisbridge record session.mcap --source "axis+tcp://127.0.0.1:7001"`` (no frame_time) at 120 Hz.

    The rate is measured (1/120 s, said in one line); the simulator loops a 1.5 s take with FrameIndex
    counting on, so each loop is a jump in the motion itself: a break, a new epoch, no spike.
    """
    take = _short_take(tmp_path)
    x, dt = root_positions(take)
    n = len(x)
    with subprocess.Popen(
        [PY, "-m", "axisbridge", "simulate", "axis", "--file", str(take), "--bvh-port", "0", "--calc-port", "0", "--duration", "30"],
        stderr=subprocess.PIPE,
        text=True,
    ) as sim:
        try:
            assert sim.stderr is not None
            line = sim.stderr.readline()
            port = int(line.split("bvh on tcp://127.0.0.1:")[1].split(",")[0].split()[0])
            rec = tmp_path / "session.mcap"
            done = subprocess.run(
                [PY, "-m", "axisbridge", "record", str(rec), "--source", f"axis+tcp://127.0.0.1:{port}", "--duration", "4"],
                capture_output=True,
                text=True,
                timeout=60,
            )
        finally:
            sim.terminate()
    assert done.returncode == 0, done.stderr
    assert "frame_time 1/120 s (the nearest common rate" in done.stderr
    calc, skel = _read_recording(rec)
    assert skel[0]["frame_time"] == 1 / 120
    frames = np.array([m["frame"] for m in calc])
    assert np.all(np.diff(frames) == 1) and len(frames) > 2 * n  # every frame, the held first second too, and two seams or more
    t = np.array([m["t"] for m in calc])
    np.testing.assert_allclose(t, frames / 120, rtol=1e-12)  # t is FrameIndex / 120 from the first recorded frame on
    epochs = np.array([m["epoch"] for m in calc])
    rows = frames % n
    starts = np.flatnonzero(np.diff(epochs) != 0) + 1
    assert set(rows[starts]) == {0} and len(starts) == int((rows[1:] == 0).sum())  # a new epoch exactly at each loop
    age = epoch_ages(epochs)
    k = [b.lower().endswith("hips") for b in skel[0]["calc_bones"]].index(True)
    V = np.array([m["V"][k] for m in calc], dtype=np.float64)
    A = np.array([np.linalg.norm(m["A"][k]) for m in calc])
    want_v, want_a = expected_root(x, dt, np.maximum(rows, 2), age)
    inner = (rows >= 2) & (age >= 2)
    np.testing.assert_allclose(V[inner], want_v[inner], atol=2e-4)
    np.testing.assert_allclose(A[inner], want_a[inner], atol=5e-4)
    assert np.all(V[age == 0] == 0) and np.allclose(A[age <= 1], 1.0, atol=1e-6)
    vmax, amax = file_maxima(x, dt)
    assert np.linalg.norm(V, axis=-1).max() <= vmax + 1e-3 and A.max() <= amax + 1e-3  # no 45 m/s, no 1147 g


async def test_non_finite_frames_never_reach_a_sink_and_restart_the_derivatives() -> None:
    """An upstream hub sends NaN and infinity: the frames are dropped and counted; the next good frame starts a new epoch."""
    take = ab.load(demo_path()).slice(0, 40)
    up_port, down_port = free_port(), free_port()
    ctx = zmq.asyncio.Context()
    pub = ctx.socket(zmq.PUB)
    pub.bind(f"tcp://127.0.0.1:{up_port}")
    down = ctx.socket(zmq.SUB)
    down.setsockopt(zmq.SUBSCRIBE, b"calc/")
    down.connect(f"tcp://127.0.0.1:{down_port}")
    src = ZmqSource(port=up_port)
    hub = Hub([src], [ZmqSink(port=down_port)])
    running = asyncio.create_task(hub.run())
    got: list[dict] = []

    async def read() -> None:
        while True:
            _topic, body = await down.recv_multipart()
            got.append(payload.decode(body))

    reader = asyncio.create_task(read())
    sk = take.skeleton.with_name("up")
    skel = payload.encode_skeleton("up", sk, sk.joints, 0, 0, 0.0, 1, frame_time=take.frame_time)
    try:
        await wait_until(lambda: src.state in ("waiting", "streaming"), "the zmq source")
        bad = {5: np.nan, 6: np.inf, 12: -np.inf}

        async def send(number: int, values: np.ndarray) -> None:
            frame = Frame("up", sk, number, number * take.frame_time, time.time_ns(), values, frame_time=take.frame_time)
            await pub.send_multipart([b"skeleton/up", payload.finish(skel, 0)])
            await pub.send_multipart([b"bvh/up", payload.finish(payload.encode_bvh(frame, number), 0)])
            await asyncio.sleep(take.frame_time)

        k = 0
        while not got:  # good frames until the subscribers on both sides have joined
            await send(k, take.motion[0])
            k += 1
        for i in range(take.n_frames):
            values = take.motion[i].copy()
            if i in bad:
                values[7] = bad[i]
            await send(100 + i, values)
        await wait_until(lambda: any(m["frame"] == 100 + take.n_frames - 1 for m in got), "the last frame downstream")
        stats = hub.status()["source_stats"][src.name]
    finally:
        hub.stop()
        await running
        reader.cancel()
        pub.close(0)
        down.close(0)
        ctx.term()
    seen = {m["frame"] - 100: m for m in got}
    assert not set(bad) & set(seen) and stats.get("bad_frames", 0) + stats.get("bad_messages", 0) == len(bad)
    for m in got:
        for key in ("X", "V", "Q", "A", "W"):
            assert np.isfinite(m[key]).all()
    # after each dropped frame the next good one starts a new epoch with rest derivatives
    for i, before in ((7, 4), (13, 11)):
        assert seen[i]["epoch"] == seen[before]["epoch"] + 1 and not np.any(seen[i]["V"])
    assert seen[8]["epoch"] == seen[7]["epoch"] and np.any(seen[8]["V"])


def test_the_sensor_solver_takes_v_over_the_true_step_and_breaks_where_it_cannot_bridge() -> None:
    """Raw packets: V is dX over the published t step (a lost packet: two periods); a gap not bridged is a new epoch."""
    from axisbridge.solver.body import BodySolver
    from axisbridge_simulator.sensors import SensorSimulation

    take = ab.load(demo_path()).slice(0, 240)
    sim = SensorSimulation(take, noise="none", calibration_poses=("T",))
    solver = BodySolver(take.skeleton)
    frames: list[Frame] = []
    lost_one = lost_many = None
    for p in sim.packets():
        if frames and lost_one is None and len(frames) == 30:
            lost_one = p.sequence  # one packet lost: bridged
            continue
        if lost_one is not None and lost_many is None and len(frames) == 60:
            lost_many = p.sequence
        if lost_many is not None and lost_many <= p.sequence < lost_many + solver.max_gap + 5:
            continue  # more than the solver bridges
        f = solver.push(p)
        if f is not None:
            frames.append(f)
    assert lost_one is not None and lost_many is not None
    assert all(f.frame_time == 1 / 120 for f in frames)
    by_seq = {f.frame: f for f in frames}
    for a, b in zip(frames, frames[1:]):
        assert b.calc is not None and a.calc is not None
        if b.epoch != a.epoch:
            assert not np.any(b.calc.V)
            continue
        dt = b.t - a.t  # the hub clock's step, in whole microseconds: within 1e-4 of the periods it spans
        np.testing.assert_allclose(b.calc.V * dt, b.calc.X - a.calc.X, rtol=2e-4, atol=1e-12)
    after_one = by_seq[lost_one + 1]
    before_one = by_seq[lost_one - 1]
    assert after_one.epoch == before_one.epoch and after_one.t - before_one.t == pytest.approx(2 / 120, abs=2e-6)
    after_many = next(f for f in frames if f.frame >= lost_many + solver.max_gap + 5)
    assert after_many.epoch == by_seq[lost_many - 1].epoch + 1 and not np.any(after_many.calc.V)  # type: ignore[union-attr]


def test_a_frame_whose_computed_calc_overflows_is_dropped_counted_and_the_next_one_restarts() -> None:
    """Finite input whose calc is not publishable (a joint 3e38 cm away: its V beyond float32) never reaches a sink.

    The next frame starts new derivatives with X's origin kept: its X equals a clean run's.
    """
    from axisbridge.hub.pipeline import Pipeline
    from axisbridge.model.presets import axis_neuron_skeleton

    sk = axis_neuron_skeleton(with_displacement=True)  # every joint has position channels (Axis Neuron "with displacement")
    rng = np.random.default_rng(3)
    motion = np.tile(np.concatenate([[(j * 3.0, 90.0, 1.0)] + [(0.0, 0.0, 0.0)] for j in range(sk.n_joints)]).reshape(-1), (8, 1))
    motion += rng.normal(scale=0.2, size=motion.shape)
    dirty, clean = Pipeline(), Pipeline()
    kinds = []
    for i in range(8):
        values = motion[i].copy()
        if i == 4:
            values[6 * 10 + 1] = 3e38  # joint 10's Yposition: a float32 still, its velocity is not
        f = Frame("a", sk, i, i / 120, 0, values, frame_time=1 / 120)
        err = dirty.process_many([f])[0]
        kinds.append(type(err).__name__ if err else None)
        ref = clean.process(Frame("a", sk, i, i / 120, 0, motion[i].copy(), frame_time=1 / 120))
        if i in (5, 6, 7):
            np.testing.assert_allclose(f.calc.X, ref.calc.X, atol=1e-9)  # type: ignore[union-attr]  # the origin survived
            if i == 5:
                assert f.epoch == 1 and not np.any(f.calc.V)  # type: ignore[union-attr]  # a new epoch after the drops
            else:
                assert f.epoch == 1 and np.any(f.calc.V)  # type: ignore[union-attr]
    assert kinds == [None, None, None, None, "NonFiniteFrameError", None, None, None]


async def test_an_in_place_take_looped_by_the_simulator_breaks_at_its_seam_by_its_rotations() -> None:
    """FrameIndex counts on across the simulator's loops and the root stands still: only the bones' turn is a jump."""
    from axisbridge.hub.pipeline import Pipeline
    from axisbridge.take import Take
    from axisbridge_plugins.sources.axis import AxisTcpSource
    from axisbridge_simulator import AxisNeuronSimulator

    take = ab.load(demo_path()).slice(0, 180)
    sk = take.skeleton
    cols = [sk.channels[0].index(c) for c in ("Xposition", "Yposition", "Zposition")]
    motion = take.motion.copy()
    motion[:, cols] = motion[0, cols]
    take = Take(sk, motion, take.frame_time, "inplace")
    inner = Pipeline().process  # the take's own maxima, in one pass without a seam
    own = [inner(Frame("x", sk, i, i * take.frame_time, 0, motion[i].copy(), frame_time=take.frame_time)) for i in range(take.n_frames)]
    w_max = max(float(np.linalg.norm(f.calc.W, axis=-1).max()) for f in own)  # type: ignore[union-attr]
    a_max = max(float(np.linalg.norm(f.calc.A, axis=-1).max()) for f in own)  # type: ignore[union-attr]
    sim = AxisNeuronSimulator(take, bvh_port=0, calc_port=None, speed=4.0)
    await sim.start()
    streaming = asyncio.create_task(sim.stream(10.0))
    src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{sim.ports['bvh']}?frame_time=1/120")
    pipe, got = Pipeline(), []
    try:
        async for f in src.frames():
            assert pipe.process_many([f]) == [None]
            got.append(f)
            if len(got) >= 2 * take.n_frames + 20:
                break
    finally:
        await src.close()
        streaming.cancel()
        await asyncio.gather(streaming, return_exceptions=True)
        await sim.stop()
    rows = np.array([f.frame % take.n_frames for f in got])
    assert (rows == 0).sum() >= 1 and pipe.breaks.get("jump", 0) == (rows[1:] == 0).sum()  # one break per seam
    assert all(got[k].epoch == got[k - 1].epoch + 1 for k in np.flatnonzero(rows == 0) if k > 0)
    assert max(float(np.linalg.norm(f.calc.W, axis=-1).max()) for f in got) <= w_max + 1e-6  # type: ignore[union-attr]
    assert max(float(np.linalg.norm(f.calc.A, axis=-1).max()) for f in got) <= a_max + 1e-6  # type: ignore[union-attr]


def test_frames_that_bring_their_own_calc_keep_their_sources_derivatives_and_breaks() -> None:
    """A gap longer than the pipeline would span, on frames with calc: the source's epoch stands, its V untouched."""
    from axisbridge.hub.pipeline import Pipeline

    take = ab.load(demo_path()).slice(0, 6)
    calc = take.to_calc(causal=True)
    pipe = Pipeline()
    times = [0.0, 1 / 120, 2 / 120, 2 / 120 + 0.108, 3 / 120 + 0.108, 9.0]  # a 0.108 s step (bridged by the source), then 9 s
    epochs = [0, 0, 0, 0, 0, 1]
    out = []
    for i in range(6):
        f = Frame("s", take.skeleton, i, times[i], 0, take.motion[i].copy(), calc.frame(i), frame_time=1 / 120, epoch=epochs[i])
        assert pipe.process_many([f]) == [None]
        out.append(f)
        np.testing.assert_array_equal(f.calc.V, calc.V[i][None])  # type: ignore[union-attr]
    assert [f.epoch for f in out] == epochs and pipe.breaks == {"epoch": 1}


def test_a_batch_gives_the_same_frames_and_epochs_as_one_frame_at_a_time() -> None:
    """Drops inside one batch break the actor's next frame in that batch, as they do frame by frame."""
    from axisbridge.hub.pipeline import Pipeline
    from axisbridge.model.presets import axis_neuron_skeleton

    sk = axis_neuron_skeleton(with_displacement=True)
    rng = np.random.default_rng(5)
    motion = rng.normal(scale=0.3, size=(10, sk.n_channels)) + np.tile([0.0, 90.0, 0.0, 0.0, 0.0, 0.0], sk.n_joints)
    motion[[2, 5, 6], 6 * 12 + 1] = 3e38  # joint 12 far away: V beyond float32 in those frames (or the one after)

    def frames() -> list[Frame]:
        return [Frame("a", sk, i, i / 120, 0, motion[i].copy(), frame_time=1 / 120) for i in range(10)]

    one = frames()
    single = Pipeline()
    errs_one = [single.process_many([f])[0] for f in one]
    many = frames()
    errs_many = Pipeline().process_many(many)
    assert [type(e) for e in errs_many] == [type(e) for e in errs_one] and any(errs_one)
    assert [f.epoch for f in many] == [f.epoch for f in one]
    for a, b in zip(one, many):
        if a.calc is not None:
            np.testing.assert_array_equal(a.calc.V, b.calc.V)  # type: ignore[union-attr]
            np.testing.assert_array_equal(a.calc.X, b.calc.X)  # type: ignore[union-attr]


async def test_frame_numbers_that_do_not_advance_are_published_after_the_hold_with_a_warning(
    caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A rate that cannot be measured (FrameIndex stuck at 0) does not hold the frames for ever."""
    import axisbridge.protocols.axis_neuron as an
    from axisbridge_plugins.sources import axis as axis_source

    monkeypatch.setattr(axis_source, "RATE_GIVE_UP_S", 0.3)
    server_port = free_port()

    async def handler(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        for _ in range(200):
            writer.write(an.encode_bvh_binary([0.0] * 180, 0, "Alice", 0))
            await writer.drain()
            await asyncio.sleep(1 / 120)
        writer.close()

    async with tcp_server(handler, server_port):
        src = axis_source.AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{server_port}")
        got: list[Frame] = []
        try:
            async with contextlib.aclosing(src.frames()) as frames:
                async for f in frames:
                    got.append(f)
                    if len(got) >= 20:
                        break
        finally:
            await src.close()
    assert src.frame_time == 1 / 60 and src.counters["rate_unmeasured"] == 1 and all(f.frame_time == 1 / 60 for f in got)
    assert any("cannot be measured" in r.getMessage() for r in caplog.records)


async def test_a_source_that_states_its_rate_on_itself_only_still_publishes_true_numbers() -> None:
    """A plugin written to the old docs sets source.frame_time and builds frames without it."""
    from _genplugin import CollectSink, GenSource

    class OldStyle(GenSource):
        async def frames(self):  # type: ignore[no-untyped-def]
            async for f in super().frames():
                f.frame_time = 0.0  # as Frame.now(...) without frame_time= gives
                f.t = f.frame / 8  # a slow stream, 8 Hz, paced faster here
                self.frame_time = 1 / 8
                yield f

    src = OldStyle(actor="old", rate=240, frames=30, calc=False)
    sink = CollectSink(queue=1000)
    await Hub([src], [sink]).run()
    skel = [m for p in sink.received for m in p.messages if m.kind == "skeleton"]
    assert payload.decode(payload.finish(skel[0].body, 0))["frame_time"] == 1 / 8
    frames = [p.frame for p in sink.received if p.frame is not None]
    assert len({f.epoch for f in frames}) == 1 and sum(bool(np.any(f.calc.V)) for f in frames) == len(frames) - 1  # type: ignore[union-attr]
