"""Exact, vectorised parsing of rows of whitespace-separated decimal numbers (the BVH MOTION rows).

:func:`parse_table` turns a block of text rows into a (rows, columns) float64 array whose every value is,
bit for bit, Python's ``float()`` of its token, or returns None when it cannot vouch for that; the caller
then takes its exact row-by-row path, which also names a bad line.

How, with no Python loop per value: the bytes become a uint8 array; space, tab and CR separate tokens and LF
ends a row. The last 16 bytes of each token are read as two little-endian uint64 words, the bytes before the
token (and its sign) are replaced by ``'0'`` and its ``'.'`` by ``'0'``; the words are checked to hold only
digits, then their digits are combined eight at a time by shifts and multiplies (SWAR). A token
``[+-]digits[.digits]`` of at most 16 characters after its sign so gives the integer M of its digits and F,
the digits after its point; when M <= 2**53, ``M / 10**F`` is one IEEE division of two exactly represented
numbers, correctly rounded, which is what ``float()`` returns (the sign is applied after, as ``float()``
does). Other tokens (exponents, more digits) made only of digits, ``'.'``, ``'+'``, ``'-'``, ``'e'`` and
``'E'`` go to ``float()`` one by one. Any other byte (a letter, a non-ASCII byte, a control character but
tab, CR and LF), a token ``float()`` refuses or finds not finite, or a row whose token count is neither 0 nor
``columns`` gives None.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["parse_table"]

_PAD = 16
"""Bytes of space before the block's copy, so that every token has 16 bytes ending at its last one."""

_MASK64 = (1 << 64) - 1
_ZEROS = 0x3030303030303030  # eight ASCII '0'
_U = np.uint64


def _tables() -> tuple[np.ndarray, ...]:
    """Lookup tables of the two 8-byte words of a token's 16-byte window (word 0 the earlier bytes).

    ``keep[w][n]``: for the last n (0..16) bytes of the window kept, the mask keeping them in word w.
    ``point[w][f]``: for f (0..15) digits after the point, what
    turns that ``'.'`` (0x2E) into ``'0'`` (0x30); row 16 (no point) adds nothing.
    """
    keep = np.zeros((2, 17), dtype=_U)
    point = np.zeros((2, 17), dtype=_U)
    for n in range(17):
        for word, kept in ((0, max(n - 8, 0)), (1, min(n, 8))):
            keep[word, n] = (_MASK64 << (8 * (8 - kept))) & _MASK64 if kept else 0
    for f in range(16):
        at = 15 - f  # the point's byte in the window
        point[at // 8, f] = 2 << (8 * (at % 8))
    return keep[0], keep[1], point[0], point[1]


_KEEP0, _KEEP1, _POINT0, _POINT1 = _tables()
_POW10 = np.array([10**f for f in range(16)] + [1], dtype=_U)  # 10**F; 1 without a point
_DROP = np.array([10] * 16 + [1], dtype=_U)  # the point's '0' digit is divided out; 1 without a point
_DIVISOR = np.array([10.0**f for f in range(16)] + [1.0] + [-(10.0**f) for f in range(16)] + [-1.0])
"""Exact powers of ten by F, then the same negated (index F + 17 for a '-' sign: ``M / -10**F`` is ``-(M / 10**F)``)."""
_EXACT = _U(1 << 53)  # integers up to this are exact as float64
_DIGITS_AND_SIGNS = b"0123456789.+-eE"


def _eight_digits(words: np.ndarray) -> np.ndarray:
    """The value of each uint64 of eight ASCII digits, the first (lowest) byte the most significant."""
    v = words & _U(0x0F0F0F0F0F0F0F0F)
    v = (v * _U(2561)) >> _U(8)
    v = ((v & _U(0x00FF00FF00FF00FF)) * _U(6553601)) >> _U(16)
    out: np.ndarray = ((v & _U(0x0000FFFF0000FFFF)) * _U(42949672960001)) >> _U(32)
    return out


def _digits_only(words: np.ndarray, keep: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Keep each word's token bytes, fill the rest with ``'0'``, turn the point into ``'0'`` (in place); True where a
    byte is then not a digit."""
    words ^= _U(_ZEROS)  # kept bytes x -> x ^ '0', the rest -> 0, then back: the rest is '0'
    words &= keep
    words ^= _U(_ZEROS)
    words += point
    bad = words + _U(0x4646464646464646)
    bad |= words - _U(_ZEROS)
    bad &= _U(0x8080808080808080)
    out: np.ndarray = bad != 0
    return out


def _control_free(buf: np.ndarray, line_ends: int) -> bool:
    """True when the only bytes below a space are tab, LF and CR (``line_ends``: the count of LF)."""
    below = int(np.count_nonzero(buf < 32))
    if below == line_ends:
        return True
    return below == line_ends + int(np.count_nonzero(buf == 9)) + int(np.count_nonzero(buf == 13))


def parse_table(block: bytes, columns: int) -> np.ndarray | None:
    """The (rows, ``columns``) values of the text rows in ``block``, blank rows skipped, or None (see the module notes)."""
    if columns < 1:
        raise ValueError(f"columns: at least 1, got {columns}")
    n = len(block)
    buf = np.empty(_PAD + n + 1, dtype=np.uint8)
    buf[:_PAD] = 32
    buf[_PAD : _PAD + n] = np.frombuffer(block, dtype=np.uint8)
    buf[_PAD + n] = 32
    line_ends = np.flatnonzero(buf == 10)
    if not _control_free(buf, line_ends.size):
        return None
    space = buf <= 32  # separators: space, tab, CR, LF
    edges = np.flatnonzero(space[1:] != space[:-1]) + 1  # the buffer starts and ends with a space: pairs
    starts, ends = edges[0::2], edges[1::2]
    if not _rows_fit(starts, line_ends, n, columns):
        return None
    if starts.size == 0:
        return np.zeros((0, columns))

    first = buf[starts]
    negative = first == 45
    length = ends - starts - (negative | (first == 43))  # characters after the sign
    points = np.flatnonzero(buf == 46)
    point = _points(starts, ends, points)
    if point is None:  # a token with two points: float() refuses it
        return None
    has_point = point >= 0
    fraction = np.where(has_point, ends - 1 - point, 16)
    other = (length > 16) | (length - has_point < 1) | (fraction > 15)
    np.minimum(length, 16, out=length)
    fraction[other] = 16

    at = np.ndarray((buf.size - 7,), dtype="<u8", buffer=buf, strides=(1,))  # the 8 bytes from each byte on
    word0 = at[ends - 16].astype(_U, copy=False)  # native order, the 16 bytes ending at the token's last
    word1 = at[ends - 8].astype(_U, copy=False)
    other |= _digits_only(word0, _KEEP0.take(length), _POINT0.take(fraction))
    other |= _digits_only(word1, _KEEP1.take(length), _POINT1.take(fraction))
    whole = _eight_digits(word0)
    whole *= _U(100_000_000)
    whole += _eight_digits(word1)
    rest = whole % _POW10.take(fraction)
    whole -= rest
    whole //= _DROP.take(fraction)
    whole += rest  # the token's digits as one integer
    other |= whole > _EXACT
    values = whole.astype(np.float64)
    values /= _DIVISOR.take(fraction + 17 * negative)
    if other.any() and not _by_float(values, np.flatnonzero(other), starts, ends, block):
        return None
    return values.reshape(-1, columns)


def _rows_fit(starts: np.ndarray, line_ends: np.ndarray, n: int, columns: int) -> bool:
    """True when every row (LF-ended; the last may lack it) holds 0 or ``columns`` tokens."""
    bounds = np.append(line_ends, _PAD + n + 1)
    per_row = np.diff(np.searchsorted(starts, bounds), prepend=0)
    return bool(((per_row == 0) | (per_row == columns)).all())


def _points(starts: np.ndarray, ends: np.ndarray, points: np.ndarray) -> np.ndarray | None:
    """Per token the position of its '.' (-1 for none), or None when a token holds two."""
    if points.size == starts.size and bool((points >= starts).all() and (points < ends).all()):
        return points  # one each (both sorted: token i holds point i)
    if points.size == 0:
        return np.full(starts.size, -1, dtype=np.intp)
    first = np.searchsorted(points, starts)
    count = np.searchsorted(points, ends) - first
    if bool((count > 1).any()):
        return None
    return np.where(count == 1, points[np.minimum(first, points.size - 1)], -1)


def _by_float(values: np.ndarray, which: np.ndarray, starts: np.ndarray, ends: np.ndarray, block: bytes) -> bool:
    """Fill ``values[which]`` with ``float()`` of the tokens; False when one holds another byte, is refused or is not finite."""
    for i in which.tolist():
        token = block[starts[i] - _PAD : ends[i] - _PAD]
        if token.translate(None, _DIGITS_AND_SIGNS):
            return False
        try:
            v = float(token)
        except ValueError:
            return False
        if not math.isfinite(v):
            return False
        values[i] = v
    return True
