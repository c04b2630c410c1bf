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

Reading streams: :func:`open_capture` reads the header only, and each pass over the chunks
(:meth:`Capture.read`) reads the file in blocks of :data:`READ_BYTES`, so memory stays bounded
whatever the length of the capture.
"""

from __future__ import annotations

import gzip
import json
import os
import struct
import zlib
from collections.abc import Generator, Iterator
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Literal

MAGIC = b"MOCAPD-CAPTURE 1\n"
CHUNK = struct.Struct("<dBI")
FROM_DEVICE = 0
TO_DEVICE = 1
MARKER = 2
KINDS = (FROM_DEVICE, TO_DEVICE, MARKER)
MAX_CHUNK = 1 << 24
"""A chunk longer than this is taken as corruption (no serial read is 16 MiB)."""
READ_BYTES = 1 << 20
"""Bytes read from the file at a time: few calls, and memory bounded by about twice this (plus
one chunk, at most :data:`MAX_CHUNK`) whatever the capture's length."""
MAX_HEADER = 1 << 24
"""A header line longer than this is taken as corruption."""
_READ_ERRORS = (OSError, EOFError, zlib.error)
"""What reading a damaged or vanished file raises (``gzip.BadGzipFile`` is an ``OSError``)."""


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


class Capture:
    """A capture file opened for reading: its header, read at once, and its chunks, read from
    the file as they are consumed.

    Iterating gives ``(t, data)`` for the bytes from the device, which is what a replay feeds
    to a decoder; :meth:`read` gives every chunk with its kind and tells how far it has read.
    Each pass reads the file anew, in blocks: nothing of the chunks is kept between passes.
    """

    def __init__(
        self,
        path: Path,
        header: dict[str, Any],
        *,
        data_offset: int,
        size: int,
        raw_frame_bytes: int = 0,
        raw_rate_hz: float = 0.0,
    ) -> None:
        self.path = path
        self.header = header
        self.data_offset = data_offset
        """Where the chunks start, after the header (in the uncompressed bytes)."""
        self.size = size
        """Bytes of the file on disk (compressed, for a gzip file): what progress is out of."""
        self.raw_frame_bytes = raw_frame_bytes
        """A raw byte file (no magic line) reads as chunks of this many bytes; 0 otherwise."""
        self.raw_rate_hz = raw_rate_hz
        """A raw file's chunk ``i`` is at ``i / raw_rate_hz``."""
        self.truncated_known: bool | None = False if raw_frame_bytes else None
        """:attr:`truncated` as found by the last pass that reached the end; None before."""

    @property
    def raw(self) -> bool:
        """A raw byte file: no magic line, no header, times from the nominal rate."""
        return self.raw_frame_bytes > 0

    def read(self) -> ChunkReader:
        """One pass over every chunk, ``(t, kind, data)``, read from the file as consumed."""
        return ChunkReader(self)

    def __iter__(self) -> Iterator[tuple[float, bytes]]:
        with self.read() as reader:
            for t, kind, data in reader:
                if kind == FROM_DEVICE:
                    yield t, data

    @property
    def chunks(self) -> list[tuple[float, int, bytes]]:
        """Every chunk ``(t, kind, data)`` as a list: the whole capture in memory (short
        captures, tests); a replay iterates :meth:`read` instead."""
        with self.read() as reader:
            return list(reader)

    @property
    def data(self) -> bytes:
        """All bytes from the device, concatenated (the whole capture in memory)."""
        return b"".join(d for _, d in self)

    @property
    def truncated(self) -> bool:
        """The file ended inside a chunk (the recorder was stopped mid-write).

        Known once a pass has reached the end of the file; asked before, it reads the file
        through once (chunk by chunk, nothing kept) to find out."""
        if self.truncated_known is None:
            with self.read() as reader:
                for _ in reader:
                    pass
        return bool(self.truncated_known)


class ChunkReader:
    """One pass over a capture's chunks (from :meth:`Capture.read`): iterate it for
    ``(t, kind, data)``; :attr:`position` out of :attr:`size` says how far the file is read.

    The file is opened at the first chunk asked for and closed when the pass ends, fails or
    is closed (:meth:`close`, or the end of a ``with`` block). A damaged file raises
    :class:`CaptureError` when the pass reaches the damage, after the chunks before it.
    Memory: one or two blocks of :data:`READ_BYTES` (one chunk more, if a chunk is longer).
    """

    def __init__(self, capture: Capture) -> None:
        self.capture = capture
        self.size = capture.size
        self.position = 0
        """Bytes of the file read so far (compressed bytes, for a gzip file)."""
        self.truncated = False
        """The pass reached the end of the file inside a chunk."""
        self.finished = False
        """The pass reached the end of the file."""
        self._want = READ_BYTES
        self._chunks = self._raw() if capture.raw else self._chunked()

    def __iter__(self) -> Iterator[tuple[float, int, bytes]]:
        return self._chunks

    def close(self) -> None:
        self._chunks.close()

    def __enter__(self) -> ChunkReader:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _blocks(self) -> Generator[bytes, None, None]:
        """The bytes after the header in blocks of ``self._want`` bytes (the last one may be
        shorter), then one empty block at the end. Read errors become :class:`CaptureError`."""
        path = self.capture.path
        try:
            raw = open(path, "rb")  # noqa: SIM115  # closed in the finally below
        except OSError as exc:
            raise CaptureError(f"{path}: {exc}") from exc
        f: IO[bytes] | gzip.GzipFile = raw
        try:
            if path.suffix == ".gz":
                f = gzip.GzipFile(fileobj=raw, mode="rb")
            if self.capture.data_offset:
                f.seek(self.capture.data_offset)
            while True:
                block = f.read(self._want)
                self.position = raw.tell()
                yield block
                if not block:
                    return
        except _READ_ERRORS as exc:
            raise CaptureError(f"{path}: {exc}") from exc
        finally:
            f.close()
            raw.close()

    def _chunked(self) -> Generator[tuple[float, int, bytes], None, None]:
        path = self.capture.path
        blocks = self._blocks()
        unpack = CHUNK.unpack_from
        head = CHUNK.size
        buf = b""
        pos = 0
        base = self.capture.data_offset  # where buf[0] is in the (uncompressed) file
        try:
            for more in blocks:
                if not more:
                    self.truncated = pos < len(buf)
                    break
                base += pos
                buf = buf[pos:] + more if pos < len(buf) else more
                pos = 0
                end = len(buf)
                self._want = READ_BYTES
                while end - pos >= head:
                    t, kind, length = unpack(buf, pos)
                    if kind not in KINDS or length > MAX_CHUNK:
                        raise CaptureError(
                            f"{path}: chunk at byte {base + pos} has kind {kind}, length {length}"
                        )
                    stop = pos + head + length
                    if stop > end:  # read at least the rest of this chunk next
                        self._want = max(READ_BYTES, stop - end)
                        break
                    yield t, kind, buf[pos + head : stop]
                    pos = stop
        finally:
            blocks.close()
        self.finished = True
        self.capture.truncated_known = self.truncated

    def _raw(self) -> Generator[tuple[float, int, bytes], None, None]:
        size = self.capture.raw_frame_bytes
        rate = self.capture.raw_rate_hz
        self._want = max(1, READ_BYTES // size) * size
        blocks = self._blocks()
        i = 0
        rest = b""
        try:
            for more in blocks:
                if not more:
                    if rest:  # the file's last bytes, less than a frame
                        yield i / rate, FROM_DEVICE, rest
                    break
                block = rest + more if rest else more
                whole = len(block) - len(block) % size
                for off in range(0, whole, size):
                    yield i / rate, FROM_DEVICE, block[off : off + size]
                    i += 1
                rest = block[whole:]
        finally:
            blocks.close()
        self.finished = True


def open_capture(path: str | Path, *, raw_rate_hz: float, raw_frame_bytes: int) -> Capture:
    """Open a capture in the project's format, or a raw byte file: the header is read and
    checked now, the chunks as they are iterated (:meth:`Capture.read`), never all at once.

    ``raw_rate_hz`` and ``raw_frame_bytes`` (the bytes of one device frame) set the time of a
    raw file's chunks: chunk ``i`` is ``data[i*raw_frame_bytes:(i+1)*raw_frame_bytes]`` at
    ``i / raw_rate_hz``. Raises :class:`CaptureError` naming the file and the problem.
    """
    path = Path(path)
    if raw_rate_hz <= 0 or raw_frame_bytes <= 0:
        raise ValueError("raw_rate_hz and raw_frame_bytes must be positive")
    try:
        with _open_binary(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            magic = f.read(len(MAGIC))
            if magic == MAGIC:
                line = f.readline(MAX_HEADER)
                offset = f.tell()
    except _READ_ERRORS as exc:
        raise CaptureError(f"{path}: {exc}") from exc
    if magic != MAGIC:
        header = {
            "format": "raw",
            "source": path.name,
            "rate_hz": raw_rate_hz,
            "frame_bytes": raw_frame_bytes,
        }
        return Capture(
            path,
            header,
            data_offset=0,
            size=size,
            raw_frame_bytes=raw_frame_bytes,
            raw_rate_hz=raw_rate_hz,
        )
    if not line.endswith(b"\n"):
        raise CaptureError(f"{path}: header line is not terminated")
    try:
        header = json.loads(line)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CaptureError(f"{path}: header is not JSON: {exc}") from exc
    if not isinstance(header, dict):
        raise CaptureError(f"{path}: header is not a JSON object")
    return Capture(path, header, data_offset=offset, size=size)
