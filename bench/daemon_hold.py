"""The cost of a hold: how long after its due time a frame held for a gap reaches a subscriber.

Usage: ``.venv/bin/python bench/daemon_hold.py [--repeats 8] [--stations 16] [--rate 240]
[--gaps 1,2,5,10,20,30]``

The device is the rig's (``daemon_rig.play``: the emulator's LIBERTY model, sans-I/O, on the
master side of a pty, streaming frames at their due times); the emulator's ``drop_frames``
fault leaves out whole frames in gaps of each length of ``--gaps``, ``--repeats`` times each,
1.5 s apart. A subscriber in another process notes when each frame arrives. For each gap
length it reports, in ms from a frame's due time (when the device wrote it, or would have) to
its arrival: the gap's filled frames, the frames held behind the gap (from its closing frame
until the release), and frames not held, and what the look-ahead alone needs: the fill waits
for the closing frame and ``lookahead_frames`` after it, so the first missing frame cannot go
out before the last of them is due, (gap + look-ahead) periods after it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import time
import tty

import numpy as np
from daemon_rig import (
    SUBSCRIBER,
    Broker,
    held_frames,
    mocapd,
    play,
    start_subscriber,
    stop,
    workdir,
    write_config,
)

from mocapd.config import load_config


def schedule(gaps: list[int], repeats: int, spacing: int) -> tuple[str, dict[int, int]]:
    """The gaps as the emulator's ``drop_frames`` fault: ``repeats`` gaps of each length,
    ``spacing`` frames apart after a warm-up of two spacings; with first dropped stream index
    -> gap length."""
    plan = [g for g in gaps for _ in range(repeats)]
    gap_at = {(i + 2) * spacing: g for i, g in enumerate(plan)}
    spans = ",".join(f"{f}-{f + g - 1}" if g > 1 else f"{f}" for f, g in gap_at.items())
    return f"drop_frames={spans}", gap_at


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
    stations = tuple(range(1, args.stations + 1))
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
            fault, gap_at = schedule(gaps, args.repeats, spacing)
            seconds = (max(gap_at) + 2 * spacing) / args.rate
            written = play(master, stations, args.rate, seconds=seconds, faults=[fault])
            time.sleep(1.0)
        finally:
            stop(daemon)
            sub.send_signal(2)
            lines, _ = sub.communicate(timeout=10)
            broker.stop()
    due_at = {w.device_frame: w.t for w in written}  # a dropped frame's: when it was due
    frame_of = {w.index: w.device_frame for w in written}
    gap_at = {frame_of[i]: g for i, g in gap_at.items() if i in frame_of}
    seams = {frame_of[i] for i in held_frames(written, lookahead) if i in frame_of}
    arrived: dict[int, float] = {}
    for line in lines.splitlines():
        if line and not line.startswith("STATS "):
            seq, t = line.split()
            arrived.setdefault(int(seq), float(t))
    period = 1.0 / args.rate
    report: dict[str, object] = {"stations": args.stations, "rate_hz": args.rate,
                                 "lookahead_frames": lookahead}  # fmt: skip
    held_keys = seams  # the motion's loop seams are held too (a jump: a glitch)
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
            "lookahead_needs_ms": round((g + lookahead) * period * 1e3, 1),
        }
    free = [arrived[k] - due_at[k] for k in arrived if k in due_at and k not in held_keys]
    report["frames_not_held_ms"] = ms(free)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
