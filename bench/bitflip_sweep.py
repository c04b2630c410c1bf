"""Flip every bit of the counter, timestamp, station, size and command fields, one record at a
time, and count what the daemon loses beyond the record hit.

For each driver and output list, a clean capture is made with the emulator (the device model
set up by the driver's own conversation, no faults). Then, for each field, each bit and each
station, one record (frame ``HIT``, that station's) gets that bit flipped, and the bytes go
through a hold-mode :class:`~mocapd.pipeline.chain.Pipeline`, one frame a read as from a port.
Per flip it checks, against the frames the emulator sent (frame i is ``seq`` first + i):

* lost beyond the hit: frames other than the hit one with an entry not ``measured``, plus the
  hit frame's other stations if not measured (goal 0);
* ``seq``: strictly increasing, each frame exactly once, the capture's count (goal: always);
* wrong: an entry published ``measured`` with values not those the device sent for it
  (the clean run's decode), or under another station's number.

With ``--emulator``: each case instead streams ``--frames`` frames from the emulator at 1 %
bit flips, garbage, truncation and dropped records (per record), and every entry published
``measured`` is compared with the pose the emulator played for that frame: the distribution of
the position and angle errors, the entries more than 5 cm or 10 degrees off, those that carry
another station's pose (``foreign``: within 1 cm of that station's, more than 5 cm from their
own), those that carry their station's pose of the frame before or after (``shifted``: a frame
invented or lost from the numbering), and whether any ``seq`` came twice.

Usage: ``python bench/bitflip_sweep.py [--frames N] [--case PREFIX] [--emulator]``; prints
one table row per (driver, output list, field), or per case.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from mocapd.config import parse_config
from mocapd.drivers.registry import get_driver
from mocapd.emulator.device import MotionSamples, set_up
from mocapd.emulator.faults import FaultInjector, parse_faults
from mocapd.emulator.models import make_device
from mocapd.emulator.motion import generated_arm
from mocapd.emulator.runner import Emulation
from mocapd.pipeline.chain import Pipeline

HIT = 150
"""The frame whose record is hit (well inside the capture, past the look-ahead)."""


@dataclass(frozen=True)
class Case:
    name: str
    driver: str
    output: str  # YAML list or "" for the driver's default
    stations: tuple[int, ...] = (1, 2, 3)


CASES = (
    Case("liberty 2,4,8,9,1", "liberty", "[2, 4, 8, 9, 1]"),
    Case("liberty 2,4,9,1", "liberty", "[2, 4, 9, 1]"),
    Case("liberty 2,4,8,1", "liberty", "[2, 4, 8, 1]"),
    Case("liberty 2,4,1", "liberty", "[2, 4, 1]"),
    Case("patriot 2,4,8,9,1", "patriot", "[2, 4, 8, 9, 1]", (1, 2)),
    Case("patriot 2,4,9,1", "patriot", "[2, 4, 9, 1]", (1, 2)),
    Case("patriot 2,4,8,1", "patriot", "[2, 4, 8, 1]", (1, 2)),
    Case("patriot 2,4,1", "patriot", "[2, 4, 1]", (1, 2)),
    Case("fastrak 2,4,1", "fastrak", ""),
    Case("flock", "flock", ""),
)


def config_text(c: Case) -> str:
    out = f", output: {c.output}" if c.output else ""
    return (
        f"tracker: {{driver: {c.driver}, units: cm, stations: {list(c.stations)}{out}}}\n"
        "fill: {mode: hold, max_gap_frames: 30, max_delay_s: 30.0}\n"
    )


def capture(c: Case, frames: int) -> tuple[str, list[tuple[float, bytes]]]:
    """The clean capture: (config, one (time, bytes) per frame)."""
    cfg_text = config_text(c)
    cfg = parse_config(cfg_text)
    t = cfg.tracker
    driver = get_driver(t.driver)
    motion = generated_arm(seconds=frames / t.rate_hz + 2, rate_hz=t.rate_hz,
                           n_stations=len(t.stations), seed=5)  # fmt: skip
    samples = MotionSamples(motion, t.stations, loop=True)
    device = make_device(t.driver, t.model, t.stations, samples, 0.0, None)
    emu = Emulation(device, FaultInjector(parse_faults([]), 0, lambda _: None))
    set_up(device, driver.setup(t.device_settings()))
    chunks = []
    for _ in range(frames):
        due = emu.next_due()
        assert due is not None
        out = emu.tick(due)
        assert out is not None
        chunks.append((due + 0.0005, out.data))
    return cfg_text, chunks


def fields(c: Case, record_size: int) -> dict[str, list[int]]:
    """Byte offsets of each field in a record (those the format has)."""
    cfg = parse_config(config_text(c))
    if c.driver in ("liberty", "patriot"):
        dec = get_driver(c.driver).decoder(cfg.tracker.device_settings(), packed=True)
        o = dec.framing.layout.packed.offsets  # type: ignore[attr-defined]
        out = {"station": [2], "command": [3], "size": [6, 7]}
        if o.frame_count is not None:
            out["counter"] = list(range(o.frame_count[0], o.frame_count[0] + o.frame_count[1]))
        if o.timestamp is not None:
            out["timestamp"] = list(range(o.timestamp[0], o.timestamp[0] + o.timestamp[1]))
        return out
    if c.driver == "fastrak":
        return {"command": [0], "station": [1]}  # record type '0', station digit
    return {"station": [record_size - 1]}  # Flock group mode: the FBB address byte


def entries(payloads: list[bytes]) -> dict[int, dict[str, Any]]:
    """seq -> frame, the last version of each (corrections applied)."""
    out: dict[int, dict[str, Any]] = {}
    for p in payloads:
        f = json.loads(p)
        out[f["seq"]] = f
    return out


def run(cfg: str, chunks: list[tuple[float, bytes]]) -> tuple[list[int], dict[int, Any]]:
    pipe = Pipeline(parse_config(cfg))
    msgs = []
    for t, data in chunks:
        msgs += pipe.poll(t) + pipe.feed(data, t)
    msgs += pipe.finish(chunks[-1][0] + 60.0)
    seqs = [m.seq for m in msgs if m.kind == "frame"]
    return seqs, entries([m.payload for m in msgs])


def sweep(c: Case, frames: int) -> list[dict[str, Any]]:
    cfg, chunks = capture(c, frames)
    n_st = len(c.stations)
    size = len(chunks[HIT][1]) // n_st
    clean_seqs, clean = run(cfg, chunks)
    first = clean_seqs[0]
    assert clean_seqs == list(range(first, first + frames)), "the clean run is whole"
    rows = []
    for name, offsets in fields(c, size).items():
        lost = wrong = seq_bad = flips = hit_ok = 0
        # every bit on every station: the first record's timestamp is its frame's time, a
        # station's number may land on every other configured one
        hits = [(byte, bit, k) for byte in offsets for bit in range(8) for k in range(n_st)]
        for byte, bit, k in hits:
            data = bytearray(chunks[HIT][1])
            data[k * size + byte] ^= 1 << bit
            damaged = [*chunks[:HIT], (chunks[HIT][0], bytes(data)), *chunks[HIT + 1 :]]
            seqs, got = run(cfg, damaged)
            flips += 1
            if seqs != list(range(first, first + frames)):
                seq_bad += 1
            for i in range(frames):
                f = got.get(first + i)
                ref = clean[first + i]
                for j, st in enumerate(c.stations):
                    if f is None:
                        lost += 1
                        continue
                    e = f["stations"][j]
                    if e["id"] != st:
                        wrong += 1
                    if i == HIT and j == k:
                        hit_ok += e["state"] == "measured"
                        if e["state"] == "measured" and e["pos"] != ref["stations"][j]["pos"]:
                            wrong += 1
                        continue
                    if e["state"] != "measured":
                        lost += 1
                    elif e["pos"] != ref["stations"][j]["pos"]:
                        wrong += 1
        rows.append({"case": c.name, "field": name, "flips": flips, "lost_beyond_hit": lost,
                     "seq_broken": seq_bad, "wrong_measured": wrong,
                     "hit_still_measured": hit_ok})  # fmt: skip
    return rows


FAULTS = ("bitflip=0.01", "garbage=0.01", "truncate=0.01", "drop_record=0.01")


def emulated(c: Case, frames: int, seed: int) -> dict[str, Any]:
    """The faulty stream against the poses played (see the module docstring)."""
    from mocapd.interp import euler_to_matrix, matrix_to_quat

    cfg_text = config_text(c)
    cfg = parse_config(cfg_text)
    t = cfg.tracker
    driver = get_driver(t.driver)
    motion = generated_arm(seconds=frames / t.rate_hz + 3, rate_hz=t.rate_hz,
                           n_stations=len(t.stations), seed=seed)  # fmt: skip
    samples = MotionSamples(motion, t.stations, loop=True)
    device = make_device(t.driver, t.model, t.stations, samples, 0.0, None)
    inj = FaultInjector(parse_faults(list(FAULTS)), seed, lambda _: None)
    set_up(device, driver.setup(t.device_settings()))
    pipe = Pipeline(cfg)
    played: dict[int, int] = {}  # frame key -> motion sample
    msgs = []
    for _ in range(frames):
        due = device.next_due()
        assert due is not None
        frame = device.frame(due, frozenset())
        assert frame is not None
        key = frame.device_frame if driver.has_frame_count and "9" in c.output else frame.index
        played[key] = frame.motion_frame
        out = inj.apply(frame)
        msgs += pipe.poll(due) + pipe.feed(out.data, due + 0.0005)
    msgs += pipe.finish(due + 60.0)
    seqs = [m.seq for m in msgs if m.kind == "frame"]
    got = entries([m.payload for m in msgs])
    first_key = min(played)
    dpos, dang, foreign, shifted = [], [], 0, 0
    n_motion = samples.positions_cm.shape[0]
    for seq, f in got.items():
        m = played.get(seq - seqs[0] + first_key)
        if m is None:
            continue
        for j, e in enumerate(f["stations"]):
            if e["state"] != "measured":
                continue
            truth_p = samples.positions_cm[m][j]
            d = np.linalg.norm(np.array(e["pos"]) - samples.positions_cm[m], axis=-1)
            # another station's pose under this number: near that one's, far from its own
            if e["id"] != c.stations[j] or (d[j] > 5 and np.delete(d, j).min() < 1):
                foreign += 1
            # the pose of the frame before or after under this frame's number
            if d[j] > 0.05 and any(
                np.linalg.norm(np.array(e["pos"]) - samples.positions_cm[(m + k) % n_motion][j])
                < 0.01
                for k in (-1, 1)
            ):
                shifted += 1
            dpos.append(float(np.linalg.norm(np.array(e["pos"]) - truth_p)))
            q1 = matrix_to_quat(euler_to_matrix(np.array(e["euler"])))
            q0 = samples.quaternions[m][j]
            dang.append(float(np.degrees(2 * np.arccos(min(1.0, abs(float(q1 @ q0)))))))
    p, a = np.array(dpos), np.array(dang)
    return {"case": c.name, "measured": p.size, "p99_cm": np.percentile(p, 99),
            "max_cm": p.max(), "max_deg": a.max(), "over": int(((p > 5) | (a > 10)).sum()),
            "foreign": foreign, "shifted": shifted, "seq_twice": len(seqs) - len(set(seqs)),
            "seq_increasing": all(b > a_ for a_, b in itertools.pairwise(seqs))}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--case", action="append", help="only cases whose name starts so")
    ap.add_argument("--emulator", action="store_true", help="the 1 %% faults run instead")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    if args.emulator:
        print(
            f"{'case':20} {'measured':>8} {'p99 cm':>7} {'max cm':>7} {'max deg':>7} "
            f"{'>5cm|10d':>8} {'foreign':>7} {'shifted':>7} {'seq twice':>9} {'increasing':>10}"
        )
        for c in CASES:
            if args.case and not any(c.name.startswith(p) for p in args.case):
                continue
            r = emulated(c, args.frames, args.seed)
            print(f"{r['case']:20} {r['measured']:8d} {r['p99_cm']:7.3f} {r['max_cm']:7.2f} "
                  f"{r['max_deg']:7.2f} {r['over']:8d} {r['foreign']:7d} {r['shifted']:7d} "
                  f"{r['seq_twice']:9d} "
                  f"{r['seq_increasing']!s:>10}", flush=True)  # fmt: skip
        return
    print(
        f"{'case':20} {'field':10} {'flips':>5} {'lost+':>6} {'seq!':>5} {'wrong':>6} {'hit ok':>6}"
    )
    t0 = time.perf_counter()
    for c in CASES:
        if args.case and not any(c.name.startswith(p) for p in args.case):
            continue
        for r in sweep(c, args.frames):
            print(f"{r['case']:20} {r['field']:10} {r['flips']:5d} {r['lost_beyond_hit']:6d} "
                  f"{r['seq_broken']:5d} {r['wrong_measured']:6d} {r['hit_still_measured']:6d}",
                  flush=True)  # fmt: skip
    print(
        f"# {time.perf_counter() - t0:.1f} s; lost+: entries lost beyond the record hit; "
        "seq!: runs whose seq was not each frame once in order; wrong: entries published "
        "measured with values the device did not send for them or under another number; "
        "hit ok: flips the hit record survived as measured (a flip no check can see)"
    )


if __name__ == "__main__":
    main()
