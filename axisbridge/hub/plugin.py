"""The plugin API: abstract sources and sinks, and their typed options.

A source yields :class:`~axisbridge.hub.frame.Frame` objects from an async
iterator; a sink receives :class:`~axisbridge.hub.messages.Publication`
objects from its own bounded queue. Both are found by name through the
entry-point groups ``axisbridge.sources`` and ``axisbridge.sinks`` (see
:mod:`axisbridge.hub.registry`) and are built either from a URI
(``--source axis+tcp://127.0.0.1:7001?format=string``) or from a TOML table
(``[[sources]] type = "axis+tcp"``); both paths end in :meth:`Plugin.from_options`,
which validates every key against the plugin's :attr:`Plugin.OPTIONS`.

See docs/plugins.md for a worked example.
"""

from __future__ import annotations

import abc
import math
from collections.abc import AsyncIterator, Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar
from urllib.parse import parse_qsl, urlsplit

from axisbridge.errors import ConfigError

if TYPE_CHECKING:
    from axisbridge.hub.frame import Frame
    from axisbridge.hub.messages import Publication

__all__ = ["Option", "Plugin", "Source", "Sink", "SourceState", "split_uri"]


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


def split_uri(uri: str) -> tuple[str, str, dict[str, str]]:
    """Split ``scheme:rest?query`` into (scheme, rest without query, query dict).

    ``rest`` keeps a leading ``//`` when the URI has one. Repeated query keys
    keep the last value.
    """
    if ":" not in uri:
        raise ConfigError(f"{uri!r} is not a URI: expected SCHEME:... (e.g. replay:walk.bvh, zmq+tcp://127.0.0.1:7100)")
    scheme, rest = uri.split(":", 1)
    query: dict[str, str] = {}
    if "?" in rest:
        rest, qs = rest.split("?", 1)
        query = dict(parse_qsl(qs, keep_blank_values=True))
    return scheme.lower(), rest, query


def host_port(rest: str, uri: str, default_host: str = "127.0.0.1", default_port: int | None = None) -> tuple[str, int]:
    """Parse ``//HOST:PORT`` (the part after the scheme) into (host, port)."""
    parts = urlsplit("x:" + rest if rest.startswith("//") else "x://" + rest)
    try:
        port = parts.port
    except ValueError:
        raise ConfigError(f"{uri!r}: the port must be a number from 0 to 65535") from None
    host = parts.hostname or default_host
    if port is None:
        if default_port is None:
            raise ConfigError(f"{uri!r}: expected HOST:PORT")
        port = default_port
    if host == "*":
        host = "0.0.0.0"
    return host, port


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


class SourceState:
    """Names of source states reported on the status topic."""

    STARTING = "starting"
    CONNECTING = "connecting"
    WAITING = "waiting"  # bound / connected, no data yet
    STREAMING = "streaming"
    STALLED = "stalled"  # connected, but no frames for the source's idle limit
    RECONNECTING = "reconnecting"
    RESTARTING = "restarting"  # failed unexpectedly; the hub starts it again after a back-off
    FINISHED = "finished"
    FAILED = "failed"  # stopped by an error the user must fix (AxisBridgeError); not restarted


class Source(Plugin):
    """A producer of frames.

    Implement :meth:`frames`: an async generator yielding
    :class:`~axisbridge.hub.frame.Frame` objects until the source ends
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

    state: str = SourceState.STARTING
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

    async def stop(self) -> None:  # noqa: B027 - optional hook
        """Flush and close. Called once at shutdown."""


SourceFactory = Callable[..., Source]
