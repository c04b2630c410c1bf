"""``tracker.port`` naming a USB tracker: the forms taken, and the errors that name the key."""

from __future__ import annotations

import pytest

from mocapd.config import ConfigError, parse_config
from mocapd.drivers.usb_ids import parse_usb_port

CONFIG = "tracker: {{driver: {driver}, port: '{port}'}}\n"


@pytest.mark.parametrize(
    ("text", "ident", "bus_address"),
    [("usb", None, None), ("usb:0f44:FF20", (0x0F44, 0xFF20), None), ("usb:003/007", None, (3, 7))],
)
def test_the_three_forms(text: str, ident: object, bus_address: object) -> None:
    port = parse_usb_port(text)
    assert (port.ident, port.bus_address) == (ident, bus_address)


@pytest.mark.parametrize(
    ("driver", "port", "says"),
    [
        ("fastrak", "usb", "the fastrak driver has no USB transport"),
        ("flock", "usb", "the flock driver has no USB transport"),
        ("liberty", "usb:0f44:ef20", "is not a liberty tracker's USB ID"),
        ("liberty", "usb:0f44:ff21", "before its firmware is loaded; name its working ID"),
        ("patriot", "usb:1/2/3", "is not a USB port: give usb"),
    ],
)
def test_a_port_the_driver_cannot_use_is_refused_naming_the_key(
    driver: str, port: str, says: str
) -> None:
    with pytest.raises(ConfigError) as err:
        parse_config(CONFIG.format(driver=driver, port=port))
    assert err.value.key == "tracker.port"
    assert says in err.value.problem


def test_a_usb_port_of_the_driver_is_taken() -> None:
    for driver, port in (
        ("liberty", "usb"),
        ("liberty", "usb:0f44:ff12"),
        ("patriot", "usb:0f44:ef20"),
    ):
        assert parse_config(CONFIG.format(driver=driver, port=port)).tracker.port == port
