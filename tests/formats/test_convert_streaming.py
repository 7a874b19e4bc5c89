"""Streaming conversion: a BVH or calc file read in blocks gives the bytes of loading the whole take and saving it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import axisbridge as ab
from axisbridge.cli.convert import _subset_bones, convert, reorder_rotations
from axisbridge.data import resolve_demo_token
from axisbridge.errors import BvhFormatError, CalcFormatError, UnsupportedFormatError
from axisbridge.formats import streaming
from axisbridge.formats.bvh import BLOCK_FRAMES, BvhReader, read_bvh
from axisbridge.formats.calc import CalcReader, read_calc
from axisbridge.formats.mcap import RecordingReader, load_mcap, load_mcap_calc, save_mcap
from axisbridge.kinematics.calc_blocks import BlockCalc, take_extent
from axisbridge.kinematics.calc_convert import motion_to_calc
from axisbridge.model.presets import axis_neuron_skeleton, calc_bones_for
from axisbridge.take import Take

DEMO = Path(resolve_demo_token("@demo"))


def _whole(src: Path, dst: Path, **kw: object) -> None:
    """What convert wrote before it streamed: load the whole take, convert it, save it."""
    take = read_bvh(src)
    order, bones = kw.pop("order", None), kw.pop("bones", None)
    obj: object = take
    if dst.suffix == ".calc":
        obj = take.to_calc(bones=calc_bones_for(take.skeleton, bones) if bones else None)
    elif order is not None:
        obj = reorder_rotations(take, str(order))
    ab.save(obj, dst, **kw)  # type: ignore[arg-type]


CASES = [
    ("out.calc", {}),
    ("out.calc", {"bones": 21}),
    ("out.calc", {"precision": 3}),
    ("out.bvh", {}),
    ("out.bvh", {"order": "ZXY"}),
    ("out.bvh", {"precision": 2}),
    ("out.csv", {}),
    ("out.csv", {"world": True}),
]


@pytest.mark.parametrize(("name", "options"), CASES)
def test_streamed_demo_is_the_whole_take_conversion(tmp_path: Path, name: str, options: dict[str, object]) -> None:
    want, got = tmp_path / ("want-" + name), tmp_path / name
    _whole(DEMO, want, **dict(options))
    frames = convert(DEMO, got, **options)  # type: ignore[arg-type]
    assert frames == read_bvh(DEMO).n_frames
    assert got.read_bytes() == want.read_bytes()


@pytest.mark.parametrize(("name", "options"), [("out.calc", {}), ("out.bvh", {"order": "ZXY"}), ("out.csv", {"world": True})])
def test_streamed_across_block_boundaries(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str, options: dict[str, object]) -> None:
    """Blocks of 512 frames: the demo's 1064 frames cross two boundaries and end in a short block."""
    monkeypatch.setattr(streaming, "BLOCK_FRAMES", 512)
    want, got = tmp_path / ("want-" + name), tmp_path / name
    _whole(DEMO, want, **dict(options))
    convert(DEMO, got, **options)  # type: ignore[arg-type]
    assert got.read_bytes() == want.read_bytes()


@pytest.mark.parametrize("size", [1, 2, 7, 511, 1000, 5000])
@pytest.mark.parametrize("causal", [False, True])
def test_block_calc_is_the_whole_take_calc_to_the_bit(size: int, causal: bool) -> None:
    take = read_bvh(DEMO).slice(0, 700)
    want = motion_to_calc(take.skeleton, take.motion, take.frame_time, causal=causal)
    blocks = [take.motion[i : i + size] for i in range(0, take.n_frames, size)]
    origin, floor = take_extent(take.skeleton, blocks)
    assert origin is not None
    calc = BlockCalc(take.skeleton, take.frame_time, origin, floor, causal=causal)
    parts = [calc.push(b) for b in blocks] + [calc.finish()]
    for q in ("X", "V", "Q", "A", "W", "contact"):
        got = np.concatenate([getattr(p, q) for p in parts])
        assert got.shape == getattr(want, q).shape
        assert got.tobytes() == getattr(want, q).tobytes(), q


@pytest.mark.parametrize("n", [1, 2, 3])
def test_block_calc_of_a_few_frames(n: int) -> None:
    take = read_bvh(DEMO).slice(0, n)
    want = motion_to_calc(take.skeleton, take.motion, take.frame_time)
    origin, floor = take_extent(take.skeleton, [take.motion])
    assert origin is not None
    calc = BlockCalc(take.skeleton, take.frame_time, origin, floor)
    parts = [calc.push(take.motion[i : i + 1]) for i in range(n)] + [calc.finish()]
    assert np.concatenate([p.A for p in parts]).tobytes() == want.A.tobytes()


@pytest.mark.parametrize("size", [1, 3, 1000])
def test_reader_blocks_are_the_file(size: int) -> None:
    reader = BvhReader.open(DEMO)
    blocks = list(reader.blocks(size))
    assert max(b.shape[0] for b in blocks) <= size
    assert np.concatenate(blocks).tobytes() == read_bvh(DEMO).motion.tobytes()


def _demo_with(tmp_path: Path, row: int, text: str) -> tuple[Path, int]:
    """The demo with motion row ``row`` replaced by ``text``; returns the path and that line's number."""
    lines = DEMO.read_text().splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("Frame Time")) + 1
    lines[first + row] = text
    path = tmp_path / "bad.bvh"
    path.write_text("\n".join(lines) + "\n")
    return path, first + row + 1


def test_a_bad_row_late_in_the_take_is_named_and_leaves_no_output(tmp_path: Path) -> None:
    path, line = _demo_with(tmp_path, 1050, "1 2 nope")
    with pytest.raises(BvhFormatError) as whole:
        read_bvh(path)
    with pytest.raises(BvhFormatError) as streamed:
        convert(path, tmp_path / "out.calc")
    assert str(streamed.value) == str(whole.value)
    assert f":{line}:" in str(streamed.value)
    assert not (tmp_path / "out.calc").exists()


def test_a_row_short_of_frames_is_named_in_blocks(tmp_path: Path) -> None:
    lines = DEMO.read_text().splitlines()
    path = tmp_path / "short.bvh"
    path.write_text("\n".join(lines[:-3]) + "\n")
    with pytest.raises(BvhFormatError) as whole:
        read_bvh(path)
    with pytest.raises(BvhFormatError) as streamed:
        list(BvhReader.open(path).blocks(5))
    assert str(streamed.value) == str(whole.value)
    assert "motion ends after" in str(streamed.value)


def test_the_frame_time_option_is_kept(tmp_path: Path) -> None:
    convert(DEMO, tmp_path / "out.bvh", frame_time=0.01)
    assert read_bvh(tmp_path / "out.bvh").frame_time == 0.01


# ------------------------------------------------------------------ .mcap output
T0 = 1_700_000_000_000_000_000
"""The stamp_ns of frame 0 of the recordings compared byte for byte."""


def _short_take(tmp_path: Path, frames: int, eol: str, trailing: bool) -> Path:
    """The demo's first ``frames`` frames as a BVH with ``eol`` line ends, with or without a newline at its end."""
    lf = tmp_path / "lf.bvh"
    ab.save(read_bvh(DEMO).slice(0, frames), lf)
    text = lf.read_text()
    text = text if trailing else text.rstrip("\n")
    src = tmp_path / "short.bvh"
    src.write_bytes(text.replace("\n", eol).encode())
    return src


@pytest.mark.parametrize("frames", [0, 1, 2])
@pytest.mark.parametrize(("eol", "trailing"), [("\n", True), ("\n", False), ("\r\n", True), ("\r\n", False)])
def test_a_take_of_few_frames_streams_as_the_whole_take(tmp_path: Path, frames: int, eol: str, trailing: bool) -> None:
    src = _short_take(tmp_path, frames, eol, trailing)
    for name in ("out.calc", "out.bvh", "out.csv"):
        want, got = tmp_path / ("want-" + name), tmp_path / name
        _whole(src, want)
        assert convert(src, got) == frames
        assert got.read_bytes() == want.read_bytes(), name
    want, got = tmp_path / "want.mcap", tmp_path / "got.mcap"
    save_mcap(read_bvh(src), want, start_ns=T0)
    assert streaming.convert_bvh(BvhReader.open(src), got, start_ns=T0) == frames
    assert got.read_bytes() == want.read_bytes()


@pytest.mark.parametrize("block", [BLOCK_FRAMES, 100])
def test_streamed_recording_is_save_mcap_byte_for_byte(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, block: int) -> None:
    """BVH -> .mcap in blocks: the bytes of save_mcap on the whole take (its causal calc computed block by block)."""
    monkeypatch.setattr(streaming, "BLOCK_FRAMES", block)
    want, got = tmp_path / "want.mcap", tmp_path / "got.mcap"
    save_mcap(read_bvh(DEMO), want, start_ns=T0)
    assert streaming.convert_bvh(BvhReader.open(DEMO), got, start_ns=T0) == read_bvh(DEMO).n_frames
    assert got.read_bytes() == want.read_bytes()


def test_convert_to_mcap_streams_the_recording_save_writes(tmp_path: Path) -> None:
    """Through convert (stamped now): the same messages, and the same motion and calc read back, as save()."""
    want, got = tmp_path / "want.mcap", tmp_path / "got.mcap"
    ab.save(reorder_rotations(read_bvh(DEMO), "ZXY"), want)
    convert(DEMO, got, order="ZXY")
    topics = [[m.topic for m in RecordingReader(p)] for p in (want, got)]
    assert topics[0] == topics[1] and len(topics[0]) > 2 * 1064
    assert load_mcap(got).motion.tobytes() == load_mcap(want).motion.tobytes()
    assert load_mcap_calc(got).A.tobytes() == load_mcap_calc(want).A.tobytes()


# ------------------------------------------------------------------ .calc input
@pytest.fixture(scope="module")
def demo_calc(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The demo as a calc file (written by axisbridge: its own metadata lines)."""
    path = tmp_path_factory.mktemp("calc") / "demo.calc"
    ab.save(read_bvh(DEMO).to_calc(), path)
    return path


def _bare(calc: Path, tmp_path: Path) -> Path:
    """The calc file without its metadata lines (the column names first): the writer makes its own header."""
    lines = calc.read_text().splitlines(keepends=True)
    at = next(i for i, line in enumerate(lines) if line.startswith("01-X-x"))
    path = tmp_path / "bare.calc"
    path.write_text("".join(lines[at:]))
    return path


def _whole_calc(src: Path, dst: Path, bones: int | None = None, order: str | None = None, **kw: object) -> None:
    """What convert wrote before it streamed calc input: read the whole file, convert it, save it."""
    calc = read_calc(src)
    if dst.suffix == ".calc" and bones == 21:
        calc = _subset_bones(calc, 21)
    if dst.suffix == ".calc" or (dst.suffix == ".csv" and not kw.get("world")):
        ab.save(calc, dst, **kw)  # type: ignore[arg-type]
        return
    avatar = axis_neuron_skeleton(name=calc.name) if order is None else axis_neuron_skeleton(rotation_order=order)
    ab.save(Take.from_calc(calc, avatar), dst, **kw)  # type: ignore[arg-type]


CALC_CASES = [
    ("out.calc", {}),
    ("out.calc", {"bones": 21}),
    ("out.calc", {"precision": 3}),
    ("out.csv", {}),
    ("out.csv", {"world": True}),
    ("out.bvh", {}),
    ("out.bvh", {"order": "ZXY"}),
]


@pytest.mark.parametrize("bare", [False, True])
@pytest.mark.parametrize(("name", "options"), CALC_CASES)
def test_streamed_calc_is_the_whole_file_conversion(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, demo_calc: Path, bare: bool, name: str, options: dict[str, object]
) -> None:
    """calc IN in blocks of 512 rows (the demo's 1064 cross two boundaries): the bytes of the whole-file conversion."""
    monkeypatch.setattr(streaming, "BLOCK_FRAMES", 512)
    src = _bare(demo_calc, tmp_path) if bare else demo_calc
    want, got = tmp_path / ("want-" + name), tmp_path / name
    _whole_calc(src, want, **dict(options))
    assert convert(src, got, **options) == 1064  # type: ignore[arg-type]
    assert got.read_bytes() == want.read_bytes()


def test_streamed_calc_to_recording_is_save_mcap_byte_for_byte(tmp_path: Path, demo_calc: Path) -> None:
    want, got = tmp_path / "want.mcap", tmp_path / "got.mcap"
    calc = read_calc(demo_calc)
    save_mcap(Take.from_calc(calc, axis_neuron_skeleton(name=calc.name)), want, start_ns=T0)
    motion = streaming.CalcMotion(CalcReader(demo_calc), axis_neuron_skeleton(name="demo"))
    streaming.convert_bvh(motion, got, start_ns=T0)
    assert got.read_bytes() == want.read_bytes()


def test_calc_reader_blocks_are_the_file(demo_calc: Path) -> None:
    reader = CalcReader(demo_calc)
    blocks = list(reader.blocks(300))
    assert [b.n_frames for b in blocks] == [300, 300, 300, 164] and reader.n_frames == 1064
    whole = read_calc(demo_calc)
    assert np.concatenate([b.Q for b in blocks]).tobytes() == whole.Q.tobytes()
    assert blocks[0].metadata == whole.metadata and not blocks[1].metadata


def test_a_bad_calc_row_late_in_the_file_is_named_and_leaves_no_output(tmp_path: Path, demo_calc: Path) -> None:
    lines = demo_calc.read_text().splitlines()
    lines[-20] = lines[-20].replace("\t", "\tnope\t", 1)
    path = tmp_path / "bad.calc"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(CalcFormatError) as whole:
        read_calc(path)
    for out in ("out.calc", "out.bvh", "out.mcap"):
        with pytest.raises(CalcFormatError) as streamed:
            convert(path, tmp_path / out)
        assert str(streamed.value) == str(whole.value)
        assert f":{len(lines) - 19}:" in str(streamed.value)
        assert not (tmp_path / out).exists()


def test_a_calc_bone_selection_that_does_not_fit_fails_before_any_output(tmp_path: Path, demo_calc: Path) -> None:
    bare = read_calc(demo_calc)
    odd = tmp_path / "odd.calc"
    ab.save(_subset_bones(bare, 21), odd)
    with pytest.raises(UnsupportedFormatError):
        convert(odd, tmp_path / "out.calc", bones=59)
    assert not (tmp_path / "out.calc").exists()
