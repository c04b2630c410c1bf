"""The steady lane (C) against the Python path: the same bytes in, the same everything out.

Each stream is fed read by read to two pipelines, one with the lane and one without; the
messages, every frame-store array, the assembler's state and the counters must be equal, bit
for bit, and the lane must have taken the steady reads (so that equality is not the trivial
one of a lane that never ran).
"""

from __future__ import annotations

import os
import shutil
from typing import Any

import numpy as np
import pytest

from mocapd.daemon import lane
from mocapd.daemon.config import parse_config
from mocapd.daemon.messages import Message
from mocapd.daemon.pipeline import Pipeline
from mocapd.drivers.base import Record
from mocapd.drivers.motion import generated_arm

needs_lane = pytest.mark.skipif(lane.Lane is None, reason="the _lane extension is not built")

N_ST = 3
MOTION = generated_arm(seconds=2.0, n_stations=N_ST, seed=7)
EULER = MOTION.euler_deg()


def config(output: str = "[2, 4, 8, 9, 1]", units: str = "mm", extra: str = "") -> str:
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
    faults: bool = True,
    scale: float = 1.0,
) -> list[tuple[float, bytes]]:
    """Reads of a generated arm: mostly one frame each, some of 2..9 frames, and (with
    ``faults``) stale repeats, dropped records, device errors, a corrupted header and frames
    cut across two reads. ``fc0``/``ts0`` start the counter and the timestamp (near 2**32: they
    wrap)."""
    rng = np.random.default_rng(seed)
    probe = Pipeline(parse_config(cfg), steady_lane=False)
    enc = probe.driver.encoder(probe.device_settings)
    last: dict[int, tuple[Any, Any]] = {}
    frames: list[bytes] = []
    for f in range(n):
        data = b""
        for s in range(1, N_ST + 1):
            pos = MOTION.positions[f % MOTION.positions.shape[0], s - 1] * scale
            eul = EULER[f % EULER.shape[0], s - 1]
            if faults and s in last and rng.random() < 0.03:
                pos, eul = last[s]  # a stale repeat
            last[s] = (pos, eul)
            if faults and rng.random() < 0.01:
                continue  # dropped
            error = 3 if faults and rng.random() < 0.01 else 0
            half = np.deg2rad(eul) / 2
            quat = (float(np.cos(half[0])), 0.0, float(np.sin(half[1])), -0.5)
            data += enc.encode(
                Record(station=s, position=tuple(pos), euler=tuple(eul),  # type: ignore[arg-type]
                       quaternion=quat, error=error,
                       timestamp_ms=(ts0 + round(f * 1000 / 240)) % 2**32,
                       frame_count=(fc0 + f) % 2**32)
            )  # fmt: skip
        if faults and rng.random() < 0.005:
            data = data[:3] + bytes([data[3] ^ 0x10]) + data[4:]
        frames.append(data)
    chunks: list[tuple[float, bytes]] = []
    f = 0
    while f < n:
        k = int(rng.choice([1, 1, 1, 1, 2, 3, 8, 9]))
        t = (f + k - 1) / 240 + 0.0007
        data = b"".join(frames[f : f + k])
        if faults and rng.random() < 0.03 and len(data) > 20:
            chunks += [(t, data[:17]), (t + 1e-4, data[17:])]
        else:
            chunks.append((t, data))
        f += k
    return chunks


def feed(
    cfg: str, chunks: list[tuple[float, bytes]], steady_lane: bool
) -> tuple[Pipeline, list[Message]]:
    p = Pipeline(parse_config(cfg), steady_lane=steady_lane)
    out: list[Message] = []
    for t, d in chunks:
        out += p.poll(t) + p.feed(d, t)
    return p, out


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


def check(cfg: str, chunks: list[tuple[float, bytes]]) -> tuple[Pipeline, list[Message]]:
    with_lane, a = feed(cfg, chunks, True)
    without, b = feed(cfg, chunks, False)
    assert a == b
    assert_same(with_lane, without)
    return with_lane, a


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


def steady_frames(cfg: str, chunks: list[tuple[float, bytes]]) -> int:
    """Frames of a clean stream's reads after the second that have at most 8 frames."""
    frame = len(stream(cfg, seed=0, n=1, faults=False)[0][1])
    return sum(len(d) // frame for _, d in chunks[2:] if len(d) <= 8 * frame)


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
    read rows the lane wrote on both sides of it)."""
    cfg = config()
    for faults in (False, True):
        chunks = stream(cfg, seed=6, n=4600, faults=faults)
        p, _ = check(cfg, chunks)
        assert p.store.end > p.store.cap
    clean = stream(cfg, seed=6, n=4600, faults=False)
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
    big = stream(config(units="mm"), seed=2, n=120, faults=False, scale=30.0)
    check(config(units="mm"), big)


@needs_lane
def test_no_lane_where_it_cannot_serve() -> None:
    """A glitch check, predict mode or an output list without the frame counter: the Python
    path alone (the lane is never built or never used)."""
    for cfg in (
        config(extra=", glitch: {max_speed_m_s: 20}"),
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
