"""The steady lane (C) against the Python path: the same bytes in, the same everything out.

Each stream is fed to two pipelines, one with the lane and one without, read by read (live) or
in batches of chunks to ``feed_many`` (replay); the messages, every frame-store array, the
assembler's state and the counters must be equal, bit for bit, and the lane must have taken
steady reads (so that equality is not the trivial one of a lane that never ran).
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import struct
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from mocapd.commands.replay import ReplayRun
from mocapd.config import parse_config
from mocapd.drivers.base import Record
from mocapd.drivers.capture import CaptureWriter
from mocapd.emulator.motion import generated_arm
from mocapd.fastpath import lane
from mocapd.pipeline.chain import Pipeline
from mocapd.pipeline.frames import euler_to_quat
from mocapd.pipeline.gaps import GapPolicy
from mocapd.pipeline.messages import Message

needs_lane = pytest.mark.skipif(lane.Lane is None, reason="the _lane extension is not built")

N_ST = 3
MOTION = generated_arm(seconds=2.0, n_stations=N_ST, seed=7)
EULER = MOTION.euler_deg()


def config(output: str = "[2, 4, 8, 9, 1]", units: str = "mm", extra: str = ", stale: true") -> str:
    ids = list(range(1, N_ST + 1))
    return (
        f"tracker: {{driver: liberty, rate_hz: 240, units: {units}, output: {output},"
        f" stations: {ids}}}\nskeleton: {{2: 1, 3: 2}}\n"
        f"fill: {{mode: hold, max_gap_frames: 10, lookahead_frames: 3{extra}}}\n"
    )


def stream(
    cfg: str,
    seed: int,
    n: int = 300,
    fc0: int = 0,
    ts0: int = 0,
    faults: float = True,
    scale: float = 1.0,
    reads: Sequence[int] = (1, 1, 1, 1, 2, 3, 8, 9),
    still: Sequence[int] = (),
    hops: Mapping[tuple[int, int], Sequence[float]] = MappingProxyType({}),
    euler: NDArray[np.float64] = EULER,
    drops: frozenset[tuple[int, int]] = frozenset(),
) -> list[tuple[float, bytes]]:
    """Reads of a generated arm: mostly one frame each, some of 2..9 frames, and (with
    ``faults``) stale repeats, dropped records, device errors, a corrupted header and frames
    cut across two reads (``faults`` < 1: that share of their rates); ``reads``: the frames a
    read may have. ``fc0``/``ts0`` start the counter and the timestamp (near 2**32: they
    wrap). The stations in ``still`` keep their first pose (a sensor at rest); ``hops``: cm
    added to the position of (frame, station), as flipped bits of floats do; ``euler``: the
    angles played, if not the arm's; ``drops``: the (frame, station) records left out."""
    rng = np.random.default_rng(seed)
    probe = Pipeline(parse_config(cfg), steady_lane=False)
    enc = probe.driver.encoder(probe.device_settings)
    last: dict[int, tuple[Any, Any]] = {}
    frames: list[bytes] = []
    for f in range(n):
        data = b""
        for s in range(1, N_ST + 1):
            m = 0 if s in still else f % MOTION.positions.shape[0]
            pos = MOTION.positions[m, s - 1] * scale + np.asarray(hops.get((f, s), (0, 0, 0)))
            eul = euler[m, s - 1]
            if faults and s in last and rng.random() < 0.03 * faults:
                pos, eul = last[s]  # a stale repeat
            last[s] = (pos, eul)
            if (f, s) in drops or (faults and rng.random() < 0.01 * faults):
                continue  # dropped
            error = 3 if faults and rng.random() < 0.01 * faults else 0
            quat = tuple(euler_to_quat(np.asarray(eul, dtype=np.float64)).tolist())
            data += enc.encode(
                Record(station=s, position=tuple(pos), euler=tuple(eul),  # type: ignore[arg-type]
                       quaternion=quat, error=error,
                       timestamp_ms=(ts0 + round(f * 1000 / 240)) % 2**32,
                       frame_count=(fc0 + f) % 2**32)
            )  # fmt: skip
        if faults and rng.random() < 0.005 * faults:
            data = data[:3] + bytes([data[3] ^ 0x10]) + data[4:]
        frames.append(data)
    chunks: list[tuple[float, bytes]] = []
    f = 0
    while f < n:
        k = int(rng.choice(reads))
        t = (f + k - 1) / 240 + 0.0007
        data = b"".join(frames[f : f + k])
        if faults and rng.random() < 0.03 * faults and len(data) > 20:
            chunks += [(t, data[:17]), (t + 1e-4, data[17:])]
        else:
            chunks.append((t, data))
        f += k
    return chunks


def feed(
    cfg: str, chunks: list[tuple[float, bytes]], steady_lane: bool, batches: Sequence[int] = ()
) -> tuple[Pipeline, list[Message]]:
    """The messages of :func:`feed_calls`, in one list."""
    p, calls = feed_calls(cfg, chunks, steady_lane, batches)
    return p, [m for call in calls for m in call]


def feed_calls(
    cfg: str, chunks: list[tuple[float, bytes]], steady_lane: bool, batches: Sequence[int] = ()
) -> tuple[Pipeline, list[list[Message]]]:
    """The messages of each call: read by read, each after a poll (live); or with ``batches``,
    ``feed_many`` on batches of that many chunks in turn, then ``finish`` (replay)."""
    p = Pipeline(parse_config(cfg), steady_lane=steady_lane)
    if not batches:
        return p, [p.poll(t) + p.feed(d, t) for t, d in chunks]
    calls, i = [], 0
    for k in itertools.cycle(batches):
        if i >= len(chunks):
            break
        calls.append(p.feed_many(chunks[i : i + k]))
        i += k
    calls.append(p.finish(chunks[-1][0] + 1.0))
    return p, calls


def assert_same(a: Pipeline, b: Pipeline) -> None:
    """``a`` (with the lane) and ``b`` (without) in the same state, and the lane took frames."""
    assert_same_state(a, b)
    assert a.stats["steady_lane_frames"] > 0
    assert b.stats["steady_lane_frames"] == 0


def assert_same_state(a: Pipeline, b: Pipeline, ignore: tuple[str, ...] = ()) -> None:
    """Every frame-store array, the assembler's state and the counters (but the lane's own, and
    the arrays and counters named in ``ignore``) of ``a`` and ``b`` equal, bit for bit."""
    for name in ("seq", "time", "arrival", "state", "reason", "pos", "euler", "quat", "error",
                 "decided"):  # fmt: skip
        if name in ignore:
            continue
        x, y = getattr(a.store, name), getattr(b.store, name)
        assert x.dtype == y.dtype
        assert x.tobytes() == y.tobytes(), name  # bit for bit, NaN included
    assert (a.store.start, a.store.end, a.policy.sent) == (
        b.store.start,
        b.store.end,
        b.policy.sent,
    )
    for name in ("next_seq", "last_fc", "last_ts", "ts_epoch", "last_time"):
        assert getattr(a.assembler, name) == getattr(b.assembler, name), name
    assert a.assembler.last_raw.tobytes() == b.assembler.last_raw.tobytes()
    sa, sb = dict(a.stats), dict(b.stats)
    for name in ("steady_lane_frames", *ignore):
        sa.pop(name, None)
        sb.pop(name, None)
    assert sa == sb


def check(
    cfg: str, chunks: list[tuple[float, bytes]], batches: Sequence[int] = ()
) -> tuple[Pipeline, list[Message]]:
    """Both pipelines fed alike (see :func:`feed`): the same messages call by call, the same
    state; the lane's pipeline and its messages."""
    with_lane, a = feed_calls(cfg, chunks, True, batches)
    without, b = feed_calls(cfg, chunks, False, batches)
    assert a == b
    assert_same(with_lane, without)
    return with_lane, [m for call in a for m in call]


@needs_lane
@pytest.mark.parametrize("seed", range(4))
def test_faulty_streams_give_the_python_paths_messages_and_state(seed: int) -> None:
    cfg = config()
    p, _ = check(cfg, stream(cfg, seed))
    assert p.stats["stale"] > 0 and p.stats["filled"] > 0


@needs_lane
def test_the_lane_takes_every_steady_read() -> None:
    """A clean stream: the first read starts the numbering and the second teaches the lane
    the headers (both Python); every later read of one to eight frames is the lane's."""
    cfg = config()
    chunks = stream(cfg, seed=9, faults=False)
    p, _ = check(cfg, chunks)
    assert p.stats["steady_lane_frames"] == steady_frames(cfg, chunks)


@needs_lane
def test_fast_smooth_motion_is_the_lanes() -> None:
    """Six times the arm's speed: steps of up to 9 cm a frame (22 m/s), beyond the step of a
    suspect spike (1.9 cm at 240 Hz) but on the path the two records before extrapolate to
    (within 0.35 cm): every read after the second is the lane's, as at the arm's own speed."""
    cfg = config()
    chunks = stream(cfg, seed=9, faults=False, scale=6.0)
    p, _ = check(cfg, chunks)
    assert p.stats["steady_lane_frames"] == steady_frames(cfg, chunks)
    assert p.stats["spikes"] == 0


@needs_lane
def test_a_spike_on_fast_motion_leaves_the_lane_and_is_corrupt() -> None:
    """An 8 cm hop of one record across that motion (4 cm a frame there): the lane declines
    it, the Python path judges it a spike (the same messages and state with the lane and
    without), and the frames around it are the lane's again."""
    cfg = config()
    step = (MOTION.positions[151, 1] - MOTION.positions[149, 1]) * 3.0
    across = np.cross(step, (0.0, 0.0, 1.0))
    assert 3.0 < np.linalg.norm(step) < 6.0
    hop = 8.0 * across / np.linalg.norm(across)
    chunks = stream(cfg, seed=9, faults=False, scale=6.0, hops={(150, 2): tuple(hop)})
    p, messages = check(cfg, chunks)
    assert p.stats["spikes"] == 1
    frames = {m.seq: json.loads(m.payload) for m in messages if m.kind == "frame"}
    assert [e["state"] for e in frames[150]["stations"]] == ["measured", "filled", "measured"]
    assert p.stats["steady_lane_frames"] >= steady_frames(cfg, chunks) - 20


@needs_lane
def test_fast_turns_are_the_lanes_and_a_turned_record_is_a_spike() -> None:
    """Every sensor spinning at 3000 deg/s (12.5 degrees a frame, beyond the 7.1 of a suspect
    spike at 240 Hz, across the azimuth's wrap at 180): the lane takes every read; an
    elevation 32 degrees off in one record leaves the lane and is a spike."""
    spun = EULER.copy()
    f = np.arange(spun.shape[0])[:, None]
    spun[:, :, 0] = (12.5 * f + 170.0 + 40.0 * np.arange(N_ST)) % 360.0 - 180.0
    spun[:, :, 1] = 20.0 * np.sin(f / 30.0)
    cfg = config()
    chunks = stream(cfg, seed=9, faults=False, euler=spun)
    p, _ = check(cfg, chunks)
    assert p.stats["steady_lane_frames"] == steady_frames(cfg, chunks)
    assert p.stats["spikes"] == 0
    spun[150, 1, 1] += 32.0
    chunks = stream(cfg, seed=9, faults=False, euler=spun)
    p, _ = check(cfg, chunks)
    assert p.stats["spikes"] == 1
    assert p.stats["steady_lane_frames"] == steady_frames(cfg, chunks) - 1


@needs_lane
def test_a_flipped_angle_next_to_a_lost_record_leaves_the_lane_and_is_corrupt() -> None:
    """Station 2's records of frames 100 and 200 lost, and the azimuths of its records of
    frames 101 and 202 with the mantissa bit flipped that moves them 3-6 degrees (below the
    spike bounds at 240 Hz): the path of each is the one record of the two before it that
    came. The lane declines both, the Python path judges them corrupt (the same messages and
    state with the lane and without)."""
    flipped = EULER.copy()
    for f in (101, 202):
        az = float(np.float32(flipped[f, 1, 0]))
        (u,) = struct.unpack("<I", struct.pack("<f", az))
        options = [struct.unpack("<f", struct.pack("<I", u ^ (1 << b)))[0] for b in range(23)]
        flipped[f, 1, 0] = next(v for v in options if 3.0 < abs(v - az) < 6.0)
    cfg = config()
    drops = frozenset({(100, 2), (200, 2)})
    chunks = stream(cfg, seed=9, faults=False, euler=flipped, drops=drops)
    p, messages = check(cfg, chunks)
    frames = {m.seq: json.loads(m.payload) for m in messages if m.kind == "frame"}
    odd = {(seq, e["id"]): e["state"] for seq, f in frames.items() for e in f["stations"]
           if e["state"] != "measured"}  # fmt: skip
    assert odd == {(100, 2): "filled", (101, 2): "filled", (200, 2): "filled",
                   (202, 2): "filled"}  # fmt: skip
    assert p.stats["spikes"] == 2


def steady_frames(cfg: str, chunks: list[tuple[float, bytes]]) -> int:
    """Frames of a clean stream's reads after the second that have at most 8 frames."""
    frame = len(stream(cfg, seed=0, n=1, faults=False)[0][1])
    return sum(len(d) // frame for _, d in chunks[2:] if len(d) <= 8 * frame)


@needs_lane
def test_a_sensor_at_rest_is_the_lanes_and_measured() -> None:
    """Station 2 at rest sends the same values every frame, as a quantised device does
    (decision 020: a measurement). With stale marking off (the default) every steady read is
    still the lane's and every entry ``measured``; and one of its records sent again after
    the frame it belongs to (its counter not advanced: the device re-sent it) is still a
    repeat, dropped, though its values are those of every record of that station."""
    cfg = config(extra="")
    clean = stream(cfg, seed=9, faults=False, reads=(1,), still=(2,))
    rec = len(clean[0][1]) // N_ST
    resent = (40, 120, 250)  # frame k's station 2 again, at the start of frame k + 1's read
    chunks = [(t, clean[f - 1][1][rec : 2 * rec] + d) if f - 1 in resent else (t, d)
              for f, (t, d) in enumerate(clean)]  # fmt: skip
    p, msgs = check(cfg, chunks)
    assert p.stats["repeats"] == len(resent)
    assert p.stats["stale"] == 0
    assert p.stats["steady_lane_frames"] == steady_frames(cfg, clean) - len(resent)
    assert len(msgs) == len(clean)
    states = {e["state"] for m in msgs for e in json.loads(m.payload)["stations"]}
    assert states == {"measured"}
    still = {tuple(e["pos"]) for m in msgs for e in json.loads(m.payload)["stations"]
             if e["id"] == 2}  # fmt: skip
    assert len(still) == 1


def with_bytes(chunk: tuple[float, bytes], inside: bytes, frame: int) -> tuple[float, bytes]:
    """``chunk`` (whole frames of ``frame`` bytes, output ``[2, 4, 8, 9, 1]``) with ``inside``
    written over each frame's last record from its x position on."""
    t, d = chunk
    x = (N_ST - 1) * (frame // N_ST) + 8  # after the 8-byte header
    b = bytearray(d)
    for f in range(0, len(d), frame):
        b[f + x : f + x + len(inside)] = inside
    return t, bytes(b)


@needs_lane
def test_record_starts_inside_a_sensor_at_rest() -> None:
    """The last station at rest with values whose bytes hold the record start ``LY``: every
    record of the stream's last station has it. In the first half what follows is no header
    (station 0; x 32.09): the decoder holds nothing back, and the lane takes every steady
    read, all measured. In the second half it is a whole valid header (station 3, continuous,
    the payload's size; x 131.35, y 3.1e-39): the decoder holds each last record back, and the
    lane takes none. (The jump gate is off: the pose jumps between the halves.)"""
    cfg = config(extra=", gate_speed_m_s: 0, gate_turn_deg_s: 0")
    clean = stream(cfg, seed=9, faults=False, still=(N_ST,))
    half = len(clean) // 2
    no_header, header = b"LY\x00\x42", b"LY\x03\x43\x00\x00\x22\x00"
    frame = len(clean[0][1])
    chunks = [with_bytes(c, no_header, frame) for c in clean[:half]]
    chunks += [with_bytes(c, header, frame) for c in clean[half:]]
    p, msgs = check(cfg, chunks)
    assert p.stats["steady_lane_frames"] == steady_frames(cfg, chunks[:half])
    n_first = sum(len(d) for _, d in chunks[:half]) // frame
    first = [e for m in msgs[:n_first] for e in json.loads(m.payload)["stations"]]
    assert {e["state"] for e in first} == {"measured"}
    x_mm = round(struct.unpack("<f", no_header)[0] * 10, 4)  # the device sends cm
    assert {e["pos"][0] for e in first if e["id"] == N_ST} == {x_mm}


@needs_lane
@pytest.mark.parametrize(
    ("output", "units"),
    [
        ("[2, 4, 8, 9, 1]", "cm"),
        ("[2, 4, 8, 9, 1]", "in"),
        ("[2, 4, 8, 9, 1]", "m"),
        ("[2, 4, 7, 9, 1]", "mm"),  # the device's own quaternion, no timestamp
        ("[8, 9, 2, 4, 7]", "mm"),  # integers first: values in one span, counter before them
        ("[2, 9, 4]", "mm"),  # position and Euler apart: two spans
    ],
)
def test_output_lists_and_units(output: str, units: str) -> None:
    cfg = config(output, units)
    check(cfg, stream(cfg, seed=11, n=200))


@needs_lane
def test_counter_and_timestamp_wrapping_past_2_32() -> None:
    cfg = config()
    chunks = stream(cfg, seed=3, fc0=2**32 - 50, ts0=2**32 - 100, faults=False)
    p, msgs = check(cfg, chunks)
    assert p.assembler.ts_epoch == 2**32
    seqs = [m.seq for m in msgs]  # the device's count, continued past the wrap
    assert seqs == list(range(2**32 - 50, 2**32 - 50 + len(seqs)))
    assert p.stats["steady_lane_frames"] == steady_frames(cfg, chunks)


@needs_lane
def test_writing_past_the_end_of_the_frame_store_ring() -> None:
    """More frames than the store holds: the lane's rows wrap as ``FrameStore.rows`` does,
    in a clean stream (the lane takes every frame across the wrap) and a faulty one (fills
    read rows the lane wrote on both sides of it). The motion repeats every 2 s, a jump the
    jump gate would take for implausible: it is off here."""
    cfg = config(extra=", stale: true, gate_speed_m_s: 0, gate_turn_deg_s: 0")
    n = Pipeline(parse_config(cfg)).store.cap + 504  # past the end by two seconds
    for faults in (False, True):
        chunks = stream(cfg, seed=6, n=n, faults=faults)
        p, _ = check(cfg, chunks)
        assert p.store.end > p.store.cap
    clean = stream(cfg, seed=6, n=n, faults=False)
    assert feed(cfg, clean, True)[0].stats["steady_lane_frames"] == steady_frames(cfg, clean)


@needs_lane
def test_stale_marking_off_takes_repeats_as_measured() -> None:
    cfg = config(extra=", stale: false")
    p, _ = check(cfg, stream(cfg, seed=5))
    assert p.stats["stale"] == 0


@needs_lane
def test_negative_zero_and_large_values_print_alike() -> None:
    """Positions near the decoder's bound (2048 cm), signs, values that round to zero."""
    cfg = config(units="m")
    chunks = stream(cfg, seed=2, n=120, faults=False, scale=-0.0)
    check(cfg, chunks)
    # 30 times the motion's size is 30 times its speed: beyond the gate's and the spike
    # check's bounds (off here), which would keep the reads off the lane.
    off = config(units="mm", extra=", stale: true, gate_speed_m_s: 0, gate_turn_deg_s: 0")
    check(off, stream(off, seed=2, n=120, faults=False, scale=30.0))


@needs_lane
def test_no_lane_where_it_cannot_serve() -> None:
    """Predict mode or an output list without the frame counter: the Python path alone (the
    lane is never built or never used)."""
    for cfg in (
        config().replace("mode: hold", "mode: predict"),
        config(output="[2, 4, 8, 1]"),
    ):
        p, _ = feed(cfg, stream(cfg, seed=1, n=60, faults=False), True)
        assert p.stats["steady_lane_frames"] == 0


@needs_lane
def test_environment_turns_the_lane_off(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(lane.ENV, "off")
    cfg = config()
    p, _ = feed(cfg, stream(cfg, seed=1, n=30, faults=False), True)
    assert p.stats["steady_lane_frames"] == 0


@pytest.mark.skipif(not shutil.which("cc") and not os.environ.get("CC"), reason="no C compiler")
def test_the_extension_is_built_where_a_compiler_is() -> None:
    """setup.py builds it optionally; on a machine with a compiler, a silent failure would
    leave the daemon on the slow path."""
    assert lane.wanted() or os.environ.get(lane.ENV) == "off"


REPLAY_READS = (1, 2, 4, 4, 4, 8)
"""Frames per read in a replay's capture: a USB-serial adapter delivers a few frames a read,
never more than the lane takes (so the faults alone decide how often it declines)."""
REPLAY_BATCHES = [(1,), (3, 1, 17, 2), (40,), (1000,)]
"""Chunks per ``feed_many`` call: a lane offer between every two calls, mixed sizes, a
replay's (many calls to a gap), the whole stream in one call."""


@needs_lane
@pytest.mark.parametrize("batches", REPLAY_BATCHES)
@pytest.mark.parametrize(("seed", "faults"), [(0, 1.0), (1, 1.0), (2, 0.2), (3, 0.2)])
def test_feed_many_gives_the_python_paths_messages_and_state(
    seed: int, faults: float, batches: tuple[int, ...]
) -> None:
    """Drops, stale repeats, device errors, corrupt headers, frames split across reads: the
    lane takes what it can, held behind gaps or not, and ``feed_many`` publishes what the
    Python path alone does, in the same calls, in the same order, counting alike. (With the
    faults at a fifth of their rates the lane's runs are long, and it takes most frames even
    in large batches.)"""
    cfg = config()
    p, _ = check(cfg, stream(cfg, seed, faults=faults, reads=REPLAY_READS), batches)
    assert p.stats["stale"] > 0 and p.stats["filled"] > 0 and p.stats["held_frames"] > 0
    if faults < 1:
        assert p.stats["steady_lane_frames"] > p.stats["frames"] / 2


def recut(chunks: list[tuple[float, bytes]], size: int) -> list[tuple[float, bytes]]:
    """Each chunk as reads of ``size`` bytes at its time (a pty fed that many at a time)."""
    return [(t, d[a : a + size]) for t, d in chunks for a in range(0, len(d), size)]


@needs_lane
@pytest.mark.parametrize("batches", REPLAY_BATCHES[1:3])
def test_feed_many_of_reads_that_are_not_whole_frames(batches: tuple[int, ...]) -> None:
    """One frame's bytes a read (a pty fed frame by frame: whole frames, but cut apart after
    a missing record until the chunk ends), and reads of 50 bytes (never a whole frame: the
    lane declines them all, then takes the clean reads that follow)."""
    cfg = config()
    faulty = stream(cfg, seed=3)
    frame = len(stream(cfg, seed=0, n=1, faults=False)[0][1])
    p, _ = check(cfg, recut(faulty, frame), batches)
    assert p.stats["steady_lane_frames"] > p.stats["frames"] / 2
    clean = stream(cfg, seed=4, n=300, fc0=300, ts0=1250, faults=False)  # the counter goes on
    p, _ = check(cfg, recut(faulty, 50) + [(t + 1.25, d) for t, d in clean], batches)
    assert 0 < p.stats["steady_lane_frames"] < 300


def then_clean(
    cfg: str, chunks: list[tuple[float, bytes]], n: int, fc0: int = 0, ts0: int = 0
) -> list[tuple[float, bytes]]:
    """``chunks`` (a :func:`stream` from ``fc0`` and ``ts0``), then ``n`` clean frames that go
    on from them."""
    f = round(chunks[-1][0] * 240) + 1  # the last chunk's time is its last frame's
    ts = ts0 + round(f * 1000 / 240)
    more = stream(cfg, seed=f, n=n, fc0=fc0 + f, ts0=ts, faults=False)
    return chunks + [(t + f / 240, d) for t, d in more]


@needs_lane
@pytest.mark.parametrize("batches", [(7,), (5000,)])
def test_feed_many_across_restarts_and_store_pieces(batches: tuple[int, ...]) -> None:
    """Calls of more frames than a quarter of the store (``_process`` appends such a block in
    pieces, each sent before the next: held behind a gap, or straight out if clean), the ring
    wrapping, and the device restarting its counter (a new numbering: the frames before it
    out first, straight or after a final step)."""
    cfg = config()
    first = then_clean(cfg, stream(cfg, seed=6, n=1200), 3000)
    fc0, ts0 = 90_000, 7_000_000
    again = then_clean(cfg, stream(cfg, seed=7, n=1200, fc0=fc0, ts0=ts0), 300, fc0, ts0)
    chunks = first + [(t + 30.0, d) for t, d in again]
    p, msgs = check(cfg, chunks, batches)
    assert p.stats["restarts"] == 1 and len(msgs) == p.stats["frames_out"] > 5600


@pytest.mark.parametrize("seed", range(2))
def test_a_fills_window_leaves_out_the_frames_between_its_runs(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A replay's batch fills its gaps in one call, from only the frames their fills read
    (``GapPolicy.window``): the same values as from every frame between the first and the
    last, as the window was."""
    cfg = config()
    chunks = stream(cfg, seed, n=1200)
    window = GapPolicy.window
    holes = []

    def counted(self: GapPolicy, runs: list[Any], upto: int) -> Any:
        seqs = window(self, runs, upto)
        holes.append(seqs.size < upto - seqs[0])
        return seqs

    monkeypatch.setattr(GapPolicy, "window", counted)
    parts, a = feed(cfg, chunks, False, (1000,))
    assert any(holes)

    def contiguous(self: GapPolicy, runs: list[Any], upto: int) -> Any:
        """The window as it was: every frame from the first one a fill reads on."""
        c, st = self.s.context_frames, self.store
        lo = min(self.reads(r)[0] if r.closed else r.lo - 1 - c for r in runs)
        return np.arange(max(lo, st.start, st.end - st.cap), upto)

    monkeypatch.setattr(GapPolicy, "window", contiguous)
    whole, b = feed(cfg, chunks, False, (1000,))
    assert a == b
    assert_same_state(parts, whole)


@needs_lane
def test_replay_across_a_port_reopen_with_the_lanes_frames_held(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A reopen marker in a capture (``ReplayRun.batches``: ``feed_many``, ``poll``, then
    ``device_reset``) where frames the lane took wait behind a gap for its look-ahead: the
    same replay with the lane as without."""
    cfg = config(extra=", stale: true, gate_speed_m_s: 0, gate_turn_deg_s: 0")
    chunks = stream(cfg, seed=8, n=600, faults=0.2, reads=REPLAY_READS)

    def held_after(i: int) -> bool:
        p = Pipeline(parse_config(cfg))
        p.feed_many(chunks[: i + 1])
        return bool(p._held) and not p.poll(chunks[i][0])

    at = next(i for i in range(len(chunks) // 2, len(chunks)) if held_after(i))
    path = tmp_path / "reopen.mcap"
    with CaptureWriter(path, {"driver": "liberty"}) as w:
        for i, (t, d) in enumerate(chunks):
            w.write(t, d)
            if i == at:
                w.mark(t, "reopen /dev/ttyUSB0")
    held: list[int] = []
    reset = Pipeline.device_reset

    def device_reset(self: Pipeline) -> None:
        held.append(len(self._held))
        reset(self)

    monkeypatch.setattr(Pipeline, "device_reset", device_reset)

    def replay() -> tuple[Pipeline, list[Message]]:
        run = ReplayRun.open(str(path), parse_config(cfg))
        out = [m for _, msgs in run.batches() for m in msgs]
        return run.pipeline, out + run.finish()

    p, a = replay()
    monkeypatch.setenv(lane.ENV, "off")
    q, b = replay()
    assert a == b
    assert_same(p, q)
    assert held == [1, 0] and p.stats["device_resets"] == 1
