"""The reader thread: steady frames from the port to the broker with no Python at all.

``mocapd run`` at a LIBERTY's full rate (16 stations, 240 Hz) should cost under 2 % of a
core. The steady lane (``lane.py``) brought a frame's own work down to a C call, but each
frame still woke the event loop and ran its Python around that call (the port's reader, the
pipeline, the sink, the timer bookkeeping): with the caches cold after 4 ms of idling, that
glue cost more than the C. So while the stream is steady, a thread of the extension
(``_lane.c``'s ``Stream``) does what that path does for such a read: it waits for the port,
reads it, runs the lane on the read and writes the frames' PUBLISH packets into the MQTT
socket; the event loop sleeps.

The Python objects stay the truth. The loop *lends* the thread the port and the socket only
in the state where the lane would take the next read with nothing to decide (``lend``: the
lane ready, nothing held or partial, no poll timer, the sink's direct path free), and takes
them back (*settles*) whenever the thread parks, which it does:

- on any read the lane declines (a drop, a stale repeat, garbage, a split frame): the read
  goes the Python way, as if the loop had read it;
- when the socket does not take a write whole (a slow broker, a lost connection): the
  frames connection (``mqtt_frames.py``) writes the rest, as after its own writes;
- on a read error or end of file (the device gone): the link is lost as usual;
- at a heartbeat (at most a second; less where the silence timeout or the MQTT keep-alive
  is short): the counters, the link's last read time (the silence check) and the frames
  connection's keep-alive ping are then never older than that;
- when the loop needs the pipeline or the socket itself (``reclaim``): statistics, a device
  state change, a stop, the port closing.

Settling moves the thread's results into the Python objects (the lane's bookkeeping, the
link's byte count, the sink's sent count and latencies, the watchdog's next ping), so what
any other part reads is what it would have been without the thread.

The thread is used only where it changes nothing a user sees: hold mode with the lane built,
one sink, MQTT at QoS 0 over plain TCP, no per-message hook. ``MOCAPD_READER_THREAD=off``
turns it off (to compare, or to rule it out).
"""

from __future__ import annotations

import asyncio
import os
from enum import IntEnum
from typing import TYPE_CHECKING, NamedTuple

from mocapd.fastpath.lane import LaneState, SteadyLane
from mocapd.live.mqtt_frames import fixed_headers
from mocapd.live.mqtt_sink import MqttSink
from mocapd.live.sdnotify import Notifier
from mocapd.live.serial_input import SerialLink

if TYPE_CHECKING:
    from mocapd.fastpath._lane import Settled

try:
    from mocapd.fastpath._lane import Stream
except ImportError:  # not built: the loop reads every frame
    Stream = None  # type: ignore[assignment,misc]

ENV = "MOCAPD_READER_THREAD"
"""``MOCAPD_READER_THREAD=off`` in the environment: the event loop reads every frame."""

HEARTBEAT_S = 1.0
"""The longest the thread streams before its results are settled."""


class Park(IntEnum):
    """Why the thread parked: the first item of ``Stream.settle()`` (``_lane.c``'s PARK_*)."""

    PAUSED = 1
    HEARTBEAT = 2
    DECLINED = 3
    UNSENT = 4
    READ_ERROR = 5
    EOF = 6
    POLL_ERROR = 7


class Grant(NamedTuple):
    """What the thread is lent (``Stream.grant``): the port, the socket and their context."""

    port_fd: int
    sock_fd: int
    topic_head: bytes
    """The PUBLISH head of the frames topic (``mqtt_frames.publish_head``)."""
    state: LaneState
    notify_fd: int
    """systemd's notify socket for the watchdog (-1: none)."""
    watchdog_s: float
    """The watchdog's ping interval (0: none)."""
    next_ping: float
    heartbeat_s: float


def wanted() -> bool:
    """Whether the daemon uses the reader thread: built, and not turned off."""
    return Stream is not None and os.environ.get(ENV, "").strip().lower() != "off"


class ReaderThread:
    """The reader thread of one live pipeline (see the module's docstring)."""

    def __init__(
        self,
        lane: SteadyLane,
        sink: MqttSink,
        notifier: Notifier,
        *,
        silence_timeout_s: float,
    ) -> None:
        assert Stream is not None
        self._lane = lane
        self._sink = sink
        self._notifier = notifier
        keepalive = sink.options.keepalive_s
        self._heartbeat_s = min(
            HEARTBEAT_S, silence_timeout_s / 4, keepalive / 4 if keepalive else HEARTBEAT_S
        )
        self._c: Stream | None = Stream(lane.c, fixed_headers())
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(self._c.wake_fd, self._woken)
        self._link: SerialLink | None = None
        self._settling = False
        """While results are settled: what was declined is fed on, which may come back to
        :meth:`lend`; the caller of :meth:`reclaim` wants the port, so no grant then."""
        self.lends = 0
        """Grants so far."""
        self.frames = 0
        """Frames the thread took."""

    def lend(self, link: SerialLink, state: LaneState) -> bool:
        """Lend the thread ``link``'s port and the sink's socket, if the sink can spare it;
        ``state``: :meth:`Pipeline.lane_state` (not ``None``), which the caller checked."""
        c = self._c
        if c is None or self._link is not None or self._settling:
            return False
        lent = self._sink.lend_socket()
        if lent is None:
            return False
        sock_fd, head = lent
        n = self._notifier
        interval = n.watchdog_interval_s
        link.lend(self.reclaim)
        c.grant(Grant(link.fd, sock_fd, head, state, n.watchdog_fd(), interval or 0.0,
                      n.next_ping, self._heartbeat_s))  # fmt: skip
        self._link = link
        self.lends += 1
        return True

    def reclaim(self) -> None:
        """Take the port and the socket back now, with the thread's results (it finishes the
        read in hand first: microseconds)."""
        if self._c is not None and self._link is not None:
            self._c.pause()
            self._settle()

    def close(self) -> None:
        """Reclaim, and end the thread."""
        self.reclaim()
        c, self._c = self._c, None  # no more grants
        if c is not None:
            self._loop.remove_reader(c.wake_fd)
            del c  # its deallocation joins the thread

    def stats(self) -> dict[str, int]:
        return {"lends": self.lends, "frames": self.frames}

    def _woken(self) -> None:
        assert self._c is not None
        try:
            os.read(self._c.wake_fd, 8)
        except BlockingIOError:
            return
        self._settle()

    def _settle(self) -> None:
        assert self._c is not None
        got = self._c.settle()
        if got is None or self._link is None:
            return
        self._settling = True
        try:
            self._apply(self._link, got)
        finally:
            self._settling = False

    def _apply(self, link: SerialLink, got: Settled) -> None:
        """The thread's results into the Python objects; then what it left undone."""
        self._link = None
        st = got.lane
        if got.frames:
            self._lane.advance(got.frames, st.last_ts, st.ts_epoch, st.last_time)
            self.frames += got.frames
        now = self._lane.ready()
        assert now is not None and now[:2] == (st.next_seq, st.last_fc), "the lane lost count"
        if self._notifier.watchdog_interval_s is not None:
            self._notifier.next_ping = got.next_ping
        # The rest of an unfinished write before anything else goes into the socket (a ping).
        if (u := got.unsent) is not None:
            self._sink.finish_lent(u.packets, u.written, u.payloads, u.t)
        self._sink.settle_lent(got.sent, got.latencies)
        link.take_back(got.bytes_read, got.last_read)
        if got.reason == Park.EOF:
            link.lose("end of file (device gone)")
        elif got.reason in (Park.READ_ERROR, Park.POLL_ERROR):
            link.lose(f"read failed: {os.strerror(got.error)}")
        elif (d := got.declined) is not None:
            link.deliver(d.data, d.t)
