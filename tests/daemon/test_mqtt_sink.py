"""The MQTT sink against a real Mosquitto: retained status and a broker outage.

The sink runs in this test's event loop, fed by a producer that stands in for the serial reader
(the full daemon is covered in test_e2e_*). The producer calls ``publish_frame`` the way the
reader does, so if that call could block on the broker the producer would stall with it.
"""

from __future__ import annotations

import asyncio
import json
import signal
from collections.abc import Callable

from livekit import Broker, Subscriber, wait_for

from mocapd.daemon.mqtt_sink import IN_FLIGHT, MqttOptions, MqttSink


def _frame(seq: int) -> bytes:
    return json.dumps({"seq": seq}).encode()


def _seqs(sub: Subscriber) -> list[int]:
    return [json.loads(p)["seq"] for p in sub.payloads("/frames")]


async def _produce(sink: MqttSink, start: int, count: int, period: float = 0.004) -> int:
    for seq in range(start, start + count):
        sink.publish_frame(_frame(seq))
        await asyncio.sleep(period)
    return start + count


def test_outage_drops_oldest_counted_and_resumes(
    broker: Broker, subscribe: Callable[..., Subscriber]
) -> None:
    # A persistent QoS 1 subscriber: the broker keeps its session across the restart, so
    # every frame the sink delivers reaches it, and what is missing is exactly what was dropped.
    sub = subscribe(["mocap/lab/#"], qos=1, client_id="outage-test")
    queue_size = 50

    async def scenario() -> MqttSink:
        sink = MqttSink(
            MqttOptions(
                "127.0.0.1",
                broker.port,
                "mocap",
                qos=1,
                queue_size=queue_size,
                reconnect_min_s=0.05,
                reconnect_max_s=0.2,
                timeout_s=2.0,
            ),
            "lab",
        )
        writer = asyncio.create_task(sink.run())
        loop = asyncio.get_running_loop()
        seq = await _produce(sink, 0, 100)
        await loop.run_in_executor(
            None, wait_for, lambda: len(_seqs(sub)) == 100, 10, "the first 100 frames"
        )
        # Broker down while frames keep coming: the producer must go on at its pace.
        stopping = loop.run_in_executor(None, broker.stop, signal.SIGTERM)
        seq = await _produce(sink, seq, 300)
        await stopping
        assert sink.queue_dropped > 0
        await loop.run_in_executor(None, broker.start)
        seq = await _produce(sink, seq, 50)
        # A stop while the sink is still reconnecting would rightly not wait for the broker;
        # here the sink must come back by itself, and the frames after it must all arrive.
        await loop.run_in_executor(
            None, wait_for, lambda: sink.connects == 2 and sink.connected, 20, "the reconnect"
        )
        seq = await _produce(sink, seq, 50)
        sink.stop()
        await asyncio.wait_for(writer, 20)
        return sink

    sink = asyncio.run(scenario())
    wait_for(lambda: 499 in _seqs(sub), 15, "the last frame after the restart")
    wait_for(lambda: sub.payloads("/status")[-1:] == [b"offline"], 10, "status offline")

    got = list(dict.fromkeys(_seqs(sub)))  # QoS 1 may deliver twice: keep first arrivals
    assert got == sorted(got), "frames arrived out of order"
    missing = sorted(set(range(500)) - set(got))
    # Exact but for the frames in flight when the broker went (sent again, counted in both).
    assert sink.queue_dropped - sink.unconfirmed <= len(missing) <= sink.queue_dropped
    assert sink.unconfirmed <= IN_FLIGHT
    # Drop-oldest: what is lost is one run of consecutive frames from the outage.
    assert missing == list(range(missing[0], missing[0] + len(missing)))
    assert sink.connects == 2
    status = sub.payloads("/status")
    assert status.count(b"online") >= 2 and status[-1] == b"offline"


def test_qos0_outage_resumes_in_order(broker: Broker, subscribe: Callable[..., Subscriber]) -> None:
    # QoS 0 frames are written from the producer's call itself while the queue is empty; when
    # the broker goes they must take the bounded queue (oldest dropped, counted), the sink must
    # reconnect, and after it the frames must arrive again, in order and never twice.
    sub = subscribe(["mocap/lab/#"])

    async def scenario() -> tuple[MqttSink, int]:
        sink = MqttSink(
            MqttOptions(
                "127.0.0.1",
                broker.port,
                "mocap",
                qos=0,
                queue_size=50,
                reconnect_min_s=0.05,
                reconnect_max_s=0.2,
                timeout_s=2.0,
            ),
            "lab",
        )
        writer = asyncio.create_task(sink.run())
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, wait_for, lambda: sink.connected, 10, "a connection")
        seq = await _produce(sink, 0, 100)
        await loop.run_in_executor(
            None, wait_for, lambda: len(_seqs(sub)) == 100, 10, "the first 100 frames"
        )
        assert sink.queue_dropped == 0 and sink.sent == 100
        stopping = loop.run_in_executor(None, broker.stop, signal.SIGTERM)
        seq = await _produce(sink, seq, 300)
        await stopping
        assert sink.queue_dropped > 0
        await loop.run_in_executor(None, broker.start)
        # QoS 0 is not kept for anyone: go on until the subscriber, reconnected, gets frames.
        while not any(s >= 400 for s in _seqs(sub)) and seq < 3000:
            seq = await _produce(sink, seq, 20)
        seq = await _produce(sink, seq, 100)
        sink.stop()
        await asyncio.wait_for(writer, 20)
        return sink, seq

    sink, total = asyncio.run(scenario())
    wait_for(lambda: total - 1 in _seqs(sub), 15, "the last frame after the restart")
    got = _seqs(sub)
    assert got == sorted(set(got)), "frames arrived out of order or twice"
    assert sink.connects == 2
    # Every frame was handed to paho or dropped from the full queue (counted), exactly once.
    assert sink.sent + sink.queue_dropped == total
    assert len(got) <= sink.sent
