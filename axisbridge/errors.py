"""The axisbridge error hierarchy.

Every error a user can cause derives from :class:`AxisBridgeError` and also
from the matching builtin, so ``except ValueError`` keeps working for callers
that do not know axisbridge. Messages say *where* (file and line, packet
offset, config key) and *what* was expected; the CLI prints them as one line.
"""

from __future__ import annotations

from os import PathLike

__all__ = [
    "AxisBridgeError",
    "FormatError",
    "BvhFormatError",
    "CalcFormatError",
    "CsvFormatError",
    "RecordingError",
    "RecordingWriteError",
    "ProtocolError",
    "SensorPacketError",
    "ConfigError",
    "PluginError",
    "UnknownPluginError",
    "UsageError",
    "OutputExistsError",
    "FileConflictError",
    "SkeletonMismatchError",
    "NonFiniteFrameError",
    "ComparisonError",
    "MissingDependencyError",
    "ExtraNotInstalledError",
    "UnsupportedFormatError",
]


class AxisBridgeError(Exception):
    """Base of every error raised by axisbridge."""


class FormatError(AxisBridgeError, ValueError):
    """A file does not follow its format.

    ``path`` and ``line`` (1-based) locate the fault when known; ``str(err)``
    reads ``PATH:LINE: message``.
    """

    def __init__(self, message: str, path: str | PathLike[str] | None = None, line: int | None = None) -> None:
        self.message = message
        self.path = None if path is None else str(path)
        self.line = line
        where = ""
        if self.path is not None:
            where = self.path + (f":{line}" if line is not None else "") + ": "
        elif line is not None:
            where = f"line {line}: "
        super().__init__(where + message)


class BvhFormatError(FormatError):
    """Malformed BVH text."""


class CalcFormatError(FormatError):
    """Malformed Axis Neuron calculation-data text."""


class CsvFormatError(FormatError):
    """Malformed CSV export."""


class RecordingError(FormatError):
    """An MCAP recording that cannot be read or does not hold axisbridge topics.

    ``offset`` is the byte offset of the fault in the file when known; the
    message then ends with ``at byte N``.
    """

    def __init__(self, message: str, path: str | PathLike[str] | None = None, offset: int | None = None) -> None:
        self.offset = offset
        super().__init__(message if offset is None else f"{message} at byte {offset}", path)


class RecordingWriteError(AxisBridgeError, OSError):
    """Writing a recording failed (a full disk, a file size limit): the file was closed with what was written before.

    ``path`` is the recording, ``kept`` the messages the closed file holds,
    ``lost`` those handed to the writer that it does not, ``cause`` the
    :class:`OSError` of the failed write. ``str(err)`` says all four in one line.
    """

    def __init__(self, message: str, path: str, kept: int, lost: int, cause: OSError) -> None:
        self.path, self.kept, self.lost, self.cause = path, kept, lost, cause
        super().__init__(message)


class UnsupportedFormatError(AxisBridgeError, ValueError):
    """A file suffix or conversion that axisbridge does not handle."""


class ProtocolError(AxisBridgeError, ValueError):
    """A network or device packet that does not follow its wire format.

    ``offset`` is the byte offset of the fault in the stream or datagram when
    known.
    """

    def __init__(self, message: str, offset: int | None = None) -> None:
        self.offset = offset
        super().__init__(message if offset is None else f"at byte {offset}: {message}")


class SensorPacketError(ProtocolError):
    """A raw sensor packet (COBS framing, CRC, header, records) is damaged."""


class SkeletonMismatchError(AxisBridgeError, ValueError):
    """Data whose size or names do not fit the skeleton it is read against."""


class NonFiniteFrameError(AxisBridgeError, ValueError):
    """A frame holding NaN or infinity (read from a source or computed from it); the hub drops and counts it."""


class ComparisonError(AxisBridgeError, ValueError):
    """Two takes that cannot be scored against each other (``axisbridge compare``): no frame in common."""


class ConfigError(AxisBridgeError, ValueError):
    """A bad configuration value; says the file, the key and the reason."""

    def __init__(self, message: str, path: str | PathLike[str] | None = None, key: str | None = None) -> None:
        self.path = None if path is None else str(path)
        self.key = key
        self.reason = message
        where = ""
        if self.path is not None:
            where += self.path + ": "
        if key is not None:
            where += f"{key}: "
        super().__init__(where + message)


class PluginError(AxisBridgeError, LookupError):
    """A source or sink plugin that cannot be found or loaded."""


class UnknownPluginError(PluginError):
    """No source or sink plugin of that name is installed (a mistyped URI scheme or ``type``)."""


class UsageError(ConfigError):
    """A bad command-line argument: a source or sink URI, one of its options, a file name. The CLI exits 2.

    The same mistake in a config file is a :class:`ConfigError` (the file is wrong, not the command line: exit 1).
    """


class OutputExistsError(UsageError, FileExistsError):
    """A file a command would write already exists and replacing it was not asked for (``--overwrite``,
    a plugin's ``overwrite`` option). The CLI exits 2, whether the file was named on the command line or in a config.
    """


class FileConflictError(UsageError):
    """A run in which one plugin would write a file that another reads or writes (``replay:x.mcap`` into
    ``record:x.mcap``). Refused before anything starts, ``--overwrite`` or not; the CLI exits 2.
    """


class MissingDependencyError(AxisBridgeError, ImportError):
    """An optional extra is needed, e.g. matplotlib for ``axisbridge plot``."""


class ExtraNotInstalledError(MissingDependencyError):
    """A command, or a plugin the command line or a config names, needs an optional extra that is not installed (the
    ``lsl:`` sink: ``pip install "axisbridge[lsl]"``; ``view``, ``plot``). Raised before anything runs; the CLI exits 2.
    """
