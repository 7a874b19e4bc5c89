"""Mutations of valid encodings, shared by the property tests and ``scripts/fuzz_serve.py``.

A mutation is ``(op, a, b, blob)``; positions are taken modulo the current
length, so any integers make a valid mutation. Ops: ``flip`` (one bit),
``byte`` (overwrite one byte), ``truncate``, ``cut`` (keep a head of at most
71 bytes: a header without its body), ``insert`` (``blob``), ``duplicate``
and ``delete`` (a span of up to 200 bytes), ``huge`` (a run of 0xFF: a count
field at its largest), ``zero`` (a run of 0x00).
"""

from __future__ import annotations

import random

__all__ = ["OPS", "Mutation", "mutate", "random_ops"]

OPS = ("flip", "byte", "truncate", "cut", "insert", "duplicate", "delete", "huge", "zero")

Mutation = tuple[str, int, int, bytes]


def mutate(data: bytes, ops: list[Mutation]) -> bytes:
    """``data`` with the mutations ``ops`` applied in turn."""
    buf = bytearray(data)
    for op, a, b, blob in ops:
        n = len(buf)
        if op == "truncate":
            del buf[a % (n + 1) :]
        elif op == "cut":
            del buf[a % 72 :]
        elif op == "insert":
            p = a % (n + 1)
            buf[p:p] = blob
        elif not n:
            continue
        elif op == "flip":
            buf[a % n] ^= 1 << (b % 8)
        elif op == "byte":
            buf[a % n] = b % 256
        elif op == "duplicate":
            s = a % n
            span = bytes(buf[s : s + 1 + b % 200])
            p = (a + b) % (n + 1)
            buf[p:p] = span
        elif op == "delete":
            s = a % n
            del buf[s : s + 1 + b % 200]
        elif op == "huge":
            p = a % n
            buf[p : p + 1 + b % 8] = b"\xff" * (1 + b % 8)
        else:  # zero
            p = a % n
            buf[p : p + 1 + b % 8] = bytes(1 + b % 8)
    return bytes(buf)


def random_ops(rng: random.Random, most: int = 4) -> list[Mutation]:
    """Up to ``most`` random mutations."""
    return [
        (rng.choice(OPS), rng.getrandbits(20), rng.getrandbits(16), rng.randbytes(rng.randrange(25)))
        for _ in range(rng.randrange(1, most + 1))
    ]
