"""Exactly once, in order, under load: a LIBERTY that drops, splits and garbles, and its truth.

:func:`play` is the device (run as ``python stresskit.py PTY-LINK TRUTH SECONDS RATE STATIONS
SEED``): the emulator's LIBERTY model (sans-I/O) and fault injector answer the daemon's set-up
and stream on the master side of a pty, with every frame's bytes written in two parts where a
seeded draw says so, the second part up to :data:`LATE_S` later: the read that splits a frame,
late, as a busy machine delivers it. What was sent is written to ``TRUTH`` (one JSON line per
frame: device frame, motion sample, the stations whose records went out intact), so
:func:`check` can judge every published entry against the motion the device played, not
against anything the daemon computed.

``tests/daemon/test_stress.py`` runs it for seconds; ``bench/daemon_stress.py`` for minutes
with two busy processes loading the machine.
"""

from __future__ import annotations

import itertools
import json
import os
import random
import select
import sys
import time
import tty
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mocapd.emulator.device import MotionSamples
from mocapd.emulator.faults import FaultInjector, parse_faults
from mocapd.emulator.models import make_device
from mocapd.emulator.motion import Motion, generated_arm
from mocapd.pipeline.wire import Frame

FAULTS = ("drop_frame=0.02", "drop_record=0.003", "garbage=0.003", "truncate=0.002")
"""No ``bitflip``: a flipped mantissa bit passes every check a LIBERTY record has, so its
entry is measured and differs from the motion by design."""
SPLIT = 0.3
"""Share of frames written in two parts."""
LATE_S = 0.02
"""Longest wait before a frame's second part: past the frame's deadline (a period plus the
jitter allowance), so the daemon must close some frames without their last stations."""
EDGE_FRAMES = 40
"""Frames at the end of the stream, after the last gap's look-ahead, not judged for ``lost``."""
MOTION_SECONDS = 30.0
"""The motion plays in a loop; its length only has to cover the motion samples used."""


def motion(stations: int, rate: float, seed: int) -> Motion:
    return generated_arm(seconds=MOTION_SECONDS, rate_hz=rate, n_stations=stations, seed=seed)


def play(link: Path, truth: Path, seconds: float, rate: float, n_st: int, seed: int) -> None:
    """Be the device (see the module docstring) until ``seconds`` of streaming are out."""
    master, slave = os.openpty()
    tty.setraw(slave)
    link.unlink(missing_ok=True)
    link.symlink_to(os.ttyname(slave))
    print(link, flush=True)
    stations = tuple(range(1, n_st + 1))
    samples = MotionSamples(motion(n_st, rate, seed), stations, loop=True)
    device = make_device("liberty", None, stations, samples, time.monotonic(), rate)
    log = truth.open("w")
    faults = FaultInjector(parse_faults(FAULTS), seed, lambda entry: None)
    rng = random.Random(seed)
    out: deque[tuple[float, bytes]] = deque()
    """(not before, bytes) in order: a frame's second part waits, and all after it."""
    end: float | None = None
    while end is None or time.monotonic() < end or out:
        now = time.monotonic()
        due = device.next_due()
        wake = [d for d in (due, out[0][0] if out else None) if d is not None]
        timeout = 0.05 if not wake else max(0.0, min(wake) - now)
        ready, _, _ = select.select([master], [], [], timeout)
        now = time.monotonic()
        if ready:
            reply = device.receive(os.read(master, 4096), now)
            if reply:
                out.append((0.0, reply))
        due = device.next_due()
        if due is not None and now >= due and (end is None or now < end):
            frame = device.frame(now, frozenset())
            assert frame is not None  # the motion loops
            sent = faults.apply(frame)
            intact = _intact(frame.records, sent.data)
            log.write(json.dumps({"f": frame.device_frame, "m": frame.motion_frame,
                                  "sent": intact}) + "\n")  # fmt: skip
            data = sent.data
            if data and rng.random() < SPLIT:
                cut = rng.randrange(1, len(data)) if len(data) > 1 else 1
                late = rng.choice((0.0, 0.0, rng.uniform(0, 0.004), rng.uniform(0, LATE_S)))
                out.append((0.0, data[:cut]))
                out.append((now + late, data[cut:]))
            elif data:
                out.append((0.0, data))
            if end is None:
                end = now + seconds
        while out and out[0][0] <= now:
            os.write(master, out.popleft()[1])
    log.close()
    time.sleep(0.5)  # the daemon reads the last bytes before the pty goes
    os.close(master)


def _intact(records: list[Any], data: bytes) -> list[int]:
    """Stations whose record bytes went out unchanged (not dropped, not cut short)."""
    return [r.station for r in records if r.data in data]


@dataclass
class Verdict:
    """What :func:`check` found; all lists empty and counts zero means exactly once, true."""

    frames: int = 0
    gaps: int = 0
    """Runs of missing entries of one station the device caused (dropped or cut short)."""
    duplicate_seq: list[int] = field(default_factory=list)
    missing_seq: list[int] = field(default_factory=list)
    out_of_order: int = 0
    false_lost: list[tuple[int, int]] = field(default_factory=list)
    """Entries published ``lost`` that are not in a gap the daemon may give up (too long, or
    at an end of the stream): an entry sent, or missing in a gap it fills."""
    wrong_measured: list[tuple[int, int]] = field(default_factory=list)
    """Entries published ``measured`` that differ from what the device sent, or were not sent."""
    states: Counter[str] = field(default_factory=Counter)

    @property
    def ok(self) -> bool:
        return not (
            self.duplicate_seq or self.missing_seq or self.out_of_order or self.false_lost
            or self.wrong_measured
        )  # fmt: skip

    def summary(self) -> dict[str, Any]:
        return {
            "frames": self.frames, "gaps": self.gaps,
            "duplicate_seq": len(self.duplicate_seq), "missing_seq": len(self.missing_seq),
            "out_of_order": self.out_of_order, "false_lost": len(self.false_lost),
            "wrong_measured": len(self.wrong_measured), "states": dict(self.states),
        }  # fmt: skip


def check(frames: list[Frame], truth: Path, rate: float, n_st: int, seed: int,
          max_gap: int) -> Verdict:  # fmt: skip
    """Judge ``frames`` (as published, in arrival order) against what the device sent."""
    sent = {d["f"]: d for d in map(json.loads, truth.read_text().splitlines())}
    m = motion(n_st, rate, seed)
    pos32 = m.positions.astype(np.float32).astype(np.float64)
    eul32 = m.euler_deg().astype(np.float32).astype(np.float64)
    v = Verdict(frames=len(frames))
    seqs = [f.seq for f in frames]
    counts = Counter(seqs)
    v.duplicate_seq = sorted(s for s, c in counts.items() if c > 1)
    v.out_of_order = sum(1 for a, b in itertools.pairwise(seqs) if b <= a)
    if seqs:
        v.missing_seq = sorted(set(range(min(seqs), max(seqs) + 1)) - set(counts))
    first, last = (min(seqs), max(seqs)) if seqs else (0, -1)
    missing = {(f, s) for f, d in sent.items() if first <= f <= last
               for s in range(1, n_st + 1) if s not in d["sent"]}  # fmt: skip
    runs = _runs(missing)
    v.gaps = len(runs)
    # A gap the daemon may give up: too long, or at either end of the stream (the daemon sees
    # the pty close with the frames after the last gaps still held: they go out lost).
    tail = last - max_gap - EDGE_FRAMES
    unfillable = {k for r in runs if len(r) > max_gap or r[0][0] <= first or r[-1][0] >= tail
                  for k in r}  # fmt: skip
    for f in frames:
        d = sent.get(f.seq)
        for e in f.stations:
            v.states[e.state] += 1
            key = (f.seq, e.id)
            if e.state == "lost" and key not in unfillable and f.seq < tail:
                v.false_lost.append(key)
            if e.state != "measured":
                continue
            if d is None or e.id not in d["sent"] or e.pos is None or e.euler is None:
                v.wrong_measured.append(key)
                continue
            i = d["m"]
            if not (np.allclose(e.pos, pos32[i, e.id - 1], atol=2e-4)
                    and _angles_close(e.euler, eul32[i, e.id - 1])):  # fmt: skip
                v.wrong_measured.append(key)
    return v


def _angles_close(a: Any, b: Any) -> bool:
    d = (np.asarray(a, dtype=np.float64) - b + 180.0) % 360.0 - 180.0
    return bool(np.all(np.abs(d) < 2e-4))


def _runs(entries: set[tuple[int, int]]) -> list[list[tuple[int, int]]]:
    runs: list[list[tuple[int, int]]] = []
    for f, s in sorted(entries, key=lambda k: (k[1], k[0])):
        if runs and runs[-1][-1] == (f - 1, s):
            runs[-1].append((f, s))
        else:
            runs.append([(f, s)])
    return runs


def config_text(port: Path, broker_port: int, rate: float, n_st: int, max_gap: int) -> str:
    """The daemon's configuration for the player: hold mode, a chain skeleton, cm."""
    stations = ", ".join(str(s) for s in range(1, n_st + 1))
    skeleton = ", ".join(f"{s}: {s - 1}" for s in range(2, n_st + 1))
    return (
        f"tracker:\n  name: stress\n  driver: liberty\n  port: {port}\n  rate_hz: {rate:g}\n"
        f"  units: cm\n  output: [2, 4, 8, 9, 1]\n  stations: [{stations}]\n"
        "  silence_timeout_s: 2.0\n"
        f"skeleton: {{{skeleton}}}\n"
        # A generous hold bound: on a loaded machine a late fill must not turn into "lost".
        f"fill: {{mode: hold, max_gap_frames: {max_gap}, max_delay_s: 5.0}}\n"
        f"mqtt:\n  host: 127.0.0.1\n  port: {broker_port}\n  base_topic: mocap\n"
        "  stats_interval_s: 0.5\n  queue_size: 1000000\n"
    )


if __name__ == "__main__":
    a = sys.argv[1:]
    play(Path(a[0]), Path(a[1]), float(a[2]), float(a[3]), int(a[4]), int(a[5]))
