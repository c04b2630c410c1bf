"""The MQTT sink against a real Mosquitto: retained status and a broker outage.

The sink runs in this test's event loop, fed by a producer that stands in for the serial reader
(the full daemon is covered in test_e2e_*). The producer calls ``publish_frame`` the way the
reader does, so if that call could block on the broker the producer would stall with it.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import re
import signal
import socket
import time
from collections.abc import Callable
from typing import Any

import pytest
from livekit import REPO, Broker, Subscriber, free_port, wait_for

from mocapd.live.mqtt_frames import (
    FIXED_HEADERS_UP_TO,
    FramesConnection,
    FramesError,
    connect_packet,
    fixed_header,
    fixed_headers,
    publish_head,
    publish_packets,
)
from mocapd.live.mqtt_sink import IN_FLIGHT, MqttOptions, MqttSink, OncePer, printable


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
    # The subscription is QoS 1, so frames come at QoS 1 exactly when they were published so.
    assert {m.qos for m in sub.on("/frames")} == {1}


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
        assert sink.frames_connected  # the new connection has the direct path again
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


# -- the frames' own connection: MQTT 3.1.1 bytes, checked against the standard's text ------

TOPIC = "mocap/lab/frames"


@pytest.mark.parametrize(
    ("remaining", "encoded"),
    [  # MQTT 3.1.1, table 2.4: the first and last value of each length of the field
        (0, b"\x00"), (127, b"\x7f"), (128, b"\x80\x01"), (16_383, b"\xff\x7f"),
        (16_384, b"\x80\x80\x01"), (2_097_151, b"\xff\xff\x7f"),
        (2_097_152, b"\x80\x80\x80\x01"), (268_435_455, b"\xff\xff\xff\x7f"),
    ],
)  # fmt: skip
def test_remaining_length_as_the_standard_writes_it(remaining: int, encoded: bytes) -> None:
    assert fixed_header(remaining) == b"\x30" + encoded
    assert fixed_header(remaining, 0x10) == b"\x10" + encoded
    with pytest.raises(ValueError, match="too large"):
        fixed_header(268_435_456)


def test_publish_packets_byte_by_byte() -> None:
    # 3.3: fixed header 0x30 (QoS 0, no DUP, no RETAIN), remaining length, topic as a
    # length-prefixed UTF-8 string, no packet identifier at QoS 0, then the payload.
    head = publish_head("a/b")
    assert head == b"\x00\x03a/b"
    assert publish_packets(head, [b"xy", b""]) == (
        b"\x30\x07\x00\x03a/bxy" + b"\x30\x05\x00\x03a/b"
    )
    big = b"p" * 200
    assert publish_packets(head, [big]) == b"\x30\xcd\x01\x00\x03a/b" + big  # 205
    for bad in ("", "a/+", "a/#"):
        with pytest.raises(ValueError, match="not a topic"):
            publish_head(bad)


def test_the_fixed_header_table_of_the_reader_thread() -> None:
    table = fixed_headers()
    assert len(table) == 3 * (FIXED_HEADERS_UP_TO + 1)
    for n in (0, 5, 127, 128, 2400, FIXED_HEADERS_UP_TO):
        entry = table[3 * n : 3 * n + 3]
        assert entry[: len(fixed_header(n))] == fixed_header(n)


def test_connect_packet_byte_by_byte() -> None:
    # 3.1: protocol name "MQTT", level 4, flags (user name 0x80, password 0x40, clean
    # session 0x02), keep-alive, then client id, user name, password as strings.
    body = b"\x00\x04MQTT\x04\xc2\x00\x1e" + b"\x00\x02id\x00\x01u\x00\x02pw"
    assert connect_packet("id", "u", "pw", 30) == b"\x10" + bytes((len(body),)) + body
    assert connect_packet("", None, None, 0) == b"\x10\x0c\x00\x04MQTT\x04\x02\x00\x00\x00\x00"


async def _server(answer: bytes) -> tuple[asyncio.Server, int, list[bytes]]:
    """A TCP server that reads the CONNECT and answers ``answer`` (a broker's bytes)."""
    got: list[bytes] = []

    async def serve(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        got.append(await r.read(1024))
        w.write(answer)
        await w.drain()
        while await r.read(1024):  # reads everything, answers nothing more, until closed
            pass
        w.close()

    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    return server, server.sockets[0].getsockname()[1], got


@pytest.mark.parametrize(
    ("answer", "message"),
    [
        (b"\x20\x02\x00\x05", "refused: not authorized"),
        (b"\x20\x02\x00\x04", "refused: bad user name or password"),
        (b"\x20\x02\x00\x09", "refused: return code 9"),
        (b"", "no CONNACK within 0.3 s"),
    ],
)
def test_a_refused_or_silent_connect_says_why(answer: bytes, message: str) -> None:
    async def scenario() -> str:
        server, port, got = await _server(answer)
        async with server:
            with pytest.raises(FramesError) as err:
                await FramesConnection.open("127.0.0.1", port, topic=TOPIC, client_id="x",
                                            timeout_s=0.3)  # fmt: skip
            assert got and got[0].startswith(b"\x10")
            return str(err.value)

    assert asyncio.run(scenario()) == message


def test_nothing_listening_is_a_frames_error() -> None:
    async def scenario() -> None:
        with pytest.raises(FramesError):
            await FramesConnection.open("127.0.0.1", free_port(), topic=TOPIC, client_id="x")

    asyncio.run(scenario())


def test_no_pingresp_within_the_keep_alive_closes_the_connection() -> None:
    # A "broker" that accepts the connection and then never answers again: writes alone
    # would not show it for a long time; the unanswered PINGREQ does within a period.
    async def scenario() -> FramesConnection:
        server, port, _ = await _server(b"\x20\x02\x00\x00")
        async with server:
            conn = await FramesConnection.open("127.0.0.1", port, topic=TOPIC, client_id="x",
                                               keepalive_s=1)  # fmt: skip
            await asyncio.wait_for(conn.lost.wait(), 10)
            return conn

    conn = asyncio.run(scenario())
    assert conn.error == "no PINGRESP within 1 s"


def test_no_private_attribute_of_another_package_is_touched() -> None:
    # What mocapd uses of a library is its public interface: no `x._y` on an object of
    # another package (the frames have their own connection for exactly this reason), and no
    # paho at all (aiomqtt's public interface is all the rest needs).
    public = {"_replace", "_fields", "_asdict", "_make"}  # namedtuple's documented interface
    own = {"self", "cls", "conn", "args"}  # objects of mocapd's own classes (args: argparse's
    # Namespace, whose `_main` mocapd's cli sets itself)
    pattern = re.compile(r"\b([A-Za-z_][A-Za-z0-9_]*)\.(_[a-z][A-Za-z0-9_]*)")
    found = []
    for path in (REPO / "mocapd").rglob("*.py"):
        for i, line in enumerate(path.read_text().splitlines(), 1):
            code = line.split("#")[0]
            assert not re.match(r"\s*(import|from) paho\b", code), f"{path}:{i}: {line}"
            if "import " in code or "``" in code or ":meth:" in code:
                continue
            for m in pattern.finditer(code):
                if m.group(1) not in own and m.group(2) not in public:
                    found.append(f"{path.relative_to(REPO)}:{i}: {line.strip()}")
    assert found == []


def test_qos1_frames_one_at_a_time_arrive_at_qos1(
    broker: Broker, subscribe: Callable[..., Subscriber]
) -> None:
    # Frames slower than the broker's round trip go out one by one (no window of several):
    # that path must publish at the configured QoS too, or a QoS 1 subscriber gets QoS 0.
    sub = subscribe(["mocap/lab/#"], qos=1)

    async def scenario() -> None:
        sink = _sink(broker.port, qos=1)
        writer = asyncio.create_task(sink.run())
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, wait_for, lambda: sink.connected, 10, "a connection")
        await _produce(sink, 0, 20, period=0.05)
        await loop.run_in_executor(None, wait_for, lambda: len(_seqs(sub)) >= 20, 10, "20 frames")
        sink.stop()
        await asyncio.wait_for(writer, 10)

    asyncio.run(scenario())
    assert _seqs(sub)[:20] == list(range(20))
    assert {m.qos for m in sub.on("/frames")} == {1}


def _sink(port: int, **kw: Any) -> MqttSink:
    o = {"qos": 0, "queue_size": 10_000, "reconnect_min_s": 0.05, "reconnect_max_s": 0.2, **kw}
    return MqttSink(MqttOptions("127.0.0.1", port, "mocap", **o), "lab")


def _big_frame(seq: int) -> bytes:
    """About the size of a 16-station frame."""
    return json.dumps({"seq": seq, "pad": "x" * 2400}).encode()


async def _connected(sink: MqttSink) -> asyncio.Task[None]:
    writer = asyncio.create_task(sink.run())
    loop = asyncio.get_running_loop()
    await loop.run_in_executor(None, wait_for, lambda: sink.connected, 10, "a connection")
    while not sink.frames_connected:  # the retained status is published first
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
        assert sink.frames_connected  # the frames' own connection, not aiomqtt's publish
        seq = 0
        for n in sizes:
            sink.publish_frames([_big_frame(s) for s in range(seq, seq + n)], time.monotonic())
            seq += n
            await asyncio.sleep(0.002)
        assert sink.queued == 0 and sink.partial_writes == 0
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
        lent = sink.lend_socket()
        assert lent is not None
        with socket.socket(fileno=os.dup(lent[0])) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8192)
        sink.settle_lent(0, [])
        seq = await _produce_big(sink, 0, 20)
        proc.send_signal(signal.SIGSTOP)
        try:
            while sink.partial_writes == 0 and seq < 5000:
                seq = await _produce_big(sink, seq, 10, period=0.0005)
            assert sink.partial_writes >= 1, "the socket never filled"
            # What the socket does not take waits in the connection's buffer up to its
            # high-water mark, then in the bounded queue.
            while not (sink.queued or sink.sending) and seq < 10_000:
                seq = await _produce_big(sink, seq, 10, period=0.0005)
            assert sink.queued > 0 or sink.sending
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
    assert not sink.frames_connected and sink.stats()["partial_writes"] >= 1


async def _produce_big(sink: MqttSink, start: int, count: int, period: float = 0.004) -> int:
    for seq in range(start, start + count):
        sink.publish_frame(_big_frame(seq), time.monotonic())
        await asyncio.sleep(period)
    return start + count


def test_library_warnings_once_a_period_with_the_count_held_back() -> None:
    f = OncePer(60.0)

    def rec(n: int) -> logging.LogRecord:
        return logging.LogRecord("mqtt", logging.WARNING, "", 0,
                                 "There are %d pending publish calls.", (n,), None)  # fmt: skip

    assert f.filter(rec(11))
    assert not any(f.filter(rec(n)) for n in range(12, 200))
    other = logging.LogRecord("mqtt", logging.WARNING, "", 0, "Message queue is full.", (), None)
    assert f.filter(other)  # another kind of message has its own period
    f._last[str(rec(0).msg)] -= 61.0  # a period later
    later = rec(5)
    assert f.filter(later) and "(188 like it in the last 60 s)" in later.getMessage()


def test_log_text_from_outside_is_escaped() -> None:
    assert printable("Connection refused") == "Connection refused"
    assert printable("lab1\nERROR forged") == "lab1\\nERROR forged"


OUTAGE_S = 30.0


def test_a_30_s_outage_is_two_lines_with_the_counts(
    broker: Broker, caplog: pytest.LogCaptureFixture
) -> None:
    # QoS 1 at 240 frames a second: aiomqtt warns once a message while more than 10 wait
    # ("There are N pending publish calls"), which flooded the journal; the sink itself says
    # once that the broker is gone and once that it is back, with what happened meanwhile.
    caplog.set_level(logging.INFO, logger="mocapd.live.mqtt_sink")

    async def scenario() -> tuple[MqttSink, int]:
        sink = _sink(broker.port, qos=1, queue_size=1000, reconnect_max_s=2.0, timeout_s=1.0)
        writer = asyncio.create_task(sink.run())
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, wait_for, lambda: sink.connected, 10, "a connection")
        seq = await _produce(sink, 0, 240)
        await loop.run_in_executor(None, broker.stop, signal.SIGKILL)
        dropped = sink.queue_dropped
        seq = await _produce(sink, seq, int(OUTAGE_S * 240))
        dropped = sink.queue_dropped - dropped
        await loop.run_in_executor(None, broker.start)
        await loop.run_in_executor(
            None, wait_for, lambda: sink.connects == 2 and sink.connected, 20, "the reconnect"
        )
        seq = await _produce(sink, seq, 240)
        sink.stop()
        await asyncio.wait_for(writer, 20)
        return sink, dropped

    _, dropped = asyncio.run(scenario())
    lines = [r.getMessage() for r in caplog.records if r.name.startswith("mocapd.live.mqtt_sink")]
    assert len(lines) <= 5, lines
    gone = [m for m in lines if "unreachable" in m]
    back = [m for m in lines if " back after " in m]
    assert len(gone) == 1 and len(back) == 1, lines
    assert re.search(r"back after (\d+\.\d) s and (\d+) failed attempts", back[0]), back[0]
    m = re.search(r"(\d+) dropped meanwhile", back[0])
    assert m is not None and int(m.group(1)) >= dropped > 0, (back[0], dropped)
