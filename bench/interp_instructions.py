"""Instructions per interp call under callgrind: a speed measure the machine's load and its
hour-to-hour drift do not move.

Usage: ``.venv/bin/python bench/interp_instructions.py [--gap 30] [--stations 16] [--calls 30]``

``bench/interp_speed.py``'s case (a gap of every station of a generated 16-station tree, 10
measured frames each side, default settings), run under valgrind's callgrind after three
warm-up calls, once with 10 calls and once with 10 + ``--calls``; the difference per call is
printed for ``fill_gaps`` and for ``extrapolate``. The package measured is this script's own
tree (as ``bench/interp_speed.py`` does), with one BLAS thread. The figures of
``docs/benchmarks.md`` were taken this way.
"""

from __future__ import annotations

import argparse
import json
import os
import textwrap
from pathlib import Path

import callgrind

REPO = Path(__file__).resolve().parent.parent

DRIVER = textwrap.dedent(
    """
    import sys
    import numpy as np
    from mocapd.emulator.motion import generated_arm
    from mocapd.interp import FillSettings, Skeleton, extrapolate, fill_gaps

    call, n, gap, stations = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    context = 10
    m = generated_arm(seconds=2.0, n_stations=stations)
    sk = Skeleton.from_parents(m.stations, m.parents)
    F = gap + 2 * context if call == "fill_gaps" else gap + context
    P, R = m.positions[:F], m.rotations[:F]
    miss = np.zeros((F, stations), bool)
    miss[context : context + gap] = True
    fn, s = {"fill_gaps": fill_gaps, "extrapolate": extrapolate}[call], FillSettings()
    for _ in range(3 + n):
        fn(P, R, miss, sk, s)
    """
)


def instructions(call: str, n: int, gap: int, stations: int) -> int:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return callgrind.instructions(DRIVER, [call, str(n), str(gap), str(stations)], env)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gap", type=int, default=30)
    ap.add_argument("--stations", type=int, default=16)
    ap.add_argument("--calls", type=int, default=30)
    args = ap.parse_args()
    callgrind.require_valgrind()
    result = {}
    for call in ("fill_gaps", "extrapolate"):
        base = instructions(call, 10, args.gap, args.stations)
        full = instructions(call, 10 + args.calls, args.gap, args.stations)
        result[call] = round((full - base) / args.calls)
    print(json.dumps({"instructions_per_call": result, "gap": args.gap,
                      "stations": args.stations, "calls": args.calls}, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
