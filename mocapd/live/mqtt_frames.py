"""The frames' own MQTT connection: a QoS 0 MQTT 3.1.1 client that mocapd owns end to end.

Frames are hundreds of small QoS 0 messages a second, for which a general client's per-message
work (message objects, callbacks, futures, a wake-up byte) costs more than the frame. Writing
them into another library's socket meant keeping that library's private state consistent by
hand, which any release could break. So they get a connection of their own, which speaks only
what it needs of MQTT 3.1.1 (OASIS standard, 2014): CONNECT / CONNACK (3.1, 3.2), PUBLISH at
QoS 0 (3.3), PINGREQ / PINGRESP (3.12, 3.13) and DISCONNECT (3.14). Status, device state,
statistics and the Last Will stay on aiomqtt's connection (``mqtt_sink.py``).

The PUBLISH framing is written here once (:func:`publish_packets`); the reader thread of the
compiled fast path copies the fixed headers this module computes (:func:`fixed_headers`)
rather than framing packets itself.

The connection is an asyncio protocol: a write goes to the socket at once when nothing waits
in the transport's buffer (asyncio's and uvloop's transports both try ``send`` first), so
frames of one read cost one system call; what the socket does not take waits in the transport,
which tells the sink to queue (:attr:`FramesConnection.backed_up`). While the buffer is empty
the socket may be lent to the reader thread (:meth:`FramesConnection.lend`): nothing else
writes it then, since only frames and this module's pings use it, and the sink takes the
socket back before it publishes anything.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import ssl
import time
from collections.abc import Callable, Sequence
from typing import cast

PUBLISH_QOS0 = 0x30
"""Fixed header byte 1 of a PUBLISH at QoS 0, neither DUP nor RETAIN (3.3.1)."""
MAX_REMAINING = 268_435_455
"""The largest remaining length: four bytes of 7 bits (2.2.3)."""
PINGREQ = b"\xc0\x00"
DISCONNECT = b"\xe0\x00"
_CONNACK, _PINGRESP = 0x20, 0xD0
CONNACK_REFUSED = {
    1: "unacceptable protocol version",
    2: "client identifier rejected",
    3: "server unavailable",
    4: "bad user name or password",
    5: "not authorized",
}
"""CONNACK return codes (3.2.2.3)."""
FIXED_HEADERS_UP_TO = 16_383
"""Remaining lengths :func:`fixed_headers` tabulates: every packet of up to two length bytes
(a 16-station frame is about 2.4 kB)."""


class FramesError(Exception):
    """The frames connection failed (refused, closed, silent), with what happened."""


def mqtt_string(text: str) -> bytes:
    """A UTF-8 string with its 2-byte length (1.5.3)."""
    b = text.encode()
    if len(b) > 0xFFFF:
        raise ValueError(f"longer than an MQTT string can be: {text[:40]!r}...")
    return len(b).to_bytes(2, "big") + b


def publish_head(topic: str) -> bytes:
    """What follows the fixed header in every QoS 0 PUBLISH on ``topic``: the topic name, and
    no packet identifier (QoS 0; 3.3.2)."""
    if not topic or "+" in topic or "#" in topic:
        raise ValueError(f"not a topic one can publish on: {topic!r}")
    return mqtt_string(topic)


def fixed_header(remaining: int, first: int = PUBLISH_QOS0) -> bytes:
    """Byte 1 and the remaining length (7 bits a byte, low first, high bit: more; 2.2.3)."""
    if not 0 <= remaining <= MAX_REMAINING:
        raise ValueError(f"MQTT packet too large: {remaining} bytes")
    out = bytearray((first,))
    while True:
        b, remaining = remaining & 0x7F, remaining >> 7
        out.append(b | 0x80 if remaining else b)
        if not remaining:
            return bytes(out)


def fixed_headers() -> bytes:
    """The PUBLISH QoS 0 fixed header of each remaining length 0 .. :data:`FIXED_HEADERS_UP_TO`,
    3 bytes each (a one-byte length is padded with a 0 that is not sent): the table the
    compiled reader thread copies from, so that it frames nothing itself."""
    return b"".join(fixed_header(n).ljust(3, b"\0") for n in range(FIXED_HEADERS_UP_TO + 1))


def publish_packets(head: bytes, payloads: Sequence[bytes]) -> bytes:
    """The QoS 0 PUBLISH packets of ``payloads``, one after the other (``head``:
    :func:`publish_head`)."""
    n = len(head)
    parts: list[bytes] = []
    for p in payloads:
        parts += (fixed_header(n + len(p)), head, p)
    return b"".join(parts)


def connect_packet(
    client_id: str, username: str | None, password: str | None, keepalive_s: int
) -> bytes:
    """CONNECT, MQTT 3.1.1, clean session, no Will (3.1)."""
    flags = 0x02  # clean session
    payload = mqtt_string(client_id)
    if username is not None:
        flags |= 0x80
        payload += mqtt_string(username)
        if password is not None:
            flags |= 0x40
            payload += mqtt_string(password)
    body = mqtt_string("MQTT") + bytes((4, flags)) + keepalive_s.to_bytes(2, "big") + payload
    return fixed_header(len(body), 0x10) + body


class FramesConnection(asyncio.Protocol):
    """One connection that carries the frames topic (see the module docstring)."""

    def __init__(self, topic: str, keepalive_s: int) -> None:
        self.head = publish_head(topic)
        self.keepalive_s = keepalive_s
        self._transport: asyncio.Transport | None = None
        self._plain_fd = -1
        """The socket's descriptor on plain TCP (-1 over TLS): what may be lent."""
        self._inbox = bytearray()
        self._connack: asyncio.Future[int] = asyncio.get_running_loop().create_future()
        self._ping_sent = 0.0
        """When the unanswered PINGREQ went out (0: none outstanding)."""
        self._last_ping = time.monotonic()
        self._writable = asyncio.Event()
        self._writable.set()
        self.lost = asyncio.Event()
        self.error: str | None = None
        self.backlogs = 0
        """Writes the socket did not take whole (the rest waited in the transport)."""
        self._watch: asyncio.Task[None] | None = None
        self._pong: asyncio.Future[None] | None = None
        """Resolved by the next PINGRESP (:meth:`finish`)."""
        self.on_lost: Callable[[], None] | None = None
        """Called once the connection is lost (the sink's writer wakes up to reconnect)."""

    # -- opening and closing ------------------------------------------------------------------

    @classmethod
    async def open(
        cls,
        host: str,
        port: int,
        *,
        topic: str,
        client_id: str,
        username: str | None = None,
        password: str | None = None,
        tls: ssl.SSLContext | None = None,
        keepalive_s: int = 30,
        timeout_s: float = 5.0,
        on_lost: Callable[[], None] | None = None,
    ) -> FramesConnection:
        """Connect and wait for the broker's CONNACK; :class:`FramesError` if it refuses,
        closes or says nothing within ``timeout_s``."""
        loop = asyncio.get_running_loop()
        conn = cls(topic, keepalive_s)
        conn.on_lost = on_lost
        try:
            async with asyncio.timeout(timeout_s):
                await loop.create_connection(lambda: conn, host, port, ssl=tls)
                assert conn._transport is not None
                conn._transport.write(connect_packet(client_id, username, password, keepalive_s))
                code = await conn._connack
        except TimeoutError:
            conn.abort()
            raise FramesError(f"no CONNACK within {timeout_s:g} s") from None
        except OSError as exc:
            conn.abort()
            raise FramesError(exc.strerror or str(exc)) from None
        if code != 0:
            conn.abort()
            raise FramesError(f"refused: {CONNACK_REFUSED.get(code, f'return code {code}')}")
        conn._watch = asyncio.create_task(conn._keepalive(), name="mqtt-frames-keepalive")
        return conn

    async def finish(self, timeout_s: float) -> None:
        """Until the broker has read everything written before: it answers a PINGREQ after
        the packets that came before it on the connection (so a message on another
        connection, such as ``offline``, cannot overtake the last frames)."""
        if self.error is not None or self._transport is None:
            return
        self._pong = asyncio.get_running_loop().create_future()
        if not self._ping_sent:
            self._ping_sent = self._last_ping = time.monotonic()
            self.write(PINGREQ)
        with contextlib.suppress(TimeoutError, FramesError):
            async with asyncio.timeout(timeout_s):
                await self._pong

    def close(self) -> None:
        """DISCONNECT (the broker then drops the connection without fuss) and close."""
        if self._watch is not None:
            self._watch.cancel()
        t = self._transport
        if t is not None and not t.is_closing():
            t.write(DISCONNECT)
            t.close()

    def abort(self) -> None:
        if self._watch is not None:
            self._watch.cancel()
        if self._transport is not None:
            self._transport.abort()

    # -- frames -------------------------------------------------------------------------------

    @property
    def backed_up(self) -> bool:
        """Bytes wait in the transport (or it is gone): new frames go to the sink's queue."""
        t = self._transport
        return t is None or self.error is not None or t.get_write_buffer_size() > 0

    def publish(self, payloads: Sequence[bytes]) -> None:
        """Write the PUBLISH packets of ``payloads`` (what the socket does not take now waits
        in the transport, in order)."""
        self.write(publish_packets(self.head, payloads))

    def write(self, data: bytes) -> None:
        t = self._transport
        if t is None or t.is_closing():
            raise FramesError(self.error or "the frames connection is closed")
        t.write(data)
        if t.get_write_buffer_size():
            self.backlogs += 1

    async def drain(self) -> None:
        """Until the transport takes more (below its high-water mark) or the connection is lost."""
        if self._writable.is_set():
            return
        waiters = [asyncio.ensure_future(self._writable.wait()),
                   asyncio.ensure_future(self.lost.wait())]  # fmt: skip
        try:
            await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for w in waiters:
                w.cancel()

    def lend(self) -> int | None:
        """The socket's descriptor, if frames may be written into it directly now (plain TCP,
        nothing waiting in the transport); ``None`` otherwise. Until the caller is done with it
        nothing here writes it: the keep-alive's ping waits for an empty buffer, which the
        caller keeps (it writes only whole reads, and hands an unfinished one back with
        :meth:`write`)."""
        if self._plain_fd < 0 or self.backed_up:
            return None
        return self._plain_fd

    # -- asyncio.Protocol ---------------------------------------------------------------------

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        # uvloop's transports are not subclasses of asyncio's, but have the same interface.
        transport = cast(asyncio.Transport, transport)
        self._transport = transport
        sock = transport.get_extra_info("socket")
        if sock is not None:
            with contextlib.suppress(OSError):  # small frames: never wait for an ACK
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if transport.get_extra_info("sslcontext") is None:
                self._plain_fd = sock.fileno()

    def data_received(self, data: bytes) -> None:
        """CONNACK and PINGRESP are all a broker sends a client that never subscribes."""
        box = self._inbox
        box += data
        while len(box) >= 2:
            kind, size = box[0], box[1]
            if size & 0x80 or len(box) < 2 + size:
                if size & 0x80:
                    self._fail(f"unexpected packet 0x{kind:02x} from the broker")
                return
            body = bytes(box[2 : 2 + size])
            del box[: 2 + size]
            if kind == _CONNACK and size == 2 and not self._connack.done():
                self._connack.set_result(body[1])
            elif kind == _PINGRESP and size == 0:
                self._ping_sent = 0.0
                if self._pong is not None and not self._pong.done():
                    self._pong.set_result(None)
            else:
                self._fail(f"unexpected packet 0x{kind:02x} from the broker")
                return

    def pause_writing(self) -> None:
        self._writable.clear()

    def resume_writing(self) -> None:
        self._writable.set()

    def connection_lost(self, exc: Exception | None) -> None:
        if self.error is None:
            gone = "the broker closed the connection"
            self.error = gone if exc is None else str(exc) or type(exc).__name__
        self._transport = None
        self._plain_fd = -1
        if not self._connack.done():
            self._connack.set_exception(FramesError(self.error))
        self._writable.set()
        self.lost.set()
        if self._pong is not None and not self._pong.done():
            self._pong.set_exception(FramesError(self.error))
        if self.on_lost is not None:
            self.on_lost()

    def _fail(self, reason: str) -> None:
        self.error = reason
        if self._transport is not None:
            self._transport.abort()

    async def _keepalive(self) -> None:
        """A PINGREQ every half keep-alive period (:meth:`ping_if_due`); no PINGRESP within a
        period means the broker is gone, which writes alone would show only once the socket's
        buffer filled up. (The broker itself counts any packet, frames too, as a sign of
        life.)"""
        if not self.keepalive_s:
            return
        while True:
            await asyncio.sleep(self.keepalive_s / 4)
            now = time.monotonic()
            if self._ping_sent and now - self._ping_sent > self.keepalive_s:
                self._fail(f"no PINGRESP within {self.keepalive_s} s")
                return
            self.ping_if_due(now)

    def ping_if_due(self, now: float) -> None:
        """Send a PINGREQ if none is unanswered, the last went out half a keep-alive period ago
        or more, and the socket is ours now (not lent, nothing waiting: the ping must not cut
        into a frame)."""
        if (
            self.keepalive_s
            and not self._ping_sent
            and now - self._last_ping >= self.keepalive_s / 2
            and not self.lent
            and not self.backed_up
        ):
            self._ping_sent = self._last_ping = now
            self.write(PINGREQ)

    lent = False
    """Set by the sink while the reader thread has the socket: nothing here writes it then."""
