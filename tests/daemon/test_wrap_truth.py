"""LIBERTY frame counter and millisecond clock across their 32-bit wrap, replayed.

The truth is the capture as written: the device's counter and clock are uint32, so after
2**32 they start at 0 again, and the wire format promises ``seq`` unwrapped ("it keeps counting
past 2**32") and ``time`` the device clock in seconds, continuous. Records are dropped at the
counter's wrap, and none at the clock's, so that one wrap takes the general path, the other
the steady one.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from mocapd.config import parse_config
from mocapd.drivers.base import Record
from mocapd.drivers.capture import CaptureWriter
from mocapd.drivers.registry import get_driver
from mocapd.pipeline.chain import Pipeline

REPO = Path(__file__).resolve().parents[2]
RATE = 240.0
N = 300
COUNT0 = 2**32 - 100
"""Frame counter of the first frame: it wraps at frame 100."""
MS0 = 2**32 - 200
"""Clock of the first frame (ms): it wraps at frame 48 (200 ms at 240 Hz)."""
DROP = {(100, 3), (101, 1), (150, 2)}
"""At the counter's wrap (the general path takes those frames); the clock's wraps on a clean
stretch (the steady path, or the compiled lane, takes it)."""
CONFIG = (
    "tracker: {name: wrap, driver: liberty, rate_hz: 240, units: cm, output: [2, 4, 8, 9, 1],"
    " stations: [1, 2, 3]}\nskeleton: {2: 1, 3: 2}\nfill: {mode: hold, max_gap_frames: 30}\n"
)


def chunks() -> list[tuple[float, bytes]]:
    """The capture: one read per frame at its nominal host time, ``DROP`` left out."""
    tracker = parse_config(CONFIG).tracker
    enc = get_driver("liberty").encoder(tracker.device_settings())
    out = []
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
        out.append((100.0 + f / RATE + 0.001, data))
    return out


def check(frames: list[dict[str, Any]]) -> None:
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


@pytest.mark.parametrize("lane", ["on", "off"])
def test_replay_unwraps_counter_and_clock(tmp_path: Path, lane: str) -> None:
    cap = tmp_path / "wrap.mcap"
    with CaptureWriter(cap, {"driver": "liberty"}) as w:
        for t, data in chunks():
            w.write(t, data)
    cfg = tmp_path / "wrap.yaml"
    cfg.write_text(CONFIG)
    r = subprocess.run(
        [sys.executable, "-m", "mocapd", "replay", str(cap), "-c", str(cfg), "-o", "-", "-q"],
        capture_output=True,
        cwd=REPO,
        timeout=120,
        env={**os.environ, "MOCAPD_STEADY_LANE": lane},  # off: the Python path does it all
    )
    assert r.returncode == 0, r.stderr
    check([json.loads(line) for line in r.stdout.splitlines()])


@pytest.mark.parametrize("steady_lane", [True, False])
def test_live_feed_unwraps_counter_and_clock(steady_lane: bool) -> None:
    """As the live daemon feeds it: read by read, the timer polled after each."""
    pipe = Pipeline(parse_config(CONFIG), steady_lane=steady_lane)
    out = []
    for t, data in chunks():
        out += pipe.feed(data, t)
        out += pipe.poll(t + 0.002)
    out += pipe.finish(200.0)
    check([json.loads(m.payload) for m in out])
