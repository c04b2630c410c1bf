"""Golden replays (as gpsd's gpsfake .chk files) and the replay / check-config / plot commands."""

from __future__ import annotations

import gzip
import importlib.util
import json
import os
import random
import subprocess
import sys
import time
import zlib
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[2]
GOLDEN = REPO / "tests" / "golden"
TOLERANCE = 1e-6
"""Numbers may differ by float noise only; a real change of output regenerates the goldens."""


def _goldens() -> ModuleType:
    spec = importlib.util.spec_from_file_location("make_goldens", GOLDEN / "make_goldens.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["make_goldens"] = mod
    spec.loader.exec_module(mod)
    return mod


G = _goldens()
CASES = {c.name: c for c in G.CASES}


def mocapd(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "mocapd", *args],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )


def same(got: Any, want: Any, where: str) -> None:
    """Equal JSON values, numbers to TOLERANCE."""
    if isinstance(want, float) or isinstance(got, float):
        assert isinstance(got, int | float) and abs(got - want) <= TOLERANCE, (where, got, want)
    elif isinstance(want, dict):
        assert isinstance(got, dict) and got.keys() == want.keys(), (where, got, want)
        for k in want:
            same(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), (where, got, want)
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            same(g, w, f"{where}[{i}]")
    else:
        assert got == want, (where, got, want)


def compare(lines: list[bytes], golden: Path) -> None:
    want = golden.read_bytes().splitlines()
    assert len(lines) == len(want), f"{golden.name}: {len(lines)} messages, golden {len(want)}"
    for n, (g, w) in enumerate(zip(lines, want, strict=True), 1):
        same(json.loads(g), json.loads(w), f"{golden.name}:{n}")


@pytest.mark.parametrize("name", sorted(CASES))
def test_golden_replay_matches(name: str) -> None:
    case = CASES[name]
    lines = G.expected_output(G.capture_path(case), case.config)
    compare(lines, GOLDEN / f"{name}.jsonl")


def test_golden_replay_through_the_command() -> None:
    case = CASES["liberty-3st-hold"]
    r = mocapd(
        "replay", str(G.capture_path(case)), "-c", str(GOLDEN / f"{case.name}.yaml"), "-o", "-"
    )
    assert r.returncode == 0, r.stderr
    compare(r.stdout.encode().splitlines(), GOLDEN / f"{case.name}.jsonl")
    assert "replay: 384 frames" in r.stderr  # the summary, on stderr


def test_the_summary_counts_the_steady_lanes_frames(monkeypatch: pytest.MonkeyPatch) -> None:
    """With the lane turned off, none of the frames are its own; with it (where it is built),
    some: the count a slow replay is first asked for."""
    case = CASES["liberty-3st-hold"]
    args = ("replay", str(G.capture_path(case)), "-c", str(GOLDEN / f"{case.name}.yaml"))
    monkeypatch.setenv("MOCAPD_STEADY_LANE", "off")
    r = mocapd(*args, "-o", os.devnull)
    assert r.returncode == 0, r.stderr
    assert "replay: 384 frames (0 by the steady lane)," in r.stderr
    if importlib.util.find_spec("mocapd.fastpath._lane") is not None:
        monkeypatch.delenv("MOCAPD_STEADY_LANE")
        r = mocapd(*args, "-o", os.devnull)
        assert r.returncode == 0, r.stderr
        assert "replay: 384 frames (" in r.stderr
        assert "replay: 384 frames (0 by" not in r.stderr


def test_replay_to_mqtt_when_the_config_has_a_broker_and_no_output(
    tmp_path: Path, broker: Any, subscribe: Any
) -> None:
    case = CASES["liberty-3st-hold"]
    cfg = tmp_path / "mqtt.yaml"
    cfg.write_text(case.config + f"mqtt: {{host: 127.0.0.1, port: {broker.port}}}\n")
    sub = subscribe(["mocap/golden/#"])
    r = mocapd("replay", str(G.capture_path(case)), "-c", str(cfg), "-q")
    assert r.returncode == 0, r.stderr
    want = (GOLDEN / f"{case.name}.jsonl").read_bytes().splitlines()
    deadline = time.monotonic() + 10
    while len(sub.payloads("/frames")) < len(want) and time.monotonic() < deadline:
        time.sleep(0.05)
    compare(sub.payloads("/frames"), GOLDEN / f"{case.name}.jsonl")


def test_replay_to_an_absent_broker_fails_with_exit_1(tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    case = CASES["fastrak-2st-raw"]
    cfg = tmp_path / "mqtt.yaml"
    cfg.write_text(case.config + f"mqtt: {{host: 127.0.0.1, port: {port}}}\n")
    r = mocapd("replay", str(G.capture_path(case)), "-c", str(cfg), "-q")
    assert r.returncode == 1 and "MQTT broker" in r.stderr


def final_entries(path: Path) -> dict[tuple[int, int], dict[str, Any]]:
    """(seq, station) -> entry, each frame as last published (corrections applied)."""
    out: dict[tuple[int, int], dict[str, Any]] = {}
    for line in path.read_bytes().splitlines():
        frame = json.loads(line)
        for e in frame["stations"]:
            out[frame["seq"], e["id"]] = e
    return out


@pytest.mark.parametrize("name", sorted(CASES))
def test_goldens_contain_exactly_the_faults_their_captures_were_made_with(name: str) -> None:
    """An oracle independent of the pipeline: the faults written into the bytes."""
    case = CASES[name]
    f = case.faults
    expect = {k: "dropped" for k in f.drop} | {k: "corrupt" for k in f.corrupt}
    expect |= {k: "device_error" for k in f.device_error}
    if "stale: false" not in case.config:
        expect |= {k: "stale" for k in f.stale}
    entries = final_entries(GOLDEN / f"{name}.jsonl")
    odd = {k: (e["state"], e.get("reason")) for k, e in entries.items() if e["state"] != "measured"}
    assert {k: r for k, (_, r) in odd.items()} == expect
    max_gap = 30 if "max_gap_frames: 30" in case.config else 20
    for (seq, st), reason in expect.items():
        run = sum(1 for k in range(seq - 60, seq + 60) if (k, st) in expect)
        state = entries[seq, st]["state"]
        assert state == ("lost" if run > max_gap else "filled"), (seq, st, reason, state)


def test_predict_golden_predicts_then_corrects() -> None:
    lines = (GOLDEN / "liberty-3st-predict.jsonl").read_bytes().splitlines()
    seen: dict[int, str] = {}
    for line in lines:
        frame = json.loads(line)
        states = {e["state"] for e in frame["stations"]}
        if frame.get("correction"):
            assert seen[frame["seq"]] == "frame" and "predicted" not in states
            seen[frame["seq"]] = "corrected"
        else:
            assert frame["seq"] not in seen  # every frame once, before its correction
            seen[frame["seq"]] = "frame"
    predicted = {json.loads(x)["seq"] for x in lines if b'"predicted"' in x}
    corrected = {s for s, v in seen.items() if v == "corrected"}
    assert predicted and predicted <= corrected


def test_realtime_replay_publishes_what_the_fast_one_does(tmp_path: Path) -> None:
    from dataclasses import replace

    from mocapd.drivers.capture import CaptureWriter

    case = replace(CASES["fastrak-2st-timing"], name="short", seconds=0.4)
    cfg = G.parse_config(case.config)
    chunks = G.capture_bytes(
        case, cfg.tracker.stations, cfg.tracker.driver, cfg.tracker.device_settings()
    )
    cap = tmp_path / "short.mocap"
    with CaptureWriter(cap, {"case": "short"}) as w:
        for t, data in chunks:
            w.write(t, data)
    yaml = tmp_path / "short.yaml"
    yaml.write_text(case.config)
    fast = mocapd("replay", str(cap), "-c", str(yaml), "-o", "-", "-q")
    slow = mocapd("replay", str(cap), "-c", str(yaml), "-o", "-", "-q", "--realtime")
    assert fast.returncode == slow.returncode == 0, slow.stderr
    assert fast.stdout.count("\n") == 48 and '"filled"' in fast.stdout
    assert slow.stdout == fast.stdout


def test_check_config_ok_and_errors(tmp_path: Path) -> None:
    r = mocapd("check-config", "-c", str(GOLDEN / "liberty-3st-hold.yaml"))
    assert r.returncode == 0 and "ok" in r.stdout and "liberty" in r.stdout
    bad = tmp_path / "bad.yaml"
    bad.write_text("tracker: {driver: liberty, rate_hz: 0}\n")
    r = mocapd("check-config", "-c", str(bad))
    assert r.returncode == 2 and f"{bad}: tracker.rate_hz: must be positive" in r.stderr
    missing_secret = tmp_path / "secret.yaml"
    missing_secret.write_text(
        "tracker: {driver: liberty}\nmqtt: {username: u, password_file: /nonexistent/pw}\n"
    )
    r = mocapd("check-config", "-c", str(missing_secret))
    assert r.returncode == 2 and "mqtt.password_file" in r.stderr


def test_replay_exit_codes(tmp_path: Path) -> None:
    cfg = str(GOLDEN / "liberty-3st-hold.yaml")
    r = mocapd("replay", str(tmp_path / "absent.mocap"), "-c", cfg, "-o", "-")
    assert r.returncode == 1 and "absent.mocap" in r.stderr
    r = mocapd(
        "replay",
        str(G.capture_path(CASES["liberty-3st-hold"])),
        "-c",
        str(tmp_path / "absent.yaml"),
    )
    assert r.returncode == 2 and "absent.yaml" in r.stderr
    r = mocapd("replay")
    assert r.returncode == 2  # argparse usage error


def test_plot_draws_a_png_and_marks_spans(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    import numpy as np

    from mocapd.commands.plot import spans

    out = tmp_path / "run.png"
    r = mocapd("plot", str(GOLDEN / "liberty-3st-predict.jsonl"), "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    states = np.array(["measured", "filled", "filled", "measured", "lost", "filled"])
    assert spans(states, "filled") == [(1, 3), (5, 6)]
    assert spans(states, "lost") == [(4, 5)]
    r = mocapd("plot", str(tmp_path / "none.jsonl"), "-o", str(out))
    assert r.returncode == 1


# --- Streaming replay: bounded memory, damage halfway, truncated files, progress -------------

LONG_CONFIG = (
    "tracker: {driver: liberty, rate_hz: 240, units: cm, output: [2, 4, 1],"
    " stations: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16]}\n"
    "fill: {mode: hold, max_gap_frames: 30}\n"
)


def long_capture(path: Path, seconds: float, period: int = 480, per_chunk: int = 4) -> None:
    """A 16-station LIBERTY capture, fast to write: ``period`` frames encoded once (one record
    dropped in each: a gap to fill), repeated, four frames per chunk at the nominal times."""
    from mocapd.config import parse_config
    from mocapd.drivers.base import Record
    from mocapd.drivers.capture import CaptureWriter
    from mocapd.drivers.registry import get_driver

    tracker = parse_config(LONG_CONFIG).tracker
    enc = get_driver(tracker.driver).encoder(tracker.device_settings())
    frames = [
        b"".join(
            enc.encode(Record(station=s, position=(10.0 + f / 100, j, 5.0), euler=(f / 10, 2, 3)))
            for j, s in enumerate(tracker.stations)
            if not (f == period // 3 and j == 4)
        )
        for f in range(period)
    ]
    n = int(seconds * tracker.rate_hz)
    with CaptureWriter(path, {"driver": tracker.driver}) as w:
        for f in range(0, n, per_chunk):
            last = min(n, f + per_chunk)
            w.write(f / tracker.rate_hz, b"".join(frames[k % period] for k in range(f, last)))


def replay_peak_rss(capture: Path, config: Path, *extra: str) -> tuple[int, str]:
    """(peak RSS in bytes, stderr) of ``mocapd replay`` (its own rusage, from wait4)."""
    err = capture.with_suffix(".stderr")
    with err.open("wb") as stderr:
        p = subprocess.Popen(
            [sys.executable, "-m", "mocapd", "replay", str(capture), "-c", str(config), *extra],
            stdout=subprocess.DEVNULL,
            stderr=stderr,
            cwd=REPO,
        )
        _, status, usage = os.wait4(p.pid, 0)
        p.returncode = os.waitstatus_to_exitcode(status)
    assert p.returncode == 0, err.read_text()
    return usage.ru_maxrss * 1024, err.read_text()  # ru_maxrss is in kB on Linux


def test_replay_memory_does_not_grow_with_the_capture(tmp_path: Path) -> None:
    """Peak RSS of ``mocapd replay`` on 2 and 8 minutes of 16 stations (16 and 63 MB).

    Honest: the whole-file reader this replaced peaked ~46 MB higher on the longer capture
    (144 -> 190 MB); streaming, the two differ by about 1 MB. (Below ~2 minutes the pipeline's
    own working set is still settling, so the short capture is not shorter.)"""
    cfg = tmp_path / "long.yaml"
    cfg.write_text(LONG_CONFIG)
    peaks = {}
    for seconds in (120, 480):
        cap = tmp_path / f"long-{seconds}.mocap"
        long_capture(cap, seconds)
        peaks[seconds], stderr = replay_peak_rss(cap, cfg, "-o", os.devnull, "--progress")
        assert f"replay: {seconds * 240} frames" in stderr
        # Progress is the share of the file read: increasing, at most 100 %.
        shown = [float(x.split("%")[0]) for x in stderr.split("replay: ")[1:] if "%" in x[:7]]
        assert shown == sorted(shown) and all(0 <= x <= 100 for x in shown), stderr
        assert shown or seconds < 480, stderr  # seconds of work: a line every half second
    extra_file = (tmp_path / "long-480.mocap").stat().st_size - (
        tmp_path / "long-120.mocap"
    ).stat().st_size  # 47 MB
    growth = peaks[480] - peaks[120]
    assert growth < 8 << 20, (peaks, extra_file)


def test_replay_of_a_capture_damaged_halfway_gives_the_frames_before_it_then_exit_1(
    tmp_path: Path,
) -> None:
    from mocapd.drivers.capture import CHUNK

    case = CASES["liberty-3st-hold"]
    golden = G.capture_path(case)
    blob = golden.read_bytes()
    damaged = tmp_path / "damaged.mocap"
    damaged.write_bytes(blob + CHUNK.pack(99.0, 5, 10) + b"0123456789" + blob[-500:])
    cfg = str(GOLDEN / f"{case.name}.yaml")
    r = mocapd("replay", str(damaged), "-c", cfg, "-o", "-")
    assert r.returncode == 1
    assert f"mocapd replay: {damaged}: chunk at byte {len(blob)} has kind 5, length 10" in (
        r.stderr
    )
    assert "replay: 384 frames" in r.stderr  # the summary of what was replayed
    compare(r.stdout.encode().splitlines(), GOLDEN / f"{case.name}.jsonl")


def test_replay_to_mqtt_of_a_damaged_capture_publishes_the_frames_before_it_then_exit_1(
    tmp_path: Path, broker: Any, subscribe: Any
) -> None:
    from mocapd.drivers.capture import CHUNK

    case = CASES["liberty-3st-hold"]
    blob = G.capture_path(case).read_bytes()
    damaged = tmp_path / "damaged.mocap"
    damaged.write_bytes(blob + CHUNK.pack(99.0, 0, (1 << 24) + 1))
    cfg = tmp_path / "mqtt.yaml"
    cfg.write_text(case.config + f"mqtt: {{host: 127.0.0.1, port: {broker.port}}}\n")
    sub = subscribe(["mocap/golden/#"])
    r = mocapd("replay", str(damaged), "-c", str(cfg), "-q")
    assert r.returncode == 1 and f"{damaged}: chunk at byte {len(blob)}" in r.stderr
    want = (GOLDEN / f"{case.name}.jsonl").read_bytes().splitlines()
    deadline = time.monotonic() + 10
    while len(sub.payloads("/frames")) < len(want) and time.monotonic() < deadline:
        time.sleep(0.05)
    compare(sub.payloads("/frames"), GOLDEN / f"{case.name}.jsonl")


def test_replay_of_a_truncated_capture_is_that_of_its_whole_chunks(tmp_path: Path) -> None:
    from mocapd.drivers.capture import open_capture

    case = CASES["liberty-3st-hold"]
    golden = G.capture_path(case)
    blob = golden.read_bytes()
    last = open_capture(golden, raw_rate_hz=1, raw_frame_bytes=1).chunks[-1]
    whole = tmp_path / "whole.mocap"
    whole.write_bytes(blob[: len(blob) - len(last[2]) - 13])  # without its last chunk
    cut = tmp_path / "cut.mocap"
    cut.write_bytes(blob[:-3])  # the recorder stopped inside the last chunk
    assert open_capture(cut, raw_rate_hz=1, raw_frame_bytes=1).truncated
    cfg = str(GOLDEN / f"{case.name}.yaml")
    want = mocapd("replay", str(whole), "-c", cfg, "-o", "-", "-q")
    got = mocapd("replay", str(cut), "-c", cfg, "-o", "-", "-q")
    assert want.returncode == got.returncode == 0, got.stderr
    assert got.stdout == want.stdout and got.stdout.count("\n") > 300


@pytest.mark.parametrize("name", ["liberty-3st-hold", "fastrak-2st-raw"])
def test_replay_progress_follows_the_file_and_batches_stay_bounded(
    name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from mocapd.commands import replay as cmd_replay
    from mocapd.drivers.capture import open_capture

    case = CASES[name]
    path = G.capture_path(case)
    monkeypatch.setattr(cmd_replay, "BATCH_BYTES", 2000)
    config = G.parse_config(case.config)
    run = cmd_replay.ReplayRun.open(str(path), config)
    assert run.fraction == 0.0
    fractions, dones = [], []
    for done, _ in run.batches():
        fractions.append(run.fraction)
        dones.append(done)
    assert len(dones) > 5 and dones == sorted(dones) and fractions == sorted(fractions)
    size = run.pipeline.frame_bytes
    n_chunks = len(open_capture(path, raw_rate_hz=1, raw_frame_bytes=size).chunks)
    assert dones[-1] == run.done == n_chunks and fractions[-1] == 1.0


# --- Captures as MCAP: `mocapd record` on the emulator, read by the mcap library, replayed ----


def _record_mcap(tmp_path: Path, spawn: Any, *emulator: str, frames: bool = False) -> Path:
    """``mocapd record`` of the emulated LIBERTY into an MCAP file (``--frames`` optional)."""
    from livekit import Emulator, write_config

    emu = Emulator(tmp_path, *emulator, duration=20.0)
    cfg = write_config(tmp_path / "rec.yaml", emu.link)
    out = tmp_path / "lab.mcap"
    extra = ["--frames"] if frames else []
    p = spawn("record", "-c", str(cfg), "-o", str(out), "--duration", "2.5", *extra)
    assert p.wait(30) == 0, p.stderr
    emu.close()
    return out


def test_a_recorded_mcap_capture_opens_in_the_mcap_reader_with_its_configuration(
    tmp_path: Path, spawn: Any
) -> None:
    from mcap.reader import make_reader

    out = _record_mcap(tmp_path, spawn)
    with out.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {c.topic: c.id for c in summary.channels.values()}
        assert set(topics) == {"/serial/rx", "/serial/tx", "/events"}
        counts = summary.statistics.channel_message_counts
        assert counts[topics["/serial/rx"]] > 100  # 2.5 s of reads at 240 Hz
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["mocapd.capture"]["config"] == (tmp_path / "rec.yaml").read_text()
        header = json.loads(meta["mocapd.capture"]["header"])
        assert (header["driver"], header["stations"], header["rate_hz"]) == (
            "liberty", [1, 2, 3], 240.0
        )  # fmt: skip
        rx = [(m.log_time, m.data) for _, c, m in reader.iter_messages() if c.topic == "/serial/rx"]
    times = [t for t, _ in rx]
    assert times == sorted(times)
    # Log times are wall-clock nanoseconds, so other MCAP tools show the recording's date.
    assert abs(times[0] / 1e9 - time.time()) < 120
    assert (times[-1] - times[0]) / 1e9 > 2.0


def test_replay_of_an_mcap_capture_gives_the_frames_of_the_same_bytes_in_the_old_format(
    tmp_path: Path, spawn: Any
) -> None:
    """Recorded through a port unplugged and reopened, with dropped frames to fill: the MCAP
    replay and the replay of its device chunks, markers and times written in the project's
    own format give byte-identical output through the real command."""
    from mocapd.drivers.capture import FROM_DEVICE, MARKER, SETUP_REPLY, CaptureWriter
    from mocapd.drivers.capture import open_capture as open_any

    out = _record_mcap(
        tmp_path, spawn, "--fault", "unplug=@200", "--reopen-after", "0.4",
        "--fault", "drop_frames=60",
    )  # fmt: skip
    chunks = open_any(out, raw_rate_hz=240, raw_frame_bytes=1).chunks
    assert any(k == SETUP_REPLY for _, k, _ in chunks)
    assert any(k == MARKER and d == b"reopen" for _, k, d in chunks)
    old = tmp_path / "lab.mocap"
    with CaptureWriter(old, {"driver": "liberty"}) as w:
        for t, kind, data in chunks:
            if kind in (FROM_DEVICE, MARKER):
                w.write(t, data, kind)
    cfg = str(tmp_path / "rec.yaml")
    from_mcap = mocapd("replay", str(out), "-c", cfg, "-o", "-")
    from_old = mocapd("replay", str(old), "-c", cfg, "-o", "-")
    assert from_mcap.returncode == from_old.returncode == 0, from_mcap.stderr
    assert from_mcap.stdout == from_old.stdout
    frames = [json.loads(line) for line in from_mcap.stdout.splitlines()]
    assert len(frames) > 300  # 2.5 s at 240 Hz, less the unplugged second
    states = {e["state"] for f in frames for e in f["stations"]}
    assert "filled" in states and "measured" in states
    # The set-up replies are not stream: the device's bytes decode with nothing rejected.
    assert "0 bytes rejected" in from_mcap.stderr, from_mcap.stderr


def test_the_frames_channel_is_what_a_replay_of_the_capture_publishes(
    tmp_path: Path, spawn: Any
) -> None:
    """``record --frames``: the /frames channel (read by the mcap library) equals the replay of
    the capture with the configuration it carries (no ``-c``)."""
    from mcap.reader import make_reader

    out = _record_mcap(tmp_path, spawn, "--fault", "drop_frames=60", frames=True)
    with out.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.name: s for s in summary.schemas.values()}
        assert schemas["mocapd.Frame"].encoding == "jsonschema"
        live = [m.data for _, c, m in reader.iter_messages(topics=["/frames"])]
    replayed = mocapd("replay", str(out), "-o", "-", "-q")
    assert replayed.returncode == 0, replayed.stderr
    assert len(live) > 400
    assert [json.loads(x) for x in live] == [json.loads(x) for x in replayed.stdout.splitlines()]


# --- Replay checks what it is given (a capture of another tracker, no record, a cut .gz) -----


def test_replay_refuses_a_capture_recorded_with_another_driver_naming_both(
    tmp_path: Path,
) -> None:
    case = CASES["liberty-3st-hold"]
    flock = tmp_path / "flock.yaml"
    flock.write_text("tracker: {name: golden, driver: flock, rate_hz: 100, stations: [1, 2, 3]}\n")
    capture = G.capture_path(case)
    r = mocapd("replay", str(capture), "-c", str(flock), "-o", "-")
    assert r.returncode == 2, r.stderr
    assert str(capture) in r.stderr and str(flock) in r.stderr
    assert "tracker.driver: 'liberty' in the capture, 'flock' in the configuration" in r.stderr
    assert r.stdout == ""  # nothing replayed: no line noise passed off as measured


def test_replay_refuses_a_recorded_mcap_capture_under_other_device_settings(
    tmp_path: Path, spawn: Any
) -> None:
    out = _record_mcap(tmp_path, spawn)
    other = tmp_path / "other.yaml"
    other.write_text(
        (tmp_path / "rec.yaml").read_text().replace("output: [2, 4, 8, 9, 1]", "output: [2, 4, 1]")
    )
    r = mocapd("replay", str(out), "-c", str(other), "-o", "-")
    assert r.returncode == 2, r.stderr
    assert "tracker.output: [2, 4, 8, 9, 1] in the capture, [2, 4, 1] in the configuration" in (
        r.stderr
    )
    assert str(out) in r.stderr and str(other) in r.stderr


@pytest.mark.parametrize(
    "content",
    [b"", bytes(100_000), random.Random(17).randbytes(100_000)],
    ids=["empty", "zeros", "random"],
)
def test_replay_of_a_file_without_a_valid_record_is_exit_1_saying_so(
    tmp_path: Path, content: bytes
) -> None:
    path = tmp_path / "not-a-capture.bin"
    path.write_bytes(content)
    r = mocapd("replay", str(path), "-c", str(GOLDEN / "liberty-3st-hold.yaml"), "-o", "-")
    assert r.returncode == 1, r.stderr
    assert f"mocapd replay: {path}: no valid liberty record in the {len(content)} bytes" in (
        r.stderr
    )
    assert r.stdout == ""


def test_replay_of_a_truncated_gz_gives_the_frames_before_the_cut_then_the_error(
    tmp_path: Path,
) -> None:
    """A recorder killed mid-write leaves a gzip stream without its end: the frames of the
    bytes before the cut come out (those of replaying exactly those bytes), then exit 1."""
    case = CASES["liberty-3st-hold"]
    blob = G.capture_path(case).read_bytes()
    packed = gzip.compress(blob)
    cut = tmp_path / "cut.mocap.gz"
    cut.write_bytes(packed[: len(packed) * 2 // 3])
    kept = zlib.decompressobj(31).decompress(cut.read_bytes())
    assert 0 < len(kept) < len(blob)
    plain = tmp_path / "kept.mocap"
    plain.write_bytes(kept)  # the same bytes, uncompressed: a capture cut inside a chunk
    cfg = str(GOLDEN / f"{case.name}.yaml")
    want = mocapd("replay", str(plain), "-c", cfg, "-o", "-", "-q")
    got = mocapd("replay", str(cut), "-c", cfg, "-o", "-", "-q")
    assert want.returncode == 0, want.stderr
    assert got.returncode == 1
    assert f"mocapd replay: {cut}: compressed file ended before the end-of-stream" in got.stderr
    assert got.stdout == want.stdout and got.stdout.count("\n") > 100


def test_replay_without_a_configuration_of_a_capture_that_carries_none_is_exit_2(
    tmp_path: Path,
) -> None:
    r = mocapd("replay", str(G.capture_path(CASES["liberty-3st-hold"])), "-o", "-")
    assert r.returncode == 2
    assert "carries no configuration: give one with -c CONFIG" in r.stderr


def test_a_recorder_killed_mid_write_leaves_a_capture_that_replays(
    tmp_path: Path, spawn: Any
) -> None:
    """SIGKILL: no footer, no index, the chunk being filled lost; every chunk written before
    the kill replays (exit 0), and the reader says the file was cut."""
    import signal

    from livekit import Emulator, wait_for, write_config

    from mocapd.drivers.capture import FROM_DEVICE, CaptureError, open_capture

    emu = Emulator(tmp_path, duration=60.0)
    cfg = write_config(tmp_path / "rec.yaml", emu.link)
    out = tmp_path / "killed.mcap"
    p = spawn("record", "-c", str(cfg), "-o", str(out), "--duration", "50")

    def reads() -> int:
        if not out.exists():
            return 0
        try:
            cap = open_capture(out, raw_rate_hz=240, raw_frame_bytes=1)
        except CaptureError:  # the metadata not yet on disk
            return 0
        return sum(1 for _, k, _ in cap.chunks if k == FROM_DEVICE)

    wait_for(lambda: reads() > 240, 40, "a second of stream on disk")
    p.signal(signal.SIGKILL)
    p.wait()
    emu.close()
    cap = open_capture(out, raw_rate_hz=240, raw_frame_bytes=1)
    assert cap.truncated
    r = mocapd("replay", str(out), "-o", "-")
    assert r.returncode == 0, r.stderr
    seqs = [json.loads(line)["seq"] for line in r.stdout.splitlines()]
    assert len(seqs) > 200 and seqs == list(range(seqs[0], seqs[0] + len(seqs)))
