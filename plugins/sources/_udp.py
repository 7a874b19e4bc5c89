"""What the UDP sources share: the ``allow`` option (senders admitted, see :mod:`axisbridge.net.allow`)."""

from __future__ import annotations

from axisbridge.plugin.options import Option

__all__ = ["ALLOW_OPTION"]

ALLOW_OPTION = Option(
    list,
    [],
    "senders admitted: IP addresses and CIDR networks, IPv4 or IPv6 (e.g. 192.168.1.20,10.0.0.0/24); empty: anyone. "
    "Datagrams from others are counted (rejected_datagrams) and dropped undecoded",
)
