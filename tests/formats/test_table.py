"""The vectorised motion-row parser: every value bit for bit Python's float(), any bytes a value or a refusal."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from axisbridge.errors import BvhFormatError
from axisbridge.formats import bvh
from axisbridge.formats._table import parse_table
from axisbridge.formats.bvh import BvhReader, read_bvh

DEMO = Path(bvh.__file__).parent.parent / "data"


def _bits(values: np.ndarray) -> list[int]:
    return [struct.unpack("<Q", struct.pack("<d", v))[0] for v in np.asarray(values, dtype=np.float64).ravel().tolist()]


def _float_rows(text: bytes) -> list[list[float]]:
    rows = [line.split() for line in text.split(b"\n")]
    return [[float(t) for t in row] for row in rows if row]


REAL_BVH = ("meredith_walk.bvh", "mixamo_zyx.bvh", "mocapbank_zxy.bvh")


@pytest.mark.parametrize("name", ["demo_walk.bvh", *REAL_BVH])
def test_real_takes_read_bit_for_bit_as_float(shared_data: Path, name: str) -> None:
    path = DEMO / name if name == "demo_walk.bvh" else shared_data / name
    data = path.read_bytes()
    motion = data[data.index(b"\n", data.index(b"Frame Time:")) + 1 :]
    expected = _float_rows(motion)
    got = parse_table(motion, len(expected[0]))
    assert got is not None, "the fast path takes the file"
    assert got.shape == (len(expected), len(expected[0]))
    assert _bits(got) == _bits(np.array(expected))
    assert _bits(read_bvh(path).motion) == _bits(np.array(expected))


def _decimal_token() -> st.SearchStrategy[str]:
    """Tokens float() reads: signs, no leading digit, many digits, leading zeros, exponents, a trailing point."""
    digits = st.text("0123456789", min_size=0, max_size=22)
    sign = st.sampled_from(["", "-", "+"])
    exponent = st.one_of(
        st.just(""), st.builds(lambda e, s, d: e + s + d, st.sampled_from("eE"), sign, st.text("0123456789", min_size=1, max_size=3))
    )

    def build(s: str, whole: str, point: bool, frac: str, exp: str) -> str:
        if not whole and not frac:
            whole = "0"
        return s + whole + ("." + frac if point or not whole else "") + (exp if whole or frac else "")

    return st.builds(build, sign, digits, st.booleans(), digits, exponent)


_SEP = st.sampled_from([" ", "  ", "\t", " \t "])
_END = st.sampled_from(["\n", "\r\n", "\r\r\n", " \n", "\n\n"])


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data(), st.integers(1, 7), st.integers(0, 6))
def test_rows_of_any_decimal_tokens_are_float_of_each(data: st.DataObject, columns: int, rows: int) -> None:
    tokens = st.one_of(
        _decimal_token(), st.floats(allow_nan=False, allow_infinity=False).map(repr), st.floats(-1e4, 1e4).map(lambda v: f"{v:.6f}")
    )
    table = [[data.draw(tokens) for _ in range(columns)] for _ in range(rows)]
    text = "".join(data.draw(_SEP).join(row) + data.draw(_END) for row in table)
    if data.draw(st.booleans()) and text:
        text = text.rstrip("\n")  # the last line may lack its end
    expected = [[float(t) for t in row] for row in table]
    got = parse_table(text.encode("ascii"), columns)
    if any(not math.isfinite(v) for row in expected for v in row):
        assert got is None  # "1e999": the caller's exact path names it
        return
    assert got is not None
    assert got.shape == (rows, columns)
    assert _bits(got) == _bits(np.array(expected).reshape(rows, columns))


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**53 + 10), st.integers(0, 17), st.booleans())
def test_long_and_exact_edge_digits(whole: int, fraction: int, negative: bool) -> None:
    digits = str(whole).rjust(fraction + 1, "0")
    token = ("-" if negative else "") + (digits[: len(digits) - fraction] + "." + digits[len(digits) - fraction :] if fraction else digits)
    got = parse_table(f"{token} 1.5\n".encode(), 2)
    assert got is not None
    assert _bits(got[0]) == _bits(np.array([float(token), 1.5]))


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=300), st.integers(1, 5))
def test_any_bytes_give_values_or_none(raw: bytes, columns: int) -> None:
    got = parse_table(raw, columns)
    if got is None:
        return
    assert got.dtype == np.float64 and got.ndim == 2 and got.shape[1] == columns
    assert np.isfinite(got).all()
    text = raw.decode("latin-1")
    rows = [line.split() for line in text.split("\n")]
    assert _bits(got) == _bits(np.array([[float(t) for t in row] for row in rows if row]).reshape(-1, columns))


_ALPHABET = st.sampled_from(list("0123456789.+-eE \t\r\n") + ["\n", " ", "1", "\x00", "\xa0", "x", "_", "inf"])


@settings(max_examples=500, deadline=None)
@given(st.lists(_ALPHABET, max_size=80), st.integers(1, 4))
def test_near_numeric_text_gives_values_or_none(chars: list[str], columns: int) -> None:
    raw = "".join(chars).encode("latin-1")
    got = parse_table(raw, columns)
    if got is None:
        return
    rows = [line.split() for line in raw.decode("latin-1").split("\n")]
    assert _bits(got) == _bits(np.array([[float(t) for t in row] for row in rows if row]).reshape(-1, columns))


def test_what_the_fast_path_leaves_to_the_exact_one() -> None:
    assert parse_table(b"1 2\n3\n", 2) is None  # a short row
    assert parse_table(b"1 x\n", 2) is None
    assert parse_table(b"1 1_0\n", 2) is None  # float() reads it; the row-by-row path decides
    assert parse_table(b"1 1e999\n", 2) is None  # not finite
    assert parse_table(b"1 1.2.3\n", 2) is None
    assert parse_table(b"1\x0b2\n", 2) is None  # a control character
    assert parse_table(b"1 \xa02\n", 2) is None  # a latin-1 space
    got = parse_table(b"\n  \n-0.0 .5\n5. +7e-1\n", 2)
    assert got is not None and _bits(got) == _bits(np.array([[-0.0, 0.5], [5.0, 0.7]]))
    assert parse_table(b"", 3) is not None and parse_table(b"", 3).shape == (0, 3)  # type: ignore[union-attr]


HEADER = "HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0 0\n\tCHANNELS 3 Xposition Yposition Zposition\n}\nMOTION\nFrames: {n}\nFrame Time: 0.01\n"


def _motion_file(tmp_path: Path, rows: list[str]) -> Path:
    path = tmp_path / "t.bvh"
    path.write_bytes((HEADER.replace("{n}", str(len(rows))) + "".join(r + "\n" for r in rows)).encode("latin-1"))
    return path


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.lists(
        st.lists(st.one_of(_decimal_token(), st.sampled_from(["nan", "x", "1_0", "\xa01", "1e999", "--1"])), min_size=2, max_size=4),
        max_size=5,
    )
)
def test_a_file_reads_as_float_of_each_token_or_names_the_line(tmp_path: Path, table: list[list[str]]) -> None:
    path = _motion_file(tmp_path, [" ".join(row) for row in table])
    try:
        expected = [[float(t) for t in row] for row in table]
        good = all(len(row) == 3 for row in expected) and all(math.isfinite(v) for row in expected for v in row)
    except ValueError:
        good = False
    if good:
        take = read_bvh(path)
        assert _bits(take.motion) == _bits(np.array(expected).reshape(-1, 3))
        return
    with pytest.raises(BvhFormatError) as info:
        read_bvh(path)

    def bad(row: list[str]) -> bool:
        try:
            values = [float(t) for t in row]
        except ValueError:
            return True
        return len(values) != 3 or not all(math.isfinite(v) for v in values)

    assert info.value.line == 10 + next(k for k, row in enumerate(table) if bad(row))  # the first bad row's line


def test_blocks_share_the_parser_and_name_the_line_across_chunks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rows = [f"{i}.25 -{i}.5 {i}e-3" for i in range(300)]
    rows[250] = "1 2 three"
    path = _motion_file(tmp_path, rows)
    monkeypatch.setattr(bvh, "MOTION_CHUNK_BYTES", 64)  # many chunks, each a few lines
    reader = BvhReader.open(path)
    seen = []
    with pytest.raises(BvhFormatError, match="'three' is not a number") as info:
        for block in reader.blocks(7):
            assert block.shape[0] == 7  # exactly the size asked, across chunk ends
            seen.append(block)
    assert info.value.line == 10 + 250
    assert len(seen) == 250 // 7  # every whole block before the bad line came, across many 64-byte chunks
    got = np.concatenate(seen)
    assert _bits(got) == _bits(np.array([[float(t) for t in r.split()] for r in rows[: got.shape[0]]]))


def test_a_motion_line_beyond_the_cap_is_named(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(bvh, "MAX_LINE_BYTES", 1000)
    monkeypatch.setattr(bvh, "MOTION_CHUNK_BYTES", 100)
    path = _motion_file(tmp_path, ["1 2 3", "1 " * 600 + "2 3"])
    with pytest.raises(BvhFormatError, match="longer than 1000 bytes") as info:
        read_bvh(path)
    assert info.value.line == 11


def test_a_row_the_fast_parsers_refuse_reads_as_the_line_scan_reads_it(tmp_path: Path) -> None:
    """latin-1 NBSP (0xa0) is whitespace to the line scan and ``1_0`` is float()'s 10: no bare ValueError escapes."""
    path = _motion_file(tmp_path, ["1_0 1_0 \xa01"])
    assert read_bvh(path).motion.tolist() == [[10.0, 10.0, 1.0]]
