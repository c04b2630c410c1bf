"""LIBERTY / PATRIOT / LATUS: the reference's worked examples, round trips, resync, faults."""

from __future__ import annotations

import math
import struct

import pytest

from mocapd.drivers.base import DeviceSettings, Record, Rejected, Reply, Resync
from mocapd.drivers.liberty import CMD_SINGLE, MODELS, encode_active_stations
from mocapd.drivers.registry import get_driver

LIBERTY = get_driver("liberty")
PATRIOT = get_driver("patriot")

# tracker-protocols.md 2.8. The document prints the quaternion as 0.7071; its bytes F3 04 35 3F
# are float32(sqrt(1/2)) = 0.70710677, so that is the value the golden test uses.
L1 = bytes.fromhex(
    "4C 59 01 43 00 00 21 00 00 00 40 41 00 00 60 C0 00 00 E8 40"
    " F3 04 35 3F 00 00 00 00 F3 04 35 3F 00 00 00 00 40 E2 01 00 20"
)
L1_SETTINGS = DeviceSettings(stations=(1,), units="in", output=(2, 7, 8, 0))
SQRT_HALF_F32 = struct.unpack("<f", struct.pack("<f", math.sqrt(0.5)))[0]
L1_RECORD = Record(
    1,
    position=(12.0, -3.5, 7.25),
    quaternion=(SQRT_HALF_F32, 0.0, SQRT_HALF_F32, 0.0),
    timestamp_ms=123456,
)
L2 = bytes.fromhex(
    "50 41 02 50 00 00 1A 00 00 00 80 3F 00 00 00 40 00 00 40 40"
    " 00 00 34 42 00 00 20 41 00 00 B4 C2 0D 0A"
)
L3 = bytes.fromhex(
    "4C 59 03 43 00 00 28 00 E8 03 00 00 F0 00 00 00 00 00 00 00"
    " 00 00 A0 40 00 00 00 00 00 00 A0 C0 00 00 80 3F 00 00 00 00 00 00 00 00 00 00 00 00"
)
L4 = bytes.fromhex("4C 59 01 15 00 00 04 00 03 00 03 00")


def test_l1_decodes_to_the_stated_values_and_encodes_back() -> None:
    assert LIBERTY.decoder(L1_SETTINGS).feed(L1) == [L1_RECORD]
    assert LIBERTY.encoder(L1_SETTINGS).encode(L1_RECORD) == L1
    assert pytest.approx(0.7071, abs=1e-4) == SQRT_HALF_F32


def test_l2_patriot_single_record() -> None:
    settings = DeviceSettings(stations=(1, 2), output=(2, 4, 1))
    record = Record(2, position=(1.0, 2.0, 3.0), euler=(45.0, 10.0, -90.0))
    assert PATRIOT.decoder(settings).feed(L2) == [record]
    encoder = PATRIOT.encoder(settings)
    assert encoder.encode(record, CMD_SINGLE) == L2  # type: ignore[call-arg]
    # A LIBERTY decoder does not take a PATRIOT record: the preamble differs.
    assert not [e for e in LIBERTY.decoder(settings).feed(L2) if isinstance(e, Record)]


def test_l3_ros_list_with_distortion_and_no_terminator() -> None:
    settings = DeviceSettings(stations=(1, 2, 3), output=(8, 9, 11, 3, 7))
    record = Record(
        3,
        position=(5.0, 0.0, -5.0),
        quaternion=(1.0, 0.0, 0.0, 0.0),
        timestamp_ms=1000,
        frame_count=240,
        distortion=0,
    )
    assert LIBERTY.decoder(settings).feed(L3) == [record]
    assert LIBERTY.encoder(settings).encode(record) == L3


def test_l4_active_station_reply() -> None:
    events = LIBERTY.decoder(DeviceSettings(stations=(1, 2))).feed(L4)
    assert events == [Reply("active_stations", L4)]
    assert encode_active_stations(MODELS["liberty"], 0b11, 0b11) == L4


def test_latus_uses_the_lu_preamble() -> None:
    settings = DeviceSettings(stations=(1,), output=(2, 7, 8, 0), model="latus")
    data = LIBERTY.encoder(settings).encode(L1_RECORD)
    assert data[:2] == b"LU" and data[2:] == L1[2:]
    assert LIBERTY.decoder(settings).feed(data) == [L1_RECORD]


def _accounted(events: list[object]) -> tuple[list[Record], int]:
    records = [e for e in events if isinstance(e, Record)]
    lost = sum(e.skipped for e in events if isinstance(e, Resync))
    lost += sum(e.nbytes for e in events if isinstance(e, Rejected))
    return records, lost


def test_garbage_before_a_record_is_one_resync_of_its_length() -> None:
    events = LIBERTY.decoder(L1_SETTINGS).feed(b"\x00garbage!" + L1)
    assert events == [Resync(9, "no 'LY' record start"), L1_RECORD]


def test_record_cut_short_then_the_next_one_is_recovered() -> None:
    for keep in range(1, len(L1)):
        events = LIBERTY.decoder(L1_SETTINGS).feed(L1[:keep] + L1 + L1)
        records, lost = _accounted(events)
        assert records == [L1_RECORD, L1_RECORD], keep
        assert lost == keep, keep


def test_cut_record_that_passes_every_byte_check_is_caught_by_the_inner_header() -> None:
    # Cut after 36 bytes: the candidate's 41-byte window then ends with the next record's
    # first five bytes, "LY", station, command, and the error byte 0x20, which is just what
    # the terminator (item 0, a space) must be. Only the next header inside it gives it away.
    record = L1_RECORD._replace(error=0x20)
    full = LIBERTY.encoder(L1_SETTINGS).encode(record)
    keep = 36
    data = full[:keep] + full
    assert LIBERTY.decoder(L1_SETTINGS).framing._one.match(data)  # type: ignore[attr-defined]
    events = LIBERTY.decoder(L1_SETTINGS).feed(data)
    assert events == [
        Rejected(keep, "record cut short: the next one starts at +36", 1),
        record,
    ]


@pytest.mark.parametrize(
    ("offset", "value", "reason"),
    [
        (3, 0x51, "initiating command 0x51"),
        (5, 0x01, "reserved byte"),
        (6, 0x22, "size field 34"),
        (40, 0x0D, "item 0 (space)"),
        (23, 0x7F, "implausible"),  # quaternion w's exponent: NaN
    ],
)
def test_a_damaged_record_is_rejected_with_its_reason(offset: int, value: int, reason: str) -> None:
    bad = bytearray(L1)
    bad[offset] = value
    events = LIBERTY.decoder(L1_SETTINGS).feed(bytes(bad) + L1)
    assert isinstance(events[0], Rejected)
    assert reason in events[0].reason
    assert events[0].nbytes == len(L1)
    assert events[1:] == [L1_RECORD]


def test_unconfigured_station_is_rejected() -> None:
    events = LIBERTY.decoder(L1_SETTINGS).feed(L1.replace(b"LY\x01", b"LY\x05", 1) + L1)
    assert events[0] == Rejected(len(L1), "station 5 not configured", None)
    assert events[1:] == [L1_RECORD]


def test_byte_by_byte_feeding_gives_the_same_records() -> None:
    settings = DeviceSettings(stations=(1, 2, 3), output=(8, 9, 11, 3, 7))
    decoder = LIBERTY.decoder(settings)
    data = b"xx" + L3 + L3[:17] + L3 + L3
    events = [e for b in data for e in decoder.feed(bytes([b]))]
    records, lost = _accounted(events)
    assert len(records) == 3 and lost == 2 + 17 and decoder.pending == 0


def test_preamble_bytes_inside_a_payload_do_not_break_framing() -> None:
    # 0x594C = "LY": a float whose bytes contain the preamble.
    x = struct.unpack("<f", b"\x00LY\x41")[0]
    record = L1_RECORD._replace(position=(x, x, x))
    data = LIBERTY.encoder(L1_SETTINGS).encode(record) * 3
    assert LIBERTY.decoder(L1_SETTINGS).feed(data) == [record] * 3


def test_sixteen_station_frames_decode_in_one_run() -> None:
    settings = DeviceSettings(stations=tuple(range(1, 17)), output=(2, 7, 8, 9, 0))
    enc = LIBERTY.encoder(settings)
    records = [
        Record(
            s, position=(s, -s, 0.5), quaternion=(1.0, 0.0, 0.0, 0.0), timestamp_ms=f, frame_count=f
        )
        for f in range(10)
        for s in range(1, 17)
    ]
    data = b"".join(enc.encode(r) for r in records)
    assert LIBERTY.decoder(settings).feed(data) == records


def test_error_byte_and_record_fault() -> None:
    assert LIBERTY.record_fault(L1_RECORD) is None
    assert LIBERTY.record_fault(L1_RECORD._replace(error=0x20)) is None
    fault = LIBERTY.record_fault(L1_RECORD._replace(error=49))
    assert fault is not None and "out of range" in fault
    data = LIBERTY.encoder(L1_SETTINGS).encode(L1_RECORD._replace(error=49))
    (decoded,) = LIBERTY.decoder(L1_SETTINGS).feed(data)
    assert isinstance(decoded, Record) and decoded.error == 49


def test_validate_names_the_problem() -> None:
    assert LIBERTY.validate(DeviceSettings(stations=(1, 2), output=(2, 7, 8, 9, 0))) == []
    assert LIBERTY.validate(DeviceSettings(output=(2, 13))) == [
        "output: item 13 unknown or not supported"
    ]
    assert "both give position" in LIBERTY.validate(DeviceSettings(output=(2, 3)))[0]
    assert "outside 1..2" in PATRIOT.validate(DeviceSettings(stations=(3,)))[0]
    assert "not one of" in LIBERTY.validate(DeviceSettings(model="patriot"))[0]


def test_encoder_refuses_a_record_without_a_listed_field() -> None:
    with pytest.raises(ValueError, match="record has no quaternion"):
        LIBERTY.encoder(L1_SETTINGS).encode(Record(1, position=(0.0, 0.0, 0.0), timestamp_ms=1))
