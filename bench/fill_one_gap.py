"""Cost of the daemon's usual fill: one station's one-frame gap, as ``GapPolicy.interpolate``
asks it (the station and its parent only, the default settings' context on both sides).

Usage: ``.venv/bin/python bench/fill_one_gap.py [--station 7] [--loose] [--instructions]``

A generated 16-station chain; ``--loose`` rounds its positions to 1e-4 cm and its angles to
1e-3 degrees, as a device reports them: the sensors are then not rigid on their segments, and
their rotations take the spline through both sides (what the emulated LIBERTY's fills do).
Prints the process time per fill (best of five runs of 500 calls) and, with
``--instructions``, the instructions per fill under callgrind (20 calls against none, after
three warm-up calls; one BLAS thread). The package measured is this script's own tree.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import textwrap
import time
import timeit
from pathlib import Path

import callgrind

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))  # this tree's package, not an installed one

SETUP = textwrap.dedent(
    """
    import sys
    import numpy as np
    from mocapd.emulator.motion import generated_arm
    from mocapd.interp import FillSettings, Skeleton, euler_to_matrix, fill_gaps, matrix_to_euler

    def case(station, loose):
        m = generated_arm(seconds=2.0, n_stations=16)
        P, R = m.positions, m.rotations
        if loose:
            P, R = np.round(P, 4), euler_to_matrix(np.round(matrix_to_euler(R), 3))
        sk = Skeleton.from_parents(m.stations, m.parents)
        s = FillSettings()
        F = 2 * s.context_frames + 2
        miss = np.zeros((F, 16), bool)
        miss[s.context_frames, station] = True
        cols = sk.read_by(np.array([station]), miss)
        part = sk.part(tuple(cols.tolist()))
        P, R, miss = P[100 : 100 + F, cols], R[100 : 100 + F, cols], miss[:, cols]
        return lambda: fill_gaps(P, R, miss, part, s)
    """
)

DRIVER = SETUP + textwrap.dedent(
    """
    fill = case(int(sys.argv[1]), sys.argv[2] == "1")
    for _ in range(3 + int(sys.argv[3])):
        fill()
    """
)


def instructions(station: int, loose: bool, n: int) -> int:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return callgrind.instructions(DRIVER, [str(station), str(int(loose)), str(n)], env)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--station", type=int, default=7)
    ap.add_argument("--loose", action="store_true")
    ap.add_argument("--instructions", action="store_true")
    args = ap.parse_args()
    space: dict[str, object] = {}
    exec(SETUP, space)  # the same case as under callgrind
    fill = space["case"](args.station, args.loose)  # type: ignore[operator]
    fill()
    n = 500
    best = min(timeit.repeat(fill, number=n, repeat=5, timer=time.process_time)) / n
    result: dict[str, object] = {"station": args.station, "loose": args.loose,
                                 "ms_per_fill": round(best * 1e3, 3)}  # fmt: skip
    if args.instructions:
        callgrind.require_valgrind()
        base, full = (instructions(args.station, args.loose, n) for n in (0, 20))
        result["instructions_per_fill"] = round((full - base) / 20)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
