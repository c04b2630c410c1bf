"""Recorded byte logs: the project's capture format, its writer and a reader that also takes raw
captures.

Format (``docs/capture-format.md`` is the reference)::

    b"MOCAPD-CAPTURE 1\\n"                       magic line, version 1
    <JSON header, UTF-8, one line>\\n            {"format": "mocapd-capture", "version": 1, ...}
    chunk*                                       until end of file
    chunk = <d t> <B kind> <I length> <data>     little-endian, 13-byte head

``t`` is the host receive time of the chunk in seconds (the recorder's clock, normally
``time.monotonic()``; the header's ``"t0_wall"`` ties it to wall time), ``kind`` says which
way the bytes went (0 from the device, 1 to the device, 2 a marker such as a port reopen).
Keeping every read as its own chunk with its own time is what lets a replay reproduce bursts
and stalls, not only the bytes. A file cut short (recorder killed) reads up to its last whole
chunk and says so (:attr:`Capture.truncated`).

A file without the magic line is a plain raw capture (``cat /dev/ttyUSB0 > file``): it reads
as chunks of ``raw_frame_bytes`` at the nominal rate, ``t = i / raw_rate_hz``.
"""

from __future__ import annotations

import gzip
import io
import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Literal

MAGIC = b"MOCAPD-CAPTURE 1\n"
CHUNK = struct.Struct("<dBI")
FROM_DEVICE = 0
TO_DEVICE = 1
MARKER = 2
KINDS = (FROM_DEVICE, TO_DEVICE, MARKER)
MAX_CHUNK = 1 << 24
"""A chunk longer than this is taken as corruption (no serial read is 16 MiB)."""


class CaptureError(ValueError):
    """The file is not a readable capture (the message names the file and the problem)."""


def _open_binary(path: Path, mode: Literal["rb", "wb"]) -> IO[bytes]:
    """The file, gzip-compressed when its name ends in ``.gz``; the caller closes it."""
    if path.suffix == ".gz":
        return gzip.GzipFile(path, mode)  # type: ignore[return-value]  # typeshed: GzipFile is no IO
    return open(path, mode)


class CaptureWriter:
    """Writes a capture: the header once, then one chunk per :meth:`write`.

    Each chunk goes to the file as it comes (buffered by the OS, flushed by :meth:`flush`), so
    a recorder that is killed leaves every chunk but the last readable.
    """

    def __init__(self, path_or_file: str | Path | IO[bytes], header: dict[str, Any]) -> None:
        if isinstance(path_or_file, str | Path):
            self._file: IO[bytes] = _open_binary(Path(path_or_file), "wb")
            self._owned = True
        else:
            self._file = path_or_file
            self._owned = False
        full = {"format": "mocapd-capture", "version": 1, **header}
        self._file.write(MAGIC)
        self._file.write(json.dumps(full, separators=(",", ":")).encode() + b"\n")

    def write(self, t: float, data: bytes, kind: int = FROM_DEVICE) -> None:
        """One chunk: ``data`` received (or, with ``kind``, sent or marked) at time ``t``."""
        if kind not in KINDS:
            raise ValueError(f"chunk kind {kind} is not one of {KINDS}")
        self._file.write(CHUNK.pack(t, kind, len(data)))
        self._file.write(data)

    def write_sent(self, t: float, data: bytes) -> None:
        """Bytes the host sent to the device (set-up commands) at time ``t``."""
        self.write(t, data, TO_DEVICE)

    def mark(self, t: float, text: str) -> None:
        """A marker, e.g. ``"reopen"`` when the port was reopened."""
        self.write(t, text.encode(), MARKER)

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.flush()
        if self._owned:
            self._file.close()

    def __enter__(self) -> CaptureWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class Capture:
    """A capture read into memory: its header and its chunks.

    Iterating gives ``(t, data)`` for the bytes from the device, which is what a replay feeds
    to a decoder; :attr:`chunks` keeps every chunk with its kind.
    """

    header: dict[str, Any]
    chunks: list[tuple[float, int, bytes]] = field(default_factory=list)
    truncated: bool = False
    """The file ended inside a chunk (the recorder was stopped mid-write)."""

    def __iter__(self) -> Iterator[tuple[float, bytes]]:
        for t, kind, data in self.chunks:
            if kind == FROM_DEVICE:
                yield t, data

    @property
    def data(self) -> bytes:
        """All bytes from the device, concatenated."""
        return b"".join(d for _, d in self)


def open_capture(path: str | Path, *, raw_rate_hz: float, raw_frame_bytes: int) -> Capture:
    """Read a capture in the project's format, or a raw byte file.

    ``raw_rate_hz`` and ``raw_frame_bytes`` (the bytes of one device frame) set the time of a
    raw file's chunks: chunk ``i`` is ``data[i*raw_frame_bytes:(i+1)*raw_frame_bytes]`` at
    ``i / raw_rate_hz``. Raises :class:`CaptureError` naming the file and the problem.
    """
    path = Path(path)
    if raw_rate_hz <= 0 or raw_frame_bytes <= 0:
        raise ValueError("raw_rate_hz and raw_frame_bytes must be positive")
    try:
        with _open_binary(path, "rb") as f:
            blob = f.read()
    except (OSError, EOFError, gzip.BadGzipFile) as exc:
        raise CaptureError(f"{path}: {exc}") from exc
    if not blob.startswith(MAGIC):
        return _raw(path, blob, raw_rate_hz, raw_frame_bytes)
    return _parse(path, blob)


def _raw(path: Path, blob: bytes, rate_hz: float, frame_bytes: int) -> Capture:
    header = {
        "format": "raw",
        "source": path.name,
        "rate_hz": rate_hz,
        "frame_bytes": frame_bytes,
    }
    chunks = [
        (i / rate_hz, FROM_DEVICE, blob[off : off + frame_bytes])
        for i, off in enumerate(range(0, len(blob), frame_bytes))
    ]
    return Capture(header, chunks)


def _parse(path: Path, blob: bytes) -> Capture:
    stream = io.BytesIO(blob)
    stream.seek(len(MAGIC))
    line = stream.readline()
    if not line.endswith(b"\n"):
        raise CaptureError(f"{path}: header line is not terminated")
    try:
        header = json.loads(line)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CaptureError(f"{path}: header is not JSON: {exc}") from exc
    if not isinstance(header, dict):
        raise CaptureError(f"{path}: header is not a JSON object")
    capture = Capture(header)
    pos = stream.tell()
    end = len(blob)
    while pos < end:
        if end - pos < CHUNK.size:
            capture.truncated = True
            break
        t, kind, length = CHUNK.unpack_from(blob, pos)
        if kind not in KINDS or length > MAX_CHUNK:
            raise CaptureError(f"{path}: chunk at byte {pos} has kind {kind}, length {length}")
        pos += CHUNK.size
        if end - pos < length:
            capture.truncated = True
            break
        capture.chunks.append((t, kind, blob[pos : pos + length]))
        pos += length
    return capture
