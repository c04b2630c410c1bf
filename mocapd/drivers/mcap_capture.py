"""Captures as MCAP: what ``mocapd record`` writes, read back as the chunks of any capture.

MCAP (``mcap.dev``) is the log format of Foxglove and ROS 2: timestamped messages on channels,
in compressed, indexed chunks, that ``mcap info``, ``mcap cat`` and Foxglove open as they are.
A capture has (``docs/capture-format.md`` is the reference):

* metadata ``mocapd.capture``, written before any message: ``header`` (JSON: driver and device
  settings, port, the clock pair ``t0_monotonic``/``t0_wall_ns``) and ``config`` (the YAML text
  of the configuration the capture was recorded with);
* ``/serial/rx``: every read from the port, set-up replies included, each as one message whose
  log time is its host receive time;
* ``/serial/tx``: every write to the port (set-up commands);
* ``/events`` (JSON): ``setup`` when a set-up begins (the reads after it are its replies),
  ``streaming`` or ``reopen`` when it ends (``head_bytes``: how many of the last set-up reads'
  bytes are already the stream), ``lost`` when the line went away;
* ``/frames`` (JSON, optional): the frames the pipeline published, for Foxglove's plots.

Log times are wall-clock nanoseconds (``t0_wall_ns`` plus the monotonic time since
``t0_monotonic``), which other MCAP tools show as dates; the reader maps them back to the
recorder's monotonic seconds, the clock the pipeline saw live.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Callable, Generator
from pathlib import Path
from typing import IO, Any

import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Chunk, Footer, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from mocapd.drivers.chunks import (
    FROM_DEVICE,
    MARKER,
    SETUP_REPLY,
    TO_DEVICE,
    CaptureError,
)
from mocapd.drivers.chunks import (
    Chunk as CaptureChunk,
)

MAGIC = b"\x89MCAP0\r\n"
METADATA = "mocapd.capture"
FORMAT_VERSION = 1
RX_TOPIC = "/serial/rx"
TX_TOPIC = "/serial/tx"
EVENTS_TOPIC = "/events"
FRAMES_TOPIC = "/frames"
BYTES_ENCODING = "application/octet-stream"
"""Message encoding of the serial channels: the bytes as they were read or written."""
CHUNK_BYTES = 1 << 16
"""MCAP chunk size. A recorder that is killed loses the chunk it was filling, so this bounds the
loss (64 KiB: about 0.4 s of 16 LIBERTY stations at 240 Hz); decision record 060."""
MAX_RECORD = 1 << 28
"""An MCAP record longer than this is taken as corruption (a chunk is about 64 KiB)."""
MAX_SETUP_BYTES = 1 << 20
"""Set-up replies kept to find the stream's first bytes in (a set-up reply is a few hundred)."""
_READ_ERRORS = (
    McapError,
    OSError,
    ValueError,
    KeyError,
    struct.error,
    zstandard.ZstdError,
    RuntimeError,  # lz4 raises it for a damaged frame
)
"""What reading a damaged MCAP file raises, from the mcap library or its codecs."""

EVENT_SCHEMA = {
    "type": "object",
    "title": "mocapd capture event",
    "properties": {
        "event": {"type": "string", "enum": ["setup", "streaming", "reopen", "lost"]},
        "detail": {"type": "string"},
        "head_bytes": {
            "type": "integer",
            "description": "bytes at the end of the set-up reads that are already the stream",
        },
    },
    "required": ["event"],
}
STATES = ("measured", "filled", "predicted", "lost")
_VECTOR3 = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
FRAME_SCHEMA = {
    "type": "object",
    "title": "mocapd frame (docs/wire-format.md, version 1)",
    "properties": {
        "v": {"type": "integer"},
        "seq": {"type": "integer"},
        "time": {"type": "number", "description": "seconds, device clock"},
        "correction": {"type": "boolean"},
        "stations": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "id": {"type": "integer"},
                    "state": {"type": "string", "enum": list(STATES)},
                    "reason": {"type": "string"},
                    "pos": _VECTOR3,
                    "euler": _VECTOR3,
                    "quat": {"type": "array", "items": {"type": "number"}, "minItems": 4},
                    "error": {"type": "integer"},
                },
                "required": ["id", "state"],
            },
        },
    },
    "required": ["v", "seq", "time", "stations"],
}


class McapCaptureWriter:
    """Writes a capture as MCAP: metadata first, then one message per read, write or event.

    ``header`` is what a replay needs to decode the bytes (driver, device settings, port);
    ``config_text`` the configuration file as it was. ``t0_monotonic`` and ``t0_wall_ns`` are
    one instant on both clocks: log times are wall-clock nanoseconds derived from the monotonic
    times the caller gives. :meth:`flush` writes the chunk in progress (at a line loss, so a
    recorder killed later keeps everything before it).
    """

    def __init__(
        self,
        output: str | Path | IO[bytes],
        header: dict[str, Any],
        *,
        config_text: str | None,
        t0_monotonic: float,
        t0_wall_ns: int,
        frames: bool = False,
        chunk_bytes: int = CHUNK_BYTES,
    ) -> None:
        if isinstance(output, str | Path):
            self._file: IO[bytes] = open(output, "wb")  # noqa: SIM115  # closed in close()
            self._owned = True
        else:
            self._file = output
            self._owned = False
        self._t0 = t0_monotonic
        self._t0_ns = t0_wall_ns
        w = Writer(self._file, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
        self._writer = w
        w.start(profile="", library=str(header.get("recorder", "mocapd")))
        full = {
            "format": "mocapd-capture",
            "version": FORMAT_VERSION,
            **header,
            "t0_monotonic": t0_monotonic,
            "t0_wall_ns": t0_wall_ns,
        }
        meta = {"header": json.dumps(full, separators=(",", ":"))}
        if config_text is not None:
            meta["config"] = config_text
        w.add_metadata(METADATA, meta)
        port = {"port": str(header.get("port", "")), "baud": str(header.get("baud", ""))}
        self._rx = w.register_channel(RX_TOPIC, BYTES_ENCODING, 0, {**port, "from": "device"})
        self._tx = w.register_channel(TX_TOPIC, BYTES_ENCODING, 0, {**port, "from": "host"})
        event_schema = w.register_schema(
            "mocapd.Event", SchemaEncoding.JSONSchema, json.dumps(EVENT_SCHEMA).encode()
        )
        self._events = w.register_channel(EVENTS_TOPIC, MessageEncoding.JSON, event_schema)
        self._frames = 0
        if frames:
            frame_schema = w.register_schema(
                "mocapd.Frame", SchemaEncoding.JSONSchema, json.dumps(FRAME_SCHEMA).encode()
            )
            self._frames = w.register_channel(FRAMES_TOPIC, MessageEncoding.JSON, frame_schema)
        self._sequence = 0

    def log_time(self, t: float) -> int:
        """Wall-clock nanoseconds of monotonic time ``t``."""
        return self._t0_ns + round((t - self._t0) * 1e9)

    def _add(self, channel: int, t: float, data: bytes) -> None:
        ns = self.log_time(t)
        self._sequence += 1  # one count over all channels: the order things happened in
        self._writer.add_message(channel, ns, data, ns, self._sequence)

    def received(self, t: float, data: bytes) -> None:
        """One read from the port at host time ``t`` (set-up reply or stream)."""
        self._add(self._rx, t, data)

    def sent(self, t: float, data: bytes) -> None:
        """Bytes written to the port at host time ``t``."""
        self._add(self._tx, t, data)

    def event(self, t: float, event: str, detail: str = "", head_bytes: int = 0) -> None:
        """``setup``, ``streaming``/``reopen`` (with ``head_bytes``) or ``lost``."""
        body: dict[str, Any] = {"event": event}
        if detail:
            body["detail"] = detail
        if head_bytes:
            body["head_bytes"] = head_bytes
        self._add(self._events, t, json.dumps(body).encode())

    def frame(self, t: float, payload: bytes) -> None:
        """A published frame (wire format JSON) at host time ``t``; needs ``frames=True``."""
        if not self._frames:
            raise ValueError("this capture was opened without a frames channel")
        self._add(self._frames, t, payload)

    def flush(self) -> None:
        self._writer.flush()  # type: ignore[no-untyped-call]  # mcap 1.6 leaves it untyped

    def close(self) -> None:
        self._writer.finish()  # type: ignore[no-untyped-call]  # mcap 1.6 leaves it untyped
        self._file.flush()
        if self._owned:
            self._file.close()

    def __enter__(self) -> McapCaptureWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Whole:
    """A file whose reads give every byte asked for, or raise :class:`EndOfFile`: a short read
    of a regular file is its end, so a record cut short (the recorder was killed) reads as the
    end of the capture, not as a decoding error deep in the mcap library."""

    def __init__(self, f: IO[bytes]) -> None:
        self._f = f

    def read(self, n: int = -1) -> bytes:
        data = self._f.read(n)
        if 0 < n != len(data):
            raise EndOfFile()
        return data


def _records(f: IO[bytes], *, emit_chunks: bool) -> StreamReader:
    return StreamReader(
        _Whole(f),  # type: ignore[arg-type]  # the reader only calls read()
        emit_chunks=emit_chunks,
        record_size_limit=MAX_RECORD,
    )


def read_header(path: Path) -> dict[str, Any]:
    """The capture's header (``format`` ``"mcap"``, the recorded settings, ``config``: the YAML
    text) from its metadata, which comes before the first message. Raises
    :class:`CaptureError` for an MCAP file that mocapd did not record, or a damaged one."""
    try:
        with open(path, "rb") as f:
            for record in _records(f, emit_chunks=True).records:
                if isinstance(record, Metadata) and record.name == METADATA:
                    header = json.loads(record.metadata["header"])
                    if not isinstance(header, dict):
                        raise ValueError("metadata header is not a JSON object")
                    header["format"] = "mcap"
                    if "config" in record.metadata:
                        header["config"] = record.metadata["config"]
                    return header
                if isinstance(record, Chunk | Message | Footer):
                    break
    except EndOfFile:
        raise CaptureError(f"{path}: MCAP file cut short before its capture metadata") from None
    except _READ_ERRORS as exc:
        raise CaptureError(f"{path}: not a readable MCAP capture: {exc}") from exc
    raise CaptureError(
        f"{path}: an MCAP file without {METADATA!r} metadata: not a capture of mocapd record"
    )


def read_chunks(path: Path, progress: Callable[[int], None]) -> Generator[CaptureChunk, None, bool]:
    """Every message of ``path`` as a capture chunk ``(t, kind, data)``, in file order (the
    order they were written in), read as consumed; returns whether the file was cut short (no
    footer: the recorder was killed). ``progress`` gets the bytes of the file read so far.

    The stream's first bytes after a set-up are given once more as ``FROM_DEVICE`` right after
    the set-up's end (they arrived with its last reply, as one read); a ``reopen`` comes as a
    marker before them. Damage raises :class:`CaptureError` after the chunks before it."""
    t0 = 0.0
    t0_ns = 0
    topics: dict[int, str] = {}
    in_setup = False
    setup_bytes = bytearray()
    setup_t = 0.0
    try:
        with open(path, "rb") as f:
            for record in _records(f, emit_chunks=False).records:
                progress(f.tell())
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Metadata) and record.name == METADATA:
                    header = json.loads(record.metadata["header"])
                    t0, t0_ns = float(header["t0_monotonic"]), int(header["t0_wall_ns"])
                elif isinstance(record, Message):
                    topic = topics.get(record.channel_id)
                    t = t0 + (record.log_time - t0_ns) * 1e-9
                    if topic == RX_TOPIC:
                        if not in_setup:
                            yield t, FROM_DEVICE, record.data
                            continue
                        setup_bytes += record.data
                        if len(setup_bytes) > 2 * MAX_SETUP_BYTES:
                            del setup_bytes[:-MAX_SETUP_BYTES]
                        setup_t = t
                        yield t, SETUP_REPLY, record.data
                    elif topic == TX_TOPIC:
                        yield t, TO_DEVICE, record.data
                    elif topic == EVENTS_TOPIC:
                        event = json.loads(record.data)
                        name = str(event["event"])
                        if name == "setup":
                            in_setup = True
                            setup_bytes.clear()
                        elif name in ("streaming", "reopen"):
                            in_setup = False
                            head = int(event.get("head_bytes", 0))
                            if head > len(setup_bytes):
                                raise ValueError(
                                    f"event at log time {record.log_time} names {head} bytes"
                                    f" of stream in {len(setup_bytes)} bytes of set-up replies"
                                )
                            if name == "reopen":
                                yield t, MARKER, b"reopen"
                            if head:
                                yield setup_t, FROM_DEVICE, bytes(setup_bytes[-head:])
                        else:
                            detail = event.get("detail")
                            text = f"{name}: {detail}" if detail else name
                            yield t, MARKER, text.encode()
                elif isinstance(record, Footer):
                    progress(f.tell())
                    return False
    except EndOfFile:
        return True
    except _READ_ERRORS as exc:
        raise CaptureError(f"{path}: damaged MCAP capture: {exc}") from exc
    return True
