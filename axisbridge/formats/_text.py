"""Shared text helpers of the file formats: exact number formatting, header lines, chunked writes."""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterator
from typing import IO

import numpy as np

from axisbridge.errors import FormatError

__all__ = ["bad_number", "column_decimals", "decimals_for", "format_numbers", "write_rows", "Lines", "ROWS_PER_CHUNK", "MAX_LINE_BYTES"]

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


def column_decimals(values: np.ndarray, max_decimals: int = _MAX_DECIMALS) -> list[int | None]:
    """Per column of a 2-D array, the fewest decimals ``p`` such that ``'%.{p}f'`` reproduces it exactly.

    None for a column that no ``p <= max_decimals`` reproduces. Exact because
    ``rint(x * 10**p) / 10**p`` is correctly rounded: it equals ``x`` only if
    ``x`` is the double nearest a p-decimal number. Non-finite values are
    ignored.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 1:
        v = v.reshape(-1, 1)
    finite = np.isfinite(v)
    v = np.where(finite, v, 0.0)
    out: list[int | None] = [None] * v.shape[1]
    todo = np.arange(v.shape[1])
    big = np.abs(v).max(axis=0, initial=0.0)
    for p in range(max_decimals + 1):
        scale = 10.0**p
        todo = todo[big[todo] * scale < 2.0**52]
        if todo.size == 0:
            break
        sub = v[:, todo]
        ok = (np.rint(sub * scale) / scale == sub).all(axis=0)
        for c in todo[ok]:
            out[int(c)] = p
        todo = todo[~ok]
    return out


def decimals_for(values: np.ndarray, max_decimals: int = _MAX_DECIMALS) -> int | None:
    """The fewest decimals reproducing every value of ``values`` exactly, or None (see :func:`column_decimals`)."""
    cols = column_decimals(np.asarray(values, dtype=np.float64).reshape(-1, 1), max_decimals)
    return cols[0]


def _padded_decimals(arr: np.ndarray) -> list[int | None]:
    """:func:`column_decimals`, raised to the most common value so that, e.g., a column of
    zeros among 4-decimal columns prints ``0.0000`` as the file did (still exact)."""
    need = column_decimals(arr)
    known = [p for p in need if p is not None]
    if not known:
        return need
    mode = max(set(known), key=known.count)
    big = np.abs(np.where(np.isfinite(arr), arr, 0.0)).max(axis=0, initial=0.0)
    return [p if p is None or p >= mode or big[i] * 10.0**mode >= 2.0**52 else mode for i, p in enumerate(need)]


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
        fmts = ["%r" if p is None else f"%.{p}f" for p in _padded_decimals(arr)]
    else:
        fmts = [f"%.{int(precision)}f"] * arr.shape[1]
    fmt = sep.join(fmts)
    for start in range(0, arr.shape[0], ROWS_PER_CHUNK):
        for row in arr[start : start + ROWS_PER_CHUNK].tolist():
            yield fmt % tuple(row)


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
