"""The Pipeline contract end to end in process: bytes in (the drivers' encoder), messages out."""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from mocapd.daemon.config import parse_config
from mocapd.daemon.pipeline import Message, Pipeline
from mocapd.drivers.base import Record
from mocapd.drivers.motion import generated_arm

CONFIG = """\
tracker: {driver: liberty, rate_hz: 240, units: mm, output: [2, 4, 8, 9, 1], stations: [1, 2]}
skeleton: {2: 1}
fill: {mode: hold, max_gap_frames: 10, lookahead_frames: 3}
"""
MOTION = generated_arm(seconds=1.0, n_stations=2, seed=4)
EULER = MOTION.euler_deg()


def frame_bytes(p: Pipeline, f: int, skip: tuple[int, ...] = ()) -> bytes:
    enc = p.driver.encoder(p.device_settings)
    return b"".join(
        enc.encode(
            Record(
                station=s,
                position=tuple(MOTION.positions[f, s - 1]),  # type: ignore[arg-type]
                euler=tuple(EULER[f, s - 1]),  # type: ignore[arg-type]
                timestamp_ms=round(f * 1000 / 240),
                frame_count=f,
            )
        )
        for s in (1, 2)
        if s not in skip
    )


def frames(msgs: list[Message]) -> list[dict[str, Any]]:
    return [json.loads(m.payload) for m in msgs if m.kind == "frame"]


def test_bytes_in_messages_out_with_units_converted_and_the_gap_filled() -> None:
    p = Pipeline(parse_config(CONFIG))
    out: list[Message] = []
    for f in range(100):
        out += p.poll(f / 240)
        out += p.feed(frame_bytes(p, f, skip=(2,) if 40 <= f < 44 else ()), f / 240)
    out += p.finish(1.0)
    fs = frames(out)
    assert [f["seq"] for f in fs] == list(range(100)) == [m.seq for m in out]
    states = [[e["state"] for e in f["stations"]] for f in fs]
    assert all(
        s == ["measured", "filled"] if 40 <= i < 44 else s == ["measured"] * 2
        for i, s in enumerate(states)
    )
    # Published in mm from cm on the wire (float32 on the wire: 1e-4 cm).
    np.testing.assert_allclose(
        fs[10]["stations"][0]["pos"], MOTION.positions[10, 0] * 10, atol=1e-3
    )
    s = p.stats
    assert s["frames"] == s["frames_out"] == 100 and s["dropped"] == s["filled"] == 4
    assert s["held_now"] == 0 and s["lost"] == 0


def test_poll_is_free_when_idle_and_releases_at_the_deadline() -> None:
    p = Pipeline(
        parse_config(
            CONFIG.replace("lookahead_frames: 3", "lookahead_frames: 3, max_delay_s: 0.05")
        )
    )
    out: list[Message] = []
    for f in range(20):
        out += p.feed(frame_bytes(p, f, skip=(2,) if f >= 15 else ()), f / 240)
    assert len(out) == 15 and p.poll(19 / 240) == []  # held, not yet due
    late = p.poll(15 / 240 + 0.06)
    assert [m.seq for m in late] == list(range(15, 20))
    assert all(json.loads(m.payload)["stations"][1]["state"] == "lost" for m in late)


def test_device_reset_releases_held_frames_and_restarts_numbering() -> None:
    p = Pipeline(parse_config(CONFIG))
    out: list[Message] = []
    for f in range(30):
        out += p.feed(frame_bytes(p, f, skip=(2,) if f >= 25 else ()), f / 240)
    assert [m.seq for m in out] == list(range(25))
    p.device_reset()
    flushed = p.poll(0.2)
    assert [m.seq for m in flushed] == list(range(25, 30))
    after = p.feed(frame_bytes(p, 0), 0.3)  # the device counts from 0 again
    assert [m.seq for m in after] == [0] and p.stats["device_resets"] == 1


def test_feed_many_publishes_what_feeding_chunk_by_chunk_does() -> None:
    chunks = []
    probe = Pipeline(parse_config(CONFIG))
    for f in range(200):
        skip = (2,) if 50 <= f < 53 else (1, 2) if f in (120, 121) else ()
        chunks.append((f / 240 + 0.001, frame_bytes(probe, f, skip)))
    one = Pipeline(parse_config(CONFIG))
    a: list[Message] = []
    for t, d in chunks:
        a += one.poll(t) + one.feed(d, t)
    a += one.finish(2.0)
    many = Pipeline(parse_config(CONFIG))
    b = many.feed_many(chunks[:77]) + many.feed_many(chunks[77:]) + many.finish(2.0)
    assert [m.payload for m in a] == [m.payload for m in b]
