"""Conversions that stream: a BVH read in blocks of frames, the output written as it goes.

:func:`convert_bvh` writes .bvh, .calc, .csv or .mcap from a :class:`~axisbridge.formats.bvh.BvhReader`
holding a few blocks of frames at a time, whatever the take's length, and writes the same bytes as
loading the whole take and saving it (``load`` then ``save``). It reads the input more than once:

1. (calc output only) the hip at frame 0 and the lowest foot point of the take
   (:func:`~axisbridge.kinematics.calc_blocks.take_extent`), which every calc row depends on;
2. ``checking``: every row is read and converted, its values checked, and
   each column's exact precision found (what the whole-take writers find on
   the whole array), before the output is created: a bad input line leaves
   no output behind;
3. ``writing``: converted again and written.

A recording (.mcap) is written in the ``writing`` pass right after ``measuring``,
which has read and checked every row before the file is created; its calc
messages are causal, as :func:`~axisbridge.formats.mcap.save_mcap` computes them.

Blocks are :data:`~axisbridge.formats.bvh.BLOCK_FRAMES` frames, a multiple of
the forward-kinematics block, so world positions and calc rows are the
whole-take conversion's to the bit.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from typing import IO, Protocol, TypeVar

import numpy as np

from axisbridge.formats._files import create
from axisbridge.formats._text import ExactDecimals, fixed_format, format_rows, write_rows
from axisbridge.formats.bvh import BLOCK_FRAMES, bvh_header_lines, depth_first_columns
from axisbridge.formats.calc import CalcReader, calc_columns, calc_header_lines, calc_matrix
from axisbridge.formats.csv import frame_times, world_columns
from axisbridge.formats.mcap import TakeRecording
from axisbridge.kinematics.calc_blocks import BlockCalc, take_extent
from axisbridge.kinematics.calc_convert import calc_to_motion
from axisbridge.kinematics.fk import forward_kinematics
from axisbridge.model.calc import CalcData
from axisbridge.model.skeleton import Skeleton

__all__ = ["convert_bvh", "convert_calc", "CalcMotion", "MotionReader", "Stage"]


class MotionReader(Protocol):
    """What :func:`convert_bvh` reads: a take's header and its motion in blocks (:class:`~axisbridge.formats.bvh.BvhReader`,
    :class:`CalcMotion`). ``n_frames`` may be None until a pass over :meth:`blocks` has counted them."""

    skeleton: Skeleton
    frame_time: float
    name: str

    @property
    def n_frames(self) -> int | None: ...

    def blocks(self, frames: int) -> Iterator[np.ndarray]: ...


class CalcMotion:
    """The BVH motion of a calc file over ``skeleton`` (:func:`~axisbridge.kinematics.calc_convert.calc_to_motion`
    of each block: each row's angles depend on its own row only), as ``Take.from_calc`` gives on the whole file."""

    def __init__(self, reader: CalcReader, skeleton: Skeleton) -> None:
        self.reader = reader
        self.skeleton = skeleton
        self.frame_time = reader.frame_time
        self.name = reader.name or skeleton.name
        calc_to_motion(reader.empty(), skeleton)  # the bone set fits the skeleton, also for a file without rows

    @property
    def n_frames(self) -> int | None:
        return self.reader.n_frames

    def blocks(self, frames: int) -> Iterator[np.ndarray]:
        for calc in self.reader.blocks(frames):
            yield calc_to_motion(calc, self.skeleton)


Stage = Callable[[str, int | None], None]
"""Told when a pass over the input starts: its name and how many frames it reads."""
Count = Callable[[int], None]
"""Told the frames a pass has read so far."""
Rows = Callable[[], Iterator[np.ndarray]]
"""A fresh pass over the output's number rows, in blocks."""


Block = TypeVar("Block", np.ndarray, CalcData)
Block_co = TypeVar("Block_co", np.ndarray, CalcData, covariant=True)


class _Blocks(Protocol[Block_co]):
    @property
    def n_frames(self) -> int | None: ...

    def blocks(self, frames: int) -> Iterator[Block_co]: ...


def _passes(reader: _Blocks[Block], stage: Stage | None, count: Count | None) -> Callable[[str], Iterator[Block]]:
    """``pass_(name)``: the reader's blocks (motion rows or calc data), telling ``stage`` and ``count`` how far the pass is."""

    def pass_(name: str) -> Iterator[Block]:
        if stage is not None:
            stage(name, reader.n_frames)
        done = 0
        for block in reader.blocks(BLOCK_FRAMES):
            yield block
            done += block.n_frames if isinstance(block, CalcData) else block.shape[0]
            if count is not None:
                count(done)

    return pass_


def convert_bvh(
    reader: MotionReader,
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
    start_ns: int | None = None,
) -> int:
    """Write the take of ``reader`` to ``dst`` (.bvh, .calc, .csv or .mcap by suffix); returns the frames written.

    ``transform``: applied to each motion block (e.g. new rotation orders), giving the motion of ``skeleton``
    (default the reader's). ``world``: CSV of global positions and rotations. ``bones``: the calc bone set.
    ``precision`` None: exact (per column, as the whole-take writers). ``stage`` and ``count``: progress.
    ``start_ns``: the ``stamp_ns`` of a recording's frame 0 (default: now; .mcap only).
    """
    suffix = os.fspath(dst).lower().rsplit(".", 1)[-1]
    sk = skeleton if skeleton is not None else reader.skeleton
    pass_ = _passes(reader, stage, count)

    def motion(name: str) -> Iterator[np.ndarray]:
        for block in pass_(name):
            yield block if transform is None else transform(block)

    ft = reader.frame_time
    if suffix == "bvh":
        cols = depth_first_columns(sk)

        def bvh_header(frames: int) -> list[str]:
            return bvh_header_lines(sk, frames, ft)

        return _write(dst, bvh_header, lambda name: (b if cols is None else b[:, cols] for b in motion(name)), " ", precision, overwrite)
    if suffix == "csv":
        csv_rows = _world_rows(sk, motion) if world else motion
        names = world_columns(sk) if world else sk.channel_names
        return _write(dst, _fixed([",".join(["time", *names])]), _timed(csv_rows, ft), ",", precision, overwrite)
    if suffix not in ("calc", "mcap"):
        raise ValueError(f"{dst}: convert_bvh writes .bvh, .calc, .csv or .mcap")
    origin, floor = take_extent(sk, motion("measuring"))
    origin = np.zeros(3) if origin is None else origin
    if suffix == "mcap":
        return _record(dst, sk, ft, reader.name or sk.name or "take", origin, floor, motion, start_ns, overwrite)

    def calcs(name: str) -> Iterator[CalcData]:
        calc = BlockCalc(sk, ft, origin, floor, bones=bones, name=reader.name)
        for block in motion(name):
            yield calc.push(block)
        yield calc.finish()

    head = _first_row(calcs)

    def calc_header(frames: int) -> list[str]:
        return [*calc_header_lines(head, frames), "\t".join(calc_columns(head.bones))]

    return _write(dst, calc_header, lambda name: (calc_matrix(c) for c in calcs(name)), "\t", precision, overwrite)


def convert_calc(
    reader: CalcReader,
    dst: str | os.PathLike[str],
    *,
    select: Callable[[CalcData], CalcData] | None = None,
    precision: int | None = None,
    overwrite: bool = True,
    stage: Stage | None = None,
    count: Count | None = None,
) -> int:
    """Write the calc file of ``reader`` to ``dst`` as .calc or as calc-column .csv; returns the frames written.

    The bytes of ``read_calc`` then ``save`` (the metadata lines kept). ``select``: applied to each block (e.g. the
    21 body bones of 59; .calc only). Other outputs: :func:`convert_bvh` of a :class:`CalcMotion`.
    """
    suffix = os.fspath(dst).lower().rsplit(".", 1)[-1]
    if suffix not in ("calc", "csv"):
        raise ValueError(f"{dst}: convert_calc writes .calc or .csv")
    pick = select if select is not None and suffix == "calc" else None
    pass_ = _passes(reader, stage, count)
    empty = reader.empty() if pick is None else pick(reader.empty())  # a selection that does not fit fails here
    first: list[CalcData] = []  # the first row, for the header

    def calcs(name: str) -> Iterator[CalcData]:
        for calc in pass_(name):
            calc = calc if pick is None else pick(calc)
            if not first:
                first.append(calc.slice(0, 1))
            yield calc

    if suffix == "csv":
        ft = reader.frame_time
        header = _fixed([",".join(["time", *calc_columns(reader.bones, style="csv")])])
        return _write(dst, header, _timed(lambda name: (calc_matrix(c) for c in calcs(name)), ft), ",", precision, overwrite)

    def calc_header(frames: int) -> list[str]:
        head = first[0] if first else empty
        return [*calc_header_lines(head, frames), "\t".join(calc_columns(head.bones))]

    return _write(dst, calc_header, lambda name: (calc_matrix(c) for c in calcs(name)), "\t", precision, overwrite)


def _fixed(lines: list[str]) -> Callable[[int], list[str]]:
    """A header that does not depend on the frame count."""
    return lambda frames: lines


def _record(
    dst: str | os.PathLike[str],
    sk: Skeleton,
    frame_time: float,
    name: str,
    origin: np.ndarray,
    floor: float | None,
    motion: Callable[[str], Iterator[np.ndarray]],
    start_ns: int | None,
    overwrite: bool,
) -> int:
    """A recording as :func:`~axisbridge.formats.mcap.save_mcap` writes it: each frame's bvh and causal calc messages
    are written when its calc row is final (:class:`BlockCalc` gives rows two frames behind the motion)."""
    calc = BlockCalc(sk, frame_time, origin, floor, causal=True, name=name)
    pending: list[np.ndarray] = []  # motion rows whose calc rows are still to come, in order

    def write(rows: CalcData) -> None:
        motion_rows = np.concatenate(pending) if len(pending) > 1 else pending[0]
        n = rows.n_frames
        rec.write(motion_rows[:n], rows)
        pending[:] = [motion_rows[n:]] if n < motion_rows.shape[0] else []

    with TakeRecording(dst, sk, frame_time, name, calc.bones, start_ns, overwrite=overwrite) as rec:
        for block in motion("writing"):
            pending.append(block)
            rows = calc.push(block)
            if rows.n_frames:
                write(rows)
        rows = calc.finish()
        if rows.n_frames:
            write(rows)
        return rec.frames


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
    header: Callable[[int], list[str]],
    rows: Callable[[str], Iterator[np.ndarray]],
    sep: str,
    precision: int | None,
    overwrite: bool,
) -> int:
    """Check and count every row and find each column's precision (one pass), then create ``dst`` and write (another).

    ``header``: the lines before the rows, given the frame count."""
    decimals = ExactDecimals()
    width = frames = 0
    for block in rows("checking"):
        width = block.shape[1]
        frames += block.shape[0]
        if precision is None and block.shape[0]:
            decimals.update(block)
    fmt = decimals.row_format(sep, width) if precision is None else fixed_format(width, precision, sep)
    with create(dst, "w", overwrite, encoding="utf-8", newline="\n") as fh:
        fh.write("\n".join(header(frames)) + "\n")
        _write_rows(fh, rows("writing"), fmt, width)
    return frames


WRITE_ROWS = 256
"""Rows formatted and written at a time (a calc row of 59 bones is about 20 kB of text)."""


def _write_rows(fh: IO[str], blocks: Iterator[np.ndarray], fmt: str, width: int) -> None:
    for block in blocks:
        for start in range(0, block.shape[0], WRITE_ROWS):
            part = block[start : start + WRITE_ROWS]
            write_rows(fh, format_rows(part, fmt) if width else iter([""] * part.shape[0]))
