"""Shared text helpers of the file formats: exact number formatting, header lines, chunked writes."""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterator
from typing import IO

import numpy as np

from axisbridge.errors import FormatError

__all__ = [
    "bad_number",
    "column_decimals",
    "decimals_for",
    "ExactDecimals",
    "row_format",
    "fixed_format",
    "format_rows",
    "format_numbers",
    "write_rows",
    "Lines",
    "ROWS_PER_CHUNK",
    "MAX_LINE_BYTES",
]

_MAX_DECIMALS = 9
ROWS_PER_CHUNK = 2000
MAX_LINE_BYTES = 4 << 20
"""Longest header line :class:`Lines` reads (4 MiB: a calc column-name line of the most bones is under 1 MiB)."""
_CONTROL = re.compile(rb"[\x00-\x08\x0e-\x1f\x7f]")
_CONTROL_TEXT = re.compile(r"[\x00-\x08\x0e-\x1f\x7f]")


def bad_number(tokens: list[str]) -> str | None:
    """Why the first token that is not a finite number is bad (``"value 3: 'x' is not a number"``), or None."""
    for column, token in enumerate(tokens, 1):
        try:
            value = float(token)
        except ValueError:
            return f"value {column}: {token[:40]!r} is not a number"
        if not math.isfinite(value):
            return f"value {column}: {token!r} is not a finite number"
    return None


class ExactDecimals:
    """Per column, the fewest decimals ``p`` such that ``'%.{p}f'`` reproduces every value seen, fed block by block.

    A column gets the least ``p <= max_decimals`` at which every row of every
    block passes ``rint(x * 10**p) / 10**p == x`` and ``max|x| * 10**p < 2**52``
    (None when no ``p`` does). Exact because that division is correctly
    rounded: it equals ``x`` only if ``x`` is the double nearest a p-decimal
    number. Non-finite values are ignored. Feeding a take in blocks gives what
    one call on the whole of it gives.
    """

    def __init__(self, max_decimals: int = _MAX_DECIMALS) -> None:
        self.max_decimals = max_decimals
        self._passes: np.ndarray | None = None  # (max_decimals + 1, columns): every row so far passes at p
        self._big: np.ndarray | None = None  # (columns,) the largest |x| so far

    def update(self, values: np.ndarray) -> None:
        """Take in a block: (rows, columns), or (rows,) as one column."""
        v = np.asarray(values, dtype=np.float64)
        if v.ndim == 1:
            v = v.reshape(-1, 1)
        v = np.where(np.isfinite(v), v, 0.0)
        big = np.abs(v).max(axis=0, initial=0.0)
        if self._passes is None or self._big is None:
            self._passes = np.ones((self.max_decimals + 1, v.shape[1]), dtype=bool)
            self._big = big
        else:
            np.maximum(self._big, big, out=self._big)
        for p in range(self.max_decimals + 1):
            scale = 10.0**p
            todo = np.flatnonzero(self._passes[p])
            fits = big[todo] * scale < 2.0**52  # a column too large here is too large for the whole take
            self._passes[p, todo[~fits]] = False
            todo = todo[fits]
            if todo.size == 0:
                continue
            sub = v[:, todo]
            ok = (np.rint(sub * scale) / scale == sub).all(axis=0)
            self._passes[p, todo[~ok]] = False

    def decimals(self, columns: int = 0) -> list[int | None]:
        """The decimals per column (``columns`` Nones when nothing was fed)."""
        if self._passes is None or self._big is None:
            return [None] * columns
        out: list[int | None] = [None] * self._passes.shape[1]
        for p in range(self.max_decimals + 1):
            fits = self._big * 10.0**p < 2.0**52
            for c in np.flatnonzero(self._passes[p] & fits):
                if out[int(c)] is None:
                    out[int(c)] = p
        return out

    def padded(self, columns: int = 0) -> list[int | None]:
        """:meth:`decimals`, raised to the most common value so that, e.g., a column of zeros among
        4-decimal columns prints ``0.0000`` as the file did (still exact)."""
        need = self.decimals(columns)
        known = [p for p in need if p is not None]
        if not known or self._big is None:
            return need
        mode = max(set(known), key=known.count)
        big = self._big
        return [p if p is None or p >= mode or big[i] * 10.0**mode >= 2.0**52 else mode for i, p in enumerate(need)]

    def row_format(self, sep: str = " ", columns: int = 0) -> str:
        """The ``%`` format of one row: per column its padded decimals, ``%r`` where none is exact."""
        return row_format(self.padded(columns), sep)


def column_decimals(values: np.ndarray, max_decimals: int = _MAX_DECIMALS) -> list[int | None]:
    """Per column of a 2-D array, the fewest decimals ``p`` such that ``'%.{p}f'`` reproduces it exactly
    (None where no ``p <= max_decimals`` does; see :class:`ExactDecimals`)."""
    v = np.asarray(values, dtype=np.float64)
    acc = ExactDecimals(max_decimals)
    acc.update(v)
    return acc.decimals(1 if v.ndim == 1 else v.shape[1])


def decimals_for(values: np.ndarray, max_decimals: int = _MAX_DECIMALS) -> int | None:
    """The fewest decimals reproducing every value of ``values`` exactly, or None (see :func:`column_decimals`)."""
    cols = column_decimals(np.asarray(values, dtype=np.float64).reshape(-1, 1), max_decimals)
    return cols[0]


def row_format(decimals: list[int | None], sep: str = " ") -> str:
    """The ``%`` format of a row with these decimals per column (None: the shortest round-trip ``%r``)."""
    return sep.join("%r" if p is None else f"%.{p}f" for p in decimals)


def fixed_format(columns: int, precision: int, sep: str = " ") -> str:
    """The ``%`` format of a row of ``columns`` numbers with ``precision`` decimals each."""
    return sep.join([f"%.{int(precision)}f"] * columns)


def format_rows(values: np.ndarray, fmt: str) -> Iterator[str]:
    """Yield one text line per row of ``values`` (2-D) with the row format ``fmt``."""
    arr = np.asarray(values, dtype=np.float64)
    sep = _all_repr_separator(fmt, arr.shape[1] if arr.ndim == 2 else 0)
    for start in range(0, arr.shape[0], ROWS_PER_CHUNK):
        rows = arr[start : start + ROWS_PER_CHUNK].tolist()
        if sep is not None:  # a list's repr is its floats' reprs joined by ", " (no float repr holds one), in one C call
            for row in rows:
                yield repr(row)[1:-1].replace(", ", sep)
        else:
            for row in rows:
                yield fmt % tuple(row)


def _all_repr_separator(fmt: str, columns: int) -> str | None:
    """The separator of a row format that is ``%r`` in every one of ``columns`` columns, else None."""
    if columns < 1 or not fmt.startswith("%r"):
        return None
    sep = fmt[2 : fmt.find("%", 2)] if columns > 1 else ""
    return sep if fmt == sep.join(["%r"] * columns) and "%" not in sep and ", " not in sep else None


def format_numbers(values: np.ndarray, precision: int | None = None, sep: str = " ") -> Iterator[str]:
    """Yield one text line per row of ``values`` (2-D), numbers joined by ``sep``.

    ``precision`` None picks, per column, the fewest decimals that reproduce
    it exactly, raised to the most common such count (so a read file is
    written back with its own precision), or the shortest round-trip
    ``repr`` where no fixed precision is exact.
    """
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr.reshape(1, -1)
    if precision is None:
        acc = ExactDecimals()
        acc.update(arr)
        fmt = acc.row_format(sep, arr.shape[1])
    else:
        fmt = fixed_format(arr.shape[1], precision, sep)
    return format_rows(arr, fmt)


class Lines:
    """Header lines of a text or binary stream, decoded, with 1-based numbers.

    Shared with :mod:`axisbridge.formats.calc`; ``error`` is the error type raised.
    """

    def __init__(self, stream: IO[str] | IO[bytes], path: str | None, error: type[FormatError] = FormatError, kind: str = "text") -> None:
        self.stream = stream
        self.path = path
        self.number = 0
        self.error_type = error
        self.kind = kind

    def next(self) -> str | None:
        """The next line (with its line end), None at the end; a line longer than :data:`MAX_LINE_BYTES` is an error."""
        raw = self.stream.readline(MAX_LINE_BYTES + 1)
        if not raw:
            return None
        self.number += 1
        if len(raw) > MAX_LINE_BYTES:
            raise self.error_type(f"line longer than {MAX_LINE_BYTES} bytes: not {self.kind} text", self.path, self.number)
        if self.number == 1:  # drop a UTF-8 byte-order mark
            if isinstance(raw, bytes) and raw.startswith(b"\xef\xbb\xbf"):
                raw = raw[3:]
            elif isinstance(raw, str) and raw.startswith("\ufeff"):
                raw = raw[1:]
        if isinstance(raw, bytes):
            if _CONTROL.search(raw, 0, 4096):
                raise self.error_type(f"binary data, not {self.kind} text", self.path, self.number)
            try:
                return raw.decode("utf-8")
            except UnicodeDecodeError:
                return raw.decode("latin-1")
        if _CONTROL_TEXT.search(raw, 0, 4096):
            raise self.error_type(f"binary data, not {self.kind} text", self.path, self.number)
        return raw

    def error(self, message: str, line: int | None = None) -> FormatError:
        return self.error_type(message, self.path, self.number if line is None else line)


def write_rows(fh: IO[str], lines: Iterator[str], progress: Callable[[int], None] | None = None) -> int:
    """Write ``lines`` (each without its newline) in chunks; returns the count, reporting it to ``progress``."""
    n = 0
    buf: list[str] = []
    for line in lines:
        buf.append(line)
        if len(buf) >= ROWS_PER_CHUNK:
            fh.write("\n".join(buf) + "\n")
            n += len(buf)
            buf.clear()
            if progress is not None:
                progress(n)
    if buf:
        fh.write("\n".join(buf) + "\n")
        n += len(buf)
    if progress is not None:
        progress(n)
    return n
