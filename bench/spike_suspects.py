"""How many frames of real motion wait a period for the spike check: its suspects.

Usage: ``.venv/bin/python bench/spike_suspects.py`` (reads ``../shared/data``)

A record that may be a spike (``mocapd.pipeline.frames.Gate.suspect``) waits for its station's
next record, and its frame with it, and the steady paths (the compiled lane included) leave
its read to the Python path. For each recording, at its own rate and at 240 Hz (the same
samples played twice as fast, or faster: a LIBERTY's rate), this prints the share of frames
with a suspect record, by the step alone (a step beyond ``SPIKE_STEP`` of the bound) and by
the rule (that step, and beyond ``SPIKE_PAST`` of the bound from where the two records before
it extrapolate to, or one flipped bit from that path: decision 028), with the generated arm
the emulator plays as a reference. The records are the motion's values as singles, as a
Polhemus tracker sends them.

It also feeds each recording, one frame a call as a port delivers it, through a
:class:`~mocapd.pipeline.frames.FrameAssembler` with the daemon's bounds and prints the share
of frames that came out a period late and two periods late (a suspect whose next record does
not show it a spike waits for the one after too).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mocapd.drivers.base import FLOAT32, Record
from mocapd.emulator.motion import Motion, generated_arm, load_motion
from mocapd.pipeline.evidence import SPIKE_NOISE_CM, SPIKE_NOISE_DEG, spike_bounds, spike_reach
from mocapd.pipeline.frames import AssemblerSettings, FrameAssembler, Gate

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data"


def raw(m: Motion) -> np.ndarray:
    """(F, S, 10) raw records: positions (cm), Euler angles (degrees), no quaternion."""
    out = np.full((m.n_frames, len(m.stations), 10), np.nan)
    out[..., 0:3] = m.positions
    out[..., 3:6] = m.euler_deg()
    return out.astype(np.float32).astype(np.float64)


def shares(m: Motion, rate: float) -> tuple[float, float]:
    """Per cent of frames 3.. with a suspect record: by the step alone, by the rule."""
    pos, turn = spike_bounds(rate, 1.0)
    gate = Gate(math.inf, -1.0, pos, turn, flips=(SPIKE_NOISE_CM, SPIKE_NOISE_DEG, FLOAT32))
    r = raw(m)
    cur, prev, before, third = r[3:], r[2:-1], r[1:-2], r[:-3]
    none = np.full_like(before, np.nan)
    by_step = gate.suspect(cur, prev, none, none).any(axis=1)
    by_rule = gate.suspect(cur, prev, before, third).any(axis=1)
    return 100.0 * by_step.mean(), 100.0 * by_rule.mean()


def waits(m: Motion, rate: float) -> tuple[float, float]:
    """Per cent of frames that came out one and two periods late, one frame fed a call."""
    pos, turn = spike_bounds(rate, 1.0)
    reach = spike_reach(rate, 1.0)
    stations = tuple(range(1, len(m.stations) + 1))
    asm = FrameAssembler(AssemblerSettings(
        stations=stations, rate_hz=rate, spike_pos=pos, spike_turn_deg=turn,
        reach_pos=reach[0], reach_turn_deg=reach[1], value_code=FLOAT32,
        flip_pos=SPIKE_NOISE_CM, flip_turn_deg=SPIKE_NOISE_DEG,
    ))  # fmt: skip
    r = raw(m)
    late = np.zeros(3)
    for f in range(r.shape[0]):
        recs = [Record(station=st, position=tuple(r[f, j, 0:3]), euler=tuple(r[f, j, 3:6]),
                       frame_count=f) for j, st in enumerate(stations)]  # fmt: skip
        for b in asm.feed(recs, f / rate):
            for seq in b.seq.tolist():
                late[min(2, f - seq)] += 1
    return 100.0 * late[1] / r.shape[0], 100.0 * late[2] / r.shape[0]


def main() -> None:
    arm = generated_arm(seconds=20.0, rate_hz=240.0, n_stations=16, seed=0)
    sets: list[tuple[str, Motion]] = [("generated arm, 16 stations", arm)]
    if DATA.is_dir():
        sets += [(p.name, load_motion(p)) for p in (
            DATA / "cmu-bvh" / "131_01.bvh",
            DATA / "ktk" / "tennis_serve_right_arm_1.csv",
            DATA / "ktk" / "tennis_serve_left_arm_1.csv",
            *sorted((DATA / "fastrak-wrist" / "pick_and_place").glob("*.traj"))[:10],
        )]  # fmt: skip
    else:
        print(f"({DATA} not found: the generated arm only)")
    print("| recording | rate | suspects by the step | by the rule | frames a period late |"
          " two periods late | at 240 Hz: by the step | by the rule |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, m in sets:
        own = shares(m, m.rate_hz)
        late = waits(m, m.rate_hz)
        fast = shares(m, 240.0)
        print(f"| {name} | {m.rate_hz:g} | {own[0]:.2f} % | {own[1]:.2f} % | {late[0]:.2f} % |"
              f" {late[1]:.2f} % | {fast[0]:.2f} % | {fast[1]:.2f} % |")  # fmt: skip


if __name__ == "__main__":
    main()
