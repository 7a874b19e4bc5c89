"""CSV exports (CONTRACT.md): channel columns, world columns, calc columns; reading channels back."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

import axisbridge as ab
from axisbridge.formats.bvh import read_bvh
from axisbridge.formats.csv import read_csv, write_calc_csv, write_csv
from axisbridge.take import Take


def _read(path: Path) -> tuple[list[str], np.ndarray]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


def test_channel_csv(shared_data: Path, tmp_path: Path) -> None:
    take = read_bvh(shared_data / "mocapbank_zxy.bvh")
    path = tmp_path / "m.csv"
    write_csv(take, path)
    header, data = _read(path)
    assert header[0] == "time"
    assert header[1:7] == [f"Hips.{c}" for c in ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")]
    assert header[1:] == list(take.skeleton.channel_names)
    assert data.shape == (take.n_frames, take.skeleton.n_channels + 1)
    assert np.allclose(data[:, 0], np.arange(take.n_frames) * take.frame_time, atol=1e-9, rtol=0)
    assert np.array_equal(data[:, 1:], take.motion)
    back = read_csv(path, take.skeleton)
    assert np.array_equal(back.motion, take.motion)
    assert back.frame_time == take.frame_time


def test_world_csv(axis_take: Take, tmp_path: Path) -> None:
    path = tmp_path / "w.csv"
    ab.save(axis_take, path, world=True)
    header, data = _read(path)
    assert header[:8] == ["time", "Hips.px", "Hips.py", "Hips.pz", "Hips.qs", "Hips.qx", "Hips.qy", "Hips.qz"]
    assert header[8] == "RightUpLeg.px"
    assert len(header) == 1 + 7 * 59
    pos, quat = axis_take.world()
    per_joint = data[:, 1:].reshape(axis_take.n_frames, 59, 7)
    assert np.array_equal(per_joint[..., :3], pos)
    assert np.array_equal(per_joint[..., 3:], quat)
    # the hip walks north at 1 m/s: 100 cm/s
    assert np.isclose(per_joint[-1, 0, 0] - per_joint[0, 0, 0], 100.0 * (axis_take.n_frames - 1) * axis_take.frame_time)


def test_calc_csv(axis_take: Take, tmp_path: Path) -> None:
    calc = axis_take.to_calc()
    path = tmp_path / "c.csv"
    write_calc_csv(calc, path)
    header, data = _read(path)
    assert header[:17] == ["time"] + [f"Hips.{q}.{c}" for q in "XVQAW" for c in ("sxyz" if q == "Q" else "xyz")]
    assert header[1 + 21 * 16 : 3 + 21 * 16] == ["contactL", "contactR"]
    assert header[-1] == "LeftHandPinky3.W.z"
    hips_q = data[:, 7:11]
    assert np.array_equal(hips_q, calc.Q[:, 0])
    assert np.array_equal(data[:, 1 + 21 * 16 : 3 + 21 * 16], calc.contact)
    # save() picks the calc CSV for CalcData
    other = tmp_path / "c2.csv"
    ab.save(calc, other)
    assert other.read_text() == path.read_text()


def test_channel_csv_precision(axis_take: Take, tmp_path: Path) -> None:
    path = tmp_path / "p.csv"
    write_csv(axis_take, path, precision=3)
    _, data = _read(path)
    assert np.array_equal(data[:, 1:], np.round(axis_take.motion, 3))
