"""Drivers by name: the one place that knows which families exist.

A :class:`Driver` bundles what the daemon needs of a tracker family: its sans-I/O decoder and
encoder, the set-up and stop conversations, the unit of positions and the meaning of the
device's error byte. The daemon never imports a family module; it asks :func:`get_driver`.
"""

from __future__ import annotations

from typing import Literal, Protocol

from mocapd.drivers.base import Decoder, DeviceSettings, Encoder, Record, SetupStep, ValueCode
from mocapd.drivers.fastrak import FastrakDriver
from mocapd.drivers.flock import FlockDriver
from mocapd.drivers.liberty import LibertyDriver


class Driver(Protocol):
    """A tracker family (see ``docs/architecture.md``)."""

    name: str
    models: tuple[str, ...]
    """The device models this driver speaks to (``DeviceSettings.model``); the first is the
    default."""
    default_baud: int
    default_rate_hz: float
    has_frame_count: bool

    def decoder(self, settings: DeviceSettings, *, packed: bool = False) -> Decoder:
        """``packed``: emit :class:`~mocapd.drivers.base.PackedRecords` for runs of whole
        fixed-size records where the family has them (the daemon's batch form), records
        otherwise."""
        ...

    def encoder(self, settings: DeviceSettings) -> Encoder: ...
    def setup(self, settings: DeviceSettings) -> list[SetupStep]: ...
    def stop(self, settings: DeviceSettings) -> list[SetupStep]: ...
    def position_unit(self, settings: DeviceSettings) -> Literal["cm", "in"]: ...
    def record_fault(self, record: Record) -> str | None: ...
    def validate(self, settings: DeviceSettings) -> list[str]: ...
    def value_code(self, settings: DeviceSettings) -> ValueCode:
        """How the records' values travel (what a flipped bit can make of them)."""
        ...

    def rate_hz(self, settings: DeviceSettings) -> float:
        """Frames a second the device sends with ``settings`` (a frame: one record of each
        station), the default ``tracker.rate_hz``."""
        ...


_DRIVERS: dict[str, Driver] = {
    d.name: d
    for d in (
        LibertyDriver("liberty", ("liberty", "latus")),
        LibertyDriver("patriot", ("patriot",)),
        FastrakDriver(),
        FlockDriver(),
    )
}


def driver_names() -> list[str]:
    """The registered driver names, sorted."""
    return sorted(_DRIVERS)


def get_driver(name: str) -> Driver:
    """The driver called ``name``; ``KeyError`` naming the known ones otherwise."""
    try:
        return _DRIVERS[name]
    except KeyError:
        raise KeyError(f"unknown driver {name!r}; known: {', '.join(driver_names())}") from None


def frame_bytes(driver: Driver, settings: DeviceSettings) -> int:
    """Bytes of one frame of ``settings.stations`` as the device sends it: a record per station
    with every field set, of which the encoder writes the ones the output list names (the
    chunks of a raw capture; the frames one read of a port can bring)."""
    enc = driver.encoder(settings)
    total = 0
    for s in settings.stations:
        record = Record(station=s, position=(0.0, 0.0, 0.0), euler=(0.0, 0.0, 0.0),
                        quaternion=(1.0, 0.0, 0.0, 0.0), timestamp_ms=0, frame_count=0,
                        distortion=0, button=0)  # fmt: skip
        total += len(enc.encode(record))
    return total
