"""A pyusb backend DOUBLE: a fake USB device for tests.

This is a test double, used only because no USB hardware exists on the
test machine. Everything above the backend is the real pyusb
(``usb.core.find``, ``Device``, descriptors, ``usb.util.claim_interface``,
``Device.read``): :class:`FakeUsbBackend` implements
:class:`usb.backend.IBackend`, the interface libusb1/libusb0/openusb
implement, and serves one device with one interface holding an interrupt
IN endpoint (0x83, to check that the bulk one is chosen) and a bulk IN
endpoint (0x81). :meth:`FakeUsbDevice.unplug` makes it vanish (reads fail
with ENODEV, enumeration finds nothing) until :meth:`FakeUsbDevice.plug`.
"""

from __future__ import annotations

import errno
import queue
import threading
from dataclasses import dataclass, field
from typing import Any

import usb.backend
import usb.core

BULK_IN = 0x81
INTR_IN = 0x83


@dataclass
class _Desc:
    fields: dict[str, Any]

    def __getattr__(self, name: str) -> Any:
        try:
            return self.fields[name]
        except KeyError:
            raise AttributeError(name) from None


@dataclass
class FakeUsbDevice:
    """The device's state, shared between the test (producer) and the backend."""

    vid: int = 0x1209
    pid: int = 0x4E50
    connected: bool = True
    generation: int = 0  # bumps on every unplug: old handles go stale
    data: queue.Queue[bytes] = field(default_factory=queue.Queue)
    opens: int = 0
    claimed: set[int] = field(default_factory=set)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def send(self, chunk: bytes) -> None:
        """Bytes the device will return on its bulk IN endpoint (one read per chunk, split if larger)."""
        self.data.put(bytes(chunk))

    def unplug(self) -> None:
        with self.lock:
            self.connected = False
            self.generation += 1
            self.claimed.clear()
        while not self.data.empty():  # the device's buffer dies with it
            self.data.get_nowait()

    def plug(self) -> None:
        with self.lock:
            self.connected = True


@dataclass
class _Handle:
    generation: int


class FakeUsbBackend(usb.backend.IBackend):
    """Serves :class:`FakeUsbDevice` through the pyusb backend interface."""

    def __init__(self, device: FakeUsbDevice) -> None:
        super().__init__()
        self.device = device
        self._config = 0
        self._pending = b""

    def _alive(self, handle: _Handle) -> None:
        d = self.device
        if not d.connected or handle.generation != d.generation:
            raise usb.core.USBError("No such device (it may have been disconnected)", -4, errno.ENODEV)

    def enumerate_devices(self) -> Any:
        if self.device.connected:
            yield ("fake", self.device.generation)

    def get_device_descriptor(self, dev: Any) -> _Desc:
        d = self.device
        return _Desc(
            dict(
                bLength=18,
                bDescriptorType=1,
                bcdUSB=0x0200,
                bDeviceClass=0,
                bDeviceSubClass=0,
                bDeviceProtocol=0,
                bMaxPacketSize0=64,
                idVendor=d.vid,
                idProduct=d.pid,
                bcdDevice=0x0100,
                iManufacturer=0,
                iProduct=0,
                iSerialNumber=0,
                bNumConfigurations=1,
                address=7,
                bus=1,
                port_number=2,
                port_numbers=(2,),
                speed=3,
            )
        )

    def get_configuration_descriptor(self, dev: Any, config: int) -> _Desc:
        if config != 0:
            raise IndexError(config)
        return _Desc(
            dict(
                bLength=9,
                bDescriptorType=2,
                wTotalLength=39,
                bNumInterfaces=1,
                bConfigurationValue=1,
                iConfiguration=0,
                bmAttributes=0x80,
                bMaxPower=50,
                extra_descriptors=[],
            )
        )

    def get_interface_descriptor(self, dev: Any, intf: int, alt: int, config: int) -> _Desc:
        if intf != 0 or alt != 0 or config != 0:
            raise IndexError((intf, alt, config))
        return _Desc(
            dict(
                bLength=9,
                bDescriptorType=4,
                bInterfaceNumber=0,
                bAlternateSetting=0,
                bNumEndpoints=2,
                bInterfaceClass=0xFF,
                bInterfaceSubClass=0,
                bInterfaceProtocol=0,
                iInterface=0,
                extra_descriptors=[],
            )
        )

    def get_endpoint_descriptor(self, dev: Any, ep: int, intf: int, alt: int, config: int) -> _Desc:
        if ep not in (0, 1) or intf != 0 or alt != 0 or config != 0:
            raise IndexError((ep, intf, alt, config))
        address, attributes = (INTR_IN, 0x03) if ep == 0 else (BULK_IN, 0x02)
        return _Desc(
            dict(
                bLength=7,
                bDescriptorType=5,
                bEndpointAddress=address,
                bmAttributes=attributes,
                wMaxPacketSize=64,
                bInterval=1 if ep == 0 else 0,
                bRefresh=0,
                bSynchAddress=0,
                extra_descriptors=[],
            )
        )

    def open_device(self, dev: Any) -> _Handle:
        if not self.device.connected or dev[1] != self.device.generation:
            raise usb.core.USBError("No such device", -4, errno.ENODEV)
        self.device.opens += 1
        self._pending = b""
        return _Handle(self.device.generation)

    def close_device(self, dev_handle: _Handle) -> None:
        pass

    def set_configuration(self, dev_handle: _Handle, config_value: int) -> None:
        self._alive(dev_handle)
        self._config = config_value

    def get_configuration(self, dev_handle: _Handle) -> int:
        self._alive(dev_handle)
        return self._config

    def claim_interface(self, dev_handle: _Handle, intf: int) -> None:
        self._alive(dev_handle)
        self.device.claimed.add(intf)

    def release_interface(self, dev_handle: _Handle, intf: int) -> None:
        self._alive(dev_handle)
        self.device.claimed.discard(intf)

    def is_kernel_driver_active(self, dev_handle: _Handle, intf: int) -> bool:
        return False

    def bulk_read(self, dev_handle: _Handle, ep: int, intf: int, buff: Any, timeout: int) -> int:
        self._alive(dev_handle)
        if ep != BULK_IN:
            raise usb.core.USBError(f"bulk read from non-bulk endpoint 0x{ep:02X}", -9, errno.EPIPE)
        chunk = self._pending
        if not chunk:
            try:
                chunk = self.device.data.get(timeout=timeout / 1000.0)
            except queue.Empty:
                self._alive(dev_handle)
                raise usb.core.USBTimeoutError("Operation timed out", -7, errno.ETIMEDOUT) from None
        self._alive(dev_handle)
        n = min(len(chunk), len(buff))
        buff[:n] = type(buff)(buff.typecode, chunk[:n])
        self._pending = chunk[n:]
        return n
