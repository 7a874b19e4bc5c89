"""Whether an address a plugin binds is every interface (``0.0.0.0``, ``::``, ``*``)."""

from __future__ import annotations

import ipaddress
from urllib.parse import urlsplit

__all__ = ["bound_uri", "is_every_interface", "on_every_interface"]


def is_every_interface(host: str) -> bool:
    """True for the wildcard hosts that bind all interfaces: ``""``, ``*``, ``0.0.0.0``, ``::`` (brackets allowed)."""
    h = host.strip().strip("[]")
    if h in ("", "*"):
        return True
    try:
        return ipaddress.ip_address(h.split("%", 1)[0]).is_unspecified
    except ValueError:
        return False


def on_every_interface(uris: list[str]) -> list[str]:
    """The ones of ``uris`` (``SCHEME://HOST:PORT``) whose host is every interface."""
    out = []
    for uri in uris:
        rest = uri.split("://", 1)[1] if "://" in uri else uri
        netloc = rest.split("/", 1)[0].split("?", 1)[0]
        if is_every_interface(urlsplit("//" + netloc).hostname or ""):
            out.append(uri)
    return out


def bound_uri(scheme: str, host: str, port: int) -> str:
    """``SCHEME://HOST:PORT``, an IPv6 host in brackets."""
    return f"{scheme}://[{host}]:{port}" if ":" in host else f"{scheme}://{host}:{port}"
