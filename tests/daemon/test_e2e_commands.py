"""``record``, ``run`` without a broker, and ``demo``: the real commands on the emulator's pty."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from livekit import Emulator, Proc, write_config

from mocapd.config import load_config
from mocapd.drivers.base import DeviceSettings, Record, Rejected, Resync
from mocapd.drivers.capture import TO_DEVICE, open_capture
from mocapd.drivers.registry import get_driver
from mocapd.pipeline.wire import decode


def test_record_writes_a_capture_of_the_stream(tmp_path: Path, spawn: Callable[..., Proc]) -> None:
    emu = Emulator(tmp_path, duration=10.0)
    cfg = write_config(tmp_path / "rec.yaml", emu.link)
    out = tmp_path / "lab.mcap"
    p = spawn("record", "-c", str(cfg), "-o", str(out), "--duration", "1.5")
    assert p.wait() == 0, p.stderr
    emu.close()

    capture = open_capture(out, raw_rate_hz=240, raw_frame_bytes=42)
    h = capture.header
    assert (h["driver"], h["stations"], h["output"], h["rate_hz"]) == (
        "liberty", [1, 2, 3], [2, 4, 8, 9, 1], 240.0,
    )  # fmt: skip
    assert not capture.truncated
    # The set-up is in the capture too: the driver's commands as sent, then the stop commands.
    device = load_config(cfg).tracker.device_settings()
    steps = [*get_driver("liberty").setup(device), *get_driver("liberty").stop(device)]
    assert [d for _, k, d in capture.chunks if k == TO_DEVICE] == [s.send for s in steps]
    times = [t for t, _ in capture]
    assert times == sorted(times) and times[-1] - times[0] > 1.0
    # The stream as set up by `run`: binary records of the configured list, nothing else.
    settings = DeviceSettings(stations=(1, 2, 3), units="cm", output=(2, 4, 8, 9, 1))
    events = get_driver("liberty").decoder(settings).feed(capture.data)
    assert not [e for e in events if isinstance(e, Resync | Rejected)]
    records = [e for e in events if isinstance(e, Record)]
    counts = sorted({r.frame_count for r in records if r.frame_count is not None})
    assert len(counts) > 300 and counts == list(range(counts[0], counts[0] + len(counts)))
    assert {r.station for r in records} == {1, 2, 3}


def test_run_without_broker_writes_jsonl_to_stdout(
    tmp_path: Path, spawn: Callable[..., Proc]
) -> None:
    emu = Emulator(tmp_path, "--fault", "drop_frames=100", duration=10.0)
    cfg = write_config(tmp_path / "run.yaml", emu.link)  # no mqtt section: stdout
    p = spawn("run", "-c", str(cfg), "--duration", "1.5")
    assert p.wait() == 0, p.stderr
    emu.close()
    frames = [decode(line) for line in p.lines]
    seqs = [f.seq for f in frames]
    assert len(seqs) > 200 and seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    dropped = next(f for f in emu.faults() if f["fault"] == "drop_frame")
    frame = next(f for f in frames if f.seq == dropped["device_frame"])
    assert {e.state for e in frame.stations} == {"filled"}


def test_demo_shows_repairs_and_a_summary(spawn: Callable[..., Proc]) -> None:
    p = spawn("demo", "--duration", "3")
    assert p.wait(60) == 0, p.stderr
    out = "\n".join(p.lines)
    assert " 1F " in out and " 2F " in out, out[-2000:]
    summary = out[out.index("\nsummary") :]
    assert "each once and in order" in summary
    assert "filled (dropped)" in summary and "resyncs" in summary


def test_demo_jsonl_keeps_stdout_machine_readable(spawn: Callable[..., Proc]) -> None:
    p = spawn("demo", "--duration", "2", "--jsonl")
    assert p.wait(60) == 0, p.stderr
    frames = [json.loads(line) for line in p.lines]
    assert len(frames) > 300 and all(f["v"] == 1 for f in frames)
    assert "summary" in p.stderr
