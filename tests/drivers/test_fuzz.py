"""Hypothesis: round trips (float32 bit-exact) and corrupted streams for every family.

The long seeded run with the same checker is ``bench/fuzz_long.py``.
"""

from __future__ import annotations

import random
import struct
from collections.abc import Callable, Iterable
from typing import TypeVar

import pytest
from fuzzing import build_stream, check_decode, standard_targets
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mocapd.drivers.base import DeviceSettings, Record, Rejected, Reply, Resync
from mocapd.drivers.framing import FramedDecoder

TARGETS = standard_targets()
FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

T = TypeVar("T", bound=Callable[..., None])


def over_corrupted_streams(names: Iterable[str]) -> Callable[[T], T]:
    """A test run for each target of ``names`` on hypothesis's streams: a ``seed`` for
    :func:`build_stream`, ``n_records``, ``p_corrupt`` and the ``cuts`` to feed it in."""

    def wrap(test: T) -> T:
        fuzzed = FUZZ(
            given(
                seed=st.integers(0, 2**32),
                n_records=st.integers(1, 40),
                p_corrupt=st.floats(0.0, 1.0),
                cuts=st.lists(st.integers(0, 3000), max_size=12),
            )(test)
        )
        return pytest.mark.parametrize("name", sorted(names))(fuzzed)  # type: ignore[no-any-return]

    return wrap


@over_corrupted_streams(TARGETS)
def test_corrupted_streams_keep_every_promise(
    name: str, seed: int, n_records: int, p_corrupt: float, cuts: list[int]
) -> None:
    target = TARGETS[name]
    stream = build_stream(target, random.Random(seed), n_records, p_corrupt)
    assert check_decode(target, stream, cuts) == []


@pytest.mark.parametrize("name", sorted(TARGETS))
@FUZZ
@given(data=st.binary(max_size=400), cut=st.integers(0, 400))
def test_arbitrary_bytes_never_raise_and_are_all_accounted_for(
    name: str, data: bytes, cut: int
) -> None:
    target = TARGETS[name]
    decoder = target.driver.decoder(target.settings)
    assert isinstance(decoder, FramedDecoder)
    events = decoder.feed(data[:cut]) + decoder.feed(data[cut:]) + decoder.flush()
    encoder = target.driver.encoder(target.settings)
    used = 0
    for e in events:
        if isinstance(e, Record):
            used += len(encoder.encode(e))
        elif isinstance(e, Resync):
            used += e.skipped
        elif isinstance(e, Rejected):
            used += e.nbytes
        elif isinstance(e, Reply):
            used += len(e.data)
    assert used == len(data)
    assert decoder.pending == 0


def _vec(n: int, bound: float) -> st.SearchStrategy[tuple[float, ...]]:
    """float32 values inside the plausibility bound (which the decoder enforces)."""
    f32 = st.floats(-bound, bound, width=32, exclude_min=True, exclude_max=True)
    return st.tuples(*[f32] * n)


@FUZZ
@given(
    station=st.integers(1, 16),
    position=_vec(3, 2048.0),
    euler=_vec(3, 512.0),
    quaternion=_vec(4, 2.0),
    ts=st.integers(0, 2**32 - 1),
    fc=st.integers(0, 2**32 - 1),
    distortion=st.integers(-(2**31), 2**31 - 1),
    error=st.integers(0, 255),
)
def test_liberty_round_trip_is_bit_exact(
    station: int,
    position: tuple[float, float, float],
    euler: tuple[float, float, float],
    quaternion: tuple[float, float, float, float],
    ts: int,
    fc: int,
    distortion: int,
    error: int,
) -> None:
    target = TARGETS["liberty-16"]
    s = DeviceSettings(stations=tuple(range(1, 17)), output=(2, 4, 7, 8, 9, 11, 1))
    record = Record(station, position, euler, quaternion, ts, fc, error, distortion)
    data = target.driver.encoder(s).encode(record)
    (back,) = target.driver.decoder(s).feed(data)
    assert back == record
    assert isinstance(back, Record)
    packed = struct.pack("<10f", *back.position, *back.euler, *back.quaternion)  # type: ignore[misc]
    assert packed == struct.pack("<10f", *position, *euler, *quaternion)


@FUZZ
@given(
    station=st.integers(1, 4),
    position=_vec(3, 2048.0),
    euler=_vec(3, 512.0),
    quaternion=_vec(4, 2.0),
    status=st.sampled_from([0, *range(65, 91), *range(97, 123)]),
)
def test_fastrak_round_trip_is_bit_exact(
    station: int,
    position: tuple[float, float, float],
    euler: tuple[float, float, float],
    quaternion: tuple[float, float, float, float],
    status: int,
) -> None:
    target = TARGETS["fastrak"]
    s = DeviceSettings(stations=(1, 2, 3, 4), output=(2, 4, 11, 1))
    record = Record(station, position, euler, quaternion, error=status)
    (back,) = target.driver.decoder(s).feed(target.driver.encoder(s).encode(record))
    assert back == record


@FUZZ
@given(seed=st.integers(0, 2**32), name=st.sampled_from(["flock-group", "flock-standalone-quat"]))
def test_flock_round_trip_is_exact_on_the_14_bit_grid(seed: int, name: str) -> None:
    target = TARGETS[name]
    record = target.make_record(random.Random(seed))
    data = target.driver.encoder(target.settings).encode(record)
    assert target.driver.decoder(target.settings).feed(data) == [record]
