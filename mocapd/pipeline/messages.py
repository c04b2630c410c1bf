"""What the pipeline hands to the sinks: one published message."""

from __future__ import annotations

from typing import Literal, NamedTuple

_new = tuple.__new__


class Message(NamedTuple):
    """One published message: ``payload`` is compact JSON without a newline (a NamedTuple:
    a replay makes one per frame, 864,000 an hour, at a third of a dataclass's cost)."""

    seq: int
    kind: Literal["frame", "correction"]
    payload: bytes


def frames(first: int, payloads: list[bytes]) -> list[Message]:
    """Frame messages ``first, first + 1, ...`` of ``payloads``, made as tuples of their type:
    a NamedTuple's own ``__new__`` is a Python call, and a replay makes 864,000 an hour."""
    return [_new(Message, (s, "frame", p)) for s, p in enumerate(payloads, first)]
