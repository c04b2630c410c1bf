"""CPU time of the MQTT sink's QoS 0 publish path, per frame, against a real Mosquitto.

Usage: ``PYTHONPATH=. .venv/bin/python bench/mqtt_publish.py [--frames 4800] [--rate 240]
[--per-read 1] [--payload 2400] [--repeat 3]``

``mocapd.live.mqtt_sink.MqttSink`` (whichever ``mocapd`` is on ``PYTHONPATH``: run it with
an older tree there for the "before" figure) connects to a Mosquitto of the benchmark's own,
and a timer callback on the event loop hands it ``--per-read`` frame-sized payloads at a time,
at ``--rate`` frames per second, the way the serial read callback does. The CPU time of each
``publish_frames`` call is read with ``time.thread_time_ns`` around it (the clock's own cost,
measured, is taken off); the socket ``send`` and the kernel's loopback delivery it does are
part of it, as they are of the daemon's. The whole process's CPU over the run is given too (it
includes the event loop, the timer, aiomqtt's housekeeping). A subscriber in another process
counts what arrives: every frame must arrive, once, in order.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import re
import statistics
import time

from daemon_rig import Broker, start_subscriber, workdir

from mocapd.live.mqtt_sink import MqttOptions, MqttSink

SUBSCRIBER = r"""
import re, signal, sys
import paho.mqtt.client as mqtt
seq = re.compile(rb'^\{"seq":(\d+),')
state = {"n": 0, "next": 0, "out_of_order": 0, "bad": 0}
def on_message(c, u, m):
    s = seq.match(m.payload)
    if s is None:
        state["bad"] += 1
        return
    k = int(s.group(1))
    if k != state["next"]:
        state["out_of_order"] += 1
    state["next"] = k + 1
    state["n"] += 1
def on_connect(c, u, f, rc, p):
    c.subscribe("mocap/bench/frames", 0)
def on_subscribe(c, u, mid, rc, p):
    print("READY", flush=True)
def report(*_):
    print(json.dumps(state), flush=True)
import json
signal.signal(signal.SIGUSR1, report)
c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
c.on_message, c.on_connect, c.on_subscribe = on_message, on_connect, on_subscribe
c.connect("127.0.0.1", int(sys.argv[1]))
try:
    c.loop_forever()
except KeyboardInterrupt:
    report()
"""


def payload(seq: int, size: int) -> bytes:
    head = b'{"seq":%d,"pad":"' % seq
    return head + b"x" * max(0, size - len(head) - 2) + b'"}'


def clock_cost_ns() -> float:
    """What two ``thread_time_ns`` calls around nothing read (their own cost)."""
    samples = []
    for _ in range(20_000):
        a = time.thread_time_ns()
        b = time.thread_time_ns()
        samples.append(b - a)
    return statistics.median(samples)


async def run_once(port: int, args: argparse.Namespace, start_seq: int) -> dict[str, object]:
    sink = MqttSink(MqttOptions("127.0.0.1", port, "mocap", qos=0), "bench")
    writer = asyncio.create_task(sink.run())
    while not (sink.connected and sink._direct is not None):
        await asyncio.sleep(0.01)
    path = "direct" if getattr(sink, "_fast", None) is not None else "paho"
    k = args.per_read
    batches = [
        [payload(s, args.payload) for s in range(i, min(i + k, start_seq + args.frames))]
        for i in range(start_seq, start_seq + args.frames, k)
    ]
    loop = asyncio.get_running_loop()
    period = k / args.rate
    cpu_ns: list[int] = []
    done = loop.create_future()
    t0 = loop.time() + 0.05

    def tick(i: int) -> None:
        batch = batches[i]
        t = time.monotonic()
        a = time.thread_time_ns()
        sink.publish_frames(batch, t)
        b = time.thread_time_ns()
        cpu_ns.append(b - a)
        if i + 1 < len(batches):
            loop.call_at(t0 + (i + 1) * period, tick, i + 1)
        else:
            done.set_result(None)

    c0, w0 = time.process_time(), time.monotonic()
    loop.call_at(t0, tick, 0)
    await done
    c1, w1 = time.process_time(), time.monotonic()
    sink.stop()
    await asyncio.wait_for(writer, 10)
    return {
        "path": path,
        "cpu_ns": cpu_ns,
        "process_cpu_s": c1 - c0,
        "wall_s": w1 - w0,
        "sent": sink.sent,
        "queue_dropped": sink.queue_dropped,
        "queue_peak": sink.stats()["queue_peak"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=4800, help="frames per run (4800: 20 s)")
    ap.add_argument("--rate", type=float, default=240.0, help="frames per second (240)")
    ap.add_argument("--per-read", type=int, default=1, help="frames per publish call (1)")
    ap.add_argument("--payload", type=int, default=2400, help="payload bytes (2400)")
    ap.add_argument("--repeat", type=int, default=3, help="runs, each with a new connection")
    args = ap.parse_args()
    overhead = clock_cost_ns()
    with workdir() as d:
        broker = Broker(d)
        broker.start()
        sub = start_subscriber(SUBSCRIBER, broker.port)
        assert sub.stdout is not None
        try:
            runs = []
            for r in range(args.repeat):
                runs.append(asyncio.run(run_once(broker.port, args, r * args.frames)))
            total = args.repeat * args.frames
            deadline = time.monotonic() + 20
            state: dict[str, int] = {}
            while time.monotonic() < deadline:
                sub.send_signal(10)  # SIGUSR1: report
                state = json.loads(sub.stdout.readline())
                if state["n"] >= total:
                    break
                time.sleep(0.2)
        finally:
            sub.send_signal(2)
            sub.communicate(timeout=10)
            broker.stop()
    import mocapd.live.mqtt_sink as m

    per_run = []
    for run in runs:
        cpu = sorted(max(0.0, (x - overhead) / 1e3) for x in run["cpu_ns"])  # type: ignore[attr-defined]
        per_frame = [x / args.per_read for x in cpu]
        per_run.append({
            "publish_us_per_frame": {
                "mean": round(statistics.fmean(per_frame), 2),
                "p50": round(per_frame[len(per_frame) // 2], 2),
                "p99": round(per_frame[int(0.99 * len(per_frame))], 2),
            },
            "process_cpu_percent": round(100 * run["process_cpu_s"] / run["wall_s"], 2),  # type: ignore[operator]
            "sent": run["sent"],
            "queue_dropped": run["queue_dropped"],
            "queue_peak": run["queue_peak"],
        })  # fmt: skip
    print(json.dumps({
        "mocapd": re.sub(r"/mocapd/live/mqtt_sink\.py$", "", m.__file__ or "?"),
        "path": runs[0]["path"],
        "frames": args.frames,
        "rate_hz": args.rate,
        "per_read": args.per_read,
        "payload_bytes": args.payload,
        "clock_overhead_us": round(overhead / 1e3, 3),
        "runs": per_run,
        "subscriber": {
            "received": state.get("n"),
            "expected": total,
            "out_of_order": state.get("out_of_order"),
            "unparsable": state.get("bad"),
        },
    }, indent=2))  # fmt: skip
    if state.get("n") != total or state.get("out_of_order") or state.get("bad"):
        raise SystemExit("the subscriber did not get every frame once, in order")


if __name__ == "__main__":
    main()
