"""JSON Lines files of published messages: written by ``replay -o``, read by ``plot`` and tests.

One message payload per line, exactly as MQTT subscribers get it, so a file is a recording of
what a subscriber would have seen (corrections included, in the order they were sent).
"""

from __future__ import annotations

import queue
import sys
import threading
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import BinaryIO

from mocapd.pipeline import wire

FLUSH_LINES = 1024
"""Lines gathered before one write: few system calls in a replay (800 an hour at 240 Hz)."""
WRITES_AHEAD = 1
"""Blocks of lines that may wait for the writer thread (2.5 MB each at 16 stations): with the
one being written and the one being gathered, a replay's memory varies by under 8 MB."""


class JsonlError(ValueError):
    """A line of a JSONL file is not a frame; the message names the file and line."""


class JsonlWriter:
    """Buffered writer of payload lines to a path (truncated) or ``-`` (standard output).

    The writes run on a thread of their own: the system call releases the GIL, so the kernel's
    copying of a replay's lines (two gigabytes for an hour of 16 stations) overlaps the
    encoding of the next ones on the other core. At most :data:`WRITES_AHEAD` blocks of lines
    wait for it, so memory stays bounded. An error of the writer (disk full, a closed pipe)
    is raised by the next :meth:`write`, :meth:`flush` or :meth:`close`, and nothing after
    it is written.
    """

    def __init__(self, target: str) -> None:
        self.target = target
        # Held open for the writer's life (closed by close()), not a with-block's.
        self._out: BinaryIO = (
            sys.stdout.buffer if target == "-" else Path(target).open("wb")  # noqa: SIM115
        )
        self._lines: list[bytes] = []
        self.written = 0
        """Lines handed to the writer thread."""
        self._blocks: queue.Queue[bytes | None] = queue.Queue(maxsize=WRITES_AHEAD)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._drain, name="jsonl-writer", daemon=True)
        self._thread.start()

    def write(self, payloads: Iterable[bytes]) -> None:
        self._lines.extend(payloads)
        if len(self._lines) >= FLUSH_LINES:
            self._hand_over()

    def flush(self) -> None:
        """Everything given so far is written (and flushed) when this returns."""
        self._hand_over()
        self._blocks.join()
        self._raise()
        self._out.flush()

    def close(self) -> None:
        try:
            self.flush()
        finally:
            self._blocks.put(None)
            self._thread.join()
            if self.target != "-":
                self._out.close()

    def _hand_over(self) -> None:
        self._raise()
        if self._lines:
            self._lines.append(b"")
            self._blocks.put(b"\n".join(self._lines))
            self.written += len(self._lines) - 1
            self._lines = []

    def _raise(self) -> None:
        if self._error is not None:
            raise self._error

    def _drain(self) -> None:
        while True:
            block = self._blocks.get()
            try:
                if block is None:
                    return
                if self._error is None:
                    self._out.write(block)
            except BaseException as e:  # kept for the caller's thread, which raises it
                self._error = e
            finally:
                self._blocks.task_done()


def read_frames(path: str | Path) -> Iterator[wire.Frame]:
    """The frames of a JSONL file in file order; :class:`JsonlError` names a bad line."""
    with Path(path).open("rb") as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                yield wire.decode(line)
            except wire.WireError as e:
                raise JsonlError(f"{path}:{n}: {e}") from None


def final_frames(frames: Iterable[wire.Frame]) -> list[wire.Frame]:
    """One frame per ``seq`` in ``seq`` order, each as last published (corrections applied)."""
    by_seq: dict[int, wire.Frame] = {}
    for f in frames:
        by_seq[f.seq] = f
    return [by_seq[s] for s in sorted(by_seq)]
