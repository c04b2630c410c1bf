"""CPU use of ``mocapd run`` over USB beside the same run over a pty: 16 stations x 240 Hz.

Usage: ``.venv/bin/python bench/usb_cpu.py [--seconds 30] [--stations 16] [--rate 240]``

Three runs: over the pty with the C reader thread (the serial default), over the pty with the
event loop reading every chunk (``MOCAPD_READER_THREAD=off``, as for USB), over USB.

The emulator streams a LIBERTY; the daemon reads it over a pty (``tracker.port`` the pty) and
then over USB (``tracker.port: usb``: real pyusb and libusb, the device faked by umockdev's
usbdevfs, ``mocapd.emulator.usb_device`` carrying the same pty), publishing to a Mosquitto of
its own. CPU time is read from /proc/<pid>/stat over the same window after a warm-up; the
result is per cent of one core. The USB figure includes umockdev's preload library, which
turns every usbdevfs request into a round trip over a socket, so it bounds what a real
device costs from above; the fake device's own CPU is reported apart. Needs umockdev (Debian
packages umockdev, gir1.2-umockdev-1.0, python3-gi, libusb-1.0-0) and pyusb.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import time
from pathlib import Path

from daemon_rig import Broker, cpu_seconds, mocapd, start_emulator, stop, workdir, write_config

ROOT = Path(__file__).resolve().parents[1]
PRELOAD = "libumockdev-preload.so.0"


def fake_usb(pty: str) -> tuple[subprocess.Popen[bytes], dict[str, str]]:
    """The fake USB device on the emulator's pty, and the environment that sees it."""
    proc = subprocess.Popen(
        ["/usr/bin/python3", "-m", "mocapd.emulator.usb_device", "--pty", pty],
        env={**os.environ, "PYTHONPATH": str(ROOT), "LD_PRELOAD": PRELOAD},
        stdout=subprocess.PIPE, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert proc.stdout is not None
    root = proc.stdout.readline().decode().strip()
    if not root:
        raise SystemExit("the fake USB device did not start (is umockdev installed?)")
    return proc, {**os.environ, "UMOCKDEV_DIR": root, "LD_PRELOAD": PRELOAD}


def measure(transport: str, args: argparse.Namespace, d: Path, port: int) -> dict[str, object]:
    """One run: ``pty`` (the reader thread where built), ``pty-loop`` (the event loop reads
    every chunk, as it does for USB), ``usb``."""
    emu, pty = start_emulator(args.stations, args.rate)
    fake, env = fake_usb(pty) if transport == "usb" else (None, None)
    if transport == "pty-loop":
        env = {**os.environ, "MOCAPD_READER_THREAD": "off"}
    cfg = write_config(d / f"{transport}.yaml", "usb" if fake else pty, args.stations,
                       args.rate, port, ", stats_interval_s: 5")  # fmt: skip
    daemon = mocapd("run", "-c", str(cfg), stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                    env=env)  # fmt: skip
    try:
        time.sleep(args.warmup)
        if daemon.poll() is not None:
            raise SystemExit(f"mocapd run exited: {daemon.stderr.read().decode()}")  # type: ignore[union-attr]
        pids = [p.pid for p in (daemon, emu, fake) if p is not None]
        c0, t0 = [cpu_seconds(p) for p in pids], time.monotonic()
        time.sleep(args.seconds)
        c1, t1 = [cpu_seconds(p) for p in pids], time.monotonic()
    finally:
        stop(daemon)
        if fake is not None:
            stop(fake)
        stop(emu)
    wall = t1 - t0
    used = [round(100 * (b - a) / wall, 2) for a, b in zip(c0, c1, strict=True)]
    result: dict[str, object] = {
        "transport": transport,
        "window_s": round(wall, 1),
        "daemon_cpu_percent_of_one_core": used[0],
        "emulator_cpu_percent_of_one_core": used[1],
    }
    if fake is not None:
        result["fake_usb_device_cpu_percent_of_one_core"] = used[2]
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="measurement window (30)")
    ap.add_argument("--warmup", type=float, default=5.0, help="seconds before measuring (5)")
    ap.add_argument("--stations", type=int, default=16)
    ap.add_argument("--rate", type=float, default=240.0)
    args = ap.parse_args()
    with workdir() as d:
        broker = Broker(d)
        broker.start()
        try:
            runs = [measure(t, args, d, broker.port) for t in ("pty", "pty-loop", "usb")]
        finally:
            broker.stop()
    print(json.dumps({"stations": args.stations, "rate_hz": args.rate, "runs": runs}, indent=2))


if __name__ == "__main__":
    main()
