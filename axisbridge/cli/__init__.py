"""The ``axisbridge`` command line: one module per subcommand (:mod:`axisbridge.cli.main` assembles them)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping
from pathlib import Path

from axisbridge.data import resolve_demo_token
from axisbridge.errors import ConfigError, UsageError


def description(doc: str | None) -> str | None:
    """A subcommand's ``--help`` text from its module docstring: all but the first paragraph, reST literals as plain quotes."""
    if not doc or "\n\n" not in doc:
        return None
    return doc.split("\n\n", 1)[1].replace("``", "'")


def _positive(text: str, noun: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a {noun}, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive {noun}, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a positive finite number (a speed factor, a frame time)."""
    return _positive(text, "number")


def positive_seconds(text: str) -> float:
    """argparse type: a positive finite number of seconds (a duration)."""
    return _positive(text, "number of seconds")


def positive_int(text: str) -> int:
    """argparse type: a whole number of at least 1."""
    if not text.strip().lstrip("-").isdigit():
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}")
    if int(text) < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {text!r}")
    return int(text)


def input_file(text: str) -> str:
    """An input file argument: ``@demo`` stands for the bundled demo take (argparse ``type=``)."""
    return str(resolve_demo_token(text))


def existing_file(path: str, what: str = "FILE") -> str:
    """``path`` if something is there; else :class:`~axisbridge.errors.UsageError` (exit 2) naming ``what``."""
    if not Path(path).exists():
        raise UsageError(f"no such file {path!r}", key=what)
    return path


def as_usage_error(err: ConfigError, names: Mapping[str, str]) -> UsageError:
    """``err`` as a wrong command line (exit 2), its key named as the user typed it (``names``: option key -> CLI name)."""
    return UsageError(err.reason, key=names.get(err.key or "", err.key))
