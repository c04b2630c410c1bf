"""A still sensor through the real commands: ``mocapd emulate`` on a pty playing a motion file
(station 1 at rest, station 2 moving, four of its records dropped), ``mocapd run`` writing
JSONL. The oracle is the motion file and the emulator's fault log."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mocapd.emulator.motion import generated_arm

DRIVERS = {
    "liberty": (240.0, ", output: [2, 4, 8, 9, 1]"),
    "patriot": (60.0, ", output: [2, 4, 8, 9, 1]"),
}
"""Devices that number their frames: on a loaded machine a pty's delivery jitters by more
than ``tracker.jitter_s``, which the timing model of a FASTRAK or Flock (no counter) takes
for dropped frames; those paths are checked in process (``test_still_and_rates.py``)."""


def write_motion(path: Path, rate: float, seconds: float) -> None:
    arm = generated_arm(seconds=seconds, rate_hz=rate, n_stations=2, seed=4)
    euler = arm.euler_deg()
    lines = [f"# rate_hz: {rate:g}", "frame,station,x,y,z,az,el,roll"]
    for f in range(arm.n_frames):
        for s, (p, e) in enumerate(((arm.positions[0, 0], euler[0, 0]),
                                    (arm.positions[f, 1], euler[f, 1])), start=1):  # fmt: skip
            lines.append(f"{f},{s}," + ",".join(f"{v:.6f}" for v in (*p, *e)))
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.timeout(90)
@pytest.mark.parametrize("driver", sorted(DRIVERS))
def test_a_still_sensor_is_measured_live(tmp_path: Path, driver: str) -> None:
    rate, extra = DRIVERS[driver]
    motion = tmp_path / "still.csv"
    write_motion(motion, rate, 12.0)
    link, log, out = tmp_path / "tty", tmp_path / "faults.jsonl", tmp_path / "out.jsonl"
    emu = subprocess.Popen(
        [sys.executable, "-m", "mocapd", "emulate", "--driver", driver, "--stations", "1,2",
         "--motion", str(motion), "--link", str(link), "--duration", "30",
         "--fault", "drop_records=100-103:2", "--fault-log", str(log)],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert emu.stdout is not None and emu.stdout.readline().startswith("/dev/")
        cfg = tmp_path / "run.yaml"
        cfg.write_text(
            f"tracker: {{driver: {driver}, port: {link}, units: cm, stations: [1, 2]{extra}}}\n"
            "fill: {mode: hold, max_gap_frames: 30, max_delay_s: 10.0}\n"
        )
        run = subprocess.run(
            [sys.executable, "-m", "mocapd", "run", "-c", str(cfg), "--jsonl", str(out),
             "--duration", "6"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert run.returncode == 0, run.stderr
    finally:
        emu.terminate()
        emu.wait(10)
    frames = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(frames) > 2 * rate, "frames for seconds"
    seqs = [f["seq"] for f in frames]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    faults = [json.loads(line) for line in log.read_text().splitlines()]
    dropped = {f["device_frame"] for f in faults}  # seq is the device's count
    assert len(dropped) == 4
    assert all(f["stations"][0]["state"] == "measured" for f in frames), "the still sensor"
    not_measured = {f["seq"] for f in frames if f["stations"][1]["state"] != "measured"}
    assert not_measured == {d for d in dropped if seqs[0] <= d <= seqs[-1]}
    still = np.array([f["stations"][0]["pos"] for f in frames])
    assert (still == still[0]).all()
