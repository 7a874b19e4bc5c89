"""BVH reading and writing: real files round trip exactly, odd but valid syntax reads."""

from __future__ import annotations

import io
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import axisbridge as ab
from axisbridge.formats._text import column_decimals, format_numbers
from axisbridge.formats.bvh import format_bvh, parse_bvh, read_bvh, write_bvh
from axisbridge.model.skeleton import Skeleton
from axisbridge.take import Take

REAL_BVH = ("meredith_walk.bvh", "mixamo_zyx.bvh", "mocapbank_zxy.bvh")

# (joints, channels, frames, frame time, first joint's channels, End Sites)
REAL_FACTS = {
    "meredith_walk.bvh": (23, 72, 1064, 0.008333, ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"), 7),
    "mixamo_zyx.bvh": (55, 168, 69, 0.0333333, ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"), 15),
    "mocapbank_zxy.bvh": (19, 60, 455, 0.033333, ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"), 5),
}


def _motion_tokens(text: str) -> list[str]:
    return text.split("Frame Time:", 1)[1].split()[1:]


@pytest.mark.parametrize("name", REAL_BVH)
def test_real_file_facts(shared_data: Path, name: str) -> None:
    take = read_bvh(shared_data / name)
    joints, channels, frames, frame_time, root_channels, ends = REAL_FACTS[name]
    assert take.skeleton.n_joints == joints
    assert take.skeleton.n_channels == channels
    assert take.n_frames == frames
    assert take.frame_time == frame_time
    assert take.skeleton.channels[0] == root_channels
    assert len(take.skeleton.end_sites) == ends
    assert take.name == Path(name).stem
    # the first MOTION row, as printed in the file
    first_row = _motion_tokens((shared_data / name).read_text())[:channels]
    assert np.array_equal(take.motion[0], np.array(first_row, dtype=float))


@pytest.mark.parametrize("name", REAL_BVH)
def test_real_file_round_trip_is_exact(shared_data: Path, tmp_path: Path, name: str) -> None:
    src = shared_data / name
    take = read_bvh(src)
    out = tmp_path / name
    write_bvh(take, out)
    back = read_bvh(out)
    assert back.skeleton == take.skeleton  # hierarchy, channels, offsets, End Sites
    assert back.skeleton.parents == take.skeleton.parents
    assert np.array_equal(back.motion, take.motion)
    assert back.frame_time == take.frame_time
    # the numbers are printed exactly as in the original file
    assert _motion_tokens(out.read_text()) == _motion_tokens(src.read_text())


def test_mixamo_names_with_colons_and_joint_with_channels_and_end_site(shared_data: Path) -> None:
    sk = read_bvh(shared_data / "mixamo_zyx.bvh").skeleton
    j = sk.index("mixamorig:HeadTop_End")
    assert sk.channels[j] == ("Zrotation", "Yrotation", "Xrotation")
    assert np.array_equal(sk.end_sites["mixamorig:HeadTop_End"], [0.0, 0.0, 0.0])
    assert np.allclose(sk.offsets[sk.index("mixamorig:Spine")], [0.0, 9.9235, -1.2273])


HAND_MADE = (
    "HIERARCHY\r\n"
    "ROOT\tRoot\r\n"
    "{\r\n"
    "\tOFFSET   1.5e+01\t2.0   -3.25e-1   \r\n"
    "\tCHANNELS 6 Zrotation Xposition Yposition Zposition Xrotation Yrotation\r\n"
    "\r\n"
    "\tJOINT Fixed {\r\n"
    "\t\tOFFSET 0 10 0\r\n"
    "\t\tCHANNELS 0\r\n"
    "\t\tJOINT Tip\r\n"
    "\t\t{\r\n"
    "\t\t\tOFFSET 1E-5 5 0\r\n"
    "\t\t\tCHANNELS 3 Xrotation Zrotation Yrotation\r\n"
    "\t\t\tEnd Site\r\n"
    "\t\t\t{\r\n"
    "\t\t\t\tOFFSET 0 2 0\r\n"
    "\t\t\t}\r\n"
    "\t\t}\r\n"
    "\t}\r\n"
    "\tJOINT NoChannels\r\n"
    "\t{\r\n"
    "\t\tOFFSET -1 0 0\r\n"
    "\t}\r\n"
    "}\r\n"
    "MOTION\r\n"
    "Frames:\t3\r\n"
    "Frame Time:   0.01   \r\n"
    "1  2\t3 4 5 6 7 8 9   \r\n"
    "\r\n"
    "-1e-5 2.5E+1 -0.0 0 0 0 1 2 3\r\n"
    "1.0e0 1 1 1 1 1 1 1 1\r\n"
)


def test_hand_made_odd_syntax() -> None:
    take = parse_bvh(HAND_MADE, path="hand.bvh")
    sk = take.skeleton
    assert sk.joints == ("Root", "Fixed", "Tip", "NoChannels")
    assert sk.parents == (-1, 0, 1, 0)
    assert sk.channels == (
        ("Zrotation", "Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation"),
        (),
        ("Xrotation", "Zrotation", "Yrotation"),
        (),
    )
    assert np.array_equal(sk.offsets[0], [15.0, 2.0, -0.325])
    assert np.array_equal(sk.offsets[2], [1e-5, 5.0, 0.0])
    assert list(sk.end_sites) == ["Tip"]
    assert take.frame_time == 0.01
    assert take.name == "hand"
    assert take.motion.shape == (3, 9)
    assert np.array_equal(take.motion[0], np.arange(1, 10))
    assert take.motion[1, 0] == -1e-5 and take.motion[1, 1] == 25.0
    assert np.signbit(take.motion[1, 2])
    assert sk.joint_rotation_orders == ("ZXY", "", "XZY", "")


def test_hand_made_round_trip(tmp_path: Path) -> None:
    take = parse_bvh(HAND_MADE)
    out = tmp_path / "hand.bvh"
    write_bvh(take, out)
    text = out.read_text()
    assert "\r" not in text
    assert "CHANNELS 0" in text
    back = read_bvh(out)
    assert back.skeleton == take.skeleton
    assert np.array_equal(back.motion, take.motion)
    assert np.signbit(back.motion[1, 2])  # -0.0 keeps its sign


def test_streams_text_and_binary() -> None:
    by_text = read_bvh(io.StringIO(HAND_MADE))
    by_bytes = read_bvh(io.BytesIO(HAND_MADE.encode()))
    assert np.array_equal(by_text.motion, by_bytes.motion)
    assert by_text.skeleton == by_bytes.skeleton


def test_utf8_bom(tmp_path: Path) -> None:
    path = tmp_path / "bom.bvh"
    path.write_bytes(b"\xef\xbb\xbf" + HAND_MADE.encode())
    assert np.array_equal(read_bvh(path).motion, parse_bvh(HAND_MADE).motion)


def test_zero_frames() -> None:
    text = HAND_MADE.split("MOTION")[0] + "MOTION\nFrames: 0\nFrame Time: 0.5\n"
    take = parse_bvh(text)
    assert take.motion.shape == (0, 9)
    assert take.frame_time == 0.5
    assert parse_bvh(format_bvh(take)).motion.shape == (0, 9)


def test_generated_axis_take_round_trip_full_precision(tmp_path: Path, axis_take_factory: Callable[..., Take]) -> None:
    take = axis_take_factory(n_frames=50)
    path = tmp_path / "gen.bvh"
    ab.save(take, path)
    back = ab.load(path)
    assert back.skeleton == take.skeleton
    assert np.array_equal(back.motion, take.motion)  # shortest repr round-trips exactly
    assert back.frame_time == take.frame_time


def test_fixed_precision(tmp_path: Path, axis_take: Take) -> None:
    path = tmp_path / "p2.bvh"
    write_bvh(axis_take, path, precision=2)
    back = read_bvh(path)
    assert np.array_equal(back.motion, np.round(axis_take.motion, 2))
    row = _motion_tokens(path.read_text())[:5]
    assert all(len(t.split(".")[1]) == 2 for t in row)


def test_non_depth_first_order_is_written_depth_first() -> None:
    # A, B(A), C(A), D(B): valid (parents first) but not depth-first.
    sk = Skeleton(
        ("A", "B", "C", "D"),
        (-1, 0, 0, 1),
        [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]],
        (("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"), ("Zrotation",), ("Xrotation",), ("Yrotation",)),
        {"D": [0, 0, 2], "C": [0, 3, 0]},
    )
    motion = np.arange(18, dtype=float).reshape(2, 9)
    take = Take(sk, motion, 0.1)
    back = parse_bvh(format_bvh(take))
    assert back.skeleton.joints == ("A", "B", "D", "C")
    assert back.skeleton.parents == (-1, 0, 1, 0)
    for joint in sk.joints:
        old = [i for i, n in enumerate(sk.channel_names) if n.startswith(joint + ".")]
        new = [i for i, n in enumerate(back.skeleton.channel_names) if n.startswith(joint + ".")]
        assert np.array_equal(back.motion[:, new], motion[:, old])
    assert set(back.skeleton.end_sites) == {"C", "D"}


_floats = st.floats(allow_nan=False, allow_infinity=False, width=64, min_value=-1e12, max_value=1e12)


@settings(max_examples=60, deadline=None)
@given(hnp.arrays(np.float64, hnp.array_shapes(min_dims=2, max_dims=2, max_side=6), elements=_floats))
def test_format_numbers_is_exact(values: np.ndarray) -> None:
    lines = list(format_numbers(values))
    back = np.array([[float(t) for t in line.split()] for line in lines]).reshape(values.shape)
    assert np.array_equal(back, values)
    assert np.array_equal(np.signbit(back), np.signbit(values))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 6), hnp.arrays(np.int64, (5, 3), elements=st.integers(-(10**8), 10**8)))
def test_column_decimals_finds_the_printed_precision(p: int, ints: np.ndarray) -> None:
    values = np.array([[float(f"{v / 10**p:.{p}f}") for v in row] for row in ints.tolist()])
    for col, found in enumerate(column_decimals(values)):
        assert found is not None and found <= p
        assert np.array_equal(np.array([float(f"{v:.{found}f}") for v in values[:, col]]), values[:, col])
