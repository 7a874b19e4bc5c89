"""Sensor packet transports: real UDP on loopback, real pseudo-terminals, and pyusb through a backend double.

USB note: there is no USB hardware on the test machine, so the USB tests run
the real pyusb stack on top of ``tests/usb_double.py``, a fake
``usb.backend.IBackend`` serving one device with a bulk IN endpoint. That
backend is the only test double here; serial runs through real ptys and UDP
through real sockets.
"""

from __future__ import annotations

import asyncio
import os
import tty
from pathlib import Path

import numpy as np
import pytest
from _waiting import wait_until
from usb_double import BULK_IN, INTR_IN, FakeUsbBackend, FakeUsbDevice

from axisbridge.errors import ConfigError
from axisbridge.model.states import SourceState
from axisbridge.protocols.sensor_packet import MODULE_SEGMENTS, PacketDecoder, SensorPacket, SensorRecord, encode_packet
from axisbridge.sensors.transport import PacketTransport, SerialTransport, UdpTransport, UsbTransport
from axisbridge_simulator.sensors_wire import paced, send_serial, send_udp, send_udp_bytes

TIMEOUT = 15.0


def packet(seq: int, hub: int = 2) -> SensorPacket:
    rng = np.random.default_rng(seq)
    recs = [
        SensorRecord(m, rng.normal(0, 1, 3).astype(np.float32).astype(float), rng.normal(0, 1, 3).astype(np.float32).astype(float))
        for m in list(MODULE_SEGMENTS)[:6]
    ]
    return SensorPacket(1, hub, seq, seq * 8333, recs)


class Collector:
    """Runs ``transport.packets()`` in a task and keeps what arrives."""

    def __init__(self, transport: PacketTransport) -> None:
        self.transport = transport
        self.got: list[SensorPacket] = []
        self.task = asyncio.get_running_loop().create_task(self._run())

    async def _run(self) -> None:
        async for p in self.transport.packets():
            self.got.append(p)

    @property
    def seqs(self) -> list[int]:
        return [p.sequence for p in self.got]

    async def close(self) -> None:
        await self.transport.close()
        await asyncio.wait_for(self.task, TIMEOUT)


# -- UDP ---------------------------------------------------------------------


async def test_udp_transport_receives_paced_packets_and_counts_damage() -> None:
    t = UdpTransport("127.0.0.1", 0)
    await t.start()
    host, port = t.address
    assert port != 0 and t.state == SourceState.WAITING
    c = Collector(t)
    sent = [packet(i) for i in range(24)]
    n = await send_udp(sent, host, port, rate_hz=400.0)
    assert n == 24
    await wait_until(lambda: len(c.got) == 24, "24 packets")
    assert c.got == sent
    assert t.state == SourceState.STREAMING

    # two packets in one datagram, a garbage datagram, a gap in the sequence
    two = encode_packet(packet(24)) + encode_packet(packet(25))
    await send_udp_bytes([two, b"\x07garbage\x00\x03\x11", encode_packet(packet(30))], host, port, rate_hz=400.0)
    await wait_until(lambda: len(c.got) == 27, "27 packets")
    assert c.seqs[-3:] == [24, 25, 30]
    counters = t.counters
    assert counters["lost_packets"] == 4  # 26..29
    assert counters["framing_errors"] + counters["crc_errors"] + counters["bad_packets"] == 2
    assert counters["chunks"] == 27 and counters["packets"] == 27
    await c.close()
    assert t.state == SourceState.FINISHED


async def test_udp_bind_failure_is_a_config_error() -> None:
    first = UdpTransport("127.0.0.1", 0)
    await first.start()
    try:
        clash = UdpTransport("127.0.0.1", first.address[1])
        with pytest.raises(ConfigError, match="cannot bind UDP"):
            await clash.start()
    finally:
        await first.close()


async def test_paced_uses_absolute_deadlines() -> None:
    loop = asyncio.get_running_loop()
    stamps: list[float] = []
    t0 = loop.time()
    async for _ in paced(range(30), rate_hz=200.0):
        stamps.append(loop.time() - t0)
    # item i is never early; lateness does not accumulate
    assert all(s >= i / 200.0 - 1e-3 for i, s in enumerate(stamps))
    assert stamps[-1] < 29 / 200.0 + 0.5
    got = [x async for x in paced(range(1000), rate_hz=1000.0, duration=0.02)]
    assert got == list(range(20))


# -- serial through real pseudo-terminals ------------------------------------


class FakePlug:
    """A serial 'device' at a stable path: a symlink to a real pty slave that can vanish and return."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self.master = self.slave = -1

    def plug(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.link.symlink_to(os.ttyname(self.slave))

    def unplug(self) -> None:
        self.link.unlink()
        os.close(self.master)
        os.close(self.slave)
        self.master = self.slave = -1

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self.master, view)
            view = view[n:]


def split_randomly(data: bytes, seed: int) -> list[bytes]:
    rng = np.random.default_rng(seed)
    cuts = sorted(set(rng.integers(1, len(data), 8).tolist()))
    return [data[a:b] for a, b in zip([0, *cuts], [*cuts, len(data)])]


async def test_serial_transport_over_pty_survives_unplug_and_replug(tmp_path: Path) -> None:
    dev = FakePlug(tmp_path / "ttyHUB0")
    dev.plug()
    t = SerialTransport(str(dev.link), 115200, max_backoff=0.2)
    c = Collector(t)
    try:
        await wait_until(lambda: t.state == SourceState.WAITING, "the port to open")
        stream = b"".join(encode_packet(packet(i)) for i in range(10))
        for piece in split_randomly(stream, 1):
            dev.write(piece)
            await asyncio.sleep(0.002)
        await wait_until(lambda: len(c.got) == 10, "10 packets")
        assert c.seqs == list(range(10)) and t.state == SourceState.STREAMING

        # unplug: the path disappears and the pty dies under the open port
        dev.write(encode_packet(packet(10))[:30])  # a packet cut off by the unplug
        await asyncio.sleep(0.05)
        dev.unplug()
        await wait_until(lambda: t.state == SourceState.RECONNECTING, "state reconnecting")
        await wait_until(lambda: t.counters.get("open_failures", 0) >= 2, "open retries while unplugged")
        assert t.counters["disconnects"] == 1

        # replug: a new pty behind the same path
        dev.plug()
        await wait_until(lambda: t.counters["reconnects"] == 1 and t.state == SourceState.WAITING, "the reconnect")
        dev.write(b"".join(encode_packet(packet(i)) for i in range(11, 16)))
        await wait_until(lambda: len(c.got) == 15, "15 packets")
        assert c.seqs == list(range(10)) + list(range(11, 16))
        assert t.counters["crc_errors"] + t.counters["framing_errors"] == 0  # the cut packet was dropped on reconnect
    finally:
        await c.close()
        if dev.master >= 0:
            dev.unplug()
    assert t.state == SourceState.FINISHED


async def test_serial_transport_waits_for_a_missing_device(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr("axisbridge.sensors.transport.OPEN_WARNING_INTERVAL_S", 0.0)  # 10 s in use
    dev = FakePlug(tmp_path / "later")
    t = SerialTransport(str(dev.link), 115200, max_backoff=0.1)
    c = Collector(t)
    try:
        await wait_until(lambda: t.counters.get("open_failures", 0) >= 2, "open retries")
        assert t.state == SourceState.CONNECTING
        # a mistyped path is not silent: the warning comes back while the device stays away
        warnings = [r.getMessage() for r in caplog.records if "open the device" in r.getMessage()]
        assert "cannot open the device" in warnings[0] and "still cannot open the device" in warnings[1], warnings
        dev.plug()
        await wait_until(lambda: t.state == SourceState.WAITING, "the port to open")
        dev.write(encode_packet(packet(1)))
        await wait_until(lambda: len(c.got) == 1, "a packet")
        assert t.counters["reconnects"] == 0
    finally:
        await c.close()
        dev.unplug()


@pytest.mark.parametrize("kind", ["regular file", "folder", "character device that is no terminal"])
async def test_a_path_that_is_no_serial_device_is_an_error_not_a_wait(tmp_path: Path, kind: str) -> None:
    path = tmp_path / "notes"
    if kind == "folder":
        path.mkdir()
    elif kind == "regular file":
        path.write_text("not a tty")
    else:
        path = Path(os.devnull)

    async def read() -> None:
        async for _ in SerialTransport(str(path), 115200, max_backoff=0.1).packets():
            pass

    with pytest.raises(ConfigError, match=f"is not a serial device \\(a {kind}\\)"):
        await asyncio.wait_for(read(), TIMEOUT)  # not retried for ever


async def test_simulator_writes_to_a_serial_device(tmp_path: Path) -> None:
    """sensors_wire.send_serial opens the pty slave with pyserial; we read the master end."""
    dev = FakePlug(tmp_path / "ttySIM")
    dev.plug()
    loop = asyncio.get_running_loop()
    decoder = PacketDecoder()
    got: list[SensorPacket] = []
    loop.add_reader(dev.master, lambda: got.extend(decoder.feed(os.read(dev.master, 65536))))
    try:
        n = await send_serial([packet(i) for i in range(12)], str(dev.link), 921600, rate_hz=300.0)
        assert n == 12
        await wait_until(lambda: len(got) == 12, "12 packets at the master")
        assert [p.sequence for p in got] == list(range(12))
    finally:
        loop.remove_reader(dev.master)
        dev.unplug()


# -- USB through the pyusb backend double ------------------------------------


def usb_chunks(data: bytes, size: int = 64) -> list[bytes]:
    """Split like a full-speed bulk endpoint would (64-byte packets)."""
    return [data[i : i + size] for i in range(0, len(data), size)]


async def test_usb_transport_reads_bulk_in_and_reconnects() -> None:
    fake = FakeUsbDevice()
    t = UsbTransport(fake.vid, fake.pid, backend=FakeUsbBackend(fake), timeout_ms=20, max_backoff=0.1)
    c = Collector(t)
    try:
        await wait_until(lambda: t.state == SourceState.WAITING, "the device to open")
        assert t._ep_address == BULK_IN  # found the bulk IN endpoint, not the interrupt one
        assert fake.claimed == {0}
        for chunk in usb_chunks(b"".join(encode_packet(packet(i)) for i in range(8))):
            fake.send(chunk)
        await wait_until(lambda: len(c.got) == 8, "8 packets")
        assert c.seqs == list(range(8))

        fake.unplug()
        await wait_until(lambda: t.state == SourceState.RECONNECTING, "state reconnecting")
        await wait_until(lambda: t.counters.get("open_failures", 0) >= 1, "re-find attempts")
        fake.plug()
        await wait_until(lambda: t.counters["reconnects"] == 1, "the reconnect")
        assert fake.opens == 2
        for chunk in usb_chunks(b"".join(encode_packet(packet(i)) for i in range(8, 12)), 512):
            fake.send(chunk)
        await wait_until(lambda: len(c.got) == 12, "12 packets")
        assert c.seqs == list(range(12))
        assert t.counters["disconnects"] == 1
    finally:
        await c.close()
    assert t.state == SourceState.FINISHED


async def test_usb_transport_refuses_a_non_bulk_endpoint() -> None:
    fake = FakeUsbDevice()
    t = UsbTransport(fake.vid, fake.pid, endpoint=INTR_IN, backend=FakeUsbBackend(fake), timeout_ms=20)
    with pytest.raises(ConfigError, match="no bulk IN endpoint 0x83"):
        async for _ in t.packets():
            pass
    assert t.state == SourceState.FAILED
    await t.close()


def test_transport_arguments_are_checked() -> None:
    with pytest.raises(ConfigError, match="vid"):
        UsbTransport(0x10000, 1)
    with pytest.raises(ConfigError, match="baudrate"):
        SerialTransport("/dev/null", 0)
    with pytest.raises(ConfigError, match="port"):
        UdpTransport("127.0.0.1", 70000)
