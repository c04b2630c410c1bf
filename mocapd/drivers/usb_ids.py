"""Which USB devices carry which driver's records, and how ``tracker.port`` names one.

No Polhemus tracker is a USB serial device: each is a vendor-specific device with two bulk
endpoints that carry the same commands and records as RS-232 (``usb-transport.md``, from the
open drivers: shadow-robot/polhemus_ros_driver's udev rule and ``liberty.cpp``, VRPN's
``vrpn_Tracker_LibertyHS``, PiTerm). A device first enumerates at a pre-firmware product ID
and needs the vendor's firmware loaded (fxload, by the lab's udev rule) before it re-enumerates
at its working ID; that firmware is the vendor's and does not come with mocapd.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

POLHEMUS_VID = 0x0F44


@dataclass(frozen=True)
class UsbModel:
    """One tracker model as it appears on USB once its firmware runs."""

    name: str
    vid: int
    pid: int
    out_ep: int
    in_ep: int
    drivers: tuple[str, ...]
    """The drivers whose records it sends."""
    pre_firmware_pid: int
    firmware: str
    """The vendor's firmware file (on the lab's Polhemus driver CD) that fxload loads."""

    @property
    def ident(self) -> str:
        return f"{self.vid:04x}:{self.pid:04x}"


_V = POLHEMUS_VID
USB_MODELS: tuple[UsbModel, ...] = (
    UsbModel("LIBERTY", _V, 0xFF12, 0x02, 0x82, ("liberty",), 0xFF11, "LbtyUsb.hex"),
    UsbModel("LIBERTY HS", _V, 0xFF20, 0x04, 0x88, ("liberty",), 0xFF21, "LbtyUsbHS.hex"),
    UsbModel("PATRIOT", _V, 0xEF12, 0x02, 0x82, ("patriot",), 0xEF11, "PatriotUSB.hex"),
    UsbModel("PATRIOT HS", _V, 0xEF20, 0x04, 0x88, ("patriot",), 0xEF21, "PatriotUSB2.hex"),
)


@dataclass(frozen=True)
class UsbPort:
    """A parsed ``tracker.port`` naming a USB device: the first of the driver's models
    (``usb``), one vendor:product ID (``usb:0f44:ff20``), or one bus and address as
    ``lsusb`` prints them (``usb:003/007``)."""

    text: str
    ident: tuple[int, int] | None = None
    bus_address: tuple[int, int] | None = None


_IDENT = re.compile(r"usb:([0-9a-fA-F]{4}):([0-9a-fA-F]{4})")
_BUS = re.compile(r"usb:(\d{1,3})/(\d{1,3})")


def is_usb_port(text: str) -> bool:
    return text == "usb" or text.startswith("usb:")


def parse_usb_port(text: str) -> UsbPort:
    """The USB port ``text`` names; ValueError saying the accepted forms otherwise."""
    if text == "usb":
        return UsbPort(text)
    if m := _IDENT.fullmatch(text):
        return UsbPort(text, ident=(int(m[1], 16), int(m[2], 16)))
    if m := _BUS.fullmatch(text):
        return UsbPort(text, bus_address=(int(m[1]), int(m[2])))
    raise ValueError(
        f"{text!r} is not a USB port: give usb (the first tracker found), usb:VID:PID "
        "(e.g. usb:0f44:ff20) or usb:BUS/ADDRESS (e.g. usb:003/007, as lsusb prints them)"
    )


def models_for(driver: str) -> tuple[UsbModel, ...]:
    """The USB models that carry ``driver``'s records (none: it has no USB transport here)."""
    return tuple(m for m in USB_MODELS if driver in m.drivers)


def usb_port_problem(driver: str, text: str) -> str | None:
    """What is wrong with ``tracker.port: text`` for ``driver``, or None."""
    try:
        port = parse_usb_port(text)
    except ValueError as exc:
        return str(exc)
    models = models_for(driver)
    if not models:
        have = sorted({d for m in USB_MODELS for d in m.drivers})
        return f"the {driver} driver has no USB transport (drivers with one: {', '.join(have)})"
    if port.ident is not None and port.ident not in {(m.vid, m.pid) for m in models}:
        known = ", ".join(f"{m.ident} ({m.name})" for m in models)
        pre = {(m.vid, m.pre_firmware_pid): m for m in models}.get(port.ident)
        if pre is not None:
            return (
                f"{text} is the {pre.name} before its firmware is loaded; name its working "
                f"ID usb:{pre.ident}"
            )
        return f"{text} is not a {driver} tracker's USB ID (known: {known})"
    return None
