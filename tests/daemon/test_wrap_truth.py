"""LIBERTY frame counter and millisecond clock across their 32-bit wrap, replayed.

The truth is the capture as written: the device's counter and clock are uint32, so after
2**32 they start at 0 again, and the wire format promises ``seq`` unwrapped ("it keeps counting
past 2**32") and ``time`` the device clock in seconds, continuous. Records are dropped at and
next to both wraps, so that frames there take the general path as well as the steady one.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mocapd.config import parse_config
from mocapd.drivers.base import Record
from mocapd.drivers.capture import CaptureWriter
from mocapd.drivers.registry import get_driver

REPO = Path(__file__).resolve().parents[2]
RATE = 240.0
N = 300
COUNT0 = 2**32 - 100
"""Frame counter of the first frame: it wraps at frame 100."""
MS0 = 2**32 - 200
"""Clock of the first frame (ms): it wraps at frame 48 (200 ms at 240 Hz)."""
DROP = {(48, 2), (49, 2), (100, 3), (101, 1)}
CONFIG = (
    "tracker: {name: wrap, driver: liberty, rate_hz: 240, units: cm, output: [2, 4, 8, 9, 1],"
    " stations: [1, 2, 3]}\nskeleton: {2: 1, 3: 2}\nfill: {mode: hold, max_gap_frames: 30}\n"
)


@pytest.mark.parametrize("lane", ["on", "off"])
def test_counter_and_clock_wrap_into_continuous_seq_and_time(tmp_path: Path, lane: str) -> None:
    tracker = parse_config(CONFIG).tracker
    enc = get_driver("liberty").encoder(tracker.device_settings())
    cap = tmp_path / "wrap.mcap"
    with CaptureWriter(cap, {"driver": "liberty"}) as w:
        for f in range(N):
            ms = MS0 + round(f * 1000 / RATE)
            data = b"".join(
                enc.encode(
                    Record(
                        station=s,
                        position=(10.0 + f / 50, float(s), 5.0),
                        euler=(f / 10, 2.0, 3.0),
                        timestamp_ms=ms % 2**32,
                        frame_count=(COUNT0 + f) % 2**32,
                    )
                )
                for s in (1, 2, 3)
                if (f, s) not in DROP
            )
            w.write(100.0 + f / RATE + 0.001, data)
    cfg = tmp_path / "wrap.yaml"
    cfg.write_text(CONFIG)
    r = subprocess.run(
        [sys.executable, "-m", "mocapd", "replay", str(cap), "-c", str(cfg), "-o", "-", "-q"],
        capture_output=True,
        cwd=REPO,
        env={**os.environ, "MOCAPD_STEADY_LANE": lane},  # off: the Python path does it all
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    frames = [json.loads(line) for line in r.stdout.splitlines()]
    assert [m["seq"] for m in frames] == [COUNT0 + f for f in range(N)]
    for f, m in enumerate(frames):
        want = (MS0 + round(f * 1000 / RATE)) / 1000
        assert abs(m["time"] - want) <= 0.5e-6 + 1e-9, (f, m["time"], want)
        states = {e["id"]: (e["state"], e.get("reason")) for e in m["stations"]}
        for s in (1, 2, 3):
            assert states[s] == (("filled", "dropped") if (f, s) in DROP else ("measured", None))
        # Positions are the written ones (the frames are where their counter says).
        pos = {e["id"]: e["pos"] for e in m["stations"]}
        assert abs(pos[1][0] - (10.0 + f / 50)) <= 1e-3, (f, pos)
