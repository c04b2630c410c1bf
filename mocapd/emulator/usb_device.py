"""A fake USB tracker under umockdev: an emulated device's pty, carried on two bulk endpoints.

``mocapd emulate`` plays a tracker on a pty (device model, clock, faults). This puts that pty
behind a USB device that real libusb (and so pyusb and ``mocapd run`` with ``tracker.port:
usb``) can open, with no USB in the kernel: umockdev fakes the kernel's usbdevfs, and the
ioctls libusb makes come here. What the host writes to the OUT endpoint goes to the pty; what
the emulator sends fills the host's reads of the IN endpoint, as the device's bulk endpoint
would (a read with nothing to send stays in flight, as a device that NAKs).

* An unplug fault closes the emulator's pty: the device is then gone (reads in flight end
  with -ESHUTDOWN, then every request fails with ENODEV) until the emulator reopens the pty at
  its link (``--reopen-after``), when it is back on the bus at the next address.
* ``--pid`` plays the device at another product ID, e.g. a LIBERTY HS still at its
  pre-firmware ID 0f44:ff21.

Run it with Debian's ``/usr/bin/python3`` (its ``python3-gi`` provides umockdev's bindings)
and the project on ``PYTHONPATH``; it needs nothing of the project but the USB ID table. It
prints the testbed's root first: the program under test runs with ``UMOCKDEV_DIR`` set to it
and ``LD_PRELOAD=libumockdev-preload.so.0``. This process runs under that preload library too
(without ``UMOCKDEV_DIR``: the testbed it makes sets it): umockdev 0.17 sends the unplug and
replug uevents only from a preloaded process.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import select
import signal
import struct
import sys
import termios
import threading
import time
import tty
from collections import deque
from collections.abc import Callable
from typing import Any

from mocapd.drivers.usb_ids import USB_MODELS, UsbModel


def _ioc(direction: int, nr: int, size: int) -> int:
    return (direction << 30) | (size << 16) | (ord("U") << 8) | nr


URB_SIZE = 56
"""``struct usbdevfs_urb`` on a 64-bit host (no iso descriptors)."""
URB_HEAD = struct.Struct("=BBxxiIxxxxQii")
"""type, endpoint, status, flags, buffer pointer, buffer_length, actual_length."""
STATUS_AT, ACTUAL_AT, BUFFER_AT = 4, 28, 16
SUBMITURB = _ioc(2, 10, URB_SIZE)
DISCARDURB = _ioc(0, 11, 0)
REAPURB = _ioc(1, 12, 8)
REAPURBNDELAY = _ioc(1, 13, 8)
CLAIMINTERFACE = _ioc(2, 15, 4)
RELEASEINTERFACE = _ioc(2, 16, 4)
SETCONFIGURATION = _ioc(2, 5, 4)
CLEAR_HALT = _ioc(2, 21, 4)
RESET = _ioc(0, 20, 0)
RESETEP = _ioc(2, 3, 4)
GET_CAPABILITIES = _ioc(2, 26, 4)
CAP_ZERO_PACKET, CAP_BULK_CONTINUATION, CAP_NO_PACKET_SIZE_LIM = 0x01, 0x02, 0x04
CAP_REAP_AFTER_DISCONNECT = 0x10
IDLE_POLL_S = 0.002
"""An empty reap is answered after this long: libusb polls for completions, and an at-once
EAGAIN would make it spin."""
PACKET = 512
"""wMaxPacketSize of the high-speed bulk endpoints."""
BUS, FIRST_ADDRESS = 1, 2
"""A replug comes back at the next address, as on a real bus."""
FIFO_BYTES = 65536
"""What the device holds for a host that does not read (about 0.4 s of 16 stations); more is
dropped, as a device whose buffer is full drops it, rather than queued for ever (a host that
comes back would then get seconds of old records after its set-up commands)."""


def descriptors(model: UsbModel, pid: int) -> bytes:
    """Device, configuration, interface and the two bulk endpoint descriptors."""
    device = struct.pack(
        "<BBHBBBBHHHBBBB", 18, 1, 0x0200, 0, 0, 0, 64, model.vid, pid, 0x0100, 1, 2, 0, 1
    )
    interface = struct.pack("<BBBBBBBBB", 9, 4, 0, 0, 2, 0xFF, 0, 0, 0)
    out_ep = struct.pack("<BBBBHB", 7, 5, model.out_ep, 2, PACKET, 0)
    in_ep = struct.pack("<BBBBHB", 7, 5, model.in_ep, 2, PACKET, 0)
    total = 9 + len(interface) + len(out_ep) + len(in_ep)
    config = struct.pack("<BBHBBBBB", 9, 2, total, 1, 1, 0, 0x80, 50)
    return device + config + interface + out_ep + in_ep


SYSFS_PATH = f"/devices/pci0000:00/usb{BUS}/{BUS}-1"


def devnode(address: int) -> str:
    return f"/dev/bus/usb/{BUS:03d}/{address:03d}"


def sysfs_entry(model: UsbModel, pid: int, address: int) -> str:
    node = devnode(address)[len("/dev/") :]
    return (
        f"P: {SYSFS_PATH}\n"
        f"N: {node}\n"
        "E: SUBSYSTEM=usb\n"
        "E: DEVTYPE=usb_device\n"
        f"E: DEVNAME=/dev/{node}\n"
        f"E: BUSNUM={BUS:03d}\n"
        f"E: DEVNUM={address:03d}\n"
        f"E: PRODUCT={model.vid:x}/{pid:x}/100\n"
        "A: bConfigurationValue=1\\n\n"
        f"A: busnum={BUS}\\n\n"
        f"A: devnum={address}\\n\n"
        "A: speed=480\\n\n"
        f"A: idVendor={model.vid:04x}\\n\n"
        f"A: idProduct={pid:04x}\\n\n"
        f"H: descriptors={descriptors(model, pid).hex()}\n"
    )


def _bytes(data: Any) -> bytes:
    """The bytes of an ``IoctlData`` (its ``data`` field stops at the first NUL in GI)."""
    return bytes(data.retrieve())


class Urb:
    """A submitted URB: the client's struct and buffer, as umockdev resolved them."""

    def __init__(self, data: Any, buffer: Any, endpoint: int, length: int, out: bytes) -> None:
        self.data = data
        self.buffer = buffer
        self.endpoint = endpoint
        self.length = length
        self.out = out
        self.addr = int(data.client_addr)


class FakeTracker:
    """The usbdevfs side of one device: URBs in, bytes to and from the pty."""

    def __init__(self, model: UsbModel) -> None:
        self.model = model
        self.lock = threading.Lock()
        self.fd: int | None = None
        self.gone = True
        self.devnode = ""
        """The node of the device as plugged in now: requests on another (a handle opened
        before a replug) find no device."""
        self.reads: deque[Urb] = deque()
        """IN URBs waiting for bytes from the device."""
        self.done: deque[tuple[Urb, int]] = deque()
        """URBs completed (with their status), in order, for the host to reap."""
        self.left: dict[str, deque[tuple[Urb, int]]] = {}
        """By node: the URBs of a handle whose device was pulled out, for that handle alone to
        reap (usbfs's reap after disconnect)."""
        self.pending: deque[bytes] = deque()
        """What the device sent that no read has taken yet, one transfer per pty read."""
        self.held = 0
        """Bytes in :attr:`pending`."""
        self.overflowed = 0
        """Bytes dropped because no host read took them (:data:`FIFO_BYTES`)."""

    # -- the pty side ------------------------------------------------------------------------

    def plug(self, fd: int, node: str) -> None:
        with self.lock:
            self.fd = fd
            self.devnode = node
            self.gone = False
            self.pending.clear()
            self.held = 0

    def unplug(self) -> None:
        """The device is gone. As usbfs does on a disconnect, the reads in flight complete with
        -ESHUTDOWN and the old handle can still reap them and those done before, then every
        request fails with ENODEV. libusb learns of a disconnect only from the node's poll
        (POLLERR), which umockdev's node never gives: a transfer left in flight would keep
        its thread in libusb for ever. Nothing of the old handle comes back to a new one (its
        URBs' addresses may be those of the new handle's)."""
        with self.lock:
            self.gone = True
            if self.fd is not None:
                with contextlib.suppress(OSError):
                    os.close(self.fd)
            self.fd = None
            for urb in self.reads:
                urb.data.update(ACTUAL_AT, struct.pack("=i", 0))
                self.done.append((urb, -errno.ESHUTDOWN))
            self.reads.clear()
            if self.done:
                self.left[self.devnode] = self.done
            self.done = deque()

    def device_sent(self, data: bytes) -> None:
        with self.lock:
            if self.held + len(data) > FIFO_BYTES:
                if not self.overflowed:
                    print(f"{self.devnode}: the host does not read: dropping", file=sys.stderr)
                self.overflowed += len(data)  # the device's buffer is full
                return
            self.pending.append(data)
            self.held += len(data)
            self._fill()

    def _fill(self) -> None:
        """Complete IN URBs from what waits. On the wire each of the device's transfers (one
        write of the emulator, a frame) ends with a short packet, which completes the host's
        read; here a read takes every whole transfer waiting that fits its buffer, since a
        request through umockdev costs far more than through the kernel, and one read a
        frame would fall behind 16 stations at 240 Hz on a busy machine."""
        while self.reads and self.pending:
            urb = self.reads.popleft()
            parts: list[bytes] = []
            room = urb.length
            while self.pending and len(self.pending[0]) <= room:
                parts.append(self.pending.popleft())
                room -= len(parts[-1])
            if not parts:  # a transfer larger than the buffer: the part that fits
                head = self.pending.popleft()
                parts.append(head[:room])
                self.pending.appendleft(head[room:])
            chunk = b"".join(parts)
            self.held -= len(chunk)
            urb.buffer.update(0, chunk)
            urb.data.update(ACTUAL_AT, struct.pack("=i", len(chunk)))
            self.done.append((urb, 0))

    # -- the host side: usbdevfs requests ------------------------------------------------------

    def handle(self, client: Any) -> bool:
        request = client.get_request()
        arg = client.get_arg()
        node = client.get_devnode()
        if request in (REAPURB, REAPURBNDELAY):
            self._reap(client, arg, node)
        elif not self._here(node):
            client.complete(-1, errno.ENODEV)
        elif request == GET_CAPABILITIES:
            caps = CAP_ZERO_PACKET | CAP_BULK_CONTINUATION | CAP_NO_PACKET_SIZE_LIM
            arg.resolve(0, 4).update(0, struct.pack("=I", caps | CAP_REAP_AFTER_DISCONNECT))
            client.complete(0, 0)
        elif request in (
            CLAIMINTERFACE,
            RELEASEINTERFACE,
            SETCONFIGURATION,
            CLEAR_HALT,
            RESET,
            RESETEP,
        ):
            client.complete(0, 0)
        elif request == SUBMITURB:
            self._submit(client, arg, node)
        elif request == DISCARDURB:
            self._discard(client, arg, node)
        else:
            return False
        return True

    def _here(self, node: str) -> bool:
        """Whether a handle opened on ``node`` has the device. A request that changes what is
        in flight asks again under :attr:`lock`: an unplug may come while it is read."""
        return not self.gone and node == self.devnode

    def _submit(self, client: Any, arg: Any, node: str) -> None:
        data = arg.resolve(0, URB_SIZE)
        _type, endpoint, _status, _flags, _ptr, length, _actual = URB_HEAD.unpack(
            _bytes(data)[: URB_HEAD.size]
        )
        buffer = data.resolve(BUFFER_AT, length) if length else None
        out = b"" if endpoint & 0x80 or buffer is None else _bytes(buffer)[:length]
        urb = Urb(data, buffer, endpoint, length, out)
        with self.lock:
            if not self._here(node):
                answer = errno.ENODEV
            elif endpoint == self.model.in_ep:
                answer = 0
                self.reads.append(urb)
                self._fill()
            elif endpoint == self.model.out_ep:
                answer = 0
                if out and self.fd is not None:
                    with contextlib.suppress(OSError):
                        os.write(self.fd, out)
                data.update(ACTUAL_AT, struct.pack("=i", len(out)))
                self.done.append((urb, 0))
            else:
                answer = errno.EINVAL
        client.complete(-1 if answer else 0, answer)

    def _reap(self, client: Any, arg: Any, node: str) -> None:
        item = self._reaped(node)
        if item is None and self._here(node):  # nothing done yet: the device may still send
            time.sleep(IDLE_POLL_S)
            item = self._reaped(node)
        if item is None:
            client.complete(-1, errno.EAGAIN if self._here(node) else errno.ENODEV)
            return
        urb, status = item
        urb.data.update(STATUS_AT, struct.pack("=i", status))
        arg.resolve(0, 8).set_ptr(0, urb.data)
        client.complete(0, 0)

    def _reaped(self, node: str) -> tuple[Urb, int] | None:
        """The next URB done for a handle on ``node``: of the device now, or of the device
        pulled out under it."""
        with self.lock:
            if self._here(node):
                return self.done.popleft() if self.done else None
            left = self.left.get(node)
            if not left:
                return None
            item = left.popleft()
            if not left:
                del self.left[node]
            return item

    def _discard(self, client: Any, arg: Any, node: str) -> None:
        (addr,) = struct.unpack("=Q", _bytes(arg)[:8])
        with self.lock:
            if not self._here(node):
                answer = errno.ENODEV  # it ended with the device: reapable (see unplug)
            else:
                answer = errno.EINVAL
                for urb in self.reads:
                    if urb.addr == addr:
                        self.reads.remove(urb)
                        urb.data.update(ACTUAL_AT, struct.pack("=i", 0))
                        self.done.append((urb, -errno.ENOENT))
                        answer = 0
                        break
        client.complete(-1 if answer else 0, answer)


def open_pty(link: str) -> int:
    fd = os.open(link, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd, termios.TCSANOW)
    return fd


class Bus:
    """Where the device appears: a sysfs entry and a device node in the testbed, and the
    uevents of a hotplug (libusb drops a device that vanished and takes one back only on
    an ``add``)."""

    def __init__(self, testbed: Any, handler: Any, model: UsbModel, pid: int) -> None:
        self._testbed = testbed
        self._handler = handler
        self._model = model
        self._pid = pid
        self._address = FIRST_ADDRESS - 1
        self._syspath: str | None = None

    def plug_in(self) -> str:
        """The device appears at the next address; returns its node."""
        self._address += 1
        node = devnode(self._address)
        self._testbed.attach_ioctl(node, self._handler)
        if not self._testbed.add_from_string(sysfs_entry(self._model, self._pid, self._address)):
            raise RuntimeError(f"umockdev did not take the device at {node}")
        self._syspath = "/sys" + SYSFS_PATH
        return node

    def pull_out(self) -> None:
        if self._syspath is not None:
            self._testbed.uevent(self._syspath, "remove")  # remove_device sends none
            self._testbed.remove_device(self._syspath)
            self._syspath = None


def serve(
    device: FakeTracker,
    link: str,
    stop: threading.Event,
    bus: Bus,
    on_ready: Callable[[], None] | None,
) -> None:
    """Copy the pty's bytes into the device's IN endpoint; follow the emulator's unplug and
    reopen (the device leaves the bus and comes back at a new address); end when the
    emulator removes its link (it has stopped). ``on_ready`` is called once the device is
    first on the bus.

    After an unplug the link is left dangling until the emulator replaces it with a new pty.
    Only a replaced link (another symlink inode) is opened again: the old pty's number may
    meanwhile belong to some other program's terminal."""
    opened: tuple[int, int] | None = None
    while not stop.is_set():
        try:
            st = os.lstat(link)
        except FileNotFoundError:
            return
        if (st.st_ino, st.st_mtime_ns) == opened:
            time.sleep(0.02)
            continue
        try:
            fd = open_pty(link)
        except OSError:
            time.sleep(0.02)
            continue
        opened = (st.st_ino, st.st_mtime_ns)
        device.plug(fd, bus.plug_in())
        if on_ready is not None:
            on_ready()
            on_ready = None
        while not stop.is_set():
            readable, _, _ = select.select([fd], [], [], 0.1)
            if not readable:
                continue
            try:
                data = os.read(fd, 65536)
            except BlockingIOError:
                continue
            except OSError:
                data = b""
            if not data:
                break
            device.device_sent(data)
        device.unplug()
        bus.pull_out()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pty", required=True, help="the emulator's --link")
    parser.add_argument("--model", default="LIBERTY HS", choices=[m.name for m in USB_MODELS])
    parser.add_argument("--pid", help="product ID to enumerate at (hex), e.g. ff21")
    args = parser.parse_args(argv)
    import gi

    gi.require_version("UMockdev", "1.0")
    from gi.repository import UMockdev

    model = next(m for m in USB_MODELS if m.name == args.model)
    pid = int(args.pid, 16) if args.pid else model.pid
    testbed = UMockdev.Testbed.new()
    device = FakeTracker(model)
    handler = UMockdev.IoctlBase()
    handler.connect("handle-ioctl", lambda _h, client: device.handle(client))
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    root = testbed.get_root_dir()
    serve(
        device, args.pty, stop, Bus(testbed, handler, model, pid), lambda: print(root, flush=True)
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
