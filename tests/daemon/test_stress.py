"""Exactly once, in order, under load: ``mocapd run`` against a device that drops, splits
frames across late reads and sends garbage, on a machine kept busy by two spinning processes.

Every ``seq`` must come once and in order, every measured entry must be what the device sent
(the motion it played), and nothing the daemon can fill may come out ``lost``
(``stresskit.check``). ``bench/daemon_stress.py`` runs the same for minutes.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import stresskit
from livekit import Broker, Proc, Subscriber, frames_of, wait_for

SECONDS = 12.0
RATE = 480.0
"""Twice a LIBERTY's rate: more frames and gaps a second than the device would give."""
STATIONS = 8
MAX_GAP = 30
SEED = 11


def busy() -> subprocess.Popen[bytes]:
    """A process that spins on a core until killed, at a lower priority than the device and
    the daemon: it takes every moment they leave, so their wake-ups wait for a core (the
    benchmark spins at the same priority)."""
    return subprocess.Popen(["nice", "-n", "10", sys.executable, "-c", "while True: pass"])


def test_each_seq_once_in_order_and_every_entry_true_under_load(
    tmp_path: Path, broker: Broker, subscribe: Callable[..., Subscriber],
    spawn: Callable[..., Proc],
) -> None:  # fmt: skip
    sub = subscribe(["mocap/stress/#"])
    link, truth = tmp_path / "tracker", tmp_path / "truth.jsonl"
    cfg = tmp_path / "stress.yaml"
    cfg.write_text(stresskit.config_text(link, broker.port, RATE, STATIONS, MAX_GAP))
    player = Proc([sys.executable, stresskit.__file__, str(link), str(truth), f"{SECONDS:g}",
                   f"{RATE:g}", str(STATIONS), str(SEED)])  # fmt: skip
    wait_for(lambda: bool(player.lines), 20, "the player's pty")
    load = [busy(), busy()]
    try:
        daemon = spawn("run", "-c", str(cfg))
        assert player.wait(SECONDS + 60) == 0, player.stderr
    finally:
        for p in load:
            p.kill()
            p.wait()
    # The device is gone: a clean stop publishes what the daemon still held, then offline.
    daemon.signal(signal.SIGTERM)
    assert daemon.wait() == 0, daemon.stderr
    wait_for(lambda: sub.payloads("/status")[-1:] == [b"offline"], 10, "status offline")

    verdict = stresskit.check(frames_of(sub), truth, RATE, STATIONS, SEED, MAX_GAP)
    summary = verdict.summary()
    sent = len(truth.read_text().splitlines())
    assert verdict.frames >= sent - stresskit.EDGE_FRAMES, (sent, summary)
    assert verdict.gaps > 100, summary
    assert verdict.duplicate_seq == [], summary
    assert verdict.missing_seq == [], summary
    assert verdict.out_of_order == 0, summary
    assert verdict.false_lost == [], summary
    assert verdict.wrong_measured == [], summary


def test_the_emulator_takes_vrpns_liberty_reset() -> None:
    """What VRPN's ``vrpn_Tracker_Liberty::reset`` sends (vrpn 893c7496, 16 stations, no
    filtering): every command taken without an error reply, and the device streams binary."""
    from mocapd.emulator.device import MotionSamples
    from mocapd.emulator.models import make_device

    stations = tuple(range(1, 17))
    samples = MotionSamples(stresskit.motion(16, 240.0, 0), stations, loop=True)
    device = make_device("liberty", None, stations, samples, 0.0, 240.0)
    replies = [device.receive(b"\rF0\r", 0.0), device.receive(b"\x16\r", 0.0)]
    commands = [f"O{i},2,7,8,0\r".encode() for i in range(1, 17)]
    commands += [b"X0,1,0,0\r", b"Y0,1,0,0\r", b"F1\r", b"C\r", b"Q0\r"]
    replies += [device.receive(c, 0.0) for c in commands]
    assert replies[1].startswith(b"0"), replies[1]  # the status VRPN checks: a leading '0'
    assert all(r == b"" for r in replies[2:]), replies
    assert device.streaming
    frame = device.frame(1.0, frozenset())
    assert frame is not None and frame.records[0].data.startswith(b"LY")
