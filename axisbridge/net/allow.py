"""The sender allow-list of a UDP source: IP addresses and CIDR networks, IPv4 and IPv6.

``SenderAllowList.parse(["192.168.1.20", "10.0.0.0/24", "fd00::/8"])``; an
empty list admits every sender. :meth:`SenderAllowList.admits` takes the
host of a datagram's source address as asyncio reports it (``"10.0.0.7"``,
``"fe80::1%eth0"``); an IPv4 sender seen through a dual-stack IPv6 socket
(``::ffff:10.0.0.7``) is checked as its IPv4 address.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Iterable

from axisbridge.errors import ConfigError

__all__ = ["SenderAllowList"]

_Network = ipaddress.IPv4Network | ipaddress.IPv6Network

_CACHE_SIZE = 256
"""Verdicts kept per list, by host string; a flood of distinct (spoofed) senders clears it rather than growing it."""


class SenderAllowList:
    """IP networks whose datagrams a source accepts; a single address is a /32 (or /128) network."""

    def __init__(self, networks: Iterable[_Network] = ()) -> None:
        self.networks: tuple[_Network, ...] = tuple(networks)
        self._verdicts: dict[str, bool] = {}

    @classmethod
    def parse(cls, entries: Iterable[str], key: str = "allow") -> SenderAllowList:
        """Networks from ``entries`` (``"192.168.1.20"``, ``"10.0.0.0/24"``, ``"fe80::/10"``).

        A bad entry raises :class:`ConfigError` naming ``key``, the entry and why
        (a network with host bits set, ``10.0.0.5/24``, is refused: say ``10.0.0.0/24``).
        """
        networks: list[_Network] = []
        for raw in entries:
            text = str(raw).strip()
            if not text:
                continue
            try:
                networks.append(ipaddress.ip_network(text, strict=True))
            except ValueError as err:
                if "host bits set" in str(err):
                    net = ipaddress.ip_network(text, strict=False)
                    raise ConfigError(f"{text!r} has host bits set: the network is {net}", key=key) from None
                raise ConfigError(f"{text!r} is not an IP address or network (e.g. 192.168.1.20, 10.0.0.0/24, fd00::/8)", key=key) from None
        return cls(networks)

    def __bool__(self) -> bool:
        """True when the list restricts senders (an empty list admits everyone)."""
        return bool(self.networks)

    def __str__(self) -> str:
        return ",".join(str(n) for n in self.networks) or "any sender"

    def admits(self, host: str) -> bool:
        """Whether a datagram from ``host`` (its source IP, as text) is accepted."""
        if not self.networks:
            return True
        verdict = self._verdicts.get(host)
        if verdict is None:
            verdict = self._check(host)
            if len(self._verdicts) >= _CACHE_SIZE:
                self._verdicts.clear()
            self._verdicts[host] = verdict
        return verdict

    def _check(self, host: str) -> bool:
        try:
            address: ipaddress.IPv4Address | ipaddress.IPv6Address = ipaddress.ip_address(host)
        except ValueError:
            return False
        if isinstance(address, ipaddress.IPv6Address):
            mapped = address.ipv4_mapped
            if mapped is not None:
                address = mapped
            elif address.scope_id is not None:
                address = ipaddress.IPv6Address(host.split("%", 1)[0])
        return any(address in net for net in self.networks)
