"""TCP keepalive on a connected client socket, so the kernel notices a half-open link.

With keepalive on, a connection that carries nothing for ``idle`` seconds is
probed every ``interval`` seconds, and after ``count`` unanswered probes the
kernel resets it: a read then fails instead of waiting for ever. Where the
platform lacks the per-socket timings (TCP_KEEPIDLE / TCP_KEEPINTVL /
TCP_KEEPCNT; macOS names the first TCP_KEEPALIVE) the system's defaults apply.
"""

from __future__ import annotations

import logging
import math
import socket

__all__ = ["enable_keepalive"]

log = logging.getLogger(__name__)


def enable_keepalive(sock: socket.socket, idle: float, interval: float = 1.0, count: int = 3) -> list[str]:
    """Turn keepalive on for ``sock``: probes after ``idle`` s of silence, every ``interval`` s, ``count`` of them.

    Seconds are rounded up to whole seconds (at least 1), as the socket options take them.
    Returns the names of the options set; an option the platform refuses is logged and skipped.
    """
    done: list[str] = []
    idle_option = getattr(socket, "TCP_KEEPIDLE", None) or getattr(socket, "TCP_KEEPALIVE", None)
    wanted: list[tuple[str, int, int, int]] = [("SO_KEEPALIVE", socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)]
    if idle_option is not None:
        wanted.append(("TCP_KEEPIDLE", socket.IPPROTO_TCP, idle_option, max(1, math.ceil(idle))))
    if hasattr(socket, "TCP_KEEPINTVL"):
        wanted.append(("TCP_KEEPINTVL", socket.IPPROTO_TCP, socket.TCP_KEEPINTVL, max(1, math.ceil(interval))))
    if hasattr(socket, "TCP_KEEPCNT"):
        wanted.append(("TCP_KEEPCNT", socket.IPPROTO_TCP, socket.TCP_KEEPCNT, max(1, int(count))))
    for name, level, option, value in wanted:
        try:
            sock.setsockopt(level, option, value)
        except OSError as err:
            log.debug("keepalive: %s=%d refused: %s", name, value, err)
            continue
        done.append(name)
    return done
