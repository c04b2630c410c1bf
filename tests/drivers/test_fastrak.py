"""FASTRAK IEEE binary: the reference's examples, resync, status letters, set-up, emulator."""

from __future__ import annotations

from typing import Any

import pytest

from mocapd.drivers.base import DeviceSettings, Record, Rejected, Resync, UnexpectedReply
from mocapd.drivers.registry import get_driver
from mocapd.emulator.device import MotionSamples
from mocapd.emulator.models import make_device
from mocapd.emulator.motion import generated_arm

FASTRAK = get_driver("fastrak")

# tracker-protocols.md 1.9
F1 = bytes.fromhex(
    "30 31 20 00 00 20 41 00 00 B0 C0 00 00 A2 41"
    " 00 00 80 3F 00 00 00 00 00 00 00 00 00 00 00 00 20"
)
F1_SETTINGS = DeviceSettings(stations=(1,), units="in", output=(2, 11, 0))
F1_RECORD = Record(1, position=(10.0, -5.5, 20.25), quaternion=(1.0, 0.0, 0.0, 0.0))
F2 = bytes.fromhex(
    "30 32 20 00 00 C0 3F 00 00 00 40 00 00 50 C0 00 00 B4 42 00 00 34 C2 00 00 00 00 0D 0A"
)
F2_SETTINGS = DeviceSettings(stations=(1, 2), units="in", output=(2, 4, 1))
F2_RECORD = Record(2, position=(1.5, 2.0, -3.25), euler=(90.0, -45.0, 0.0))


def test_f1_vrpn_list() -> None:
    assert FASTRAK.decoder(F1_SETTINGS).feed(F1) == [F1_RECORD]
    assert FASTRAK.encoder(F1_SETTINGS).encode(F1_RECORD) == F1


def test_f2_crlf_list() -> None:
    assert FASTRAK.decoder(F2_SETTINGS).feed(F2) == [F2_RECORD]
    assert FASTRAK.encoder(F2_SETTINGS).encode(F2_RECORD) == F2


def test_16_bit_items_are_refused_because_the_sources_disagree_on_their_scale() -> None:
    # F3 (list 18,19,1) decodes to values a factor 2 apart under VESS's and Gobbi's scales
    # (reference 1.5); neither is confirmed, so the driver takes only the IEEE items.
    assert FASTRAK.validate(DeviceSettings(output=(18, 19, 1))) == [
        "output: item 18 unknown or not supported",
        "output: item 19 unknown or not supported",
    ]


def test_status_letter_is_kept_and_reported() -> None:
    data = F1[:2] + b"B" + F1[3:]
    (record,) = FASTRAK.decoder(F1_SETTINGS).feed(data)
    assert isinstance(record, Record) and record.error == ord("B")
    fault = FASTRAK.record_fault(record)
    assert fault is not None and "'B'" in fault
    assert FASTRAK.record_fault(F1_RECORD) is None
    assert FASTRAK.encoder(F1_SETTINGS).encode(record) == data


def test_bad_status_byte_and_garbage_are_reported() -> None:
    bad = F1[:2] + b"\x07" + F1[3:]
    events = FASTRAK.decoder(F1_SETTINGS).feed(b"junk" + bad + F1)
    assert events[0] == Resync(4, "no '0' record start")
    assert isinstance(events[1], Rejected) and "status byte 0x07" in events[1].reason
    assert sum(getattr(e, "nbytes", 0) + getattr(e, "skipped", 0) for e in events) == 4 + len(F1)
    assert events[-1] == F1_RECORD


def test_cut_record_is_caught_by_the_next_record_inside() -> None:
    settings = DeviceSettings(stations=(1, 2), output=(2, 4, 11, 0))
    enc = FASTRAK.encoder(settings)
    a = Record(1, position=(1.0, 2.0, 3.0), euler=(4.0, 5.0, 6.0), quaternion=(1.0, 0, 0, 0))
    b = a._replace(station=2)
    full_a, full_b = enc.encode(a), enc.encode(b)
    for keep in range(1, len(full_a)):
        events = FASTRAK.decoder(settings).feed(full_a[:keep] + full_b + full_a)
        records = [e for e in events if isinstance(e, Record)]
        assert records == [b, a], keep


def test_a_list_without_terminator_is_refused() -> None:
    # A 3-byte header and no length field: without a terminator, an intact record whose bytes
    # hold a pseudo-header cannot be told from a record cut short (the long fuzz run found one).
    problem = "output: a FASTRAK list must end with item 0 (space) or 1 (CR LF)"
    assert FASTRAK.validate(DeviceSettings(output=(2, 4, 11))) == [problem]
    with pytest.raises(ValueError, match="must end with item 0"):
        FASTRAK.decoder(DeviceSettings(output=(2, 4, 11)))


def test_a_record_holding_a_pseudo_header_is_kept_when_the_next_record_confirms_it() -> None:
    # x = float32 with bytes 88 30 31 20: "0", station "1", status " " inside the payload.
    import struct

    settings = DeviceSettings(stations=(1, 2), output=(2, 4, 11, 1))
    (x,) = struct.unpack("<f", bytes.fromhex("88 30 31 20"))
    rec = Record(1, position=(x, 2.0, 3.0), euler=(4.0, 5.0, 6.0), quaternion=(1.0, 0, 0, 0))
    data = FASTRAK.encoder(settings).encode(rec) * 3
    decoder = FASTRAK.decoder(settings)
    assert decoder.feed(data) == [rec] * 2
    # The last one waits: its pseudo-header's record would end past the bytes received.
    assert decoder.pending == len(data) // 3
    assert decoder.flush() == [rec]


def test_flush_decides_on_what_is_held_back() -> None:
    decoder = FASTRAK.decoder(F1_SETTINGS)
    assert decoder.feed(F1[:20]) == []
    assert decoder.pending == 20
    assert decoder.flush() == [Rejected(20, "input ended inside a record", 1)]
    assert decoder.pending == 0


def _device() -> Any:
    motion = generated_arm(seconds=1.0, rate_hz=120.0, n_stations=4, seed=2)
    stations = (1, 2, 3, 4)
    return make_device("fastrak", None, stations, MotionSamples(motion, stations, True), 0.0)


def test_setup_against_the_emulated_fastrak() -> None:
    device = _device()
    settings = DeviceSettings(stations=(1, 2, 3, 4), units="cm", output=(2, 11, 0))
    assert device.receive(b"P", 0.1).startswith(b"01 ")
    for step in FASTRAK.setup(settings):
        reply = device.receive(step.send, 0.2)
        if step.expect is not None:
            assert step.expect(reply) == len(reply), step.description
    assert device.rate_hz == 30.0
    frame = device.frame(device.next_due())
    records = FASTRAK.decoder(settings).feed(b"".join(r.data for r in frame.records))
    assert [r.station for r in records if isinstance(r, Record)] == [1, 2, 3, 4]


def test_setup_notices_a_station_without_a_receiver() -> None:
    settings = DeviceSettings(stations=(1, 2, 3, 4), output=(2, 11, 0))
    steps = FASTRAK.setup(settings)
    motion = generated_arm(seconds=1.0, rate_hz=120.0, n_stations=2, seed=2)
    device = make_device("fastrak", None, (1, 2), MotionSamples(motion, (1, 2), True), 0.0)
    with pytest.raises(UnexpectedReply, match="station 3 is not active"):
        for step in steps:
            reply = device.receive(step.send, 0.2)
            if step.expect is not None:
                step.expect(reply)


def test_long_fuzz_case_intact_record_with_a_pseudo_record_then_garbage() -> None:
    # Found by bench/fuzz_long.py (fastrak, stream seed 496433279277218161): 4 garbage bytes,
    # a station-4 record whose bytes at +8 read "0", "4", "B" and make a valid record that ends
    # on a 0x20, 5 garbage bytes, then a station-3 and a station-1 record. The pseudo-record
    # at +8 holds the station-3 record, which the next one confirms, so it is the coincidence
    # and the station-4 record is whole.
    data = bytes.fromhex(
        "2167d983303420a4026c427230344281e1ee427b129c3ef4aa63bf269c46bf264b41bf20bf56070655"
        "3033205e32dc3fff5311c3404022c225092bbeb3b9273dce58b33e611793be20"
        "3031206806b040d57f8ec21090f142aa238b3e54f3553eb23f133d847671bf20"
    )
    settings = DeviceSettings(stations=(1, 2, 3, 4), output=(2, 11, 0))
    decoder = FASTRAK.decoder(settings)
    events = decoder.feed(data) + decoder.flush()
    assert [type(e).__name__ for e in events] == ["Resync", "Record", "Resync", "Record", "Record"]
    assert [e.station for e in events if isinstance(e, Record)] == [4, 3, 1]
    assert [e.skipped for e in events if isinstance(e, Resync)] == [4, 5]


def test_long_fuzz_case_pseudo_record_overlapping_a_cut_record_and_the_next() -> None:
    # Found by bench/fuzz_long.py (fastrak, stream seed 2114776376202330206): a station-2
    # record whose bytes at +8 make a valid station-1 pseudo-record, then a station-1 record
    # cut after 5 bytes, a station-3 record, and a record whose '0' was flipped. The pseudo-
    # record overlaps the station-3 record, which starts after the station-2 one ends, so the
    # reading "station 2 whole, the 5 bytes cut short, station 3 whole" wins.
    data = bytes.fromhex(
        "30322097f1eb42423031425cfb5dc28177da3d4efa6dbeae20f2bec18138bf20"
        "3031201697"
        "303320ee1310c39d5e7a42fe7d4041731f7cbe32d177bfe52dce3ef4a45f3d20"
        "20332014061cc2a138a6412cbabc429f9210bf3b146e3ebe29203e3e6228bf20"
    )
    settings = DeviceSettings(stations=(1, 2, 3, 4), output=(2, 11, 0))
    decoder = FASTRAK.decoder(settings)
    events = decoder.feed(data) + decoder.flush()
    assert [e.station for e in events if isinstance(e, Record)] == [2, 3]
    assert [e.nbytes for e in events if isinstance(e, Rejected)] == [5]
    assert [e.skipped for e in events if isinstance(e, Resync)] == [32]
