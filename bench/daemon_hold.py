"""The cost of a hold: how long after its due time a frame held for a gap reaches a subscriber.

Usage: ``.venv/bin/python bench/daemon_hold.py [--repeats 8] [--stations 16] [--rate 240]
[--gaps 1,2,5,10,20,30]``

This script is the device, as in ``daemon_latency.py`` (the emulator's LIBERTY model, sans-I/O,
on the master side of a pty): it streams frames at their due times and leaves out whole frames
in gaps of each length of ``--gaps``, ``--repeats`` times each, 1.5 s apart. A subscriber in
another process notes when each frame arrives. For each gap length it reports, in ms from a
frame's due time (when the device wrote it, or would have) to its arrival: the gap's filled
frames, the frames held behind the gap (from its closing frame until the release), and frames
not held, and what the look-ahead alone needs: the fill waits for the closing frame and
``lookahead_frames`` after it, so the first missing frame cannot go out before
(gap + 1 + look-ahead) periods.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import subprocess
import time
import tty

import numpy as np
from daemon_rig import SUBSCRIBER, Broker, mocapd, start_subscriber, stop, workdir, write_config

from mocapd.config import load_config
from mocapd.emulator.device import MotionSamples
from mocapd.emulator.models import make_device
from mocapd.emulator.motion import generated_arm


def play(master: int, n_st: int, rate: float, gaps: list[int], repeats: int,
         spacing: int) -> tuple[dict[int, float], dict[int, int]]:  # fmt: skip
    """Be the device; returns device frame -> due time, and first dropped frame -> gap length."""
    stations = tuple(range(1, n_st + 1))
    motion = generated_arm(seconds=20.0, rate_hz=rate, n_stations=n_st, seed=0)
    device = make_device("liberty", None, stations, MotionSamples(motion, stations, loop=True),
                         time.monotonic(), rate)  # fmt: skip
    plan = [g for g in gaps for _ in range(repeats)]
    due_at: dict[int, float] = {}
    gap_at: dict[int, int] = {}
    start: int | None = None
    last = None
    while last is None or (start is not None and last < start + spacing * (len(plan) + 2)):
        due = device.next_due()
        now = time.monotonic()
        ready, _, _ = select.select([master], [], [], 0.05 if due is None else max(0, due - now))
        now = time.monotonic()
        if ready:
            reply = device.receive(os.read(master, 4096), now)
            if reply:
                os.write(master, reply)
        due = device.next_due()
        if due is None or now < due:
            continue
        frame = device.frame(now, frozenset())
        assert frame is not None
        f = last = frame.device_frame
        if start is None:
            start = f + 2 * spacing  # a warm-up first
        due_at[f] = due
        i, at = divmod(f - start, spacing)
        if 0 <= i < len(plan) and at < plan[i]:
            if at == 0:
                gap_at[f] = plan[i]
            continue  # dropped: the whole frame
        os.write(master, b"".join(r.data for r in frame.records))
    return due_at, gap_at


def ms(x: list[float]) -> dict[str, float]:
    a = np.array(x) * 1e3
    return {"p50": round(float(np.median(a)), 1), "max": round(float(a.max()), 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=8)
    ap.add_argument("--stations", type=int, default=16)
    ap.add_argument("--rate", type=float, default=240.0)
    ap.add_argument("--gaps", default="1,2,5,10,20,30")
    args = ap.parse_args()
    gaps = [int(g) for g in args.gaps.split(",")]
    spacing = int(1.5 * args.rate)
    master, slave = os.openpty()
    tty.setraw(slave)
    with workdir() as d:
        broker = Broker(d)
        broker.start()
        sub = start_subscriber(SUBSCRIBER, broker.port)
        cfg = write_config(d / "bench.yaml", os.ttyname(slave), args.stations, args.rate,
                           broker.port)  # fmt: skip
        lookahead = load_config(cfg).fill.lookahead_frames  # the default: the fill's context
        daemon = mocapd("run", "-c", str(cfg), stdin=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            due_at, gap_at = play(master, args.stations, args.rate, gaps, args.repeats, spacing)
            time.sleep(1.0)
        finally:
            stop(daemon)
            sub.send_signal(2)
            lines, _ = sub.communicate(timeout=10)
            broker.stop()
    arrived: dict[int, float] = {}
    for line in lines.splitlines():
        if line and not line.startswith("STATS "):
            seq, t = line.split()
            arrived.setdefault(int(seq), float(t))
    period = 1.0 / args.rate
    report: dict[str, object] = {"stations": args.stations, "rate_hz": args.rate,
                                 "lookahead_frames": lookahead}  # fmt: skip
    held_keys: set[int] = set()
    for g in gaps:
        firsts = [f for f, n in gap_at.items() if n == g]
        filled = [arrived[f + i] - due_at[f + i] for f in firsts for i in range(g)
                  if f + i in arrived]  # fmt: skip
        first = [arrived[f] - due_at[f] for f in firsts if f in arrived]
        behind = [arrived[k] - due_at[k] for f in firsts
                  for k in range(f + g, f + g + lookahead + 1) if k in arrived]  # fmt: skip
        held_keys.update(k for f in firsts for k in range(f, f + g + lookahead + 1))
        report[f"gap_{g}"] = {
            "gaps": len(firsts),
            "first_missing_frame_ms": ms(first),
            "filled_frames_ms": ms(filled),
            "frames_held_behind_it_ms": ms(behind),
            "lookahead_needs_ms": round((g + 1 + lookahead) * period * 1e3, 1),
        }
    free = [arrived[k] - due_at[k] for k in arrived if k in due_at and k not in held_keys]
    report["frames_not_held_ms"] = ms(free)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
