"""JSON Lines files of published messages: written by ``replay -o``, read by ``plot`` and tests.

One message payload per line, exactly as MQTT subscribers get it, so a file is a recording of
what a subscriber would have seen (corrections included, in the order they were sent).
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import BinaryIO

from mocapd.daemon import wire

FLUSH_LINES = 4096
"""Lines gathered before one write: few system calls in a replay, a small delay live."""


class JsonlError(ValueError):
    """A line of a JSONL file is not a frame; the message names the file and line."""


class JsonlWriter:
    """Buffered writer of payload lines to a path (truncated) or ``-`` (standard output)."""

    def __init__(self, target: str) -> None:
        self.target = target
        # Held open for the writer's life (closed by close()), not a with-block's.
        self._out: BinaryIO = (
            sys.stdout.buffer if target == "-" else Path(target).open("wb")  # noqa: SIM115
        )
        self._lines: list[bytes] = []
        self.written = 0

    def write(self, payloads: Iterable[bytes]) -> None:
        self._lines.extend(payloads)
        if len(self._lines) >= FLUSH_LINES:
            self.flush()

    def flush(self) -> None:
        if self._lines:
            self._lines.append(b"")
            self._out.write(b"\n".join(self._lines))
            self.written += len(self._lines) - 1
            self._lines = []
        self._out.flush()

    def close(self) -> None:
        self.flush()
        if self.target != "-":
            self._out.close()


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
