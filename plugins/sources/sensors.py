"""Sensor sources: raw IMU packets (docs/sensor-protocol.md) solved into frames of an avatar.

* ``serial:DEVICE?baudrate=921600&skeleton=AVATAR.bvh`` (:class:`SerialSensorSource`)
* ``usb:VID:PID?endpoint=0x81&skeleton=...`` (:class:`UsbSensorSource`)
* ``sensors+udp://BIND:PORT?skeleton=...&allow=...`` (:class:`UdpSensorSource`, default port 7010,
  every interface, as a suit sending over Wi-Fi needs; ``allow`` admits only those senders, docs/security.md)

Each wraps a transport of :mod:`axisbridge.sensors.transport` and a
:class:`axisbridge.solver.body.BodySolver`. Common options: ``skeleton``
(the avatar's BVH: offsets and channel layout; default the Axis Neuron
template), ``actor`` (default "sensors"), ``calibrate_seconds`` (how long
the subject holds the still T-pose that calibrates, default 2),
``facing_deg`` (the T-pose facing), ``suit_id`` (only this suit's packets;
-1 takes the first suit that sends :data:`SUIT_LOCK_PACKETS` packets in sequence; ``hub_id`` is
the same option under its former name), ``magnetometer`` (default true: 9D for
modules that send one), ``calibration_poses`` (default true: the poses
after the T-pose refine the calibration, docs/solver.md). No frames come out until the first
calibration; ``stats()`` reports the transport's state and counters and the
solver's (``solver``: waiting / calibrating / tracking; ``calibration``: the steps' progress, docs/protocol.md
"status"); :meth:`~SensorSource.on_calibration` hands each calibration step on as it happens. Call
:meth:`recalibrate` to calibrate again at the next still T-pose
(``axisbridge serve`` does on SIGUSR1).
"""

from __future__ import annotations

import logging
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

from axisbridge.errors import ConfigError
from axisbridge.formats.bvh import read_bvh
from axisbridge.model.frame import Frame
from axisbridge.model.skeleton import Skeleton
from axisbridge.model.states import SourceState
from axisbridge.net.allow import SenderAllowList
from axisbridge.net.listen import bound_uri
from axisbridge.plugin.base import Source
from axisbridge.plugin.options import Option
from axisbridge.plugin.uri import host_port, split_uri
from axisbridge.protocols.sensor_packet import RATE_HZ, SensorPacket, sequence_delta
from axisbridge.sensors.transport import PacketTransport, SerialTransport, UdpTransport, add_counts
from axisbridge.solver.body import BodySolver
from axisbridge.solver.guide import CalibrationEvent
from axisbridge_plugins.sources._udp import ALLOW_OPTION
from axisbridge_plugins.sources._usb import USB_OPTIONS, UsbAddressed

__all__ = ["SerialSensorSource", "UsbSensorSource", "UdpSensorSource", "SensorSource"]

log = logging.getLogger(__name__)

SUIT_LOCK_PACKETS = 12
"""With ``suit_id`` -1, the packets in sequence (0.1 s at 120 Hz) a suit sends before the source takes it."""

_COMMON: dict[str, Option] = {
    "skeleton": Option(str, "", "avatar BVH file giving offsets and channel layout (default: the Axis Neuron template)"),
    "actor": Option(str, "sensors", "actor name of the frames"),
    "calibrate_seconds": Option(float, 2.0, "seconds of still T-pose that trigger a calibration", minimum=0.1),
    "facing_deg": Option(float, 0.0, "facing in the T-pose, degrees about the vertical from the avatar's rest facing (+Z)"),
    "suit_id": Option(int, -1, "take packets of this suit id only (-1: the first suit that sends 12 packets in sequence)", minimum=-1),
    "hub_id": Option(int, None, "the former name of suit_id (the same option)", minimum=-1),
    "rate_hz": Option(float, RATE_HZ, "the suit's sample rate (Hz)", minimum=1.0),
    "magnetometer": Option(bool, True, "fuse the modules' magnetometer when the records carry one (9D); false: 6D"),
    "calibration_poses": Option(
        bool, True, "refine the calibration from the still poses held after the T-pose (accelerometer bias, magnetometer offset)"
    ),
}


def _load_skeleton(path: str) -> Skeleton | None:
    if not path:
        return None

    try:
        return read_bvh(path).skeleton
    except OSError as err:
        raise ConfigError(f"cannot read the avatar {path!r}: {err.strerror or err}", key="skeleton") from None


class SensorSource(Source):
    """Common body: a packet transport feeding a body solver."""

    def __init__(
        self,
        skeleton: str = "",
        actor: str = "sensors",
        calibrate_seconds: float = 2.0,
        facing_deg: float = 0.0,
        suit_id: int = -1,
        rate_hz: float = RATE_HZ,
        magnetometer: bool = True,
        calibration_poses: bool = True,
        hub_id: int | None = None,
    ) -> None:
        super().__init__()
        if hub_id is not None:
            if suit_id not in (-1, hub_id):
                raise ConfigError(
                    f"hub_id is the former name of suit_id: give one, got suit_id {suit_id} and hub_id {hub_id}", key="hub_id"
                )
            suit_id = hub_id
        self.solver = BodySolver(
            _load_skeleton(skeleton),
            frame_time=1.0 / rate_hz,
            calibrate_seconds=calibrate_seconds,
            facing_deg=facing_deg,
            actor=actor or "sensors",
            use_mag=magnetometer,
            multi_pose=calibration_poses,
        )
        self.suit_id = suit_id
        self._transport: PacketTransport | None = None
        self._transport_closed = False
        self._link_before: dict[str, int] = {}  # counters of transports closed before a restart
        self._candidates: dict[int, tuple[int, int]] = {}  # suit_id -1: per suit heard, (last sequence, packets in sequence)
        self._listeners: list[Callable[[CalibrationEvent], None]] = []
        self.name = self.describe()

    def describe(self) -> str:
        return type(self).__name__

    def _make_transport(self) -> PacketTransport:
        raise NotImplementedError

    @property
    def transport(self) -> PacketTransport | None:
        return self._transport

    def recalibrate(self) -> None:
        """Calibrate again at the next still T-pose (``calibrate_seconds``); frames keep flowing meanwhile.

        ``axisbridge serve`` calls it on SIGUSR1. Safe to call from the event loop's thread only.
        """
        self.count("recalibrations_requested")
        log.info("%s: recalibration requested: stand still in the T-pose", self.name)
        self.solver.recalibrate()

    def on_calibration(self, listener: Callable[[CalibrationEvent], None]) -> None:
        """Call ``listener`` with every calibration step as it happens (``axisbridge serve`` prints them), from the
        event loop's thread; an exception from it is logged and the source goes on."""
        self._listeners.append(listener)

    def _tell_calibration(self) -> None:
        """Hand the solver's new calibration steps to the listeners."""
        for event in self.solver.calibration_events():
            for listener in self._listeners:
                try:
                    listener(event)
                except Exception:
                    log.exception("%s: calibration listener failed", self.name)

    async def start(self) -> PacketTransport:
        """Create the transport (and bind, for UDP) before the first frame is awaited; a new one after :meth:`close`."""
        if self._transport is not None and self._transport_closed:
            add_counts(self._link_before, self._transport.counters)  # a restart: the closed link's counts carry over
            self._transport = None
        if self._transport is None:
            self._transport = self._make_transport()
            self._transport_closed = False
        if isinstance(self._transport, UdpTransport):
            await self._transport.start()
        return self._transport

    async def frames(self) -> AsyncIterator[Frame]:
        transport = await self.start()
        self.state = SourceState.WAITING
        solver = self.solver
        async for packet in transport.packets():
            if self.suit_id < 0 and not self._lock(packet):
                continue
            if packet.suit_id != self.suit_id:
                self.count("other_hub_packets")
                continue
            frame = solver.push(packet, time.time_ns())
            if solver.guide.events:
                self._tell_calibration()
            if frame is None:
                self.state = SourceState.WAITING
                continue
            self.state = SourceState.STREAMING
            yield frame
        self.state = SourceState.FINISHED if transport.state != SourceState.FAILED else SourceState.FAILED

    def _lock(self, packet: SensorPacket) -> bool:
        """With ``suit_id`` -1: True once a suit has sent :data:`SUIT_LOCK_PACKETS` packets in sequence, which it then takes.

        One stray packet (a stranger's, a forged one) cannot lock the real suit out.
        """
        runs = self._candidates
        last, run = runs.get(packet.suit_id, (None, 0))
        run = run + 1 if last is not None and sequence_delta(last, packet.sequence) == 0 else 1
        if len(runs) >= 16 and packet.suit_id not in runs:
            runs.clear()
        runs[packet.suit_id] = (packet.sequence, run)
        if run < SUIT_LOCK_PACKETS:
            self.count("unlocked_packets")
            return False
        self.suit_id = packet.suit_id
        runs.clear()
        log.info("%s: taking the packets of suit %d", self.name, self.suit_id)
        return True

    async def close(self) -> None:
        if self._transport is not None:
            await self._transport.close()
            self._transport_closed = True
        if self.state != SourceState.FAILED:
            self.state = SourceState.FINISHED

    def stats(self) -> dict[str, Any]:
        link = add_counts(dict(self._link_before), self._transport.counters if self._transport is not None else {})
        state = self.state
        if self._transport is not None and self._transport.state in (SourceState.RECONNECTING, SourceState.CONNECTING, SourceState.FAILED):
            state = self._transport.state
        return {"state": state, **link, **self.solver.stats(), **self.counters}


class SerialSensorSource(SensorSource):
    """``serial:DEVICE?baudrate=N``: packets over a serial port (USB CDC, UART, a pty)."""

    OPTIONS = {
        "device": Option(str, required=True, help="serial device path, e.g. /dev/ttyACM0"),
        "baudrate": Option(int, 921600, "bit/s (ignored by USB CDC devices)", minimum=1),
        **_COMMON,
    }

    def __init__(self, device: str, baudrate: int = 921600, **common: Any) -> None:
        self.device, self.baudrate = device, baudrate
        super().__init__(**common)

    def describe(self) -> str:
        return f"serial:{self.device}"

    @classmethod
    def options_from_uri(cls, uri: str) -> dict[str, Any]:
        _scheme, rest, query = split_uri(uri)
        device = rest.removeprefix("//")
        if not device:
            raise ConfigError(f"{uri!r}: expected serial:DEVICE (e.g. serial:/dev/ttyACM0?baudrate=921600)")
        return {"device": device, **query}

    def _make_transport(self) -> PacketTransport:
        return SerialTransport(self.device, self.baudrate, name=self.describe())


class UsbSensorSource(UsbAddressed, SensorSource):
    """``usb:VID:PID``: packets from a USB bulk IN endpoint (pyusb, libusb)."""

    USB_SCHEME = "usb"
    OPTIONS = {
        **USB_OPTIONS,
        **_COMMON,
    }

    def __init__(self, vid: str, pid: str, endpoint: str = "", interface: int = 0, backend: Any = None, **common: Any) -> None:
        self._set_usb(vid, pid, endpoint, interface, backend)
        super().__init__(**common)


class UdpSensorSource(SensorSource):
    """``sensors+udp://BIND:PORT``: packets in UDP datagrams (default port 7010)."""

    OPTIONS = {
        "host": Option(str, "0.0.0.0", "address to bind"),
        "port": Option(int, 7010, "UDP port to bind (0: any free port)", minimum=0, maximum=0xFFFF),
        "allow": ALLOW_OPTION,
        **_COMMON,
    }

    def __init__(self, host: str = "0.0.0.0", port: int = 7010, allow: list[str] | None = None, **common: Any) -> None:
        self.host, self.port = host, port
        self.allow = SenderAllowList.parse(allow or (), key="allow")
        super().__init__(**common)

    @property
    def listens(self) -> list[str]:
        return [bound_uri("sensors+udp", self.host, self.port)]

    def describe(self) -> str:
        return f"sensors+udp://{self.host}:{self.port}"

    @classmethod
    def options_from_uri(cls, uri: str) -> dict[str, Any]:
        _scheme, rest, query = split_uri(uri)
        host, port = host_port(rest, uri, default_host="0.0.0.0", default_port=7010)
        return {"host": host, "port": port, **query}

    @property
    def address(self) -> tuple[str, int] | None:
        """The bound UDP address once started."""
        t = self._transport
        return t.address if isinstance(t, UdpTransport) else None

    def _make_transport(self) -> PacketTransport:
        return UdpTransport(self.host, self.port, name=self.describe(), allow=self.allow)
