"""Records one flipped bit from their path (decision 028), checked against bits flipped with
``struct`` and against motion built for the test."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from mocapd.drivers.base import FLOAT32, Record, Rejected, ValueCode
from mocapd.pipeline.evidence import SPIKE_NOISE_CM, SPIKE_NOISE_DEG, spike_bounds, spike_reach
from mocapd.pipeline.flips import variants
from mocapd.pipeline.frames import AssemblerSettings, FrameAssembler, Reason, State
from tests.daemon.test_frames import join, lost_entries

STATIONS = (1, 2, 3)


def _single(v: float, bit: int) -> float:
    (u,) = struct.unpack("<I", struct.pack("<f", v))
    (f,) = struct.unpack("<f", struct.pack("<I", u ^ (1 << bit)))
    return float(f)


@pytest.mark.parametrize("value", [27.2, -12.8, 0.0, 1e-3, 179.5])
def test_the_variants_of_a_single_are_its_32_flipped_bits(value: float) -> None:
    raw = np.full((1, 10), np.nan)
    raw[0, 0:3] = [struct.unpack("<f", struct.pack("<f", value))[0], 1.0, 2.0]
    got = variants(raw, FLOAT32, 0, 3)
    assert got.shape == (1, 3 * 32, 10)
    want = [_single(raw[0, 0], b) for b in range(32)]
    for b, w in enumerate(want):
        row = got[0, b]
        if math.isfinite(w):
            assert row[0] == w and row[1:3].tolist() == [1.0, 2.0]
        else:
            assert math.isnan(row[0])
    assert np.isnan(got[0, :, 3:]).all()  # the other columns as they were


def test_the_variants_of_an_ascension_word_are_its_14_travelling_bits() -> None:
    """A Flock word: 16 bits, the two low ones dropped on the line; value = word * 36 / 32768
    (inches). Word 9100 (9.998 in, the reference's example) with bit k flipped, two's
    complement."""
    code = ValueCode(float32=False, scales=(36.0,) * 3 + (180.0,) * 3 + (1.0,) * 4, low_bit=2)
    raw = np.full((1, 10), np.nan)
    raw[0, 0:3] = [9100 * 36 / 32768, -4 * 36 / 32768, 0.0]
    got = variants(raw, code, 0, 1)
    want = []
    for k in range(2, 16):
        w = (9100 ^ (1 << k)) & 0xFFFF
        want.append((w - 0x10000 if w & 0x8000 else w) * 36 / 32768)
    assert got[0, :, 0].tolist() == pytest.approx(want, rel=0, abs=1e-12)


def _assembler(rate: float, flips: bool) -> FrameAssembler:
    pos, turn = spike_bounds(rate, 1.0)
    reach, reach_turn = spike_reach(rate, 1.0)
    return FrameAssembler(AssemblerSettings(
        stations=STATIONS, rate_hz=rate, jump_per_frame=4000.0 / rate,
        turn_per_frame_deg=20000.0 / rate, spike_pos=pos, spike_turn_deg=turn, reach_pos=reach,
        reach_turn_deg=reach_turn, value_code=FLOAT32 if flips else None,
        flip_pos=SPIKE_NOISE_CM, flip_turn_deg=SPIKE_NOISE_DEG))  # fmt: skip


def _single_of(v: float) -> float:
    return float(np.float32(v))


def _arm(n: int, rate: float) -> list[list[Record]]:
    """Three sensors moving smoothly (0.6 m/s, 30 deg/s), no frame counter, values singles."""
    out = []
    for f in range(n):
        t = f / rate
        out.append([
            Record(station=s, position=tuple(_single_of(x) for x in (
                10.0 * s + 60.0 * t, 13.0 - 5.0 * s + 10.0 * math.sin(t), 20.0 + s)),
                euler=tuple(_single_of(x) for x in (40.0 + 30.0 * t, 10.0 * s, -20.0 + 5.0 * t)))
            for s in STATIONS
        ])  # fmt: skip
    return out


def _feed(asm: FrameAssembler, frames: list[list[Record]], rate: float) -> list[object]:
    blocks = []
    for f, frame in enumerate(frames):
        t = f / rate + 0.0005
        if asm.overdue(t):
            blocks += asm.close_overdue(t)
        blocks += asm.feed(frame, t)
    blocks += asm.flush(len(frames) / rate + 1.0)
    return blocks


def test_a_flipped_sign_below_the_spike_bound_is_corrupt_at_40_hz() -> None:
    """At 40 Hz the spike bounds are 33 cm and no turn: a coordinate of 11 cm whose sign bit
    flipped (22 cm off) and an azimuth of 40 degrees sent as -40 (an 80-degree turn) are
    measured by the spike check alone; one flipped bit puts each back on its path."""
    rate = 40.0
    frames = _arm(40, rate)
    r = frames[12][0]
    assert 10.0 < r.position[1] < 12.0
    frames[12][0] = r._replace(position=(r.position[0], -r.position[1], r.position[2]))
    r = frames[25][2]
    frames[25][2] = r._replace(euler=(-r.euler[0], *r.euler[1:]))
    without = join(_feed(_assembler(rate, False), frames, rate))  # type: ignore[arg-type]
    assert (without.state == State.MEASURED).all()
    asm = _assembler(rate, True)
    b = join(_feed(asm, frames, rate))  # type: ignore[arg-type]
    assert b.seq.tolist() == list(range(40))
    assert lost_entries(b, Reason.CORRUPT) == {(12, 1), (25, 3)}
    assert asm.stats["spikes"] == 2


def test_a_one_frame_turn_that_no_flipped_bit_explains_is_measured() -> None:
    """A tennis serve's marker triad: a roll 79.5 degrees off both neighbours for one frame
    (-85.2, -5.89, -85.66 degrees), at 50 Hz. Its value one exponent bit away (x 16, -94.2) is
    9 degrees from its path, beyond the noise: a real record, measured."""
    rate = 50.0
    frames = _arm(30, rate)
    for f, roll in ((14, -85.2), (15, -5.89), (16, -85.66)):
        r = frames[f][1]
        frames[f][1] = r._replace(euler=(*r.euler[:2], _single_of(roll)))
    for f in (12, 13, 17, 18):  # the neighbours' neighbours on the same roll
        r = frames[f][1]
        frames[f][1] = r._replace(euler=(*r.euler[:2], _single_of(-85.4)))
    asm = _assembler(rate, True)
    b = join(_feed(asm, frames, rate))  # type: ignore[arg-type]
    assert (b.state == State.MEASURED).all()
    assert asm.stats["spikes"] == 0


def test_a_suspect_followed_by_a_cut_record_leaves_the_numbering_alone() -> None:
    """No counter or timestamp: frame 10's station 3 a suspect (a flipped sign, it waits for
    the station's next record) and frame 11's station 3 cut short. The partial-frame deadline
    closes both; frame 11 came a period after frame 10, so the timing model finds no frame
    lost between them: frames 10-19 keep their numbers."""
    rate = 40.0
    frames = _arm(20, rate)
    r = frames[10][2]
    frames[10][2] = r._replace(position=(*r.position[:2], -r.position[2]))  # 23 cm: 46 off
    frames[11] = frames[11][:2]
    asm = _assembler(rate, True)
    b = join(_feed(asm, frames, rate))  # type: ignore[arg-type]
    assert b.seq.tolist() == list(range(20))
    assert lost_entries(b, Reason.CORRUPT) == {(10, 3)}
    assert lost_entries(b, Reason.DROPPED) == {(11, 3)}


def test_a_record_after_its_station_s_lost_record_is_judged_across_it() -> None:
    """At 100 Hz (a Flock's rate): station 1's record of frame 20 lost (cut short), and its
    record of frame 21 with a word bit flipped, 45.7 cm off (18 in): judged against frames 19
    and 22 it leaves both and comes back further than a body reaches in a frame (12 cm), so
    it is corrupt, where with no record one frame before it was published measured. The
    same station moving on after its lost record of frame 30 is measured."""
    rate = 100.0
    frames = _arm(40, rate)
    frames[20] = frames[20][1:]
    r = frames[21][0]
    frames[21][0] = r._replace(position=(r.position[0], r.position[1] + 45.72, r.position[2]))
    frames[30] = frames[30][1:]
    asm = _assembler(rate, False)
    b = join(_feed(asm, frames, rate))  # type: ignore[arg-type]
    assert b.seq.tolist() == list(range(40))
    assert lost_entries(b, Reason.CORRUPT) == {(21, 1)}
    assert lost_entries(b, Reason.DROPPED) == {(20, 1), (30, 1)}
    assert asm.stats["spikes"] == 1


def _best_flip(value: float, target: float) -> float:
    """The distance to ``target`` of the nearest value one flipped bit from ``value``."""
    out = math.inf
    for b in range(32):
        f = _single(value, b)
        if math.isfinite(f):
            out = min(out, abs(f - target))
    return out


def test_a_record_a_flipped_bit_brings_only_a_few_times_closer_is_measured() -> None:
    """A record 4-10 cm off its path across its motion (a fast reversal, beyond the 2 cm noise
    but within the 33 cm spike bound at 40 Hz; it leaves both neighbours), where the value one
    bit away lands within the noise of the path but only 2 to 7 times closer than the record:
    no flip explains it (the rule asks for 8 times), and it is measured."""
    rate = 40.0
    frames = _arm(40, rate)
    path = (frames[19][1].position[2] + frames[21][1].position[2]) / 2
    for off in np.arange(4.0, 10.0, 0.01):
        z = _single_of(path + off)
        best = _best_flip(z, path)
        if best <= 0.9 * SPIKE_NOISE_CM and 2.0 <= abs(z - path) / best <= 7.0:
            break
    else:
        raise AssertionError("no such offset")
    r = frames[20][1]
    frames[20][1] = r._replace(position=(*r.position[:2], z))
    asm = _assembler(rate, True)
    b = join(_feed(asm, frames, rate))  # type: ignore[arg-type]
    assert (b.state == State.MEASURED).all()


def test_a_waiting_frame_s_deadline_leaves_the_next_frame_its_own() -> None:
    """No counter or timestamp, 40 Hz. Frame 10's station 3 a suspect (its z sign flipped,
    46 cm off: it waits for the station's next record) and frame 11's station 3 cut short,
    which only the next read's bytes show. At frame 12's poll frame 10 is overdue and goes
    out, judged by its past; frame 11 began a period later and stays until its own deadline,
    so its cut record joins it: no frame is invented and the later frames keep their
    numbers."""
    rate = 40.0
    frames = _arm(30, rate)
    r = frames[10][2]
    frames[10][2] = r._replace(position=(*r.position[:2], -r.position[2]))
    asm = _assembler(rate, True)
    blocks = []
    for f, frame in enumerate(frames):
        t = f / rate + 0.0005
        if asm.overdue(t):
            closed = asm.close_overdue(t)
            if f == 12:  # frame 10 only: frame 11 waits for the rest of its records
                assert [blk.seq.tolist() for blk in closed] == [[10]]
                assert len(asm.pending) == 2
            blocks += closed
        events: list[object] = list(frame)
        if f == 11:
            events = events[:2]  # station 3's bytes wait in the decoder
        elif f == 12:
            events = [Rejected(20, "cut short", station=3), *events]
        blocks += asm.feed(events, t)  # type: ignore[arg-type]
    b = join(blocks + asm.flush(1.0))
    assert b.seq.tolist() == list(range(30))
    assert lost_entries(b, Reason.CORRUPT) == {(10, 3), (11, 3)}


def test_a_flipped_bit_on_a_fast_move_that_stays_between_its_neighbours_is_corrupt() -> None:
    """At 100 Hz station 1 moves 5 cm a frame along x. Frame 20's z (21 cm) has its top
    mantissa bit flipped (8 cm up): the record is nearer its previous neighbour (9.4 cm) than
    the neighbours are to each other (10 cm), so it did not leave both, but it is further from
    their midpoint than half their step and the noise (8 against 7 cm), and one flipped bit
    puts it back on the path: corrupt. The same fast move without the flip is measured."""
    rate = 100.0
    frames = _arm(40, rate)
    for f, frame in enumerate(frames):
        r = frame[0]
        frame[0] = r._replace(position=(_single_of(10.0 + 500.0 * f / rate), *r.position[1:]))
    clean = join(_feed(_assembler(rate, True), frames, rate))  # type: ignore[arg-type]
    assert (clean.state == State.MEASURED).all()
    r = frames[20][0]
    assert r.position[2] == 21.0 and _single(21.0, 22) == 29.0
    frames[20][0] = r._replace(position=(*r.position[:2], 29.0))
    asm = _assembler(rate, True)
    b = join(_feed(asm, frames, rate))  # type: ignore[arg-type]
    assert b.seq.tolist() == list(range(40))
    assert lost_entries(b, Reason.CORRUPT) == {(20, 1)}
    assert asm.stats["spikes"] == 1


def test_a_flipped_angle_next_to_a_lost_record_is_corrupt() -> None:
    """At 40 Hz (no turn bound): station 2's record of frame 10 is lost, and its azimuth of
    frame 11 comes with its lowest exponent bit flipped (twice the angle, 48 degrees off): its
    path is the record before the lost one, and one flipped bit puts it back there. The same
    for frame 16's after the lost record of frame 14 (its path the record of frame 15 alone).
    Both are corrupt; the records around them measured."""
    rate = 40.0
    frames = _arm(40, rate)
    for lost, hit in ((10, 11), (14, 16)):
        frames[lost] = [frames[lost][0], frames[lost][2]]
        r = frames[hit][1]
        az = r.euler[0]
        assert 32.0 < az < 64.0 and _single(az, 23) == 2 * az
        frames[hit][1] = r._replace(euler=(_single(az, 23), *r.euler[1:]))
    asm = _assembler(rate, True)
    b = join(_feed(asm, frames, rate))  # type: ignore[arg-type]
    assert b.seq.tolist() == list(range(40))
    assert lost_entries(b, Reason.CORRUPT) == {(11, 2), (16, 2)}
    assert lost_entries(b, Reason.DROPPED) == {(10, 2), (14, 2)}


def test_a_flipped_angle_in_an_accelerating_turn_is_corrupt() -> None:
    """At 40 Hz station 2's elevation, 4 degrees, speeds up by 3 degrees a frame each frame from
    frame 16 (4 + 1.5 (f - 16)^2). Frame 20's (28 degrees) comes with its lowest exponent bit
    flipped (14): the line through the two records before it misses the true 28 by 3 degrees,
    so the value one bit away is only 3.7 times closer to it than the record; on the parabola
    through the three records before it lies exactly, and the neighbours' midpoint misses it
    by 1.5 degrees: corrupt. The same turn without the flip is measured."""
    rate = 40.0
    frames = _arm(24, rate)
    for f in range(24):
        r = frames[f][1]
        frames[f][1] = r._replace(euler=(r.euler[0], 4.0 + 1.5 * max(0, f - 16) ** 2, r.euler[2]))
    clean = join(_feed(_assembler(rate, True), frames, rate))  # type: ignore[arg-type]
    assert (clean.state == State.MEASURED).all()
    r = frames[20][1]
    assert r.euler[1] == 28.0 and _single(28.0, 23) == 14.0
    frames[20][1] = r._replace(euler=(r.euler[0], 14.0, r.euler[2]))
    asm = _assembler(rate, True)
    b = join(_feed(asm, frames, rate))  # type: ignore[arg-type]
    assert b.seq.tolist() == list(range(24))
    assert lost_entries(b, Reason.CORRUPT) == {(20, 2)}


@pytest.mark.parametrize("per_read", [1, 40], ids=["live", "replay"])
@pytest.mark.parametrize("rate", [240.0, 60.0])
def test_two_damaged_records_in_a_row_are_both_corrupt(rate: float, per_read: int) -> None:
    """Station 2's z (22 cm) comes with the same mantissa bit flipped in two records in a row,
    30 cm in frames 20 and 21, as a line fault that hits one byte of a burst twice. Frame
    20's record is nearer its damaged next record than that one is to the record before: it
    has not left both neighbours, and one flipped bit puts it 4 cm from their midpoint, no
    closer than it is. Judged across its next record, against the records before it and two
    after, one flipped bit puts each of the two back on its path: both corrupt, every other
    entry measured, live (a frame a read: the first waits for the third) and replayed (all
    in one read)."""
    frames = _arm(40, rate)
    for f in (20, 21):
        r = frames[f][1]
        assert r.position[2] == 22.0
        frames[f][1] = r._replace(position=(*r.position[:2], _single(22.0, 22)))
    assert [frames[f][1].position[2] for f in (20, 21)] == [30.0, 30.0]
    asm = _assembler(rate, True)
    blocks = []
    for k in range(0, 40, per_read):
        t = (k + per_read - 1) / rate + 0.0005
        if asm.overdue(t):
            blocks += asm.close_overdue(t)
        blocks += asm.feed([r for f in frames[k : k + per_read] for r in f], t)
    b = join(blocks + asm.flush(41 / rate))
    assert b.seq.tolist() == list(range(40))
    assert lost_entries(b, Reason.CORRUPT) == {(20, 2), (21, 2)}
    assert (b.state == State.MEASURED).sum() == 40 * 3 - 2


def test_a_damaged_record_whose_next_is_damaged_under_the_noise_is_corrupt() -> None:
    """At 60 Hz (spike bound 15.9 cm) station 2's z comes 4 cm off in frame 20 (one flipped
    mantissa bit: 18 for 22), and frame 21's x 1.5 cm off, under the 2 cm noise bound: no
    check can tell that one, but it moves the neighbours' midpoint 0.75 cm, so that one
    flipped bit puts frame 20's record only 5 times closer to it. Judged across frame 21's,
    against the record two frames on, frame 20's is corrupt; frame 21's is measured, as its
    damage cannot be seen."""
    rate = 60.0
    frames = _arm(40, rate)
    r = frames[20][1]
    frames[20][1] = r._replace(position=(*r.position[:2], _single(22.0, 21)))
    r = frames[21][1]
    frames[21][1] = r._replace(position=(_single_of(r.position[0] + 1.5), *r.position[1:]))
    asm = _assembler(rate, True)
    b = join(_feed(asm, frames, rate))  # type: ignore[arg-type]
    assert b.seq.tolist() == list(range(40))
    assert lost_entries(b, Reason.CORRUPT) == {(20, 2)}
    assert asm.stats["spikes"] == 1
