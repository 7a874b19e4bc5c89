"""Creating the files the writers write: an existing file is replaced only when the caller asks for it."""

from __future__ import annotations

import os
from typing import IO, Any

from axisbridge.errors import OutputExistsError

__all__ = ["create", "exists_error"]


def exists_error(path: str | os.PathLike[str]) -> OutputExistsError:
    """The error for an output that exists and was not to be replaced."""
    return OutputExistsError(f"{os.fspath(path)} exists; not replaced (overwrite was not asked for)")


def create(path: str | os.PathLike[str], mode: str = "w", overwrite: bool = True, **kwargs: Any) -> IO[Any]:
    """``open(path, mode)`` for writing (``"w"`` or ``"wb"``); with ``overwrite`` False the file is created exclusively
    (``"x"``), so one that exists, or appears in between, is never replaced: :class:`OutputExistsError`."""
    try:
        return open(path, mode if overwrite else mode.replace("w", "x"), **kwargs)  # noqa: SIM115 - the caller closes it
    except FileExistsError:
        raise exists_error(path) from None
