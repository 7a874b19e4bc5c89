"""Axis Neuron calculation-data text files (SPEC section 5): :class:`~axisbridge.take.CalcData`.

Layout: metadata lines (``Zd:``, ``bones:``, ``bone:``, ``bone1:``, ``L:``,
``LD:`` ...; every line before the column names, kept verbatim in
``CalcData.metadata`` and written back verbatim), then the column-name line
``01-X-x 01-X-y ... 01-W-z 02-X-x ... 21-W-z contactL contactR 22-X-x ...``,
then one tab-separated row per frame (a trailing separator is allowed).
16 values per bone: X (m, N-E-D), V (m/s, N-E-D), Q (s x y z, global BVH
axes), A (g, sensor axes), W (rad/s, sensor axes). Columns are matched by
name, so any column order reads. Files store no frame rate: the reader takes
``frame_time`` (default 1/120 s).

Bone names: 21 or 59 bones are :data:`~axisbridge.model.presets.CALC_BONES_21` /
``CALC_BONES_59``. Our extension for any other skeleton (every joint a bone,
see :func:`~axisbridge.model.presets.calc_bones_for`): a ``bone-names:`` metadata
line listing the names tab-separated, columns numbered 01..N in that order
(wider numbers past 99), contact columns after bone 21 (or after the last
bone when there are fewer).

A second extension: an ``origin:`` line (hip x y z at the first frame, cm,
global BVH axes; ``CalcData.origin``) so that calc -> BVH restores the
absolute hip position; without it the skeleton's root offset is used.

Writing a calc without metadata writes our own header: ``Zd:`` (the first
bone's initial facing direction, i.e. the bone Z axis of frame 0 projected
on the horizontal, in N-E-D, 4 decimals), ``bones:`` (the bone count),
``bone-names:`` for non-Axis bone sets, ``origin:`` when known,
``frame-time:`` (seconds per frame: :func:`read_calc` takes it unless given
another, as Axis Neuron's files store none) and ``written-by:``, padded with
``note:`` lines to Axis Neuron's five, so that the column names are on line
6 as in its export (for the Axis bone sets). With metadata, a ``bones:``
line that disagrees with the data, a missing or stale ``bone-names:`` line
and a ``frame-time:`` line are corrected, a missing ``origin:`` line is
added; every other line is kept verbatim. Numbers are written per
column with the fewest decimals that reproduce them exactly (the file's own
precision after a read), else the shortest round-trip ``repr``, or with a
fixed ``precision``.
"""

from __future__ import annotations

import itertools
import math
import os
import re
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from axisbridge.errors import CalcFormatError
from axisbridge.formats._files import create
from axisbridge.formats._text import Lines, bad_number, format_numbers, write_rows
from axisbridge.kinematics.rotations import quat_rotate
from axisbridge.limits import MAX_JOINTS
from axisbridge.model.calc import DEFAULT_CALC_FRAME_TIME, CalcData
from axisbridge.model.presets import CALC_BONES_21, CALC_BONES_59

__all__ = [
    "read_calc",
    "CalcReader",
    "BLOCK_FRAMES",
    "write_calc",
    "calc_columns",
    "calc_matrix",
    "calc_header_lines",
    "QUANTITIES",
    "COMPONENTS",
]

QUANTITIES = ("X", "V", "Q", "A", "W")
"""Calc quantities in file order."""

COMPONENTS = {"X": "xyz", "V": "xyz", "Q": "sxyz", "A": "xyz", "W": "xyz"}
"""Component letters per quantity."""

_COLUMN = re.compile(r"^([0-9]+)-([XVQAW])-([sxyz])$")
_CONTACT = ("contactL", "contactR")
_BONE_NAMES_KEY = "bone-names:"
_MAX_METADATA_LINES = 1000
_ORIGIN_KEY = "origin:"
_FRAME_TIME_KEY = "frame-time:"
_WRITTEN_BY = "written-by:\taxisbridge"
_PADDING = "note:\tthe column names are on line 6, as in an Axis Neuron export"
VENDOR_METADATA_LINES = 5
"""Axis Neuron's export has 5 metadata lines, its column names on line 6 (SPEC section 5): a calc written without
metadata is padded to that, so that a reader which skips five lines reads it too."""


def _frame_time_line(calc: CalcData) -> str:
    """The ``frame-time:`` line: seconds per frame, which Axis Neuron's files lack (SPEC section 5); :func:`read_calc` reads it."""
    return f"{_FRAME_TIME_KEY}\t{calc.frame_time!r}"


def _bone_slots() -> list[tuple[str, str]]:
    return [(q, c) for q in QUANTITIES for c in COMPONENTS[q]]


_SLOTS = _bone_slots()
assert len(_SLOTS) == 16


def _is_header(tokens: list[str]) -> bool:
    return bool(tokens) and (_COLUMN.match(tokens[0]) is not None)


def _metadata_key(line: str) -> str:
    tok = line.split(None, 1)
    return tok[0] if tok else ""


def _standard_bones(n: int) -> tuple[str, ...] | None:
    return {21: CALC_BONES_21, 59: CALC_BONES_59}.get(n)


# ------------------------------------------------------------------ reading
def _parse_columns(tokens: list[str], lines: Lines) -> tuple[int, np.ndarray, list[int] | None]:
    """Bone count, a (bones, 16) column index table in X V Q A W order, and the contact columns.

    The table is made only for a bone count the line's own columns can fill (16 per bone) and of at most
    :data:`~axisbridge.limits.MAX_JOINTS` bones, whatever bone numbers the column names claim.
    """
    table: dict[tuple[int, str, str], int] = {}
    contact: dict[str, int] = {}
    for col, name in enumerate(tokens):
        m = _COLUMN.match(name)
        if m:
            if m.group(3) not in COMPONENTS[m.group(2)]:
                raise lines.error(
                    f"column {col + 1}: {name!r} is not a calc column ({m.group(2)} has components {', '.join(COMPONENTS[m.group(2)])})"
                )
            digits = m.group(1).lstrip("0") or "0"
            if len(digits) > _BONE_DIGITS:
                raise lines.error(f"column {col + 1}: bone number {m.group(1)[:20]}... is larger than the most bones ({MAX_JOINTS})")
            key = (int(digits), m.group(2), m.group(3))
            if key in table:
                raise lines.error(f"column {col + 1}: {name!r} repeated")
            table[key] = col
        elif name in _CONTACT:
            if name in contact:
                raise lines.error(f"column {col + 1}: {name!r} repeated")
            contact[name] = col
        else:
            raise lines.error(f"column {col + 1}: {name!r} is not a calc column (expected NN-Q-c such as 01-X-x, or contactL/contactR)")
    # bones 1 .. len(table) // 16 + 1 cannot all have their 16 columns: a larger bone number leaves a gap below it
    n = min(max(k[0] for k in table), len(table) // 16 + 1)
    for b in range(1, n + 1):
        for q, c in _SLOTS:
            if (b, q, c) not in table:
                raise lines.error(f"column names: bone {b:02d} has no column {b:02d}-{q}-{c} (each bone needs 16: X V Q A W)")
    if n > MAX_JOINTS:
        raise lines.error(f"column names: {n} bones, more than the most ({MAX_JOINTS})")
    index = np.array([[table[(b, q, c)] for q, c in _SLOTS] for b in range(1, n + 1)], dtype=np.intp).reshape(n, 16)
    if len(table) != 16 * n:
        extra = sorted(k[0] for k in table if not 1 <= k[0] <= n)
        raise lines.error(f"column names: bone numbers must run from 01 to {n:02d}, found {extra[:1]}")
    if contact and len(contact) != 2:
        raise lines.error("column names: contactL and contactR must come together")
    return n, index, ([contact["contactL"], contact["contactR"]] if contact else None)


_BONE_DIGITS = len(str(MAX_JOINTS))
"""Significant digits of the largest bone number."""


def _diagnose_rows(raw: list[bytes], first_line: int, n_columns: int, path: Path) -> CalcFormatError | None:
    """Scan data rows one by one to name the first bad line (error path only); ``first_line``: the number of ``raw[0]``.

    None when every row is good: the fast parser split lines where a row-by-row reading does not (a lone ``\\r``).
    """
    for number, line in enumerate(raw, first_line):
        tok = line.decode("latin-1").split()
        if not tok:
            continue
        if len(tok) != n_columns:
            few = "too few" if len(tok) < n_columns else "too many"
            return CalcFormatError(f"row has {len(tok)} values ({few}): the column-name line has {n_columns}", path, number)
        why = bad_number(tok)
        if why is not None:
            return CalcFormatError(why, path, number)
    return None


def _parse_rows(raw: list[bytes], first_line: int, n_columns: int, path: Path) -> np.ndarray:
    """The (rows, columns) values of data lines ``raw`` (blank ones skipped), in one call to numpy's C text parser;
    the row-by-row scan runs only when that fails, to name the line at fault."""
    data: np.ndarray | None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # numpy's "input contained no data"
            data = np.loadtxt(raw, dtype=np.float64, comments=None, ndmin=2)
    except ValueError:  # ragged rows, non-numbers
        data = None
    if data is not None and data.size == 0:
        data = np.zeros((0, n_columns))
    if data is None or data.shape[1] != n_columns or not np.isfinite(data).all():
        fault = _diagnose_rows(raw, first_line, n_columns, path)
        if fault is not None:
            raise fault
        rows = [tok for tok in (line.decode("latin-1").split() for line in raw) if tok]
        data = np.array([[float(v) for v in tok] for tok in rows], dtype=np.float64).reshape(len(rows), n_columns)
    return data


BLOCK_FRAMES = 1024
"""Data rows :meth:`CalcReader.blocks` parses at a time (its memory: a block, whatever the take's length)."""


class CalcReader:
    """A calc file read in two steps: the header when made, then the data rows in blocks of frames.

    ``bones``, ``metadata`` (the lines before the column names), ``origin``, ``frame_time`` (s) and ``name`` are known
    from the header; :meth:`blocks` reads the rows, a fresh pass from the first on each call, as :class:`CalcData` of
    at most the given frames, checking every row (:class:`CalcFormatError` with ``path:line``). The frame count is
    known after a pass (``n_frames``, None before).
    """

    def __init__(self, path: str | os.PathLike[str], frame_time: float | None = None, name: str | None = None) -> None:
        path = Path(path)
        self.path = path
        if frame_time is not None and not (math.isfinite(frame_time) and frame_time > 0):
            raise CalcFormatError(f"frame time must be a positive number of seconds, got {frame_time!r}", path)
        with open(path, "rb") as fh:
            lines = Lines(fh, str(path), CalcFormatError, "calc")
            metadata: list[str] = []
            while True:
                line = lines.next()
                if line is None:
                    what = "empty file" if lines.number == 0 else f"no column-name line in {lines.number} lines"
                    raise CalcFormatError(f"{what}: expected a header such as '01-X-x 01-X-y ...'", path, lines.number or None)
                tokens = line.split()
                if _is_header(tokens):
                    break
                if tokens and any(_COLUMN.match(t) for t in tokens):
                    raise lines.error(f"column-name line must start with 01-X-x, found {tokens[0][:40]!r}")
                metadata.append(line.rstrip("\r\n"))
                if len(metadata) > _MAX_METADATA_LINES:
                    raise CalcFormatError(
                        f"no column-name line in the first {_MAX_METADATA_LINES} lines: expected a header such as '01-X-x 01-X-y ...'", path
                    )
            self._header_line = lines.number
            n, self._index, self._contact = _parse_columns(tokens, lines)
            self.bones = _bone_names(metadata, n, path)  # 21 or 59 bones, or as many as bone-names: lists, before any row is read
            self.origin = _origin(metadata, path)
            self._n_columns = len(tokens)
            self._data_at = fh.tell()
        self.metadata = metadata
        self.frame_time = frame_time if frame_time is not None else stored_frame_time(metadata) or DEFAULT_CALC_FRAME_TIME
        self.name = path.stem if name is None else name
        self.n_frames: int | None = None

    def blocks(self, frames: int = BLOCK_FRAMES) -> Iterator[CalcData]:
        """The rows in file order, as :class:`CalcData` of at most ``frames`` frames each (metadata only on the first)."""
        if frames < 1:
            raise ValueError(f"frames: at least 1, got {frames}")
        count = 0
        for data in self._arrays(frames):
            yield self._calc(data, self.metadata if count == 0 else [])
            count += data.shape[0]
        self.n_frames = count

    def read(self) -> CalcData:
        """The whole file as one :class:`CalcData` (the metadata kept)."""
        arrays = list(self._arrays(BLOCK_FRAMES * 16))
        data = np.concatenate(arrays) if len(arrays) > 1 else arrays[0] if arrays else np.zeros((0, self._n_columns))
        self.n_frames = data.shape[0]
        return self._calc(data, self.metadata)

    def empty(self) -> CalcData:
        """The file's calc data without rows (its bones, metadata, origin, frame time)."""
        return self._calc(np.zeros((0, self._n_columns)), self.metadata)

    def _arrays(self, frames: int) -> Iterator[np.ndarray]:
        """The (rows, columns) values of the data rows, at most ``frames`` lines at a time (blocks of blank lines skipped)."""
        number = self._header_line
        with open(self.path, "rb") as fh:
            fh.seek(self._data_at)
            while True:
                raw = list(itertools.islice(fh, frames))
                if not raw:
                    break
                data = _parse_rows(raw, number + 1, self._n_columns, self.path)
                number += len(raw)
                if data.shape[0]:
                    yield data

    def _calc(self, data: np.ndarray, metadata: list[str]) -> CalcData:
        """The calc data of (rows, columns) file values."""
        block = data[:, self._index]  # (frames, bones, 16)
        parts = {}
        k = 0
        for q in QUANTITIES:
            w = len(COMPONENTS[q])
            parts[q] = block[:, :, k : k + w]
            k += w
        contact = data[:, self._contact] if self._contact is not None else np.zeros((data.shape[0], 2))
        return CalcData(
            self.bones,
            parts["X"],
            parts["V"],
            parts["Q"],
            parts["A"],
            parts["W"],
            contact,
            self.frame_time,
            metadata,
            self.name,
            self.origin,
        )


def read_calc(path: str | os.PathLike[str], frame_time: float | None = None, name: str | None = None) -> CalcData:
    """Read an Axis Neuron calc export as :class:`CalcData`.

    ``frame_time`` (s): Axis Neuron's files store none; None takes the ``frame-time:`` line a file written here
    carries, else :data:`DEFAULT_CALC_FRAME_TIME`. ``name`` defaults to the file stem. Raises
    :class:`CalcFormatError` (``path:line: what``).
    """
    return CalcReader(path, frame_time, name).read()


def stored_frame_time(metadata: list[str]) -> float | None:
    """The seconds per frame of a ``frame-time:`` metadata line (a calc written by axisbridge), or None."""
    for line in metadata:
        if _metadata_key(line) == _FRAME_TIME_KEY:
            parts = line.split()
            try:
                value = float(parts[1]) if len(parts) > 1 else math.nan
            except ValueError:
                return None
            return value if math.isfinite(value) and value > 0 else None
    return None


def _origin(metadata: list[str], path: Path) -> np.ndarray | None:
    for number, line in enumerate(metadata, 1):
        if _metadata_key(line) == _ORIGIN_KEY:
            tok = line.split()[1:]
            try:
                values = [float(t) for t in tok]
            except ValueError:
                values = []
            if len(values) != 3 or not all(math.isfinite(v) for v in values):
                raise CalcFormatError(f"{_ORIGIN_KEY} needs 3 numbers (hip x y z at the first frame, cm, BVH axes)", path, number)
            return np.array(values)
    return None


def _bone_names(metadata: list[str], n: int, path: Path) -> tuple[str, ...]:
    for number, line in enumerate(metadata, 1):
        if _metadata_key(line) == _BONE_NAMES_KEY:
            names = tuple(line.split("\t")[1:]) if "\t" in line else tuple(line.split()[1:])
            names = tuple(s.strip() for s in names if s.strip())
            if len(names) != n:
                raise CalcFormatError(f"{_BONE_NAMES_KEY} lists {len(names)} names but the columns have {n} bones", path, number)
            return names
        if _metadata_key(line) == "bones:":
            tok = line.split()
            if len(tok) >= 2 and tok[1] != str(n):
                raise CalcFormatError(f"'bones: {tok[1]}' but the column names have {n} bones", path, number)
    std = _standard_bones(n)
    if std is None:
        raise CalcFormatError(f"{n} bones: expected 21 or 59 (Axis Neuron) or a '{_BONE_NAMES_KEY}' metadata line", path)
    return std


# ------------------------------------------------------------------ writing
def calc_columns(bones: tuple[str, ...] | list[str], style: str = "calc") -> list[str]:
    """Column names in file order: ``01-X-x`` ... (``style="calc"``) or ``<bone>.X.x`` (``"csv"``).

    Contact columns follow bone 21, or the last bone when there are fewer.
    """
    n = len(bones)
    width = max(2, len(str(n)))
    after = min(21, n)
    out: list[str] = []
    for b in range(n):
        for q, c in _SLOTS:
            out.append(f"{b + 1:0{width}d}-{q}-{c}" if style == "calc" else f"{bones[b]}.{q}.{c}")
        if b + 1 == after:
            out.extend(_CONTACT)
    return out


def calc_matrix(calc: CalcData) -> np.ndarray:
    """(frames, 16 * bones + 2) values in the column order of :func:`calc_columns`."""
    f, n = calc.n_frames, calc.n_bones
    per_bone = np.concatenate([calc.X, calc.V, calc.Q, calc.A, calc.W], axis=2).reshape(f, n * 16)
    after = min(21, n) * 16
    return np.concatenate([per_bone[:, :after], calc.contact, per_bone[:, after:]], axis=1)


def _facing(calc: CalcData) -> str:
    """``Zd:`` line: the first bone's Z axis at frame 0, horizontal, N-E-D."""

    z = quat_rotate(calc.Q[0, 0], np.array([0.0, 0.0, 1.0]))  # global BVH axes
    ned = np.array([z[0], z[2], 0.0])
    norm = float(np.linalg.norm(ned))
    ned = ned / norm if norm > 1e-9 else np.array([1.0, 0.0, 0.0])
    return "Zd:\t" + "\t".join(f"{v:.4f}" for v in ned + 0.0)


def calc_header_lines(calc: CalcData, n_frames: int | None = None) -> list[str]:
    """The metadata lines of a file of ``calc`` (see the module notes); ``n_frames``: the file's frames when
    ``calc`` holds only the first (a streaming writer's), default its own."""
    frames = calc.n_frames if n_frames is None else n_frames
    n = calc.n_bones
    standard = _standard_bones(n) == calc.bones
    names_line = f"{_BONE_NAMES_KEY}\t" + "\t".join(calc.bones)
    origin_line = None
    if calc.origin is not None:
        origin_line = f"{_ORIGIN_KEY}\t" + "\t".join(repr(float(v)) for v in calc.origin)
    if not calc.metadata:
        out = ([_facing(calc)] if frames and calc.n_frames else []) + [f"bones:\t{n}"]
        out += [] if standard else [names_line]
        out += ([origin_line] if origin_line else []) + [_frame_time_line(calc), _WRITTEN_BY]
        return out + [_PADDING] * (VENDOR_METADATA_LINES - len(out))
    out = []
    has_names = has_origin = False
    for line in calc.metadata:
        key = _metadata_key(line)
        if key == "bones:" and line.split()[1:2] != [str(n)]:
            line = f"bones:\t{n}"
        elif key == _BONE_NAMES_KEY:
            has_names = True
            if standard:
                continue
            line = names_line
        elif key == _ORIGIN_KEY:
            has_origin = True
        elif key == _FRAME_TIME_KEY:
            line = _frame_time_line(calc)  # what it is now (a convert may have set another)
        out.append(line)
    if not standard and not has_names:
        out.append(names_line)
    if origin_line and not has_origin:
        out.append(origin_line)
    return out


def write_calc(
    calc: CalcData,
    path: str | os.PathLike[str],
    precision: int | None = None,
    progress: Callable[[int], None] | None = None,
    overwrite: bool = True,
) -> None:
    """Write ``calc`` as an Axis Neuron calc text file (tab separated, LF).

    ``precision``: decimals; None = exact per column (see the module notes).
    ``progress`` is called with the number of rows written so far.
    ``overwrite`` False refuses a ``path`` that exists (:class:`~axisbridge.errors.OutputExistsError`).
    """
    header = calc_header_lines(calc)
    columns = calc_columns(calc.bones)
    with create(path, "w", overwrite, encoding="utf-8", newline="\n") as fh:
        fh.write("\n".join([*header, "\t".join(columns)]) + "\n")
        rows: Iterator[str] = format_numbers(calc_matrix(calc), precision, sep="\t") if calc.n_frames else iter(())
        write_rows(fh, rows, progress)
