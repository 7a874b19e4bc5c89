"""Streaming conversion: a BVH read in blocks gives the bytes of loading the whole take and saving it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import axisbridge as ab
from axisbridge.cli.convert import convert, reorder_rotations
from axisbridge.data import resolve_demo_token
from axisbridge.errors import BvhFormatError
from axisbridge.formats import streaming
from axisbridge.formats.bvh import BvhReader, read_bvh
from axisbridge.kinematics.calc_blocks import BlockCalc, take_extent
from axisbridge.kinematics.calc_convert import motion_to_calc
from axisbridge.model.presets import calc_bones_for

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
