"""Source and sink URIs: ``scheme:rest?query`` and ``//HOST:PORT``."""

from __future__ import annotations

from urllib.parse import parse_qsl, urlsplit

from axisbridge.errors import ConfigError

__all__ = ["split_uri", "host_port"]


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
