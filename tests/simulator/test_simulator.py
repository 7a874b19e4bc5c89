"""The Axis Neuron simulator against the axis sources, over real loopback TCP and UDP.

Frames received must equal the take the simulator plays (within float32
precision for binary, 6 decimals for string), for BVH and calc.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _sockets import free_port

from axisbridge.cli import simulate as simulate_cli
from axisbridge.formats.bvh import read_bvh
from axisbridge.model.frame import Frame
from axisbridge.model.presets import CALC_BONES_59, axis_neuron_skeleton
from axisbridge.model.states import SourceState
from axisbridge.take import Take
from axisbridge_plugins.sources.axis import AxisTcpSource, AxisUdpSource
from axisbridge_simulator import AxisNeuronSimulator, stream_motion

TIMEOUT = 20.0


def _take(frames: int = 40, frame_time: float = 1 / 120, name: str = "walker") -> Take:
    """A smooth synthetic motion on the Axis Neuron template (180 channels)."""
    sk = axis_neuron_skeleton()
    t = np.arange(frames)[:, None] * frame_time
    phase = np.linspace(0, 2 * np.pi, sk.n_channels)[None]
    motion = 20 * np.sin(2 * np.pi * 0.8 * t + phase)
    motion[:, 0:3] = np.hstack([50 * t, 95 + 2 * np.sin(6 * t), 10 * t])
    return Take(sk, motion, frame_time, name)


async def _collect(source: AxisTcpSource | AxisUdpSource, n: int) -> list[Frame]:
    out: list[Frame] = []

    async def run() -> None:
        async with contextlib.aclosing(source.frames()) as frames:
            async for frame in frames:
                out.append(frame)
                if len(out) >= n:
                    return

    try:
        await asyncio.wait_for(run(), TIMEOUT)
    finally:
        await source.close()
    return out


async def _serve_and_read(sim: AxisNeuronSimulator, uri: str, n: int, kind: str = "bvh") -> list[Frame]:
    """Start the simulator, connect the source, stream once a client is there, read n frames."""
    await sim.start()
    src = AxisTcpSource.from_uri(uri.format(port=sim.ports[kind]))
    reading = asyncio.create_task(_collect(src, n))
    await sim.wait_clients(1, kind)
    streaming = asyncio.create_task(sim.stream())
    try:
        return await reading
    finally:
        streaming.cancel()
        await asyncio.gather(streaming, return_exceptions=True)
        await sim.stop()


# ------------------------------------------------------------------- TCP BVH
@pytest.mark.parametrize("fmt", ["binary", "string"])
async def test_tcp_bvh_frames_equal_the_take(fmt: str) -> None:
    take = _take()
    sim = AxisNeuronSimulator(take, bvh_port=0, calc_port=None, fmt=fmt, speed=4.0)
    frames = await _serve_and_read(sim, "axis+tcp://127.0.0.1:{port}?format=" + fmt + f"&frame_time={take.frame_time}", 50)
    assert [f.frame for f in frames] == list(range(50))  # looping: FrameIndex keeps counting
    assert {f.actor for f in frames} == {"walker"}
    assert frames[0].skeleton.same_layout(take.skeleton)
    for f in frames:
        np.testing.assert_allclose(f.values, take.motion[f.frame % take.n_frames], rtol=1e-6, atol=5e-6)
        assert f.t == pytest.approx(f.frame * take.frame_time)


async def test_tcp_bvh_with_displacement_reference_and_two_avatars() -> None:
    take = _take()
    sim = AxisNeuronSimulator(take, bvh_port=0, calc_port=None, avatars=2, with_disp=True, with_reference=True, speed=4.0)
    frames = await _serve_and_read(sim, "axis+tcp://127.0.0.1:{port}", 20)
    skel, motion = stream_motion(take, with_disp=True)
    by_actor: dict[str, list[Frame]] = {}
    for f in frames:
        by_actor.setdefault(f.actor, []).append(f)
    assert set(by_actor) == {"walker", "walker_1"}
    for f in frames:
        assert f.skeleton.same_layout(skel) and f.skeleton.n_channels == 354
        want = motion[f.frame % take.n_frames].copy()
        if f.actor == "walker_1":
            want[2] += 100.0  # 1 m east (root Zposition)
        np.testing.assert_allclose(f.values, want, rtol=1e-6, atol=5e-6)
        np.testing.assert_array_equal(f.raw["reference"], np.zeros(6))  # type: ignore[index]
    # with displacement, every joint's position channels hold its offset
    lf = skel.index("LeftFoot")
    np.testing.assert_allclose(frames[0].values[skel.position_columns[lf]], take.skeleton.offsets[lf], atol=1e-5)


async def test_non_axis_take_with_its_own_skeleton_file(shared_data: Path) -> None:
    path = shared_data / "mocapbank_zxy.bvh"
    take = read_bvh(path).slice(0, 30)
    sim = AxisNeuronSimulator(take, bvh_port=0, calc_port=None, speed=8.0, name="bank")
    frames = await _serve_and_read(sim, "axis+tcp://127.0.0.1:{port}?skeleton=" + str(path), 30)
    assert frames[0].skeleton.same_layout(take.skeleton) and frames[0].actor == "bank"
    np.testing.assert_array_equal(frames[0].skeleton.offsets, take.skeleton.offsets)
    for f in frames:
        np.testing.assert_allclose(f.values, take.motion[f.frame], rtol=1e-6, atol=5e-5)


# ------------------------------------------------------------------ TCP calc
@pytest.mark.parametrize("fmt", ["binary", "string"])
async def test_tcp_calc_frames_equal_take_to_calc(fmt: str) -> None:
    take = _take()
    calc = take.to_calc()
    sim = AxisNeuronSimulator(take, bvh_port=None, calc_port=0, fmt=fmt, speed=4.0)
    frames = await _serve_and_read(sim, "axis+tcp://127.0.0.1:{port}?data=calc&format=" + fmt, 45, kind="calc")
    assert [f.frame for f in frames] == list(range(45))
    for f in frames:
        assert f.values is None and f.calc is not None and f.calc.bones == CALC_BONES_59
        row = f.frame % take.n_frames
        for key in ("X", "V", "Q", "A", "W"):
            np.testing.assert_allclose(getattr(f.calc, key)[0], getattr(calc, key)[row], rtol=1e-5, atol=5e-6, err_msg=key)
        np.testing.assert_allclose(f.calc.contact[0], calc.contact[row], atol=5e-6)


async def test_tcp_serves_bvh_and_calc_to_several_clients_at_once() -> None:
    take = _take()
    async with AxisNeuronSimulator(take, bvh_port=0, calc_port=0, speed=4.0) as sim:
        sources = [AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{sim.ports['bvh']}") for _ in range(2)]
        sources.append(AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{sim.ports['calc']}?data=calc"))
        readers = [asyncio.create_task(_collect(s, 10)) for s in sources]
        await sim.wait_clients(2, "bvh")
        await sim.wait_clients(1, "calc")
        streaming = asyncio.create_task(sim.stream())
        results = await asyncio.gather(*readers)
        streaming.cancel()
        await asyncio.gather(streaming, return_exceptions=True)
    assert [f.frame for f in results[0]] == [f.frame for f in results[1]] == list(range(10))
    assert results[2][0].calc is not None


# ---------------------------------------------------------------------- UDP
@pytest.mark.parametrize("fmt", ["binary", "string"])
async def test_udp_bvh_and_calc_equal_the_take(fmt: str) -> None:
    take = _take()
    calc = take.to_calc()
    bvh_src = AxisUdpSource.from_uri(f"axis+udp://127.0.0.1:{free_port(socket.SOCK_DGRAM)}?format={fmt}&frame_time={take.frame_time}")
    calc_src = AxisUdpSource.from_uri(
        f"axis+udp://127.0.0.1:{free_port(socket.SOCK_DGRAM)}?format={fmt}&data=calc&frame_time={take.frame_time}"
    )
    readers = [asyncio.create_task(_collect(bvh_src, 15)), asyncio.create_task(_collect(calc_src, 15))]
    for _ in range(1000):
        if bvh_src.bound and calc_src.bound:
            break
        await asyncio.sleep(0.005)
    sim = AxisNeuronSimulator(take, fmt=fmt, udp=bvh_src.bound, calc_udp=calc_src.bound, speed=2.0, loop=False)
    streaming = asyncio.create_task(sim.run())
    bvh_frames, calc_frames = await asyncio.gather(*readers)
    await streaming
    assert sim.frames_sent == take.n_frames
    first = bvh_frames[0].frame  # loopback UDP keeps order; start wherever the source began
    assert [f.frame for f in bvh_frames] == list(range(first, first + 15))
    for f in bvh_frames:
        np.testing.assert_allclose(f.values, take.motion[f.frame], rtol=1e-6, atol=5e-6)
    for f in calc_frames:
        np.testing.assert_allclose(f.calc.Q[0], calc.Q[f.frame], atol=5e-6)  # type: ignore[union-attr]
        np.testing.assert_allclose(f.calc.X[0], calc.X[f.frame], atol=5e-6)  # type: ignore[union-attr]


# -------------------------------------------------------------- kill/restart
async def test_simulator_killed_and_restarted_is_survived() -> None:
    take = _take()
    sim = AxisNeuronSimulator(take, bvh_port=0, calc_port=None, speed=4.0)
    await sim.start()
    port = sim.ports["bvh"]
    src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{port}?reconnect_min=0.05&reconnect_max=0.2")
    got: list[Frame] = []

    async def read() -> None:
        async with contextlib.aclosing(src.frames()) as frames:
            async for f in frames:
                got.append(f)

    reading = asyncio.create_task(read())

    async def until(cond: object, what: str) -> None:
        for _ in range(int(TIMEOUT / 0.01)):
            if cond():  # type: ignore[operator]
                return
            await asyncio.sleep(0.01)
        raise AssertionError(f"timed out waiting for {what}")

    try:
        streaming = asyncio.create_task(sim.stream())
        await until(lambda: len(got) >= 5, "frames from the first simulator")
        streaming.cancel()
        await asyncio.gather(streaming, return_exceptions=True)
        await sim.stop()  # killed: the connection drops
        await until(lambda: src.state == SourceState.RECONNECTING, "the source to notice")
        n_before = len(got)
        sim2 = AxisNeuronSimulator(take, bvh_port=port, calc_port=None, speed=4.0)
        await sim2.start()
        await sim2.wait_clients(1, timeout=TIMEOUT)  # the source found the new simulator by itself
        streaming = asyncio.create_task(sim2.stream())
        await until(lambda: len(got) >= n_before + 5, "frames from the restarted simulator")
        streaming.cancel()
        await asyncio.gather(streaming, return_exceptions=True)
        await sim2.stop()
    finally:
        reading.cancel()
        await asyncio.gather(reading, return_exceptions=True)
        await src.close()
    assert src.counters["connects"] == 2 and src.state != SourceState.FAILED
    after = got[n_before:]
    assert [f.frame for f in after[:5]] == [0, 1, 2, 3, 4]  # the new simulator's FrameIndex starts over
    for f in got:
        np.testing.assert_allclose(f.values, take.motion[f.frame % take.n_frames], rtol=1e-6, atol=5e-6)


async def test_once_sends_every_frame_then_stops() -> None:
    take = _take(frames=12)
    sim = AxisNeuronSimulator(take, bvh_port=0, calc_port=None, loop=False, speed=8.0)
    await asyncio.wait_for(sim.run(), TIMEOUT)
    assert sim.frames_sent == 12 and sim.clients() == 0


def test_bad_simulator_arguments_are_config_errors() -> None:
    from axisbridge.errors import ConfigError

    with pytest.raises(ConfigError, match="format"):
        AxisNeuronSimulator(_take(), fmt="xml")
    with pytest.raises(ConfigError, match="avatars"):
        AxisNeuronSimulator(_take(), avatars=0)


async def test_port_in_use_is_a_config_error() -> None:
    from axisbridge.errors import ConfigError

    async with AxisNeuronSimulator(_take(), bvh_port=0, calc_port=None) as first:
        clash = AxisNeuronSimulator(_take(), bvh_port=first.ports["bvh"], calc_port=None)
        with pytest.raises(ConfigError, match="bvh stream"):
            await clash.start()


# ---------------------------------------------------------------------- CLI
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="axisbridge")
    sub = parser.add_subparsers(dest="command")
    simulate_cli.register(sub)
    return parser


def test_cli_parses_the_contract_flags() -> None:
    args = _parser().parse_args(
        [
            "simulate",
            "axis",
            "--file",
            "x.bvh",
            "--bvh-port",
            "7101",
            "--calc-port",
            "7103",
            "--format",
            "string",
            "--udp",
            "127.0.0.1:9000",
            "--avatars",
            "3",
            "--duration",
            "2.5",
            "--with-disp",
            "--with-reference",
        ]
    )
    assert (args.target, args.file, args.bvh_port, args.calc_port, args.format) == ("axis", "x.bvh", 7101, 7103, "string")
    assert (args.udp, args.avatars, args.duration, args.with_disp, args.with_reference) == (("127.0.0.1", 9000), 3, 2.5, True, True)
    assert args.func is simulate_cli.run_axis


def test_simulate_sensors_offers_every_noise_profile() -> None:
    # the parser lists the profiles itself (it does not import the simulator): they must stay the simulator's
    from axisbridge.cli.simulate_sensors import NOISE_CHOICES
    from axisbridge_simulator.sensors import NOISE_PROFILES

    assert sorted(NOISE_CHOICES) == sorted(NOISE_PROFILES)
    for profile in NOISE_PROFILES:
        assert _parser().parse_args(["simulate", "sensors", "--udp", "127.0.0.1:9", "--noise", profile]).noise == profile
    with pytest.raises(SystemExit):
        _parser().parse_args(["simulate", "sensors", "--udp", "127.0.0.1:9", "--noise", "perfect"])


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate"],
        ["simulate", "axis", "--udp", "nohost"],
        ["simulate", "axis", "--avatars", "0"],
        ["simulate", "axis", "--bvh-port", "70000"],
        ["simulate", "axis", "--format", "xml"],
    ],
)
def test_cli_bad_arguments_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        _parser().parse_args(argv)
    assert info.value.code == 2


def _run_cli(*argv: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.run([sys.executable, "-m", "axisbridge", *argv], capture_output=True, text=True, timeout=timeout, env=env)


def test_cli_missing_file_is_one_line_exit_2() -> None:
    res = _run_cli("simulate", "axis", "--file", "/no/such/take.bvh", "--duration", "1")
    assert res.returncode == 2  # a file named on the command line that is not there
    assert "no such file" in res.stderr and "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1


async def test_cli_serves_the_demo_take_over_tcp() -> None:
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "axisbridge",
        "simulate",
        "axis",
        "--bvh-port",
        "0",
        "--calc-port",
        "0",
        "--duration",
        "60",
        stderr=asyncio.subprocess.PIPE,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert proc.stderr is not None
        line = (await asyncio.wait_for(proc.stderr.readline(), TIMEOUT)).decode()
        assert "bvh on tcp://127.0.0.1:" in line and "calc on tcp://127.0.0.1:" in line, line
        port = int(line.split("bvh on tcp://127.0.0.1:")[1].split(",")[0].split()[0])
        frames = await _collect(AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{port}"), 5)
        demo = read_bvh(Path(__import__("axisbridge.data", fromlist=["demo_path"]).demo_path()))
        assert frames[0].skeleton.n_joints == demo.skeleton.n_joints
        for f in frames:
            np.testing.assert_allclose(f.values, demo.motion[f.frame % demo.n_frames], rtol=1e-6, atol=5e-5)
        proc.send_signal(signal.SIGINT)
        assert await asyncio.wait_for(proc.wait(), TIMEOUT) == 0
        rest = (await proc.stderr.read()).decode()
        assert "Traceback" not in rest and "sent" in rest
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
