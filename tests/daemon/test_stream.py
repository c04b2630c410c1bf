"""The reader thread's C half (``_lane.c``'s ``Stream``) on a real pty and a real socket.

The test plays the event loop's part: it lends the thread the pty's port and one end of a
socket pair whenever the daemon would (the lane ready, nothing to poll for), writes each read
of a stream into the pty, and reads the PUBLISH packets the thread writes from the other end;
when the thread parks, it settles as ``stream.py`` does and feeds what was declined to the
Python path. The payloads and the pipeline's state must be those of the same stream fed to
the loop's path (``test_lane.feed``), bit for bit; and each way the thread parks (a declined
read, a socket that takes only part, a read error, a pause, the heartbeat) must say so.
"""

from __future__ import annotations

import os
import select
import socket
import time
import tty
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import pytest
from test_lane import N_ST, assert_same_state, config, feed, stream, with_bytes

from mocapd.config import parse_config
from mocapd.fastpath.lane import LaneState
from mocapd.fastpath.stream import Grant, Park, Stream
from mocapd.live.mqtt_frames import fixed_headers, publish_head, publish_packets
from mocapd.pipeline.chain import Pipeline
from mocapd.pipeline.wire import decode

if TYPE_CHECKING:
    from mocapd.fastpath._lane import Settled

needs_stream = pytest.mark.skipif(Stream is None, reason="the _lane extension is not built")

HEAD = publish_head("mocap/test/frames")
CFG = config(extra=", max_delay_s: 30.0")  # no hold deadline on a slow machine
PAUSED, HEARTBEAT, DECLINED, UNSENT, READ_ERROR, EOF = (
    Park.PAUSED,
    Park.HEARTBEAT,
    Park.DECLINED,
    Park.UNSENT,
    Park.READ_ERROR,
    Park.EOF,
)


def packets_payloads(data: bytes) -> list[bytes]:
    """The payloads of consecutive QoS 0 PUBLISH packets on ``HEAD``'s topic."""
    out, i = [], 0
    while i < len(data):
        assert data[i] == 0x30, "not a QoS 0 PUBLISH"
        i, remaining, shift = i + 1, 0, 0
        while True:
            b = data[i]
            i += 1
            remaining |= (b & 0x7F) << shift
            shift += 7
            if not b & 0x80:
                break
        assert data[i : i + len(HEAD)] == HEAD
        out.append(data[i + len(HEAD) : i + remaining])
        i += remaining
    return out


@dataclass
class Rig:
    """A pipeline, its thread, a pty (the port) and a socket pair (the broker's side: ``peer``)."""

    pipeline: Pipeline
    c: Any
    master: int
    port: int
    sock: socket.socket
    peer: socket.socket
    heartbeat_s: float = 30.0
    published: list[bytes] = field(default_factory=list)
    parks: list[Settled] = field(default_factory=list)
    taken: int = 0
    """Frames the thread's lane took."""
    taken_loop: int = 0
    """Frames the lane took on the loop's path (while frames are held, the thread is not lent)."""
    lent: bool = False

    def feed(self, data: bytes) -> None:
        """One read of the device: through the thread if lent, else the loop's path."""
        if self.lent:
            os.write(self.master, data)
            self._outcome()
        else:
            t = time.monotonic()
            self._loop_path(data, t)
        self.lend()

    def reclaim(self) -> None:
        """What ``ReaderThread.reclaim`` does: park the thread now, and settle."""
        if self.lent:
            self.c.pause()
            self.settle()

    def lend(self) -> None:
        p = self.pipeline
        t = time.monotonic()
        if not self.lent and p.next_deadline(t, t + 1.0) is None:
            state = p.lane_state()
            if state is not None:
                self.c.grant(Grant(self.port, self.sock.fileno(), HEAD, state, -1, 0.0, 0.0,
                                   self.heartbeat_s))  # fmt: skip
                self.lent = True

    def _loop_path(self, data: bytes, t: float) -> None:
        p = self.pipeline
        before = p.stats["steady_lane_frames"]
        self.published += [m.payload for m in p.poll(t) + p.feed(data, t)]
        self.taken_loop += p.stats["steady_lane_frames"] - before

    def _outcome(self) -> None:
        """Wait until the read just written came out as packets or parked the thread."""
        while True:
            ready, _, _ = select.select([self.peer, self.c.wake_fd], [], [], 10)
            assert ready, "the thread neither wrote nor parked"
            if self.peer in ready:
                self.published += packets_payloads(self.peer.recv(1 << 20))
                return
            if self._woken() is not None:
                return

    def wait_park(self) -> Settled:
        while True:
            ready, _, _ = select.select([self.c.wake_fd], [], [], 10)
            assert ready, "the thread did not park"
            got = self._woken()
            if got is not None:
                return got

    def _woken(self) -> Settled | None:
        """As ``ReaderThread._woken``: a wake-up left from a park settled since finds none."""
        os.read(self.c.wake_fd, 8)
        return self.settle() if self.lent else None

    def settle(self) -> Settled | None:
        """What ``stream.ReaderThread._settle`` does with the thread's results (``None``: it
        has not parked)."""
        got = self.c.settle()
        if got is None:
            return None
        self.lent = False
        self.parks.append(got)
        unsent, st = got.unsent, got.lane
        assert got.frames == got.sent + (len(unsent.payloads) if unsent else 0)
        lane = self.pipeline.steady_lane
        assert lane is not None
        if got.frames:
            lane.advance(got.frames, st.last_ts, st.ts_epoch, st.last_time)
            self.taken += got.frames
        assert self.pipeline.lane_state() is not None
        if unsent is not None:
            self.published += unsent.payloads
        if got.declined is not None:
            self._loop_path(got.declined.data, got.declined.t)
        return got


@contextmanager
def rig(cfg: str = CFG, sndbuf: int | None = None, heartbeat_s: float = 30.0) -> Iterator[Rig]:
    p = Pipeline(parse_config(cfg))
    assert p.steady_lane is not None
    master, port = os.openpty()
    tty.setraw(port)
    os.set_blocking(port, False)
    sock, peer = socket.socketpair()
    if sndbuf is not None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, sndbuf)
    sock.setblocking(False)
    r = Rig(p, Stream(p.steady_lane.c, fixed_headers()), master, port, sock, peer, heartbeat_s)
    try:
        yield r
    finally:
        if r.lent:
            r.c.pause()
            r.c.settle()
        r.c = None  # joins the thread
        for fd in (master, port):
            os.close(fd)
        sock.close()
        peer.close()


@contextmanager
def through_the_thread(chunks: list[tuple[float, bytes]]) -> Iterator[Rig]:
    """``chunks`` through the rig's thread, which is reclaimed after the last: it published and
    stored what the loop alone makes of them (asserted), and the rig is there to look at."""
    loop, messages = feed(CFG, chunks, steady_lane=True)
    with rig() as r:
        for _, data in chunks:
            r.feed(data)
        r.reclaim()
        assert r.published == [m.payload for m in messages]
        # Arrival times are the thread's clock's (and the longest hold, which they time).
        assert_same_state(r.pipeline, loop, ignore=("arrival", "max_hold_s"))
        yield r


@needs_stream
@pytest.mark.parametrize("seed", range(3))
def test_the_thread_publishes_and_stores_what_the_loop_does(seed: int) -> None:
    chunks = stream(CFG, seed)
    with through_the_thread(chunks) as r:
        # Every read the lane takes is the thread's, but for those that come while frames are
        # held for a gap: the rig lends the thread whenever it may.
        assert r.taken + r.taken_loop == r.pipeline.stats["steady_lane_frames"]
        assert r.taken > 0
        assert DECLINED in {p[0] for p in r.parks} <= {DECLINED, PAUSED}


@needs_stream
def test_a_sensor_at_rest_with_a_record_start_in_its_values_parks_the_thread_once() -> None:
    """The last station at rest, the start bytes ``LY`` and no header in each of its records
    (``test_lane.test_record_starts_inside_a_sensor_at_rest``): the thread parks on the first
    such read, the loop's feed has the framing judge the start and tells the lane, and the
    thread takes every read after it (the park before is the one of every stream: the lane
    learns the headers from that read)."""
    clean = stream(CFG, seed=4, n=120, faults=False, reads=(1,), still=(N_ST,))
    chunks = [with_bytes(c, b"LY\x00\x42", len(clean[0][1])) for c in clean]
    with through_the_thread(chunks) as r:
        assert [p[0] for p in r.parks] == [DECLINED, DECLINED, PAUSED]
        assert r.taken == len(chunks) - 3  # numbering started, headers learned, start judged


@needs_stream
def test_a_write_the_socket_takes_only_in_part_parks_with_the_rest() -> None:
    with rig(sndbuf=4096) as r:
        for _, data in CLEAN:  # nobody reads the peer: the socket fills up
            if not r.lent:
                r.feed(data)
                continue
            os.write(r.master, data)
            if select.select([r.c.wake_fd], [], [], 0.02)[0]:
                parked = r.wait_park()
                if parked.reason == UNSENT:
                    break
                r.lend()
        else:
            pytest.fail("the socket took every write")
        unsent = parked.unsent
        assert unsent is not None
        packets, written, payloads = unsent.packets, unsent.written, unsent.payloads
        assert packets == publish_packets(HEAD, payloads)  # the framing is Python's
        assert 0 <= written < len(packets)
        assert parked.frames == parked.sent + len(payloads)
        # What the socket did take is whole packets and then the start of ``packets``.
        got = b""
        while select.select([r.peer], [], [], 0.1)[0]:
            got += r.peer.recv(1 << 20)
        assert got.endswith(packets[:written])
        # Every frame once, in order: the loop's, the thread's whole packets, the rest.
        sent_whole = packets_payloads(got[: len(got) - written])
        assert len(sent_whole) == r.taken - len(payloads)
        seqs = [decode(p).seq for p in r.published[: -len(payloads)] + sent_whole + payloads]
        assert sorted(seqs) == list(range(len(seqs)))
        assert [decode(p).seq for p in sent_whole + payloads] == seqs[-r.taken :]


CLEAN = stream(CFG, seed=5, faults=False)


@contextmanager
def lent_rig(heartbeat_s: float = 30.0) -> Iterator[Rig]:
    """A rig whose thread has the port, after the first reads of a clean stream."""
    with rig(heartbeat_s=heartbeat_s) as r:
        for _, data in CLEAN[:10]:
            r.feed(data)
        assert r.lent
        yield r


@needs_stream
def test_a_device_gone_parks_and_says_why() -> None:
    with lent_rig() as r:
        os.close(r.master)
        r.master = os.open("/dev/null", os.O_RDONLY)  # closed again by the rig
        parked = r.wait_park()
        reason, error = parked.reason, parked.error
        # A pty whose other side closed reads as end of file here (EIO on some kernels).
        assert (reason, error) == (EOF, 0) or (reason == READ_ERROR and error != 0)


@needs_stream
def test_pause_parks_at_once_and_the_lane_is_the_threads_meanwhile() -> None:
    with lent_rig() as r:
        lane = r.pipeline.steady_lane
        assert lane is not None
        with pytest.raises(RuntimeError, match="reader thread"):
            lane.c.feed(CLEAN[10][1], 0.0, LaneState(0, 0, 0, 0, 0.0, 0))
        r.c.pause()
        got = r.settle()
        assert got is not None and got.reason == PAUSED
        for _, data in CLEAN[10:20]:  # the loop's, then lent again
            r.feed(data)
        assert r.lent


@needs_stream
def test_the_heartbeat_parks_a_quiet_thread() -> None:
    with lent_rig(heartbeat_s=0.05) as r:
        assert r.wait_park().reason == HEARTBEAT  # within its 10 s
