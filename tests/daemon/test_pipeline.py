"""The Pipeline contract end to end in process: bytes in (the drivers' encoder), messages out."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from mocapd.config import parse_config
from mocapd.drivers.base import Record
from mocapd.emulator.motion import generated_arm
from mocapd.pipeline.chain import Pipeline
from mocapd.pipeline.messages import Message

CONFIG = """\
tracker: {driver: liberty, rate_hz: 240, units: mm, output: [2, 4, 8, 9, 1], stations: [1, 2]}
skeleton: {2: 1}
fill: {mode: hold, max_gap_frames: 10, lookahead_frames: 3, stale: true}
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


def test_device_reset_releases_held_frames_and_numbers_on_in_a_new_epoch() -> None:
    p = Pipeline(parse_config(CONFIG))
    out: list[Message] = []
    for f in range(30):
        out += p.feed(frame_bytes(p, f, skip=(2,) if f >= 25 else ()), f / 240)
    assert [m.seq for m in out] == list(range(25))
    p.device_reset()
    flushed = p.poll(0.2)
    assert [m.seq for m in flushed] == list(range(25, 30))
    after = p.feed(frame_bytes(p, 0), 0.3)  # the device counts from 0 again
    # seq goes on after the last frame, in a new epoch: no seq is published twice
    assert [m.seq for m in after] == [30] and p.stats["device_resets"] == 1
    assert [json.loads(m.payload).get("epoch") for m in flushed + after] == [None] * 5 + [1]


def read_by_read(config: str, chunks: list[tuple[float, bytes]]) -> tuple[Pipeline, list[Message]]:
    """The chunks fed one by one at their times, each after a poll (as the live daemon)."""
    p = Pipeline(parse_config(config))
    out: list[Message] = []
    for t, d in chunks:
        out += p.poll(t) + p.feed(d, t)
    return p, out + p.finish(2.0)


def in_batches(
    config: str, chunks: list[tuple[float, bytes]], cut: int | None = None
) -> tuple[Pipeline, list[Message]]:
    """The chunks fed as one batch, or two cut at ``cut`` (as a replay)."""
    p = Pipeline(parse_config(config))
    parts = [chunks] if cut is None else [chunks[:cut], chunks[cut:]]
    out = [m for part in parts for m in p.feed_many(part)]
    return p, out + p.finish(2.0)


def test_feed_many_publishes_what_feeding_chunk_by_chunk_does() -> None:
    chunks = []
    probe = Pipeline(parse_config(CONFIG))
    for f in range(200):
        skip = (2,) if 50 <= f < 53 else (1, 2) if f in (120, 121) else ()
        chunks.append((f / 240 + 0.001, frame_bytes(probe, f, skip)))
    _, a = read_by_read(CONFIG, chunks)
    _, b = in_batches(CONFIG, chunks, cut=77)
    assert [m.payload for m in a] == [m.payload for m in b]


PREDICT = CONFIG.replace("mode: hold", "mode: predict")
P = 1 / 240


def live(p: Pipeline, chunks: list[tuple[float, bytes]], until: float) -> list[Message]:
    """The service's loop: each chunk fed at its time, polls every half period in between."""
    out: list[Message] = []
    polls = [k * P / 2 for k in range(int(until / (P / 2)) + 1)]
    events = [(t, 1, d) for t, d in chunks] + [(t, 0, b"") for t in polls]
    events.sort(key=lambda e: e[:2])  # stable: chunks of one time keep their order
    for t, kind, d in events:
        out += p.feed(d, t) if kind else p.poll(t)
    return out


def by_kind(msgs: list[Message], kind: str) -> dict[int, list[dict[str, Any]]]:
    got: dict[int, list[dict[str, Any]]] = {}
    for m in msgs:
        if m.kind == kind:
            got.setdefault(m.seq, []).append(json.loads(m.payload))
    return got


def states(frame: dict[str, Any]) -> list[str]:
    return [e["state"] for e in frame["stations"]]


def test_predict_publishes_a_frame_dropped_whole_at_its_due_time() -> None:
    p = Pipeline(parse_config(PREDICT))
    gone = (30, 31, 32)
    chunks = [(f * P + 0.001, frame_bytes(p, f)) for f in range(60) if f not in gone]
    before = live(p, chunks[:30], 33 * P)  # until just before frame 33 comes
    assert [m.seq for m in before] == list(range(32)), "30 and 31 are overdue, 32 is not yet"
    assert [states(by_kind(before, "frame")[s][0]) for s in (30, 31)] == [["predicted"] * 2] * 2
    out = before + live(p, chunks[30:], 60 * P) + p.finish(1.0)
    frames_ = by_kind(out, "frame")
    assert sorted(frames_) == list(range(60)) and all(len(v) == 1 for v in frames_.values())
    assert states(frames_[32][0]) == ["predicted"] * 2
    fixed = by_kind(out, "correction")
    assert sorted(fixed) == list(gone)
    assert all(states(v[-1]) == ["filled"] * 2 for v in fixed.values())
    assert p.stats["due_predicted_frames"] == 2 and p.stats["late_frames"] == 0


def test_predict_sends_a_late_frame_as_the_correction_of_its_prediction() -> None:
    p = Pipeline(parse_config(PREDICT))
    chunks = [(f * P + 0.001, frame_bytes(p, f)) for f in range(60) if f not in (30, 31)]
    chunks[30] = (chunks[30][0], b"".join(frame_bytes(p, f) for f in (30, 31, 32)))
    out = live(p, chunks, 60 * P) + p.finish(1.0)  # 30 came two periods late, with 31, 32
    frames_ = by_kind(out, "frame")
    assert sorted(frames_) == list(range(60)) and all(len(v) == 1 for v in frames_.values())
    assert states(frames_[30][0]) == ["predicted"] * 2
    assert states(frames_[31][0]) == ["measured"] * 2
    fixed = by_kind(out, "correction")
    assert list(fixed) == [30] and states(fixed[30][0]) == ["measured"] * 2
    np.testing.assert_allclose(
        fixed[30][0]["stations"][0]["pos"], MOTION.positions[30, 0] * 10, atol=1e-3
    )
    assert fixed[30][0]["time"] == round(30 * 1000 / 240) / 1000
    assert p.stats["late_frames"] == 1 and p.stats["corrections_out"] == 1


def test_predict_is_not_fooled_by_four_frames_per_read() -> None:
    p = Pipeline(parse_config(PREDICT))
    chunks = [
        (f * P + 3 * P + 0.001, b"".join(frame_bytes(p, g) for g in range(f, f + 4)))
        for f in range(0, 200, 4)
    ]
    out = live(p, chunks, 200 * P)
    assert [m.seq for m in out] == list(range(200)) and {m.kind for m in out} == {"frame"}
    assert p.stats["predicted"] == 0


def test_predict_invents_no_more_than_max_gap_frames_for_a_silent_device() -> None:
    p = Pipeline(parse_config(PREDICT))
    chunks = [(f * P + 0.001, frame_bytes(p, f)) for f in range(20)]
    out = live(p, chunks, 1.0)
    assert [m.seq for m in out if m.kind == "frame"] == list(range(20 + 10))
    assert p.stats["due_predicted_frames"] == 10 and p.poll(2.0) == []


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 5])  # each reaches the timer; 2, 3, 5 late frames
def test_predict_publishes_each_seq_once_and_corrects_every_prediction(seed: int) -> None:
    """Runs of frames dropped whole, stations dropped, now and then a delivery several periods
    late: every seq goes out once as a frame, and every predicted entry is corrected."""
    rng = np.random.default_rng(seed)
    p = Pipeline(parse_config(PREDICT))
    gone: set[int] = set()
    for f in np.flatnonzero(rng.random(200) < 0.03).tolist():
        gone.update(range(f, f + int(rng.integers(1, 5))))
    gone -= {0, 199}
    chunks: list[tuple[float, bytes]] = []
    for f in sorted(set(range(200)) - gone):
        late = rng.uniform(2, 4) * P if rng.random() < 0.03 else rng.uniform(0, 0.0005)
        t = max(f * P + 0.001 + late, chunks[-1][0] if chunks else 0.0)
        chunks.append((t, frame_bytes(p, f, (2,) if rng.random() < 0.05 else ())))
    out = live(p, chunks, chunks[-1][0]) + p.finish(chunks[-1][0] + 1.0)
    frames_ = by_kind(out, "frame")
    assert sorted(frames_) == list(range(200)) and all(len(v) == 1 for v in frames_.values())
    fixed = by_kind(out, "correction")
    for seq, (frame,) in frames_.items():
        if "predicted" in states(frame):
            assert seq in fixed, seq
            assert "predicted" not in states(fixed[seq][-1]), (seq, fixed[seq])
    assert p.stats["due_predicted_frames"] > 0, "the scenario no longer reaches the timer"


def test_a_record_cut_short_at_the_end_of_input_is_counted_as_rejected() -> None:
    p = Pipeline(parse_config(CONFIG))
    data = b"".join(frame_bytes(p, f) for f in range(20))
    cut = frame_bytes(p, 20)[:30]  # station 1's record of frame 20, cut inside its payload
    p.feed(data + cut, 0.1)
    assert p.stats["rejected_bytes"] + p.stats["resync_bytes"] == 0  # still held back
    p.finish(0.2)
    assert p.stats["rejected_bytes"] + p.stats["resync_bytes"] == len(cut)


ROOTS = CONFIG.replace("skeleton: {2: 1}\n", "")


@pytest.mark.parametrize("config", [CONFIG, ROOTS], ids=["child-of-root", "two-roots"])
@pytest.mark.parametrize("seed", range(6))
def test_one_read_per_frame_publishes_what_one_batch_does_with_repeats_and_errors(
    seed: int, config: str
) -> None:
    """The live steady path (one run per read, read as arrays) against the general path (the
    whole stream as one batch) on the same bytes: stale repeats, device errors, dropped
    records, a frame cut across two reads, and corrupted bytes. Gaps come close together
    (one entry in ten is a repeat), so a fill's context and its parent's gaps overlap: the
    live fill, made alone as soon as it can be, must read what the batch's does."""
    rng = np.random.default_rng(seed)
    probe = Pipeline(parse_config(config))
    enc = probe.driver.encoder(probe.device_settings)
    values = {s: (MOTION.positions[0, s - 1], EULER[0, s - 1]) for s in (1, 2)}
    chunks: list[tuple[float, bytes]] = []
    for f in range(200):
        data = b""
        for s in (1, 2):
            if rng.random() < 0.1:  # a stale repeat: last frame's values again
                pos, eul = values[s]
            else:
                pos, eul = MOTION.positions[f, s - 1], EULER[f, s - 1]
                values[s] = (pos, eul)
            if rng.random() < 0.03 or (s == 1 and 100 <= f < 100 + seed * 3):
                continue  # dropped (the root, for up to 15 frames: past max_gap_frames, lost)
            error = int(rng.choice([1, 3])) if rng.random() < 0.03 else 0
            data += enc.encode(
                Record(station=s, position=tuple(pos), euler=tuple(eul),  # type: ignore[arg-type]
                       timestamp_ms=round(f * 1000 / 240), frame_count=f, error=error)
            )  # fmt: skip
        if rng.random() < 0.02:
            data = data[:5] + bytes([data[5] ^ 0x40]) + data[6:]  # a corrupted header
        t = f / 240 + 0.001
        if rng.random() < 0.05 and len(data) > 10:  # one frame in two reads
            chunks += [(t, data[:7]), (t + 1e-4, data[7:])]
        else:
            chunks.append((t, data))
    one, a = read_by_read(config, chunks)
    many, b = in_batches(config, chunks)
    assert [m.payload for m in a] == [m.payload for m in b]
    states_seen = {e["state"] for f in frames(a) for e in f["stations"]}
    assert {"measured", "filled"} <= states_seen
    assert one.stats["stale"] > 0 and one.stats["stale"] == many.stats["stale"]


def test_a_frame_closed_before_its_late_stations_come_is_published_once() -> None:
    """A read splits frame 22 and its second part comes after the frame's deadline: the poll
    closes the frame without station 2, and the late record must not start a second frame 22
    (it did: a restart at the same counter, giving up the frames held for the gap at 20). The
    frame is still held (its own gap and the one at 20), so the late record is its station 2,
    measured, with the values the device sent."""
    p = Pipeline(parse_config(CONFIG))
    out: list[Message] = []
    for f in range(60):
        t = f / 240
        data = frame_bytes(p, f, skip=(2,) if f == 20 else ())
        if f == 22:
            half = len(data) // 2
            out += p.feed(data[:half], t)
            out += p.poll(t + 0.02)  # past the frame's deadline: station 2 is given up
            out += p.feed(data[half:], t + 0.021)
            continue
        out += p.poll(t) + p.feed(data, t)
    out += p.finish(1.0)
    fs = frames(out)
    assert [f["seq"] for f in fs] == list(range(60)) == [m.seq for m in out]
    assert states(fs[22]) == ["measured", "measured"] and states(fs[20]) == ["measured", "filled"]
    # Published in mm from cm on the wire (float32 on the wire: 1e-4 cm).
    np.testing.assert_allclose(
        fs[22]["stations"][1]["pos"], MOTION.positions[22, 1] * 10, atol=1e-3
    )
    s = p.stats
    assert s["late_records"] == s["late_measured"] == 1 and s["filled"] == 1
    assert s["restarts"] == 0 and s["lost"] == 0


@pytest.mark.parametrize("steady_lane", [True, False])
def test_a_late_record_in_a_replay_batch_is_its_frame_measurement(steady_lane: bool) -> None:
    """As above through ``feed_many`` (the late record in a batch with the next frame), with
    and without the steady lane: the same frames, frame 22 measured once."""
    p = Pipeline(parse_config(CONFIG), steady_lane=steady_lane)
    out: list[Message] = []
    for f in range(60):
        t = f / 240
        data = frame_bytes(p, f, skip=(2,) if f == 20 else ())
        if f == 22:
            half = len(data) // 2
            out += p.feed_many([(t, data[:half])]) + p.poll(t + 0.02)
            out += p.feed_many([(t + 0.021, data[half:]), (23 / 240, frame_bytes(p, 23))])
        elif f != 23:
            out += p.feed_many([(t, data)])
    out += p.finish(1.0)
    fs = frames(out)
    assert [f["seq"] for f in fs] == list(range(60)) == [m.seq for m in out]
    assert states(fs[22]) == ["measured", "measured"] and states(fs[20]) == ["measured", "filled"]
    np.testing.assert_allclose(
        fs[22]["stations"][1]["pos"], MOTION.positions[22, 1] * 10, atol=1e-3
    )
    assert p.stats["late_records"] == p.stats["late_measured"] == 1


def test_late_records_of_a_frame_out_already_are_counted_not_published() -> None:
    """Hold mode, the frame closed early and then released at the hold deadline (its gap
    still open, so ``lost``) before its late record comes: the frame went out once and stays
    as it went; the record is counted late, not taken as measured."""
    p = Pipeline(parse_config(CONFIG.replace("stale: true", "stale: true, max_delay_s: 0.05")))
    out: list[Message] = []
    for f in range(40):
        t = f / 240
        data = frame_bytes(p, f)
        if f == 22:
            half = len(data) // 2
            out += p.feed(data[:half], t)
            out += p.poll(t + 0.02)  # the frame is closed without station 2, and held
            out += p.poll(t + 0.08)  # the hold deadline: it goes out, station 2 lost
            assert [m.seq for m in out][-1] == 22
            out += p.feed(data[half:], t + 0.081)
            continue
        out += p.poll(t) + p.feed(data, t)
    out += p.finish(1.0)
    fs = frames(out)
    assert [f["seq"] for f in fs] == list(range(40)) == [m.seq for m in out]
    assert states(fs[22]) == ["measured", "lost"]
    s = p.stats
    assert s["late_records"] == 1 and s["late_measured"] == 0 and s["lost"] == 1
    assert s["restarts"] == 0


def test_late_stations_that_begin_with_a_corrupt_record_are_late_too() -> None:
    """As above with three stations, and the late part's first record cut short: it and the
    intact record after it belong to the frame already closed (still held): the intact one is
    its station 3, measured; the one cut short is filled."""
    cfg = CONFIG.replace("stations: [1, 2]", "stations: [1, 2, 3]").replace(
        "{2: 1}", "{2: 1, 3: 2}"
    )
    p = Pipeline(parse_config(cfg))
    enc = p.driver.encoder(p.device_settings)

    def rec(f: int, s: int) -> bytes:
        return enc.encode(Record(station=s, position=tuple(MOTION.positions[f, min(s, 2) - 1]),  # type: ignore[arg-type]
                                 euler=tuple(EULER[f, min(s, 2) - 1]),  # type: ignore[arg-type]
                                 timestamp_ms=round(f * 1000 / 240), frame_count=f))  # fmt: skip

    out: list[Message] = []
    for f in range(60):
        t = f / 240
        if f == 22:
            out += p.feed(rec(f, 1), t)
            out += p.poll(t + 0.02)  # the frame is closed with stations 2 and 3 dropped
            out += p.feed(rec(f, 2)[:-3] + rec(f, 3), t + 0.021)  # 2 cut short, then 3
            continue
        out += p.poll(t) + p.feed(b"".join(rec(f, s) for s in (1, 2, 3)), t)
    out += p.finish(1.0)
    fs = frames(out)
    assert [f["seq"] for f in fs] == list(range(60))
    assert states(fs[22]) == ["measured", "filled", "measured"]  # 2 cut short: filled
    s = p.stats
    assert s["late_records"] == 2 and s["late_measured"] == 1
    assert s["restarts"] == 0 and s["lost"] == 0
