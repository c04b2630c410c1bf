"""Instruction counts under valgrind's callgrind, for the benchmarks that count instead of time.

On a shared 2-core VM the time a call takes varies by 1.5x from hour to hour; the number of
instructions a Python snippet runs does not. Each benchmark runs its snippet twice, with and
without the measured calls, and divides the difference.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path


def require_valgrind() -> None:
    if shutil.which("valgrind") is None:
        raise SystemExit("valgrind is not installed (apt-get install valgrind)")


REPEATABLE = {"OPENBLAS_NUM_THREADS": "1", "PYTHONHASHSEED": "0"}
"""Callgrind counts every thread: OpenBLAS's workers spin while they wait for work, for as
long as the scheduler lets them, which moved the count of the same script by a billion
instructions from one run to the next; and string hashes order sets and dicts."""


TREE = str(Path(__file__).resolve().parent.parent)
"""The checkout these benchmarks belong to: the package they count is its own."""


def instructions(script: str, args: list[str], env: Mapping[str, str] | None = None) -> int:
    """Instructions Python runs for ``python -c script *args`` (callgrind's total), with one
    BLAS thread and a fixed hash seed, so that the same script counts the same. The package
    imported is this checkout's (:data:`TREE` first on the path; ``-P``: not the current
    directory's, which ``-c`` would put first)."""
    base = os.environ if env is None else env
    path = os.pathsep.join(p for p in (TREE, base.get("PYTHONPATH", "")) if p)
    out = subprocess.run(
        ["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null",
         sys.executable, "-P", "-c", script, *args],
        capture_output=True, text=True, check=True,
        env={**base, **REPEATABLE, "PYTHONPATH": path},
    )  # fmt: skip
    m = re.search(r"Collected : (\d+)", out.stderr)
    if m is None:
        raise SystemExit(f"no callgrind total in:\n{out.stderr}")
    return int(m.group(1))
