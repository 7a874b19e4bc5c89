"""CSV exports (comma separated, one header line, one row per frame; CONTRACT.md).

* :func:`write_csv` of a take: ``time`` (s) then ``<joint>.<channel>`` per
  MOTION column (cm, degrees, exactly the BVH values). With ``world=True``:
  ``time`` then, per joint, ``<joint>.px <joint>.py <joint>.pz`` (cm, global
  BVH axes: X north, Y up, Z east) and ``<joint>.qs <joint>.qx <joint>.qy
  <joint>.qz`` (global rotation, Hamilton, scalar first).
* :func:`write_calc_csv` of calc data: ``time`` then, per bone in calc
  order, ``<bone>.X.x <bone>.X.y <bone>.X.z`` (m, N-E-D), ``<bone>.V.*``
  (m/s, N-E-D), ``<bone>.Q.s .. <bone>.Q.z`` (global BVH axes),
  ``<bone>.A.*`` (g, sensor axes), ``<bone>.W.*`` (rad/s, sensor axes), with
  ``contactL contactR`` after bone 21 as in the calc file.
* :func:`read_csv` reads the channel CSV back into a :class:`Take` over a
  given skeleton (columns matched by name, any order).

Times are ``frame * frame_time`` rounded to 1 ns. Values are written exactly
(per column, the fewest decimals that reproduce them, else ``repr``) unless a
``precision`` is given.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from axisbridge.errors import CsvFormatError
from axisbridge.formats._files import create
from axisbridge.formats._text import format_numbers, write_rows
from axisbridge.formats.calc import calc_columns, calc_matrix
from axisbridge.model.calc import CalcData
from axisbridge.model.skeleton import Skeleton
from axisbridge.take import Take

__all__ = ["write_csv", "write_calc_csv", "read_csv", "world_columns", "frame_times"]


def world_columns(skeleton: Skeleton) -> list[str]:
    """``<joint>.px .py .pz .qs .qx .qy .qz`` for every joint, in joint order."""
    return [f"{j}.{s}" for j in skeleton.joints for s in ("px", "py", "pz", "qs", "qx", "qy", "qz")]


def frame_times(start: int, stop: int, frame_time: float) -> np.ndarray:
    """The ``time`` column (s) of frames ``start`` to ``stop`` (excluded): ``frame * frame_time`` rounded to 1 ns."""
    return np.round(np.arange(start, stop) * frame_time, 9)


def _times(n_frames: int, frame_time: float) -> np.ndarray:
    return frame_times(0, n_frames, frame_time)


def _write(
    path: str | os.PathLike[str],
    header: list[str],
    values: np.ndarray,
    precision: int | None,
    progress: Callable[[int], None] | None,
    overwrite: bool,
) -> None:
    with create(path, "w", overwrite, encoding="utf-8", newline="\n") as fh:
        fh.write(",".join(header) + "\n")
        if values.shape[0]:
            write_rows(fh, format_numbers(values, precision, sep=","), progress)


def write_csv(
    take: Take,
    path: str | os.PathLike[str],
    world: bool = False,
    precision: int | None = None,
    progress: Callable[[int], None] | None = None,
    overwrite: bool = True,
) -> None:
    """Write ``take`` as CSV: channel values, or with ``world`` global positions and rotations.

    ``overwrite`` False refuses a ``path`` that exists (:class:`~axisbridge.errors.OutputExistsError`).
    """
    times = _times(take.n_frames, take.frame_time)[:, None]
    if world:
        pos, quat = take.world()
        per_joint = np.concatenate([pos, quat], axis=2).reshape(take.n_frames, -1)
        header = ["time", *world_columns(take.skeleton)]
        values = np.concatenate([times, per_joint], axis=1)
    else:
        header = ["time", *take.skeleton.channel_names]
        values = np.concatenate([times, take.motion], axis=1)
    _write(path, header, values, precision, progress, overwrite)


def write_calc_csv(
    calc: CalcData,
    path: str | os.PathLike[str],
    precision: int | None = None,
    progress: Callable[[int], None] | None = None,
    overwrite: bool = True,
) -> None:
    """Write calc data as CSV with ``<bone>.<quantity>.<component>`` columns (see the module notes); ``overwrite`` as :func:`write_csv`."""
    header = ["time", *calc_columns(calc.bones, style="csv")]
    values = np.concatenate([_times(calc.n_frames, calc.frame_time)[:, None], calc_matrix(calc)], axis=1)
    _write(path, header, values, precision, progress, overwrite)


def read_csv(path: str | os.PathLike[str], skeleton: Skeleton, frame_time: float | None = None, name: str | None = None) -> Take:
    """Read a channel CSV (as written by :func:`write_csv` without ``world``) over ``skeleton``.

    ``frame_time`` defaults to the step of the ``time`` column. Raises
    :class:`CsvFormatError` naming the line or column at fault.
    """
    path = Path(path)
    with open(path, encoding="utf-8", errors="replace", newline=None) as fh:
        header_text = fh.readline()
        if not header_text.strip():
            raise CsvFormatError("empty file: expected a header 'time,<joint>.<channel>,...'", path, 1)
        header = [h.strip() for h in header_text.rstrip("\n").split(",")]
        if header[0] != "time":
            raise CsvFormatError(f"first column must be 'time', found {header[0][:40]!r}", path, 1)
        position = {h: i for i, h in enumerate(header)}
        missing = [c for c in skeleton.channel_names if c not in position]
        if missing:
            raise CsvFormatError(f"no column {missing[0]!r} for skeleton {skeleton.name or 'given'!s} ({len(missing)} missing)", path, 1)
        rows: list[list[float]] = []
        for number, line in enumerate(fh, 2):
            if not line.strip():
                continue
            cells = line.rstrip("\n").split(",")
            if len(cells) != len(header):
                raise CsvFormatError(f"row has {len(cells)} values, the header has {len(header)}", path, number)
            try:
                rows.append([float(c) for c in cells])
            except ValueError:
                bad = next(c for c in cells if not _is_float(c))
                raise CsvFormatError(f"{bad.strip()[:40]!r} is not a number (column {cells.index(bad) + 1})", path, number) from None
    data = np.array(rows, dtype=np.float64).reshape(-1, len(header))
    if not np.isfinite(data).all():
        row = int(np.flatnonzero(~np.isfinite(data).all(axis=1))[0])
        raise CsvFormatError("value is not a finite number", path, row + 2)
    if frame_time is None:
        steps = np.diff(data[:, 0])
        frame_time = round(float(np.median(steps)), 9) if steps.size else 1.0 / 120.0
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise CsvFormatError(f"time column does not increase (frame time {frame_time!r})", path)
    cols = np.array([position[c] for c in skeleton.channel_names], dtype=np.intp)
    return Take(skeleton, data[:, cols], frame_time, path.stem if name is None else name)


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
