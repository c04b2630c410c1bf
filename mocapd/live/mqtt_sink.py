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

QoS 0 frames go over a second connection that mocapd owns (``mqtt_frames.py``), opened after
aiomqtt's and closed with it, and normally skip the queue and the writer task:
:meth:`MqttSink.publish_frames` writes all frames of one read from the read callback itself,
in one ``send``. They take the queue instead whenever it holds anything, the writer is
sending, or bytes wait in that connection's buffer (a slow broker): so the order never changes
and what waits for the broker stays in the bounded queue. QoS 1 frames go through aiomqtt.

The log says when the broker goes away (once, with the error) and when it is back (once, with
how long it was gone, the attempts, the frames queued and dropped meanwhile); aiomqtt's own
warnings go through a filter that lets one of each kind through per :data:`LIBRARY_WARNING_S`
(:class:`OncePer`).

A frame that was taken from the queue but not confirmed (the connection broke under it) is put
back at the front and counted as ``unconfirmed``; so with QoS 1 every frame is either delivered
or counted as dropped, and only the frames in flight when the broker vanished may be both.
With QoS 0 the frames written into the socket just before the broker vanished cannot be known.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import socket
import ssl
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import aiomqtt

from mocapd.config import MqttConfig, TlsConfig
from mocapd.live.mqtt_frames import FramesConnection, FramesError, publish_packets
from mocapd.live.outqueue import DropOldestQueue

log = logging.getLogger(__name__)

LIBRARY_WARNING_S = 60.0
"""aiomqtt warns once per message while more than 10 QoS 1 publishes wait for the broker
("There are N pending publish calls"): 170 lines a second into the journal during an outage.
One line of each kind a minute says the same."""


class OncePer(logging.Filter):
    """Lets through one record of each message template per ``period_s``; counts the rest and
    says how many it held back on the next one it lets through."""

    def __init__(self, period_s: float) -> None:
        super().__init__()
        self.period_s = period_s
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def filter(self, record: logging.LogRecord) -> bool:
        key = str(record.msg)
        now = time.monotonic()
        if now - self._last.get(key, -math.inf) < self.period_s:
            self._held[key] = self._held.get(key, 0) + 1
            return False
        self._last[key] = now
        held = self._held.pop(key, 0)
        if held:
            record.msg = f"{record.msg} ({held} like it in the last {self.period_s:g} s)"
        return True


_library_log = logging.getLogger(__name__ + ".aiomqtt")
_library_log.addFilter(OncePer(LIBRARY_WARNING_S))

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
            password=_password(m),
            tls=_tls_context(m.tls) if m.tls is not None else None,
            client_id=m.client_id or None,
            keepalive_s=m.keepalive,
            queue_size=m.queue_size,
            reconnect_min_s=m.reconnect_backoff_s[0],
            reconnect_max_s=m.reconnect_backoff_s[1],
        )


def _password(m: MqttConfig) -> str | None:
    """The password from its file or environment variable, read when the options are made, at
    start (a rotated secret takes effect at a restart); :class:`OSError` / :class:`KeyError`
    name what is missing."""
    if m.password_file is not None:
        return Path(m.password_file).read_text(encoding="utf-8").rstrip("\r\n")
    if m.password_env is not None and m.password_env not in os.environ:
        raise KeyError(f"environment variable {m.password_env} (mqtt.password_env) is not set")
    return None if m.password_env is None else os.environ[m.password_env]


def _tls_context(t: TlsConfig) -> ssl.SSLContext:
    """Certificate checks on (the system CAs unless ``ca_file``), a client certificate if given."""
    ctx = ssl.create_default_context(cafile=t.ca_file)
    if t.cert_file is not None:
        ctx.load_cert_chain(t.cert_file, t.key_file)
    if t.insecure:
        ctx.check_hostname = False
    return ctx


@dataclass(slots=True)
class _Outage:
    """The broker away: since when, the queue's drop count and the sent count then, and the
    connection attempts that failed since."""

    since: float
    dropped: int
    sent: int
    attempts: int = 0


def printable(text: str) -> str:
    """``text`` for a log line: control characters and the like escaped, so that what comes
    from outside (an error message, a name) cannot forge or break lines."""
    return text if text.isprintable() else text.encode("unicode_escape").decode("ascii")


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
        self._link: FramesConnection | None = None
        """The frames' own connection while connected with QoS 0 frames: the queue-less path."""
        self._partial_writes = 0
        """Writes of that path the socket took only in part, on connections gone before."""
        self._lent_head = b""
        """The PUBLISH head the reader thread was given with the socket."""
        self._outage: _Outage | None = None
        """Since the broker went away (or the first connect failed): what to say when back."""
        self._sending = False
        """The writer task holds frames it took from the queue and has not yet handed over."""
        self.sent = 0
        """Messages the broker accepted (QoS 0: written to the socket, or to the connection's
        buffer when the socket took only part)."""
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
        """Publish the payloads of one read, in order: into the frames connection at once if it
        can take them.

        Otherwise (QoS 1, not connected, frames already waiting, the connection backed up) they
        go into the bounded queue for the writer task.
        """
        link = self._link
        if link is not None and not self._sending and not self._queue and not link.backed_up:
            link.publish(payloads)
            self._count_sent(len(payloads), t_received)
            return
        self._enqueue(payloads, t_received)

    def _enqueue(self, payloads: Sequence[bytes], t_received: float | None) -> None:
        """Frames for the writer task, in order (the bounded queue drops the oldest)."""
        for payload in payloads:
            self._queue.put(_Outgoing(payload, t_received))

    # -- the reader thread (stream.py) writes frames into the socket meanwhile ---------------

    def lend_socket(self) -> tuple[int, bytes] | None:
        """The frames connection's socket and its PUBLISH head, if frames may be written into
        it directly now, as :meth:`publish_frames` would (plain TCP, QoS 0, nothing waiting);
        ``None`` otherwise. While lent, nothing else writes the socket: the daemon takes it
        back (``stream.py``) before it publishes anything here, and the connection's own
        keep-alive waits (:meth:`settle_lent`)."""
        link = self._link
        if link is None or self._sending or self._queue:
            return None
        fd = link.lend()
        if fd is None:
            return None
        link.lent = True
        self._lent_head = link.head
        return fd, link.head

    def settle_lent(self, sent: int, latencies: list[float]) -> None:
        """The socket is back: ``sent`` frames went out through it, with these latencies; the
        keep-alive ping that waited goes now."""
        self.sent += sent
        room = _MAX_LATENCIES - len(self._latencies)
        if room > 0:
            self._latencies.extend(latencies[:room])
        link = self._link
        if link is not None:
            link.lent = False
            link.ping_if_due(time.monotonic())

    def finish_lent(
        self, packets: bytes, written: int, payloads: Sequence[bytes], t_received: float
    ) -> None:
        """The reader thread's last write went only ``written`` bytes into ``packets`` (the
        PUBLISH packets of ``payloads``): the connection writes the rest, before anything
        else; if it is gone, the frames whose packets did not go out whole wait in the queue
        for the next connection."""
        link = self._link
        if link is not None and link.error is None:
            if written:
                link.write(packets[written:])
            else:  # nothing went out (or the thread left the framing to us): all again
                link.publish(payloads)
            self._count_sent(len(payloads), t_received)
            return
        taken, end = 0, 0
        for p in payloads:
            end += len(publish_packets(self._lent_head, [p]))
            if end > written:
                break
            taken += 1
        self._count_sent(taken, t_received)
        self._enqueue(payloads[taken:], t_received)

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
    def sending(self) -> bool:
        """The writer task holds frames it took from the queue (waits for the broker)."""
        return self._sending

    @property
    def frames_connected(self) -> bool:
        """Frames go over their own connection now (QoS 0, connected)."""
        return self._link is not None and self._link.error is None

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
        """Frame writes the socket took only in part (the connection wrote the rest later): a
        broker or network slower than the frames, before it comes to queueing or dropping."""
        return self._partial_writes + (self._link.backlogs if self._link is not None else 0)

    def _detach(self) -> None:
        """The frames connection is done: keep its count, close it, drop the path."""
        link, self._link = self._link, None
        if link is not None:
            self._partial_writes += link.backlogs
            link.close()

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
                    if self.options.qos == 0:
                        self._link = await self._open_frames()
                    self._connected = True
                    self.connects += 1
                    self.last_error = None
                    delay = self.options.reconnect_min_s
                    self._log_connected()
                    try:
                        await self._announce(client)
                        await self._pump(client)
                        await self._finish_frames()
                    finally:
                        self._detach()
                    await client.publish(self.status_topic, b"offline", qos=1, retain=True)
                    self._connected = False
                    return
            except (aiomqtt.MqttError, FramesError) as exc:
                self._connected = False
                self._detach()
                self._log_lost(str(exc))
                self.last_error = str(exc)
            if self._stop_event.is_set():
                return
            await self._sleep_unless_stopped(delay)
            if self._stop_event.is_set():
                return
            delay = min(delay * 2, self.options.reconnect_max_s)

    async def _open_frames(self) -> FramesConnection:
        """The frames' own connection (``mqtt_frames.py``), with the same broker, credentials
        and TLS as aiomqtt's, and a client id of its own (``<client_id>-frames``; none given:
        the broker assigns one, as it does to aiomqtt's random one)."""
        o = self.options
        return await FramesConnection.open(
            o.host, o.port, topic=self.frames_topic,
            client_id=f"{o.client_id}-frames" if o.client_id else "",
            username=o.username, password=o.password, tls=o.tls,
            keepalive_s=o.keepalive_s, timeout_s=o.timeout_s, on_lost=self._queue.wake,
        )  # fmt: skip

    async def _finish_frames(self) -> None:
        """Before ``offline`` goes out on the other connection: the broker has every frame."""
        if self._link is not None:
            await self._link.finish(self.options.timeout_s)

    def _log_lost(self, error: str) -> None:
        """One line when the broker goes away (or cannot be reached at start); later failed
        attempts are only counted, for the line that says it is back."""
        o = self.options
        if self._outage is None:
            self._outage = _Outage(time.monotonic(), self._queue.dropped, self.sent)
            log.warning(
                "MQTT %s:%d unreachable: %s; frames wait in the queue (up to %d) until it is back",
                o.host, o.port, printable(error), o.queue_size,
            )  # fmt: skip
        self._outage.attempts += 1

    def _log_connected(self) -> None:
        o = self.options
        out, self._outage = self._outage, None
        if out is None:
            log.info("MQTT connected to %s:%d", o.host, o.port)
            return
        log.warning(
            "MQTT %s:%d back after %.1f s and %d failed attempts: %d frames queued now, "
            "%d dropped meanwhile (queue full)",
            o.host, o.port, time.monotonic() - out.since, out.attempts, len(self._queue),
            self._queue.dropped - out.dropped,
        )  # fmt: skip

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
            logger=_library_log,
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
            self._check_frames()
            await self._send_state(client)
            batch = self._queue.take_all()
            self._sending = True
            try:
                if self._link is not None:
                    await self._publish_frames_link(self._link, batch)
                else:
                    for start in range(0, len(batch), IN_FLIGHT):
                        await self._publish_window(client, batch[start : start + IN_FLIGHT])
                        if len(batch) > start + IN_FLIGHT:
                            await self._send_state(client)
            finally:
                self._sending = False
            if self._stop_event.is_set() and not len(self._queue):
                await self._send_state(client)
                return

    def _check_frames(self) -> None:
        link = self._link
        if link is not None and link.error is not None:
            raise FramesError(link.error)

    async def _publish_frames_link(self, link: FramesConnection, batch: list[_Outgoing]) -> None:
        """Queued QoS 0 frames into the frames connection, as fast as it takes them. Frames
        written before it broke are gone (QoS 0); the rest go back to the queue."""
        for start in range(0, len(batch), IN_FLIGHT):
            items = batch[start : start + IN_FLIGHT]
            try:
                link.publish([it.payload for it in items])
            except FramesError:
                for unsent in reversed(batch[start:]):
                    self._queue.put_back(unsent)
                raise
            for it in items:
                self._count_sent(1, it.t_received)
            await link.drain()
        self._check_frames()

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
