"""Axis Neuron calc text files (SPEC section 5): layout, metadata kept verbatim, round trips."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import axisbridge as ab
from axisbridge.formats import load_calc
from axisbridge.formats.bvh import read_bvh
from axisbridge.formats.calc import calc_columns, read_calc, write_calc
from axisbridge.model.calc import DEFAULT_CALC_FRAME_TIME, CalcData
from axisbridge.model.presets import CALC_BONES_21, CALC_BONES_59
from axisbridge.take import Take

# The seed's metadata lines (SPEC section 5), shortened.
SEED_METADATA = [
    "Zd:\t-0.0094\t0.9997\t0",
    "bones:\t21",
    "bone:\t0.0165\t0.9925\t0.1214\t0.1538\t0.9835\t-0.0954",
    "bone1:\t-0.9935\t0.03\t-0.1103\t-0.0003\t0.0966\t0.9953",
    "L:\t0.0105\t0.21\t0.21\t0.0253\t0.21\t0.21\t0.0253\t0.08",
]


def _seed_like_text(frames: int = 4) -> tuple[str, np.ndarray]:
    """A 21-bone calc file as Axis Neuron writes it (trailing tab on every line) and its value matrix."""
    header = []
    for b in range(1, 22):
        header += [f"{b:02d}-{q}-{c}" for q in "XVQAW" for c in ("sxyz" if q == "Q" else "xyz")]
        if b == 21:
            header += ["contactL", "contactR"]
    values = np.round(np.arange(frames * len(header)).reshape(frames, len(header)) * 0.0137 - 3.0, 4)
    rows = ["\t".join(f"{v:.4f}" for v in row) for row in values]
    lines = SEED_METADATA + ["\t".join(header)] + rows
    return "\n".join(line + "\t" for line in lines) + "\n", values


def test_read_seed_layout(tmp_path: Path) -> None:
    text, values = _seed_like_text()
    path = tmp_path / "seed.calc"
    path.write_text(text)
    calc = read_calc(path)
    assert calc.bones == CALC_BONES_21
    assert calc.n_frames == 4
    assert calc.frame_time == DEFAULT_CALC_FRAME_TIME
    assert calc.name == "seed"
    assert calc.metadata == [line + "\t" for line in SEED_METADATA]
    # bone 01: columns 0..15 = X V Q A W; bone 02 starts at 16
    assert np.array_equal(calc.X[:, 0], values[:, 0:3])
    assert np.array_equal(calc.V[:, 0], values[:, 3:6])
    assert np.array_equal(calc.Q[:, 0], values[:, 6:10])
    assert np.array_equal(calc.A[:, 0], values[:, 10:13])
    assert np.array_equal(calc.W[:, 0], values[:, 13:16])
    assert np.array_equal(calc.X[:, 1], values[:, 16:19])
    assert np.array_equal(calc.W[:, 20], values[:, 20 * 16 + 13 : 21 * 16])
    assert np.array_equal(calc.contact, values[:, 336:338])


def test_seed_round_trip_is_verbatim(tmp_path: Path) -> None:
    text, _ = _seed_like_text()
    src = tmp_path / "seed.calc"
    src.write_text(text)
    calc = read_calc(src, frame_time=0.01)
    assert calc.frame_time == 0.01
    out = tmp_path / "out.calc"
    write_calc(calc, out)
    written = out.read_text().splitlines()
    original = text.splitlines()
    assert written[:5] == original[:5]  # metadata verbatim, trailing tab included
    # data lines: same numbers printed the same way (we write no trailing separator)
    assert [line.rstrip("\t") for line in original[5:]] == written[5:]
    back = read_calc(out)
    for key in ("X", "V", "Q", "A", "W", "contact"):
        assert np.array_equal(getattr(back, key), getattr(calc, key)), key


def _random_calc(bones: tuple[str, ...], frames: int = 5, seed: int = 0) -> CalcData:
    rng = np.random.default_rng(seed)
    n = len(bones)
    q = rng.normal(size=(frames, n, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return CalcData(
        bones,
        rng.normal(size=(frames, n, 3)),
        rng.normal(size=(frames, n, 3)),
        q,
        rng.normal(size=(frames, n, 3)),
        rng.normal(size=(frames, n, 3)),
        rng.random((frames, 2)),
    )


def test_59_bones_contact_after_bone_21(tmp_path: Path) -> None:
    calc = _random_calc(CALC_BONES_59)
    path = tmp_path / "fingers.calc"
    write_calc(calc, path)
    lines = path.read_text().splitlines()
    assert lines[:2] == [lines[0], "bones:\t59"] and lines[0].startswith("Zd:\t")
    header = lines[5].split("\t")  # line 6, as in an Axis Neuron export
    assert len(header) == 59 * 16 + 2 == 946
    assert header[336:338] == ["contactL", "contactR"] and header[338] == "22-X-x" and header[-1] == "59-W-z"
    assert header == calc_columns(CALC_BONES_59)
    back = read_calc(path)
    assert back.bones == CALC_BONES_59
    for key in ("X", "V", "Q", "A", "W", "contact"):
        assert np.array_equal(getattr(back, key), getattr(calc, key)), key  # exact: shortest repr


def test_written_header_without_metadata(tmp_path: Path) -> None:
    calc = _random_calc(CALC_BONES_21)
    # facing: the hip's bone Z axis (forward) at frame 0 in N-E-D; identity faces east
    calc.Q[0, 0] = (1.0, 0.0, 0.0, 0.0)
    path = tmp_path / "new.calc"
    write_calc(calc, path)
    lines = path.read_text().splitlines()
    assert lines[0] == "Zd:\t0.0000\t1.0000\t0.0000"
    assert lines[1] == "bones:\t21"
    assert lines[2] == f"frame-time:\t{calc.frame_time!r}" and lines[3] == "written-by:\taxisbridge"
    # padded to Axis Neuron's 5 metadata lines: a reader that skips five lines finds the column names on line 6
    assert lines[4].startswith("note:\t") and lines[5].startswith("01-X-x\t01-X-y\t01-X-z\t01-V-x")
    back = read_calc(path)
    assert back.metadata == lines[:5]
    other = tmp_path / "again.calc"
    back.frame_time = 0.01
    write_calc(back, other)  # the metadata kept, its frame-time line what it is now
    assert other.read_text().splitlines()[:5] == lines[:2] + ["frame-time:\t0.01"] + lines[3:5]


def test_non_axis_skeleton_uses_bone_names_line(tmp_path: Path) -> None:
    bones = tuple(f"Bone{i}" for i in range(23))
    calc = _random_calc(bones, seed=2)
    calc.origin = np.array([1.5, 90.25, -3.0])
    path = tmp_path / "other.calc"
    write_calc(calc, path)
    lines = path.read_text().splitlines()
    assert lines[1] == "bones:\t23"
    assert lines[2] == "bone-names:\t" + "\t".join(bones)
    assert lines[3] == "origin:\t1.5\t90.25\t-3.0"
    header = lines[6].split("\t")  # after frame-time: and written-by:
    assert header[21 * 16 : 21 * 16 + 2] == ["contactL", "contactR"] and header[-1] == "23-W-z"
    back = read_calc(path)
    assert back.bones == bones
    assert np.array_equal(back.origin, calc.origin)
    assert np.array_equal(back.Q, calc.Q)
    # written again from what was read: the same file
    again = tmp_path / "again.calc"
    write_calc(back, again)
    assert again.read_text() == path.read_text()


def test_take_to_calc_file_and_back(tmp_path: Path, axis_take: Take) -> None:
    path = tmp_path / "walk.calc"
    ab.save(axis_take, path)  # Take -> to_calc (59 bones) -> file
    calc = load_calc(path, frame_time=axis_take.frame_time)
    direct = axis_take.to_calc()
    assert calc.bones == direct.bones == CALC_BONES_59
    for key in ("X", "V", "Q", "A", "W", "contact"):
        assert np.array_equal(getattr(calc, key), getattr(direct, key)), key
    assert calc.origin is not None
    take = ab.load(path, frame_time=axis_take.frame_time)  # calc -> Take over the Axis template
    assert take.skeleton.joints == axis_take.skeleton.joints
    want, _ = axis_take.world()
    got, _ = take.world()
    assert np.allclose(got, want, atol=1e-6)


def test_bones_21_from_axis_take(tmp_path: Path, axis_take: Take) -> None:
    path = tmp_path / "body.calc"
    ab.save(axis_take, path, bones=CALC_BONES_21)
    calc = read_calc(path)
    assert calc.bones == CALC_BONES_21
    assert len(path.read_text().splitlines()[-1].split("\t")) == 338


def test_real_bvh_through_calc_keeps_pose(shared_data: Path, tmp_path: Path) -> None:
    take = read_bvh(shared_data / "mocapbank_zxy.bvh")
    path = tmp_path / "mocap.calc"
    ab.save(take, path)
    back = ab.load(path, skeleton=shared_data / "mocapbank_zxy.bvh", frame_time=take.frame_time)
    assert back.skeleton.joints == take.skeleton.joints
    assert np.allclose(back.world()[0], take.world()[0], atol=1e-6)


@pytest.mark.parametrize("precision", [3, 6])
def test_fixed_precision(tmp_path: Path, precision: int, axis_take_factory: Callable[..., Take]) -> None:
    calc = axis_take_factory(n_frames=10).to_calc()
    path = tmp_path / "p.calc"
    write_calc(calc, path, precision=precision)
    back = read_calc(path)
    assert np.array_equal(back.Q, np.round(calc.Q, precision))


def test_a_calc_written_here_keeps_its_frame_time(tmp_path: Path) -> None:
    # Axis Neuron's files store no rate (the reader's default is 1/120 s); ours carry a frame-time: line
    calc = _random_calc(CALC_BONES_21)
    calc.frame_time = 1 / 60
    path = tmp_path / "s60.calc"
    write_calc(calc, path)
    assert read_calc(path).frame_time == 1 / 60 and read_calc(path, 0.01).frame_time == 0.01
    again = tmp_path / "again.calc"
    write_calc(read_calc(path), again)  # a round trip keeps it, not the reader's default
    assert read_calc(again).frame_time == 1 / 60
