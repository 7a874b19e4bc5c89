"""Capture the vendor hub's own frames (SPEC section 7) and record them raw to MCAP.

``hub+udp://BIND:PORT?out=cap.mcap&allow=ADDR,...`` (default port 7009 on
every interface; ``allow`` admits only those senders, docs/security.md) and
``hub+usb:VID:PID?out=cap.mcap&endpoint=0x81&interface=0`` read frames in
the Perception Neuron v1 framing (0xFD ... CRC8 0xFE), and write each one to
the MCAP channel ``hub/raw`` (message encoding ``msgpack``; log time =
``stamp_ns``) as::

    {v: 1, seq, type, transaction, source, destination, payload: bin,
     crc, crc_ok, stamp_ns}

``crc_ok`` is null unless a ``crc8`` polynomial is given (the vendor's is
unknown, so by default the CRC byte is recorded, not enforced). The IMU
payload is not decoded, so these sources yield **no frames** (no pose is
claimed); they run until stopped and report their counters (frames per
type, framing errors, skipped bytes) on the status topic.
"""

from __future__ import annotations

import logging
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import IO, Any, ClassVar

import msgpack

from axisbridge.errors import AxisBridgeError, ConfigError
from axisbridge.hub.frame import Frame
from axisbridge.hub.plugin import Option, Source, SourceState, host_port, split_uri
from axisbridge.net.allow import SenderAllowList
from axisbridge.net.listen import bound_uri
from axisbridge.protocols.crc import make_crc8
from axisbridge.protocols.hub_frame import HubFrame, HubFrameDecoder
from axisbridge.sensors.transport import PacketTransport, UdpTransport
from axisbridge_plugins.sources._udp import ALLOW_OPTION
from axisbridge_plugins.sources._usb import USB_OPTIONS, UsbAddressed, int_option

__all__ = ["HubUdpCaptureSource", "HubUsbCaptureSource", "HubRawWriter", "RAW_TOPIC"]

log = logging.getLogger(__name__)

RAW_TOPIC = "hub/raw"
_FLUSH_EVERY_S = 1.0


class HubRawWriter:
    """Writes :class:`HubFrame` records to the ``hub/raw`` channel of an MCAP file.

    The file is flushed at least once a second, so a capture cut short stays
    readable up to its last complete chunk.
    """

    def __init__(self, path: str | Path, chunk_size: int = 64 * 1024) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        try:
            self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as err:
            raise ConfigError(f"cannot write {self.path}: {err.strerror or err}", key="out") from None
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="axisbridge hub capture")
        self._channel = self._writer.register_channel(topic=RAW_TOPIC, message_encoding="msgpack", schema_id=0, metadata={})
        self._seq = 0
        self._last_flush = time.monotonic()
        self.messages = 0

    def write(self, frame: HubFrame, stamp_ns: int) -> None:
        body = msgpack.packb({
            "v": 1, "seq": self._seq, "type": frame.type, "transaction": frame.transaction,
            "source": frame.source, "destination": frame.destination, "payload": frame.payload,
            "crc": frame.crc, "crc_ok": frame.crc_ok, "stamp_ns": stamp_ns,
        }, use_bin_type=True)
        self._writer.add_message(channel_id=self._channel, log_time=stamp_ns, data=body, publish_time=stamp_ns, sequence=self._seq)
        self._seq += 1
        self.messages += 1
        now = time.monotonic()
        if now - self._last_flush >= _FLUSH_EVERY_S:
            self._last_flush = now
            self._file.flush()

    def close(self) -> None:
        if self._file.closed:
            return
        try:
            self._writer.finish()
        finally:
            self._file.close()


class _HubCaptureSource(Source):
    """Common body: a byte transport, a :class:`HubFrameDecoder`, an optional MCAP writer."""

    #: True when each chunk ends on a frame boundary and is a datagram
    _datagrams: ClassVar[bool] = True

    def __init__(self, out: str = "", crc8: str = "") -> None:
        super().__init__()
        poly = int_option(crc8, "crc8", 0xFF)
        self.out = out
        self.decoder = HubFrameDecoder(crc_check=None if poly is None else make_crc8(poly), name=self.describe())
        self._transport: PacketTransport | None = None
        self._writer: HubRawWriter | None = None

    def describe(self) -> str:
        return type(self).__name__

    def _make_transport(self) -> PacketTransport:
        raise NotImplementedError

    async def frames(self) -> AsyncIterator[Frame]:
        if self.out and self._writer is None:
            self._writer = HubRawWriter(self.out)
        elif not self.out:
            log.info("%s: no out=PATH.mcap given; counting frames only", self.describe())
        self._transport = transport = self._make_transport()
        if isinstance(transport, UdpTransport):
            await transport.start()
        self.state = SourceState.WAITING
        decoder = self.decoder
        try:
            async for chunk in transport.chunks():
                stamp = time.time_ns()
                frames = decoder.feed_datagram(chunk) if self._datagrams else decoder.feed(chunk, final=True)
                if frames:
                    self.state = SourceState.STREAMING
                if self._writer is not None:
                    for f in frames:
                        self._writer.write(f, stamp)
        except AxisBridgeError:
            self.state = SourceState.FAILED
            raise
        self.state = SourceState.FINISHED
        return
        yield  # an async generator that never yields: no pose is claimed from vendor frames

    @property
    def address(self) -> tuple[str, int] | None:
        """The bound UDP address once started (None for USB)."""
        t = self._transport
        return t.address if isinstance(t, UdpTransport) else None

    async def close(self) -> None:
        if self._transport is not None:
            await self._transport.close()
        if self._writer is not None:
            self._writer.close()
        if self.state != SourceState.FAILED:
            self.state = SourceState.FINISHED

    def stats(self) -> dict[str, Any]:
        link = self._transport.counters if self._transport is not None else {}
        out: dict[str, Any] = {
            "state": self.state,
            "bytes": link.get("bytes", 0),
            "chunks": link.get("chunks", 0),
            "reconnects": link.get("reconnects", 0),
            **({"rejected_datagrams": link["rejected_datagrams"]} if "rejected_datagrams" in link else {}),
            **self.decoder.counters,
            "by_type": dict(self.decoder.by_type),
            "recorded": self._writer.messages if self._writer is not None else 0,
        }
        if self._transport is not None and self._transport.state in (SourceState.RECONNECTING, SourceState.CONNECTING):
            out["state"] = self._transport.state
        return out


_CAPTURE_OPTIONS: dict[str, Option] = {
        "out": Option(str, "", "MCAP file to record the raw frames to (empty: count only)"),
        "crc8": Option(str, "", "enforce this CRC-8 polynomial, e.g. 0x07 (default: record the CRC byte, do not check)"),
}


class HubUdpCaptureSource(_HubCaptureSource):
    """``hub+udp://BIND:PORT?out=PATH.mcap``: vendor hub frames over UDP (default port 7009)."""

    OPTIONS = {
        "host": Option(str, "0.0.0.0", "address to bind"),
        "port": Option(int, 7009, "UDP port to bind (0: any free port)", minimum=0, maximum=0xFFFF),
        "allow": ALLOW_OPTION,
        **_CAPTURE_OPTIONS,
    }
    _datagrams = True

    def __init__(self, host: str = "0.0.0.0", port: int = 7009, out: str = "", crc8: str = "", allow: list[str] | None = None) -> None:
        self.host, self.port = host, port
        self.allow = SenderAllowList.parse(allow or (), key="allow")
        super().__init__(out, crc8)

    @property
    def listens(self) -> list[str]:
        return [bound_uri("hub+udp", self.host, self.port)]

    def describe(self) -> str:
        return f"hub+udp://{self.host}:{self.port}"

    @classmethod
    def options_from_uri(cls, uri: str) -> dict[str, Any]:
        _scheme, rest, query = split_uri(uri)
        host, port = host_port(rest, uri, default_host="0.0.0.0", default_port=7009)
        return {"host": host, "port": port, **query}

    def _make_transport(self) -> PacketTransport:
        return UdpTransport(self.host, self.port, name=self.describe(), allow=self.allow)


class HubUsbCaptureSource(UsbAddressed, _HubCaptureSource):
    """``hub+usb:VID:PID?out=PATH.mcap``: vendor hub frames from a USB bulk IN endpoint."""

    USB_SCHEME = "hub+usb"
    OPTIONS = {
        **USB_OPTIONS,
        **_CAPTURE_OPTIONS,
    }
    _datagrams = False

    def __init__(self, vid: str, pid: str, endpoint: str = "", interface: int = 0, out: str = "", crc8: str = "",
                 backend: Any = None) -> None:
        self._set_usb(vid, pid, endpoint, interface, backend)
        super().__init__(out, crc8)

