"""The emulated Liberty-class device (sans-I/O), its faults, and ``mocapd emulate`` on a pty."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import serial
from fuzzing import f32
from hypothesis import example, given, settings
from hypothesis import strategies as st

from mocapd.drivers.base import DeviceSettings, Record, SetupStep, UnexpectedReply
from mocapd.drivers.registry import get_driver
from mocapd.emulator.device import MotionSamples
from mocapd.emulator.faults import FaultInjector, parse_faults
from mocapd.emulator.models import make_device
from mocapd.emulator.motion import generated_arm
from mocapd.emulator.runner import Emulation

LIBERTY = get_driver("liberty")
STATIONS = (1, 2, 3)
SETTINGS = DeviceSettings(stations=STATIONS, units="cm", output=(2, 4, 7, 8, 9, 0))
MOTION = generated_arm(seconds=2.0, rate_hz=240.0, n_stations=3, seed=4)


def _device(driver: str = "liberty", model: str | None = None) -> Any:
    return make_device(driver, model, STATIONS, MotionSamples(MOTION, STATIONS, loop=True), 0.0)


def play(device: Any, steps: Sequence[SetupStep], now: float = 0.0) -> None:
    for step in steps:
        reply = device.receive(step.send, now)
        if step.expect is not None:
            assert step.expect(reply) is not None, step.description


def test_power_up_state_is_ascii_inches_polled() -> None:
    device = _device()
    assert device.next_due() is None
    reply = device.receive(b"P", 0.5)
    assert not reply.startswith(b"LY")
    assert reply.count(b"\r\n") == 3  # one ASCII line per station, list 2,4,1


def test_setup_conversation_configures_the_device_and_starts_streaming() -> None:
    device = _device()
    play(device, LIBERTY.setup(SETTINGS), now=0.1)
    assert device.binary and device.units == "cm" and device.output == SETTINGS.output
    due = device.next_due()
    assert due is not None and due > 0.1
    decoder = LIBERTY.decoder(SETTINGS)
    frames = []
    for _ in range(5):
        frame = device.frame(device.next_due())
        frames.append(frame)
        records = decoder.feed(b"".join(r.data for r in frame.records))
        assert [r.station for r in records] == list(STATIONS)
        m = frame.motion_frame
        for i, rec in enumerate(records):
            assert isinstance(rec, Record)
            assert rec.position == tuple(f32(v) for v in MOTION.positions[m, i])
            assert rec.frame_count == frame.device_frame
    # Frames come on the device's own clock: one cycle apart.
    dues = [f.t for f in frames]
    assert np.allclose(np.diff(dues), 1 / 240.0)


def test_a_daemon_that_forgets_binary_mode_is_caught() -> None:
    device = _device()
    steps = [s for s in LIBERTY.setup(SETTINGS) if s.send != b"F1\r"]
    with pytest.raises(UnexpectedReply):
        play(device, steps)


def test_inches_when_asked() -> None:
    device = _device()
    settings = DeviceSettings(stations=STATIONS, units="in", output=(2, 0))
    play(device, LIBERTY.setup(settings)[:-1])
    (first, *_) = LIBERTY.decoder(settings).feed(device.receive(b"P", 0.5))
    assert isinstance(first, Record) and first.position is not None
    m = MotionSamples(MOTION, STATIONS, loop=True).index_at(0.5)
    assert first.position[0] == pytest.approx(MOTION.positions[m, 0, 0] / 2.54, rel=1e-6)


def test_unknown_station_in_setup_is_reported_by_the_station_check() -> None:
    device = _device()
    settings = DeviceSettings(stations=(1, 2, 3, 4), output=(2, 0))
    with pytest.raises(UnexpectedReply, match="station 4 not detected"):
        play(device, LIBERTY.setup(settings))


def test_patriot_frames_carry_the_pa_preamble_and_reset_prints_its_banner() -> None:
    device = _device("patriot")
    settings = DeviceSettings(stations=STATIONS, output=(2, 0))
    play(device, get_driver("patriot").setup(settings)[:-1])
    assert device.receive(b"P", 0.5).startswith(b"PA\x01P")
    assert device.receive(b"\x19", 0.6) == b"Patriot Ready!\n\n"
    assert not device.binary
    with pytest.raises(ValueError, match="not a patriot model"):
        _device("patriot", "latus")


def _emulation(faults: list[str], seed: int = 1) -> tuple[Emulation, list[dict[str, Any]]]:
    log: list[dict[str, Any]] = []
    emu = Emulation(_device(), FaultInjector(parse_faults(faults), seed, log.append))
    play(emu.device, LIBERTY.setup(SETTINGS))
    return emu, log


def _run(emu: Emulation, n: int) -> Iterator[bytes]:
    for _ in range(n):
        due = emu.next_due()
        assert due is not None
        out = emu.tick(due)
        assert out is not None
        yield out.data


def test_scheduled_drops_are_exact_and_logged() -> None:
    emu, log = _emulation(["drop_frames=3-4", "drop_records=6:2+3"])
    decoder = LIBERTY.decoder(SETTINGS)
    records = [r for data in _run(emu, 8) for r in decoder.feed(data)]
    counts = [r.frame_count for r in records if isinstance(r, Record)]
    first = counts[0]
    got = {(r.frame_count - first, r.station) for r in records if isinstance(r, Record)}
    want = {(f, s) for f in range(8) for s in STATIONS} - {
        (3, 1),
        (3, 2),
        (3, 3),
        (4, 1),
        (4, 2),
        (4, 3),
        (6, 2),
        (6, 3),
    }
    assert got == want
    assert [(e["fault"], e["frame"], e["stations"]) for e in log] == [
        ("drop_frame", 3, [1, 2, 3]),
        ("drop_frame", 4, [1, 2, 3]),
        ("drop_record", 6, [2, 3]),
    ]
    assert log[0]["device_frame"] == first + 3


def test_seeded_rates_replay_exactly() -> None:
    faults = ["drop_record=0.1", "truncate=0.05", "garbage=0.1", "bitflip=0.05"]
    a = b"".join(_run(_emulation(faults, seed=7)[0], 50))
    b = b"".join(_run(_emulation(faults, seed=7)[0], 50))
    c = b"".join(_run(_emulation(faults, seed=8)[0], 50))
    assert a == b and a != c


def test_damage_is_reported_by_the_decoder_as_logged() -> None:
    emu, log = _emulation(["truncate=0.05", "garbage=0.1"], seed=3)
    decoder = LIBERTY.decoder(SETTINGS)
    events = [e for data in _run(emu, 100) for e in decoder.feed(data)]
    truncated = sum(e["kept_bytes"] for e in log if e["fault"] == "truncate")
    garbage = sum(e["bytes"] for e in log if e["fault"] == "garbage")
    lost = sum(getattr(e, "skipped", 0) + getattr(e, "nbytes", 0) for e in events)
    assert truncated and garbage
    assert lost + decoder.pending == truncated + garbage
    n_records = sum(isinstance(e, Record) for e in events)
    n_truncated = sum(e["fault"] == "truncate" for e in log)
    assert n_records == 100 * len(STATIONS) - n_truncated


def test_out_of_range_spell_sets_the_error_byte() -> None:
    emu, log = _emulation(["out_of_ranges=2:3", "out_of_range_frames=3"])
    decoder = LIBERTY.decoder(SETTINGS)
    errors = [
        (i, r.station)
        for i, data in enumerate(_run(emu, 8))
        for r in decoder.feed(data)
        if isinstance(r, Record) and LIBERTY.record_fault(r)
    ]
    assert errors == [(2, 3), (3, 3), (4, 3)]
    assert log == [{"fault": "out_of_range", "frame": 2, "stations": [3], "frames": 3}]


def test_fault_options_are_checked() -> None:
    with pytest.raises(ValueError, match="unknown kind"):
        parse_faults(["dorp_frame=0.1"])
    with pytest.raises(ValueError, match="between 0 and 1"):
        parse_faults(["drop_frame=2"])
    with pytest.raises(ValueError, match="bad frame range"):
        parse_faults(["drop_frames=5-3"])


# -- on a real pseudo-terminal ----------------------------------------------------------------


def _start(tmp_path: Path, *extra: str) -> tuple[subprocess.Popen[str], Path]:
    link = tmp_path / "tracker"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "mocapd",
            "emulate",
            "--driver",
            "liberty",
            "--stations",
            "1,2,3",
            "--link",
            str(link),
            "--fault-log",
            str(tmp_path / "faults.jsonl"),
            "--duration",
            "10",
            *extra,
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    first = proc.stdout.readline().strip()
    assert first.startswith("/dev/pts/"), first
    assert os.path.realpath(link) == first
    return proc, link


def _setup_over_serial(port: serial.Serial, steps: Sequence[SetupStep]) -> None:
    for step in steps:
        port.reset_input_buffer()
        port.write(step.send)
        if step.expect is not None:
            got = b""
            deadline = time.monotonic() + step.timeout_s
            while (used := step.expect(got)) is None:
                assert time.monotonic() < deadline, (step.description, got)
                got += port.read(max(1, port.in_waiting))
            assert used > 0
        time.sleep(step.settle_s)


def _stop(proc: subprocess.Popen[str]) -> None:
    proc.terminate()
    proc.wait(timeout=5)


@pytest.mark.timeout(20)
def test_pty_emulator_is_silent_until_set_up_then_streams_with_exact_gaps(tmp_path: Path) -> None:
    proc, link = _start(tmp_path, "--fault", "drop_frames=10-12")
    try:
        with serial.Serial(str(link), 115200, timeout=0.2) as port:
            assert port.read(1000) == b""  # powered up polled: nothing before it is asked
            _setup_over_serial(port, LIBERTY.setup(SETTINGS))
            decoder = LIBERTY.decoder(SETTINGS)
            records: list[Record] = []
            while len(records) < 3 * 30:
                records += [e for e in decoder.feed(port.read(4096)) if isinstance(e, Record)]
    finally:
        _stop(proc)
    assert not link.exists()  # gone with the emulator, so nothing opens a dead pty
    log = [json.loads(line) for line in (tmp_path / "faults.jsonl").read_text().splitlines()]
    dropped = {e["device_frame"] for e in log if e["fault"] == "drop_frame"}
    counts = sorted({r.frame_count for r in records if r.frame_count is not None})
    assert len(dropped) == 3
    assert dropped.isdisjoint(counts)
    assert set(range(counts[0], counts[-1] + 1)) - set(counts) == dropped
    stamps = sorted({(r.frame_count, r.timestamp_ms) for r in records})
    steps = [b[1] - a[1] for a, b in pairwise(stamps) if b[0] == a[0] + 1]
    assert all(s in (4, 5) for s in steps)  # 240 Hz on the device clock: 4.17 ms


@pytest.mark.timeout(20)
def test_unplug_closes_the_pty_and_reopens_at_the_same_link(tmp_path: Path) -> None:
    proc, link = _start(tmp_path, "--fault", "unplug=@5", "--reopen-after", "0.3")
    try:
        with serial.Serial(str(link), 115200, timeout=0.2) as port:
            _setup_over_serial(port, LIBERTY.setup(SETTINGS))
            with pytest.raises(serial.SerialException):
                for _ in range(50):
                    port.read(4096)
        assert proc.stdout is not None
        second = proc.stdout.readline().strip()
        assert second.startswith("/dev/pts/")
        assert os.path.realpath(link) == second
        with serial.Serial(str(link), 115200, timeout=0.3) as port:
            # The tracker kept its state across the unplug: still streaming binary frames.
            decoder = LIBERTY.decoder(SETTINGS)
            got: list[Record] = []
            while len(got) < 6:
                got += [e for e in decoder.feed(port.read(4096)) if isinstance(e, Record)]
    finally:
        _stop(proc)
    log = [json.loads(line) for line in (tmp_path / "faults.jsonl").read_text().splitlines()]
    assert [e["fault"] for e in log][:2] == ["unplug", "unplugged_frames"]


@pytest.mark.timeout(20)
@pytest.mark.parametrize(
    ("driver", "stations", "settings"),
    [
        ("patriot", "1,2", DeviceSettings(stations=(1, 2), output=(2, 7, 8, 9, 0))),
        ("fastrak", "1,2,3,4", DeviceSettings(stations=(1, 2, 3, 4), output=(2, 11, 0))),
        ("flock", "1,2,3", DeviceSettings(stations=(1, 2, 3), record="pos_quat")),
    ],
)
def test_every_family_sets_up_and_streams_on_a_pty(
    tmp_path: Path, driver: str, stations: str, settings: DeviceSettings
) -> None:
    link = tmp_path / "tty"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "mocapd",
            "emulate",
            "--driver",
            driver,
            "--stations",
            stations,
            "--link",
            str(link),
            "--duration",
            "10",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().startswith("/dev/pts/")
        d = get_driver(driver)
        with serial.Serial(str(link), d.default_baud, timeout=0.2) as port:
            _setup_over_serial(port, d.setup(settings))
            decoder = d.decoder(settings)
            records: list[Record] = []
            while len(records) < 4 * len(settings.stations):
                records += [e for e in decoder.feed(port.read(4096)) if isinstance(e, Record)]
            _setup_over_serial(port, d.stop(settings))
            port.reset_input_buffer()
            assert port.read(4096) == b""  # stopped: silent again
    finally:
        _stop(proc)
    assert {r.station for r in records} == set(settings.stations)


@pytest.mark.timeout(20)
def test_stall_holds_the_output_then_sends_it_in_one_burst(tmp_path: Path) -> None:
    proc, link = _start(tmp_path, "--fault", "stall=@20", "--fault", "stall_s=0.4")
    try:
        with serial.Serial(str(link), 115200, timeout=0.05) as port:
            _setup_over_serial(port, LIBERTY.setup(SETTINGS))
            decoder = LIBERTY.decoder(SETTINGS)
            arrivals: list[tuple[float, int]] = []
            while len(arrivals) < 3 * 150:
                data = port.read(65536)
                now = time.monotonic()
                arrivals += [
                    (now, e.frame_count)
                    for e in decoder.feed(data)
                    if isinstance(e, Record) and e.frame_count is not None
                ]
    finally:
        _stop(proc)
    counts = [c for _, c in arrivals]
    assert sorted(set(counts)) == list(range(counts[0], counts[-1] + 1))  # nothing lost
    gaps = [b[0] - a[0] for a, b in pairwise(arrivals)]
    assert max(gaps) > 0.3  # the stall: 0.4 s without a byte
    burst_at = gaps.index(max(gaps)) + 1
    burst = [c for t, c in arrivals if abs(t - arrivals[burst_at][0]) < 0.01]
    assert len(set(burst)) > 50  # the frames held back (0.4 s at 240 Hz) came together


def test_shared_bvh_plays_as_a_liberty(shared_data: Path) -> None:
    from mocapd.emulator.motion import load_motion

    motion = load_motion(shared_data / "cmu-bvh" / "131_01.bvh")
    device = make_device("liberty", None, STATIONS, MotionSamples(motion, STATIONS, False), 0.0)
    play(device, LIBERTY.setup(SETTINGS))
    frame = device.frame(device.next_due())
    records = LIBERTY.decoder(SETTINGS).feed(b"".join(r.data for r in frame.records))
    for i, rec in enumerate(records):
        assert isinstance(rec, Record)
        assert rec.position == tuple(f32(v) for v in motion.positions[frame.motion_frame, i])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--driver", "patriot", "--stations", "1,2,3"], "--stations: 3 is outside 1..2"),
        (["--driver", "liberty", "--fault", "stall=x"], "--fault stall=x:"),
        (["--driver", "liberty", "--model", "patriot"], "not a liberty model"),
        (["--driver", "flock", "--motion", "missing.bvh"], "missing.bvh"),
    ],
)
def test_bad_emulate_options_fail_before_a_pty_is_made(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from mocapd.cli import main

    assert main(["emulate", *argv]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert message in err


def _cut_then_garbage(log: list[dict[str, Any]]) -> set[tuple[int, int]]:
    """(device frame, station) of the records cut short with garbage right after them."""
    kept: dict[int, list[int]] = {}
    for e in log:
        if e["fault"] == "drop_frame":
            kept[e["frame"]] = []
        elif e["fault"] == "drop_record":
            kept[e["frame"]] = [s for s in kept.get(e["frame"], list(STATIONS))
                                if s not in e["stations"]]  # fmt: skip
    out = set()
    for e in log:
        if e["fault"] != "truncate":
            continue
        (s,) = e["stations"]
        order = kept.get(e["frame"], list(STATIONS))
        i = order.index(s)
        # the garbage right after it: in its frame, or at the start of the next
        if i + 1 < len(order):
            at = {(e["frame"], order[i + 1])}
        else:
            nxt = kept.get(e["frame"] + 1, list(STATIONS))
            at = {(e["frame"], None), (e["frame"] + 1, nxt[0] if nxt else None)}
        if any(g["fault"] == "garbage" and (g["frame"], (g["stations"] or [None])[0]) in at
               for g in log):  # fmt: skip
            out.add((e["device_frame"], s))
    return out


@settings(max_examples=25, deadline=None)
@example(seed=115200, drop_frame=0.25, drop_record=0.25, truncate=0.25, garbage=0.25)
@given(
    seed=st.integers(0, 2**32),
    drop_frame=st.floats(0, 0.3),
    drop_record=st.floats(0, 0.3),
    truncate=st.floats(0, 0.3),
    garbage=st.floats(0, 0.5),
)
def test_what_the_decoder_recovers_is_exactly_what_the_fault_log_did_not_take(
    seed: int, drop_frame: float, drop_record: float, truncate: float, garbage: float
) -> None:
    faults = [
        f"drop_frame={drop_frame}",
        f"drop_record={drop_record}",
        f"truncate={truncate}",
        f"garbage={garbage}",
    ]
    emu, log = _emulation(faults, seed=seed)
    decoder = LIBERTY.decoder(SETTINGS)
    events = [e for data in _run(emu, 60) for e in decoder.feed(data)] + decoder.flush()
    got = {(r.frame_count, r.station) for r in events if isinstance(r, Record)}
    first = min(e["device_frame"] for e in log) - min(e["frame"] for e in log) if log else None
    if first is None:
        assert len(got) == 60 * len(STATIONS)
        return
    sent = {(first + f, s) for f in range(60) for s in STATIONS}
    lost = {
        (e["device_frame"], s)
        for e in log
        if e["fault"] in ("drop_frame", "drop_record", "truncate")
        for s in e["stations"]
    }
    # A record cut short and followed at once by garbage can be made whole by it: its bytes
    # are a valid record to any decoder (the frame assembly judges its counter and values).
    mixed = _cut_then_garbage(log)
    assert (got & sent) - mixed == sent - lost - mixed
    assert len(got - sent) <= len(mixed), sorted(got - sent)
