"""Device controls (hemisphere, alignment, boresight, tip offset, stylus) per driver.

For each driver and control: the set-up sends it; played against the emulated device, the
decoded stream changes as the device's physics says (checked against the motion the emulator
was told to play, transformed by the equations here); a set-up without it is caught or shows
the difference; a configuration the device cannot take is refused naming the key.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from mocapd.config import ConfigError, parse_config
from mocapd.drivers.base import (
    Alignment,
    DeviceSettings,
    Record,
    SetupStep,
    StationControls,
    UnexpectedReply,
)
from mocapd.drivers.registry import get_driver
from mocapd.emulator.device import MotionSamples
from mocapd.emulator.models import make_device
from mocapd.emulator.motion import generated_arm
from mocapd.interp import euler_to_matrix, quat_to_matrix

STATIONS = (1, 2)
RATE = 240.0
MOTION = generated_arm(seconds=3.0, rate_hz=RATE, n_stations=2, seed=7)
SETUP_AT = 0.1
"""Time of the set-up: the boresight takes the pose shown then."""
BASE: dict[str, DeviceSettings] = {
    "liberty": DeviceSettings(stations=STATIONS, units="cm", output=(2, 7, 8, 9, 10, 0)),
    "patriot": DeviceSettings(stations=STATIONS, units="cm", output=(2, 7, 10, 1)),
    "fastrak": DeviceSettings(stations=STATIONS, units="cm", output=(2, 11, 16, 1)),
    "flock": DeviceSettings(stations=STATIONS, record="pos_quat", full_scale_in=72),
}
POLHEMUS = ("liberty", "patriot", "fastrak")
CM = {"liberty": 1.0, "patriot": 1.0, "fastrak": 1.0, "flock": 1 / 2.54}
"""Device unit per cm."""
TOL = {"liberty": 1e-4, "patriot": 1e-4, "fastrak": 1e-4, "flock": 72 / 8192 * 2.54}
"""Position tolerance in cm: float32, or the Flock's 14-bit words at 72 in."""
QTOL = {"liberty": 1e-5, "patriot": 1e-5, "fastrak": 1e-5, "flock": 4 / 8192}


def settings(driver: str, **controls: Any) -> DeviceSettings:
    return replace(BASE[driver], controls=((1, StationControls(**controls)),))


def play(device: Any, steps: Sequence[SetupStep], now: float = SETUP_AT) -> None:
    for step in steps:
        reply = device.receive(step.send, now)
        if step.expect is not None:
            used = step.expect(reply)
            assert used is not None, f"{step.description}: no complete reply in {reply!r}"


def stream(
    driver: str,
    s: DeviceSettings,
    n: int = 40,
    presses: dict[int, list[tuple[int, int]]] | None = None,
    steps: Sequence[SetupStep] | None = None,
) -> list[tuple[int, dict[int, Record]]]:
    """Set the emulated device up with ``steps`` (the driver's by default) and decode ``n``
    streamed frames: (motion frame, records by station)."""
    samples = MotionSamples(MOTION, STATIONS, loop=True)
    device = make_device(driver, None, STATIONS, samples, 0.0, RATE)
    device.presses = presses or {}
    play(device, get_driver(driver).setup(s) if steps is None else steps)
    decoder = get_driver(driver).decoder(s)
    out = []
    for _ in range(n):
        frame = device.frame(device.next_due())
        records = decoder.feed(b"".join(r.data for r in frame.records))
        assert all(isinstance(r, Record) for r in records), records
        out.append((frame.motion_frame, {r.station: r for r in records}))
    return out


def rotation(r: Record) -> Any:
    assert r.quaternion is not None
    return quat_to_matrix(np.array(r.quaternion))


def check(
    driver: str, frames: list[tuple[int, dict[int, Record]]], want_p: Any, want_r: Any
) -> None:
    """Station 1's positions (cm) and rotations equal ``want_p(m)``, ``want_r(m)``."""
    for m, records in frames:
        rec = records[1]
        assert rec.position is not None
        got = np.array(rec.position) / CM[driver]
        np.testing.assert_allclose(got, want_p(m), atol=TOL[driver], rtol=1e-5)
        np.testing.assert_allclose(rotation(rec), want_r(m), atol=QTOL[driver])


def sent(driver: str, s: DeviceSettings) -> list[bytes]:
    return [step.send for step in get_driver(driver).setup(s)]


P = MOTION.positions[:, 0]
R = MOTION.rotations[:, 0]


@pytest.mark.parametrize("driver", [*POLHEMUS, "flock"])
def test_wrong_hemisphere_mirrors_positions_as_the_device_would(driver: str) -> None:
    h = np.array([-1.0, 0.0, 0.0])  # the motion crosses x = 0: some frames flip, some not
    s = settings(driver, hemisphere="-x")
    expected = {b"H1,-1,0,0\r"} if driver in POLHEMUS else {b"\xf1L\x00\x01"}
    assert expected <= set(sent(driver, s))
    frames = stream(driver, s, n=2 * int(RATE))
    mirrored = [m for m, _ in frames if P[m] @ h < 0]
    assert 0 < len(mirrored) < len(frames), "the test motion must cross the hemisphere"
    check(driver, frames, lambda m: P[m] if P[m] @ h >= 0 else -P[m], lambda m: R[m])


@pytest.mark.parametrize("driver", POLHEMUS)
def test_hemisphere_tracking_follows_the_sensor_across(driver: str) -> None:
    s = settings(driver, hemisphere="track")
    assert b"H1,0,0,0\r" in sent(driver, s)
    check(driver, stream(driver, s, n=2 * int(RATE)), lambda m: P[m], lambda m: R[m])


@pytest.mark.parametrize("driver", [*POLHEMUS, "flock"])
def test_a_setup_that_forgot_the_hemisphere_is_caught_by_its_read_back(driver: str) -> None:
    s = settings(driver, hemisphere="-x")
    steps = get_driver(driver).setup(s)
    forgot = [st for st in steps if not st.send.startswith((b"H1,", b"\xf1L"))]
    assert len(forgot) == len(steps) - 1
    with pytest.raises((AssertionError, UnexpectedReply)):
        stream(driver, s, steps=forgot)


ALIGN = Alignment(origin=(5.0, -3.0, 2.0), angles=(30.0, 10.0, -20.0))


@pytest.mark.parametrize("driver", POLHEMUS)
def test_alignment_gives_positions_and_orientations_in_the_new_frame(driver: str) -> None:
    s = settings(driver, alignment=ALIGN)
    a = euler_to_matrix(np.array(ALIGN.angles))
    o = np.array(ALIGN.origin)
    assert any(c.startswith(b"A1,5,-3,2,") for c in sent(driver, s))
    check(driver, stream(driver, s), lambda m: a.T @ (P[m] - o), lambda m: a.T @ R[m])


def test_flock_reference_frame_turns_the_orientation_only() -> None:
    angles = (30.0, 10.0, -20.0)
    s = settings("flock", alignment=Alignment(angles=angles))
    words = b"".join(round(v * 32768 / 180).to_bytes(2, "little", signed=True) for v in angles)
    assert b"\xf1r" + words in sent("flock", s)
    a = euler_to_matrix(np.array(angles))
    check("flock", stream("flock", s), lambda m: P[m], lambda m: a.T @ R[m])


@pytest.mark.parametrize("driver", POLHEMUS)
def test_boresight_makes_the_pose_at_setup_read_as_the_reference_angles(driver: str) -> None:
    ref = (10.0, 20.0, 30.0)
    s = settings(driver, boresight=ref)
    steps = get_driver(driver).setup(s)
    assert all(st.once for st in steps if st.send.startswith((b"B1", b"G1")))
    m0 = math.floor(SETUP_AT * RATE)  # the cycle shown at the set-up
    c = R[m0].T @ euler_to_matrix(np.array(ref))
    frames = stream(driver, s)
    check(driver, frames, lambda m: P[m], lambda m: R[m] @ c)
    plain = stream(driver, BASE[driver])
    assert not np.allclose(rotation(frames[0][1][1]), rotation(plain[0][1][1]), atol=1e-3)


@pytest.mark.parametrize("driver", POLHEMUS)
def test_tip_offset_reports_the_tip(driver: str) -> None:
    tip = (0.0, 1.5, -12.0)
    s = settings(driver, tip_offset=tip)
    assert b"N1,0,1.5,-12\r" in sent(driver, s)
    check(driver, stream(driver, s), lambda m: P[m] + R[m] @ np.array(tip), lambda m: R[m])


@pytest.mark.parametrize("driver", [*POLHEMUS, "flock"])
def test_stylus_button_state_is_decoded_frame_by_frame(driver: str) -> None:
    s = replace(BASE[driver], controls=tuple((st, StationControls(stylus=True)) for st in STATIONS))
    frames = stream(driver, s, n=12, presses={1: [(3, 6)], 2: [(9, 9)]})
    got = [(records[1].button, records[2].button) for _, records in frames]
    assert got == [(int(3 <= i <= 6), int(i == 9)) for i in range(12)]


def test_fastrak_stylus_needs_its_function_command() -> None:
    s = settings("fastrak", stylus=True)
    steps = get_driver("fastrak").setup(s)
    assert b"e1,0\r" in [st.send for st in steps]
    forgot = [st for st in steps if not st.send.startswith(b"e1,")]
    frames = stream("fastrak", s, n=8, presses={1: [(0, 7)]}, steps=forgot)
    assert {records[1].button for _, records in frames} == {0}


@pytest.mark.parametrize(
    ("driver", "controls", "key"),
    [
        ("flock", {"boresight": (0.0, 0.0, 0.0)}, "controls.1.boresight"),
        ("flock", {"tip_offset": (0.0, 0.0, 1.0)}, "controls.1.tip_offset"),
        ("flock", {"hemisphere": "track"}, "controls.1.hemisphere"),
        ("flock", {"alignment": Alignment(origin=(1.0, 0.0, 0.0))}, "controls.1.alignment.origin"),
        ("flock", {"stylus": True}, "controls.2.stylus"),
        ("liberty", {"stylus": True}, "controls.1.stylus"),
        ("fastrak", {"stylus": True}, "controls.1.stylus"),
    ],
)
def test_controls_the_device_cannot_take_are_refused_naming_the_key(
    driver: str, controls: dict[str, Any], key: str
) -> None:
    base = BASE[driver]
    if driver != "flock":  # a list without the button item
        base = replace(base, output=tuple(i for i in base.output if i not in (10, 16)))
    s = replace(base, controls=((1, StationControls(**controls)),))
    problems = get_driver(driver).validate(s)
    assert any(p.startswith(key + ": ") for p in problems), problems


CONFIG = """
tracker:
  driver: {driver}
  stations: [1, 2]
  units: mm
  controls:
    1: {controls}
"""


def test_check_config_names_the_key_of_a_control_the_device_lacks() -> None:
    with pytest.raises(ConfigError) as err:
        parse_config(CONFIG.format(driver="flock", controls="{boresight: [0, 0, 0]}"))
    assert err.value.key == "tracker.controls.1.boresight"
    with pytest.raises(ConfigError) as err:
        parse_config(CONFIG.format(driver="liberty", controls="{hemisphere: west}"))
    assert err.value.key == "tracker.controls.1.hemisphere"
    with pytest.raises(ConfigError) as err:
        parse_config(CONFIG.format(driver="liberty", controls="{stylus: true}"))
    assert err.value.key == "tracker.controls.1.stylus"


def test_control_lengths_are_taken_in_the_published_unit() -> None:
    text = CONFIG.format(
        driver="liberty", controls="{tip_offset: [0, 0, 25], alignment: {origin: [10, 0, 0]}}"
    )
    c = parse_config(text).tracker.device_settings().station_controls(1)
    assert c.tip_offset == (0.0, 0.0, 2.5)  # mm published, cm on the device
    assert c.alignment is not None and c.alignment.origin == (1.0, 0.0, 0.0)
    flock = parse_config(
        CONFIG.format(driver="flock", controls="{alignment: {angles: [0, 0, 90]}}")
    ).tracker.device_settings()
    assert flock.station_controls(1).alignment == Alignment(angles=(0.0, 0.0, 90.0))
