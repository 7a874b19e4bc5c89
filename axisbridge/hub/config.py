"""TOML configuration of the hub.

A config file holds ``[[sources]]`` and ``[[sinks]]`` tables, each with
``type`` (the plugin name) and that plugin's options, plus an optional
``[hub]`` table::

    [hub]
    status_interval = 1.0     # seconds between status messages, (0, 1]
    calc_bones = "body"       # calc from BVH for the 21 body segments only (default "all")

    [[sources]]
    type = "replay"
    path = "@demo"            # "@demo" = the bundled demo take
    loop = true

    [[sinks]]
    type = "zmq+tcp"
    host = "127.0.0.1"
    port = 7100

Everything is validated at start: a TOML syntax error gives the file and
line, an unknown key or a bad value the file, the key and the reason
(``configs/x.toml: sinks[1].port: expected an integer, got 'abc'``).
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

from axisbridge.data import DEMO_PATH_TOKEN, resolve_demo_token
from axisbridge.errors import ConfigError
from axisbridge.plugin.base import Sink, Source
from axisbridge.plugin.options import Option
from axisbridge.plugin.registry import from_table

__all__ = ["HubConfig", "HUB_OPTIONS", "DEMO_PATH_TOKEN", "read_config", "parse_config", "build_config", "load_config"]


HUB_OPTIONS: dict[str, Option] = {
    "status_interval": Option(float, 1.0, "seconds between status publications (at most 1)", minimum=0.01),
    "skeleton_interval": Option(float, 1.0, "longest gap in seconds between two skeleton/<actor> messages (at most 1)", minimum=0.01),
    "drain_timeout": Option(float, 2.0, "seconds a stopping hub waits for sinks to empty their queues", minimum=0.0),
    "status_line": Option(bool, True, "show the one-line live status on a terminal"),
    "calc_bones": Option(
        str,
        "all",
        "calc computed from BVH frames: 'all' (the skeleton's bones; 59 with fingers for "
        "Axis Neuron) or 'body' (the 21 body segments: half the work)",
        choices=("all", "body"),
    ),
    "max_actors": Option(
        int, 32, "distinct actors each source may bring; frames of further ones are dropped and counted", minimum=1, maximum=4096
    ),
    "profile": Option(
        bool, False, "time every frame's stages through the hub: status gets 'profile', the command prints a stage table at exit"
    ),
}
_MAXIMA = {"status_interval": 1.0, "skeleton_interval": 1.0}
_TOP_KEYS = ("hub", "sources", "sinks")


@dataclass
class HubConfig:
    """A validated configuration: built plugins and hub options.

    ``sources`` / ``sinks`` are None when the file has no such tables (the
    caller then uses the embedded default or the command-line URIs).
    """

    sources: list[Source] | None
    sinks: list[Sink] | None
    hub: dict[str, Any] = field(default_factory=lambda: {k: o.default for k, o in HUB_OPTIONS.items()})
    path: str | None = None


_LINE_RE = re.compile(r"\(at line (\d+), column (\d+)\)")


def read_config(path: str | PathLike[str]) -> dict[str, Any]:
    """Parse a TOML file; syntax errors become :class:`ConfigError` with file and line."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError("no such config file", str(p)) from None
    except OSError as err:
        raise ConfigError(f"cannot read: {err.strerror or err}", str(p)) from None
    return parse_config(data.decode("utf-8-sig", errors="replace"), str(p))  # a BOM (Windows editors) is not TOML


def parse_config(text: str, path: str = "<config>") -> dict[str, Any]:
    """Parse TOML text (``path`` names it in messages)."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        msg = str(err)
        m = _LINE_RE.search(msg)
        if m:
            reason = _LINE_RE.sub("", msg).strip()
            raise ConfigError(f"TOML syntax error: {reason} (column {m.group(2)})", f"{path}:{m.group(1)}") from None
        raise ConfigError(f"TOML syntax error: {msg}", path) from None


def _resolve_tokens(table: Mapping[str, Any]) -> dict[str, Any]:
    return {k: resolve_demo_token(v) for k, v in table.items()}


def _tables(data: Mapping[str, Any], key: str, path: str) -> list[Mapping[str, Any]] | None:
    if key not in data:
        return None
    value = data[key]
    if not isinstance(value, list) or not all(isinstance(t, Mapping) for t in value):
        raise ConfigError(f"expected an array of tables ([[{key}]] with type = ...), got {type(value).__name__}", path, key)
    return value


def build_config(data: Mapping[str, Any], path: str = "<config>") -> HubConfig:
    """Validate parsed TOML and build every plugin it names."""
    for key in data:
        if key not in _TOP_KEYS:
            raise ConfigError(f"unknown key (known: {', '.join(_TOP_KEYS)})", path, key)
    hub: dict[str, Any] = {k: o.default for k, o in HUB_OPTIONS.items()}
    hub_table = data.get("hub", {})
    if not isinstance(hub_table, Mapping):
        raise ConfigError(f"expected a table ([hub]), got {type(hub_table).__name__}", path, "hub")
    for key, value in hub_table.items():
        opt = HUB_OPTIONS.get(key)
        if opt is None:
            raise ConfigError(f"unknown hub option (known: {', '.join(HUB_OPTIONS)})", path, f"hub.{key}")
        try:
            v = opt.convert(value)
        except ValueError as err:
            raise ConfigError(str(err), path, f"hub.{key}") from None
        if key in _MAXIMA and v > _MAXIMA[key]:
            raise ConfigError(f"must be at most {_MAXIMA[key]}, got {v!r}", path, f"hub.{key}")
        hub[key] = v
    sources: list[Source] | None = None
    sinks: list[Sink] | None = None
    src_tables = _tables(data, "sources", path)
    if src_tables is not None:
        sources = [from_table("source", _resolve_tokens(t), f"sources[{i}]", path) for i, t in enumerate(src_tables)]  # type: ignore[misc]
        if not sources:
            raise ConfigError("empty: give at least one [[sources]] table or leave the key out", path, "sources")
    sink_tables = _tables(data, "sinks", path)
    if sink_tables is not None:
        sinks = [from_table("sink", _resolve_tokens(t), f"sinks[{i}]", path) for i, t in enumerate(sink_tables)]  # type: ignore[misc]
    return HubConfig(sources, sinks, hub, path)


def load_config(path: str | PathLike[str]) -> HubConfig:
    """Read, validate and build a config file."""
    return build_config(read_config(path), str(path))
