"""Capture the suit's own frames (the vendor framing, SPEC section 7) and record them raw to MCAP.

``hub+udp://BIND:PORT?out=cap.mcap&allow=ADDR,...`` (default port 7009 on
every interface; ``allow`` admits only those senders, docs/security.md) and
``hub+usb:VID:PID?out=cap.mcap&endpoint=0x81&interface=0`` read frames in
the Perception Neuron v1 suit framing (0xFD ... CRC8 0xFE), and write each one to
the MCAP channel ``hub/raw`` (message encoding ``msgpack``; log time =
``stamp_ns``; the topic keeps its name, so every capture reads alike) as::

    {v: 1, seq, type, transaction, source, destination, payload: bin,
     crc, crc_ok, stamp_ns}

``crc_ok`` is null unless a ``crc8`` polynomial is given (the vendor's is
unknown, so by default the CRC byte is recorded, not enforced). The IMU
payload is not decoded, so these sources yield **no frames** (no pose is
claimed); they run until stopped and report their counters (frames per
type, framing errors, skipped bytes) on the status topic.

An existing ``out`` file is not replaced unless ``overwrite=1``. When a write
fails (a full disk) the capture is closed with every frame written so far
and the source fails, saying so (:class:`~axisbridge.errors.RecordingWriteError`).

The schemes ``suit+udp`` and ``suit+usb`` name the same sources
(:class:`SuitUdpCaptureSource`, :class:`SuitUsbCaptureSource`); ``hub+udp``
and ``hub+usb`` (:class:`HubUdpCaptureSource`, :class:`HubUsbCaptureSource`)
differ only in the scheme they show on the status topic.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any, ClassVar

import msgpack

from axisbridge.errors import AxisBridgeError, ConfigError, RecordingError, RecordingWriteError
from axisbridge.formats.mcap import RecordingWriter
from axisbridge.model.frame import Frame
from axisbridge.model.states import SourceState
from axisbridge.net.allow import SenderAllowList
from axisbridge.net.listen import bound_uri
from axisbridge.plugin.base import Source
from axisbridge.plugin.options import Option
from axisbridge.plugin.uri import host_port, split_uri
from axisbridge.protocols.crc import make_crc8
from axisbridge.protocols.suit_frame import SuitFrame, SuitFrameDecoder
from axisbridge.sensors.transport import PacketTransport, UdpTransport, add_counts
from axisbridge_plugins.sources._udp import ALLOW_OPTION
from axisbridge_plugins.sources._usb import USB_OPTIONS, UsbAddressed, int_option

__all__ = [
    "SuitUdpCaptureSource",
    "SuitUsbCaptureSource",
    "HubUdpCaptureSource",
    "HubUsbCaptureSource",
    "SuitRawWriter",
    "RAW_TOPIC",
]

log = logging.getLogger(__name__)

RAW_TOPIC = "hub/raw"
"""The MCAP channel of a capture (its name is part of the recording format)."""


class SuitRawWriter:
    """Writes :class:`SuitFrame` records to the ``hub/raw`` channel of an MCAP file.

    Chunks of ``chunk_size`` bytes go to the OS whole as they close, so a
    capture cut short stays readable up to its last complete chunk. A write
    that fails (a full disk) closes the file with every frame of its whole
    chunks and raises :class:`~axisbridge.errors.RecordingWriteError`
    (:class:`~axisbridge.formats.mcap.RecordingWriter` does both).
    """

    def __init__(self, path: str | Path, chunk_size: int = 64 * 1024, overwrite: bool = True) -> None:
        self.path = Path(path)
        try:
            self._writer = RecordingWriter(
                self.path, flush_interval=math.inf, chunk_size=chunk_size, overwrite=overwrite, library="axisbridge hub capture"
            )
        except RecordingError as err:
            raise ConfigError(f"cannot write {self.path}: {err.message}", key="out") from None
        self._writer.channel(RAW_TOPIC)

    @property
    def messages(self) -> int:
        return self._writer.messages

    def write(self, frame: SuitFrame, stamp_ns: int) -> None:
        body = msgpack.packb(
            {
                "v": 1,
                "seq": self._writer.messages,
                "type": frame.type,
                "transaction": frame.transaction,
                "source": frame.source,
                "destination": frame.destination,
                "payload": frame.payload,
                "crc": frame.crc,
                "crc_ok": frame.crc_ok,
                "stamp_ns": stamp_ns,
            },
            use_bin_type=True,
        )
        self._writer.write_payload(RAW_TOPIC, body, stamp_ns, stamp_ns)

    def close(self) -> None:
        """Write the summary and footer (a no-op once closed, or after a failed write)."""
        self._writer.close()


class _SuitCaptureSource(Source):
    """Common body: a byte transport, a :class:`SuitFrameDecoder`, an optional MCAP writer."""

    #: True when each chunk ends on a frame boundary and is a datagram
    _datagrams: ClassVar[bool] = True

    def __init__(self, out: str = "", crc8: str = "", overwrite: bool = False) -> None:
        super().__init__()
        poly = int_option(crc8, "crc8", 0xFF)
        self.out = out
        self.overwrite = bool(overwrite)
        self.decoder = SuitFrameDecoder(crc_check=None if poly is None else make_crc8(poly), name=self.describe())
        self._transport: PacketTransport | None = None
        self._link_before: dict[str, int] = {}  # counters of links closed before a restart
        self._writer: SuitRawWriter | None = None

    def describe(self) -> str:
        return type(self).__name__

    @property
    def output_paths(self) -> tuple[str, ...]:
        return (self.out,) if self.out else ()

    def _make_transport(self) -> PacketTransport:
        raise NotImplementedError

    async def frames(self) -> AsyncIterator[Frame]:
        if self.out and self._writer is None:
            self._writer = SuitRawWriter(self.out, overwrite=self.overwrite)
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
        except RecordingWriteError as err:  # the capture is closed with what it holds: nothing left to do
            self.state, self.failed = SourceState.FAILED, err
            raise
        except AxisBridgeError:
            self.state = SourceState.FAILED
            raise
        self.state = SourceState.FINISHED
        return
        yield  # an async generator that never yields: no pose is claimed from suit frames

    @property
    def address(self) -> tuple[str, int] | None:
        """The bound UDP address once started (None for USB)."""
        t = self._transport
        return t.address if isinstance(t, UdpTransport) else None

    async def restart(self) -> None:
        """Close the link only: the capture file stays open, so a restarted source goes on writing it."""
        await self._close_link()

    async def _close_link(self) -> None:
        if self._transport is not None:
            await self._transport.close()
            add_counts(self._link_before, self._transport.counters)  # carried over into the next link's counts
            self._transport = None

    async def close(self) -> None:
        await self._close_link()
        if self._writer is not None:
            self._writer.close()
        if self.state != SourceState.FAILED:
            self.state = SourceState.FINISHED

    def stats(self) -> dict[str, Any]:
        link = add_counts(dict(self._link_before), self._transport.counters if self._transport is not None else {})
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
    "overwrite": Option(bool, False, "replace out if it exists (default: refuse to start)"),
}


class SuitUdpCaptureSource(_SuitCaptureSource):
    """``suit+udp://BIND:PORT?out=PATH.mcap``: suit frames over UDP (default port 7009)."""

    SCHEME: ClassVar[str] = "suit+udp"

    OPTIONS = {
        "host": Option(str, "0.0.0.0", "address to bind"),
        "port": Option(int, 7009, "UDP port to bind (0: any free port)", minimum=0, maximum=0xFFFF),
        "allow": ALLOW_OPTION,
        **_CAPTURE_OPTIONS,
    }
    _datagrams = True

    def __init__(
        self,
        host: str = "0.0.0.0",
        port: int = 7009,
        out: str = "",
        crc8: str = "",
        overwrite: bool = False,
        allow: list[str] | None = None,
    ) -> None:
        self.host, self.port = host, port
        self.allow = SenderAllowList.parse(allow or (), key="allow")
        super().__init__(out, crc8, overwrite)

    @property
    def listens(self) -> list[str]:
        return [bound_uri(self.SCHEME, self.host, self.port)]

    def describe(self) -> str:
        return f"{self.SCHEME}://{self.host}:{self.port}"

    @classmethod
    def options_from_uri(cls, uri: str) -> dict[str, Any]:
        _scheme, rest, query = split_uri(uri)
        host, port = host_port(rest, uri, default_host="0.0.0.0", default_port=7009)
        return {"host": host, "port": port, **query}

    def _make_transport(self) -> PacketTransport:
        return UdpTransport(self.host, self.port, name=self.describe(), allow=self.allow)


class SuitUsbCaptureSource(UsbAddressed, _SuitCaptureSource):
    """``suit+usb:VID:PID?out=PATH.mcap``: suit frames from a USB bulk IN endpoint."""

    USB_SCHEME = "suit+usb"
    OPTIONS = {
        **USB_OPTIONS,
        **_CAPTURE_OPTIONS,
    }
    _datagrams = False

    def __init__(
        self,
        vid: str,
        pid: str,
        endpoint: str = "",
        interface: int = 0,
        out: str = "",
        crc8: str = "",
        overwrite: bool = False,
        backend: Any = None,
    ) -> None:
        self._set_usb(vid, pid, endpoint, interface, backend)
        super().__init__(out, crc8, overwrite)


class HubUdpCaptureSource(SuitUdpCaptureSource):
    """``hub+udp://BIND:PORT?out=PATH.mcap``: :class:`SuitUdpCaptureSource` under the ``hub+udp`` scheme."""

    SCHEME = "hub+udp"


class HubUsbCaptureSource(SuitUsbCaptureSource):
    """``hub+usb:VID:PID?out=PATH.mcap``: :class:`SuitUsbCaptureSource` under the ``hub+usb`` scheme."""

    USB_SCHEME = "hub+usb"
