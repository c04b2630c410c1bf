"""Which emulated device plays which driver name."""

from __future__ import annotations

from collections.abc import Callable

from mocapd.drivers.liberty import MODELS as LIBERTY_MODELS
from mocapd.drivers.registry import get_driver
from mocapd.emulator.device import DeviceModel, MotionSamples
from mocapd.emulator.fastrak_device import FastrakDevice
from mocapd.emulator.flock_device import FlockDevice
from mocapd.emulator.liberty_device import LibertyDevice

DeviceFactory = Callable[[str, tuple[int, ...], MotionSamples, float, float | None], DeviceModel]


def _liberty(
    model: str, stations: tuple[int, ...], samples: MotionSamples, now: float, rate: float | None
) -> DeviceModel:
    return LibertyDevice(LIBERTY_MODELS[model], stations, samples, now, rate)


def _fastrak(
    model: str, stations: tuple[int, ...], samples: MotionSamples, now: float, rate: float | None
) -> DeviceModel:
    return FastrakDevice(stations, samples, now, rate)


def _flock(
    model: str, stations: tuple[int, ...], samples: MotionSamples, now: float, rate: float | None
) -> DeviceModel:
    return FlockDevice(model, stations, samples, now, rate)


FACTORIES: dict[str, DeviceFactory] = {
    "liberty": _liberty,
    "patriot": _liberty,
    "fastrak": _fastrak,
    "flock": _flock,
}


def emulated_drivers() -> list[str]:
    return sorted(FACTORIES)


def make_device(
    driver: str,
    model: str | None,
    stations: tuple[int, ...],
    samples: MotionSamples,
    now: float,
    rate_hz: float | None = None,
) -> DeviceModel:
    """The emulated device for ``driver`` / ``model`` (``ValueError`` when there is none)."""
    if driver not in FACTORIES:
        raise ValueError(f"--driver: no emulator for {driver!r}; have {', '.join(FACTORIES)}")
    models = get_driver(driver).models
    name = model or models[0]
    if name not in models:
        raise ValueError(f"--model: {name!r} is not a {driver} model ({', '.join(models)})")
    return FACTORIES[driver](name, stations, samples, now, rate_hz)
