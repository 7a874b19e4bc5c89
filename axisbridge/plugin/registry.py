"""Find source and sink plugins through their entry points, lazily.

Built-in and third-party plugins register the same way, in the entry-point
groups ``axisbridge.sources`` and ``axisbridge.sinks``. Listing the names
reads only package metadata; :func:`load_plugin` imports the one module that
holds the named plugin and nothing else, so a broken or heavy plugin costs
nothing until it is asked for.

A URI names its plugin by its scheme: ``osc://127.0.0.1:39539`` -> ``osc``,
``record:out.mcap`` -> ``record``, ``zmq+tcp://127.0.0.1:7100`` -> ``zmq+tcp``,
``usb:0x1234:0x5678`` -> ``usb``.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from importlib.metadata import EntryPoint, entry_points
from typing import Any, Literal, cast, overload

from axisbridge.errors import ConfigError, PluginError, UnknownPluginError
from axisbridge.plugin.base import Plugin, Sink, Source
from axisbridge.plugin.uri import split_uri

__all__ = [
    "GROUPS",
    "Kind",
    "available",
    "load_plugin",
    "load_source",
    "load_sink",
    "plugin_name_of",
    "source_from_uri",
    "sink_from_uri",
    "from_table",
]

log = logging.getLogger(__name__)

Kind = Literal["source", "sink"]

#: entry-point group per plugin kind
GROUPS: dict[str, str] = {"source": "axisbridge.sources", "sink": "axisbridge.sinks"}
_BASES: dict[str, type[Plugin]] = {"source": Source, "sink": Sink}


def _group(kind: str) -> str:
    try:
        return GROUPS[kind]
    except KeyError:
        raise ValueError(f"plugin kind must be 'source' or 'sink', got {kind!r}") from None


def _entry_points(kind: str) -> dict[str, EntryPoint]:
    """Name -> entry point for ``kind``; the first registration of a name wins.

    Not cached: plugins installed (or put on ``sys.path``) while the program
    runs are found on the next call. Reading metadata imports no plugin.
    """
    found: dict[str, EntryPoint] = {}
    for ep in entry_points(group=_group(kind)):
        if ep.name in found:
            if found[ep.name].value != ep.value:
                log.warning(
                    "%s plugin %r is registered twice (%s and %s); using %s",
                    kind,
                    ep.name,
                    found[ep.name].value,
                    ep.value,
                    found[ep.name].value,
                )
            continue
        found[ep.name] = ep
    return found


def available(kind: Kind) -> list[str]:
    """Sorted names of the installed plugins of ``kind`` (nothing is imported)."""
    return sorted(_entry_points(kind))


_loaded: dict[tuple[str, str, str], type[Plugin]] = {}


@overload
def load_plugin(kind: Literal["source"], name: str) -> type[Source]: ...
@overload
def load_plugin(kind: Literal["sink"], name: str) -> type[Sink]: ...
@overload
def load_plugin(kind: str, name: str) -> type[Plugin]: ...


def load_plugin(kind: str, name: str) -> type[Plugin]:
    """Import and return the plugin class registered as ``name`` (``kind`` 'source' or 'sink').

    Sets ``plugin_name`` on the class. Raises :class:`PluginError` naming the
    known plugins when ``name`` is unknown, or saying why it cannot be loaded.
    """
    eps = _entry_points(kind)
    ep = eps.get(name)
    if ep is None:
        known = ", ".join(sorted(eps)) or "none installed"
        raise UnknownPluginError(f"unknown {kind} {name!r} (known {kind}s: {known})")
    key = (kind, name, ep.value)
    cls = _loaded.get(key)
    if cls is not None:
        return cls
    try:
        obj = ep.load()
    except ImportError as err:
        raise PluginError(f"{kind} plugin {name!r} ({ep.value}) cannot be imported: {err}") from err
    except AttributeError as err:
        raise PluginError(f"{kind} plugin {name!r} ({ep.value}) does not exist: {err}") from err
    base = _BASES[kind]
    if not (isinstance(obj, type) and issubclass(obj, base)):
        raise PluginError(f"{kind} plugin {name!r} ({ep.value}) is not a subclass of axisbridge.plugin.base.{base.__name__}")
    # Set on the class itself so the name never leaks to a subclass or base registered under another name.
    obj.plugin_name = name
    _loaded[key] = obj
    return obj


def load_source(name: str) -> type[Source]:
    return load_plugin("source", name)


def load_sink(name: str) -> type[Sink]:
    return load_plugin("sink", name)


def plugin_name_of(uri: str) -> str:
    """The plugin name a URI asks for: its scheme, lower case (``osc://h:p`` -> ``osc``)."""
    scheme, _rest, _query = split_uri(uri)
    if not scheme:
        raise ConfigError(f"{uri!r} has no scheme: expected NAME:... (e.g. replay:walk.bvh)")
    return scheme


def _from_uri(kind: str, uri: str) -> Plugin:
    cls = load_plugin(kind, plugin_name_of(uri))
    return cls.from_uri(uri)


def source_from_uri(uri: str) -> Source:
    """Build the source a URI names, e.g. ``replay:walk.bvh?loop=1``."""
    return cast(Source, _from_uri("source", uri))


def sink_from_uri(uri: str) -> Sink:
    """Build the sink a URI names, e.g. ``osc://127.0.0.1:39539?profile=vmc``."""
    return cast(Sink, _from_uri("sink", uri))


def from_table(kind: Kind, table: Mapping[str, Any], where: str, path: str | None = None) -> Plugin:
    """Build a plugin from one TOML table: ``type`` names the plugin, the other keys are its options.

    ``where`` names the table in messages (``sinks[1]``), ``path`` the file.
    A ``name`` key that the plugin does not declare as an option sets the
    display name used on the status topic.
    """
    if not isinstance(table, Mapping):
        raise ConfigError(f"expected a table, got {type(table).__name__}", path, where)
    options = dict(table)
    name = options.pop("type", None)
    if name is None:
        raise ConfigError(
            f"required key is missing: the {kind} plugin name (known: {', '.join(available(kind)) or 'none'})", path, f"{where}.type"
        )
    if not isinstance(name, str):
        raise ConfigError(f"expected a string, got {name!r}", path, f"{where}.type")
    try:
        cls = load_plugin(kind, name)
    except PluginError as err:
        raise ConfigError(str(err), path, f"{where}.type") from None
    display = None
    if "name" in options and "name" not in cls.OPTIONS:
        display = options.pop("name")
        if not isinstance(display, str) or not display:
            raise ConfigError(f"expected a non-empty string, got {display!r}", path, f"{where}.name")
    plugin = cls.from_options(options, where=where, path=path)
    if display is not None:
        plugin.name = display
    return plugin
