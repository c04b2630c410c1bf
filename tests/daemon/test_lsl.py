"""The Lab Streaming Layer outlet: the clock mapping, the samples, and a real pylsl inlet.

The live tests run ``mocapd run`` (the emulator on a pty) and ``mocapd replay --realtime``
with ``lsl: {}`` and read the stream with a pylsl inlet, all inside a private network
namespace (``lsl_netns.py``), so LSL's discovery never leaves the test. They check what the
inlet got against the frames the same process wrote as JSON lines, against the faults the
emulator says it injected, and against the metadata written out here from the XDF
conventions; they skip, saying why, where pylsl is missing or namespaces are not permitted.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from livekit import Emulator, dropped_entries, mocapd_cmd, write_config
from lsl_netns import EMULATOR_S

from mocapd.config import parse_config
from mocapd.emulator.motion import generated_arm
from mocapd.live.clockmap import MAX_SLEW, DeviceClock
from mocapd.live.jsonl import read_frames
from mocapd.pipeline.wire import Frame

HERE = Path(__file__).resolve().parent
STATE = {"measured": 0, "filled": 1, "predicted": 2, "lost": 3}


# --- the clock mapping, on a simulated device and host -----------------------------------------


def simulate(
    n: int,
    *,
    rate: float = 240.0,
    drift: float = 80e-6,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A device at ``rate`` whose clock runs ``drift`` fast, read by a host: (device times,
    true host times of the measurements, arrival times). Delays: 0.3 ms of transfer, an
    exponential tail of 0.5 ms, and every 50th frame held 150 ms (a gap being filled)."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    device = 12.345 + k / rate
    truth = 1000.0 + (device - device[0]) * (1 + drift)
    delay = 3e-4 + rng.exponential(5e-4, n)
    delay[::50] += 0.15
    return device, truth, truth + delay


def mapped(
    clock: DeviceClock, device: np.ndarray, arrived: np.ndarray, warmup: int = 60
) -> np.ndarray:
    """Mapped times of frames observed one by one, the first ``warmup`` observed before any
    is mapped (as the outlet does: ``lsl.WARMUP_S``)."""
    out = np.empty_like(device)
    for d, a in zip(device[:warmup], arrived[:warmup], strict=True):
        clock.observe(float(d), float(a))
    for i in range(warmup):
        out[i] = clock.map(float(device[i]))
    for i in range(warmup, len(device)):
        clock.observe(float(device[i]), float(arrived[i]))
        out[i] = clock.map(float(device[i]))
    return out


def test_clock_follows_the_lower_envelope_and_the_drift() -> None:
    device, truth, arrived = simulate(240 * 120)
    clock = DeviceClock()
    t = mapped(clock, device, arrived)
    # The first frame was held 150 ms: the mapping starts from the least delay of the first 60.
    err = t - truth
    assert np.all(err[:240] < 3e-4 + 1e-4)
    # Then it sits on the least delay (0.3 ms), to the noise of the drift fit (us):
    # held frames do not pull it up.
    settled = err[240 * 20 :]
    assert np.all(np.abs(settled - 3e-4) < 2e-5)
    assert abs(clock.drift - 80e-6) < 5e-6
    # Differences are the device's, stretched by the drift, within 20 us.
    step = np.diff(t) - np.diff(device) * (1 + 80e-6)
    assert np.max(np.abs(step)) < 2e-5
    assert np.max(step) <= (MAX_SLEW + 1e-5) / 240.0  # turning up: the slew, and the fit


def test_clock_starts_again_after_a_device_restart() -> None:
    device, truth, arrived = simulate(240 * 10)
    clock = DeviceClock()
    mapped(clock, device, arrived)
    # The device restarts: its clock begins at 0 again, 2 s of host time later.
    device2 = device - device[0]
    truth2 = truth[-1] + 2.0 + device2
    t2 = mapped(clock, device2, truth2 + 3e-4)
    assert clock.restarts == 1
    assert np.all(np.abs(t2 - truth2) < 1e-3)
    # Its clock jumps 5 s ahead: frames seem to arrive before they were measured.
    device3 = device2[-1] + 5.0 + np.arange(1, 2401) / 240.0
    truth3 = truth2[-1] + np.arange(1, 2401) / 240.0
    t3 = mapped(clock, device3, truth3 + 3e-4, warmup=0)
    assert clock.restarts == 2
    assert np.all(np.abs(t3 - truth3) < 1e-3)


def test_clock_is_not_moved_by_a_stall() -> None:
    device, truth, arrived = simulate(240 * 20, drift=0.0)
    arrived[2400:2640] = arrived[2640] + 1.5  # a second of frames held up 1.5 s, then a burst
    clock = DeviceClock()
    t = mapped(clock, device, arrived)
    assert clock.restarts == 0
    assert np.all(np.abs(t[240 * 5 :] - truth[240 * 5 :] - 3e-4) < 5e-5)


# --- samples and metadata, from payloads written here after docs/wire-format.md ----------------


def _payload(seq: int, time: float, entries: str, correction: bool = False) -> bytes:
    corr = ',"correction":true' if correction else ""
    return f'{{"v":1,"seq":{seq},"time":{time:.6f}{corr},"stations":[{entries}]}}'.encode()


MEASURED = '{"id":1,"state":"measured","pos":[12.3456,-3.5,0.0001],"euler":[1.0,2.0,3.0],"quat":[0.9,0.1,-0.3,0.2]}'  # noqa: E501
FILLED = '{"id":2,"state":"filled","reason":"dropped","pos":[1.0,2.0,3.0],"euler":[0.0,0.0,0.0],"quat":[1.0,0.0,0.0,0.0]}'  # noqa: E501
LOST = '{"id":2,"state":"lost","reason":"dropped"}'


def config_text(extra: str = "lsl: {}\n") -> str:
    return (
        "tracker: {name: lab1, driver: liberty, rate_hz: 240, units: mm, stations: [1, 2]}\n"
        "skeleton: {2: 1}\n" + extra
    )


def test_config_section_defaults_and_errors() -> None:
    c = parse_config(config_text())
    assert c.lsl is not None
    assert (c.lsl.name, c.lsl.type) == ("lab1", "Mocap")
    assert c.lsl.source_id == f"mocapd-lab1@{socket.gethostname()}"
    c = parse_config(config_text("lsl: {name: arm, type: MoCap, source_id: lab-pc-1}\n"))
    assert c.lsl is not None and (c.lsl.name, c.lsl.type, c.lsl.source_id) == (
        "arm",
        "MoCap",
        "lab-pc-1",
    )
    assert parse_config(config_text("")).lsl is None
    with pytest.raises(ValueError, match=r"lsl\.rate: unknown key"):
        parse_config(config_text("lsl: {rate: 240}\n"))
    with pytest.raises(ValueError, match=r"lsl\.name: must not be empty"):
        parse_config(config_text("lsl: {name: ''}\n"))


def test_samples_and_metadata() -> None:
    pytest.importorskip("pylsl", reason="pylsl is not installed (pip install 'mocapd[lsl]')")
    # A StreamInfo and the rows only: an outlet outside the test's own network namespace
    # would answer discovery on the machine's networks.
    from mocapd.live.lsl import SampleBuilder, StreamLayout, is_correction

    layout = StreamLayout.from_config(parse_config(config_text("lsl: {source_id: unit}\n")))
    info = ET.fromstring(layout.stream_info().as_xml())
    assert info.findtext("channel_count") == "17"
    assert float(info.findtext("nominal_srate") or 0) == 240.0
    assert info.findtext("channel_format") == "double64"
    assert info.findtext("source_id") == "unit"
    chans = [
        (c.findtext("label"), c.findtext("object"), c.findtext("type"), c.findtext("unit"))
        for c in info.iterfind("desc/channels/channel")
    ]
    expected = []
    for s in ("S1", "S2"):
        expected += [(f"{s}_{a}", s, f"Position{a}", "millimeters") for a in "XYZ"]
        expected += [
            (f"{s}_Q{q}", s, f"Orientation{o}", "normalized")
            for q, o in zip("WXYZ", "ABCD", strict=True)
        ]
        expected.append((f"{s}_State", s, "State", "code"))
    expected.append(("Frame", None, "FrameNumber", "count"))
    assert chans == expected
    objects = {
        o.findtext("label"): o.findtext("parent")
        for o in info.iterfind("desc/setup/objects/object")
    }
    assert objects == {"S1": None, "S2": "S1"}
    states = {s.findtext("label"): s.findtext("code") for s in info.iterfind("desc/states/state")}
    assert states == {"measured": "0", "filled": "1", "predicted": "2", "lost": "3"}
    assert info.findtext("desc/acquisition/manufacturer") == "Polhemus"

    payloads = [
        _payload(7, 1.5, MEASURED + "," + FILLED),
        _payload(8, 1.504, MEASURED + "," + LOST),
    ]
    builder = SampleBuilder((1, 2))
    parsed = [builder.parse(p) for p in payloads]
    assert [p[0] for p in parsed if p is not None] == [1.5, 1.504]
    rows = builder.rows([p[1] for p in parsed if p is not None])
    assert rows[0].tolist() == [
        12.3456, -3.5, 0.0001, 0.9, 0.1, -0.3, 0.2, 0,
        1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0, 1, 7,
    ]  # fmt: skip
    assert rows[1, :8].tolist() == rows[0, :8].tolist()
    assert np.isnan(rows[1, 8:15]).all() and rows[1, 15] == 3 and rows[1, 16] == 8
    assert SampleBuilder((1, 3)).parse(payloads[0]) is None
    assert builder.parse(b'{"v":1,"seq":3}') is None
    assert [is_correction(p) for p in payloads] == [False, False]
    assert is_correction(_payload(7, 1.5, MEASURED + "," + FILLED, correction=True))


def test_run_without_pylsl_is_a_configuration_error(tmp_path: Path) -> None:
    # pylsl made unimportable in the child: the command a user without the extra runs.
    config = tmp_path / "lab.yaml"
    config.write_text(config_text().replace("rate_hz: 240", "port: /dev/null, rate_hz: 240"))
    code = (
        "import sys; sys.modules['pylsl'] = None; from mocapd.cli import main; "
        f"sys.exit(main(['run', '-c', {str(config)!r}]))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert f"{config}: lsl: the lsl section needs pylsl" in done.stderr
    assert "pip install 'mocapd[lsl]'" in done.stderr


# --- a real inlet, in a network namespace of its own --------------------------------------------


def _namespace_or_skip() -> None:
    pytest.importorskip("pylsl", reason="pylsl is not installed (pip install 'mocapd[lsl]')")
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        pytest.skip("needs unshare (util-linux) and ip (iproute2) for a private network")
    probe = subprocess.run(
        ["unshare", "-n", "ip", "link", "set", "lo", "up"], capture_output=True, text=True
    )
    if probe.returncode != 0:
        pytest.skip(
            "cannot make a private network namespace (unshare -n needs root or "
            f"CAP_SYS_ADMIN): {probe.stderr.strip()}"
        )


def run_in_namespace(mode: str, workdir: Path, *args: str) -> dict[str, Any]:
    """``lsl_netns.py`` under ``unshare -n`` with multicast on loopback; what it saved."""
    setup = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo"
    cmd = [
        "unshare", "-n", "sh", "-c", f'{setup} && exec "$0" "$@"',
        sys.executable, str(HERE / "lsl_netns.py"), mode, str(workdir), *args,
    ]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=150)
    stderr = (workdir / "mocapd.stderr").read_text() if (workdir / "mocapd.stderr").exists() else ""
    assert done.returncode == 0, f"{done.stderr[-3000:]}\nmocapd:\n{stderr[-3000:]}"
    assert (workdir / "mocapd.rc").read_text() == "0", stderr
    saved = dict(np.load(workdir / "lsl.npz"))
    saved["info"] = ET.fromstring((workdir / "lsl_info.xml").read_text())
    saved["frames"] = list(read_frames(workdir / "out.jsonl"))
    return saved


def check_stream(saved: dict[str, Any], name: str) -> list[Frame]:
    """What every live test asks of the stream; returns the JSONL frames as first published
    (the stream's: each once, in order; corrections are not sent)."""
    assert str(saved["resolved_type"]) == "Mocap"
    info = saved["info"]
    assert info.findtext("name") == name
    assert info.findtext("source_id") == f"mocapd-{name}@{socket.gethostname()}"
    assert float(info.findtext("nominal_srate") or 0) == 240.0
    labels = [c.findtext("label") for c in info.iterfind("desc/channels/channel")]
    assert labels[:8] == ["S1_X", "S1_Y", "S1_Z", "S1_QW", "S1_QX", "S1_QY", "S1_QZ", "S1_State"]
    assert len(labels) == int(info.findtext("channel_count") or 0) == 3 * 8 + 1
    objects = info.iterfind("desc/setup/objects/object")
    parents = {o.findtext("label"): o.findtext("parent") for o in objects}
    assert parents == {"S1": None, "S2": "S1", "S3": "S2"}

    frames = [f for f in saved["frames"] if not f.correction]
    samples, stamps = saved["samples"], saved["stamps"]
    assert samples.shape == (len(frames), 25), "every frame, once"
    assert samples[:, -1].tolist() == [f.seq for f in frames], "in order"
    for row, f in zip(samples, frames, strict=True):
        for j, e in enumerate(f.stations):
            got = row[8 * j : 8 * j + 8]
            assert got[7] == STATE[e.state], (f.seq, e.id)
            if e.state == "lost":
                assert np.isnan(got[:7]).all()
            else:  # the published decimals, exactly: both read the same text
                assert tuple(got[:3]) == e.pos and tuple(got[3:7]) == e.quat, (f.seq, e.id)
    device = np.array([f.time for f in frames])
    assert np.max(np.abs(np.diff(stamps) - np.diff(device))) < 1e-4
    assert np.all(stamps <= saved["pulled"]), "a time stamp from the future"
    return frames


def run_config(tmp_path: Path, mode: str = "hold") -> None:
    """The daemon's configuration for ``lsl_netns.py run``: its port is the relay's
    (``lsl_netns.Gate``), and no silence timeout fires while the relay holds ``C``."""
    config = write_config(tmp_path / "mocapd.yaml", "@PORT@", mode=mode)
    text = config.read_text().replace("silence_timeout_s: 0.5", "silence_timeout_s: 30")
    config.write_text(text + "lsl: {}\n")


def test_run_feeds_an_inlet(tmp_path: Path) -> None:
    _namespace_or_skip()
    run_config(tmp_path)
    faults = ["--fault", "drop_frames=100-104", "--fault", "drop_frames=300-339",
              "--fault", "drop_records=500-502:2"]  # fmt: skip
    saved = run_in_namespace("run", tmp_path, *faults)
    frames = check_stream(saved, "e2e")
    # Against what the emulator says it did: exactly the dropped entries are not measured;
    # the short gaps are filled, the 40-frame one (over max_gap_frames 30) is lost.
    log = [json.loads(line) for line in (tmp_path / "faults.jsonl").read_text().splitlines()]
    states = {
        (f.seq, e.id): int(saved["samples"][i, 8 * j + 7])
        for i, f in enumerate(frames)
        for j, e in enumerate(f.stations)
    }
    assert {k for k, v in states.items() if v != STATE["measured"]} == dropped_entries(log)
    assert sum(v == STATE["lost"] for v in states.values()) == 40 * 3
    assert sum(v == STATE["filled"] for v in states.values()) == 5 * 3 + 3
    # And the measured positions are the motion the emulator played: its float32 values
    # (what the device sends), to the published 4 decimals.
    offsets = {f["motion_frame"] - f["device_frame"] for f in log if "device_frame" in f}
    assert len(offsets) == 1
    offset = offsets.pop()
    motion = generated_arm(seconds=EMULATOR_S + 1.0, rate_hz=240.0, n_stations=3, seed=3)
    played = motion.positions.astype(np.float32).astype(np.float64)
    samples = saved["samples"]
    for i, f in enumerate(frames):
        for j in range(3):
            if samples[i, 8 * j + 7] == STATE["measured"]:
                want = np.round(played[f.seq + offset, j] * 1e4) / 1e4
                assert np.array_equal(samples[i, 8 * j : 8 * j + 3], want), (f.seq, j + 1)


def test_predict_mode_sends_each_frame_as_first_published(tmp_path: Path) -> None:
    _namespace_or_skip()
    run_config(tmp_path, mode="predict")
    saved = run_in_namespace("run", tmp_path, "--fault", "drop_frames=100-104")
    frames = check_stream(saved, "e2e")
    log = [json.loads(line) for line in (tmp_path / "faults.jsonl").read_text().splitlines()]
    dropped = dropped_entries(log)
    assert len(dropped) == 5 * 3
    states = saved["samples"][:, 7::8]
    seqs = [f.seq for f in frames]
    for seq, station in dropped:  # out as predicted; their fill came later, as a correction
        assert states[seqs.index(seq), station - 1] == STATE["predicted"]
    corrected = {
        (f.seq, e.id) for f in saved["frames"] if f.correction for e in f.stations
        if e.state == "filled"
    }  # fmt: skip
    assert corrected == dropped


def test_replay_realtime_feeds_an_inlet(tmp_path: Path) -> None:
    _namespace_or_skip()
    config = write_config(tmp_path / "mocapd.yaml", tmp_path / "tracker", name="replayed")
    with config.open("a") as f:
        f.write("lsl: {}\n")
    emu = Emulator(tmp_path, "--fault", "drop_frames=200-209", duration=30.0)
    try:
        rec = subprocess.run(
            mocapd_cmd(
                "record", "-c", str(config), "-o", str(tmp_path / "capture.mocap"),
                "--duration", "3",
            ),
            capture_output=True, text=True, timeout=60,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
    finally:
        emu.close()
    assert rec.returncode == 0, rec.stderr
    saved = run_in_namespace("replay", tmp_path)
    frames = check_stream(saved, "replayed")
    states = saved["samples"][:, 7::8][:, :3]
    assert (states == STATE["filled"]).sum() == 10 * 3 and len(frames) > 600
    # As fast as it goes, a replay has no times for a stream: no outlet, and it says so.
    fast = subprocess.run(
        mocapd_cmd("replay", str(tmp_path / "capture.mocap"), "-c", str(config), "-o", "-"),
        capture_output=True, timeout=60,
    )  # fmt: skip
    assert fast.returncode == 0, fast.stderr
    assert b"lsl: fed only with --realtime; not used" in fast.stderr
    assert fast.stdout == (tmp_path / "out.jsonl").read_bytes()
