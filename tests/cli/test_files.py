"""The file commands as a user runs them: ``python -m axisbridge convert|inspect|plot`` in a subprocess."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

import axisbridge as ab
from axisbridge.data import demo_path
from axisbridge.formats.mcap import RecordingReader, RecordingWriter
from axisbridge.protocols import payload as pl
from axisbridge.take import Take

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _one_error_line(proc: subprocess.CompletedProcess[str]) -> str:
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    return lines[0]


def test_convert_bvh_to_csv(run_cli, shared_data: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    proc = run_cli("convert", shared_data / "meredith_walk.bvh", "walk.csv")
    assert proc.returncode == 0, proc.stderr
    header = (tmp_path / "walk.csv").read_text().splitlines()[0].split(",")
    take = ab.load(shared_data / "meredith_walk.bvh")
    assert header == ["time", *take.skeleton.channel_names]
    assert header[1] == "Hips.Xposition"


def test_convert_bvh_to_world_csv(run_cli, shared_data: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    proc = run_cli("convert", shared_data / "mixamo_zyx.bvh", "world.csv", "--world")
    assert proc.returncode == 0, proc.stderr
    lines = (tmp_path / "world.csv").read_text().splitlines()
    assert lines[0].split(",")[:8] == ["time"] + [f"mixamorig:Hips.{s}" for s in ("px", "py", "pz", "qs", "qx", "qy", "qz")]
    assert len(lines) == 1 + 69


def test_convert_bvh_calc_bvh(run_cli, axis_take: Take, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    ab.save(axis_take, tmp_path / "gen.bvh")
    proc = run_cli("convert", "gen.bvh", "gen.calc", "--bones", "21")
    assert proc.returncode == 0, proc.stderr
    assert "wrote gen.calc (120 frames)" in proc.stdout
    calc = ab.formats.load_calc(tmp_path / "gen.calc")
    assert calc.n_bones == 21
    proc = run_cli("convert", "gen.calc", "back.bvh", "--skeleton", "gen.bvh", "--frame-time", str(axis_take.frame_time))
    assert proc.returncode == 0, proc.stderr
    back = ab.load(tmp_path / "back.bvh")
    assert back.skeleton.same_layout(axis_take.skeleton)
    assert back.frame_time == axis_take.frame_time
    # the 21 body segments carry the pose; fingers are not in a 21-bone calc
    want, got = axis_take.world()[0], back.world()[0]
    body = [axis_take.skeleton.index(b) for b in ("Hips", "RightFoot", "LeftFoot", "Head", "RightHand", "LeftHand")]
    assert np.allclose(got[:, body], want[:, body], atol=1e-4)


def test_convert_rotation_order(run_cli, shared_data: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    proc = run_cli("convert", shared_data / "meredith_walk.bvh", "zxy.bvh", "--rotation-order", "zxy")
    assert proc.returncode == 0, proc.stderr
    take = ab.load(shared_data / "meredith_walk.bvh")
    out = ab.load(tmp_path / "zxy.bvh")
    assert set(o for o in out.skeleton.joint_rotation_orders if o) == {"ZXY"}
    assert np.allclose(out.world()[0], take.world()[0], atol=1e-6)


def test_bad_file_one_line_exit_1(run_cli, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    (tmp_path / "bad.bvh").write_text(
        "HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0 0\n\tCHANNELS 3 Xrotation Yrotation\n}\nMOTION\nFrames: 0\nFrame Time: 0.1\n"
    )
    for args in (("convert", "bad.bvh", "out.csv"), ("inspect", "bad.bvh"), ("plot", "bad.bvh", "--out", "p.png")):
        proc = run_cli(*args)
        assert proc.returncode == 1, args
        line = _one_error_line(proc)
        assert "bad.bvh:5:" in line and "CHANNELS 3 is followed by 2" in line
        assert not (tmp_path / "out.csv").exists()


def test_missing_file_exit_2(run_cli) -> None:  # type: ignore[no-untyped-def]
    # a file named on the command line that is not there: the command line is wrong (exit 2), not the run
    for args in (
        ("inspect", "nowhere.bvh"),
        ("convert", "nowhere.bvh", "out.csv"),
        ("plot", "nowhere.bvh"),
        ("simulate", "sensors", "--file", "nowhere.bvh", "--udp", "127.0.0.1:9"),
    ):
        proc = run_cli(*args)
        assert proc.returncode == 2, (args, proc.stderr)
        assert "no such file 'nowhere.bvh'" in _one_error_line(proc), proc.stderr


@pytest.mark.parametrize(
    "args",
    [
        ("convert", "a.bvh"),  # OUT missing
        ("convert", "a.bvh", "b.fbx"),  # unsupported suffix
        ("convert", "a.txt", "b.csv"),
        ("convert", "a.bvh", "b.calc", "--bones", "30"),
        ("convert", "a.calc", "b.bvh", "--frame-time", "0"),
        ("convert", "a.bvh", "b.bvh", "--rotation-order", "XXY"),
        ("inspect",),
        ("plot", "a.bvh", "--quantity", "speed"),
        ("plot", "a.bvh", "--start", "2", "--end", "1"),
        ("plot", "a.bvh", "--out", "p.txt"),  # not an image format
        ("listen", "tcp://127.0.0.1:abc"),
        ("listen", "tcp://bad host:7100"),
        ("serve", "--duration", "abc"),  # argparse's own checks
        ("serve", "--bogus"),
        ("replay",),
    ],
)
def test_bad_arguments_exit_2(run_cli, args: tuple[str, ...]) -> None:  # type: ignore[no-untyped-def]
    proc = run_cli(*args)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()  # CONTRACT: "bad arguments exit 2 with a one-line reason"
    assert len(lines) == 1 and lines[0].startswith(f"axisbridge {args[0]}: error:"), proc.stderr


@pytest.mark.parametrize(
    ("args", "prog"),
    [
        (("--bogus", "serve"), "axisbridge"),  # before the subcommand: the top level's
        (("serve", "--bogus"), "axisbridge serve"),
        (("simulate", "sensors", "--udp", "127.0.0.1:9", "--bogus"), "axisbridge simulate sensors"),
        (("simulate", "sensors", "--udp", "127.0.0.1:9", "--seed", "-1"), "axisbridge simulate sensors"),  # a UsageError
    ],
)
def test_a_wrong_command_line_is_said_by_the_command_it_was_given_to(run_cli, args: tuple[str, ...], prog: str) -> None:  # type: ignore[no-untyped-def]
    proc = run_cli(*args)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith(f"{prog}: error:"), proc.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("simulate", "sensors", "--udp", "127.0.0.1:9", "--seed", "-1"), "--seed: must be a whole number of at least 0, got -1"),
        (("simulate", "sensors", "--serial", "/dev/null", "--baudrate", "-1"), "--baudrate: must be a positive bit rate, got -1"),
        (
            ("simulate", "sensors", "--udp", "127.0.0.1:9", "--transition-seconds", "-2"),
            "--transition-seconds: must be a number of seconds",
        ),
        (("simulate", "walk", "--out", "w.txt"), "--out: w.txt: unsupported suffix '.txt'"),
        (("simulate", "sensors", "--udp", "127.0.0.1:9", "--suit-id", "70000"), "--suit-id/--hub-id: must be 0..65535, got 70000"),
        (("simulate", "sensors", "--udp", "127.0.0.1:9", "--hub-id", "-1"), "--suit-id/--hub-id: must be 0..65535, got -1"),
    ],
)
def test_bad_simulate_options_exit_2(run_cli, args: tuple[str, ...], message: str) -> None:  # type: ignore[no-untyped-def]
    proc = run_cli(*args)
    assert proc.returncode == 2 and message in _one_error_line(proc), proc.stderr


def test_a_reader_that_stops_early_is_no_error(shared_data: Path) -> None:
    # ``axisbridge inspect FILE | head -1``: the pipe closes before the output is written
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "axisbridge", "inspect", str(shared_data / "meredith_walk.bvh")],
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            timeout=120,
        )
    finally:
        os.close(write_end)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr


def test_inspect_bvh_text_and_json(run_cli, shared_data: Path) -> None:  # type: ignore[no-untyped-def]
    path = shared_data / "mocapbank_zxy.bvh"
    proc = run_cli("inspect", path)
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    assert "19 joints, 60 channels" in text
    assert "ZXY x19" in text
    assert "frames:     455" in text
    assert "30 fps" in text
    assert "duration:   15.167 s" in text
    assert "positions (cm)" in text and "rotations (deg)" in text
    proc = run_cli("inspect", path, "--json")
    info = json.loads(proc.stdout)
    take = ab.load(path)
    assert info["frames"] == 455 and info["frame_time_s"] == 0.033333
    assert info["skeleton"]["rotation_orders"] == {"ZXY": 19}
    assert info["skeleton"]["end_sites"] == list(take.skeleton.end_sites)
    rot_cols = [i for i, n in enumerate(take.skeleton.channel_names) if n.endswith("Xrotation")]
    assert info["ranges"]["rotation_deg"]["X"] == [take.motion[:, rot_cols].min(), take.motion[:, rot_cols].max()]
    assert info["ranges"]["position_cm"]["Y"] == [take.motion[:, 1].min(), take.motion[:, 1].max()]


def test_inspect_calc_json(run_cli, axis_take: Take, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    ab.save(axis_take, tmp_path / "gen.calc")
    proc = run_cli("inspect", "gen.calc", "--json", "--frame-time", "0.01")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert info["format"] == "calc" and len(info["bones"]) == 59
    assert info["frame_time_s"] == 0.01 and info["duration_s"] == pytest.approx(1.2)
    calc = axis_take.to_calc()
    assert info["ranges"]["A"]["y"] == [calc.A[..., 1].min(), calc.A[..., 1].max()]
    assert info["ranges"]["X"]["unit"] == "m"
    proc = run_cli("inspect", "gen.calc")
    assert "W (rad/s)" in proc.stdout and "default" not in proc.stdout.split("frame time:")[0]


def test_plot_writes_png(run_cli, shared_data: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    proc = run_cli(
        "plot",
        shared_data / "meredith_walk.bvh",
        "--bones",
        "Hips,RightFoot",
        "--quantity",
        "rotation",
        "--quantity",
        "X,A",
        "--out",
        "walk.png",
        "--start",
        "1",
        "--end",
        "3",
    )
    assert proc.returncode == 0, proc.stderr
    data = (tmp_path / "walk.png").read_bytes()
    assert data.startswith(PNG_MAGIC)
    assert len(data) > 20_000
    # one row of panels per quantity: rotation, X and A make three times the height of one quantity
    one = run_cli("plot", shared_data / "meredith_walk.bvh", "--bones", "Hips,RightFoot", "-q", "X", "--out", "one.png")
    assert one.returncode == 0, one.stderr
    height = lambda png: struct.unpack(">II", png[16:24])[1]  # noqa: E731 - the IHDR chunk: width, height
    assert height(data) == 3 * height((tmp_path / "one.png").read_bytes())


def test_plot_unknown_bone_one_line(run_cli, shared_data: Path) -> None:  # type: ignore[no-untyped-def]
    proc = run_cli("plot", shared_data / "meredith_walk.bvh", "--bones", "Tail", "--out", "x.png")
    assert proc.returncode == 1
    assert "no joint 'Tail'" in _one_error_line(proc)


def test_plot_without_matplotlib(shared_data: Path, tmp_path: Path) -> None:
    # sys.modules["matplotlib"] = None makes "import matplotlib" raise ImportError, as when it is not installed
    code = (
        "import sys; sys.modules['matplotlib'] = None\n"
        "from axisbridge.cli.main import main\n"
        f"raise SystemExit(main(['plot', {str(shared_data / 'meredith_walk.bvh')!r}, '--out', 'x.png']))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2  # a missing extra, as for the view and lsl sinks
    assert "pip install 'axisbridge[plot]'" in _one_error_line(proc)
    assert not (tmp_path / "x.png").exists()


def _read_until(fd: int, text: str, timeout: float = 10.0) -> str:
    """Read a pty master until ``text`` appears (or the timeout passes)."""
    import select
    import time

    out = ""
    deadline = time.monotonic() + timeout
    while text not in out and time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.2)
        if ready:
            out += os.read(fd, 4096).decode(errors="replace")
    return out


def test_convert_mcap_recording(run_cli, axis_take: Take, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    from axisbridge.formats.mcap import load_mcap_calc, save_mcap

    save_mcap(axis_take, tmp_path / "rec.mcap", actor="dancer")
    proc = run_cli("convert", "rec.mcap", "rec.bvh")
    assert proc.returncode == 0, proc.stderr
    back = ab.load(tmp_path / "rec.bvh")
    assert back.skeleton.same_layout(axis_take.skeleton)
    assert np.allclose(back.motion, axis_take.motion, atol=1e-3)  # float32 on the wire
    proc = run_cli("convert", "rec.mcap", "rec.calc")
    assert proc.returncode == 0, proc.stderr
    recorded = load_mcap_calc(tmp_path / "rec.mcap")
    calc = ab.formats.load_calc(tmp_path / "rec.calc", frame_time=recorded.frame_time)
    assert np.array_equal(calc.Q, recorded.Q)  # the recording's own calc frames, not recomputed
    proc = run_cli("inspect", "rec.mcap", "--json")
    assert json.loads(proc.stdout)["frames"] == axis_take.n_frames


def test_at_demo_stands_for_the_bundled_take_wherever_a_file_is_read(run_cli, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    demo = ab.load(str(demo_path()))
    proc = run_cli("inspect", "@demo", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["frames"] == demo.n_frames
    proc = run_cli("convert", "@demo", "demo.bvh")
    assert proc.returncode == 0, proc.stderr
    np.testing.assert_allclose(ab.load(str(tmp_path / "demo.bvh")).motion, demo.motion, atol=1e-4)
    proc = run_cli("plot", "@demo", "--bone", "Hips", "-o", "demo.png")
    assert proc.returncode == 0 and (tmp_path / "demo.png").stat().st_size > 0, proc.stderr
    proc = run_cli("compare", "@demo", "demo.bvh", "--json")
    assert proc.returncode == 0, proc.stderr


def test_inspect_lists_a_recordings_topics_with_counts_rates_and_seq_gaps(run_cli, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    proc = run_cli("record", "rec.mcap", "--source", "replay:@demo?speed=8", "--duration", "1", "--no-status")
    assert proc.returncode == 0, proc.stderr
    rec, gapped = tmp_path / "rec.mcap", tmp_path / "gapped.mcap"
    messages = list(RecordingReader(rec))
    dropped = 0
    with RecordingWriter(gapped) as w:
        for k, m in enumerate(messages):
            if m.topic.startswith("bvh/") and k % 10 == 5:
                dropped += 1  # a gap in the bvh topic's seq
                continue
            w.write_payload(m.topic, m.payload, m.log_time_ns)

    def seq_breaks(path: Path, topic: str) -> int:
        seqs = [pl.decode(m.payload)["seq"] for m in RecordingReader(path) if m.topic == topic]
        return sum(b != a + 1 for a, b in zip(seqs, seqs[1:]))

    # a loaded machine may drop frames in the recording itself: those are gaps too, counted from the seqs here
    recorded = seq_breaks(rec, "bvh/demo_walk")
    assert dropped > 50 and seq_breaks(gapped, "bvh/demo_walk") > recorded  # a drop next to a recorded gap makes no new one
    for path, gaps in ((rec, recorded), (gapped, seq_breaks(gapped, "bvh/demo_walk"))):
        proc = run_cli("inspect", path.name, "--json")
        assert proc.returncode == 0, proc.stderr
        topics = json.loads(proc.stdout)["topics"]
        counts = Counter(m.topic for m in RecordingReader(path))
        assert {t: v["messages"] for t, v in topics.items()} == dict(counts)
        bvh = topics["bvh/demo_walk"]
        assert (
            bvh["actor"] == "demo_walk"
            and bvh["gaps"] == gaps
            and bvh["bad"] == 0
            and topics["calc/demo_walk"]["gaps"] == seq_breaks(rec, "calc/demo_walk")
        )
        logs = [m.log_time_ns for m in RecordingReader(path) if m.topic == "bvh/demo_walk"]
        assert bvh["span_s"] == pytest.approx((logs[-1] - logs[0]) * 1e-9) and bvh["rate_hz"] == pytest.approx(
            (len(logs) - 1) / bvh["span_s"]
        )
    text = run_cli("inspect", "gapped.mcap").stdout
    assert f"  bvh/demo_walk: {counts['bvh/demo_walk']} messages over" in text and f"{seq_breaks(gapped, 'bvh/demo_walk')} seq gaps" in text
