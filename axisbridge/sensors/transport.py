"""Byte transports that carry sensor packets from a suit to the event loop.

Every transport is used the same way::

    transport = SerialTransport("/dev/ttyACM0", 921600)
    async for packet in transport.packets():   # SensorPacket, decoded and checked
        ...
    transport.state      # SourceState name: connecting, waiting, streaming, reconnecting, finished
    transport.counters   # bytes, chunks, reconnects, lost_packets + the decoder's fault counters
    await transport.close()

:meth:`PacketTransport.chunks` gives the raw bytes instead (one item per
read or per datagram), for other framings such as the suit frames (:mod:`axisbridge.protocols.suit_frame`).

Serial and USB block, so each runs a reader *thread* that hands chunks to
the loop with ``loop.call_soon_threadsafe``; when the device goes away
(``SerialException`` / ``USBError``) the thread closes it, reports
``reconnecting`` and retries opening with capped exponential back-off until
the device returns, then the packets continue. UDP is a plain asyncio
datagram endpoint. Damaged bytes never stop a transport: the
:class:`~axisbridge.protocols.sensor_packet.PacketDecoder` skips and counts them.
"""

from __future__ import annotations

import abc
import asyncio
import errno
import logging
import os
import stat
import threading
import time
from collections.abc import AsyncIterator
from typing import Any

from axisbridge.errors import AxisBridgeError, ConfigError, MissingDependencyError
from axisbridge.model.states import SourceState
from axisbridge.net.allow import SenderAllowList
from axisbridge.protocols.sensor_packet import PacketDecoder, SensorPacket, sequence_delta

__all__ = ["PacketTransport", "SerialTransport", "UsbTransport", "UdpTransport", "DeviceNotPresent", "add_counts"]

log = logging.getLogger(__name__)

OPEN_WARNING_INTERVAL_S = 10.0
"""While a device cannot be opened, the warning is repeated this often (s): a mistyped path is not silent."""

_STOP = object()
_RESTART = object()  # the link was re-established: drop any partial frame


def add_counts(total: dict[str, int], counts: dict[str, int]) -> dict[str, int]:
    """Add ``counts`` into ``total`` key by key (a closed link's counters carried into a source's); returns ``total``."""
    for key, n in counts.items():
        total[key] = total.get(key, 0) + n
    return total


class DeviceNotPresent(OSError):
    """The device is not (yet) connected; the reader thread keeps retrying."""


class PacketTransport(abc.ABC):
    """An asynchronous stream of :class:`SensorPacket` decoded from bytes.

    Subclasses implement :meth:`_items` (bytes chunks, plus restart markers)
    and :meth:`close`; ``datagram_mode`` says whether each chunk is a whole
    datagram (frames end with it) or a piece of a byte stream.
    """

    datagram_mode: bool = False

    def __init__(self, name: str) -> None:
        self.name = name
        self.state: SourceState = SourceState.STARTING
        self.decoder = PacketDecoder(name=name)
        self._counters: dict[str, int] = {"bytes": 0, "chunks": 0, "reconnects": 0, "lost_packets": 0}
        self._last_sequence: dict[int, int] = {}

    @property
    def counters(self) -> dict[str, int]:
        """Transport counters merged with the decoder's (packets, framing/CRC errors, bad packets, skipped bytes)."""
        return {**self._counters, **self.decoder.counters}

    def _count(self, key: str, n: int = 1) -> None:
        self._counters[key] = self._counters.get(key, 0) + n

    @abc.abstractmethod
    def _items(self) -> AsyncIterator[object]:
        """Yield ``bytes`` chunks and ``_RESTART`` markers until closed."""

    async def chunks(self) -> AsyncIterator[bytes]:
        """The raw bytes as read (one item per read or datagram), until :meth:`close`."""
        async for item in self._items():
            if isinstance(item, bytes):
                yield item

    async def packets(self) -> AsyncIterator[SensorPacket]:
        """Decoded packets, until :meth:`close`; damaged ones are skipped and counted."""
        decoder = self.decoder
        async for item in self._items():
            if item is _RESTART:
                decoder.reset()
                self._last_sequence.clear()
                continue
            assert isinstance(item, bytes)
            for packet in decoder.feed_datagram(item) if self.datagram_mode else decoder.feed(item):
                self._track(packet)
                yield packet

    def _track(self, packet: SensorPacket) -> None:
        prev = self._last_sequence.get(packet.suit_id)
        if prev is not None:
            gap = sequence_delta(prev, packet.sequence)
            if 0 < gap < 1 << 20:
                self._count("lost_packets", gap)
            elif gap >= 1 << 20:  # a backwards jump: the suit restarted or packets were reordered
                self._count("sequence_resets")
        self._last_sequence[packet.suit_id] = packet.sequence

    @abc.abstractmethod
    async def close(self) -> None:
        """Stop reading and release the device or socket; ends :meth:`packets`."""

    async def __aenter__(self) -> PacketTransport:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


class _ThreadedTransport(PacketTransport):
    """A blocking device read in a thread; reconnects with capped back-off.

    Subclasses implement :meth:`_open`, :meth:`_read` (returns b"" on a read
    timeout) and :meth:`_close_device`, and list the exceptions meaning
    "device gone" in ``_lost_errors``.
    """

    _lost_errors: tuple[type[BaseException], ...] = (OSError,)

    def __init__(self, name: str, initial_backoff: float = 0.05, max_backoff: float = 2.0, max_queued_chunks: int = 4096) -> None:
        super().__init__(name)
        self.initial_backoff = initial_backoff
        self.max_backoff = max_backoff
        self.max_queued_chunks = max_queued_chunks
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._queue: asyncio.Queue[object] = asyncio.Queue()
        self._is_open = False
        self._last_open_error = ""
        self._last_open_log = 0.0  # monotonic time of the last open-failure warning

    # -- subclass hooks (called in the reader thread) ---------------------

    @abc.abstractmethod
    def _open(self) -> None:
        """Open the device; raise an error from ``_lost_errors`` if it is not there."""

    @abc.abstractmethod
    def _read(self) -> bytes:
        """Read what is available (block at most a short timeout); b"" when nothing came."""

    @abc.abstractmethod
    def _close_device(self) -> None:
        """Release the device; must not raise for a device that is already gone."""

    def _interrupt(self) -> None:  # noqa: B027 - optional hook
        """Wake a blocked :meth:`_read` (called from the loop thread on close)."""

    # -- thread ------------------------------------------------------------

    def _start(self) -> None:
        if self._thread is None and not self._stop.is_set():
            self._loop = asyncio.get_running_loop()
            self.state = SourceState.CONNECTING
            self._thread = threading.Thread(target=self._run, name=f"axisbridge-{self.name}", daemon=True)
            self._thread.start()

    def _post(self, item: object) -> None:
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        try:
            loop.call_soon_threadsafe(self._deliver, item)
        except RuntimeError:  # the loop closed between the check and the call
            self._stop.set()

    def _deliver(self, item: object) -> None:
        if isinstance(item, bytes) and self._queue.qsize() >= self.max_queued_chunks:
            self._count("overflow_chunks")
            return
        self._queue.put_nowait(item)

    def _run(self) -> None:
        backoff = self.initial_backoff
        ever_open = False
        try:
            while not self._stop.is_set():
                if not self._is_open:
                    try:
                        self._open()
                    except self._lost_errors as err:
                        self._note_open_failure(err)
                        self._stop.wait(backoff)
                        backoff = min(backoff * 2.0, self.max_backoff)
                        continue
                    self._is_open = True
                    backoff = self.initial_backoff
                    self._last_open_error = ""
                    if ever_open:
                        self._count("reconnects")
                        log.warning("%s: device is back; resuming", self.name)
                        self._post(_RESTART)
                    ever_open = True
                    self.state = SourceState.WAITING
                try:
                    data = self._read()
                except self._lost_errors as err:
                    if self._stop.is_set():
                        break
                    log.warning("%s: device lost (%s); reconnecting", self.name, err)
                    self._count("disconnects")
                    self._release()
                    self.state = SourceState.RECONNECTING
                    continue
                if data:
                    self._count("bytes", len(data))
                    self._count("chunks")
                    self.state = SourceState.STREAMING
                    self._post(data)
        except AxisBridgeError as err:  # a fault the user must fix (no backend, no such endpoint)
            self.state = SourceState.FAILED
            self._post(err)
        except Exception as err:  # noqa: BLE001 - report any reader crash to the consumer, not to stderr
            log.exception("%s: reader thread failed", self.name)
            self.state = SourceState.FAILED
            self._post(err)
        finally:
            self._release()
            self._post(_STOP)

    def _note_open_failure(self, err: BaseException) -> None:
        if self.state != SourceState.RECONNECTING and self.state != SourceState.CONNECTING:
            self.state = SourceState.RECONNECTING
        text = str(err)
        now = time.monotonic()
        if text != self._last_open_error or now - self._last_open_log >= OPEN_WARNING_INTERVAL_S:
            again = text == self._last_open_error
            self._last_open_error = text
            self._last_open_log = now
            hint = " (is it plugged in?)" if getattr(err, "errno", None) == errno.ENOENT else ""
            log.warning("%s: %s the device (%s); retrying%s", self.name, "still cannot open" if again else "cannot open", text, hint)
        self._count("open_failures")

    def _release(self) -> None:
        if self._is_open:
            self._is_open = False
            try:
                self._close_device()
            except self._lost_errors as err:
                log.debug("%s: error while closing the device: %s", self.name, err)

    # -- loop side ---------------------------------------------------------

    async def _items(self) -> AsyncIterator[object]:
        self._start()
        while True:
            item = await self._queue.get()
            if item is _STOP:
                self.state = SourceState.FINISHED if self.state != SourceState.FAILED else self.state
                return
            if isinstance(item, BaseException):
                raise item
            yield item

    async def close(self) -> None:
        self._stop.set()
        thread = self._thread
        if thread is not None:
            self._interrupt()
            await asyncio.to_thread(thread.join, 5.0)
            if thread.is_alive():
                log.warning("%s: reader thread did not stop within 5 s", self.name)
        else:
            self._queue.put_nowait(_STOP)
        if self.state != SourceState.FAILED:
            self.state = SourceState.FINISHED


class SerialTransport(_ThreadedTransport):
    """Sensor packets over a serial port (pyserial; a USB CDC device, a UART, a pty).

    ``device`` is the port path (``/dev/ttyACM0``, ``COM3``); ``baudrate`` in
    bit/s (ignored by USB CDC devices). The path may vanish and come back
    (unplug / replug): the transport reconnects by itself.
    """

    def __init__(
        self, device: str, baudrate: int = 921600, read_timeout: float = 0.05, max_backoff: float = 2.0, name: str | None = None
    ) -> None:
        if not device:
            raise ConfigError("a serial device path is required (e.g. /dev/ttyACM0)", key="device")
        if baudrate <= 0:
            raise ConfigError(f"baudrate must be positive, got {baudrate}", key="baudrate")
        import serial  # pyserial

        super().__init__(name or f"serial:{device}", max_backoff=max_backoff)
        self._serial_mod = serial
        self._lost_errors = (serial.SerialException, OSError)
        self.device = device
        self.baudrate = baudrate
        self.read_timeout = read_timeout
        self._port: Any = None

    def _open(self) -> None:
        try:
            mode = os.stat(self.device).st_mode
        except OSError:
            mode = None  # not there (yet): unplugged, or a URL handler such as socket://; pyserial says which
        if mode is not None and not stat.S_ISCHR(mode):
            raise ConfigError(
                f"{self.device} is not a serial device (a {'folder' if stat.S_ISDIR(mode) else 'regular file'})", key="device"
            )
        try:
            self._port = self._serial_mod.Serial(self.device, self.baudrate, timeout=self.read_timeout)
        except ValueError as err:  # pyserial's refusal of a setting (e.g. a baud rate the port cannot do)
            raise ConfigError(f"{self.device}: {err}", key="baudrate") from None
        except self._serial_mod.SerialException as err:
            if getattr(err, "errno", None) in (errno.EACCES, errno.EPERM):  # retrying will not help
                raise ConfigError(
                    f"{self.device}: permission denied (on Linux, add yourself to the group that owns it, often dialout, and log in again)",
                    key="device",
                ) from None
            cause = err.__context__  # pyserial wraps termios' error without its errno
            if getattr(err, "errno", None) == errno.ENOTTY or (cause is not None and cause.args[:1] == (errno.ENOTTY,)):
                raise ConfigError(f"{self.device} is not a serial device (a character device that is no terminal)", key="device") from None
            raise

    def _read(self) -> bytes:
        port = self._port
        waiting = port.in_waiting
        return bytes(port.read(waiting if waiting > 0 else 1))

    def _close_device(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            port.close()

    def _interrupt(self) -> None:
        port = self._port
        if port is not None:
            try:
                port.cancel_read()
            except (AttributeError, OSError) as err:
                log.debug("%s: cancel_read: %s", self.name, err)


class UsbTransport(_ThreadedTransport):
    """Sensor packets from a USB bulk IN endpoint (pyusb).

    ``vid``/``pid`` select the device; ``endpoint`` is the IN endpoint
    address (default: the interface's first bulk IN endpoint); ``interface``
    the bInterfaceNumber. Read timeouts are normal (no data); a USBError
    means the device left: the transport re-finds it until it returns.
    ``backend`` is a pyusb backend (default: libusb, found by pyusb).
    """

    def __init__(
        self,
        vid: int,
        pid: int,
        endpoint: int | None = None,
        interface: int = 0,
        read_size: int = 16384,
        timeout_ms: int = 100,
        backend: Any = None,
        max_backoff: float = 2.0,
        name: str | None = None,
    ) -> None:
        for key, value in (("vid", vid), ("pid", pid)):
            if not 0 <= value <= 0xFFFF:
                raise ConfigError(f"must be a 16-bit USB id, got {value}", key=key)
        import usb.core  # pyusb
        import usb.util

        super().__init__(name or f"usb:{vid:04x}:{pid:04x}", max_backoff=max_backoff)
        self._usb_core = usb.core
        self._usb_util = usb.util
        self._lost_errors = (usb.core.USBError, DeviceNotPresent, OSError)
        self.vid, self.pid = vid, pid
        self.endpoint = endpoint
        self.interface = interface
        self.read_size = read_size
        self.timeout_ms = timeout_ms
        self.backend = backend
        self._dev: Any = None
        self._ep_address = 0

    def _open(self) -> None:
        core, util = self._usb_core, self._usb_util
        try:
            dev = core.find(idVendor=self.vid, idProduct=self.pid, backend=self.backend)
        except core.NoBackendError:
            raise MissingDependencyError("pyusb found no USB backend: install libusb-1.0 (e.g. apt install libusb-1.0-0)") from None
        if dev is None:
            raise DeviceNotPresent(f"no USB device {self.vid:04x}:{self.pid:04x} is connected")
        try:
            if dev.is_kernel_driver_active(self.interface):
                dev.detach_kernel_driver(self.interface)
        except (NotImplementedError, core.USBError) as err:
            log.debug("%s: kernel driver check: %s", self.name, err)
        try:
            cfg = dev.get_active_configuration()
        except core.USBError:
            dev.set_configuration()
            cfg = dev.get_active_configuration()
        intf = util.find_descriptor(cfg, bInterfaceNumber=self.interface)
        if intf is None:
            raise ConfigError(f"USB device {self.vid:04x}:{self.pid:04x} has no interface {self.interface}", key="interface")

        def is_bulk_in(ep: Any) -> bool:
            return bool(
                util.endpoint_direction(ep.bEndpointAddress) == util.ENDPOINT_IN
                and util.endpoint_type(ep.bmAttributes) == util.ENDPOINT_TYPE_BULK
            )

        if self.endpoint is None:
            ep = util.find_descriptor(intf, custom_match=is_bulk_in)
        else:
            ep = util.find_descriptor(intf, bEndpointAddress=self.endpoint)
        if ep is None or not is_bulk_in(ep):
            want = "a bulk IN endpoint" if self.endpoint is None else f"bulk IN endpoint 0x{self.endpoint:02X}"
            raise ConfigError(f"USB device {self.vid:04x}:{self.pid:04x} interface {self.interface} has no {want}", key="endpoint")
        util.claim_interface(dev, self.interface)
        self._dev = dev
        self._ep_address = ep.bEndpointAddress

    def _read(self) -> bytes:
        core = self._usb_core
        try:
            data = self._dev.read(self._ep_address, self.read_size, timeout=self.timeout_ms)
        except core.USBTimeoutError:
            return b""
        except core.USBError as err:
            if err.errno == errno.ETIMEDOUT:  # libusb0 reports timeouts this way
                return b""
            raise
        out: bytes = data.tobytes()
        return out

    def _close_device(self) -> None:
        dev, self._dev = self._dev, None
        if dev is not None:
            self._usb_util.dispose_resources(dev)


class UdpTransport(PacketTransport):
    """Sensor packets in UDP datagrams (one or more framed packets per datagram).

    Binds ``host:port`` (port 0 picks a free one; see :attr:`address` after
    :meth:`start`). When the consumer falls behind, the oldest datagrams
    are dropped and counted (``dropped_datagrams``). With an ``allow`` list,
    datagrams from other senders are counted (``rejected_datagrams``) and
    dropped before anything reads them.
    """

    datagram_mode = True

    def __init__(
        self, host: str = "0.0.0.0", port: int = 7010, max_queued: int = 1024, name: str | None = None, allow: SenderAllowList | None = None
    ) -> None:
        if not 0 <= port <= 0xFFFF:
            raise ConfigError(f"port must be 0..65535, got {port}", key="port")
        super().__init__(name or f"udp:{host}:{port}")
        self.host, self.port = host, port
        self.max_queued = max_queued
        self.allow = allow or SenderAllowList()
        self._counters["rejected_datagrams"] = 0
        self._queue: asyncio.Queue[object] = asyncio.Queue()
        self._transport: asyncio.DatagramTransport | None = None
        self._closed = False

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port); the real port once started."""
        if self._transport is not None:
            sock = self._transport.get_extra_info("sockname")
            return sock[0], sock[1]
        return self.host, self.port

    async def start(self) -> None:
        """Bind the socket (done by :meth:`packets` if not called first)."""
        if self._transport is not None or self._closed:
            return
        loop = asyncio.get_running_loop()
        try:
            transport, _ = await loop.create_datagram_endpoint(lambda: _UdpProtocol(self), local_addr=(self.host, self.port))
        except OSError as err:
            raise ConfigError(f"cannot bind UDP {self.host}:{self.port}: {err.strerror or err}", key="port") from None
        self._transport = transport
        self.state = SourceState.WAITING

    def _datagram(self, data: bytes) -> None:
        if self._queue.qsize() >= self.max_queued:
            try:
                self._queue.get_nowait()
                self._count("dropped_datagrams")
            except asyncio.QueueEmpty:
                pass
        self._count("bytes", len(data))
        self._count("chunks")
        self._queue.put_nowait(data)

    async def _items(self) -> AsyncIterator[object]:
        await self.start()
        while True:
            item = await self._queue.get()
            if item is _STOP:
                return
            self.state = SourceState.STREAMING
            yield item

    async def close(self) -> None:
        self._closed = True
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        self._queue.put_nowait(_STOP)
        self.state = SourceState.FINISHED


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        owner = self.owner
        allow = owner.allow
        if allow and not allow.admits(addr[0] if addr else ""):
            owner._count("rejected_datagrams")
            return
        owner._datagram(data)

    def error_received(self, exc: Exception) -> None:
        self.owner._count("socket_errors")
        log.warning("%s: socket error: %s", self.owner.name, exc)
