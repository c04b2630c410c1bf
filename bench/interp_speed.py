"""Speed of one fill as the daemon calls it: a 30-frame gap of every station of a 16-station
tree, with 10 measured frames each side (the default context), on one core.

Usage (from the repository root):
    .venv/bin/python bench/interp_speed.py [--gap 30] [--stations 16] [--repeat 30]

Prints the best and the median CPU time per call over ``--repeat`` rounds of 50 calls each,
and the best wall-clock time, for the default settings, a fixed end-velocity fit, and the
paper's method (``preset: paper``). The generated sensors sit exactly
along their segments; "loose straps" turns each about its own y axis by up to 1.1 degrees,
as real sensors sit, which takes the twist's residual path. Pin it to one core
(``taskset -c 0``) for the one-core figure; other load on the machine still slows it (caches,
memory), which the reference line shows.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import timeit
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mocapd.emulator.motion import generated_arm
from mocapd.interp import FillSettings, Skeleton, extrapolate, fill_gaps
from mocapd.interp.rotations import axis_angle_matrix

CASES = {
    "default (cubic, auto)": FillSettings(),
    "cubic, fixed fit (context 4, degree 2)": FillSettings(context_frames=4, velocity_degree=2),
    "preset paper": FillSettings.from_mapping({"preset": "paper"}),
}


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--gap", type=int, default=30)
    ap.add_argument("--stations", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=30)
    args = ap.parse_args()
    context = 10
    m = generated_arm(seconds=2.0, n_stations=args.stations)
    sk = Skeleton.from_parents(m.stations, m.parents)
    F = args.gap + 2 * context
    P, R = m.positions[:F], m.rotations[:F]
    miss = np.zeros((F, args.stations), bool)
    miss[context : context + args.gap] = True
    print(f"{args.gap}-frame gap x {args.stations} stations, {context} context frames each side")
    # how fast this machine runs one small numpy operation right now (load from other processes
    # shows here first): a fill is a few hundred of them
    a = np.ones(1000)
    ref = min(timeit.repeat(lambda: a + a, number=20000, repeat=5)) / 20000 * 1e6
    print(f"reference: one 1000-element numpy add takes {ref:.2f} us here")
    print("| call | settings | CPU best (ms) | CPU median (ms) | wall best (ms) |")
    print("|---|---|---:|---:|---:|")
    frame, station = np.arange(F)[:, None], np.arange(args.stations)[None, :]
    strap = 0.02 * np.sin(frame / 7.0 + station)  # rad
    loose = R @ axis_angle_matrix(np.broadcast_to([0.0, 1.0, 0.0], (*strap.shape, 3)), strap)
    calls = {
        "fill_gaps": lambda s: fill_gaps(P, R, miss, sk, s),
        "fill_gaps, loose straps": lambda s: fill_gaps(P, loose, miss, sk, s),
        "extrapolate": lambda s: extrapolate(
            P[: context + args.gap], R[: context + args.gap], miss[: context + args.gap], sk, s
        ),
    }
    for call, fn in calls.items():
        for name, settings in CASES.items():
            fn(settings)
            n = 50
            # CPU time of this process: on a shared machine, waiting for a core is not the
            # fill's cost (wall-clock time is printed in the last column for comparison)
            times = timeit.repeat(
                lambda fn=fn, settings=settings: fn(settings),
                number=n,
                repeat=args.repeat,
                timer=time.process_time,
            )
            wall = timeit.repeat(
                lambda fn=fn, settings=settings: fn(settings), number=n, repeat=args.repeat
            )
            best, med = min(times) / n * 1e3, statistics.median(times) / n * 1e3
            print(f"| {call} | {name} | {best:.3f} | {med:.3f} | {min(wall) / n * 1e3:.3f} |")


if __name__ == "__main__":
    main()
