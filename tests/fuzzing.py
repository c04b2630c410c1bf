"""Corrupted streams with known ground truth, for the fuzz tests and the long run in ``bench/``.

A stream is a seeded mix of intact records and corruptions (garbage bursts, records cut short,
records with a flipped framing bit). The checker feeds it to a decoder in arbitrary chunks and
verifies the decoder's promises: it never raises, every intact record comes out bit for bit and
in order, nothing else comes out as a record, and the bytes it reports as skipped or rejected
are exactly the corrupted ones.

Bit flips are aimed at the bytes the family's framing covers (preamble, command, reserved, size
and terminator; for the Flock every bit 7, the phasing bits). A flip in a float's mantissa
makes a different but equally plausible record: no decoder of a format without a checksum can
see it, so it is not part of the promise.
"""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from itertools import pairwise

from mocapd.drivers.base import DeviceSettings, Record, Rejected, Reply, Resync
from mocapd.drivers.framing import FramedDecoder
from mocapd.drivers.polhemus import Layout
from mocapd.drivers.registry import Driver, get_driver

RecordMaker = Callable[[random.Random], Record]


def f32(x: float) -> float:
    """``x`` rounded to float32, as a decoded record holds it."""
    value: float = struct.unpack("<f", struct.pack("<f", x))[0]
    return value


def _vec(rng: random.Random, n: int, lo: float, hi: float) -> tuple[float, ...]:
    return tuple(f32(rng.uniform(lo, hi)) for _ in range(n))


def polhemus_record(settings: DeviceSettings, rng: random.Random, *, raw_error: bool) -> Record:
    """A plausible record for a Polhemus output list (fields it does not carry stay None)."""
    fields: dict[str, object] = {}
    for code in settings.output:
        if code in (2, 3):
            fields["position"] = _vec(rng, 3, -150.0, 150.0)
        elif code in (4, 5):
            fields["euler"] = _vec(rng, 3, -180.0, 180.0)
        elif code == 8:
            fields["timestamp_ms"] = rng.getrandbits(32)
        elif code == 9:
            fields["frame_count"] = rng.getrandbits(32)
    quat_code = 7 if raw_error else 11
    if quat_code in settings.output:
        fields["quaternion"] = _vec(rng, 4, -1.0, 1.0)
    if raw_error and 11 in settings.output:
        fields["distortion"] = rng.randint(-(2**31), 2**31 - 1)
    error = rng.choice((0, 0, 0, 0x20, 49)) if raw_error else 0
    return Record(rng.choice(settings.stations), error=error, **fields)  # type: ignore[arg-type]


@dataclass(frozen=True)
class FuzzTarget:
    """A driver and settings to fuzz, and what its framing covers."""

    driver: Driver
    settings: DeviceSettings
    make_record: RecordMaker
    framing_offsets: Callable[[bytes], Sequence[tuple[int, int]]]
    """(byte offset, bit mask) pairs of a record whose flip its framing must catch."""


def _polhemus_offsets(
    layout: Layout, header_offsets: tuple[int, ...]
) -> Callable[[bytes], Sequence[tuple[int, int]]]:
    """Header bytes the framing pins down, and every byte of the literal items."""
    at = list(header_offsets)
    offset = layout.header_size
    for item in layout.items:
        if item.literal:
            at.extend(range(offset, offset + item.size))
        offset += item.size
    pairs = [(i, 0xFF) for i in at]
    return lambda record: pairs


def liberty_target(settings: DeviceSettings, name: str = "liberty") -> FuzzTarget:
    """Flips hit the preamble, command, reserved byte, size field and literal items (a flip
    of the station byte can make another configured station, which no framing can see)."""
    from mocapd.drivers.liberty import layout_for

    return FuzzTarget(
        get_driver(name),
        settings,
        lambda rng: polhemus_record(settings, rng, raw_error=True),
        _polhemus_offsets(layout_for(settings), (0, 1, 3, 5, 6, 7)),
    )


def fastrak_target(settings: DeviceSettings) -> FuzzTarget:
    """Flips hit the record start ``'0'``, the status space and the literal items."""
    from mocapd.drivers.fastrak import layout_for

    return FuzzTarget(
        get_driver("fastrak"),
        settings,
        lambda rng: polhemus_record(settings, rng, raw_error=False),
        _polhemus_offsets(layout_for(settings), (0, 2)),
    )


def flock_record(settings: DeviceSettings, rng: random.Random) -> Record:
    """A record whose values are exactly what its words decode to (14-bit multiples)."""
    from mocapd.drivers.flock import WORD_MAX, WORD_MIN, shape_for

    shape = shape_for(settings)

    def word(lo: int, hi: int) -> int:
        return rng.randrange(lo, hi + 1) & ~3

    def value(w: int, scale: float) -> float:
        return w * scale / 32768.0

    fs = shape.full_scale_in
    position = tuple(value(word(WORD_MIN + 4, WORD_MAX - 4), fs) for _ in range(3))
    station = rng.choice(settings.stations) if shape.group else settings.stations[0]
    if shape.kind == "pos_ang":
        euler = (
            value(word(-32768, 32767), 180.0),
            value(word(-16384, 16384), 180.0),
            value(word(-32768, 32767), 180.0),
        )
        return Record(station, position=position, euler=euler)  # type: ignore[arg-type]
    q = [rng.gauss(0.0, 1.0) for _ in range(4)]
    norm = math.sqrt(sum(c * c for c in q)) or 1.0
    w, x, y, z = (value(min(32764, round(c / norm * 32768.0)) & ~3, 1.0) for c in q)
    return Record(station, position=position, quaternion=(w, -x, -y, -z))  # type: ignore[arg-type]


def flock_target(settings: DeviceSettings) -> FuzzTarget:
    """Flips hit bit 7 of any byte: the phasing bit framing is built on."""
    from mocapd.drivers.flock import shape_for

    pairs = [(i, 0x80) for i in range(shape_for(settings).size)]
    return FuzzTarget(
        get_driver("flock"), settings, lambda rng: flock_record(settings, rng), lambda r: pairs
    )


@dataclass
class Stream:
    """A corrupted stream and its ground truth."""

    data: bytes = b""
    intact: list[Record] = field(default_factory=list)
    corrupted_bytes: int = 0
    corruptions: int = 0


def build_stream(
    target: FuzzTarget, rng: random.Random, n_records: int, p_corrupt: float
) -> Stream:
    """``n_records`` intact records with a corruption after each with probability ``p_corrupt``.

    Corruptions: a garbage burst (1..64 random bytes), a record cut short (then the next intact
    record follows at once), or a record with one framing bit flipped.
    """
    encoder = target.driver.encoder(target.settings)
    parts: list[bytes] = []
    stream = Stream()
    for _ in range(n_records):
        record = target.make_record(rng)
        parts.append(encoder.encode(record))
        stream.intact.append(record)
        if rng.random() >= p_corrupt:
            continue
        stream.corruptions += 1
        kind = rng.randrange(3)
        victim = encoder.encode(target.make_record(rng))
        if kind == 0:
            bad = _garbage(target, rng)
        elif kind == 1:
            bad = victim[: rng.randrange(1, len(victim))]
        else:
            offset, mask = rng.choice(list(target.framing_offsets(victim)))
            bits = [b for b in range(8) if mask >> b & 1]
            flipped = bytearray(victim)
            flipped[offset] ^= 1 << rng.choice(bits)
            bad = bytes(flipped)
        parts.append(bad)
        stream.corrupted_bytes += len(bad)
    stream.data = b"".join(parts)
    return stream


def _garbage(target: FuzzTarget, rng: random.Random) -> bytes:
    """1..64 random bytes that do not by themselves hold a valid record.

    Bytes identical to a valid record are a record to any decoder (a Flock record at the origin
    is a phasing byte and eleven zeros): that is not corruption a framing could find.
    """
    while True:
        bad = rng.randbytes(rng.randint(1, 64))
        decoder = target.driver.decoder(target.settings)
        assert isinstance(decoder, FramedDecoder)
        events = decoder.feed(bad) + decoder.flush()
        if not any(isinstance(e, Record) for e in events):
            return bad


def check_decode(target: FuzzTarget, stream: Stream, cuts: Sequence[int]) -> list[str]:
    """Decode ``stream`` fed in pieces split at ``cuts``, then flushed (end of input); the
    broken promises (empty: none)."""
    decoder = target.driver.decoder(target.settings)
    assert isinstance(decoder, FramedDecoder)
    records: list[Record] = []
    lost = 0
    bounds = [0, *sorted(c for c in cuts if 0 < c < len(stream.data)), len(stream.data)]
    pieces = [decoder.feed(stream.data[a:b]) for a, b in pairwise(bounds)]
    for event in (e for events in [*pieces, decoder.flush()] for e in events):
        if isinstance(event, Record):
            records.append(event)
        elif isinstance(event, Resync):
            lost += event.skipped
        elif isinstance(event, Rejected):
            lost += event.nbytes
        elif isinstance(event, Reply):
            lost += len(event.data)
    problems: list[str] = []
    if records != stream.intact:
        extra = [r for r in records if r not in stream.intact]
        missing = [r for r in stream.intact if r not in records]
        problems.append(
            f"records differ: {len(records)} out, {len(stream.intact)} sent intact; "
            f"not sent: {extra[:2]}; missing: {missing[:2]}"
        )
    if decoder.pending:
        problems.append(f"{decoder.pending} bytes still pending after flush()")
    if lost != stream.corrupted_bytes:
        problems.append(f"{lost} bytes reported lost, {stream.corrupted_bytes} corrupted")
    return problems


def standard_targets() -> dict[str, FuzzTarget]:
    """The configurations the fuzz tests and the long run in ``bench/`` cover: each family,
    Liberty with and without a terminator item, group and standalone Flock."""
    return {
        "liberty-16": liberty_target(
            DeviceSettings(stations=tuple(range(1, 17)), output=(2, 7, 8, 9, 0))
        ),
        "liberty-no-terminator": liberty_target(
            DeviceSettings(stations=(1, 2, 3), output=(8, 9, 11, 3, 7))
        ),
        "patriot": liberty_target(DeviceSettings(stations=(1, 2), output=(2, 4, 1)), "patriot"),
        "latus": liberty_target(DeviceSettings(stations=(1, 5), output=(2, 7, 0), model="latus")),
        "fastrak": fastrak_target(DeviceSettings(stations=(1, 2, 3, 4), output=(2, 11, 0))),
        "fastrak-crlf": fastrak_target(DeviceSettings(stations=(1, 2), output=(2, 4, 11, 1))),
        "flock-group": flock_target(DeviceSettings(stations=(1, 2, 3))),
        "flock-standalone-quat": flock_target(
            DeviceSettings(stations=(1,), record="pos_quat", full_scale_in=144)
        ),
    }
