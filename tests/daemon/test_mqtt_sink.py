"""The MQTT sink against a real Mosquitto: retained status and a broker outage.

The sink runs in this test's event loop, fed by a producer that stands in for the serial reader
(the full daemon is covered in test_e2e_*). The producer calls ``publish_frame`` the way the
reader does, so if that call could block on the broker the producer would stall with it.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import signal
import socket
import struct
import time
from collections.abc import Callable, Iterator
from typing import Any

import paho.mqtt.client as paho
import pytest
from livekit import Broker, Subscriber, wait_for

from mocapd.live.mqtt_sink import (
    IN_FLIGHT,
    MqttOptions,
    MqttSink,
    _DirectQos0,
    _publish_head,
    publish_packets,
)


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
        assert sink._fast is not None  # the new connection has the direct path again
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


# -- the direct QoS 0 path: packets built here, one send per read ----------------------------
#
# Against paho itself on a socket this test holds the other end of (so every byte paho writes
# can be read and compared), and against a real Mosquitto for what a subscriber gets.

TOPIC = "mocap/lab/frames"


def _recv_exactly(conn: socket.socket, n: int) -> bytes:
    out = bytearray()
    while len(out) < n:
        chunk = conn.recv(min(n - len(out), 1 << 20))
        if not chunk:
            raise AssertionError(f"connection closed after {len(out)} of {n} bytes")
        out += chunk
    return bytes(out)


def _recv_writing(conn: socket.socket, client: paho.Client, n: int) -> bytes:
    """``n`` bytes, with paho writing what the socket did not take at once (a big packet)."""
    out = bytearray()
    while len(out) < n:
        client.loop_write()
        out += conn.recv(min(n - len(out), 1 << 20))
    return bytes(out)


def _read_packet(conn: socket.socket) -> bytes:
    """One MQTT packet, whole (fixed header, varint remaining length, the rest)."""
    head = _recv_exactly(conn, 1)
    length, shift = 0, 0
    while True:
        b = _recv_exactly(conn, 1)
        head += b
        length |= (b[0] & 0x7F) << shift
        shift += 7
        if not b[0] & 0x80:
            return head + _recv_exactly(conn, length)


@contextlib.contextmanager
def _paho_on_a_socket(
    protocol: int = paho.MQTTv311, rcvbuf: int | None = None
) -> Iterator[tuple[paho.Client, socket.socket]]:
    """A paho client "connected" to a socket of the test's (its CONNECT read, no CONNACK:
    paho writes PUBLISH packets as soon as it has a socket), no thread, no callbacks: paho
    writes each packet inside ``publish``."""
    srv = socket.socket()
    if rcvbuf is not None:  # before listen(): the accepted socket inherits it
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    client = paho.Client(paho.CallbackAPIVersion.VERSION2, protocol=protocol)
    try:
        client.connect("127.0.0.1", srv.getsockname()[1])
        conn, _ = srv.accept()
        with conn:
            conn.settimeout(5)
            assert _read_packet(conn)[0] == 0x10  # CONNECT
            yield client, conn
    finally:
        sock = client.socket()
        if sock is not None:
            sock.close()
        srv.close()


def _payload(remaining: int, protocol: int) -> bytes:
    """A payload whose PUBLISH on TOPIC has exactly this remaining length."""
    n = remaining - 2 - len(TOPIC) - (protocol == paho.MQTTv5)
    return bytes(i % 251 for i in range(n))


@pytest.mark.parametrize("protocol", [paho.MQTTv311, paho.MQTTv5])
def test_direct_packets_are_byte_identical_to_pahos(protocol: int) -> None:
    # Every remaining-length varint width, its edges, an empty payload and a frame's size.
    remainings = [2 + len(TOPIC) + (protocol == paho.MQTTv5), 127, 128, 2_400, 16_383, 16_384,
                  2_097_151, 2_097_152]  # fmt: skip
    payloads = [_payload(r, protocol) for r in remainings]
    head = _publish_head(TOPIC, protocol)
    with _paho_on_a_socket(protocol) as (client, conn):
        direct = _DirectQos0.attach(client, TOPIC)
        assert direct is not None
        for p in payloads:
            assert client.publish(TOPIC, p, 0).rc == paho.MQTT_ERR_SUCCESS
            pahos = publish_packets(head, [p])
            assert _recv_exactly(conn, len(pahos)) == pahos, len(p)
            assert direct.write([p]) == 1  # what the sink sends (one frame: its own branch)
            assert _recv_writing(conn, client, len(pahos)) == pahos, len(p)
        # One read's frames in one buffer: paho's packets one after the other.
        batch = payloads[1:4]
        for p in batch:
            client.publish(TOPIC, p, 0)
        pahos = publish_packets(head, batch)
        assert _recv_exactly(conn, len(pahos)) == pahos
        assert direct.write(batch) == 3
        assert _recv_writing(conn, client, len(pahos)) == pahos


def test_aiomqtt_speaks_mqtt_311_and_paho_still_has_what_the_direct_path_reads() -> None:
    # Not a requirement (MQTT 5 has its head too), but the version the daemon talks is this.
    async def make() -> paho.Client:  # aiomqtt's Client wants a running loop
        return MqttSink(MqttOptions("127.0.0.1", 1), "lab")._client()._client

    paho_client = asyncio.run(make())
    assert paho_client.protocol == paho.MQTTv311 and paho_client.transport == "tcp"
    with _paho_on_a_socket() as (client, _conn):
        sock = client.socket()
        assert type(sock) is socket.socket and sock.gettimeout() == 0.0
        assert isinstance(client._out_packet, collections.deque) and not client.want_write()
        direct = _DirectQos0.attach(client, TOPIC)
        assert direct is not None and direct.sock is sock


def test_an_entry_left_in_pahos_out_packet_goes_first_and_calls_nothing() -> None:
    # What _DirectQos0._hand_over leaves behind: a run of bytes, written from `pos` on, before
    # the packets paho is given later, with no on_publish call (it is no message of paho's).
    calls: list[object] = []
    with _paho_on_a_socket() as (client, conn):
        client.on_publish = lambda *a: calls.append(a[2])
        data = publish_packets(_publish_head(TOPIC, paho.MQTTv311), [b"one", b"two"])
        entry: paho._OutPacket = {
            "command": 0, "mid": 0, "qos": 0, "pos": 3, "to_process": len(data) - 3,
            "packet": data, "info": None,
        }  # fmt: skip
        client._out_packet.append(entry)
        assert client.want_write()
        info = client.publish(TOPIC, b"three", 0)  # no callbacks: writes the queue now
        assert not client.want_write() and entry["to_process"] == 0
        expected = data[3:] + publish_packets(_publish_head(TOPIC, paho.MQTTv311), [b"three"])
        assert _recv_exactly(conn, len(expected)) == expected
        assert calls == [info.mid]  # paho's own message only


def test_direct_write_the_socket_takes_only_part_of_paho_writes_the_rest_in_order() -> None:
    # A peer that does not read and a small send buffer: the socket takes part of a read's
    # frames; paho must then write the rest, before a packet published after them.
    head = _publish_head(TOPIC, paho.MQTTv311)
    frames = [bytes([i]) * 40_000 for i in range(5)]
    with _paho_on_a_socket(rcvbuf=4096) as (client, conn):
        sock = client.socket()
        assert isinstance(sock, socket.socket)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
        direct = _DirectQos0.attach(client, TOPIC)
        assert direct is not None
        assert direct.write(frames) == len(frames)
        assert direct.deferred == 1 and client.want_write()
        assert 0 < client._out_packet[0]["pos"] < len(publish_packets(head, frames))
        client.publish(TOPIC, b"after", 0)
        expected = publish_packets(head, [*frames, b"after"])
        got = bytearray()
        while len(got) < len(expected):
            got += conn.recv(65536)
            client.loop_write()
        assert bytes(got) == expected and not client.want_write()


def test_direct_write_on_a_broken_connection_lets_paho_report_it() -> None:
    disconnects: list[object] = []
    with _paho_on_a_socket() as (client, conn):
        client.on_disconnect = lambda *a: disconnects.append(a[3])
        direct = _DirectQos0.attach(client, TOPIC)
        assert direct is not None
        assert direct.write([b"first"]) == 1
        conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        conn.close()  # a reset, as from a broker that died
        time.sleep(0.1)
        assert direct.write([b"lost", b"lost too"]) == 0
        assert client.socket() is None and len(disconnects) == 1
        assert direct.write([b"later"]) == 0  # a closed socket: still nothing taken


def _sink(port: int, **kw: Any) -> MqttSink:
    o = {"queue_size": 10_000, "reconnect_min_s": 0.05, "reconnect_max_s": 0.2, **kw}
    return MqttSink(MqttOptions("127.0.0.1", port, "mocap", qos=0, **o), "lab")


def _big_frame(seq: int) -> bytes:
    """About the size of a 16-station frame."""
    return json.dumps({"seq": seq, "pad": "x" * 2400}).encode()


async def _connected(sink: MqttSink) -> asyncio.Task[None]:
    writer = asyncio.create_task(sink.run())
    loop = asyncio.get_running_loop()
    await loop.run_in_executor(None, wait_for, lambda: sink.connected, 10, "a connection")
    while sink._direct is None:  # the retained status is published first
        await asyncio.sleep(0.01)
    return writer


def test_direct_frames_reach_a_subscriber_whole_in_order_and_counted(
    broker: Broker, subscribe: Callable[..., Subscriber]
) -> None:
    sub = subscribe(["mocap/lab/frames"])
    sizes = [1, 2, 1, 4, 3] * 40  # frames per read, as bursts bring them

    async def scenario() -> MqttSink:
        sink = _sink(broker.port)
        writer = await _connected(sink)
        assert sink._fast is not None  # plain TCP: the direct path, not paho's publish
        seq = 0
        for n in sizes:
            sink.publish_frames([_big_frame(s) for s in range(seq, seq + n)], time.monotonic())
            seq += n
            await asyncio.sleep(0.002)
        assert sink.queued == 0 and sink._fast.deferred == 0
        await asyncio.get_running_loop().run_in_executor(
            None, wait_for, lambda: len(sub.payloads("/frames")) == seq, 10, "every frame"
        )
        sink.stop()
        await asyncio.wait_for(writer, 10)
        return sink

    sink = asyncio.run(scenario())
    total = sum(sizes)
    assert sub.payloads("/frames") == [_big_frame(s) for s in range(total)]
    assert sink.sent == total and sink.queue_dropped == 0
    assert len(sink.take_latencies()) == total


def test_a_frame_goes_after_what_paho_holds_then_direct_again(
    broker: Broker, subscribe: Callable[..., Subscriber]
) -> None:
    sub = subscribe(["mocap/lab/#"])

    async def scenario() -> MqttSink:
        sink = _sink(broker.port)
        writer = await _connected(sink)
        sink.publish_frame(_frame(0))
        # A message paho holds (aiomqtt's writer registered for it, not yet run): the next
        # frame must not overtake it, so it takes the queue.
        assert sink._direct is not None
        sink._direct.publish("mocap/lab/other", b"held by paho", 0)
        assert sink._direct.want_write()
        sink.publish_frame(_frame(1))
        assert sink.queued == 1
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, wait_for, lambda: len(_seqs(sub)) == 2, 10, "frame 1")
        for seq in range(2, 6):  # the direct path again once paho has written everything
            sink.publish_frame(_frame(seq))
            await asyncio.sleep(0.004)
        assert sink.queued == 0
        await loop.run_in_executor(None, wait_for, lambda: len(_seqs(sub)) == 6, 10, "frame 5")
        sink.stop()
        await asyncio.wait_for(writer, 10)
        return sink

    sink = asyncio.run(scenario())
    topics = [m.topic.rsplit("/", 1)[1] for m in sub.messages]
    topics = [t for t in topics if t in ("frames", "other")]
    assert topics == ["frames", "other"] + ["frames"] * 5
    assert _seqs(sub) == list(range(6)) and sink.sent == 6


def test_a_broker_that_stops_reading_gets_every_frame_in_order_when_it_reads_again(
    broker: Broker, subscribe: Callable[..., Subscriber]
) -> None:
    # Mosquitto stopped (SIGSTOP): the socket fills, a direct write is taken only in part,
    # paho holds the rest, the frames after it take the queue and then paho, behind it.
    # Resumed within the operation timeout, nothing is lost, repeated or reordered.
    sub = subscribe(["mocap/lab/frames"])
    assert broker.proc is not None
    proc = broker.proc

    async def scenario() -> tuple[MqttSink, int]:
        sink = _sink(broker.port, timeout_s=20.0)
        writer = await _connected(sink)
        assert sink._fast is not None
        sock = sink._fast.sock
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8192)
        seq = await _produce_big(sink, 0, 20)
        proc.send_signal(signal.SIGSTOP)
        try:
            while sink._fast.deferred == 0 and seq < 5000:
                seq = await _produce_big(sink, seq, 10, period=0.0005)
            assert sink._fast.deferred == 1, "the socket never filled"
            seq = await _produce_big(sink, seq, 50, period=0.0005)
            assert sink.queued > 0 or sink._sending
        finally:
            proc.send_signal(signal.SIGCONT)
        seq = await _produce_big(sink, seq, 100)
        await asyncio.get_running_loop().run_in_executor(
            None, wait_for, lambda: len(sub.payloads("/frames")) >= seq, 20, "every frame"
        )
        sink.stop()
        await asyncio.wait_for(writer, 10)
        return sink, seq

    sink, total = asyncio.run(scenario())
    got = [json.loads(p)["seq"] for p in sub.payloads("/frames")]
    assert got == list(range(total))
    assert sink.connects == 1 and sink.sent == total and sink.queue_dropped == 0
    # The stall's partial write (and any after the broker read again) outlives the connection:
    assert sink._fast is None and sink.stats()["partial_writes"] >= 1


async def _produce_big(sink: MqttSink, start: int, count: int, period: float = 0.004) -> int:
    for seq in range(start, start + count):
        sink.publish_frame(_big_frame(seq), time.monotonic())
        await asyncio.sleep(period)
    return start + count
