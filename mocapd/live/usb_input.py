"""A tracker on USB: the same set-up and stream as on a serial port, over two bulk endpoints.

A LIBERTY or PATRIOT on USB is not a serial port (no CDC-ACM, no FTDI): it is a vendor
device whose bulk OUT endpoint takes the RS-232 commands and whose bulk IN endpoint sends the
RS-232 records, read here with pyusb over libusb 1.0 (the optional ``usb`` extra). Only the
transport differs: :class:`UsbLink` offers what :class:`~mocapd.live.serial_input.SerialLink`
does, so the supervisor (:class:`~mocapd.live.serial_input.SerialInput`: set-up, silence,
reconnect with backoff), the drivers and ``record`` are the same for both.

As the open drivers do (``usb-transport.md``): the input is drained on open; reads use a short
timeout (:data:`READ_TIMEOUT_MS`), a timeout being no data; a write whose length is an exact
multiple of the endpoint's packet size is followed by a zero-length packet, so the device
sees the transfer end; and one thread owns the handle: it reads, writes what the loop queued
between reads, and hands each read to the loop with the time it was read. ENODEV or EIO (the
device unplugged) loses the link like EIO on a serial port.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

from mocapd.drivers.usb_ids import USB_MODELS, UsbModel, UsbPort, models_for, parse_usb_port
from mocapd.live.serial_input import ChunkHandler, PortSettings, SerialError

log = logging.getLogger(__name__)

READ_TIMEOUT_MS = 50
"""VRPN's and PiTerm's read timeout: short enough that a queued write waits little, long
enough that an idle device costs no CPU."""
WRITE_TIMEOUT_MS = 1000
"""Shadow's write timeout: a device that takes no command for a second is not there."""
READ_SIZE = 16384
"""Bytes asked per read: a 16-station frame fits many times; a multiple of every packet size."""
DRAIN_READS = 256
"""At most this many reads on open to empty what an earlier run left streaming."""
DRAIN_TIMEOUT_MS = 20
GONE = frozenset({errno.ENODEV, errno.EIO, errno.ENOENT, errno.EPIPE})
"""What a device that went away answers (libusb's NO_DEVICE, IO, NOT_FOUND, PIPE)."""


def _usb() -> Any:
    """pyusb, or a :class:`SerialError` saying how to get it."""
    try:
        import usb.core
        import usb.util
    except ImportError:
        raise SerialError(
            "tracker.port: usb needs pyusb and libusb 1.0: pip install 'mocapd[usb]' "
            "(and the system's libusb-1.0-0)"
        ) from None
    return usb


def find_device(port: UsbPort, driver: str) -> tuple[Any, UsbModel]:
    """The device ``port`` names among ``driver``'s USB models, with its model.

    A device still at its pre-firmware product ID gets a :class:`SerialError` that says so
    and what to do: mocapd cannot load the vendor's firmware (it is not ours to ship).
    """
    usb = _usb()
    models = models_for(driver)
    try:
        devices = list(usb.core.find(find_all=True))
    except usb.core.NoBackendError:
        raise SerialError(
            f"{port.text}: no libusb 1.0 found (install the system's libusb-1.0-0)"
        ) from None
    except usb.core.USBError as exc:
        raise SerialError(f"{port.text}: cannot list the USB devices: {exc}") from None
    by_id = {(m.vid, m.pid): m for m in models}
    waiting = {(m.vid, m.pre_firmware_pid): m for m in USB_MODELS}
    unready: list[tuple[Any, UsbModel]] = []
    for dev in devices:
        ident = (dev.idVendor, dev.idProduct)
        if port.bus_address is not None and (dev.bus, dev.address) != port.bus_address:
            continue
        if port.ident is not None and ident != port.ident and ident not in waiting:
            continue
        model = by_id.get(ident)
        if model is not None:
            return dev, model
        if ident in waiting:
            unready.append((dev, waiting[ident]))
    if unready:
        dev, m = unready[0]
        raise SerialError(
            f"{port.text}: found a {m.name} at {m.vid:04x}:{m.pre_firmware_pid:04x} (bus "
            f"{dev.bus:03d} device {dev.address:03d}) still without its firmware: it becomes "
            f"{m.ident} once the vendor's {m.firmware} is loaded with fxload, which the lab's "
            "udev rule does on plug-in (the file is on the Polhemus driver CD; mocapd does not "
            "ship it; see docs/usb.md)"
        )
    wanted = ", ".join(f"{m.ident} ({m.name})" for m in models)
    where = f" at bus/address {port.bus_address}" if port.bus_address else ""
    raise SerialError(f"{port.text}: no {driver} tracker on USB{where} (looked for {wanted})")


class UsbLink:
    """One open USB tracker: a thread that owns the handle, chunks to ``consumer`` on the loop."""

    def __init__(self, settings: PortSettings, on_lost: Callable[[str], None]) -> None:
        self.settings = settings
        self.hint = "is the tracker on, plugged in, its firmware loaded, and the device readable?"
        usb = _usb()
        self._usb = usb
        try:
            port = parse_usb_port(settings.path)
        except ValueError as exc:
            raise SerialError(f"tracker.port: {exc}") from None
        dev, model = find_device(port, settings.driver)
        self._dev = dev
        self._model = model
        self._loop = asyncio.get_running_loop()
        self._on_lost = on_lost
        self._closed = False
        self._stop = threading.Event()
        self._writes: queue.SimpleQueue[tuple[bytes, asyncio.Future[None]]] = queue.SimpleQueue()
        self.consumer: ChunkHandler | None = None
        self.bytes_read = 0
        self.last_read = time.monotonic()
        try:
            with contextlib.suppress(usb.core.USBError):
                if dev.get_active_configuration() is None:
                    dev.set_configuration()
            usb.util.claim_interface(dev, 0)
            self._packet = self._packet_size(model.out_ep)
            self._drain()
        except usb.core.USBError as exc:
            self._release()
            raise SerialError(f"{settings.path}: cannot open the {model.name}: {exc}") from None
        log.info(
            "%s: %s %s on bus %03d device %03d",
            settings.path, model.name, model.ident, dev.bus, dev.address,
        )  # fmt: skip
        self._thread = threading.Thread(target=self._run, name="usb-reader", daemon=True)
        self._thread.start()

    def _packet_size(self, endpoint: int) -> int:
        for intf in self._dev.get_active_configuration():
            for ep in intf:
                if ep.bEndpointAddress == endpoint:
                    return int(ep.wMaxPacketSize)
        return 512

    def _drain(self) -> None:
        """Empty what the device still holds (a stream left on by an earlier run)."""
        for _ in range(DRAIN_READS):
            try:
                self._dev.read(self._model.in_ep, READ_SIZE, DRAIN_TIMEOUT_MS)
            except self._usb.core.USBTimeoutError:
                return

    # -- the thread that owns the handle ---------------------------------------------------

    def _run(self) -> None:
        """Read until stopped or lost, then release the handle: only this thread touches it
        once started, so a close that cannot wait for a read stuck in libusb never frees the
        handle (and its file descriptor, which the next open may be given) under that read."""
        try:
            self._read()
        finally:
            self._release()

    def _read(self) -> None:
        dev, in_ep = self._dev, self._model.in_ep
        timeout_error = self._usb.core.USBTimeoutError
        usb_error = self._usb.core.USBError
        call = self._loop.call_soon_threadsafe
        while not self._stop.is_set():
            try:
                self._do_writes()
                data = dev.read(in_ep, READ_SIZE, READ_TIMEOUT_MS)
            except timeout_error:
                continue
            except usb_error as exc:
                if not self._stop.is_set():
                    call(self.lose, f"read failed: {_describe(exc)}")
                return
            t = time.monotonic()
            if data:
                call(self.deliver, bytes(data), t)

    def _do_writes(self) -> None:
        """Write what the loop queued; the futures learn how it went."""
        while True:
            try:
                data, done = self._writes.get_nowait()
            except queue.Empty:
                return
            try:
                self._dev.write(self._model.out_ep, data, WRITE_TIMEOUT_MS)
                if data and len(data) % self._packet == 0:
                    self._dev.write(self._model.out_ep, b"", WRITE_TIMEOUT_MS)  # ends it
            except self._usb.core.USBError as exc:
                error = SerialError(f"{self.settings.path}: write failed: {_describe(exc)}")
                self._loop.call_soon_threadsafe(_settle, done, error)
                if getattr(exc, "errno", None) in GONE:
                    raise
                continue
            self._loop.call_soon_threadsafe(_settle, done, None)

    # -- the loop's side (as SerialLink) ---------------------------------------------------

    def deliver(self, data: bytes, t: float) -> None:
        if self._closed:
            return
        self.bytes_read += len(data)
        self.last_read = t
        if self.consumer is not None:
            self.consumer(data, t)

    def lose(self, reason: str) -> None:
        if not self._closed:
            self.close()
            self._on_lost(reason)

    async def write(self, data: bytes) -> None:
        """Queue ``data`` for the handle's thread and wait until it is written."""
        if self._closed:
            raise SerialError(f"{self.settings.path}: write on a closed link")
        done: asyncio.Future[None] = self._loop.create_future()
        self._writes.put((data, done))
        await done

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=2 * READ_TIMEOUT_MS / 1000 + WRITE_TIMEOUT_MS / 1000)
            if self._thread.is_alive():
                log.warning(
                    "%s: a read is still inside libusb; the handle is released when it returns",
                    self.settings.path,
                )
        while True:  # writes never done: their waiters learn the link closed
            try:
                _, done = self._writes.get_nowait()
            except queue.Empty:
                break
            _settle(done, SerialError(f"{self.settings.path}: the link closed"))

    def _release(self) -> None:
        with contextlib.suppress(self._usb.core.USBError):
            self._usb.util.release_interface(self._dev, 0)
        with contextlib.suppress(self._usb.core.USBError):
            self._usb.util.dispose_resources(self._dev)

    @property
    def closed(self) -> bool:
        return self._closed


def _settle(done: asyncio.Future[None], error: BaseException | None) -> None:
    if done.done():
        return
    if error is None:
        done.set_result(None)
    else:
        done.set_exception(error)


def _describe(exc: Exception) -> str:
    """pyusb's message; libusb's own says "it may have been disconnected" for ENODEV."""
    return str(exc)
