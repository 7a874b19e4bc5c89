"""What the USB sources share: their options, id parsing and the ``SCHEME:VID:PID`` URI form."""

from __future__ import annotations

from typing import Any

from axisbridge.errors import ConfigError
from axisbridge.plugin.options import Option
from axisbridge.plugin.uri import split_uri
from axisbridge.sensors.transport import UsbTransport

__all__ = ["USB_OPTIONS", "UsbAddressed", "int_option", "usb_id", "usb_uri_options"]

USB_OPTIONS: dict[str, Option] = {
    "vid": Option(str, required=True, help="USB vendor id, hexadecimal (e.g. 0483)"),
    "pid": Option(str, required=True, help="USB product id, hexadecimal"),
    "endpoint": Option(str, "", "bulk IN endpoint address, e.g. 0x81 (default: the first bulk IN)"),
    "interface": Option(int, 0, "USB interface number", minimum=0),
}


def int_option(value: str, key: str, top: int) -> int | None:
    """'' -> None; a decimal or 0x-prefixed integer in 0..top, else a ConfigError naming ``key``."""
    if value == "":
        return None
    try:
        out = int(value, 0)
    except ValueError:
        raise ConfigError(f"expected an integer such as 0x81, got {value!r}", key=key) from None
    if not 0 <= out <= top:
        raise ConfigError(f"must be in 0..0x{top:X}, got {value!r}", key=key)
    return out


def usb_id(value: str, key: str) -> int:
    """A USB vendor / product id, hexadecimal as lsusb prints it ('0483' or '0x0483')."""
    try:
        out = int(value, 16)
    except ValueError:
        raise ConfigError(f"expected a hexadecimal USB id such as 0483, got {value!r}", key=key) from None
    if not 0 <= out <= 0xFFFF:
        raise ConfigError(f"a USB id has 16 bits, got {value!r}", key=key)
    return out


def usb_uri_options(uri: str, scheme: str) -> dict[str, Any]:
    """``SCHEME:VID:PID?query`` -> options ``vid``, ``pid`` and the query's."""
    _scheme, rest, query = split_uri(uri)
    parts = rest.lstrip("/").split(":")
    if len(parts) != 2 or not all(parts):
        raise ConfigError(f"{uri!r}: expected {scheme}:VID:PID (hexadecimal, e.g. {scheme}:0483:5740)")
    return {"vid": parts[0], "pid": parts[1], **query}


class UsbAddressed:
    """Mixin of a source read from a USB bulk IN endpoint: the parsed :data:`USB_OPTIONS`, its URI
    (``USB_SCHEME:VID:PID``), its name and its transport. List it before the source's base class."""

    USB_SCHEME: str = "usb"
    vid: int
    pid: int
    endpoint: int | None
    interface: int
    backend: Any

    def _set_usb(self, vid: str, pid: str, endpoint: str, interface: int, backend: Any) -> None:
        self.vid = usb_id(vid, "vid")
        self.pid = usb_id(pid, "pid")
        self.endpoint = int_option(endpoint, "endpoint", 0xFF)
        self.interface = interface
        self.backend = backend  # a pyusb backend; None = libusb

    def describe(self) -> str:
        return f"{self.USB_SCHEME}:{self.vid:04x}:{self.pid:04x}"

    @classmethod
    def options_from_uri(cls, uri: str) -> dict[str, Any]:
        return usb_uri_options(uri, cls.USB_SCHEME)

    def _make_transport(self) -> UsbTransport:
        return UsbTransport(self.vid, self.pid, self.endpoint, self.interface, backend=self.backend, name=self.describe())
