"""Frame assembly and drop detection: by frame counter, by timestamp, by timing (with bursts),
corrupt records, stale repeats (generated and the real FASTRAK recordings), device errors,
the jump gate, spikes."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pytest

from mocapd.drivers.base import Event, Record, Rejected, Resync
from mocapd.interp import euler_to_matrix, matrix_to_euler, matrix_to_quat
from mocapd.pipeline.evidence import spike_bounds, spike_reach
from mocapd.pipeline.frames import (
    AssemblerSettings,
    Block,
    FrameAssembler,
    Reason,
    State,
    euler_to_quat,
)

RATE = 240.0
STATIONS = (1, 2, 3)


def record(f: int, st: int, *, fc: bool = True, ts: bool = False, base_fc: int = 0) -> Record:
    """A record whose values are unique to (frame, station), so nothing looks stale."""
    return Record(
        station=st,
        position=(f * 0.1 + st, 2.0 * st, -float(f)),
        euler=(f * 0.01, 10.0 + st, -5.0),
        frame_count=(base_fc + f) % 2**32 if fc else None,
        timestamp_ms=round(f * 1000 / RATE) if ts else None,
    )


def frames_of(n: int, drop: Iterable[tuple[int, int]] = (), **kw: object) -> list[list[Record]]:
    gone = set(drop)
    return [
        [record(f, s, **kw) for s in STATIONS if (f, s) not in gone]  # type: ignore[arg-type]
        for f in range(n)
    ]


def assembler(**kw: object) -> FrameAssembler:
    return FrameAssembler(AssemblerSettings(stations=STATIONS, rate_hz=RATE, **kw))  # type: ignore[arg-type]


def join(blocks: list[Block]) -> Block:
    """The blocks as one, checking that they continue each other."""
    for a, b in itertools.pairwise(blocks):
        assert int(b.seq[0]) == int(a.seq[-1]) + 1 and not b.restart
    cat = {
        k: np.concatenate([getattr(b, k) for b in blocks])
        for k in ("seq", "time", "arrival", "state", "reason", "pos", "euler", "quat", "error")
    }
    return Block(**cat)


def feed_frames(
    asm: FrameAssembler,
    frames: list[list[Record]],
    per_chunk: int = 1,
    times: list[float] | None = None,
) -> Block:
    blocks: list[Block] = []
    for i in range(0, len(frames), per_chunk):
        events = [r for f in frames[i : i + per_chunk] for r in f]
        t = times[i // per_chunk] if times else (i + per_chunk - 1) / RATE
        blocks += asm.feed(events, t)
    blocks += asm.flush(len(frames) / RATE + 1)
    return join(blocks)


def lost_entries(b: Block, reason: Reason) -> set[tuple[int, int]]:
    rows, cols = np.nonzero((b.state == State.LOST) & (b.reason == reason))
    return {(int(b.seq[r]), STATIONS[c]) for r, c in zip(rows, cols, strict=True)}


def test_frame_counter_finds_dropped_frames_and_station_records() -> None:
    drop = {(5, 1), (5, 2), (5, 3), (8, 2), (9, 3), (10, 1)}
    b = feed_frames(assembler(), frames_of(20, drop))
    assert b.seq.tolist() == list(range(20))
    assert lost_entries(b, Reason.DROPPED) == drop
    measured = b.state == State.MEASURED
    assert measured.sum() == 20 * 3 - len(drop)
    r, c = 12, 1
    assert b.pos[r, c].tolist() == list(record(12, 2).position)  # type: ignore[arg-type]


def test_frame_counter_wraps_at_2_32_without_a_gap() -> None:
    asm = assembler()
    b = feed_frames(asm, frames_of(10, base_fc=2**32 - 4))
    assert b.seq.tolist() == list(range(2**32 - 4, 2**32 + 6))
    assert (b.state == State.MEASURED).all()
    assert asm.stats["restarts"] == 0 and asm.stats["dropped"] == 0


def test_a_counter_jump_back_is_a_restart_not_a_gap() -> None:
    asm = assembler()
    first = asm.feed([r for f in frames_of(5) for r in f], 0.0)
    again = asm.feed([r for f in frames_of(3) for r in f], 1.0)
    assert first[0].restart and again[0].restart
    # seq never goes back: the new numbering starts after the last frame, in a new epoch
    assert again[0].seq.tolist() == [5, 6, 7] and asm.stats["restarts"] == 1
    assert (first[0].epoch, again[0].epoch) == (0, 1)


def test_after_a_reopen_seq_goes_on_in_a_new_epoch() -> None:
    asm = assembler()
    first = join(asm.feed([r for f in frames_of(5) for r in f], 0.0))
    asm.reset()  # the port was reopened; the device restarted its count
    again = asm.feed([r for f in frames_of(3) for r in f], 1.0)
    assert first.seq.tolist() == [0, 1, 2, 3, 4] and again[0].restart
    assert again[0].seq.tolist() == [5, 6, 7] and again[0].epoch == 1
    asm.reset()  # reopened again; the device went on counting (its 3..9 not seen)
    later = asm.feed([r for f in frames_of(12)[10:] for r in f], 2.0)
    assert later[0].seq.tolist() == [15, 16] and later[0].epoch == 2  # the same offset


def test_timestamps_find_dropped_frames_when_there_is_no_counter() -> None:
    drop = {(4, s) for s in STATIONS} | {(5, s) for s in STATIONS} | {(11, 2)}
    b = feed_frames(assembler(), frames_of(16, drop, fc=False, ts=True))
    assert b.seq.tolist() == list(range(16))
    assert lost_entries(b, Reason.DROPPED) == drop
    np.testing.assert_allclose(
        b.time, [round(f * 1000 / RATE) / 1000 for f in range(16)], atol=1e-3
    )


def test_timing_model_finds_a_drop_in_evenly_delivered_frames() -> None:
    rng = np.random.default_rng(3)
    frames = frames_of(300, fc=False)
    kept = [f for i, f in enumerate(frames) if i not in (100, 101, 200)]
    times = [
        i / RATE + 0.002 + rng.uniform(0, 0.003) for i in range(300) if i not in (100, 101, 200)
    ]
    b = feed_frames(assembler(jitter_s=0.005), kept, times=times)
    assert b.n == 300
    assert lost_entries(b, Reason.DROPPED) == {(f, s) for f in (100, 101, 200) for s in STATIONS}


def test_a_last_record_known_corrupt_a_read_later_does_not_make_its_frame_late() -> None:
    """Without counter or timestamp, frames are found by the timing model. A record cut short
    is known to be one only when the next read's bytes come, a period later: its frame came
    when its intact records did, so no frame is taken for lost before it (also when the next
    frame, missing its last record, is not complete in that read either)."""
    frames = frames_of(100, drop=[(61, 3)], fc=False)
    events: list[tuple[list[Event], float]] = []
    for f, recs in enumerate(frames):
        t = f / RATE + 0.001
        if f in (30, 60):
            events.append((list(recs[:-1]), t))  # station 3's bytes wait in the decoder
        elif f in (31, 61):
            events.append(([Rejected(20, "cut short", station=3), *recs], t))
        else:
            events.append((list(recs), t))
    asm = assembler(jitter_s=0.002)
    blocks: list[Block] = []
    for evs, t in events:
        blocks += asm.feed(evs, t)
    b = join(blocks + asm.flush(1.0))
    assert b.n == 100, "no frame taken for lost"
    assert lost_entries(b, Reason.CORRUPT) == {(30, 3), (60, 3)}
    assert lost_entries(b, Reason.DROPPED) == {(61, 3)}
    measured = b.state == State.MEASURED
    truth = np.array([[record(f, s).position for s in STATIONS] for f in range(100)])
    assert np.array_equal(b.pos[measured], truth[measured])


@pytest.mark.parametrize("per_chunk", [1, 4])
@pytest.mark.parametrize(("hit", "flipped_to"), [(3, 1), (3, 2), (2, 3), (2, 1), (1, 2), (1, 3)])
def test_a_damaged_station_number_without_counter_is_that_station_corrupt(
    per_chunk: int, hit: int, flipped_to: int
) -> None:
    """Without counter or timestamp, frame 40's record of station ``hit`` names another
    configured station (a flipped bit): it is the hit station's, corrupt, not a frame of its
    own or a pose published under another number, and no frame is invented (every later
    frame keeps its number)."""
    frames = frames_of(100, fc=False)
    frames[40][hit - 1] = frames[40][hit - 1]._replace(station=flipped_to)
    asm = assembler(jitter_s=0.002)
    times = [(i + per_chunk - 1) / RATE + 0.001 for i in range(0, 100, per_chunk)]
    b = feed_frames(asm, frames, per_chunk=per_chunk, times=times)
    assert b.n == 100
    assert lost_entries(b, Reason.CORRUPT) == {(40, hit)}
    assert not lost_entries(b, Reason.DROPPED)
    measured = b.state == State.MEASURED
    truth = np.array([[record(f, s).position for s in STATIONS] for f in range(100)])
    assert np.array_equal(b.pos[measured], truth[measured])
    assert asm.stats["implausible_station"] == 1


@pytest.mark.parametrize("per_chunk", [1, 4])
@pytest.mark.parametrize(("hit", "flipped_to"), [(3, 1), (3, 2), (2, 3), (2, 1), (1, 2), (1, 3)])
def test_a_damaged_station_number_with_counter_is_that_station_corrupt(
    per_chunk: int, hit: int, flipped_to: int
) -> None:
    """With a frame counter, frame 40's record of station ``hit`` names another configured
    station: the frame holds every station once but ``hit``, and ``flipped_to`` twice. The
    record where ``hit`` belongs is ``hit``'s, corrupt; ``flipped_to``'s own record stays
    measured (not taken for a repeat of the damaged one), the frames keep their numbers."""
    frames = frames_of(100)
    frames[40][hit - 1] = frames[40][hit - 1]._replace(station=flipped_to)
    asm = assembler()
    b = feed_frames(asm, frames, per_chunk=per_chunk)
    assert b.seq.tolist() == list(range(100))
    assert lost_entries(b, Reason.CORRUPT) == {(40, hit)}
    assert not lost_entries(b, Reason.DROPPED)
    measured = b.state == State.MEASURED
    assert measured.sum() == 100 * len(STATIONS) - 1
    truth = np.array([[record(f, s).position for s in STATIONS] for f in range(100)])
    assert np.array_equal(b.pos[measured], truth[measured])
    assert asm.stats["implausible_station"] == 1 and asm.stats["repeats"] == 0


def test_a_frame_of_one_record_after_dropped_records_is_kept() -> None:
    """The same order from records that were dropped (frame 40's station 3, frame 41's
    stations 2 and 3) with the timing to show it: frame 41's station 1 came a period after
    frame 40. By station order alone it is the damaged-number case, which is therefore taken
    only for a record that came in the same read as the frame before."""
    frames = frames_of(100, drop=[(40, 3), (41, 2), (41, 3)], fc=False)
    asm = assembler(jitter_s=0.002)
    b = feed_frames(asm, frames, times=[i / RATE + 0.001 for i in range(100)])
    assert b.n == 100
    assert lost_entries(b, Reason.DROPPED) == {(40, 3), (41, 2), (41, 3)}


def test_timing_model_is_not_fooled_by_bursty_delivery() -> None:
    """A USB-serial adapter hands over 4 frames at a time, late by up to a few ms: no drop."""
    rng = np.random.default_rng(4)
    frames = frames_of(2000, fc=False)
    times = [(i + 3) / RATE + 0.001 + rng.uniform(0, 0.004) for i in range(0, 2000, 4)]
    asm = assembler(jitter_s=0.005)
    b = feed_frames(asm, frames, per_chunk=4, times=times)
    assert b.n == 2000 and (b.state == State.MEASURED).all()
    assert asm.stats["dropped"] == 0


def burst_with_loss(jitter_s: float, late_s: float) -> tuple[FrameAssembler, Block]:
    """400 frames in bursts of 4, late by up to ``late_s``; the burst at 200 lost 3 frames."""
    rng = np.random.default_rng(5)
    frames = frames_of(400, fc=False)
    asm = assembler(jitter_s=jitter_s)
    blocks: list[Block] = []
    for i in range(0, 400, 4):
        keep = [f for k, f in enumerate(frames[i : i + 4]) if not (i == 200 and k < 3)]
        t = (i + 3) / RATE + 0.001 + rng.uniform(0, late_s)
        blocks += asm.feed([r for f in keep for r in f], t)
    return asm, join(blocks)


def test_timing_model_counts_frames_lost_inside_a_burst() -> None:
    # Jitter allowance below one period: the count is exact at the burst that shows the loss.
    asm, b = burst_with_loss(jitter_s=0.003, late_s=0.002)
    assert b.n == 400
    assert lost_entries(b, Reason.DROPPED) == {(f, s) for f in (200, 201, 202) for s in STATIONS}
    # Allowance above a period (USB-serial): the total stays exact, the loss may be seen over
    # the next burst as well, never a frame more (an invented frame could not be taken back).
    asm, b = burst_with_loss(jitter_s=0.005, late_s=0.004)
    assert b.n == 400 and asm.stats["dropped"] == 3 * len(STATIONS)
    assert {f for f, _ in lost_entries(b, Reason.DROPPED)} <= set(range(200, 208))


def test_records_split_across_reads_give_the_same_frames() -> None:
    events = [r for f in frames_of(12, {(3, 2)}) for r in f]
    whole = feed_frames(assembler(), [events], per_chunk=1, times=[0.0])
    asm = assembler()
    blocks: list[Block] = []
    for i in range(0, len(events), 5):  # reads cut through frames
        blocks += asm.feed(events[i : i + 5], i / 100)
    blocks += asm.flush(1.0)
    split = join(blocks)
    assert split.seq.tolist() == whole.seq.tolist()
    np.testing.assert_array_equal(split.state, whole.state)
    np.testing.assert_array_equal(np.nan_to_num(split.pos), np.nan_to_num(whole.pos))


def test_rejected_record_marks_its_station_corrupt_and_resyncs_are_counted() -> None:
    frames = frames_of(6)
    events: list[Event] = []
    for f, recs in enumerate(frames):
        for r in recs:
            if (f, r.station) == (2, 2):
                events += [Resync(7, "garbage"), Rejected(40, "bad terminator", station=2)]
            elif (f, r.station) == (4, 1):
                events.append(Rejected(40, "bad terminator", station=None))
            else:
                events.append(r)
    asm = assembler()
    b = join(asm.feed(events, 0.0) + asm.flush(1.0))
    assert lost_entries(b, Reason.CORRUPT) == {(2, 2)}
    assert lost_entries(b, Reason.DROPPED) == {(4, 1)}
    assert asm.stats["resyncs"] == 1 and asm.stats["resync_bytes"] == 7
    assert asm.stats["rejected_records"] == 2 and asm.stats["rejected_bytes"] == 80


@pytest.mark.parametrize("per_chunk", [1, 4])
def test_a_cut_record_that_names_the_next_station_makes_no_frame_of_its_own(
    per_chunk: int,
) -> None:
    """Without counter or timestamp, frame 40's record of station 2 cut short with its station
    number damaged too (it reads 3), before station 3's own record: one frame, station 2's
    entry corrupt, station 3's measured, and every later frame keeps its number (a frame of
    its own there would number all later ones one on)."""
    frames = frames_of(100, fc=False)
    events: list[list[Event]] = []
    for f, recs in enumerate(frames):
        if f == 40:
            events.append([recs[0], Rejected(20, "cut short", station=3), recs[2]])
        else:
            events.append(list(recs))
    asm = assembler(jitter_s=0.002)
    times = [(i + per_chunk - 1) / RATE + 0.001 for i in range(0, 100, per_chunk)]
    b = feed_frames(asm, events, per_chunk=per_chunk, times=times)  # type: ignore[arg-type]
    assert b.seq.tolist() == list(range(100))
    assert lost_entries(b, Reason.CORRUPT) == {(40, 2)}
    assert not lost_entries(b, Reason.DROPPED)
    measured = b.state == State.MEASURED
    truth = np.array([[record(f, s).position for s in STATIONS] for f in range(100)])
    assert np.array_equal(b.pos[measured], truth[measured])


def test_bit_identical_values_with_a_running_counter_are_measured_unless_opted_in() -> None:
    frames = frames_of(10)
    # Station 1 reports frame 5's values again (a sensor at rest), with the running count.
    frames[6] = [frames[5][0]._replace(frame_count=6), *frames[6][1:]]
    frames[7] = [frames[5][0]._replace(frame_count=7), *frames[7][1:]]
    b = feed_frames(assembler(), frames)
    assert (b.state == State.MEASURED).all()
    b = feed_frames(assembler(stale=True), frames)  # the opt-in for re-inserted samples
    assert lost_entries(b, Reason.STALE) == {(6, 1), (7, 1)}


@pytest.mark.parametrize("per_chunk", [1, 2, 7])
@pytest.mark.parametrize("what", ["frame", "record"])
def test_a_record_sent_again_under_its_counter_is_a_repeat_not_a_frame(
    per_chunk: int, what: str
) -> None:
    frames = frames_of(12)
    again = frames[4] if what == "frame" else frames[4][-1:]
    frames.insert(5, list(again))  # the device re-sent frame 4 (or its last record)
    asm = assembler()
    b = feed_frames(asm, frames, per_chunk)
    assert b.seq.tolist() == list(range(12))
    assert (b.state == State.MEASURED).all()
    assert asm.stats["repeats"] == len(again) and asm.stats["restarts"] == 0


def test_stale_repeats_in_real_fastrak_recordings(shared_data: Path) -> None:
    from mocapd.emulator.motion import load_motion

    # Repeats cluster in some recordings (up to half of a file, none in others): take files of
    # both kinds; the oracle is the file's own exact repeats.
    folder = shared_data / "fastrak-wrist" / "pick_and_place"
    files = [folder / n for n in ("user1_toolbox3.traj", "user1_cup0.traj", "user1_cup2.traj")]
    seen = 0
    for path in files:
        m = load_motion(path)
        pos, rot = m.positions[:, 0], m.rotations[:, 0]
        euler = matrix_to_euler(rot)
        repeat = np.zeros(m.n_frames, dtype=bool)
        repeat[1:] = (pos[1:] == pos[:-1]).all(axis=1) & (rot[1:] == rot[:-1]).all(axis=(1, 2))
        seen += int(repeat.sum())
        recs = [
            Record(station=1, position=tuple(pos[f]), euler=tuple(euler[f]))  # type: ignore[arg-type]
            for f in range(m.n_frames)
        ]
        asm = FrameAssembler(AssemblerSettings(stations=(1,), rate_hz=m.rate_hz, stale=True))
        blocks: list[Block] = []
        for f, r in enumerate(recs):  # one frame per read, at the nominal rate
            blocks += asm.feed([r], f / m.rate_hz + 0.001)
        b = join(blocks)
        assert b.n == m.n_frames
        np.testing.assert_array_equal(b.reason[:, 0] == Reason.STALE, repeat)
        assert asm.stats["stale"] == int(repeat.sum()) and asm.stats["dropped"] == 0
    assert seen > 100  # the recordings do repeat (user1_toolbox3: about half its samples)


def test_device_error_from_the_driver_marks_the_entry() -> None:
    frames = frames_of(5)
    bad = Record(
        station=2, position=(0.0, 0.0, 0.0), euler=(0.0, 0.0, 0.0), frame_count=3, error=49
    )
    frames[3] = [frames[3][0], bad, frames[3][2]]
    asm = FrameAssembler(
        AssemblerSettings(stations=STATIONS, rate_hz=RATE),
        record_fault=lambda r: "out of range" if r.error == 49 else None,
    )
    b = feed_frames(asm, frames)
    assert lost_entries(b, Reason.DEVICE_ERROR) == {(3, 2)}
    assert b.error[3, 1] == 49 and int(b.error.sum()) == 49
    assert asm.stats["device_error"] == 1


def test_a_frame_missing_its_last_station_closes_when_overdue() -> None:
    asm = assembler()
    assert asm.feed([record(0, 1), record(0, 2)], 0.0) == []
    assert not asm.overdue(0.001) and asm.overdue(0.02)
    b = join(asm.flush(0.02))
    assert lost_entries(b, Reason.DROPPED) == {(0, 3)}


@pytest.mark.parametrize("seed", [0, 1])
def test_euler_to_quat_matches_the_matrix_route(seed: int) -> None:
    e = np.random.default_rng(seed).uniform([-180, -90, -180], [180, 90, 180], size=(500, 3))
    np.testing.assert_allclose(euler_to_quat(e), matrix_to_quat(euler_to_matrix(e)), atol=1e-12)


def flipped(r: Record, *, fc_bit: int | None = None, ts_bit: int | None = None) -> Record:
    """The record with one bit of its frame counter or timestamp flipped (a line error the
    LIBERTY's framing cannot see)."""
    if fc_bit is not None:
        assert r.frame_count is not None
        r = r._replace(frame_count=r.frame_count ^ (1 << fc_bit))
    if ts_bit is not None:
        assert r.timestamp_ms is not None
        r = r._replace(timestamp_ms=r.timestamp_ms ^ (1 << ts_bit))
    return r


@pytest.mark.parametrize("station", STATIONS)
@pytest.mark.parametrize("per_chunk", [1, 4, 40])
@pytest.mark.parametrize("bit", [24, 31, 12])
def test_a_flipped_counter_bit_is_a_corrupt_record_not_a_new_numbering(
    station: int, per_chunk: int, bit: int
) -> None:
    frames = frames_of(40)
    i = STATIONS.index(station)
    frames[17][i] = flipped(frames[17][i], fc_bit=bit)
    asm = assembler(max_jump_frames=31)
    b = feed_frames(asm, frames, per_chunk)
    assert b.seq.tolist() == list(range(40))
    assert lost_entries(b, Reason.CORRUPT) == {(17, station)}
    assert (b.state == State.MEASURED).sum() == 40 * 3 - 1
    assert asm.stats["implausible_counter"] == 1 and asm.stats["restarts"] == 0


@pytest.mark.parametrize("per_chunk", [1, 3])
def test_a_lone_station_with_a_flipped_counter_waits_for_the_next_record(per_chunk: int) -> None:
    asm = FrameAssembler(AssemblerSettings(stations=(1,), rate_hz=RATE, max_jump_frames=31))
    recs = [record(f, 1) for f in range(12)]
    recs[6] = flipped(recs[6], fc_bit=27)
    first = asm.feed(recs[:7], 0.0)
    assert sum(blk.n for blk in first) == 6, "the jumping record's frame must wait"
    rest = [blk for a in range(7, 12, per_chunk) for blk in asm.feed(recs[a : a + per_chunk], 1.0)]
    b = join(first + rest + asm.flush(2.0))
    assert b.seq.tolist() == list(range(12))
    assert lost_entries(b, Reason.CORRUPT) == {(6, 1)}


def test_an_unconfirmed_jump_at_the_end_of_input_is_corrupt() -> None:
    asm = assembler(max_jump_frames=31)
    frames = frames_of(5)
    frames[4][2] = flipped(frames[4][2], fc_bit=30)
    b = feed_frames(asm, frames)
    assert b.seq.tolist() == list(range(5))
    assert lost_entries(b, Reason.CORRUPT) == {(4, 3)}


def test_a_jump_far_ahead_confirmed_by_the_next_records_is_a_restart() -> None:
    asm = assembler(max_jump_frames=31)
    before = [r for f in frames_of(5) for r in f]
    after = [r for f in frames_of(5, base_fc=5 + 2**24) for r in f]
    blocks = asm.feed(before + after[:3], 0.0) + asm.feed(after[3:], 1.0) + asm.flush(2.0)
    assert [blk.restart for blk in blocks] == [True, True, False]
    assert join(blocks[1:]).seq.tolist() == list(range(5 + 2**24, 10 + 2**24))
    assert asm.stats["restarts"] == 1 and asm.stats["implausible_counter"] == 0
    assert all((blk.state == State.MEASURED).all() for blk in blocks)


def test_a_flipped_timestamp_bit_leaves_time_and_numbering_alone() -> None:
    frames = frames_of(30, ts=True)
    frames[11][0] = flipped(frames[11][0], ts_bit=29)
    asm = assembler(max_jump_frames=31)
    b = feed_frames(asm, frames, 2)
    assert b.seq.tolist() == list(range(30))
    assert lost_entries(b, Reason.CORRUPT) == {(11, 1)}
    np.testing.assert_allclose(
        b.time, [round(f * 1000 / RATE) / 1000 for f in range(30)], atol=1e-3
    )


@pytest.mark.parametrize("per_chunk", [1, 5])
@pytest.mark.parametrize("fields", ["fc", "ts", "fc+ts"])
def test_any_flipped_counter_or_timestamp_bit_costs_that_record_only(
    per_chunk: int, fields: str
) -> None:
    """Every bit of the counter and of the timestamp, in every station's record: the frames
    are numbered 0..N-1, each once, and only the record hit is not measured."""
    fc, ts = "fc" in fields, "ts" in fields
    for field in ("fc", "ts"):
        if (field == "fc" and not fc) or (field == "ts" and not ts):
            continue
        for bit in range(32):
            for station in STATIONS:
                frames = frames_of(30, fc=fc, ts=ts)
                i = STATIONS.index(station)
                hit = frames[13][i]
                frames[13][i] = (
                    flipped(hit, fc_bit=bit) if field == "fc" else flipped(hit, ts_bit=bit)
                )
                asm = assembler(max_jump_frames=31)
                b = feed_frames(asm, frames, per_chunk)
                where = f"{field} bit {bit}, station {station}"
                assert b.seq.tolist() == list(range(30)), where
                lost = {
                    (int(b.seq[r]), STATIONS[c])
                    for r, c in zip(*np.nonzero(b.state != State.MEASURED), strict=True)
                }
                assert lost <= {(13, station)}, where
                if ts and (field == "fc" or station == 1):
                    np.testing.assert_allclose(
                        b.time, [round(f * 1000 / RATE) / 1000 for f in range(30)], atol=3e-3
                    )


@pytest.mark.parametrize("fc", [False, True], ids=["ts", "fc+ts"])
@pytest.mark.parametrize("rate", [60.0, 120.0, 240.0, 480.0, 1000.0])
def test_whole_millisecond_timestamps_at_any_rate_are_on_the_grid(rate: float, fc: bool) -> None:
    """The device's clock counts whole milliseconds: at 480 Hz its steps are 2 and 3 ms of a
    2.08 ms period (0.48 of a period off), at 1000 Hz exactly one. A stream with or without
    the frame counter, whose records and frames are dropped here and there (a frame's first
    record among them), is numbered 0..N-1 at every rate, and only what was dropped is not
    measured."""
    n = 400
    gone = {(100, 2), (101, 2), (200, 1), (200, 2), (200, 3), (300, 1), (301, 1), (302, 3)}
    frames = [
        [Record(station=st, position=(f * 0.01 + st, 2.0 * st, -0.01 * f),
                euler=(f * 0.01, 10.0 + st, -5.0), timestamp_ms=round(f * 1000 / rate),
                frame_count=f if fc else None) for st in STATIONS if (f, st) not in gone]
        for f in range(n)
    ]  # fmt: skip
    asm = FrameAssembler(AssemblerSettings(stations=STATIONS, rate_hz=rate))
    blocks: list[Block] = []
    for f in range(0, n, 3):
        blocks += asm.feed([r for fr in frames[f : f + 3] for r in fr], (f + 3) / rate)
    b = join(blocks + asm.flush(n / rate + 1.0))
    assert b.seq.tolist() == list(range(n))
    lost = {
        (int(b.seq[r]), STATIONS[c])
        for r, c in zip(*np.nonzero(b.state != State.MEASURED), strict=True)
    }
    assert lost == gone


@pytest.mark.parametrize("per_chunk", [1, 5])
@pytest.mark.parametrize("rate", [60.0, 240.0])
def test_a_timestamp_flipped_by_about_half_a_period_invents_no_frame(
    rate: float, per_chunk: int
) -> None:
    """Timestamps alone number the frames (a PATRIOT's list 2,4,8,1). A record whose
    timestamp lands near half a period off (at 60 Hz, bit 3: 8 ms of 16.7) rounds to the next
    frame against the frame before and to its own against the frame after: taken at its word
    it numbers a frame between that never was, and every frame after it one late. Every bit
    of every station's timestamp: the frames are numbered 0..N-1, each once, and only the
    record hit is not measured, in frames 11 to 16 (steps of 16 and 17 ms at 60 Hz, either
    way of each bit)."""
    n = 30

    def frame(f: int) -> list[Record]:
        return [
            Record(station=st, position=(f * 0.1 + st, 2.0 * st, -float(f)),
                   euler=(f * 0.01, 10.0 + st, -5.0), timestamp_ms=round(f * 1000 / rate))
            for st in STATIONS
        ]  # fmt: skip

    for at, bit, i in itertools.product(range(11, 17), range(32), range(len(STATIONS))):
        station = STATIONS[i]
        frames = [frame(f) for f in range(n)]
        hit = frames[at][i]
        assert hit.timestamp_ms is not None
        frames[at][i] = hit._replace(timestamp_ms=hit.timestamp_ms ^ (1 << bit))
        asm = FrameAssembler(AssemblerSettings(stations=STATIONS, rate_hz=rate, max_jump_frames=31))
        blocks: list[Block] = []
        for k in range(0, n, per_chunk):
            recs = [r for f in frames[k : k + per_chunk] for r in f]
            blocks += asm.feed(recs, (k + per_chunk) / rate)
        b = join(blocks + asm.flush(n / rate + 1.0))
        where = f"frame {at}, bit {bit}, station {station}"
        assert b.seq.tolist() == list(range(n)), where
        lost = {
            (int(b.seq[r]), STATIONS[c])
            for r, c in zip(*np.nonzero(b.state != State.MEASURED), strict=True)
        }
        assert lost <= {(at, station)}, where


@pytest.mark.parametrize("batch", [False, True], ids=["live", "replay"])
def test_a_device_restart_numbers_on_in_a_new_epoch_on_both_paths(batch: bool) -> None:
    """The device counter goes back mid-stream (a reset): seq goes on after the last frame,
    the frames after it say ``epoch`` 1, and the steady lane prints what the Python path
    does, before and after."""
    from mocapd.config import parse_config
    from mocapd.emulator.motion import generated_arm
    from mocapd.fastpath.lane import wanted as lane_built
    from mocapd.pipeline.chain import Pipeline
    from mocapd.pipeline.wire import decode

    cfg = parse_config(
        "tracker: {driver: liberty, units: cm, output: [2, 4, 8, 9, 1], stations: [1, 2]}\n"
    )
    motion = generated_arm(seconds=2.0, n_stations=2, seed=2)
    euler = motion.euler_deg()
    enc = Pipeline(cfg).driver.encoder(cfg.tracker.device_settings())
    counts = [*range(100, 160), *range(0, 60)]  # the reset after device frame 159
    chunks = [
        (i / RATE + 0.001, b"".join(
            enc.encode(Record(station=s, position=tuple(motion.positions[i, s - 1]),  # type: ignore[arg-type]
                              euler=tuple(euler[i, s - 1]), timestamp_ms=round(c * 1000 / RATE),  # type: ignore[arg-type]
                              frame_count=c))
            for s in (1, 2)))
        for i, c in enumerate(counts)
    ]  # fmt: skip
    outs, taken = [], []
    for lane in (True, False):
        p = Pipeline(cfg, steady_lane=lane)
        if batch:
            msgs = p.feed_many(chunks)
        else:
            msgs = [m for t, d in chunks for m in p.poll(t) + p.feed(d, t)]
        outs.append([m.payload for m in msgs + p.finish(10.0)])
        taken.append(p.stats["steady_lane_frames"])
    assert outs[0] == outs[1]
    if lane_built():
        assert taken[0] > 100, "the lane takes the frames after the restart too"
    frames = [decode(m) for m in outs[0]]
    assert [f.seq for f in frames] == list(range(100, 220))
    assert [f.epoch for f in frames] == [0] * 60 + [1] * 60
    assert all(e.state == "measured" for f in frames for e in f.stations)


@pytest.mark.parametrize("per_chunk", [1, 4])
@pytest.mark.parametrize(("hit", "named"), [(2, 3), (2, 1), (3, 2), (1, 2)])
def test_a_station_named_twice_in_a_frame_is_never_published_under_that_number(
    per_chunk: int, hit: int, named: int
) -> None:
    """A flipped station number makes a frame name one station twice: neither record is
    believed (nothing says which is right), the numbering is untouched, and no entry carries
    another station's values."""
    frames = frames_of(20)
    frames[9][hit - 1] = frames[9][hit - 1]._replace(station=named)
    frames[9].sort(key=lambda r: 0)  # the order the records came in stays
    b = feed_frames(assembler(), frames, per_chunk)
    assert b.seq.tolist() == list(range(20))
    for f in range(20):
        for j, st in enumerate(STATIONS):
            if b.state[f, j] == State.MEASURED:
                want = record(f, st).position
                assert tuple(b.pos[f, j]) == pytest.approx(want), (f, st)
    lost = {(int(b.seq[r]), STATIONS[c]) for r, c in zip(*np.nonzero(b.state != 0), strict=True)}
    assert lost <= {(9, hit), (9, named)}


def gated(**kw: object) -> FrameAssembler:
    """The assembler with the daemon's default gate at 240 Hz: 40 m/s and 20000 deg/s."""
    return assembler(jump_per_frame=4000.0 / RATE, turn_per_frame_deg=20000.0 / RATE, **kw)


@pytest.mark.parametrize("per_chunk", [1, 5])
def test_the_gate_takes_a_spike_for_a_glitch_and_a_continued_jump_for_real(
    per_chunk: int,
) -> None:
    frames = frames_of(40)
    spike = frames[10][1]
    frames[10][1] = spike._replace(position=(spike.position[0] + 60.0, *spike.position[1:]))
    spun = frames[15][2]
    frames[15][2] = spun._replace(euler=(spun.euler[0] + 150.0, *spun.euler[1:]))
    for f in range(25, 40):  # station 3 is moved 80 cm for good at frame 25
        r = frames[f][2]
        frames[f][2] = r._replace(position=(r.position[0], r.position[1] + 80.0, r.position[2]))
    asm = gated()
    b = feed_frames(asm, frames, per_chunk)
    assert b.seq.tolist() == list(range(40))
    assert lost_entries(b, Reason.GLITCH) == {(10, 2), (15, 3), (25, 3)}
    assert (b.state == State.MEASURED).sum() == 40 * 3 - 3


def test_the_gate_allows_for_frames_that_never_came() -> None:
    # 30 cm further after 10 frames that never came: 6.5 m/s over 11 periods, no glitch
    frames = frames_of(30)
    for f in range(20, 30):
        frames[f] = [r._replace(position=(r.position[0] + 30.0, *r.position[1:]))
                     for r in frames[f]]  # fmt: skip
    b = feed_frames(gated(), frames_of(0) + [f for i, f in enumerate(frames)
                                             if not 10 <= i < 20], 3)  # fmt: skip
    assert (b.state[b.reason != Reason.DROPPED] == State.MEASURED).all()
    assert not lost_entries(b, Reason.GLITCH)


def spiky(**kw: object) -> FrameAssembler:
    """The gated assembler with the daemon's spike bounds at 240 Hz, positions in cm."""
    pos, turn = spike_bounds(RATE, 1.0)
    reach, reach_turn = spike_reach(RATE, 1.0)
    return gated(spike_pos=pos, spike_turn_deg=turn, reach_pos=reach, reach_turn_deg=reach_turn,
                 **kw)  # fmt: skip


def test_the_spike_bounds_are_a_body_s_acceleration_over_two_periods_plus_noise() -> None:
    # 1000 m/s^2 * dt^2 / 2 + 2 cm; 1e6 deg/s^2 * dt^2 / 2 + 2 degrees
    want = (1e5 / 240**2 / 2 + 2.0, 1e6 / 240**2 / 2 + 2.0)
    assert spike_bounds(240.0, 1.0) == pytest.approx(want)
    assert spike_bounds(60.0, 2.54)[0] == pytest.approx((1e5 / 3600 / 2 + 2.0) / 2.54)
    assert spike_bounds(50.0, 1.0)[1] > 180.0  # no turn is a spike at 50 Hz and below


@pytest.mark.parametrize("per_chunk", [1, 5])
def test_a_record_that_leaves_both_neighbours_and_comes_back_within_the_gate_is_corrupt(
    per_chunk: int,
) -> None:
    """Bounds at 240 Hz: gate 16.7 cm and 83 degrees a frame, spike 2.87 cm and 10.7 degrees
    from the neighbours' midpoint. The records move 1 cm a frame (2.4 m/s)."""
    frames = frames_of(40)
    hop = frames[10][1]  # 8 cm off, within the gate: a flipped bit of a float's mantissa
    frames[10][1] = hop._replace(position=(hop.position[0] + 8.0, *hop.position[1:]))
    spun = frames[15][2]  # 32 degrees, within the gate
    frames[15][2] = spun._replace(euler=(spun.euler[0] + 32.0, *spun.euler[1:]))
    small = frames[20][0]  # 2.5 cm: within the bound (noise, or a fast reversal)
    frames[20][0] = small._replace(position=(small.position[0], small.position[1] + 2.5,
                                             small.position[2]))  # fmt: skip
    asm = spiky()
    b = feed_frames(asm, frames, per_chunk)
    assert b.seq.tolist() == list(range(40))
    assert lost_entries(b, Reason.CORRUPT) == {(10, 2), (15, 3)}
    assert asm.stats["spikes"] == 2 and asm.stats["glitch"] == 0
    for f in range(40):
        for j, st in enumerate(STATIONS):
            if (f, st) not in {(10, 2), (15, 3)}:
                assert b.state[f, j] == State.MEASURED
                assert tuple(b.pos[f, j]) == pytest.approx(frames[f][j].position)


def test_a_reversal_at_a_body_s_acceleration_is_measured_a_spike_beyond_it_is_not() -> None:
    """At 60 Hz (spike bound 15.9 cm): a sensor swung to and fro, 1 m at 30 rad/s (900 m/s^2
    at each reversal, under the bound's 1000; 30 m/s, under the gate's 40), 12.2 cm from its
    neighbours' midpoint at each reversal; a stop against a surface (2 m/s to rest in one
    period), which does not come back; and a record 17.5 cm off (1.1 times the bound)."""
    rate = 60.0
    pos, turn = spike_bounds(rate, 1.0)
    asm = FrameAssembler(AssemblerSettings(
        stations=STATIONS, rate_hz=rate, jump_per_frame=4000.0 / rate,
        turn_per_frame_deg=20000.0 / rate, spike_pos=pos, spike_turn_deg=turn))  # fmt: skip
    frames = frames_of(40)
    for f in range(40):
        r = frames[f][0]
        frames[f][0] = r._replace(position=(0.0, 100.0 * math.cos(30.0 * f / rate), 0.0))
        r = frames[f][1]
        frames[f][1] = r._replace(position=(0.0, 0.0, -(10.0 / 3.0) * min(f, 12)))
    hop = frames[30][2]
    frames[30][2] = hop._replace(position=(hop.position[0], hop.position[1] + 17.5,
                                           hop.position[2]))  # fmt: skip
    b = feed_frames(asm, frames)
    assert lost_entries(b, Reason.CORRUPT) == {(30, 3)}
    assert (b.state == State.MEASURED).sum() == 40 * 3 - 1
    assert asm.stats["spikes"] == 1 and asm.stats["glitch"] == 0


def test_a_suspect_record_waits_for_the_next_one_and_goes_out_at_the_deadline() -> None:
    """A step that may be a spike holds its frame until the station's next record (one period);
    if that does not come by the partial-frame deadline, the frame goes out with the time it
    came at, its suspect judged by its past alone: 8 cm from where the two records before it
    put it is beyond a body's reach in a frame (1000 m/s^2 dt^2 + 2 cm: 3.7 cm at 240 Hz)."""
    frames = frames_of(12)
    far = frames[10][1]
    frames[10][1] = far._replace(position=(far.position[0] + 8.0, *far.position[1:]))
    asm = spiky()
    out = [asm.feed(frames[f], f / RATE) for f in range(11)]
    assert [blk.seq.tolist() for blk in out[9]] == [[9]] and out[10] == []  # frame 10 waits
    assert asm.awaiting == 3 and not asm.overdue(11 / RATE)
    late = asm.flush(12 / RATE)  # its look-ahead is overdue
    assert [blk.seq.tolist() for blk in late] == [[10]]
    assert late[0].state[0, 1] == State.LOST and late[0].reason[0, 1] == Reason.CORRUPT
    assert late[0].state[0, 0] == State.MEASURED and late[0].arrival[0] == 10 / RATE
    assert asm.stats["spikes"] == 1
    # The same with the next frame's first record come (not the suspect's station): a flush
    # (the deadline, or a reopened port) closes both frames, nothing is kept back.
    asm = spiky()
    for f in range(11):
        asm.feed(frames[f], f / RATE)
    assert asm.feed(frames[11][:1], 11 / RATE) == []
    both = join(asm.flush(12 / RATE))
    assert both.seq.tolist() == [10, 11] and both.arrival[0] == 10 / RATE
    # Frame 10: the suspect judged by its past; frame 11: stations 2 and 3 dropped.
    assert both.state.tolist() == [[0, 3, 0], [0, 3, 3]]


def test_a_last_record_beyond_reach_at_the_end_of_the_input_is_measured() -> None:
    """The same record 8 cm off the path as the last of the input (a capture's end, a port
    reopened): nothing came after it because nothing more came, not because a record near it
    was lost, and no flipped bit puts it back on the path: measured. At the deadline, with
    the input going on, it is a spike (above)."""
    frames = frames_of(11)
    far = frames[10][1]
    frames[10][1] = far._replace(position=(far.position[0] + 8.0, *far.position[1:]))
    asm = spiky()
    for f in range(11):
        asm.feed(frames[f], f / RATE)
    last = join(asm.flush(12 / RATE, ended=True))
    assert last.seq.tolist() == [10] and (last.state == State.MEASURED).all()
    assert asm.stats["spikes"] == 0


def test_smooth_motion_however_fast_waits_for_nothing() -> None:
    """Sensors on a circle at 10 m/s (4.2 cm a frame at 240 Hz, beyond the 1.9 cm step of a
    suspect) turning at 3000 deg/s (12.5 degrees a frame, beyond the suspect's 7.1): each
    record is where the two before it extrapolate to (0.35 cm, no turn off), so each frame
    from the fourth on goes out as it comes (the second, with nothing to extrapolate from,
    waits for the third, which does not show it a spike, and for the fourth); a record 8 cm
    off that path still waits and is a spike."""
    w = 20.0  # rad/s on a 50 cm circle: 10 m/s
    frames = frames_of(40)
    for f in range(40):
        for j, r in enumerate(frames[f]):
            a = w * f / RATE + j
            frames[f][j] = r._replace(
                position=(50.0 * math.cos(a), 50.0 * math.sin(a), 10.0 * j),
                euler=((12.5 * f + 170.0) % 360.0 - 180.0, 10.0 + j, -5.0),  # wraps at 180
            )
    hop = frames[30][1]
    frames[30][1] = hop._replace(position=(hop.position[0], hop.position[1], 18.0))  # +8 cm
    asm = spiky()
    out = [asm.feed(frames[f], f / RATE) for f in range(31)]
    assert [b.seq.tolist() for b in out[0] + out[1] + out[2] + out[3]] == [[0], [1, 2, 3]]
    assert all([b.seq.tolist() for b in out[f]] == [[f]] for f in range(4, 30)), out
    assert out[30] == [] and asm.awaiting == 3  # the hop waits for the station's next record
    b = join(asm.feed(frames[31], 31 / RATE))
    assert b.seq.tolist() == [30] and b.state[0].tolist() == [0, State.LOST, 0]
    assert asm.stats["spikes"] == 1 and asm.stats["glitch"] == 0


def test_a_suspect_whose_next_record_never_comes_is_judged_by_its_past() -> None:
    """The next record of a suspect dropped: beyond a body's reach from where the two records
    before it put it (3.7 cm, 19.4 degrees at 240 Hz), it is a spike; within it, measured
    (a record 3 cm off the path: a suspect, as its step and its 1.4 cm from the path allow,
    but within reach)."""
    for off, state in ((8.0, State.LOST), (3.0, State.MEASURED)):
        frames = frames_of(20, drop=[(11, 2)])
        far = frames[10][1]
        frames[10][1] = far._replace(position=(far.position[0] + off, *far.position[1:]))
        asm = spiky()
        b = feed_frames(asm, frames)
        assert b.state[10, 1] == state, off
        assert asm.stats["spikes"] == (state == State.LOST)
        assert b.state[11, 1] == State.LOST and b.reason[11, 1] == Reason.DROPPED
    # A turn: 30 degrees off the path in azimuth, its next record dropped.
    frames = frames_of(20, drop=[(11, 3)])
    spun = frames[10][2]
    frames[10][2] = spun._replace(euler=(spun.euler[0] + 30.0, *spun.euler[1:]))
    b = feed_frames(spiky(), frames)
    assert b.state[10, 2] == State.LOST and b.reason[10, 2] == Reason.CORRUPT
