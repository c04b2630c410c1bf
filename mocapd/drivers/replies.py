"""Reply checks the set-up conversations share (see :class:`~mocapd.drivers.base.ReplyCheck`)."""

from __future__ import annotations

from collections.abc import Callable

from mocapd.drivers.base import Decoder, Record, Rejected, Reply, Resync, UnexpectedReply


class SingleFrameCheck:
    """The reply to a single-record request: one record from each configured station.

    Decoding the reply with the configured decoder checks, in one go, that the device took the
    output format, the output list and the station set (a device still in ASCII mode, or with
    another list, answers with bytes this decoder rejects).
    """

    def __init__(
        self, make_decoder: Callable[[], Decoder], stations: tuple[int, ...], description: str
    ) -> None:
        self._make_decoder = make_decoder
        self._stations = stations
        self.description = description

    def __call__(self, received: bytes) -> int | None:
        decoder = self._make_decoder()
        seen: list[int] = []
        for event in decoder.feed(received):
            if isinstance(event, Resync | Rejected):
                raise UnexpectedReply(
                    f"{self.description}: got {received[:48]!r}...: {event.reason}"
                )
            if isinstance(event, Record):
                seen.append(event.station)
        if len(seen) < len(self._stations):
            return None
        if sorted(seen) != sorted(self._stations):
            raise UnexpectedReply(
                f"{self.description}: stations {seen} answered, configured {list(self._stations)}"
            )
        return len(received) - decoder.pending


class ReplyEventCheck:
    """A reply the decoder itself recognises (a :class:`Reply` of ``kind``), then ``verify``.

    ``verify`` gets the reply's bytes and raises :class:`UnexpectedReply` naming the problem.
    """

    def __init__(
        self,
        make_decoder: Callable[[], Decoder],
        kind: str,
        verify: Callable[[bytes], None],
        description: str,
    ) -> None:
        self._make_decoder = make_decoder
        self._kind = kind
        self._verify = verify
        self.description = description

    def __call__(self, received: bytes) -> int | None:
        decoder = self._make_decoder()
        for event in decoder.feed(received):
            if isinstance(event, Reply) and event.kind == self._kind:
                self._verify(event.data)
                return len(received) - decoder.pending
            if not isinstance(event, Reply):
                raise UnexpectedReply(f"{self.description}: got {received[:48]!r}")
        return None


class ExactReply:
    """A reply of known bytes (Flock EXAMINE answers of a known size are checked by length)."""

    def __init__(self, size: int, verify: Callable[[bytes], None], description: str) -> None:
        self._size = size
        self._verify = verify
        self.description = description

    def __call__(self, received: bytes) -> int | None:
        if len(received) < self._size:
            return None
        self._verify(received[: self._size])
        return self._size
