"""``mocapd run`` end to end: the emulator on a real pty, the daemon as a subprocess reading it
through pyserial, our own Mosquitto, a paho subscriber.

The emulator's fault log says exactly which records it did not send; the checks are that the
daemon publishes every frame once and in order, marks exactly those entries (``filled``, or
``lost`` past ``max_gap_frames``), that every measured entry is what the device was told to send
and every fill is near the true motion (the seeded motion the emulator plays, not the product's
own interpolator: ``livekit.MotionTruth``, ``tests/truth.py``).
"""

from __future__ import annotations

import json
import signal
from collections.abc import Callable
from pathlib import Path

from livekit import (
    Broker,
    Emulator,
    MotionTruth,
    Proc,
    Subscriber,
    dropped_entries,
    frames_of,
    gap_runs,
    wait_for,
    write_config,
)

from mocapd.fastpath import stream
from mocapd.pipeline.wire import decode

MAX_GAP = 30
FILL_CM = 0.01
FILL_DEG = 0.05
"""Fills of these 1-5 frame gaps of the smooth seeded motion at 240 Hz are measured within
5e-5 cm and 2e-4 degrees of the truth, whatever look-ahead a loaded machine leaves the daemon;
the bound is two hundred times that and still catches a fill of the wrong frames or station."""
CORRECTION_CM = 0.05
CORRECTION_DEG = 0.25
"""Predict mode's fills (its corrections) are made as soon as the gap's look-ahead came, with
whatever else of the window is still predicted at that moment: on a loaded machine frames
that came late are, so the gap the interpolator sees is longer. Measured up to 0.011 cm and
0.044 degrees that way; the frame next to the right one is about 0.17 cm away."""
PREDICT_CM = 2.0
PREDICT_DEG = 5.0
"""Predictions of the dropped entries (up to 6 frames ahead here) are measured within 0.23 cm
and 2.2 degrees. (Frames a loaded machine delivers late are predicted too, for however long the
delay was: those are only checked to be corrected by their measurement.)"""

# Frame indices since streaming started; the daemon sees device frame counts (index + offset).
HOLD_FAULTS = (
    "--fault", "drop_frames=150-152,420",
    "--fault", "drop_records=250:2", "--fault", "drop_records=300-304:3",
    "--fault", "drop_records=500:1",
    "--fault", "drop_frames=600-639",  # 40 > max_gap_frames: lost, never filled in part
)  # fmt: skip


def _run_until(
    spawn: Callable[..., Proc], cfg: Path, sub: Subscriber, last_seq: Callable[[], int | None]
) -> Proc:
    daemon = spawn("run", "-c", str(cfg))
    wait_for(lambda: sub.payloads("/status")[-1:] == [b"online"], 20, "status online")

    def done() -> bool:
        target = last_seq()
        last = sub.payloads("/frames")[-1:]
        return target is not None and bool(last) and decode(last[0]).seq >= target

    wait_for(done, 30, "the frames after the last fault")
    return daemon


def test_hold_mode_end_to_end(
    tmp_path: Path, broker: Broker, subscribe: Callable[..., Subscriber],
    spawn: Callable[..., Proc],
) -> None:  # fmt: skip
    sub = subscribe(["mocap/e2e/#"])
    emu = Emulator(tmp_path, *HOLD_FAULTS)
    cfg = write_config(tmp_path / "run.yaml", emu.link, broker_port=broker.port)

    def last_fault_seq() -> int | None:
        faults = [f for f in emu.faults() if f["fault"] == "drop_frame"]
        return max(f["device_frame"] for f in faults) + 40 if len(faults) == 44 else None

    daemon = _run_until(spawn, cfg, sub, last_fault_seq)
    daemon.signal(signal.SIGTERM)
    assert daemon.wait() == 0, daemon.stderr
    wait_for(lambda: sub.payloads("/status")[-1:] == [b"offline"], 10, "status offline")
    emu.close()

    frames = frames_of(sub)
    assert not any(f.correction for f in frames), "hold mode never sends corrections"
    seqs = [f.seq for f in frames]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "not every seq once, in order"

    dropped = dropped_entries(emu.faults())
    marked = {(f.seq, e.id): e for f in frames for e in f.stations if e.state != "measured"}
    in_range = {k for k in dropped if seqs[0] <= k[0] <= seqs[-1]}
    assert set(marked) == in_range, "the daemon marked other entries than those dropped"
    assert {e.reason for e in marked.values()} == {"dropped"}
    long_runs = [r for r in gap_runs(in_range) if len(r) > MAX_GAP]
    lost = {k for k, e in marked.items() if e.state == "lost"}
    assert lost == {k for r in long_runs for k in r} and len(long_runs) == 3
    assert all(e.pos is None and e.euler is None for k, e in marked.items() if k in lost)

    motion = MotionTruth(emu)
    filled = {k: e for k, e in marked.items() if e.state == "filled"}
    assert set(filled) == set(in_range) - lost
    for (seq, _), entry in filled.items():
        motion.assert_near(seq, entry, FILL_CM, FILL_DEG)
    for f in frames:
        for e in f.stations:
            if e.state == "measured":
                motion.assert_sent(f.seq, e)

    status = sub.payloads("/status")
    assert status[0] == b"online" and status[-1] == b"offline"
    # The counters of the last statistics (sent at the stop, after the last frame) are those
    # of the fault log: what the emulator did not send, and what became of it.
    pipeline = json.loads(sub.payloads("/stats")[-1])["pipeline"]
    n_lost = sum(len(r) for r in long_runs)
    want = {
        "frames": len(seqs),
        "records": len(seqs) * 3 - len(in_range),
        "dropped": len(in_range),
        "corrupt": 0,
        "stale": 0,
        "lost": n_lost,
        "filled": len(in_range) - n_lost,
        "predicted": 0,
        "corrections": 0,
    }
    assert {k: pipeline[k] for k in want} == want, pipeline
    # Where it is built, the reader thread (stream.py) took the steady frames of this run.
    reader = json.loads(sub.payloads("/stats")[-1])["reader_thread"]
    if stream.wanted():
        assert reader["frames"] > len(frames) / 2, reader
    else:
        assert reader is None


def test_last_will_on_kill(
    tmp_path: Path, broker: Broker, subscribe: Callable[..., Subscriber],
    spawn: Callable[..., Proc],
) -> None:  # fmt: skip
    sub = subscribe(["mocap/e2e/status", "mocap/e2e/frames"])
    emu = Emulator(tmp_path)
    cfg = write_config(tmp_path / "run.yaml", emu.link, broker_port=broker.port,
                       extra_mqtt="  keepalive: 1\n")  # fmt: skip
    daemon = spawn("run", "-c", str(cfg))
    wait_for(lambda: len(sub.payloads("/frames")) > 100, 20, "frames")
    daemon.signal(signal.SIGKILL)
    assert daemon.wait() == -signal.SIGKILL
    # No DISCONNECT was sent: the broker publishes the Will when the socket closes.
    wait_for(lambda: sub.payloads("/status")[-1:] == [b"offline"], 10, "the Last Will")
    emu.close()


def _retained_status(
    subscribe: Callable[..., Subscriber], topic: str = "status"
) -> list[tuple[bytes, bool]]:
    """What a subscriber that connects now gets on a topic: (payload, retain flag)."""
    late = subscribe([f"mocap/e2e/{topic}"])
    wait_for(lambda: bool(late.on(f"/{topic}")), 10, f"the retained {topic}")
    return [(m.payload, m.retain) for m in late.on(f"/{topic}")]


def test_status_and_last_will_are_retained_for_subscribers_that_come_later(
    tmp_path: Path, broker: Broker, subscribe: Callable[..., Subscriber],
    spawn: Callable[..., Proc],
) -> None:  # fmt: skip
    # A dashboard started after the daemon must still learn that it is online, and one
    # started after the daemon died, that it is offline: both only if the broker retains them.
    watch = subscribe(["mocap/e2e/status", "mocap/e2e/frames"])
    emu = Emulator(tmp_path)
    cfg = write_config(tmp_path / "run.yaml", emu.link, broker_port=broker.port,
                       extra_mqtt="  keepalive: 1\n")  # fmt: skip
    daemon = spawn("run", "-c", str(cfg))
    wait_for(lambda: len(watch.payloads("/frames")) > 10, 20, "frames")
    assert _retained_status(subscribe) == [(b"online", True)]
    [(device, retained)] = _retained_status(subscribe, "device")
    assert retained and json.loads(device)["state"] == "streaming"
    daemon.signal(signal.SIGKILL)
    assert daemon.wait() == -signal.SIGKILL
    wait_for(lambda: watch.payloads("/status")[-1:] == [b"offline"], 10, "the Last Will")
    assert _retained_status(subscribe) == [(b"offline", True)]
    # Started again and stopped cleanly: online retained again, then its own offline.
    daemon = spawn("run", "-c", str(cfg))
    wait_for(lambda: watch.payloads("/status")[-1:] == [b"online"], 20, "online again")
    assert _retained_status(subscribe) == [(b"online", True)]
    daemon.signal(signal.SIGTERM)
    assert daemon.wait() == 0, daemon.stderr
    assert _retained_status(subscribe) == [(b"offline", True)]
    emu.close()


def test_predict_mode_predicts_then_corrects(
    tmp_path: Path, broker: Broker, subscribe: Callable[..., Subscriber],
    spawn: Callable[..., Proc],
) -> None:  # fmt: skip
    sub = subscribe(["mocap/e2e/#"])
    emu = Emulator(tmp_path, "--fault", "drop_frames=150-152", "--fault",
                   "drop_records=300-305:3")  # fmt: skip
    cfg = write_config(tmp_path / "run.yaml", emu.link, broker_port=broker.port, mode="predict")

    def after_faults() -> int | None:
        faults = [f for f in emu.faults() if f["fault"] == "drop_record"]
        return max(f["device_frame"] for f in faults) + 20 if len(faults) >= 6 else None

    daemon = _run_until(spawn, cfg, sub, after_faults)
    daemon.signal(signal.SIGTERM)
    assert daemon.wait() == 0, daemon.stderr
    emu.close()

    messages = frames_of(sub)
    frames = [m for m in messages if not m.correction]
    seqs = [f.seq for f in frames]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "frames not each once, in order"
    dropped = {k for k in dropped_entries(emu.faults()) if seqs[0] <= k[0] <= seqs[-1]}
    predicted = {(f.seq, e.id) for f in frames for e in f.stations if e.state != "measured"}
    # Every dropped entry went out predicted. On a loaded machine a frame may also be late
    # enough to be predicted: it then comes back as a correction with what was measured.
    assert dropped <= predicted
    assert {e.state for f in frames for e in f.stations if e.state != "measured"} == {"predicted"}
    late = predicted - dropped
    for seq, station in late:
        corr = [e for m in messages if m.correction and m.seq == seq for e in m.stations]
        assert [e.state for e in corr if e.id == station] == ["measured"], (seq, station)
    position = {(m.seq, m.correction): i for i, m in enumerate(messages)}
    for run in gap_runs(dropped):
        after = run[-1][0] + 1  # the first measured frame of that station after the gap
        for seq, station in run:
            corr = [m for m in messages if m.correction and m.seq == seq]
            assert len(corr) == 1, f"not one correction for seq {seq}"
            entry = next(e for e in corr[0].stations if e.id == station)
            assert entry.state == "filled" and entry.reason == "dropped"
            # No frame waited for the fill: the frame after the gap went out before it.
            assert position[(seq, False)] < position[(after, False)] < position[(seq, True)]
    # Predictions and their corrections against the true motion, as in hold mode.
    motion = MotionTruth(emu)
    corrections = {
        (m.seq, e.id): e for m in messages if m.correction for e in m.stations
        if e.state == "filled"
    }  # fmt: skip
    assert set(corrections) == dropped
    for (seq, _), entry in corrections.items():
        motion.assert_near(seq, entry, CORRECTION_CM, CORRECTION_DEG)
    for m in messages:
        for e in m.stations:
            if e.state == "predicted" and (m.seq, e.id) in dropped:
                motion.assert_near(m.seq, e, PREDICT_CM, PREDICT_DEG)
            elif e.state == "measured":
                motion.assert_sent(m.seq, e)
