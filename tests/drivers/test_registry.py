"""The driver registry: names, lookup errors, the Driver protocol's promises for each driver,
the size of a frame."""

from __future__ import annotations

import pytest

from mocapd.drivers.base import DeviceSettings
from mocapd.drivers.registry import driver_names, frame_bytes, get_driver
from mocapd.emulator.device import MotionSamples, set_up
from mocapd.emulator.models import make_device
from mocapd.emulator.motion import generated_arm

DEFAULTS = {
    "liberty": DeviceSettings(stations=(1, 2), output=(2, 7, 8, 9, 0)),
    "patriot": DeviceSettings(stations=(1, 2), output=(2, 4, 1)),
    "fastrak": DeviceSettings(stations=(1, 2), output=(2, 11, 0)),
    "flock": DeviceSettings(stations=(1, 2)),
}


def test_names() -> None:
    assert driver_names() == ["fastrak", "flock", "liberty", "patriot"]


def test_unknown_driver_names_the_known_ones() -> None:
    with pytest.raises(KeyError, match="known: fastrak, flock, liberty, patriot"):
        get_driver("isotrak")


@pytest.mark.parametrize("name", sorted(DEFAULTS))
def test_each_driver_is_consistent(name: str) -> None:
    driver = get_driver(name)
    settings = DEFAULTS[name]
    assert driver.name == name
    assert driver.validate(settings) == []
    assert driver.models and driver.default_baud > 0 and driver.default_rate_hz > 0
    steps = driver.setup(settings)
    assert steps[-1].expect is None  # the start command; nothing to wait for
    assert any(s.expect is not None for s in steps)  # the set-up is verified
    assert driver.stop(settings)
    assert driver.position_unit(settings) in ("cm", "in")
    assert driver.has_frame_count == (name in ("liberty", "patriot"))
    assert driver.validate(DeviceSettings(stations=()))[-1] == "stations: none given"


FRAMES = [
    ("liberty", DeviceSettings(stations=(1, 2, 3), output=(2, 4, 8, 9, 1))),
    ("liberty", DeviceSettings(stations=(1,), output=(2, 7, 8, 9, 10, 1))),
    ("patriot", DeviceSettings(stations=(1, 2), output=(2, 4, 1))),
    ("fastrak", DeviceSettings(stations=(1, 2), output=(2, 4, 16, 1))),
    ("flock", DeviceSettings(stations=(1, 2))),
    ("flock", DeviceSettings(stations=(1, 2, 3), record="pos_quat")),
]


@pytest.mark.parametrize(("name", "settings"), FRAMES)
def test_frame_bytes_is_what_the_device_sends_a_frame(name: str, settings: DeviceSettings) -> None:
    # the truth: a frame of the emulated device, set up by the driver's own conversation
    motion = generated_arm(seconds=1.0, rate_hz=60.0, n_stations=len(settings.stations), seed=2)
    samples = MotionSamples(motion, settings.stations, loop=True)
    device = make_device(name, None, settings.stations, samples, 0.0)
    set_up(device, get_driver(name).setup(settings))
    frame = device.frame(device.next_due())
    assert frame is not None
    sent = sum(len(r.data) for r in frame.records)
    assert frame_bytes(get_driver(name), settings) == sent
