"""The ``axisbridge`` command line.

Each subcommand lives in its own module of this package exposing
``register(subparsers) -> argparse.ArgumentParser`` whose parser sets
``func(args) -> int``. A failed run (an :class:`AxisBridgeError`, an OS error)
prints one line on stderr and exits 1; a wrong command line (argparse's
checks, a :class:`UsageError`, a plugin whose extra is not installed: an
:class:`ExtraNotInstalledError`) prints one line and exits 2; ``--debug`` shows
tracebacks.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from axisbridge._version import __version__
from axisbridge.errors import AxisBridgeError, ExtraNotInstalledError, UsageError

__all__ = ["main", "build_parser", "COMMANDS"]

#: subcommand modules, in the order ``--help`` lists them
COMMANDS = ("serve", "replay", "record", "listen", "view", "simulate", "convert", "inspect", "compare", "plot", "keys")


class _Parser(argparse.ArgumentParser):
    """An argparse parser whose errors are one line on stderr (exit 2) with where to read more, not the usage block.

    Its subcommands are strict: an unknown option is reported by the (sub)command it was given to, not left to the
    top parser (argparse's subparsers collect extras for the top).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.register("action", "parsers", _StrictSubparsers)
        self.set_defaults(command_parser=self)  # the deepest (sub)command's parser wins: ``args.command_parser``

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


class _StrictSubparsers(argparse._SubParsersAction):  # type: ignore[type-arg]  # generic in the stubs only
    def __call__(
        self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any, option_string: str | None = None
    ) -> None:
        super().__call__(parser, namespace, values, option_string)
        extras = getattr(namespace, _EXTRAS, None)
        if extras:  # what this subcommand did not recognise (its own subcommands have reported theirs)
            self.choices[values[0]].error(f"unrecognized arguments: {' '.join(extras)}")


_EXTRAS = getattr(argparse, "_UNRECOGNIZED_ARGS_ATTR", "_unrecognized_args")
"""Where argparse's subparsers leave the arguments they did not recognise."""


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="axisbridge",
        description="Real-time streaming middleware for Perception Neuron / Axis Neuron motion capture.",
    )
    parser.add_argument("--version", action="version", version=f"axisbridge {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        module = importlib.import_module(f"axisbridge.cli.{name}")
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
    except KeyboardInterrupt:  # Ctrl-C while the subcommands load
        return 130
    logging.basicConfig(
        level=logging.DEBUG if args.debug else logging.WARNING,
        format="axisbridge: %(levelname)s: %(name)s: %(message)s",
    )
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # the reader went away (``| head``): what it read is all it wanted
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error when Python flushes stdout
        return 0
    except (AxisBridgeError, OSError) as err:
        if args.debug:
            raise
        print(f"{args.command_parser.prog}: error: {_one_line(err)}", file=sys.stderr)
        # 2: the command line (or the installation it needs) is wrong, as argparse's own
        return 2 if isinstance(err, (UsageError, ExtraNotInstalledError)) else 1


def _one_line(err: BaseException) -> str:
    text = str(err) or type(err).__name__
    if isinstance(err, OSError) and err.filename and str(err.filename) not in text:
        text = f"{err.filename}: {text}"
    return " ".join(text.split())
