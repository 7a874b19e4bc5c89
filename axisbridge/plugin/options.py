"""Typed plugin options: how a URI string or a TOML value becomes an option's value, or a reason it cannot."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = ["Option"]


def _to_bool(value: Any) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, int) and value in (0, 1):
        return bool(value)
    if isinstance(value, str) and value.strip().lower() in ("1", "true", "yes", "on"):
        return True
    if isinstance(value, str) and value.strip().lower() in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"expected a boolean (true/false/1/0), got {value!r}")


def _to_float(value: Any) -> float:
    """A number from TOML or a URI; a URI may give a fraction, ``1/120``."""
    if isinstance(value, str) and "/" in value:
        num, den = value.split("/", 1)
        return float(num) / float(den)
    return float(value)


@dataclass(frozen=True)
class Option:
    """One plugin option: its type, default and meaning.

    ``kind`` is one of ``str``, ``int``, ``float``, ``bool`` or ``list``
    (a list of strings; a URI gives it comma separated); ``choices`` limits
    the values; ``minimum`` / ``maximum`` bound numbers; ``required`` options
    have no default.
    """

    kind: type
    default: Any = None
    help: str = ""
    choices: tuple[Any, ...] | None = None
    required: bool = False
    minimum: float | None = None
    maximum: float | None = None

    def convert(self, value: Any) -> Any:
        """Convert a URI string or TOML value; raises ValueError with the reason."""
        if self.kind is bool:
            out: Any = _to_bool(value)
        elif self.kind is int:
            if isinstance(value, bool):
                raise ValueError(f"expected an integer, got {value!r}")
            if isinstance(value, float) and not value.is_integer():
                raise ValueError(f"expected an integer, got {value!r}")
            try:
                out = int(value)
            except (TypeError, ValueError, OverflowError):
                raise ValueError(f"expected an integer, got {value!r}") from None
        elif self.kind is float:
            if isinstance(value, bool):
                raise ValueError(f"expected a number, got {value!r}")
            try:
                out = _to_float(value)
            except (TypeError, ValueError, ZeroDivisionError):
                raise ValueError(f"expected a number, got {value!r}") from None
            if not math.isfinite(out):
                raise ValueError(f"expected a finite number, got {value!r}")
        elif self.kind is list:
            if isinstance(value, str):
                out = [v for v in (p.strip() for p in value.split(",")) if v]
            elif isinstance(value, (list, tuple)):
                out = [str(v) for v in value]
            else:
                raise ValueError(f"expected a list of strings, got {value!r}")
        else:
            if not isinstance(value, str):
                raise ValueError(f"expected a string, got {value!r}")
            out = value
        if self.choices is not None and out not in self.choices:
            raise ValueError(f"must be one of {', '.join(map(str, self.choices))}, got {out!r}")
        if self.minimum is not None and out < self.minimum:
            raise ValueError(f"must be at least {self.minimum}, got {out!r}")
        if self.maximum is not None and out > self.maximum:
            raise ValueError(f"must be at most {self.maximum}, got {out!r}")
        return out
