"""What the pipeline hands to the sinks: one published message."""

from __future__ import annotations

from typing import Literal, NamedTuple


class Message(NamedTuple):
    """One published message: ``payload`` is compact JSON without a newline (a NamedTuple:
    a replay makes one per frame, 864,000 an hour, at a third of a dataclass's cost)."""

    seq: int
    kind: Literal["frame", "correction"]
    payload: bytes
