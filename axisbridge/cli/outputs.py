"""Refuse, before anything is opened or started, a command that would destroy a file.

* :func:`new_output`: a file a command writes (``convert``'s OUT,
  ``simulate walk --out``, ``simulate sensors --truth``, ``plot --out``)
  must not exist unless ``--overwrite`` is given, and must not be one the
  command reads, ``--overwrite`` or not.
* :func:`check_plugin_files`: the files the plugins of a run read and write
  (:attr:`~axisbridge.plugin.base.Plugin.input_paths`,
  :attr:`~axisbridge.plugin.base.Plugin.output_paths`): no plugin may write a
  file that another reads or writes, ``overwrite`` or not, and an output that
  exists is refused unless its plugin's ``overwrite`` is set.

Both raise errors the CLI turns into one line and exit status 2. The writers
then create the file exclusively, so a file that appears in between is not
replaced either.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Mapping, Sequence

from axisbridge.errors import FileConflictError, OutputExistsError
from axisbridge.plugin.base import Plugin

__all__ = ["add_overwrite", "new_output", "check_plugin_files", "same_file", "label"]

#: how a plugin's overwrite is asked for, unless the command names its own way (``record --overwrite``)
PLUGIN_HINT = "overwrite=1 in its URI or overwrite = true in its table"


def add_overwrite(parser: argparse.ArgumentParser, what: str = "the output file") -> None:
    parser.add_argument("--overwrite", action="store_true", help=f"replace {what} if it exists (default: refuse)")


def new_output(path: str | os.PathLike[str], overwrite: bool, reads: Sequence[str | os.PathLike[str] | None] = ()) -> str:
    """``path`` if nothing is there or ``overwrite``; else :class:`OutputExistsError` naming it and ``--overwrite``.

    ``reads``: the files the command reads; writing one of them is refused
    (:class:`FileConflictError`), ``overwrite`` or not: a write that fails
    half way would destroy the input.
    """
    text = os.fspath(path)
    for source in reads:
        if source is not None and same_file(text, os.fspath(source)):
            raise FileConflictError(f"{text} is also read by this command; write to another file")
    if not overwrite and os.path.lexists(text):
        raise OutputExistsError(f"{text} exists; give --overwrite to replace it")
    return text


def same_file(a: str, b: str) -> bool:
    """Whether two paths name one file: the same inode (:func:`os.path.samefile`), or the same resolved path."""
    try:
        if os.path.samefile(a, b):
            return True
    except OSError:  # one of them does not exist (yet)
        pass
    return os.path.normcase(os.path.realpath(a)) == os.path.normcase(os.path.realpath(b))


def label(plugin: Plugin) -> str:
    """A plugin as the user knows it: its name (``record:take.mcap``), else its type (``hub+udp``)."""
    return plugin.name or plugin.plugin_name or type(plugin).__name__


def check_plugin_files(plugins: Sequence[Plugin], hints: Mapping[Plugin, str] | None = None) -> None:
    """Refuse a run whose plugins would destroy a file (see the module notes).

    ``hints``: how the command asks for a plugin's overwrite, when not by
    :data:`PLUGIN_HINT` (e.g. ``--overwrite`` for ``record``'s own sink).
    """
    reads = [(p, path) for p in plugins for path in p.input_paths]
    writes = [(p, path) for p in plugins for path in p.output_paths]
    for i, (writer, out) in enumerate(writes):
        for reader, source in reads:
            if same_file(out, source):
                raise FileConflictError(f"{label(writer)} would write {out}, which {label(reader)} reads; write to another file")
        for other, earlier in writes[:i]:
            if same_file(out, earlier):
                raise FileConflictError(f"{label(other)} and {label(writer)} would both write {out}; give each its own file")
    for writer, out in writes:
        if not writer.overwrite and os.path.lexists(out):
            hint = (hints or {}).get(writer, PLUGIN_HINT)
            raise OutputExistsError(f"{out} exists; {label(writer)} replaces it only with {hint}")
