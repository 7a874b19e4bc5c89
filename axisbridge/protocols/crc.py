"""Table-driven CRCs for the sensor wire formats.

* :func:`crc32c` - CRC-32C (Castagnoli), the check of our open sensor packet
  (docs/sensor-protocol.md): reflected polynomial 0x82F63B78 (normal form
  0x1EDC6F41), init 0xFFFFFFFF, reflected in and out, final XOR 0xFFFFFFFF.
  Check value: ``crc32c(b"123456789") == 0xE3069283``. Chosen over CRC-16
  because a 1 kB packet needs more than 16 bits to keep undetected errors
  rare, and over the zlib CRC-32 because CRC-32C has the better Hamming
  distance at these lengths and is the one most MCUs and CPUs (SSE4.2,
  ARMv8 ``crc32c``) compute in hardware. Table driven, two ways: inputs of
  32 B .. 2 KiB (every sensor packet) use a per-position table
  (``_POS[d, b]`` = the CRC contribution of byte ``b`` when ``d`` bytes
  follow it; 2048 x 256 u32 = 2 MiB, built on first use), so the CRC is one
  numpy gather and XOR reduction; other lengths run slicing-by-8 (eight
  256-entry tables, 8 bytes per Python step).
* :func:`crc8` - a generic, non-reflected CRC-8 (default polynomial 0x07,
  CRC-8/SMBUS). The suit's own CRC8 polynomial is unknown (SPEC section 7),
  so this is only a pluggable guess used by our own simulator and tests.
  :class:`Crc8` (what :func:`make_crc8` returns) is that CRC as a callable
  that also answers, for a whole buffer at once, which spans end in their own
  CRC byte (:meth:`Crc8.span_keys`): what lets the suit-frame decoder test
  every candidate frame in linear time.
"""

from __future__ import annotations

import struct
from functools import lru_cache

import numpy as np

__all__ = ["CRC32C_POLY", "crc32c", "crc32c_bytewise", "crc8", "crc8_table", "make_crc8", "Crc8"]

CRC32C_POLY = 0x82F63B78
"""CRC-32C polynomial, reflected (LSB-first) form."""


def _crc32c_tables() -> tuple[tuple[int, ...], ...]:
    t0 = []
    for n in range(256):
        c = n
        for _ in range(8):
            c = (c >> 1) ^ CRC32C_POLY if c & 1 else c >> 1
        t0.append(c)
    tables = [t0]
    for _ in range(7):
        prev = tables[-1]
        tables.append([(prev[n] >> 8) ^ t0[prev[n] & 0xFF] for n in range(256)])
    return tuple(tuple(t) for t in tables)


_T = _crc32c_tables()
_T0, _T1, _T2, _T3, _T4, _T5, _T6, _T7 = _T
_WORDS = struct.Struct("<II")


def crc32c_bytewise(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-32C one byte per step (the reference form; same result as :func:`crc32c`)."""
    c = crc ^ 0xFFFFFFFF
    t0 = _T0
    for b in bytes(data):
        c = t0[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


_POS_MIN, _POS_MAX = 32, 2048
_pos_table: np.ndarray | None = None
_ARANGE = np.arange(_POS_MAX)


def _positional_table() -> np.ndarray:
    """(2048, 256) u32: row d = contribution of a byte followed by d more bytes (zero init, no final XOR)."""
    global _pos_table
    if _pos_table is None:
        t0 = np.array(_T0, dtype=np.uint32)
        table = np.empty((_POS_MAX, 256), dtype=np.uint32)
        table[0] = t0
        for d in range(1, _POS_MAX):
            prev = table[d - 1]
            table[d] = t0[prev & 0xFF] ^ (prev >> 8)
        _pos_table = table
    return _pos_table


def crc32c(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-32C of ``data``; pass a previous result as ``crc`` to continue it."""
    buf = bytes(data)
    n = len(buf)
    if _POS_MIN <= n <= _POS_MAX:
        # CRC is linear: XOR of each byte's positional contribution; the
        # initial register acts as if XORed into the first 4 bytes.
        a = np.frombuffer(buf, dtype=np.uint8).copy()
        a[:4] ^= np.frombuffer((crc ^ 0xFFFFFFFF).to_bytes(4, "little"), dtype=np.uint8)
        rows = _positional_table()[n - 1 :: -1]  # row for byte i: n - 1 - i bytes follow it
        return int(np.bitwise_xor.reduce(rows[_ARANGE[:n], a])) ^ 0xFFFFFFFF
    return _crc32c_slicing(buf, crc)


def _crc32c_slicing(buf: bytes, crc: int = 0) -> int:
    """CRC-32C slicing-by-8 (any length)."""
    c = crc ^ 0xFFFFFFFF
    n8 = len(buf) & ~7
    t0, t1, t2, t3, t4, t5, t6, t7 = _T
    for lo, hi in _WORDS.iter_unpack(buf[:n8]):
        lo ^= c
        c = (
            t7[lo & 0xFF]
            ^ t6[(lo >> 8) & 0xFF]
            ^ t5[(lo >> 16) & 0xFF]
            ^ t4[lo >> 24]
            ^ t3[hi & 0xFF]
            ^ t2[(hi >> 8) & 0xFF]
            ^ t1[(hi >> 16) & 0xFF]
            ^ t0[hi >> 24]
        )
    for b in buf[n8:]:
        c = t0[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


@lru_cache(maxsize=16)
def crc8_table(poly: int) -> tuple[int, ...]:
    """The 256-entry table of a non-reflected CRC-8 with polynomial ``poly``."""
    table = []
    for n in range(256):
        c = n
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return tuple(table)


def crc8(data: bytes | bytearray | memoryview, poly: int = 0x07, init: int = 0x00, xorout: int = 0x00) -> int:
    """Non-reflected CRC-8 of ``data`` (default CRC-8/SMBUS: poly 0x07, init 0, no final XOR)."""
    table = crc8_table(poly & 0xFF)
    c = init & 0xFF
    for b in bytes(data):
        c = table[c ^ b]
    return c ^ (xorout & 0xFF)


@lru_cache(maxsize=16)
def _crc8_powers(poly: int) -> tuple[np.ndarray, int]:
    """Powers of the CRC-8 register step ``A(r) = table[r]`` (linear over GF(2)) as lookup tables.

    Returns ``(M, k)``: ``M[m]`` (uint8, 256 entries) is ``A`` applied ``m``
    times, for ``m`` in 0..k, where ``k`` >= 1 is the exponent at which the
    powers repeat (``A**(m + k) == A**m`` for every m >= 1). ``A**k`` is the
    projection onto the part of the register space on which ``A`` is
    invertible (the identity for an odd polynomial, whose ``A`` is invertible).
    """
    step = np.array(crc8_table(poly), dtype=np.uint8)
    powers = [np.arange(256, dtype=np.uint8), step]
    # the powers of one map of a 256-element set become periodic within 256 steps; the idempotent one closes the cycle
    while not np.array_equal(powers[-1][powers[-1]], powers[-1]):
        powers.append(step[powers[-1]])
        if len(powers) > 600:  # pragma: no cover - impossible for a map of 256 elements
            raise AssertionError("CRC-8 step powers did not become periodic")
    return np.stack(powers), len(powers) - 1


class Crc8:
    """A non-reflected CRC-8 with fixed parameters; call it with bytes for the CRC (as :func:`crc8`).

    :meth:`span_keys` gives, for a whole buffer in one linear pass, keys that
    tell for any start ``p`` and end ``e > p`` whether ``crc(data[p:e]) ==
    data[e]`` (a span followed by its own CRC byte) with one comparison.
    """

    def __init__(self, poly: int = 0x07, init: int = 0x00, xorout: int = 0x00) -> None:
        self.poly, self.init, self.xorout = poly & 0xFF, init & 0xFF, xorout & 0xFF
        self.__name__ = f"crc8_poly_{self.poly:02x}"

    def __call__(self, data: bytes | bytearray | memoryview) -> int:
        return crc8(data, self.poly, self.init, self.xorout)

    def __repr__(self) -> str:
        return f"Crc8(poly=0x{self.poly:02X}, init=0x{self.init:02X}, xorout=0x{self.xorout:02X})"

    def span_keys(self, data: bytes | bytearray | memoryview) -> tuple[np.ndarray, np.ndarray]:
        """``(start, end)`` int16 arrays of ``len(data)`` keys each such that, for every ``0 <= p < e < len(data)``::

            crc(data[p:e]) == data[e]   <=>   end[e] == start[p]

        (``end[e]`` is -1 where no span can end in a matching byte at ``e``; start keys are 0..255).

        The register after ``data[p:e]`` is ``P[e] ^ A**(e - p) (P[p] ^ init)``, with ``P`` the registers of the
        whole buffer from 0 and ``A`` the linear register step; moving both sides by ``A**-e`` (on the part of the
        register space where ``A`` is invertible; the rest is 0 after one step) separates ``p`` from ``e``.
        """
        buf = bytes(data)
        n = len(buf)
        table = crc8_table(self.poly)
        prefix = bytearray(n + 1)  # prefix[i]: register after buf[:i] from 0
        r = 0
        for i, b in enumerate(buf, 1):
            r = table[r ^ b]
            prefix[i] = r
        powers, k = _crc8_powers(self.poly)
        pos = np.arange(n, dtype=np.int64)
        inverse = (-pos - 1) % k + 1  # A**inverse[i] undoes A**i on the invertible part
        reg = np.frombuffer(bytes(prefix), dtype=np.uint8)
        start = powers[inverse, reg[:n] ^ self.init].astype(np.int16)
        want = reg[:n] ^ self.xorout ^ np.frombuffer(buf, dtype=np.uint8)
        invertible = powers[k][want] == want  # else no A**d (d >= 1) reaches it
        end = np.where(invertible, powers[inverse, want], -1).astype(np.int16)
        return start, end


def make_crc8(poly: int = 0x07, init: int = 0x00, xorout: int = 0x00) -> Crc8:
    """A one-argument CRC-8 function, e.g. for :class:`~axisbridge.protocols.suit_frame.SuitFrameDecoder`."""
    return Crc8(poly, init, xorout)
