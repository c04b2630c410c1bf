"""What the service hands frames to, and the JSONL line sink (a file or stdout).

Every sink has the same shape: ``publish_*`` calls that only enqueue (the serial reader calls
them and must never wait), and a ``run`` task that does the slow part until ``stop``. The JSONL
sink writes batches from a worker thread, because a plain ``write`` to a pipe whose reader
stalls (``mocapd run ... | slow-consumer``) would block the event loop, and with it the port.
"""

from __future__ import annotations

import asyncio
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import BinaryIO, Protocol

from mocapd.live.outqueue import DropOldestQueue

_BATCH_S = 0.02
"""How long the line writer waits for more frames before a write."""


class Sink(Protocol):
    """A destination for the pipeline's messages and the daemon's state."""

    name: str
    """Its key in the ``sinks`` part of the statistics."""

    def publish_frames(self, payloads: Sequence[bytes], t_received: float | None = None) -> None:
        """The messages of one read (or poll), in order: one call, not one per message."""
        ...

    def publish_stats(self, payload: bytes) -> None: ...

    def publish_device_state(self, payload: bytes) -> None: ...

    def stats(self) -> dict[str, int | float | bool]: ...

    def take_latencies(self) -> list[float]:
        """Seconds from receive time to hand-over, per frame since the last call."""
        ...

    async def run(self) -> None: ...

    def stop(self) -> None: ...


class LineSink:
    """One line per frame, written by a worker thread; the base of JSONL and the demo's view.

    Statistics and device state are not frames and do not go into the file: a JSONL output is
    what ``replay -o`` also writes, one Message payload per line.
    """

    name = "jsonl"

    def __init__(self, out: BinaryIO, *, owned: bool = False, queue_size: int = 100_000) -> None:
        self._out = out
        self._owned = owned
        self._queue: DropOldestQueue[bytes] = DropOldestQueue(queue_size)
        self._stopping = asyncio.Event()
        self.written = 0

    def render(self, payload: bytes) -> bytes:
        """The bytes written for one frame payload (a JSONL line here)."""
        return payload + b"\n"

    def publish_frames(self, payloads: Sequence[bytes], t_received: float | None = None) -> None:
        for payload in payloads:
            self._queue.put(payload)

    def publish_stats(self, payload: bytes) -> None:
        """Not part of the frame stream."""

    def publish_device_state(self, payload: bytes) -> None:
        """Not part of the frame stream."""

    def take_latencies(self) -> list[float]:
        """Not measured: the hand-over is a batch write from a worker thread."""
        return []

    def stats(self) -> dict[str, int | float | bool]:
        return {
            "written": self.written,
            "queued": len(self._queue),
            "queue_dropped": self._queue.dropped,
        }

    def stop(self) -> None:
        self._stopping.set()
        self._queue.wake()

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            await self._queue.wait()
            # Gather a few frames per write: a hand-over to the worker thread per frame would
            # cost more than the frame itself, and 20 ms is nothing for a file or a pipe.
            if not self._stopping.is_set():
                await asyncio.sleep(_BATCH_S)
            batch = self._queue.take_all()
            if batch:
                data = b"".join(self.render(p) for p in batch)
                await loop.run_in_executor(None, self._write, data)
                self.written += len(batch)
            if self._stopping.is_set() and not len(self._queue):
                if self._owned:
                    self._out.close()
                return

    def _write(self, data: bytes) -> None:
        self._out.write(data)
        self._out.flush()


def open_jsonl(target: str) -> LineSink:
    """A JSONL sink on ``target``: a path (appended to) or ``-`` for stdout."""
    if target == "-":
        return LineSink(sys.stdout.buffer)
    return LineSink(Path(target).open("ab"), owned=True)
