"""Replay speed: one hour of a 16-station LIBERTY at 240 Hz, generated, replayed.

Goal: under 20 s for the hour on one core. Prints the capture size, the time spent in
the decoder alone, the whole pipeline (decoder -> frames -> gaps -> wire), and the ``mocapd
replay`` command writing JSONL (wall and CPU time, peak RSS), so the share of each stage is
visible.

    .venv/bin/python bench/replay_speed.py [--seconds 3600] [--stations 16] [--keep]
        [--quantise-mm 0.11] [--still N [--still-x CM]] [--drop 0.001]

The capture is generated with the drivers' encoder from ``generated_arm`` (a 60 s motion
looped, counters and timestamps running on) with a share of station records dropped (``--drop``,
0.1 % by default), and is written once to
``$TMPDIR/mocapd-bench-<seconds>s-<stations>st[-q<mm>][-still<N>[-x<cm>]][-drop<share>].mcap``
(kept with ``--keep``). ``--quantise-mm`` puts positions on a grid (a trakSTAR's 0.11 mm) and angles
on 0.01 degree. The arm's sensors move at 10-330 cm/s (1st to 90th percentile), 0.4-14 mm a
frame, so on that grid alone no record repeats its station's last values; ``--still N``
holds the last N stations at their first pose, a sensor at rest, which then sends the same
values every frame; ``--still-x`` puts them at that x position (cm; 10.021801 is the float32
``4c 59 20 41``, which holds a LIBERTY record's start ``LY``). The share of records that repeat
their station's last values exactly is printed.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mocapd.commands.replay import BATCH_BYTES
from mocapd.config import parse_config
from mocapd.drivers.base import Record
from mocapd.drivers.capture import CaptureWriter, open_capture
from mocapd.drivers.registry import get_driver
from mocapd.emulator.motion import generated_arm
from mocapd.pipeline.chain import Pipeline

FloatArray = NDArray[np.float64]

RATE = 240.0
LAUNCHER = (
    "import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True);"
    " print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
)
"""Runs the command and prints its peak RSS (kB). Linux keeps a process's RSS high-water mark
across exec, so a child forked from this bench (which holds the whole capture) would report at
least the bench's own size: the command is started from a small interpreter instead."""
CHUNK_FRAMES = 4
"""Frames per capture chunk: a USB-serial adapter delivers a few frames per read."""
DROP_SHARE = 0.001
"""Station records dropped by default: each one sends a chunk (and often the next) the Python
path's way, so this share sets how much of a replay the steady lane does."""


def config_text(stations: int) -> str:
    ids = list(range(1, stations + 1))
    return (
        f"tracker: {{driver: liberty, rate_hz: {RATE:g}, units: cm,"
        f" output: [2, 4, 8, 9, 1], stations: {ids}}}\n"
        "fill: {mode: hold, max_gap_frames: 30}\n"
    )


def poses(
    stations: int, quantise_mm: float = 0.0, still: int = 0, still_x: float | None = None
) -> tuple[FloatArray, FloatArray]:
    """One loop of the motion: positions (cm) and Euler angles (degrees), (F, S, 3) each.
    ``quantise_mm``: positions on a grid of that step, angles on 0.01 degree; ``still``: the
    last that many stations keep their first pose, at x position ``still_x`` if given."""
    motion = generated_arm(seconds=60.0, rate_hz=RATE, n_stations=stations, seed=1)
    positions, euler = motion.positions, motion.euler_deg()
    if still:
        positions[:, -still:] = positions[0, -still:]
        euler[:, -still:] = euler[0, -still:]
    if quantise_mm:
        step = quantise_mm / 10.0
        positions = np.round(positions / step) * step
        euler = np.round(euler / 0.01) * 0.01
    if still and still_x is not None:  # as given, on the grid or not
        positions[:, -still:, 0] = still_x
    return positions, euler


def repeat_share(positions: FloatArray, euler: FloatArray) -> float:
    """The share of records whose values, as the device sends them (float32), are those of
    the same station's record a frame before."""
    values = np.concatenate([positions, euler], axis=2).astype(np.float32)
    return float((values[1:] == values[:-1]).all(axis=2).mean())


def make_capture(
    path: Path,
    seconds: float,
    stations: int,
    quantise_mm: float = 0.0,
    still: int = 0,
    drop_share: float = DROP_SHARE,
    still_x: float | None = None,
) -> None:
    """The capture of :func:`poses` looped for ``seconds``, ``drop_share`` of its station
    records dropped at random."""
    config = parse_config(config_text(stations))
    enc = get_driver("liberty").encoder(config.tracker.device_settings())
    positions, euler = poses(stations, quantise_mm, still, still_x)
    pos = positions.tolist()
    eul = euler.tolist()
    n_loop = positions.shape[0]
    n = int(seconds * RATE)
    rng = np.random.default_rng(7)
    drop = rng.random((n, stations)) < drop_share
    with CaptureWriter(path, {"driver": "liberty", "source": "bench/replay_speed.py"}) as w:
        buf: list[bytes] = []
        for f in range(n):
            m = f % n_loop
            ts = int(f * 1000 / RATE)
            for j in range(stations):
                if not drop[f, j]:
                    buf.append(
                        enc.encode(
                            Record(
                                station=j + 1,
                                position=tuple(pos[m][j]),
                                euler=tuple(eul[m][j]),
                                timestamp_ms=ts,
                                frame_count=f,
                            )
                        )
                    )
            if f % CHUNK_FRAMES == CHUNK_FRAMES - 1:
                w.write(f / RATE, b"".join(buf))
                buf = []
        if buf:
            w.write(n / RATE, b"".join(buf))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3600.0)
    ap.add_argument("--stations", type=int, default=16)
    ap.add_argument("--keep", action="store_true", help="keep the generated capture")
    ap.add_argument("--quantise-mm", type=float, default=0.0,
                    help="positions on a grid of this step (0.11: a trakSTAR)")  # fmt: skip
    ap.add_argument("--still", type=int, default=0, metavar="N",
                    help="the last N stations at rest")  # fmt: skip
    ap.add_argument("--still-x", type=float, default=None, metavar="CM",
                    help="the x position of the stations at rest")  # fmt: skip
    ap.add_argument("--drop", type=float, default=DROP_SHARE, metavar="SHARE",
                    help="share of station records dropped")  # fmt: skip
    args = ap.parse_args()
    tmp = Path(os.environ.get("TMPDIR", tempfile.gettempdir()))
    q = f"-q{args.quantise_mm:g}" if args.quantise_mm else ""
    q += f"-still{args.still}" if args.still else ""
    q += f"-x{args.still_x}" if args.still and args.still_x is not None else ""
    q += f"-drop{args.drop:g}" if args.drop != DROP_SHARE else ""
    cap = tmp / f"mocapd-bench-{args.seconds:g}s-{args.stations}st{q}.mcap"
    cfg = tmp / f"mocapd-bench-{args.stations}st.yaml"
    cfg.write_text(config_text(args.stations))
    if not cap.exists():
        t = time.perf_counter()
        make_capture(cap, args.seconds, args.stations, args.quantise_mm, args.still, args.drop,
                     args.still_x)  # fmt: skip
        print(f"generated {cap} in {time.perf_counter() - t:.1f} s")
    share = repeat_share(*poses(args.stations, args.quantise_mm, args.still, args.still_x))
    print(f"records repeating their station's last values exactly: {100 * share:.1f} %")
    capture = open_capture(cap, raw_rate_hz=RATE, raw_frame_bytes=1)
    chunks = list(capture)
    n_bytes = sum(len(d) for _, d in chunks)
    print(
        f"capture: {args.seconds:g} s, {args.stations} stations, {len(chunks)} chunks,"
        f" {n_bytes / 1e6:.1f} MB"
    )

    config = parse_config(config_text(args.stations))
    print(
        f"load average before: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs"
        " (times below are CPU seconds of this process; a busy machine inflates them)"
    )
    dec = get_driver("liberty").decoder(config.tracker.device_settings())
    t = time.process_time()
    n_rec = sum(len(dec.feed(d)) for _, d in chunks)
    t_dec = time.process_time() - t
    print(f"decoder alone: {t_dec:.2f} s, {n_rec} records, {n_rec / t_dec / 1e6:.2f} M records/s")

    pipe = Pipeline(config, call_bytes=BATCH_BYTES)
    t = time.process_time()
    n_msg = 0
    per_batch = max(1, BATCH_BYTES // max(1, n_bytes // len(chunks)))
    for i in range(0, len(chunks), per_batch):
        n_msg += len(pipe.feed_many(chunks[i : i + per_batch]))
    n_msg += len(pipe.finish(chunks[-1][0] + 1.0))
    t_pipe = time.process_time() - t
    print(
        f"pipeline.feed_many (in process, as replay feeds it): {t_pipe:.2f} s, {n_msg} messages,"
        f" {n_rec / t_pipe / 1e6:.2f} M records/s; after the decoder: {t_pipe - t_dec:.2f} s;"
        f" {pipe.stats['steady_lane_frames']} frames by the steady lane"
    )

    pipe = Pipeline(config)
    some = chunks[: len(chunks) // 10]  # 4 frames per read, as a USB-serial adapter delivers
    t = time.process_time()
    for tc, d in some:
        pipe.poll(tc)
        pipe.feed(d, tc)
    t_live = time.process_time() - t
    print(
        f"pipeline.feed one chunk at a time (as the live daemon), first 10 %: {t_live:.2f} s,"
        f" {t_live / (len(some) * CHUNK_FRAMES) * 1e6:.0f} us per frame,"
        f" {t_live / (args.seconds / 10) * 100:.1f} % of a core at {RATE:g} Hz"
    )
    s = pipe.stats
    print(
        f"  frames {s['frames']}, dropped {s['dropped']}, filled {s['filled']}, lost {s['lost']},"
        f" stale {s['stale']}, repeats {s['repeats']}"
    )

    pipe = Pipeline(config)
    size = pipe.frame_bytes
    t = time.process_time()
    reads = 0
    for tc, d in some:  # one frame's worth of bytes per read: a pty fed frame by frame
        for k in range(0, len(d), size):
            pipe.poll(tc)
            pipe.feed(d[k : k + size], tc)
            reads += 1
    t_one = time.process_time() - t
    print(
        f"pipeline.feed one frame's bytes per read, first 10 %: {t_one:.2f} s,"
        f" {t_one / reads * 1e6:.0f} us per read,"
        f" {t_one / (args.seconds / 10) * 100:.1f} % of a core at {RATE:g} Hz"
    )

    out = tmp / f"mocapd-bench-out-{os.getpid()}.jsonl"
    t = time.perf_counter()
    before = os.times()
    replay = [sys.executable, "-m", "mocapd", "replay", str(cap), "-c", str(cfg), "-o", str(out)]
    launched = subprocess.run(
        [sys.executable, "-c", LAUNCHER, *replay, "-q"],
        check=True,
        stdout=subprocess.PIPE,
        text=True,
    )
    after = os.times()
    t_cmd = time.perf_counter() - t
    cpu_cmd = (after.children_user - before.children_user) + (
        after.children_system - before.children_system
    )
    peak_kb = int(launched.stdout.split()[-1])
    size = out.stat().st_size
    out.unlink()
    print(
        f"mocapd replay -o FILE: {t_cmd:.2f} s wall, {cpu_cmd:.2f} s CPU,"
        f" peak RSS {peak_kb / 1024:.0f} MB ({size / 1e6:.0f} MB of JSONL);"
        f" goal for one hour of 16 x 240 Hz: < 20 s"
    )
    if not args.keep:
        cap.unlink()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
