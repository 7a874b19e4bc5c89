"""Send sensor packets the way a hub would: over UDP or a serial port, paced at 120 Hz.

The packet *content* (virtual sensors from a take, with noise) comes from
elsewhere; these helpers take any iterable of
:class:`~axisbridge.protocols.sensor_packet.SensorPacket` (or of ready
bytes) and put them on the wire on absolute deadlines ``t0 + i / rate_hz``,
so timing errors never accumulate. A sender that falls more than
``max_lag`` seconds behind (a stalled machine) restarts its schedule
instead of bursting to catch up.

    await send_udp(packets, "127.0.0.1", 7010)
    await send_serial(packets, "/dev/pts/5", 921600)
"""

from __future__ import annotations

import asyncio
import logging
import socket
from collections.abc import AsyncIterator, Iterable
from typing import Any, TypeVar

from axisbridge.errors import ConfigError
from axisbridge.protocols.sensor_packet import RATE_HZ, SensorPacket, encode_packet

__all__ = ["paced", "send_udp", "send_udp_bytes", "send_serial", "send_serial_bytes"]

log = logging.getLogger(__name__)

T = TypeVar("T")


async def paced(items: Iterable[T], rate_hz: float = RATE_HZ, duration: float | None = None, max_lag: float = 0.5) -> AsyncIterator[T]:
    """Yield ``items`` on absolute deadlines ``t0 + i / rate_hz`` (loop clock, seconds).

    Stops after ``duration`` seconds when given. Falling more than
    ``max_lag`` s behind restarts the schedule at the current item.
    """
    if rate_hz <= 0:
        raise ConfigError(f"rate must be positive, got {rate_hz}", key="rate_hz")
    loop = asyncio.get_running_loop()
    dt = 1.0 / rate_hz
    start = t0 = loop.time()
    base = 0
    for i, item in enumerate(items):
        deadline = t0 + (i - base) * dt
        if duration is not None and deadline - start >= duration - 1e-9:
            return
        now = loop.time()
        if now < deadline:
            await asyncio.sleep(deadline - now)
        elif now - deadline > max_lag:
            log.warning("sender fell %.3f s behind; restarting its schedule", now - deadline)
            t0, base = now, i
        yield item


def _frames(packets: Iterable[SensorPacket | bytes]) -> Iterable[bytes]:
    for p in packets:
        yield p if isinstance(p, (bytes, bytearray)) else encode_packet(p)


async def send_udp_bytes(datagrams: Iterable[bytes], host: str, port: int, rate_hz: float = RATE_HZ, duration: float | None = None) -> int:
    """Send each item as one UDP datagram to ``host:port``, paced; returns the count sent."""
    loop = asyncio.get_running_loop()
    try:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        transport, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol, remote_addr=(host, port), family=family)
    except OSError as err:
        raise ConfigError(f"cannot send UDP to {host}:{port}: {err.strerror or err}", key="udp") from None
    n = 0
    try:
        async for data in paced(datagrams, rate_hz, duration):
            transport.sendto(bytes(data))
            n += 1
    finally:
        transport.close()
    return n


async def send_udp(
    packets: Iterable[SensorPacket | bytes], host: str, port: int, rate_hz: float = RATE_HZ, duration: float | None = None
) -> int:
    """Send sensor packets, one framed packet per datagram, paced at ``rate_hz``."""
    return await send_udp_bytes(_frames(packets), host, port, rate_hz, duration)


async def send_serial_bytes(
    chunks: Iterable[bytes], device: str, baudrate: int = 921600, rate_hz: float = RATE_HZ, duration: float | None = None, port: Any = None
) -> int:
    """Write each chunk to the serial ``device`` (pyserial), paced; returns the count written.

    ``port`` may be an already open ``serial.Serial`` (then it is not closed).
    """
    import serial

    own = port is None
    if own:
        try:
            port = serial.Serial(device, baudrate, write_timeout=2.0)
        except serial.SerialException as err:
            raise ConfigError(f"cannot open serial device {device}: {err}", key="device") from None
    n = 0
    try:
        async for data in paced(chunks, rate_hz, duration):
            await asyncio.to_thread(port.write, bytes(data))
            n += 1
    finally:
        if own:
            port.close()
    return n


async def send_serial(
    packets: Iterable[SensorPacket | bytes], device: str, baudrate: int = 921600, rate_hz: float = RATE_HZ, duration: float | None = None
) -> int:
    """Write framed sensor packets to a serial device, paced at ``rate_hz``."""
    return await send_serial_bytes(_frames(packets), device, baudrate, rate_hz, duration)
