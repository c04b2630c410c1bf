"""The serial port: open, set up the device, stream chunks with their receive time, survive loss.

Reading is an fd reader of our own on the descriptor pyserial opened (``loop.add_reader``), not
the ``pyserial-asyncio-fast`` transport. pyserial still does what it is good at, opening the
node (``O_NOCTTY``, raw termios, baud and parity, the DTR/RTS ioctls that a pty refuses,
``flock`` for exclusive use); after that, each readiness callback does one ``os.read`` of
whatever the kernel holds and stamps it with ``time.monotonic()`` right there. The transport
would cap reads at 1024 bytes, add a protocol object and a buffer copy, and hide the moment of
the read, which is the one number the pipeline's timing model needs. Unplug shows up the same
way on both: ``EIO`` from ``read``, which here simply ends the link.

:class:`SerialInput` is the supervisor: it opens the port, plays the driver's ``setup()``
steps checking every reply, streams, and when the link is lost (``EIO``, end of file, or no
data for ``silence_timeout_s``, which is also what a device reset looks like: it falls back to
its power-up state and stops streaming) it reopens with exponential backoff and sets the
device up again, forever, until stopped. Only the first start-up fails hard, so that a wrong
port or a device that does not answer is reported at once with a non-zero exit.

The same supervisor serves a tracker on USB (``usb_input.py``): :func:`open_link` picks the
link by the port's name, and both offer what :class:`Link` says.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import serial

from mocapd.drivers.base import SetupStep, UnexpectedReply
from mocapd.drivers.usb_ids import is_usb_port
from mocapd.live.sdnotify import Notifier
from mocapd.pipeline.chain import READ_MAX_BYTES

log = logging.getLogger(__name__)

Parity = Literal["none", "even", "odd"]
_PARITY = {"none": serial.PARITY_NONE, "even": serial.PARITY_EVEN, "odd": serial.PARITY_ODD}

ChunkHandler = Callable[[bytes, float], None]
SetupTap = Callable[[Literal["sent", "received"], bytes, float], None]
"""Sees every byte of a set-up (or stop) sequence, each write and read with its host time:
what ``mocapd record`` keeps so that a capture has the replies too."""


class SerialError(Exception):
    """The port cannot be used: it cannot be opened, or the device did not answer as expected.

    The message names the port and, for a set-up failure, the command and the expected reply.
    """


@dataclass(frozen=True, slots=True)
class PortSettings:
    """Where the tracker is and how its line is set."""

    path: str
    baud: int
    parity: Parity = "none"
    driver: str = ""
    """The driver whose device a USB port (``usb``, ``usb:VID:PID``...) looks for."""


class Link(Protocol):
    """An open connection to the device, serial (:class:`SerialLink`) or USB
    (``usb_input.UsbLink``): chunks go to ``consumer`` with their read time."""

    settings: PortSettings
    consumer: ChunkHandler | None
    bytes_read: int
    last_read: float
    hint: str
    """What to check when the device does not answer (for the set-up's error message)."""

    async def write(self, data: bytes) -> None: ...

    def close(self) -> None: ...

    @property
    def closed(self) -> bool: ...


def open_link(settings: PortSettings, on_lost: Callable[[str], None]) -> Link:
    """The link the port names: USB (``usb...``) or a serial device."""
    if is_usb_port(settings.path):
        from mocapd.live.usb_input import UsbLink

        return UsbLink(settings, on_lost)
    return SerialLink(settings, on_lost)


class SerialLink:
    """One open port, read by an fd reader; chunks go to whatever ``consumer`` is set."""

    def __init__(self, settings: PortSettings, on_lost: Callable[[str], None]) -> None:
        self.settings = settings
        try:
            self._serial = serial.Serial(
                settings.path,
                baudrate=settings.baud,
                parity=_PARITY[settings.parity],
                bytesize=serial.EIGHTBITS,
                stopbits=serial.STOPBITS_ONE,
                timeout=0,
                write_timeout=0,
                exclusive=True,
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise SerialError(f"{settings.path}: cannot open the port: {exc}") from None
        self._fd = self._serial.fileno()
        self.hint = f"is the tracker on, at {settings.baud} baud, on this port?"
        self._on_lost = on_lost
        self._loop = asyncio.get_running_loop()
        self._closed = False
        self.consumer: ChunkHandler | None = None
        self.bytes_read = 0
        self.last_read = time.monotonic()
        self._reclaim: Callable[[], None] | None = None
        """Set while the reader thread has the port (:meth:`lend`)."""
        self._loop.add_reader(self._fd, self._readable)

    def _readable(self) -> None:
        try:
            data = os.read(self._fd, READ_MAX_BYTES)
        except BlockingIOError:
            return
        except OSError as exc:
            self.lose(f"read failed: {exc.strerror or exc}")
            return
        if not data:
            self.lose("end of file (device gone)")
            return
        self.deliver(data, time.monotonic())

    def deliver(self, data: bytes, t: float) -> None:
        """Bytes read from the port at ``t`` (here, or by the reader thread) to the consumer."""
        self.bytes_read += len(data)
        self.last_read = t
        if self.consumer is not None:
            self.consumer(data, t)

    def lose(self, reason: str) -> None:
        """The port failed (read error, end of file): close it and say so."""
        if not self._closed:
            self.close()
            self._on_lost(reason)

    @property
    def fd(self) -> int:
        return self._fd

    def lend(self, reclaim: Callable[[], None]) -> None:
        """The reader thread (``stream.py``) reads the port from now on, and ``reclaim`` takes
        it back (:meth:`close` calls it first); the loop's reader is off meanwhile."""
        self._reclaim = reclaim
        self._loop.remove_reader(self._fd)

    def take_back(self, bytes_read: int, last_read: float) -> None:
        """The reader thread read ``bytes_read`` bytes, the last at ``last_read`` (0: none):
        the loop reads the port again."""
        self._reclaim = None
        self.bytes_read += bytes_read
        if last_read:
            self.last_read = last_read
        if not self._closed:
            self._loop.add_reader(self._fd, self._readable)

    async def write(self, data: bytes) -> None:
        """Write all of ``data``; waits for the kernel buffer, never blocks the loop."""
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._fd, view)
            except BlockingIOError:
                n = 0
            except OSError as exc:
                if exc.errno == errno.EINTR:
                    continue
                raise SerialError(f"{self.settings.path}: write failed: {exc}") from None
            view = view[n:]
            if view:
                await self._writable()

    async def _writable(self) -> None:
        ready: asyncio.Future[None] = self._loop.create_future()
        self._loop.add_writer(self._fd, ready.set_result, None)
        try:
            await ready
        finally:
            self._loop.remove_writer(self._fd)

    def close(self) -> None:
        if self._reclaim is not None:
            self._reclaim()
        if self._closed:
            return
        self._closed = True
        self._loop.remove_reader(self._fd)
        with contextlib.suppress(OSError, serial.SerialException):
            self._serial.close()

    @property
    def closed(self) -> bool:
        return self._closed


async def play_steps(
    link: Link, steps: Sequence[SetupStep], tap: SetupTap | None = None
) -> tuple[bytes, float]:
    """Send each step, check its reply, wait its settle time; return what came after the last.

    Bytes that arrive before a command is sent are not its reply (a device still streaming
    from an earlier run, the tail of the previous reply) and are discarded. What arrives after
    the last step is the start of the stream, returned with its receive time so that nothing
    of it is lost.
    """
    received = bytearray()
    arrived = asyncio.Event()
    last_t = time.monotonic()

    def collect(data: bytes, t: float) -> None:
        nonlocal last_t
        if tap is not None:
            tap("received", data, t)
        received.extend(data)
        last_t = t
        arrived.set()

    link.consumer = collect
    port = link.settings.path
    for step in steps:
        received.clear()
        if tap is not None:
            tap("sent", step.send, time.monotonic())
        await link.write(step.send)
        if step.expect is not None:
            used = await _await_reply(link, step, received, arrived)
            del received[:used]
        if step.settle_s > 0:
            await asyncio.sleep(step.settle_s)
        if link.closed:
            raise SerialError(f"{port}: the port closed during {step.description}")
    link.consumer = None
    return bytes(received), last_t


async def _await_reply(
    link: Link, step: SetupStep, received: bytearray, arrived: asyncio.Event
) -> int:
    assert step.expect is not None
    port = link.settings.path
    deadline = time.monotonic() + step.timeout_s
    while True:
        try:
            used = step.expect(bytes(received))
        except UnexpectedReply as exc:
            raise SerialError(
                f"{port}: {step.description}: expected {step.expect.description}, "
                f"got {_show(received)}: {exc}"
            ) from None
        if used is not None:
            return used
        left = deadline - time.monotonic()
        if left <= 0 or link.closed:
            got = f"got only {_show(received)}" if received else "got no answer at all"
            raise SerialError(
                f"{port}: no answer to {step.description} within {step.timeout_s:g} s: "
                f"expected {step.expect.description}, {got} ({link.hint})"
            )
        arrived.clear()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(arrived.wait(), timeout=left)


def _show(data: bytes | bytearray, limit: int = 40) -> str:
    head = bytes(data[:limit])
    return f"{len(data)} bytes {head!r}{'...' if len(data) > limit else ''}"


DeviceState = Literal["starting", "streaming", "reconnecting", "stopped"]
StateHandler = Callable[[DeviceState, str], None]


class SerialInput:
    """Keeps a configured, streaming device behind ``on_chunk``, whatever happens to the line."""

    def __init__(
        self,
        port: PortSettings,
        setup: Sequence[SetupStep],
        stop: Sequence[SetupStep],
        *,
        on_chunk: ChunkHandler,
        on_state: StateHandler,
        on_reset: Callable[[], None],
        silence_timeout_s: float,
        backoff_s: tuple[float, float],
        notifier: Notifier,
        on_setup_io: SetupTap | None = None,
    ) -> None:
        self.port = port
        self._tap = on_setup_io
        self._setup = list(setup)
        self._stop = list(stop)
        self._on_chunk = on_chunk
        self._on_state = on_state
        self._on_reset = on_reset
        self._silence_s = silence_timeout_s
        self._backoff = backoff_s
        self._notifier = notifier
        self._link: Link | None = None
        self._lost = asyncio.Event()
        self._lost_reason = ""
        self._stopping = asyncio.Event()
        self.reopens = 0
        """Times the link was lost and set up again."""
        self.losses: dict[str, int] = {}
        """Why links were lost, counted by kind (``read failed``, ``silence`` ...)."""
        self.bytes_read = 0

    @property
    def streaming(self) -> bool:
        return self._link is not None and not self._link.closed

    async def start(self) -> None:
        """Open and set up the device once; raises :class:`SerialError` on any failure."""
        self._on_state("starting", self.port.path)
        await self._open_and_setup(self._setup)

    async def _open_and_setup(self, steps: Sequence[SetupStep]) -> None:
        link = open_link(self.port, self._link_lost)
        try:
            head, t = await play_steps(link, steps, self._tap)
        except BaseException:
            link.close()
            raise
        self._lost.clear()
        self._link = link
        link.consumer = self._chunk
        if head:
            self._chunk(head, t)
        self._on_state("streaming", self.port.path)

    def _chunk(self, data: bytes, t: float) -> None:
        self._notifier.watchdog(t)
        self._on_chunk(data, t)

    def _link_lost(self, reason: str) -> None:
        self._lost_reason = reason
        self._lost.set()

    async def run(self) -> None:
        """Watch the link; on loss, reopen with backoff until it streams again. Until stopped."""
        while not self._stopping.is_set():
            await self._watch()
            if self._stopping.is_set():
                return
            await self._recover()

    async def _watch(self) -> None:
        """Return when the link is lost (read error, EOF, silence) or a stop is asked."""
        while not self._lost.is_set() and not self._stopping.is_set():
            link = self._link
            assert link is not None
            quiet = time.monotonic() - link.last_read
            if quiet >= self._silence_s:
                link.close()
                self._link_lost(f"silence: no data for {quiet:.1f} s")
                break
            waiter = asyncio.ensure_future(self._lost.wait())
            stopper = asyncio.ensure_future(self._stopping.wait())
            await asyncio.wait(
                [waiter, stopper],
                timeout=self._silence_s - quiet + 0.01,
                return_when=asyncio.FIRST_COMPLETED,
            )
            waiter.cancel()
            stopper.cancel()

    async def _recover(self) -> None:
        reason = self._lost_reason
        kind = reason.split(":", 1)[0]
        self.losses[kind] = self.losses.get(kind, 0) + 1
        if self._link is not None:
            self.bytes_read += self._link.bytes_read
            self._link.close()
            self._link = None
        log.warning("%s: link lost (%s); reopening", self.port.path, reason)
        self._on_reset()
        self._on_state("reconnecting", reason)
        delay, max_delay = self._backoff
        while not self._stopping.is_set():
            await self._sleep(delay)
            if self._stopping.is_set():
                return
            try:
                # A step taken once (a boresight) is not redone at whatever pose the sensor
                # has now: the device keeps it unless it was power-cycled.
                await self._open_and_setup([s for s in self._setup if not s.once])
            except SerialError as exc:
                log.warning("%s (retrying in %.1f s)", exc, min(delay * 2, max_delay))
                self._on_state("reconnecting", str(exc))
                delay = min(delay * 2, max_delay)
                continue
            self.reopens += 1
            log.info("%s: streaming again", self.port.path)
            return

    async def _sleep(self, seconds: float) -> None:
        """Back off, still pinging the watchdog: trying to reopen is the reader's work."""
        deadline = time.monotonic() + seconds
        step = self._notifier.watchdog_interval_s or seconds
        while (left := deadline - time.monotonic()) > 0 and not self._stopping.is_set():
            self._notifier.watchdog()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stopping.wait(), timeout=min(left, step))
        self._notifier.watchdog()

    async def stop(self) -> None:
        """Tell the device to stop streaming (best effort) and close the port."""
        self._stopping.set()
        link, self._link = self._link, None
        if link is None or link.closed:
            self._on_state("stopped", "")
            return
        self.bytes_read += link.bytes_read
        try:
            await asyncio.wait_for(play_steps(link, self._stop, self._tap), timeout=5)
        except (SerialError, TimeoutError) as exc:
            log.warning("%s: could not stop the device cleanly: %s", self.port.path, exc)
        link.close()
        self._on_state("stopped", "")

    @property
    def link(self) -> SerialLink | None:
        """The open serial link while streaming (``None`` while reconnecting or stopped, and
        for a USB link, whose handle stays with its own thread)."""
        link = self._link
        return link if isinstance(link, SerialLink) and not link.closed else None

    def total_bytes(self) -> int:
        return self.bytes_read + (self._link.bytes_read if self._link is not None else 0)
