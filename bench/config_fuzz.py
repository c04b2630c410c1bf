"""Long fuzz run of the configuration loader: documents tried, tracebacks, and the worst time
and allocation peak per file; then some files through the real ``mocapd check-config``.

    .venv/bin/python bench/config_fuzz.py --seconds 60 --seed 1

A traceback is any exception other than ``ConfigError`` (or a ConfigError not naming the
file); the run stops at the first and prints the document.
"""

from __future__ import annotations

import argparse
import random
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path as _Path

sys.path.insert(0, str(_Path(__file__).resolve().parent.parent / "tests"))  # the fuzzing tools

from configfuzz import check_one, document

from mocapd.config import Config
from mocapd.config.yamlfile import MAX_BYTES


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--commands", type=int, default=20, help="files run through the CLI")
    args = parser.parse_args()
    rng = random.Random(args.seed)
    tried = valid = 0
    worst_s = worst_peak = big_s = 0.0
    with tempfile.TemporaryDirectory() as d:
        path = _Path(d) / "mocapd.yaml"
        big = _Path(d) / "big.yaml"
        with big.open("wb") as f:  # one of each bound's edge cases, then the generated ones
            f.write(b"tracker: {driver: liberty}\n" + b"#" * (MAX_BYTES - 40) + b"\n")
        end = time.monotonic() + args.seconds
        while time.monotonic() < end:
            data = big.read_bytes() if tried == 0 else document(rng)
            path.write_bytes(data)
            tracemalloc.start()
            t0 = time.perf_counter()
            try:
                result = check_one(path)
            except BaseException:
                print(f"TRACEBACK after {tried} documents on:\n{data[:2000]!r}", file=sys.stderr)
                raise
            finally:
                dt = time.perf_counter() - t0
                peak = tracemalloc.get_traced_memory()[1]
                tracemalloc.stop()
            if tried == 0:
                big_s = dt  # includes the first imports of the drivers and the interpolator
            else:
                worst_s = max(worst_s, dt)
            tried += 1
            valid += isinstance(result, Config)
            worst_peak = max(worst_peak, peak)
        codes: dict[int, int] = {}
        for i in range(args.commands):
            text = document(random.Random(args.seed * 1000 + i))
            path.write_bytes(b"tracker: {driver: liberty}\n" if i == 0 else text)
            r = subprocess.run(
                [sys.executable, "-m", "mocapd", "check-config", "-c", str(path)],
                capture_output=True, text=True, timeout=120,
            )  # fmt: skip
            if r.returncode not in (0, 2) or "Traceback" in r.stderr:
                print(f"CLI exit {r.returncode}:\n{r.stderr}", file=sys.stderr)
                return 1
            codes[r.returncode] = codes.get(r.returncode, 0) + 1
    rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"documents tried: {tried} ({valid} valid), tracebacks: 0")
    print(f"the {MAX_BYTES}-byte file (first, with the first imports): {big_s * 1000:.0f} ms")
    print(f"worst per file after it: {worst_s * 1000:.1f} ms;"
          f" allocation peak of any file {worst_peak / 2**20:.2f} MiB")  # fmt: skip
    print(f"check-config runs: {args.commands}, exit codes {codes}, peak RSS {rss:.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
