"""Decoders built with ``packed=True``: the same records as without, and the arrays hold them.

The daemon's live and batch paths read :class:`PackedRecords` as arrays; everything else reads
records. Both must see the same stream, whatever the corruption and however the bytes were
cut into reads.
"""

from __future__ import annotations

import random
from itertools import pairwise

import numpy as np
from fuzzing import build_stream, standard_targets
from test_fuzz import over_corrupted_streams  # the same streams as the fuzz test

from mocapd.drivers.base import Event, PackedRecords, Record

TARGETS = {k: v for k, v in standard_targets().items() if not k.startswith("flock")}


def expand(events: list[Event]) -> list[Event]:
    out: list[Event] = []
    for ev in events:
        out += ev.records() if isinstance(ev, PackedRecords) else [ev]
    return out


@over_corrupted_streams(TARGETS)
def test_packed_records_hold_exactly_the_records_of_a_decoder_without_them(
    name: str, seed: int, n_records: int, p_corrupt: float, cuts: list[int]
) -> None:
    target = TARGETS[name]
    data = build_stream(target, random.Random(seed), n_records, p_corrupt).data
    plain = target.driver.decoder(target.settings)
    batched = target.driver.decoder(target.settings, packed=True)
    want: list[Event] = []
    got: list[Event] = []
    packs: list[PackedRecords] = []
    bounds = sorted({0, len(data), *(c for c in cuts if c < len(data))})
    for a, b in pairwise(bounds):
        want += plain.feed(data[a:b])
        events = batched.feed(data[a:b])
        packs += [ev for ev in events if isinstance(ev, PackedRecords)]
        got += expand(events)
    want += plain.flush()
    got += expand(batched.flush())
    assert got == want
    assert plain.pending == batched.pending == 0
    for packed in packs:
        check_arrays(packed)


def check_arrays(packed: PackedRecords) -> None:
    """The arrays of packed records are their' fields, bit for bit."""
    recs = packed.records()
    a = packed.arrays()
    assert len(recs) == packed.n == a.station.shape[0]
    assert a.station.tolist() == [r.station for r in recs]
    assert a.error.tolist() == [r.error for r in recs]
    for name, col in (("timestamp_ms", a.timestamp_ms), ("frame_count", a.frame_count)):
        values = [getattr(r, name) for r in recs]
        assert (col is None) == (values[0] is None)
        if col is not None:
            assert col.tolist() == values
    fields = [f for f, p in zip(("position", "euler", "quaternion"), a.present, strict=True) if p]
    assert fields == [f for f in ("position", "euler", "quaternion") if getattr(recs[0], f)]
    flat = [v for r in recs for f in fields for v in getattr(r, f)]
    np.testing.assert_array_equal(a.values.ravel(), np.array(flat))


def test_a_clean_read_of_whole_records_is_one_packed_event() -> None:
    target = TARGETS["liberty-16"]
    enc = target.driver.encoder(target.settings)
    rng = random.Random(3)
    recs: list[Record] = [target.make_record(rng) for _ in range(32)]
    events = target.driver.decoder(target.settings, packed=True).feed(
        b"".join(enc.encode(r) for r in recs)
    )
    assert [type(e) for e in events] == [PackedRecords]
    assert events[0].n == 32
