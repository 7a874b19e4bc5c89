"""Every malformed file gets a typed error that names the file and the line at fault."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import axisbridge as ab
from axisbridge.errors import AxisBridgeError, BvhFormatError, CalcFormatError, CsvFormatError, FormatError, UnsupportedFormatError
from axisbridge.formats.bvh import read_bvh
from axisbridge.formats.calc import read_calc, write_calc
from axisbridge.formats.csv import read_csv, write_csv
from axisbridge.model.calc import CalcData
from axisbridge.model.presets import CALC_BONES_21

GOOD = [
    "HIERARCHY",  # 1
    "ROOT Hips",  # 2
    "{",  # 3
    "\tOFFSET 0 0 0",  # 4
    "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",  # 5
    "\tJOINT Spine",  # 6
    "\t{",  # 7
    "\t\tOFFSET 0 10 0",  # 8
    "\t\tCHANNELS 3 Zrotation Xrotation Yrotation",  # 9
    "\t\tEnd Site",  # 10
    "\t\t{",  # 11
    "\t\t\tOFFSET 0 5 0",  # 12
    "\t\t}",  # 13
    "\t}",  # 14
    "}",  # 15
    "MOTION",  # 16
    "Frames: 2",  # 17
    "Frame Time: 0.01",  # 18
    "1 2 3 4 5 6 7 8 9",  # 19
    "9 8 7 6 5 4 3 2 1",  # 20
]


def _edit(**lines: str | None) -> str:
    """GOOD with line ``L<n>`` replaced (None deletes it)."""
    out = []
    for i, text in enumerate(GOOD, 1):
        new = lines.get(f"L{i}", text)
        if new is not None:
            out.append(new)
    return "\n".join(out) + "\n"


def test_good_base_reads(tmp_path: Path) -> None:
    path = tmp_path / "good.bvh"
    path.write_text(_edit())
    take = read_bvh(path)
    assert take.motion.shape == (2, 9)


# (id, text, expected line or None, words the message must contain)
BVH_CASES = [
    ("empty", "", None, "empty"),
    ("blank", "\n  \n\n", None, "empty"),
    ("missing HIERARCHY", "\n".join(GOOD[1:]), 1, "HIERARCHY"),
    ("missing MOTION", "\n".join(GOOD[:15]) + "\n", 15, "MOTION"),
    ("unclosed brace", _edit(L14=None), 15, "unbalanced"),
    ("extra brace", _edit(L15="}\n}"), 16, "unbalanced"),
    ("unknown channel", _edit(L9="\t\tCHANNELS 3 Zrotation Xrot Yrotation"), 9, "unknown channel"),
    ("miscounted channels", _edit(L9="\t\tCHANNELS 3 Zrotation Xrotation"), 9, "CHANNELS 3 is followed by 2"),
    ("channel count not a number", _edit(L9="\t\tCHANNELS three Zrotation Xrotation Yrotation"), 9, "not an integer"),
    ("repeated channel", _edit(L9="\t\tCHANNELS 3 Zrotation Zrotation Yrotation"), 9, "repeated"),
    ("non-numeric offset", _edit(L8="\t\tOFFSET 0 ten 0"), 8, "'ten' is not a number"),
    ("short offset", _edit(L8="\t\tOFFSET 0 10"), 8, "3 numbers"),
    ("no brace after JOINT", _edit(L7=None), 7, "expected '{'"),
    ("JOINT without a name", _edit(L6="\tJOINT"), 6, "without a name"),
    ("duplicate joint name", _edit(L6="\tJOINT Hips"), 6, "duplicate joint name 'Hips'"),
    ("unexpected keyword", _edit(L8="\t\tOFFSETS 0 10 0"), 8, "unexpected"),
    ("missing Frames", _edit(L17=None), 17, "Frames:"),
    ("negative frames", _edit(L17="Frames: -1"), 17, "negative"),
    ("fractional frames", _edit(L17="Frames: 2.5"), 17, "whole number"),
    ("zero frame time", _edit(L18="Frame Time: 0"), 18, "positive"),
    ("negative frame time", _edit(L18="Frame Time: -0.01"), 18, "positive"),
    ("non-numeric frame time", _edit(L18="Frame Time: fast"), 18, "not a number"),
    ("nan frame time", _edit(L18="Frame Time: nan"), 18, "positive"),
    ("too few values", _edit(L19="1 2 3 4 5 6 7 8"), 19, "too few"),
    ("too many values", _edit(L20="9 8 7 6 5 4 3 2 1 0"), 20, "too many"),
    ("short and long rows", _edit(L19="1 2 3 4 5 6 7 8", L20="9 8 7 6 5 4 3 2 1 0"), 19, "too few"),
    ("non-numeric value", _edit(L20="9 8 seven 6 5 4 3 2 1"), 20, "'seven' is not a number"),
    ("nan value", _edit(L19="1 2 3 nan 5 6 7 8 9"), 19, "finite"),
    ("fewer rows than Frames", _edit(L17="Frames: 3"), 20, "declares 3"),
    ("more rows than Frames", _edit(L17="Frames: 1"), 20, "more motion rows"),
    ("second End Site", _edit(L13="\t\t}\n\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 0 6 0\n\t\t}"), 14, "second End Site (first on line 10)"),
]


@pytest.mark.parametrize(("text", "line", "words"), [c[1:] for c in BVH_CASES], ids=[c[0] for c in BVH_CASES])
def test_bad_bvh(tmp_path: Path, text: str, line: int | None, words: str) -> None:
    path = tmp_path / "bad.bvh"
    path.write_text(text)
    with pytest.raises(BvhFormatError) as info:
        read_bvh(path)
    err = info.value
    assert isinstance(err, AxisBridgeError) and isinstance(err, ValueError)
    assert err.path == str(path)
    assert err.line == line
    assert words in str(err)
    assert str(err).startswith(f"{path}:{line}: " if line is not None else f"{path}: ")
    assert "\n" not in str(err)


@pytest.mark.parametrize("crlf", [False, True])
def test_line_numbers_with_crlf_and_blank_lines(tmp_path: Path, crlf: bool) -> None:
    text = _edit(L19="\n1 2 3 4 5 6 7 8 9", L20="9 8 7 6 5 4 3 2")  # blank line 19; short row on 21
    if crlf:
        text = text.replace("\n", "\r\n")
    path = tmp_path / "bad.bvh"
    path.write_bytes(text.encode())
    with pytest.raises(BvhFormatError) as info:
        read_bvh(path)
    assert info.value.line == 21


@pytest.mark.parametrize("newline", ["\r\n", "\r\r\n"], ids=["crlf", "crlf-twice"])
def test_a_file_converted_to_crlf_reads_as_the_original(tmp_path: Path, newline: str) -> None:
    path = tmp_path / "dos.bvh"
    path.write_bytes(_edit().replace("\n", newline).encode())  # "\r\r\n": converted twice
    take = read_bvh(path)
    np.testing.assert_array_equal(take.motion, [[1, 2, 3, 4, 5, 6, 7, 8, 9], [9, 8, 7, 6, 5, 4, 3, 2, 1]])


def test_binary_garbage(tmp_path: Path) -> None:
    path = tmp_path / "garbage.bvh"
    path.write_bytes(bytes(range(256)) * 40)
    with pytest.raises(BvhFormatError, match="binary") as info:
        read_bvh(path)
    assert info.value.line == 1


def test_binary_garbage_in_motion(tmp_path: Path) -> None:
    path = tmp_path / "garbage.bvh"
    path.write_bytes(_edit(L20="\xff\xfe\x00\x01 8 7 6 5 4 3 2 1").encode("latin-1"))
    with pytest.raises(BvhFormatError) as info:
        read_bvh(path)
    assert info.value.line == 20


def test_missing_file_is_os_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        read_bvh(tmp_path / "nope.bvh")


def test_unsupported_suffix(tmp_path: Path) -> None:
    with pytest.raises(UnsupportedFormatError, match=r"\.txt"):
        ab.load(tmp_path / "walk.txt")
    take = ab.load(_write(tmp_path / "good.bvh", _edit()))
    with pytest.raises(UnsupportedFormatError, match=r"\.fbx"):
        ab.save(take, tmp_path / "walk.fbx")


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# ------------------------------------------------------------------- calc
def _good_calc(tmp_path: Path, frames: int = 3) -> list[str]:
    rng = np.random.default_rng(3)
    n = 21
    q = rng.normal(size=(frames, n, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    calc = CalcData(
        CALC_BONES_21,
        np.round(rng.normal(size=(frames, n, 3)), 4),
        np.round(rng.normal(size=(frames, n, 3)), 4),
        np.round(q, 4),
        np.round(rng.normal(size=(frames, n, 3)), 4),
        np.round(rng.normal(size=(frames, n, 3)), 4),
        np.ones((frames, 2)),
        metadata=["Zd:\t-0.0094\t0.9997\t0", "bones:\t21"],
    )
    path = tmp_path / "good.calc"
    write_calc(calc, path)
    lines = path.read_text().splitlines()
    assert lines[2].startswith("01-X-x\t")
    return lines


def _bad_calc(tmp_path: Path, lines: list[str]) -> CalcFormatError:
    path = tmp_path / "bad.calc"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(CalcFormatError) as info:
        read_calc(path)
    assert info.value.path == str(path)
    assert "\n" not in str(info.value)
    return info.value


def test_calc_good_base_reads(tmp_path: Path) -> None:
    lines = _good_calc(tmp_path)
    calc = read_calc(tmp_path / "good.calc")
    assert calc.n_frames == 3 and calc.n_bones == 21
    assert len(lines) == 6


def test_calc_short_row(tmp_path: Path) -> None:
    lines = _good_calc(tmp_path)
    lines[4] = "\t".join(lines[4].split("\t")[:-3])
    err = _bad_calc(tmp_path, lines)
    assert err.line == 5 and "too few" in str(err)


def test_calc_long_row(tmp_path: Path) -> None:
    lines = _good_calc(tmp_path)
    lines[5] += "\t1.0\t2.0"
    err = _bad_calc(tmp_path, lines)
    assert err.line == 6 and "too many" in str(err)


def test_calc_trailing_separator_is_fine(tmp_path: Path) -> None:
    lines = _good_calc(tmp_path)
    path = tmp_path / "trailing.calc"
    path.write_text("\n".join(lines[:2] + [line + "\t" for line in lines[2:]]) + "\n")
    assert read_calc(path).n_frames == 3


def test_calc_non_numeric_value(tmp_path: Path) -> None:
    lines = _good_calc(tmp_path)
    cells = lines[3].split("\t")
    cells[7] = "oops"
    lines[3] = "\t".join(cells)
    err = _bad_calc(tmp_path, lines)
    assert err.line == 4 and "'oops'" in str(err) and "value 8" in str(err)


def test_calc_no_header(tmp_path: Path) -> None:
    lines = _good_calc(tmp_path)
    del lines[2]
    err = _bad_calc(tmp_path, lines)
    assert "no column-name line" in str(err)


def test_calc_empty(tmp_path: Path) -> None:
    err = _bad_calc(tmp_path, [])
    assert "empty" in str(err)


def test_calc_unknown_column(tmp_path: Path) -> None:
    lines = _good_calc(tmp_path)
    lines[2] = lines[2].replace("01-V-y", "01-V-q")
    err = _bad_calc(tmp_path, lines)
    assert err.line == 3 and "01-V-q" in str(err)


def test_calc_without_a_frame_time_is_read_at_the_specs_1_120(tmp_path: Path) -> None:
    lines = _good_calc(tmp_path)
    path = tmp_path / "vendor.calc"
    path.write_text("\n".join(lines) + "\n")  # Zd: and bones: only, as Axis Neuron writes it: no frame-time line
    assert read_calc(path).frame_time == pytest.approx(1 / 120)  # SPEC section 5: the default for 21 bones


@pytest.mark.parametrize(("column", "words"), [("05-A-y", "05-A-y"), ("contactR", "contactL and contactR must come together")])
def test_calc_missing_column(tmp_path: Path, column: str, words: str) -> None:
    lines = _good_calc(tmp_path)
    cols = lines[2].split("\t")
    at = cols.index(column)
    lines = [lines[0], lines[1]] + ["\t".join(c for k, c in enumerate(row.split("\t")) if k != at) for row in lines[2:]]
    err = _bad_calc(tmp_path, lines)
    assert err.line == 3 and words in str(err)


def test_calc_bone_count_disagrees_with_bones_line(tmp_path: Path) -> None:
    lines = _good_calc(tmp_path)
    lines[1] = "bones:\t59"
    err = _bad_calc(tmp_path, lines)
    assert err.line == 2 and "59" in str(err)


def test_calc_odd_bone_count_needs_names(tmp_path: Path) -> None:
    lines = _good_calc(tmp_path)
    keep = [k for k, c in enumerate(lines[2].split("\t")) if not c.startswith("21-")]
    lines = [lines[0]] + ["\t".join(row.split("\t")[k] for k in keep) for row in lines[2:]]
    err = _bad_calc(tmp_path, lines)
    assert "20 bones" in str(err) and "bone-names:" in str(err)


def test_calc_binary_garbage(tmp_path: Path) -> None:
    path = tmp_path / "garbage.calc"
    path.write_bytes(bytes(range(256)) * 10)
    with pytest.raises(CalcFormatError, match="binary"):
        read_calc(path)


def test_calc_bad_frame_time(tmp_path: Path) -> None:
    _good_calc(tmp_path)
    with pytest.raises(CalcFormatError, match="positive"):
        read_calc(tmp_path / "good.calc", frame_time=0.0)


# -------------------------------------------------------------------- csv
def test_csv_errors(tmp_path: Path) -> None:
    take = read_bvh(_write(tmp_path / "good.bvh", _edit()))
    path = tmp_path / "t.csv"
    write_csv(take, path)
    good = path.read_text().splitlines()
    assert np.array_equal(read_csv(path, take.skeleton).motion, take.motion)
    cases = [
        ([], 1, "empty"),
        (["frame," + good[0].split(",", 1)[1]] + good[1:], 1, "'time'"),
        ([good[0].replace("Spine.Xrotation", "Spine.Xrot")] + good[1:], 1, "Spine.Xrotation"),
        (good[:2] + [good[2].rsplit(",", 1)[0]], 3, "row has 9 values"),
        (good[:2] + [good[2].replace(",", ",x", 1)], 3, "is not a number"),
    ]
    for lines, line, words in cases:
        path.write_text("\n".join(lines) + ("\n" if lines else ""))
        with pytest.raises(CsvFormatError) as info:
            read_csv(path, take.skeleton)
        assert info.value.line == line, lines[:1]
        assert words in str(info.value)
        assert isinstance(info.value, FormatError)
