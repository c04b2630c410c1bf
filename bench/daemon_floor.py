"""The floor under ``bench/daemon_cpu.py``: what reading the emulator's pty costs with no work.

Usage: ``.venv/bin/python bench/daemon_floor.py [--seconds 20] [--stations 16] [--rate 240]``

The emulated LIBERTY streams 16 stations at 240 Hz on a pty, as for ``daemon_cpu.py``; each of
these readers runs alone in turn, and its CPU time (user + system, /proc) is measured over the
window:

- ``cat``: ``cat PTY > /dev/null``, a C program's blocking reads: the kernel's part;
- ``asyncio-read``: a Python asyncio loop with ``add_reader`` and ``os.read``, nothing else:
  the least a Python daemon on asyncio's own event loop pays per wake-up;
- ``uvloop-read``: the same on uvloop, the loop ``mocapd run`` uses where it is installed;
- ``uvloop-send``: the same, plus one ``send`` per read of a frame-sized MQTT PUBLISH packet
  to a Mosquitto of its own, as ``mocapd run``'s direct QoS 0 path writes it;
- ``uvloop-paho``: the same, but published with paho-mqtt's ``publish`` (what the direct
  path saves).

``mocapd run``'s own figure (``daemon_cpu.py``) minus ``uvloop-send`` is what the pipeline
itself costs.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import textwrap
import time

from daemon_rig import Broker, cpu_seconds, start_emulator, stop, workdir

READER = textwrap.dedent(
    """
    import asyncio, os, sys, termios, tty
    path, port, payload_size, loop, how = sys.argv[1:6]
    port, payload_size = int(port), int(payload_size)
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd)
    # The set-up a LIBERTY needs to stream binary: binary format, then continuous output.
    os.write(fd, b"F1\\r")
    os.write(fd, b"C\\r")
    client = sock = None
    payload = b"x" * payload_size
    if how != "read":
        import paho.mqtt.client as mqtt
        client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
        client.connect("127.0.0.1", port)
        # No network thread: with neither a thread nor a write callback, paho writes each
        # packet inside publish().
        if how == "send":
            from mocapd.live.mqtt_sink import publish_packets
            sock = client.socket()
            packet = publish_packets(b"\\x00\\x0cfloor/frames", [payload])

    def readable():
        try:
            os.read(fd, 65536)
        except BlockingIOError:
            return
        if sock is not None:
            sock.send(packet)
        elif client is not None:
            client.publish("floor/frames", payload, qos=0)

    async def main():
        asyncio.get_running_loop().add_reader(fd, readable)
        await asyncio.Event().wait()

    if loop == "uvloop":
        import uvloop
        uvloop.run(main())
    else:
        asyncio.run(main())
    """
)
VARIANTS = {
    "asyncio-read": ("asyncio", "read"),
    "uvloop-read": ("uvloop", "read"),
    "uvloop-send": ("uvloop", "send"),
    "uvloop-paho": ("uvloop", "paho"),
}


def measure(cmd: list[str], warmup: float, seconds: float, shell: bool = False) -> float:
    proc = subprocess.Popen(cmd, shell=shell, stdin=subprocess.DEVNULL)
    try:
        time.sleep(warmup)
        if proc.poll() is not None:
            raise SystemExit(f"reader exited: {cmd}")
        c0, t0 = cpu_seconds(proc.pid), time.monotonic()
        time.sleep(seconds)
        c1, t1 = cpu_seconds(proc.pid), time.monotonic()
    finally:
        stop(proc)
    return round(100 * (c1 - c0) / (t1 - t0), 2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="window per reader (20)")
    ap.add_argument("--warmup", type=float, default=3.0)
    ap.add_argument("--stations", type=int, default=16)
    ap.add_argument("--rate", type=float, default=240.0)
    ap.add_argument("--payload", type=int, default=3000, help="bytes published per read")
    args = ap.parse_args()
    result: dict[str, float] = {}
    with workdir() as d:
        broker = Broker(d)
        broker.start()
        try:
            for name in ("cat", *VARIANTS):
                emu, pty = start_emulator(args.stations, args.rate)
                try:
                    if name == "cat":
                        # The emulator streams only once told: F1, C, as the daemon sets it up.
                        cmd = (
                            f"stty -F {pty} raw -echo && printf 'F1\\rC\\r' > {pty}"
                            f" && exec cat {pty} > /dev/null"
                        )
                        result[name] = measure([cmd], args.warmup, args.seconds, shell=True)
                    else:
                        loop, how = VARIANTS[name]
                        cmd = [sys.executable, "-c", READER, pty, str(broker.port),
                               str(args.payload), loop, how]  # fmt: skip
                        result[name] = measure(cmd, args.warmup, args.seconds)
                finally:
                    stop(emu)
        finally:
            broker.stop()
    print(json.dumps({"percent_of_one_core": result, "stations": args.stations,
                      "rate_hz": args.rate}, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
