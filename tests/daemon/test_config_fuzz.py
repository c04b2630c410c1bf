"""The configuration loader under fuzz: never a traceback, always a Config or ``FILE: problem``.

In process (hypothesis over generated documents and over raw bytes), with the peak of Python's
allocations per file bounded; and a few through the real ``mocapd check-config``, whose exit
status must be 0 or 2 with one line naming the file. The long run is ``bench/config_fuzz.py``.
"""

from __future__ import annotations

import os
import random
import resource
import subprocess
import tempfile
import tracemalloc
from collections.abc import Iterator
from pathlib import Path

import pytest
from configfuzz import check_one, document
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from livekit import mocapd_cmd

PEAK_BYTES = 64 << 20
"""Bound on what loading one file may allocate: 64 MiB (the largest file is 1 MiB)."""


@pytest.fixture(scope="module")
def scratch() -> Iterator[Path]:
    with tempfile.TemporaryDirectory() as d:
        yield Path(d) / "mocapd.yaml"


def _load_bounded(path: Path, data: bytes) -> None:
    path.write_bytes(data)
    tracemalloc.start()
    try:
        check_one(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < PEAK_BYTES, (peak, data[:200])


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1))
def test_generated_documents(scratch: Path, seed: int) -> None:
    _load_bounded(scratch, document(random.Random(seed)))


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=2048))
def test_random_bytes(scratch: Path, data: bytes) -> None:
    _load_bounded(scratch, data)


@settings(max_examples=100, deadline=None)
@given(prefix=st.sampled_from([b"tracker: {driver: liberty}\n", b"tracker:\n  driver: "]),
       tail=st.text(max_size=200))  # fmt: skip
def test_text_after_a_valid_start(scratch: Path, prefix: bytes, tail: str) -> None:
    _load_bounded(scratch, prefix + tail.encode("utf-8", "surrogatepass"))


def _capped() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))


@pytest.mark.parametrize("seed", range(12))
def test_the_real_command_exits_0_or_2_naming_the_file(tmp_path: Path, seed: int) -> None:
    cfg = tmp_path / "mocapd.yaml"
    cfg.write_bytes(document(random.Random(1000 + seed)))
    r = subprocess.run(
        mocapd_cmd("check-config", "-c", str(cfg)), capture_output=True, text=True,
        timeout=120, preexec_fn=_capped, env=dict(os.environ),
    )  # fmt: skip
    assert r.returncode in (0, 2), (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr
    if r.returncode == 2:
        assert r.stderr.startswith(f"mocapd check-config: {cfg}: ")
        assert r.stderr.count("\n") == 1, r.stderr
    else:
        assert r.stdout.startswith(f"{cfg}: ok\n")
