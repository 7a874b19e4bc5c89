"""The plugin API: abstract sources and sinks, and their typed options.

A source yields :class:`~axisbridge.model.frame.Frame` objects from an async
iterator; a sink receives :class:`~axisbridge.model.messages.Publication`
objects from its own bounded queue. Both are found by name through the
entry-point groups ``axisbridge.sources`` and ``axisbridge.sinks`` (see
:mod:`axisbridge.plugin.registry`) and are built either from a URI
(``--source axis+tcp://127.0.0.1:7001?format=string``) or from a TOML table
(``[[sources]] type = "axis+tcp"``); both paths end in :meth:`Plugin.from_options`,
which validates every key against the plugin's :attr:`Plugin.OPTIONS`.

See docs/plugins.md for a worked example.
"""

from __future__ import annotations

import abc
from collections.abc import AsyncIterator, Callable, Mapping
from types import TracebackType
from typing import Any, ClassVar, Protocol, Self, runtime_checkable

from axisbridge.errors import ConfigError
from axisbridge.model.frame import Frame
from axisbridge.model.messages import Publication
from axisbridge.model.states import SourceState
from axisbridge.plugin.options import Option
from axisbridge.plugin.uri import split_uri

__all__ = ["Plugin", "Source", "Sink", "SourceFactory", "Recalibrating", "CalibrationGuided"]


class Plugin(abc.ABC):  # noqa: B024 (no abstract method of its own: Source and Sink add theirs)
    """Common base of sources and sinks.

    Subclasses declare :attr:`OPTIONS` and implement :meth:`options_from_uri`
    (mapping the URI's location onto option keys); their ``__init__`` takes
    the validated options as keyword arguments.
    """

    OPTIONS: ClassVar[Mapping[str, Option]] = {}
    #: the entry-point name, set by the registry when the plugin is loaded
    plugin_name: ClassVar[str] = ""

    name: str = ""
    #: True when the plugin may replace those of its :attr:`output_paths` that exist (its ``overwrite`` option)
    overwrite: bool = False
    #: the error that lost data this plugin was to keep (a recording's disk filled up), set by the plugin once it
    #: happens, when it also says so (one log line): the hub feeds a failed sink no more and counts each publication
    #: it could not deliver (``undelivered``); the CLI exits 1 at the end of the run
    failed: BaseException | None = None

    @property
    def input_paths(self) -> tuple[str, ...]:
        """The files this plugin reads (a replayed recording); the CLI refuses a run in which a plugin writes one."""
        return ()

    @property
    def output_paths(self) -> tuple[str, ...]:
        """The files this plugin creates (a recording).

        Before anything starts the CLI refuses one that exists, unless
        :attr:`overwrite`, and two plugins writing the same file; open them
        exclusively (``"xb"``) unless :attr:`overwrite`, so that a file made
        in between is not replaced either.
        """
        return ()

    @classmethod
    def options_from_uri(cls, uri: str) -> dict[str, Any]:
        """Option values (as strings) named by ``uri``; override per plugin."""
        _scheme, rest, query = split_uri(uri)
        return {"path": rest, **query} if rest else dict(query)

    @classmethod
    def from_uri(cls, uri: str) -> Plugin:
        try:
            raw = cls.options_from_uri(uri)
        except ConfigError:
            raise
        except ValueError as err:
            raise ConfigError(f"{uri!r}: {err}") from None
        return cls.from_options(raw, path=uri)

    @classmethod
    def from_options(cls, raw: Mapping[str, Any], where: str | None = None, path: str | None = None) -> Plugin:
        """Validate ``raw`` against :attr:`OPTIONS` and build the plugin.

        ``where`` names the table in messages (e.g. ``sources[0]``);
        ``path`` is the config file or the URI. Unknown keys and bad values raise
        :class:`ConfigError` naming file, key and reason.
        """
        values: dict[str, Any] = {}
        for key, value in raw.items():
            opt = cls.OPTIONS.get(key)
            if opt is None:
                known = ", ".join(sorted(cls.OPTIONS)) or "none"
                raise ConfigError(
                    f"unknown option for {cls.plugin_name or cls.__name__} (known: {known})", path, f"{where}.{key}" if where else key
                )
            try:
                values[key] = opt.convert(value)
            except ValueError as err:
                raise ConfigError(str(err), path, f"{where}.{key}" if where else key) from None
        for key, opt in cls.OPTIONS.items():
            if key not in values:
                if opt.required:
                    raise ConfigError(f"required option is missing ({opt.help})", path, f"{where}.{key}" if where else key)
                values[key] = opt.default
        try:
            return cls(**values)
        except ConfigError as err:
            if err.path is not None or (path is None and where is None):
                raise
            named = f"{where}.{err.key}" if where and err.key else (err.key or where)
            raise ConfigError(err.reason, path, named) from None

    def stats(self) -> dict[str, Any]:
        """Counters for the status line and the ``status`` topic."""
        return {}

    @property
    def listens(self) -> list[str]:
        """The local addresses this plugin binds, as ``SCHEME://HOST:PORT`` (none for a plugin that only connects out).

        ``axisbridge serve`` names those bound to every interface when it starts (docs/security.md).
        """
        return []


class Source(Plugin):
    """A producer of frames.

    Implement :meth:`frames`: an async generator yielding
    :class:`~axisbridge.model.frame.Frame` objects until the source ends
    (a file played once) or the hub cancels it. Keep ``state`` current and
    count faults in ``counters`` (e.g. ``bad_packets``, ``skipped_bytes``);
    never raise for a bad packet: skip it, count it, go on. Raise
    :class:`~axisbridge.errors.AxisBridgeError` only for faults the user must fix.

    Every frame carries its stream's ``frame_time`` (seconds per frame, 0
    when unknown; the hub puts it in the ``skeleton/<actor>`` message) and
    ``epoch`` (increased at every break the source knows of); the pipeline
    takes the derivatives over the steps between frames' ``t`` and never
    across a break (docs/protocol.md "Breaks"). A frame whose ``frame_time``
    is 0 takes the source's ``frame_time`` as it is when the frame is handed
    over (so a source that only sets it on itself keeps working).
    """

    state: SourceState = SourceState.STARTING
    #: seconds per frame of this source's stream, when known (for frames that carry none)
    frame_time: float | None = None

    def __init__(self) -> None:
        self.state = SourceState.STARTING
        self.counters: dict[str, int] = {}

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    @abc.abstractmethod
    def frames(self) -> AsyncIterator[Frame]:
        """Yield frames; return when the source is exhausted.

        An :class:`~axisbridge.errors.AxisBridgeError` raised from here stops
        the source for good (state ``failed``: the user must fix something).
        Any other exception is a fault the hub survives: it calls
        :meth:`restart`, waits a capped, doubling back-off (state
        ``restarting``, ``restarts`` counted on the status topic) and calls
        :meth:`frames` again, which must then open afresh.
        """

    async def close(self) -> None:  # noqa: B027 - optional hook
        """Release sockets, files and threads. Called once, after the source ends, fails or is cancelled."""

    async def restart(self) -> None:
        """Release what :meth:`frames` opened before the hub calls it again after an unexpected fault; default :meth:`close`.

        Override to keep what lives as long as the source (an output file).
        """
        await self.close()

    def stats(self) -> dict[str, Any]:
        return {"state": self.state, **self.counters}

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None) -> None:
        await self.close()


@runtime_checkable
class Recalibrating(Protocol):
    """A source that can take a new calibration on request (``axisbridge serve`` on SIGUSR1: the sensor sources)."""

    def recalibrate(self) -> None:
        """Calibrate again at the next still T-pose; frames keep flowing meanwhile (call from the event loop's thread)."""


@runtime_checkable
class CalibrationGuided(Protocol):
    """A source whose calibration the person takes part in, step by step (the sensor sources): ``axisbridge serve``
    prints each step (an :class:`axisbridge.solver.guide.CalibrationEvent`) as it happens."""

    def on_calibration(self, listener: Callable[[Any], None]) -> None:
        """Call ``listener`` with every calibration step, from the event loop's thread."""


class Sink(Plugin):
    """A consumer of publications.

    The hub gives each sink its own bounded queue of ``queue_size``; when the
    sink falls behind, the oldest publications are dropped and counted, so a
    slow sink never delays the source or the other sinks. An exception from
    :meth:`publish` is logged and counted; the hub keeps feeding the sink,
    unless the sink has set :attr:`~Plugin.failed` (it can take no more).
    A sink that can never block may set :attr:`inline` and implement
    :meth:`publish_now` instead of queueing.
    """

    #: publications the hub may queue for this sink before it drops the oldest
    queue_size: int = 256
    #: True for a sink whose :meth:`publish_now` hands a publication over without ever
    #: waiting (a non-blocking socket send): the hub then calls it straight from its
    #: pipeline step, with no queue and no task switch; errors are counted as for publish()
    inline: bool = False

    async def start(self) -> None:  # noqa: B027 - optional hook
        """Open sockets / files. Errors here are the user's to fix and stop the hub."""

    @abc.abstractmethod
    async def publish(self, publication: Publication) -> None:
        """Deliver one publication (the messages of one source frame, or a status tick)."""

    def publish_now(self, publication: Publication) -> None:
        """Deliver one publication synchronously, never blocking (only used when :attr:`inline`)."""
        raise NotImplementedError(f"{type(self).__name__} sets inline but has no publish_now()")

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None) -> None:
        await self.stop()

    async def stop(self) -> None:  # noqa: B027 - optional hook
        """Flush and close. Called once at shutdown."""


SourceFactory = Callable[..., Source]
