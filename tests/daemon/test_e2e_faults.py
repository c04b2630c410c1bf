"""``mocapd run`` under faults: broker outage, unplugged port, line noise, bad input, mute device.

All with the real parts (emulator subprocess on a pty, Mosquitto of our own, the daemon as a
subprocess); each streams a few seconds.
"""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Callable
from pathlib import Path

from livekit import (
    Broker,
    Emulator,
    Proc,
    Subscriber,
    bare_pty,
    frames_of,
    wait_for,
    write_config,
)

from mocapd.live.mqtt_sink import IN_FLIGHT


def _last_stats(sub: Subscriber) -> dict[str, object]:
    stats = sub.payloads("/stats")
    assert stats, "no stats message"
    result: dict[str, object] = json.loads(stats[-1])
    return result


def test_broker_restart_while_streaming(
    tmp_path: Path, broker: Broker, subscribe: Callable[..., Subscriber],
    spawn: Callable[..., Proc],
) -> None:  # fmt: skip
    # QoS 1 and a persistent subscriber: the broker keeps the subscriber's session over its
    # restart, so what the daemon delivers arrives, and what is missing is what it dropped.
    sub = subscribe(["mocap/e2e/#"], qos=1, client_id="e2e-outage")
    emu = Emulator(tmp_path)
    cfg = write_config(tmp_path / "run.yaml", emu.link, broker_port=broker.port,
                       extra_mqtt="  qos: 1\n  queue_size: 100\n")  # fmt: skip
    daemon = spawn("run", "-c", str(cfg))
    wait_for(lambda: len(sub.payloads("/frames")) > 200, 20, "frames before the outage")
    broker.stop(signal.SIGTERM)
    # Once the daemon has noticed the outage, 360 frames at 240 Hz: more than the queue holds.
    wait_for(lambda: "unreachable" in daemon.stderr, 20, "the daemon to notice the outage")
    time.sleep(1.5)
    broker.start()
    wait_for(lambda: sub.payloads("/status").count(b"online") >= 2, 20, "online again")
    n = len(frames_of(sub))
    wait_for(lambda: len(frames_of(sub)) > n + 200, 20, "frames after the outage")
    daemon.signal(signal.SIGTERM)
    assert daemon.wait() == 0, daemon.stderr
    wait_for(lambda: sub.payloads("/status")[-1:] == [b"offline"], 10, "status offline")
    emu.close()

    seqs = list(dict.fromkeys(f.seq for f in frames_of(sub)))  # QoS 1: first arrival counts
    assert seqs == sorted(seqs), "frames out of order"
    missing = sorted(set(range(seqs[0], seqs[-1] + 1)) - set(seqs))
    stats = _last_stats(sub)
    sinks = stats["sinks"]
    assert isinstance(sinks, dict)
    mqtt = sinks["mqtt"]
    # Exact, up to the frames in flight when the broker went away (sent again; they may
    # have reached the broker before it died and still be counted as dropped).
    assert mqtt["queue_dropped"] - mqtt["unconfirmed"] <= len(missing) <= mqtt["queue_dropped"]
    assert mqtt["unconfirmed"] <= IN_FLIGHT and len(missing) > 0
    # Drop-oldest: one run of consecutive frames, from the outage; reading never paused, so
    # the frames queued during the outage (the newest 100) came after it.
    assert missing == list(range(missing[0], missing[0] + len(missing)))
    assert missing[-1] + 1 in seqs
    assert mqtt["connects"] == 2
    # The operator reads one line when the broker went and one when it was back, with the
    # counts, not a line per frame or per reconnect attempt.
    lines = daemon.stderr.splitlines()
    assert sum("unreachable" in line for line in lines) == 1, daemon.stderr
    back = [line for line in lines if "back after" in line]
    assert len(back) == 1 and "dropped meanwhile" in back[0], daemon.stderr
    assert sum("pending publish" in line for line in lines) <= 1, daemon.stderr


def test_a_device_reset_mid_stream_starts_a_new_epoch_and_seq_goes_on(
    tmp_path: Path, broker: Broker, subscribe: Callable[..., Subscriber],
    spawn: Callable[..., Proc],
) -> None:  # fmt: skip
    # The emulated LIBERTY restarts its frame counter and clock at its 600th streamed frame
    # (a power blip): the counter goes back from about 600 to 0. A subscriber that keys frames
    # by seq must never see a seq twice, and must be told that a new numbering began.
    sub = subscribe(["mocap/e2e/#"])
    emu = Emulator(tmp_path, "--fault", "reset=@600")
    cfg = write_config(tmp_path / "run.yaml", emu.link, broker_port=broker.port)
    daemon = spawn("run", "-c", str(cfg))
    wait_for(lambda: any(f.epoch for f in frames_of(sub)), 20, "frames of a new epoch")
    n = len(frames_of(sub))
    wait_for(lambda: len(frames_of(sub)) > n + 240, 20, "a second of frames after the reset")
    daemon.signal(signal.SIGTERM)
    assert daemon.wait() == 0, daemon.stderr
    emu.close()
    assert [f["fault"] for f in emu.faults()] == ["reset"], emu.faults()

    frames = [f for f in frames_of(sub) if not f.correction]
    seqs = [f.seq for f in frames]
    assert seqs == sorted(set(seqs)), "a seq published twice or out of order"
    epochs = [f.epoch for f in frames]
    assert epochs == sorted(epochs) and set(epochs) == {0, 1}, "one new numbering, once"
    first_new = epochs.index(1)
    # The frames of the first numbering all went out; the new one starts after them.
    assert seqs[first_new] > seqs[first_new - 1]
    after = frames[first_new:]
    measured = sum(e.state == "measured" for f in after for e in f.stations)
    assert measured >= 0.99 * 3 * len(after), "frames after the reset are measurements"


def test_unplug_and_reopen(
    tmp_path: Path, broker: Broker, subscribe: Callable[..., Subscriber],
    spawn: Callable[..., Proc],
) -> None:  # fmt: skip
    sub = subscribe(["mocap/e2e/#"])
    emu = Emulator(tmp_path, "--fault", "unplug=@300", "--reopen-after", "0.5")
    cfg = write_config(tmp_path / "run.yaml", emu.link, broker_port=broker.port)
    daemon = spawn("run", "-c", str(cfg))

    def device_states() -> list[str]:
        return [json.loads(p)["state"] for p in sub.payloads("/device")]

    wait_for(lambda: device_states().count("streaming") >= 2, 20, "streaming again")
    before = len(frames_of(sub))
    wait_for(lambda: len(frames_of(sub)) > before + 100, 20, "frames after the reopen")
    daemon.signal(signal.SIGTERM)
    assert daemon.wait() == 0, daemon.stderr
    emu.close()

    states = device_states()
    first = states.index("streaming")
    assert "reconnecting" in states[first:]
    assert states[states.index("reconnecting", first) :].count("streaming") >= 1
    assert len(emu.proc.lines) == 2, "the emulator should have opened a second pty"
    stats = _last_stats(sub)
    device = stats["device"]
    assert isinstance(device, dict)
    # EIO or end of file, whichever the kernel reports for a vanished pty: one loss.
    assert device["reopens"] == 1 and sum(device["losses"].values()) == 1
    seqs = [f.seq for f in frames_of(sub) if not f.correction]
    assert seqs == sorted(set(seqs)), "frames out of order or repeated across the reopen"
    assert sub.payloads("/status") == [b"online", b"offline"], "the broker link never broke"


def test_silent_device_is_set_up_again(
    tmp_path: Path, broker: Broker, subscribe: Callable[..., Subscriber],
    spawn: Callable[..., Proc],
) -> None:  # fmt: skip
    # A stall longer than tracker.silence_timeout_s (1.5 s here) looks like a device that
    # reset to its power-up state: the daemon reopens the port and plays the set-up again.
    sub = subscribe(["mocap/e2e/#"])
    emu = Emulator(tmp_path, "--fault", "stall=@300", "--fault", "stall_s=3.0")
    cfg = write_config(tmp_path / "run.yaml", emu.link, broker_port=broker.port)
    daemon = spawn("run", "-c", str(cfg))

    def details() -> list[tuple[str, str]]:
        return [(d["state"], d["detail"]) for d in map(json.loads, sub.payloads("/device"))]

    wait_for(lambda: [s for s, _ in details()].count("streaming") >= 2, 20, "streaming again")
    before = len(frames_of(sub))
    wait_for(lambda: len(frames_of(sub)) > before + 100, 20, "frames after the set-up")
    daemon.signal(signal.SIGTERM)
    assert daemon.wait() == 0, daemon.stderr
    emu.close()
    lost = [d for s, d in details() if s == "reconnecting"]
    assert lost and lost[0].startswith("silence: no data for"), details()
    device = _last_stats(sub)["device"]
    assert isinstance(device, dict)
    assert device["reopens"] == 1 and device["losses"] == {"silence": 1}
    seqs = [f.seq for f in frames_of(sub)]
    assert seqs == sorted(set(seqs)), "frames out of order or repeated across the reopen"


# A LIBERTY record with output list 2,4,8,9,1: 8 header bytes, position and Euler (float32),
# timestamp and frame count (uint32), CR LF.
HEADER = range(0, 8)
FLOATS = range(8, 32)
COUNTERS = range(32, 40)
TERMINATOR = range(40, 42)


def test_garbage_and_bit_flips_resync_and_are_counted(
    tmp_path: Path, broker: Broker, subscribe: Callable[..., Subscriber],
    spawn: Callable[..., Proc],
) -> None:  # fmt: skip
    sub = subscribe(["mocap/e2e/#"])
    # Seed 1 puts the three flips into a terminator, a position float and a header byte.
    emu = Emulator(tmp_path, "--fault", "garbage=@100,200,300", "--fault", "truncate=@400:2",
                   "--fault", "bitflip=@150,250,350", seed=1)  # fmt: skip
    cfg = write_config(tmp_path / "run.yaml", emu.link, broker_port=broker.port)
    daemon = spawn("run", "-c", str(cfg))
    wait_for(lambda: any(f["fault"] == "truncate" for f in emu.faults()), 20, "the truncation")
    n = len(frames_of(sub))
    wait_for(lambda: len(frames_of(sub)) > n + 100, 20, "frames after the faults")
    daemon.signal(signal.SIGTERM)
    assert daemon.wait() == 0, daemon.stderr
    emu.close()

    faults = emu.faults()
    flips = [f for f in faults if f["fault"] == "bitflip"]
    assert sorted(f["byte"] for f in flips if f["byte"] not in COUNTERS) == sorted(
        f["byte"] for f in flips
    ), "a flip hit the counters: see test_bit_flip_in_frame_counter"
    detectable = [f for f in flips if f["byte"] in HEADER or f["byte"] in TERMINATOR]
    undetectable = [f for f in flips if f["byte"] in FLOATS]
    assert detectable and undetectable, "the seed no longer gives both kinds of flip"
    corrupted = {
        (f["device_frame"], f["stations"][0])
        for f in faults
        if f["fault"] == "truncate" or f in detectable
    }

    frames = frames_of(sub)
    seqs = [f.seq for f in frames]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "not every seq once, in order"
    marked = {(f.seq, e.id): e for f in frames for e in f.stations if e.state != "measured"}
    # Garbage costs nothing but a resync: the record after it is intact and measured. What
    # the framing can see (a cut record, a flipped header or terminator) is filled.
    in_float = {(f["device_frame"], f["stations"][0]) for f in undetectable}
    assert corrupted <= set(marked) <= corrupted | in_float
    assert all(e.state == "filled" for e in marked.values()), marked
    # A flipped bit inside a float passes every check a LIBERTY record offers; only a record
    # it moved away from both its neighbours and back, further than a body moves, is a spike.
    pipeline = _last_stats(sub)["pipeline"]
    assert isinstance(pipeline, dict)
    assert pipeline["spikes"] == len(set(marked) - corrupted), pipeline
    garbage = sum(f["fault"] == "garbage" for f in faults)
    assert pipeline["resyncs"] >= garbage, pipeline
    # A record whose header is unreadable cannot be told from a dropped one; one with a
    # readable header and a bad body is corrupt. Either way every one is counted.
    reasons = [e.reason for e in marked.values()]
    assert pipeline["corrupt"] == reasons.count("corrupt") >= 1, pipeline
    assert pipeline["dropped"] == reasons.count("dropped"), pipeline


def test_bit_flip_in_frame_counter(
    tmp_path: Path, broker: Broker, subscribe: Callable[..., Subscriber],
    spawn: Callable[..., Proc],
) -> None:  # fmt: skip
    # A flipped high bit of the frame counter must not become a frame 2**24 ahead.
    sub = subscribe(["mocap/e2e/#"])
    # Seed 9 flips a bit of byte 39: the frame counter's most significant byte.
    emu = Emulator(tmp_path, "--fault", "bitflip=@150", seed=9)
    cfg = write_config(tmp_path / "run.yaml", emu.link, broker_port=broker.port)
    daemon = spawn("run", "-c", str(cfg))
    wait_for(lambda: any(f["fault"] == "bitflip" for f in emu.faults()), 20, "the bit flip")
    n = len(frames_of(sub))
    wait_for(lambda: len(frames_of(sub)) > n + 50, 20, "frames after the flip")
    daemon.signal(signal.SIGTERM)
    assert daemon.wait() == 0, daemon.stderr
    emu.close()
    assert [f["byte"] for f in emu.faults() if f["fault"] == "bitflip"] == [39]
    seqs = [f.seq for f in frames_of(sub)]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "not every seq once, in order"


def test_bad_config_is_a_clear_error(tmp_path: Path, spawn: Callable[..., Proc]) -> None:
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("tracker: {driver: liberty, port: /dev/null}\nfill: {mode: sometimes}\n")
    p = spawn("run", "-c", str(cfg))
    assert p.wait() == 2
    assert f"{cfg}: fill.mode: must be one of hold, predict" in p.stderr
    missing = spawn("run", "-c", str(tmp_path / "nope.yaml"))
    assert missing.wait() == 2
    assert "nope.yaml: cannot read" in missing.stderr


def test_device_that_never_answers(tmp_path: Path, spawn: Callable[..., Proc]) -> None:
    with bare_pty() as (_master, path):
        cfg = write_config(tmp_path / "run.yaml", path, extra_tracker="  setup_timeout_s: 0.5\n")
        p = spawn("run", "-c", str(cfg))
        assert p.wait() == 1
    assert f"{path}: no answer to active station state (^U0)" in p.stderr, p.stderr
    assert "got no answer at all" in p.stderr


def test_missing_port(tmp_path: Path, spawn: Callable[..., Proc]) -> None:
    cfg = write_config(tmp_path / "run.yaml", tmp_path / "no-such-tty")
    p = spawn("run", "-c", str(cfg))
    assert p.wait() == 1
    assert f"{tmp_path / 'no-such-tty'}: cannot open the port" in p.stderr
