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

A file that starts with MCAP's magic is an MCAP capture (what ``mocapd record`` writes, see
:mod:`mocapd.drivers.mcap_capture`): it reads as the same chunks.

Reading streams: :func:`open_capture` reads the header only, and each pass over the chunks
(:meth:`Capture.read`) reads the file in blocks of :data:`READ_BYTES`, so memory stays bounded
whatever the length of the capture. A gzip file is decompressed here block by block (not by
:class:`gzip.GzipFile`, whose reads lose what they had decompressed when the stream turns out to
be cut), so a recorder killed mid-write leaves every chunk before the cut readable.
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
from typing import IO, Any

from mocapd.drivers import mcap_capture
from mocapd.drivers.chunks import (
    FROM_DEVICE,
    MARKER,
    SETUP_REPLY,
    TO_DEVICE,
    CaptureError,
    Chunk,
)

__all__ = [
    "CHUNK",
    "FROM_DEVICE",
    "KINDS",
    "MAGIC",
    "MARKER",
    "SETUP_REPLY",
    "TO_DEVICE",
    "Capture",
    "CaptureError",
    "CaptureWriter",
    "ChunkReader",
    "open_capture",
]

MAGIC = b"MOCAPD-CAPTURE 1\n"
CHUNK = struct.Struct("<dBI")
KINDS = (FROM_DEVICE, TO_DEVICE, MARKER)
"""The kinds a chunk head of this format may hold."""
MAX_CHUNK = 1 << 24
"""A chunk longer than this is taken as corruption (no serial read is 16 MiB)."""
READ_BYTES = 1 << 20
"""Bytes read from the file at a time: few calls, and memory bounded by about twice this (plus
one chunk, at most :data:`MAX_CHUNK`) whatever the capture's length."""
MAX_HEADER = 1 << 24
"""A header line longer than this is taken as corruption."""
HEAD_BYTES = 1 << 16
"""Bytes read at a time while looking for the end of the header line."""
_READ_ERRORS = (OSError, EOFError, zlib.error)
"""What reading a damaged or vanished file raises (``gzip.BadGzipFile`` is an ``OSError``)."""
GZIP_WBITS = 31
"""zlib's window bits for a gzip stream (header and trailer checked)."""


def _create(path: Path) -> IO[bytes]:
    """The file, new, gzip-compressed when its name ends in ``.gz``; the caller closes it."""
    if path.suffix == ".gz":
        return gzip.GzipFile(path, "wb")  # type: ignore[return-value]  # typeshed: GzipFile is no IO
    return open(path, "wb")


class CaptureWriter:
    """Writes a capture: the header once, then one chunk per :meth:`write`.

    Each chunk goes to the file as it comes (buffered by the OS, flushed by :meth:`flush`), so
    a recorder that is killed leaves every chunk but the last readable.
    """

    def __init__(self, path_or_file: str | Path | IO[bytes], header: dict[str, Any]) -> None:
        if isinstance(path_or_file, str | Path):
            self._file: IO[bytes] = _create(Path(path_or_file))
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
        mcap: bool = False,
    ) -> None:
        self.path = path
        self.header = header
        self.mcap = mcap
        """An MCAP capture (chunks from its channels), not the project's own format."""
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
        """``(t, data)`` of the bytes the device streamed (not its set-up replies)."""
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
        if capture.mcap:
            self._chunks = self._mcap()
        else:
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
        """The bytes after the header in blocks of about ``self._want`` bytes (a gzip file's:
        what each compressed block gives), then one empty block at the end. Read errors become
        :class:`CaptureError`, raised after the blocks read before them."""
        path = self.capture.path
        try:
            raw = open(path, "rb")  # noqa: SIM115  # closed in the finally below
        except OSError as exc:
            raise CaptureError(f"{path}: {exc}") from exc
        try:
            if path.suffix == ".gz":
                source = _gunzip(raw, path, skip=self.capture.data_offset)
            else:
                raw.seek(self.capture.data_offset)
                source = iter(lambda: raw.read(self._want), b"")
            for block in source:
                self.position = raw.tell()
                yield block
            self.position = raw.tell()
            yield b""
        except _READ_ERRORS as exc:
            raise CaptureError(f"{path}: {exc}") from exc
        finally:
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

    def _mcap(self) -> Generator[Chunk, None, None]:
        def progress(position: int) -> None:
            self.position = position

        self.truncated = yield from mcap_capture.read_chunks(self.capture.path, progress)
        self.finished = True
        self.capture.truncated_known = self.truncated


def _gunzip(raw: IO[bytes], path: Path, skip: int) -> Iterator[bytes]:
    """The uncompressed bytes of the gzip file ``raw`` after the first ``skip``, in blocks of
    at most :data:`READ_BYTES` (so a block of zeros cannot blow up in memory). A stream that
    ends before its end-of-stream marker (the writer was killed) raises :class:`CaptureError`
    after every byte before the cut has been given."""
    unzip = zlib.decompressobj(GZIP_WBITS)
    pending = b""
    member_open = False  # bytes of a gzip member fed whose end has not been seen
    full = False  # the last block was cut at READ_BYTES: zlib may hold more output
    while True:
        if not pending and not full:
            pending = raw.read(READ_BYTES)
            if not pending:
                break
        member_open = True
        try:
            block = unzip.decompress(pending, READ_BYTES)
        except zlib.error as exc:
            raise CaptureError(
                f"{path}: not gzip data at compressed byte {raw.tell() - len(pending)}: {exc}"
            ) from exc
        full = len(block) == READ_BYTES
        pending = unzip.unconsumed_tail
        if unzip.eof:  # one gzip member ended; another may follow (as gzip -c a b)
            pending = unzip.unused_data
            unzip = zlib.decompressobj(GZIP_WBITS)
            member_open = False
        if skip:
            cut = min(skip, len(block))
            block, skip = block[cut:], skip - cut
        if block:
            yield block
    if member_open:
        raise CaptureError(
            f"{path}: compressed file ended before the end-of-stream marker was reached"
            " (cut short: the bytes before the cut were read)"
        )


def _head(path: Path) -> tuple[bytes, int]:
    """The file's first bytes, uncompressed, up to the end of a header line (or enough to tell
    that there is none), and the file's size on disk. A gzip stream cut short is not an error
    here: the pass over the chunks reaches the cut and reports it after the chunks before it."""
    try:
        with open(path, "rb") as raw:
            size = os.fstat(raw.fileno()).st_size
            if path.suffix == ".gz":
                blocks: Iterator[bytes] = _gunzip(raw, path, skip=0)
            else:
                blocks = iter(lambda: raw.read(HEAD_BYTES), b"")
            head = b""
            try:
                for block in blocks:
                    head += block
                    if len(head) < len(MAGIC):
                        continue
                    if not head.startswith(MAGIC) or len(head) > len(MAGIC) + MAX_HEADER:
                        break
                    if b"\n" in head[len(MAGIC) :]:
                        break
            except CaptureError:
                if not head:  # not gzip at all, or nothing before the damage
                    raise
    except OSError as exc:
        raise CaptureError(f"{path}: {exc}") from exc
    return head, size


def open_capture(path: str | Path, *, raw_rate_hz: float, raw_frame_bytes: int) -> Capture:
    """Open a capture: MCAP, the project's own format or a raw byte file (told apart by their
    first bytes). The header is read and checked now, the chunks as they are iterated
    (:meth:`Capture.read`), never all at once.

    ``raw_rate_hz`` and ``raw_frame_bytes`` (the bytes of one device frame) set the time of a
    raw file's chunks: chunk ``i`` is ``data[i*raw_frame_bytes:(i+1)*raw_frame_bytes]`` at
    ``i / raw_rate_hz``. Raises :class:`CaptureError` naming the file and the problem.
    """
    path = Path(path)
    if raw_rate_hz <= 0 or raw_frame_bytes <= 0:
        raise ValueError("raw_rate_hz and raw_frame_bytes must be positive")
    head, size = _head(path)
    if head.startswith(mcap_capture.MAGIC):
        if path.suffix == ".gz":
            raise CaptureError(f"{path}: an MCAP file compresses its own chunks: gunzip it first")
        return Capture(path, mcap_capture.read_header(path), data_offset=0, size=size, mcap=True)
    if not head.startswith(MAGIC):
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
    end = head.find(b"\n", len(MAGIC))
    if end < 0 or end - len(MAGIC) > MAX_HEADER:
        raise CaptureError(f"{path}: header line is not terminated")
    line = head[len(MAGIC) : end + 1]
    try:
        header = json.loads(line)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CaptureError(f"{path}: header is not JSON: {exc}") from exc
    if not isinstance(header, dict):
        raise CaptureError(f"{path}: header is not a JSON object")
    return Capture(path, header, data_offset=end + 1, size=size)
