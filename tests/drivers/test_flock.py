"""Flock of Birds: the reference's examples, word packing, group mode, set-up, emulator."""

from __future__ import annotations

from typing import Any

import pytest

from mocapd.drivers.base import DeviceSettings, Record, Rejected, Resync, UnexpectedReply
from mocapd.drivers.flock import SATURATED, bytes_to_words, words_to_bytes
from mocapd.drivers.registry import get_driver
from mocapd.emulator.device import MotionSamples
from mocapd.emulator.models import make_device
from mocapd.emulator.motion import generated_arm

FLOCK = get_driver("flock")

# tracker-protocols.md 3.11. The stated inputs are quantised to 14 bits on the wire; the
# records below hold what the bytes decode to (e.g. 9100 * 36 / 32768 = 9.998 in for 10 in).
A1 = bytes.fromhex("E3 11 0E 77 39 04 00 20 00 70 55 0A")
A1_WORDS = [9100, -4552, 2276, 16384, -8192, 5460]
A1_RECORD = Record(
    1,
    position=(9100 * 36 / 32768, -4552 * 36 / 32768, 2276 * 36 / 32768),
    euler=(90.0, -45.0, 5460 * 180 / 32768),
)
A3 = bytes.fromhex("AA 65 2A 0D 2A 05 20 2D 00 00 00 00 20 2D 02")
A3_SETTINGS = DeviceSettings(stations=(1, 2), record="pos_quat", full_scale_in=144)


def test_word_packing_of_a1() -> None:
    assert bytes_to_words(A1) == A1_WORDS
    assert words_to_bytes(A1_WORDS) == A1
    # The words the reference starts from (9102, -4551, 2276...) lose their 2 low bits.
    assert words_to_bytes([9102, -4551, 2276, 16384, -8192, 5461]) == A1


def test_a1_standalone_position_angles() -> None:
    settings = DeviceSettings(stations=(1,))
    assert FLOCK.decoder(settings).feed(A1) == [A1_RECORD]
    assert A1_RECORD.position == pytest.approx((9.998, -5.001, 2.500), abs=5e-4)
    assert FLOCK.encoder(settings).encode(A1_RECORD) == A1
    # Encoding the reference's own inputs gives its bytes: words are rounded, then packed.
    inputs = Record(1, position=(10.0, -5.0, 2.5), euler=(90.0, -45.0, 30.0))
    assert FLOCK.encoder(settings).encode(inputs) == A1


def test_a2_group_mode_adds_the_address() -> None:
    settings = DeviceSettings(stations=(1, 2))
    a2 = A1 + b"\x02"
    assert FLOCK.decoder(settings).feed(a2) == [A1_RECORD._replace(station=2)]
    assert FLOCK.encoder(settings).encode(A1_RECORD._replace(station=2)) == a2
    events = FLOCK.decoder(settings).feed(A1 + b"\x05" + a2)
    assert events[0] == Rejected(13, "group address 5 not configured", None)
    assert events[1:] == [A1_RECORD._replace(station=2)]


def test_a3_position_quaternion_ert_and_the_conjugate() -> None:
    # The bytes carry q = (0.7071, 0, 0, 0.7071) as the Flock sends it; the record holds its
    # conjugate, the sensor-to-transmitter rotation (the reading chosen, see flock.py).
    (record,) = FLOCK.decoder(A3_SETTINGS).feed(A3)
    assert isinstance(record, Record)
    assert record.station == 2
    assert record.position == pytest.approx((-60.01, 29.99, 11.99), abs=5e-3)
    assert record.quaternion == (0.70703125, 0.0, 0.0, -0.70703125)
    assert FLOCK.encoder(A3_SETTINGS).encode(record) == A3


def test_phasing_bit_resync() -> None:
    settings = DeviceSettings(stations=(1,))
    cut = A1[:5]
    flipped = bytes([A1[0]]) + bytes([A1[1] | 0x80]) + A1[2:]
    events = FLOCK.decoder(settings).feed(b"\x01\x02" + cut + flipped + A1)
    assert events[0] == Resync(2, "no phasing bit")
    assert events[1] == Rejected(5, "phasing bit inside the record at +5", None)
    assert events[2] == Rejected(1, "phasing bit inside the record at +1", None)
    assert isinstance(events[3], Rejected) and events[3].nbytes == 11
    assert events[4:] == [A1_RECORD]


def test_saturated_position_is_the_out_of_range_sign() -> None:
    settings = DeviceSettings(stations=(1,))
    far = A1_RECORD._replace(position=(50.0, 0.0, 0.0))  # beyond the 36 in scale
    (record,) = FLOCK.decoder(settings).feed(FLOCK.encoder(settings).encode(far))
    assert isinstance(record, Record) and record.error == SATURATED
    assert FLOCK.record_fault(record) is not None
    assert FLOCK.record_fault(A1_RECORD) is None


def test_implausible_values_are_rejected() -> None:
    settings = DeviceSettings(stations=(1,), record="pos_quat")
    zero_quat = words_to_bytes([0, 0, 0, 0, 0, 0, 0])
    (event,) = FLOCK.decoder(settings).feed(zero_quat)
    assert isinstance(event, Rejected) and "quaternion norm 0.000" in event.reason


def test_host_command_bytes_match_the_reference() -> None:
    steps = FLOCK.setup(DeviceSettings(stations=(1, 2, 3), full_scale_in=144, model="fob-ert"))
    sent = [s.send for s in steps]
    assert sent[0] == b"\x42"  # POINT
    assert b"\x50\x32\x03" in sent  # auto-config 3 units
    assert b"\xf2\x59" in sent  # to bird 2, POSITION/ANGLES
    assert b"\x50\x23\x01" in sent  # group mode on
    assert b"\x4f\x24" in sent  # examine flock status
    assert sent[-1] == b"\x40"  # STREAM


def _device(stations: tuple[int, ...], model: str = "fob") -> Any:
    motion = generated_arm(seconds=1.0, rate_hz=100.0, n_stations=len(stations), seed=5)
    samples = MotionSamples(motion, stations, loop=True)
    return make_device("flock", model, stations, samples, 0.0)


def _play(device: Any, settings: DeviceSettings) -> None:
    for step in FLOCK.setup(settings):
        reply = device.receive(step.send, 0.3)
        if step.expect is not None:
            assert step.expect(reply) == len(reply), step.description


@pytest.mark.parametrize(
    "settings",
    [
        DeviceSettings(stations=(1, 2, 3), record="pos_quat", full_scale_in=72),
        DeviceSettings(stations=(1, 2), full_scale_in=144, model="fob-ert"),
        DeviceSettings(stations=(1,)),
    ],
)
def test_setup_against_the_emulated_flock(settings: DeviceSettings) -> None:
    device = _device(settings.stations, settings.model or "fob")
    if len(settings.stations) > 1:  # a flock streams only once auto-configured
        assert device.receive(b"@", 0.0) == b""
        assert device.next_due() is None
    _play(device, settings)
    frame = device.frame(device.next_due())
    records = FLOCK.decoder(settings).feed(b"".join(r.data for r in frame.records))
    assert [r.station for r in records if isinstance(r, Record)] == list(settings.stations)


def test_flock_not_auto_configured_is_caught() -> None:
    settings = DeviceSettings(stations=(1, 2, 3))
    device = _device((1, 2, 3))
    steps = [s for s in FLOCK.setup(settings) if not s.send.startswith(b"\x50\x32")]
    with pytest.raises(UnexpectedReply, match="bird 1 is not accessible"):
        for step in steps:
            reply = device.receive(step.send, 0.3)
            if step.expect is not None:
                step.expect(reply)
    assert device.receive(b"\x4f\x0a", 0.4) == b"\x09"  # error 9: not initialised


def test_bird_status_word_a4() -> None:
    device = _device((1,))
    _play(device, DeviceSettings(stations=(1,)))
    # Master, initialised, running, mode 4 (POSITION/ANGLES), bit 0 (streaming): 0xD009.
    assert device.receive(b"\x4f\x00", 0.5) == b"\x09\xd0"


def test_scale_mismatch_is_caught_by_the_scaling_check() -> None:
    device = _device((1,), "fob")
    settings = DeviceSettings(stations=(1,), full_scale_in=72)
    steps = [s for s in FLOCK.setup(settings) if not s.send.startswith(b"P\x03")]
    with pytest.raises(UnexpectedReply, match="scaling is 36 in, want 72 in"):
        for step in steps:
            reply = device.receive(step.send, 0.3)
            if step.expect is not None:
                step.expect(reply)
