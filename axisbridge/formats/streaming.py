"""Conversions that stream: a BVH read in blocks of frames, the output written as it goes.

:func:`convert_bvh` writes .bvh, .calc or .csv from a :class:`~axisbridge.formats.bvh.BvhReader`
holding a few blocks of frames at a time, whatever the take's length, and writes the same bytes as
loading the whole take and saving it (``load`` then ``save``). It reads the input more than once:

1. (calc output only) the hip at frame 0 and the lowest foot point of the take
   (:func:`~axisbridge.kinematics.calc_blocks.take_extent`), which every calc row depends on;
2. ``checking``: every row is read and converted, its values checked, and
   each column's exact precision found (what the whole-take writers find on
   the whole array), before the output is created: a bad input line leaves
   no output behind;
3. ``writing``: converted again and written.

Blocks are :data:`~axisbridge.formats.bvh.BLOCK_FRAMES` frames, a multiple of
the forward-kinematics block, so world positions and calc rows are the
whole-take conversion's to the bit.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from typing import IO

import numpy as np

from axisbridge.formats._files import create
from axisbridge.formats._text import ExactDecimals, fixed_format, format_rows, write_rows
from axisbridge.formats.bvh import BLOCK_FRAMES, BvhReader, bvh_header_lines, depth_first_columns
from axisbridge.formats.calc import calc_columns, calc_header_lines, calc_matrix
from axisbridge.formats.csv import frame_times, world_columns
from axisbridge.kinematics.calc_blocks import BlockCalc, take_extent
from axisbridge.kinematics.fk import forward_kinematics
from axisbridge.model.calc import CalcData
from axisbridge.model.skeleton import Skeleton

__all__ = ["convert_bvh", "Stage"]

Stage = Callable[[str, int | None], None]
"""Told when a pass over the input starts: its name and how many frames it reads."""
Count = Callable[[int], None]
"""Told the frames a pass has read so far."""
Rows = Callable[[], Iterator[np.ndarray]]
"""A fresh pass over the output's number rows, in blocks."""


def _passes(reader: BvhReader, stage: Stage | None, count: Count | None) -> Callable[[str], Iterator[np.ndarray]]:
    """``pass_(name)``: the reader's motion blocks, telling ``stage`` and ``count`` how far the pass is."""

    def pass_(name: str) -> Iterator[np.ndarray]:
        if stage is not None:
            stage(name, reader.n_frames)
        done = 0
        for block in reader.blocks(BLOCK_FRAMES):
            yield block
            done += block.shape[0]
            if count is not None:
                count(done)

    return pass_


def convert_bvh(
    reader: BvhReader,
    dst: str | os.PathLike[str],
    *,
    skeleton: Skeleton | None = None,
    transform: Callable[[np.ndarray], np.ndarray] | None = None,
    world: bool = False,
    bones: tuple[str, ...] | None = None,
    precision: int | None = None,
    overwrite: bool = True,
    stage: Stage | None = None,
    count: Count | None = None,
) -> int:
    """Write the take of ``reader`` to ``dst`` (.bvh, .calc or .csv by suffix); returns the frames written.

    ``transform``: applied to each motion block (e.g. new rotation orders), giving the motion of ``skeleton``
    (default the reader's). ``world``: CSV of global positions and rotations. ``bones``: the calc bone set.
    ``precision`` None: exact (per column, as the whole-take writers). ``stage`` and ``count``: progress.
    """
    suffix = os.fspath(dst).lower().rsplit(".", 1)[-1]
    sk = skeleton if skeleton is not None else reader.skeleton
    pass_ = _passes(reader, stage, count)

    def motion(name: str) -> Iterator[np.ndarray]:
        for block in pass_(name):
            yield block if transform is None else transform(block)

    n, ft = reader.n_frames, reader.frame_time
    if suffix == "bvh":
        cols = depth_first_columns(sk)
        header = bvh_header_lines(sk, n, ft)
        return _write(dst, header, lambda name: (b if cols is None else b[:, cols] for b in motion(name)), " ", precision, overwrite)
    if suffix == "csv":
        csv_rows = _world_rows(sk, motion) if world else motion
        names = world_columns(sk) if world else sk.channel_names
        return _write(dst, [",".join(["time", *names])], _timed(csv_rows, ft), ",", precision, overwrite)
    if suffix != "calc":
        raise ValueError(f"{dst}: convert_bvh writes .bvh, .calc or .csv")
    origin, floor = take_extent(sk, motion("measuring"))
    origin = np.zeros(3) if origin is None else origin

    def calcs(name: str) -> Iterator[CalcData]:
        calc = BlockCalc(sk, ft, origin, floor, bones=bones, name=reader.name)
        for block in motion(name):
            yield calc.push(block)
        yield calc.finish()

    head = _first_row(calcs)
    header = [*calc_header_lines(head, n), "\t".join(calc_columns(head.bones))]
    return _write(dst, header, lambda name: (calc_matrix(c) for c in calcs(name)), "\t", precision, overwrite)


def _first_row(calcs: Callable[[str], Iterator[CalcData]]) -> CalcData:
    """The calc data of frame 0 (none for an empty take), for the file's header lines."""
    first: CalcData | None = None
    for c in calcs("measuring"):
        if first is None or (first.n_frames == 0 and c.n_frames):
            first = c
        if first.n_frames:
            break
    assert first is not None
    return first.slice(0, 1) if first.n_frames else first


def _world_rows(sk: Skeleton, motion: Callable[[str], Iterator[np.ndarray]]) -> Callable[[str], Iterator[np.ndarray]]:
    def rows(name: str) -> Iterator[np.ndarray]:
        for block in motion(name):
            pos, quat = forward_kinematics(sk, block)
            yield np.concatenate([pos, quat], axis=2).reshape(block.shape[0], -1)

    return rows


def _timed(rows: Callable[[str], Iterator[np.ndarray]], frame_time: float) -> Callable[[str], Iterator[np.ndarray]]:
    """Rows with the ``time`` column (s) in front."""

    def timed(name: str) -> Iterator[np.ndarray]:
        start = 0
        for block in rows(name):
            times = frame_times(start, start + block.shape[0], frame_time)
            start += block.shape[0]
            yield np.concatenate([times[:, None], block], axis=1)

    return timed


def _write(
    dst: str | os.PathLike[str],
    header: list[str],
    rows: Callable[[str], Iterator[np.ndarray]],
    sep: str,
    precision: int | None,
    overwrite: bool,
) -> int:
    """Check every row and find each column's precision (one pass), then create ``dst`` and write (another)."""
    decimals = ExactDecimals()
    width = frames = 0
    for block in rows("checking"):
        width = block.shape[1]
        frames += block.shape[0]
        if precision is None and block.shape[0]:
            decimals.update(block)
    fmt = decimals.row_format(sep, width) if precision is None else fixed_format(width, precision, sep)
    with create(dst, "w", overwrite, encoding="utf-8", newline="\n") as fh:
        fh.write("\n".join(header) + "\n")
        _write_rows(fh, rows("writing"), fmt, width)
    return frames


WRITE_ROWS = 256
"""Rows formatted and written at a time (a calc row of 59 bones is about 20 kB of text)."""


def _write_rows(fh: IO[str], blocks: Iterator[np.ndarray], fmt: str, width: int) -> None:
    for block in blocks:
        for start in range(0, block.shape[0], WRITE_ROWS):
            part = block[start : start + WRITE_ROWS]
            write_rows(fh, format_rows(part, fmt) if width else iter([""] * part.shape[0]))
