"""The resynchronising decode loop every family shares, and the byte-level checks it is built of.

A family describes its framing with three operations (:class:`Framing`): consume a clean run of
records in one go (the fast path), examine the bytes at one position (the careful path: accept a
record or reply, ask for more bytes, or say why the bytes are not a record), and find the next
position where a record could start. :class:`FramedDecoder` turns that into a
:class:`~mocapd.drivers.base.Decoder` with one accounting rule that the tests check: every byte
fed in comes out exactly once, as part of a record or reply, as :class:`Resync` ``skipped``
bytes (no record start there) or as :class:`Rejected` ``nbytes`` (a record start whose record
failed a check, plus the bytes up to the next possible start).
"""

from __future__ import annotations

import re
from typing import NamedTuple, Protocol

from mocapd.drivers.base import Event, Rejected, Resync


class Accepted(NamedTuple):
    """The bytes at the examined position are ``nbytes`` long and decode to ``event``."""

    event: Event
    nbytes: int


class Failed(NamedTuple):
    """The bytes at the examined position are not a valid record.

    ``candidate`` is true when they began like one (a readable header), so the loss is reported
    as a :class:`Rejected` record rather than a :class:`Resync`.
    """

    reason: str
    candidate: bool = False
    station: int | None = None


Examined = Accepted | Failed | None
"""``None``: the bytes so far are consistent with a record, wait for more."""


class Framing(Protocol):
    """One family's framing rules, as the shared loop uses them."""

    def run(self, buf: bytes, pos: int, out: list[Event]) -> int:
        """Append the records of the clean run starting at ``pos``; return where it ended."""
        ...

    def examine(self, buf: bytes, pos: int, final: bool) -> Examined:
        """Decide what the bytes at ``pos`` are; ``final``: no more bytes will come, so the
        answer must not be ``None``."""
        ...

    def next_start(self, buf: bytes, pos: int) -> int:
        """The first position at or after ``pos`` where a record could start (``len(buf)``
        when there is none; a possible start cut off by the end of ``buf`` counts)."""
        ...


class FramedDecoder:
    """A :class:`~mocapd.drivers.base.Decoder` for any :class:`Framing`."""

    def __init__(self, framing: Framing) -> None:
        self.framing = framing
        self._buf = b""

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a record."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[Event]:
        """Decode ``data`` after what was held back; never raises on any input."""
        return self._decode(data, final=False)

    def flush(self) -> list[Event]:
        """End of input (a replay reached the end of its capture): decide on the bytes held
        back, which then come out as records or as rejected or skipped bytes."""
        return self._decode(b"", final=True)

    def _decode(self, data: bytes, final: bool) -> list[Event]:
        buf = self._buf + data if self._buf else bytes(data)
        framing = self.framing
        out: list[Event] = []
        end = len(buf)
        pos = 0
        while pos < end:
            pos = framing.run(buf, pos, out)
            if pos >= end:
                break
            verdict = framing.examine(buf, pos, final)
            if verdict is None:
                break
            if isinstance(verdict, Accepted):
                out.append(verdict.event)
                pos += verdict.nbytes
                continue
            nxt = framing.next_start(buf, pos + 1)
            if verdict.candidate:
                out.append(Rejected(nxt - pos, verdict.reason, verdict.station))
            else:
                out.append(Resync(nxt - pos, verdict.reason))
            pos = nxt
        self._buf = buf[pos:]
        return out


def float_top_byte_class(limit_exp: int) -> bytes:
    """A regex character class matching the last byte of a little-endian float32 whose
    magnitude is below ``2**limit_exp`` (and which is not NaN or infinite).

    The last byte holds the sign and the top seven exponent bits, so a plausibility bound on a
    value becomes a byte range that the run regex checks in C, with no Python per value. The
    class is a little generous (it admits up to the next power of two), never strict.
    """
    top = (126 + limit_exp) >> 1
    return b"[\\x00-" + b"\\x%02x" % top + b"\\x80-" + b"\\x%02x" % (0x80 | top) + b"]"


def byte_class(values: frozenset[int] | set[int] | tuple[int, ...]) -> bytes:
    """A regex character class matching exactly the given byte values."""
    return b"[" + b"".join(re.escape(bytes([v])) for v in sorted(values)) + b"]"
