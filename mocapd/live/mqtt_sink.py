"""Publishing to an MQTT broker with aiomqtt 2.x, without ever holding up acquisition.

One writer task owns the connection and drains a :class:`DropOldestQueue`; the reader only
appends to it. aiomqtt 2.x does not reconnect by itself (its maintainer: "exit the context
manager and enter it again"), so :meth:`MqttSink.run` is the reconnect loop, with a fresh
``Client`` per attempt to stay clear of the "reusable but not reentrant" state bugs reported
against 2.0.x.

Topics, below ``<base_topic>/<tracker name>``:

- ``frames``: one message per frame or correction (the pipeline's payload), QoS from config.
- ``status``: retained ``online`` / ``offline``. The Last Will is ``offline``; ``online`` is
  published after every (re)connect (a restarted broker without persistence forgets retained
  messages); ``offline`` is published before a clean disconnect, since the broker sends the Will
  only when a connection is lost.
- ``device``: retained JSON state of the serial side (``streaming``, ``reconnecting`` ...).
- ``stats``: periodic JSON counters.

QoS 0 frames normally skip the queue and the writer task: :meth:`MqttSink.publish_frames`
writes them from the read callback itself, all frames of one read in one ``send`` of
PUBLISH packets built here (see :class:`_DirectQos0`; over TLS paho builds and writes them,
:func:`_write_qos0`). They take the queue instead whenever it holds anything, the writer is
sending, or paho has bytes left to write (a slow broker, a status message on its way): so the
order never changes and what waits for the broker stays in the bounded queue.

A frame that was taken from the queue but not confirmed (the connection broke under it) is put
back at the front and counted as ``unconfirmed``; so with QoS 1 every frame is either delivered
or counted as dropped, and only the frames in flight when the broker vanished may be both.
With QoS 0 the frames written into the socket just before the broker vanished cannot be known.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import ssl
import time
from collections.abc import Sequence
from dataclasses import dataclass

import aiomqtt
import paho.mqtt.client as paho

from mocapd.config import MqttConfig, TlsConfig
from mocapd.live.outqueue import DropOldestQueue

log = logging.getLogger(__name__)

IN_FLIGHT = 20
"""Frames published at once (paho's default ``max_inflight_messages`` for QoS 1 and 2)."""
_MAX_LATENCIES = 100_000
"""Latency samples kept between two statistics messages (bounds memory if nobody asks)."""


@dataclass(frozen=True, slots=True)
class MqttOptions:
    """Everything the sink needs to know about the broker (resolved from the configuration)."""

    host: str
    port: int = 1883
    base_topic: str = "mocap"
    qos: int = 0
    username: str | None = None
    password: str | None = None
    tls: ssl.SSLContext | None = None
    client_id: str | None = None
    keepalive_s: int = 30
    queue_size: int = 10_000
    reconnect_min_s: float = 0.5
    reconnect_max_s: float = 30.0
    timeout_s: float = 5.0
    """How long a connect or a QoS 1 acknowledgement may take before the link counts as broken.
    aiomqtt's default is 10 s: a broker that dies between accepting the TCP connection and its
    CONNACK would hold the sink that long before the reconnect loop tries again."""

    @classmethod
    def from_config(cls, m: MqttConfig) -> MqttOptions:
        """Resolve the ``mqtt`` section: read the password, build the TLS context.

        Raises :class:`OSError` / :class:`KeyError` / :class:`ssl.SSLError` naming what is
        missing, so that ``run`` can refuse to start instead of failing at every reconnect.
        """
        return cls(
            host=m.host,
            port=m.port,
            base_topic=m.base_topic,
            qos=m.qos,
            username=m.username,
            password=m.password(),
            tls=_tls_context(m.tls) if m.tls is not None else None,
            client_id=m.client_id or None,
            keepalive_s=m.keepalive,
            queue_size=m.queue_size,
            reconnect_min_s=m.reconnect_backoff_s[0],
            reconnect_max_s=m.reconnect_backoff_s[1],
        )


def _tls_context(t: TlsConfig) -> ssl.SSLContext:
    """Certificate checks on (the system CAs unless ``ca_file``), a client certificate if given."""
    ctx = ssl.create_default_context(cafile=t.ca_file)
    if t.cert_file is not None:
        ctx.load_cert_chain(t.cert_file, t.key_file)
    if t.insecure:
        ctx.check_hostname = False
    return ctx


@dataclass(frozen=True, slots=True)
class _Outgoing:
    payload: bytes
    t_received: float | None
    """Host receive time of the bytes that made this frame (for the latency statistics)."""


class MqttSink:
    """Frames, status, device state and statistics for one tracker on one broker."""

    name = "mqtt"

    def __init__(self, options: MqttOptions, tracker_name: str) -> None:
        self.options = options
        prefix = f"{options.base_topic.rstrip('/')}/{tracker_name}"
        self.frames_topic = f"{prefix}/frames"
        self.status_topic = f"{prefix}/status"
        self.device_topic = f"{prefix}/device"
        self.stats_topic = f"{prefix}/stats"
        self._queue: DropOldestQueue[_Outgoing] = DropOldestQueue(options.queue_size)
        self._device_state: bytes | None = None
        self._device_dirty = False
        self._stats: bytes | None = None
        self._stop_event = asyncio.Event()
        self._connected = False
        self._direct: paho.Client | None = None
        """aiomqtt's paho client while connected with QoS 0 frames: the queue-less path."""
        self._fast: _DirectQos0 | None = None
        """That path's packets built here and written in one ``send`` (plain TCP), else paho's."""
        self._partial_writes = 0
        """Writes of that path the socket took only in part, on connections gone before."""
        self._sending = False
        """The writer task holds frames it took from the queue and has not yet handed over."""
        self.sent = 0
        """Messages the broker accepted (QoS 0: written to the socket, or to paho's buffer when
        the socket took only part)."""
        self.connects = 0
        self.unconfirmed = 0
        """Frames whose publish failed with the connection (at most the frames in flight, 20):
        the broker may or may not have them. They are sent again, so QoS 1 may deliver them
        twice, and if the queue overflows before they go out they count as dropped too."""
        self.last_error: str | None = None
        self._latencies: list[float] = []

    # -- called by the reader: never blocks -------------------------------------------------

    def publish_frame(self, payload: bytes, t_received: float | None = None) -> None:
        """Publish one frame or correction payload (``replay`` hands them over one by one)."""
        self.publish_frames((payload,), t_received)

    def publish_frames(self, payloads: Sequence[bytes], t_received: float | None = None) -> None:
        """Publish the payloads of one read, in order: to paho at once if it can take them.

        Otherwise (QoS 1, not connected, frames already waiting, paho's socket backed up) they
        go into the bounded queue for the writer task.
        """
        direct = self._direct
        # ``_out_packet``: paho's want_write() (see _DirectQos0). This runs once a frame after
        # ~4 ms idle, when every Python call costs microseconds of cache misses: kept flat.
        if direct is not None and not self._sending and not direct._out_packet and not self._queue:
            fast = self._fast
            if fast is not None:
                taken = fast.write(payloads)
            else:
                taken = _write_qos0(direct, self.frames_topic, payloads)
            payloads = self._written(payloads, taken, t_received)
        self._enqueue(payloads, t_received)

    def _enqueue(self, payloads: Sequence[bytes], t_received: float | None) -> None:
        """Frames for the writer task, in order (the bounded queue drops the oldest)."""
        for payload in payloads:
            self._queue.put(_Outgoing(payload, t_received))

    def _written(
        self, payloads: Sequence[bytes], taken: int, t_received: float | None
    ) -> Sequence[bytes]:
        """The direct path took the first ``taken`` of ``payloads``: count them; the rest
        (the connection is gone: they wait in the queue, and the writer's next publish raises,
        which starts the reconnect loop)."""
        self.sent += taken
        if t_received is not None and len(self._latencies) < _MAX_LATENCIES:
            self._latencies.extend([time.monotonic() - t_received] * taken)
        if taken == len(payloads):
            return ()
        self._detach()
        return payloads[taken:]

    # -- the reader thread (stream.py) writes frames into the socket meanwhile ---------------

    def lend_socket(self) -> tuple[int, bytes] | None:
        """The socket's file descriptor and the PUBLISH head of the frames topic, if frames
        may be written into it directly now, as :meth:`publish_frames` would (plain TCP,
        QoS 0, nothing waiting, paho holding nothing to write); ``None`` otherwise.

        While lent, nothing else writes the socket: the daemon takes it back (``stream.py``)
        before it publishes anything else here, and paho writes unasked only its keep-alive
        ping, which :meth:`settle_lent` sends early, before lending again, so that paho's own
        check never comes to it while the socket is lent."""
        fast = self._fast
        if fast is None or self._sending or self._queue or fast.client._out_packet:
            return None
        if fast.client.socket() is not fast.sock:  # paho closed it: the next write tells
            return None
        return fast.sock.fileno(), fast.head

    def settle_lent(self, sent: int, latencies: list[float]) -> None:
        """The socket is back: ``sent`` frames went out through it, with these latencies.

        paho learns that the connection was written to (it pings when it has neither written
        nor received for the keep-alive period), and once half that period has passed with
        nothing received it pings now, while the socket is its own: the broker's answer is
        what proves the connection alive, and a missing answer is paho's to act on."""
        self.sent += sent
        room = _MAX_LATENCIES - len(self._latencies)
        if room > 0:
            self._latencies.extend(latencies[:room])
        fast = self._fast
        if fast is None:
            return
        c = fast.client
        now = time.monotonic()  # paho's time_func
        with c._msgtime_mutex:
            if sent:
                c._last_msg_out = now
            quiet = now - c._last_bytes_received
        if c.keepalive and quiet >= c.keepalive / 2 and c._ping_t == 0 and c.socket() is fast.sock:
            c._send_pingreq()

    def finish_lent(
        self, packets: bytes, written: int, payloads: Sequence[bytes], t_received: float
    ) -> None:
        """The reader thread's last write went only ``written`` bytes into ``packets`` (the
        PUBLISH packets of ``payloads``): paho writes the rest, as after a direct write."""
        fast = self._fast
        if fast is None:  # the connection is gone since (nothing went out of these)
            rest: Sequence[bytes] = payloads
        else:
            rest = self._written(payloads, fast.hand_over(packets, written, payloads), t_received)
        self._enqueue(rest, t_received)

    def publish_stats(self, payload: bytes) -> None:
        """Send a statistics message (QoS 0, not retained) at the next chance.

        Only the newest is kept: an old count is worth nothing, and keeping statistics out of
        the frame queue keeps ``queue_dropped`` a count of frames.
        """
        self._stats = payload
        self._queue.wake()

    def publish_device_state(self, payload: bytes) -> None:
        """The serial side's state; kept, and re-sent retained after every reconnect."""
        self._device_state = payload
        self._device_dirty = True
        self._queue.wake()

    # -- counters ---------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self._connected

    @property
    def queue_dropped(self) -> int:
        """Frames evicted from the full queue (broker down or too slow)."""
        return self._queue.dropped

    @property
    def queued(self) -> int:
        return len(self._queue)

    def take_latencies(self) -> list[float]:
        """Seconds from host receive time to hand-over to the broker, since the last call."""
        lat, self._latencies = self._latencies, []
        return lat

    def stats(self) -> dict[str, int | float | bool]:
        """The sink's counters for the ``stats`` topic."""
        return {
            "connected": self._connected,
            "connects": self.connects,
            "sent": self.sent,
            "queued": len(self._queue),
            "queue_peak": self._queue.peak,
            "queue_dropped": self._queue.dropped,
            "unconfirmed": self.unconfirmed,
            "partial_writes": self.partial_writes,
        }

    @property
    def partial_writes(self) -> int:
        """Frame writes the socket took only in part (paho wrote the rest): a broker or network
        slower than the frames, before it comes to queueing or dropping."""
        return self._partial_writes + (self._fast.deferred if self._fast is not None else 0)

    def _detach(self) -> None:
        """The direct path's connection is gone: keep its count, drop the path."""
        if self._fast is not None:
            self._partial_writes += self._fast.deferred
        self._direct = self._fast = None

    # -- the writer task --------------------------------------------------------------------

    def stop(self) -> None:
        """Ask :meth:`run` to flush, publish ``offline`` and disconnect."""
        self._stop_event.set()
        self._queue.wake()

    async def run(self) -> None:
        """Connect, publish, reconnect with backoff on any broker error, until :meth:`stop`."""
        delay = self.options.reconnect_min_s
        while True:
            try:
                async with self._client() as client:
                    self._connected = True
                    self.connects += 1
                    self.last_error = None
                    delay = self.options.reconnect_min_s
                    log.info("MQTT connected to %s:%d", self.options.host, self.options.port)
                    await self._announce(client)
                    # aiomqtt has no public accessor for its paho client: ``_client`` (the
                    # paho client since aiomqtt 1.0; why it is used: _DirectQos0, _write_qos0).
                    paho_client: paho.Client = client._client
                    if self.options.qos == 0:
                        self._fast = _DirectQos0.attach(paho_client, self.frames_topic)
                        self._direct = paho_client
                    try:
                        await self._pump(client)
                    finally:
                        self._detach()
                    await client.publish(self.status_topic, b"offline", qos=1, retain=True)
                    self._connected = False
                    return
            except aiomqtt.MqttError as exc:
                self._connected = False
                if self.last_error != str(exc):
                    log.warning(
                        "MQTT %s:%d: %s (retrying)", self.options.host, self.options.port, exc
                    )
                self.last_error = str(exc)
            if self._stop_event.is_set():
                return
            await self._sleep_unless_stopped(delay)
            if self._stop_event.is_set():
                return
            delay = min(delay * 2, self.options.reconnect_max_s)

    def _client(self) -> aiomqtt.Client:
        o = self.options
        return aiomqtt.Client(
            o.host,
            o.port,
            username=o.username,
            password=o.password,
            identifier=o.client_id,
            tls_context=o.tls,
            keepalive=o.keepalive_s,
            timeout=o.timeout_s,
            will=aiomqtt.Will(self.status_topic, b"offline", qos=1, retain=True),
            # Small frames at hundreds per second: Nagle's algorithm would hold each one back
            # until the previous is acknowledged.
            socket_options=[(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)],
        )

    async def _announce(self, client: aiomqtt.Client) -> None:
        """Retained state after every connect: a restarted broker may have lost it."""
        await client.publish(self.status_topic, b"online", qos=1, retain=True)
        self._device_dirty = self._device_state is not None

    async def _send_state(self, client: aiomqtt.Client) -> None:
        """The device state if it changed (or after a connect), the newest statistics."""
        if self._device_dirty and self._device_state is not None:
            await client.publish(self.device_topic, self._device_state, qos=1, retain=True)
            self._device_dirty = False
        if self._stats is not None:
            await client.publish(self.stats_topic, self._stats, qos=0)
            self._stats = None

    async def _pump(self, client: aiomqtt.Client) -> None:
        """Send queued frames in order until stopped; on a broker error, keep what is unsent."""
        while True:
            await self._queue.wait()
            await self._send_state(client)
            batch = self._queue.take_all()
            self._sending = True
            try:
                for start in range(0, len(batch), IN_FLIGHT):
                    await self._publish_window(client, batch[start : start + IN_FLIGHT])
                    if len(batch) > start + IN_FLIGHT:
                        await self._send_state(client)
            finally:
                self._sending = False
            if self._stop_event.is_set() and not len(self._queue):
                await self._send_state(client)
                return

    async def _publish_window(self, client: aiomqtt.Client, items: list[_Outgoing]) -> None:
        """Publish ``items`` with all of them in flight at once, in order.

        One at a time, QoS 1 would need a broker round trip per frame: 4 ms at 240 Hz, which
        a remote broker does not make. paho sends in the order of the calls, so the frames
        still arrive in order. On failure, everything from the first unconfirmed frame on
        goes back to the queue (a frame confirmed after it is sent twice: QoS 1 allows it).
        """
        qos = self.options.qos
        if len(items) == 1:
            results: list[BaseException | None] = [None]
            try:
                await client.publish(self.frames_topic, items[0].payload, qos=qos)
            except aiomqtt.MqttError as exc:
                results = [exc]
        else:
            results = await asyncio.gather(
                *(client.publish(self.frames_topic, it.payload, qos=qos) for it in items),
                return_exceptions=True,
            )
        failed = [i for i, r in enumerate(results) if r is not None]
        done = failed[0] if failed else len(items)
        for item in items[:done]:
            self._count_sent(1, item.t_received)
        if not failed:
            return
        error = results[done]
        assert error is not None
        if not isinstance(error, aiomqtt.MqttError):
            raise error
        self.unconfirmed += len(failed)
        for unsent in reversed(items[done:]):
            self._queue.put_back(unsent)
        raise error

    def _count_sent(self, n: int, t_received: float | None) -> None:
        """``n`` frames handed over now, made from bytes received at ``t_received``."""
        self.sent += n
        if t_received is not None and len(self._latencies) < _MAX_LATENCIES:
            self._latencies.extend([time.monotonic() - t_received] * n)

    async def _sleep_unless_stopped(self, seconds: float) -> None:
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._stop_event.wait(), timeout=seconds)


_PUBLISH_QOS0 = 0x30
"""Fixed header byte 1 of a PUBLISH at QoS 0, neither DUP nor RETAIN (MQTT 3.1.1 and 5.0,
section 3.3.1)."""
_MAX_REMAINING = 268_435_455
"""The largest remaining length (four varint bytes; MQTT 3.1.1 2.2.3, 5.0 1.5.5)."""
_RAW = 0
"""``command`` of the entry the direct path leaves in paho's ``_out_packet``: not a packet type
paho does anything for once it is written (PUBLISH would call ``on_publish`` with a message id
aiomqtt never gave out, and needs an ``info``; DISCONNECT closes the socket)."""


def _publish_head(topic: str, protocol: int) -> bytes:
    """What follows the fixed header in every QoS 0 PUBLISH on ``topic``.

    The topic name as an MQTT string (2-byte length, UTF-8; 3.3.2.1), no packet identifier
    (QoS 0), and for MQTT 5 a property length of 0 (3.3.2.3). Byte for byte what paho's
    ``_send_publish`` writes (``tests/daemon/test_mqtt_sink.py`` compares the two).
    """
    t = topic.encode()
    if not t or len(t) > 0xFFFF or b"+" in t or b"#" in t:
        raise ValueError(f"not a topic one can publish on: {topic!r}")
    head = len(t).to_bytes(2, "big") + t
    return head + b"\x00" if protocol == paho.MQTTv5 else head


def _fixed_header(remaining: int) -> bytes:
    """PUBLISH QoS 0 and the remaining length as MQTT's varint (7 bits a byte, low first)."""
    if remaining < 0x80:
        return bytes((_PUBLISH_QOS0, remaining))
    if remaining < 0x4000:  # a frame (~2.4 kB)
        return bytes((_PUBLISH_QOS0, remaining & 0x7F | 0x80, remaining >> 7))
    if remaining > _MAX_REMAINING:
        raise ValueError(f"MQTT packet too large: {remaining} bytes")
    out = bytearray((_PUBLISH_QOS0,))
    while remaining >= 0x80:
        out.append(remaining & 0x7F | 0x80)
        remaining >>= 7
    out.append(remaining)
    return bytes(out)


def publish_packets(head: bytes, payloads: Sequence[bytes]) -> bytes:
    """The QoS 0 PUBLISH packets of ``payloads``, one after the other (``head``:
    :func:`_publish_head`)."""
    n = len(head)
    if len(payloads) == 1:
        p = payloads[0]
        return b"".join((_fixed_header(n + len(p)), head, p))
    parts: list[bytes] = []
    for p in payloads:
        parts += (_fixed_header(n + len(p)), head, p)
    return b"".join(parts)


class _DirectQos0:
    """QoS 0 frames written into aiomqtt's socket with one ``send`` per read.

    paho's ``publish`` costs 60-110 us of Python per message here on top of the ``send``
    (``bench/mqtt_publish.py``: message info, logging, a byte to its wake-up socket pair that
    nothing reads, which fails with ``BlockingIOError`` once that buffer is full, the write
    loop, twice): the packet is a few bytes of header before the payload, and the only thing
    paho must know of it is when the socket did not take it all.
    The caller makes sure paho holds nothing to write (``want_write()`` false), so these
    bytes come after everything paho wrote. If the socket takes only part (or fails), the rest
    becomes the first entry of paho's ``_out_packet`` and ``loop_write`` goes on from there:
    paho then registers aiomqtt's writer for it, or finds the connection broken and reports it
    the way it does for its own packets (socket closed, aiomqtt told), and whatever paho
    publishes later goes after it.

    paho internals this relies on (paho-mqtt 2.2.0; aiomqtt<3 wants paho-mqtt>=2.1,<3; each
    one is checked by a test in ``tests/daemon/test_mqtt_sink.py`` that fails if paho changes
    it):

    - ``socket()`` is the plain socket paho writes to, non-blocking, ``None`` once paho
      closed the connection; ``protocol`` says whether MQTT 5's property length is needed;
    - ``want_write()`` is true exactly when ``_out_packet`` holds something;
    - ``_out_packet`` is a deque of dicts ``command, mid, qos, pos, to_process, packet,
      info``; ``_packet_write`` (``loop_write``) sends ``packet[pos:]`` of the first entry,
      advances ``pos`` and lowers ``to_process`` by what the socket took, keeps the entry
      first until ``to_process`` is 0, and for a ``command`` of 0 does nothing more;
    - a ``loop_write`` whose send fails with an ``OSError`` other than ``BlockingIOError``
      closes the socket and calls ``on_disconnect``;
    - paho's PUBLISH bytes are those of :func:`publish_packets` (MQTT 3.1.1 and 5).

    Not kept up to date: paho's ``_last_msg_out`` (when it last wrote), so paho sends a
    PINGREQ every keep-alive period, 30 s, even while frames flow. The broker needs none
    (frames keep the connection alive on its side); it answers them, which costs nothing.
    (The reader thread's grants do keep it, see :meth:`MqttSink.settle_lent`.)
    """

    __slots__ = ("client", "deferred", "head", "sock")

    def __init__(self, client: paho.Client, sock: socket.socket, topic: str) -> None:
        self.client = client
        self.sock = sock
        self.head = _publish_head(topic, client.protocol)
        self.deferred = 0
        """Writes the socket did not take whole: paho wrote the rest (a slow broker)."""

    @classmethod
    def attach(cls, client: paho.Client, topic: str) -> _DirectQos0 | None:
        """For a connected client on a plain non-blocking TCP socket; ``None`` for anything
        else (TLS, websockets), which paho writes itself (:func:`_write_qos0`)."""
        sock = client.socket()
        if type(sock) is not socket.socket or sock.gettimeout() != 0.0:
            return None
        return cls(client, sock, topic)

    def write(self, payloads: Sequence[bytes]) -> int:
        """Write the packets of ``payloads``; how many are on their way (all, unless the
        connection turned out to be gone)."""
        head = self.head
        if len(payloads) == 1 and 0x80 <= (r := len(head) + len(payloads[0])) < 0x4000:
            # One frame (~2.4 kB): publish_packets, inlined.
            data = b"".join((bytes((_PUBLISH_QOS0, r & 0x7F | 0x80, r >> 7)), head, payloads[0]))
        else:
            data = publish_packets(head, payloads)
        try:
            n = self.sock.send(data)
        except OSError:  # full (BlockingIOError), or broken: paho retries, and tells
            n = 0
        if n == len(data):
            return len(payloads)
        return self.hand_over(data, n, payloads)

    def hand_over(self, data: bytes, n: int, payloads: Sequence[bytes]) -> int:
        """The socket took only ``n`` bytes of ``data``: paho writes the rest, before anything
        it is given later."""
        c = self.client
        entry: paho._OutPacket = {
            "command": _RAW,
            "mid": 0,
            "qos": 0,
            "pos": n,
            "to_process": len(data) - n,
            "packet": data,
            "info": None,
        }
        c._out_packet.append(entry)
        c.loop_write()
        if c.socket() is not None:
            self.deferred += 1
            return len(payloads)
        # paho found the connection broken (and closed it, told aiomqtt): the frames the
        # socket took whole count as sent, the caller queues the rest for the next connection.
        written, end, taken = entry["pos"], 0, 0
        for p in payloads:
            end += len(_fixed_header(len(self.head) + len(p))) + len(self.head) + len(p)
            if end > written:
                break
            taken += 1
        return taken


def _write_qos0(paho_client: paho.Client, topic: str, payloads: Sequence[bytes]) -> int:
    """Publish ``payloads`` at QoS 0 through aiomqtt's paho client, written now; how many it took.

    The direct path's fallback for sockets that are not plain TCP (TLS: paho's ``_sock_send``
    handles its want-read/want-write cases).

    aiomqtt 2.5.1's ``publish`` awaits paho's ``on_publish`` even at QoS 0 (an ``Event``, a
    ``wait_for`` task, a deferred writer registration, three loop iterations per message),
    and paho builds a ``Properties`` and a ``ReasonCode`` for every ``on_publish`` call
    (43 us). Nothing waits for these frames, so for this one synchronous call paho runs
    without aiomqtt's ``on_publish`` and write-registration callbacks (public paho
    attributes), and with no write callback paho writes each packet as it is published
    (``loop_write`` after the loop makes sure of it). The caller makes sure paho holds
    nothing else to write, so no aiomqtt message loses its confirmation. If the socket takes
    only part, aiomqtt's writer is registered for the rest, as paho itself would have.
    Connection, will and reconnects stay aiomqtt's.

    Fewer than ``len(payloads)`` means the connection is gone: paho refuses frames once it has
    closed the socket (a failed write closes it, so the next call tells).
    """
    on_publish = paho_client.on_publish
    on_register = paho_client.on_socket_register_write
    paho_client.on_publish = None
    paho_client.on_socket_register_write = None
    taken = 0
    try:
        for payload in payloads:
            if paho_client.publish(topic, payload, 0).rc != paho.MQTT_ERR_SUCCESS:
                break
            taken += 1
        paho_client.loop_write()
    finally:
        paho_client.on_publish = on_publish
        paho_client.on_socket_register_write = on_register
    sock = paho_client.socket()
    if paho_client.want_write() and on_register is not None and sock is not None:
        on_register(paho_client, paho_client.user_data_get(), sock)
    return taken
