"""The emulator's only I/O: a pseudo-terminal, a monotonic clock and absolute deadlines.

:class:`Emulation` ties a sans-I/O device to the fault injector; :func:`run_pty` plays it on a
pty. Each frame goes out with one ``os.write`` at its due time (the loop sleeps in ``select``
until the next deadline, so a 16-station 240 Hz stream costs a few per cent of one core).
Writes are non-blocking: what the pty does not take at once waits in a queue (a burst after a
stall, a host that reads slowly) and goes out as the pty drains; only when the host stops
reading altogether and the queue passes :data:`MAX_QUEUE` are bytes lost, as on a serial line
whose host never reads, and the loss is logged as an ``overflow`` fault.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import select
import signal
import sys
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from mocapd.emulator.device import DeviceModel
from mocapd.emulator.faults import FaultInjector, Output

MAX_QUEUE = 1 << 20


class Emulation:
    """A device plus its faults, driven by the caller's clock (sans-I/O)."""

    def __init__(self, device: DeviceModel, faults: FaultInjector) -> None:
        self.device = device
        self.faults = faults

    def receive(self, data: bytes, now: float) -> bytes:
        return self.device.receive(data, now)

    def next_due(self) -> float | None:
        return self.device.next_due()

    def tick(self, now: float) -> Output | None:
        """The output of the frame due now, faults applied; ``None`` once the motion ended."""
        device = self.device
        out_of_range = self.faults.out_of_range(device.stream_index, device.stations)
        frame = device.frame(now, out_of_range)
        if frame is None:
            return None
        return self.faults.apply(frame)


@dataclass
class Pty:
    master: int
    slave: int
    path: str


def open_pty(link: Path | None) -> Pty:
    """A raw-mode pty; ``link`` (if given) is made to point at its slave, atomically."""
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    path = os.ttyname(slave)
    if link is not None:
        tmp = link.with_name(f".{link.name}.{os.getpid()}")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(path)
        tmp.replace(link)
    return Pty(master, slave, path)


def close_pty(pty: Pty) -> None:
    for fd in (pty.master, pty.slave):
        with contextlib.suppress(OSError):
            os.close(fd)


class FaultLog:
    """One JSON object per line; ``t`` (seconds since start) is added to each."""

    def __init__(self, file: IO[str] | None, t0: float) -> None:
        self._file = file
        self._t0 = t0

    def __call__(self, entry: dict[str, Any]) -> None:
        if self._file is not None:
            entry = {**entry, "t": round(time.monotonic() - self._t0, 6)}
            self._file.write(json.dumps(entry) + "\n")
            self._file.flush()


def run_pty(
    make: Callable[[float, Callable[[dict[str, Any]], None]], Emulation],
    *,
    link: Path | None,
    duration_s: float | None,
    reopen_after_s: float | None,
    fault_log: IO[str] | None,
    stdout: IO[str] = sys.stdout,
) -> int:
    """Run until ``duration_s``, the end of the motion, a signal, or an unplug without reopen."""
    t0 = time.monotonic()
    log = FaultLog(fault_log, t0)
    emu = make(t0, log)
    pty = open_pty(link)
    print(pty.path, file=stdout, flush=True)
    stop = False

    def on_signal(signum: int, _frame: object) -> None:
        nonlocal stop
        stop = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    queue = bytearray()
    """Bytes not yet taken by the pty (a burst after a stall, a host that reads slowly)."""
    hold_until = 0.0
    end = t0 + duration_s if duration_s is not None else None

    def send(data: bytes) -> None:
        if len(queue) + len(data) > MAX_QUEUE:
            log({"fault": "overflow", "bytes": len(data)})
            return
        queue.extend(data)

    def drain(now: float) -> None:
        if not queue or now < hold_until:
            return
        try:
            written = os.write(pty.master, queue)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            return
        del queue[:written]

    try:
        while not stop:
            now = time.monotonic()
            if end is not None and now >= end:
                break
            deadlines = [d for d in (emu.next_due(), end) if d is not None]
            if queue and now < hold_until:
                deadlines.append(hold_until)
            timeout = max(0.0, min(deadlines) - now) if deadlines else 0.5
            writing = [pty.master] if queue and now >= hold_until else []
            try:
                ready, _, _ = select.select([pty.master], writing, [], min(timeout, 0.5))
            except InterruptedError:
                continue
            now = time.monotonic()
            if ready:
                try:
                    data = os.read(pty.master, 4096)
                except OSError:
                    data = b""
                send(emu.receive(data, now))
            due = emu.next_due()
            if due is not None and now >= due:
                out = emu.tick(now)
                if out is None:
                    break
                send(out.data)
                if out.stall_s > 0:
                    hold_until = now + out.stall_s
                if out.reset:
                    emu.device.reset_clock(now)
                if out.unplug:
                    close_pty(pty)
                    queue.clear()
                    if reopen_after_s is None:
                        return 0
                    time.sleep(reopen_after_s)
                    lost = emu.device.skip(time.monotonic())
                    if lost:
                        log({"fault": "unplugged_frames", "frames": lost})
                    pty = open_pty(link)
                    print(pty.path, file=stdout, flush=True)
            drain(now)
    finally:
        close_pty(pty)
        if link is not None and os.path.realpath(link) == pty.path:
            link.unlink()  # a dangling link would look like a tracker that is there
        for s, handler in old.items():
            signal.signal(s, handler)
    return 0
