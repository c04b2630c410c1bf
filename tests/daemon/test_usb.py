"""A LIBERTY HS on USB, end to end through real pyusb and libusb, faked by umockdev.

The emulator plays the device on a pty (its model, clock and faults, as in every live test);
``mocapd.emulator.usb_device`` carries that pty on a fake 0f44:ff20 with bulk endpoints
0x04/0x88; ``mocapd run`` and ``mocapd record`` run as subprocesses under umockdev's preload
library with ``tracker.port: usb``. Checked against the motion the emulator was told to play.
"""

from __future__ import annotations

import json
import re
import signal
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from livekit import Broker, Emulator, Proc, Subscriber, frames_of, wait_for, write_config
from usbkit import FakeUsbTracker, needs_umockdev

from mocapd.drivers.base import DeviceSettings, Record
from mocapd.drivers.capture import open_capture
from mocapd.drivers.registry import get_driver
from mocapd.emulator.motion import generated_arm

pytestmark = needs_umockdev


@pytest.fixture
def parts() -> Iterator[Callable[[Any], Any]]:
    """Emulators and fake devices to stop at the end, whatever happened (a left-over fake
    device would keep following its link)."""
    started: list[Any] = []

    def keep(part: Any) -> Any:
        started.append(part)
        return part

    yield keep
    for part in reversed(started):
        part.proc.close()


STATIONS = (1, 2, 3, 4)
"""Four stations at the full 240 Hz: the unplug and replug, the numbering and the values are
the same at sixteen, whose cost (umockdev turns every usbdevfs call into a socket round trip)
``bench/usb_cpu.py`` measures instead; sixteen through the fake device outgrew a loaded
machine's two cores."""
STATION_LIST = "[" + ", ".join(map(str, STATIONS)) + "]"
SEQ = re.compile(rb'"seq":(\d+)')
HALF_UNIT = 0.5e-4
"""Half the last decimal the wire carries for cm and degrees."""


def _usb_config(tmp_path: Path, broker_port: int) -> Path:
    """The LIBERTY HS on ``usb``. Its timeouts are for a loaded shared machine
    (the fake device is Python behind a socket): a stall of a few tenths of a second is not
    taken for an unplug, nor a frame read in two parts for a partial one."""
    path = tmp_path / "run.yaml"
    path.write_text(
        "tracker:\n  name: e2e\n  driver: liberty\n  port: usb\n  rate_hz: 240\n"
        f"  units: cm\n  output: [2, 4, 8, 9, 1]\n  stations: {STATION_LIST}\n"
        "  silence_timeout_s: 2.0\n  reopen_backoff_s: [0.1, 0.5]\n  jitter_s: 0.05\n"
        "fill: {mode: hold, max_gap_frames: 30, max_delay_s: 2.0}\n"
        f"mqtt:\n  host: 127.0.0.1\n  port: {broker_port}\n  base_topic: mocap\n"
        "  stats_interval_s: 0.5\n  reconnect_backoff_s: [0.1, 0.5]\n"
    )
    return path


def test_run_over_usb_at_240_hz_survives_an_unplug(
    tmp_path: Path, broker: Broker, subscribe: Callable[..., Subscriber],
    spawn: Callable[..., Proc], parts: Callable[[Any], Any],
) -> None:  # fmt: skip
    sub = subscribe(["mocap/e2e/#"])
    seed, duration = 5, 25.0  # the test stops at its goal; this only bounds a hang
    emu = parts(Emulator(
        tmp_path, "--fault", "unplug=@900", "--reopen-after", "0.5",
        stations=",".join(map(str, STATIONS)), seed=seed, duration=duration,
    ))  # fmt: skip
    fake = parts(FakeUsbTracker(emu.link))
    cfg = _usb_config(tmp_path, broker.port)
    daemon = spawn("run", "-c", str(cfg), env=fake.env)

    def replugged_at() -> int | None:
        log = emu.faults()
        unplug = [f for f in log if f["fault"] == "unplug"]
        lost = [f for f in log if f["fault"] == "unplugged_frames"]
        if not unplug or not lost:
            return None
        return int(unplug[0]["device_frame"]) + int(lost[0]["frames"]) + 1

    def streamed_after_replug() -> bool:
        first = replugged_at()
        if first is None:
            return False
        seqs = [int(m[1]) for p in sub.payloads("/frames") if (m := SEQ.search(p))]
        return sum(s >= first for s in seqs) > 480

    try:
        wait_for(streamed_after_replug, 60, "two seconds of frames after the replug")
    except BaseException:  # what the daemon and the fake device said, for the report
        seqs = [int(m[1]) for p in sub.payloads("/frames") if (m := SEQ.search(p))]
        log = [line for line in daemon.stderr.splitlines() if "pending publish" not in line]
        print(f"faults: {emu.faults()}\nseqs: {seqs[:1]}..{seqs[-1:]} ({len(seqs)})")
        print("\n".join(log), fake.proc.stderr, sep="\n")
        raise
    daemon.signal(signal.SIGTERM)
    assert daemon.wait() == 0, daemon.stderr
    fake.close()
    emu.close()

    frames = [f for f in frames_of(sub) if not f.correction]
    seqs = [f.seq for f in frames]
    assert seqs == sorted(set(seqs)), "a frame published twice or out of order"
    unplug = next(f for f in emu.faults() if f["fault"] == "unplug")
    offset = unplug["motion_frame"] - unplug["device_frame"]
    replug = replugged_at()
    assert replug is not None
    # Before the unplug, and from the set-up after the replug on, every frame, measured.
    before = [s for s in seqs if s < unplug["device_frame"] - 24]
    after = [s for s in seqs if s >= replug]
    assert before == list(range(seqs[0], seqs[0] + len(before)))
    assert after == list(range(after[0], after[0] + len(after))) and len(after) > 480
    n = len(STATIONS)
    motion = generated_arm(seconds=duration + 1.0, rate_hz=240.0, n_stations=n, seed=seed)
    pos = motion.positions.astype(np.float32).astype(np.float64)
    euler = motion.euler_deg().astype(np.float32).astype(np.float64)
    measured = 0
    for f in frames:
        assert [e.id for e in f.stations] == list(STATIONS)
        for j, e in enumerate(f.stations):
            if e.state != "measured":
                # Only what the unplug took (and what was in flight when it came) is missing.
                assert unplug["device_frame"] - 24 <= f.seq < after[0], (f.seq, e)
                continue
            m = f.seq + offset
            assert e.pos is not None and e.euler is not None
            assert np.abs(np.subtract(e.pos, pos[m, j])).max() <= HALF_UNIT + 1e-9, f.seq
            d = (np.subtract(e.euler, euler[m, j]) + 180.0) % 360.0 - 180.0
            assert np.abs(d).max() <= HALF_UNIT + 1e-9, f.seq
            measured += 1
    assert measured >= n * (len(before) + len(after))
    device = json.loads(sub.payloads("/stats")[-1])["device"]
    assert device["reopens"] == 1 and device["port"] == "usb", device


def test_a_device_at_its_pre_firmware_id_gets_an_error_saying_what_to_do(
    tmp_path: Path, spawn: Callable[..., Proc], parts: Callable[[Any], Any]
) -> None:
    emu = parts(Emulator(tmp_path, duration=20.0))
    fake = parts(FakeUsbTracker(emu.link, "--pid", "ff21"))
    cfg = write_config(tmp_path / "run.yaml", "usb")
    daemon = spawn("run", "-c", str(cfg), env=fake.env)
    assert daemon.wait() == 1
    fake.close()
    emu.close()
    err = daemon.stderr
    assert "0f44:ff21" in err and "without its firmware" in err, err
    assert "fxload" in err and "LbtyUsbHS.hex" in err and "docs/usb.md" in err, err


def _capture_records(path: Path) -> dict[int, list[Record]]:
    """The records of a capture by frame count (none of its bytes may be other than records
    after the set-up's tail)."""
    cap = open_capture(path, raw_rate_hz=240.0, raw_frame_bytes=126)
    settings = DeviceSettings(stations=(1, 2, 3), units="cm", output=(2, 4, 8, 9, 1))
    decoder = get_driver("liberty").decoder(settings)
    events = [e for _, data in cap for e in decoder.feed(data)] + decoder.flush()
    records = [e for e in events if isinstance(e, Record)]
    assert len(records) > 3 * 240, "less than a second recorded"
    by_frame: dict[int, list[Record]] = {}
    for r in records:
        assert r.frame_count is not None
        by_frame.setdefault(r.frame_count, []).append(r)
    return by_frame


def test_record_writes_the_same_capture_from_usb_as_from_serial(
    tmp_path: Path, spawn: Callable[..., Proc], parts: Callable[[Any], Any]
) -> None:
    captures = {}
    for transport in ("serial", "usb"):
        work = tmp_path / transport
        work.mkdir()
        emu = parts(Emulator(work, seed=9, duration=30.0))
        fake = parts(FakeUsbTracker(emu.link)) if transport == "usb" else None
        port = "usb" if fake else str(emu.link)
        cfg = write_config(work / "rec.yaml", port)
        out = work / "capture.mcap"
        rec = spawn("record", "-c", str(cfg), "-o", str(out), "--duration", "3",
                    env=fake.env if fake else None)  # fmt: skip
        assert rec.wait(30) == 0, rec.stderr
        if fake:
            fake.close()
        emu.close()
        captures[transport] = _capture_records(out)
    serial, usb = captures["serial"], captures["usb"]
    common = sorted(set(serial) & set(usb))
    assert len(common) > 240, "the two recordings should overlap by a second at least"
    # The same frame of the same motion is the same records, bit for bit.
    assert all(serial[k] == usb[k] for k in common)
    for recs in (serial, usb):
        counts = sorted(recs)
        assert counts == list(range(counts[0], counts[0] + len(counts))), "a frame missing"
        assert all(len(v) == 3 for v in recs.values())
