"""Types of the compiled steady lane (``_lane.c``); see ``lane.py``."""

from typing import Any

from mocapd.fastpath.lane import LaneState
from mocapd.fastpath.stream import Grant

class Lane:
    def __init__(
        self,
        *,
        size: int,
        header_size: int,
        stations: int,
        spans: tuple[tuple[int, int], ...],
        columns: tuple[int, ...],
        euler_at: int,
        quat_at: int,
        timestamp: int,
        timestamp_width: int,
        frame_count: int,
        frame_count_width: int,
        stale: bool,
        scale: float,
        period: float,
        position_decimals: int,
        euler_decimals: int,
        quat_decimals: int,
        texts: tuple[bytes, ...],
        arrays: tuple[object, ...],  # writable C-contiguous buffers (numpy arrays)
        start: bytes,
        gate_jump2: float = ...,
        gate_cos: float = ...,
        suspect_jump2: float = ...,
        suspect_past2: float = ...,
        suspect_cos: float = ...,
        suspect_past_cos: float = ...,
        spike_jump2: float = ...,
        spike_past2: float = ...,
        spike_cos: float = ...,
        spike_past_cos: float = ...,
        flip_floor2: float = ...,
        flip_turn_floor: float = ...,
        flip_cap2: float = ...,
        flip_turn_cap: float = ...,
        flip_ratio: float = ...,
        flip_euler_sd: float = ...,
        flip_quat_sd: float = ...,
        timestamp_grid: float = ...,
    ) -> None: ...
    def learn(self, frame: bytes, allowed: bytes, /) -> None: ...
    def retext(self, texts: tuple[bytes, ...], /) -> None: ...
    def no_header(self, data: bytes, /) -> None: ...
    def feed(self, data: bytes, t: float, state: LaneState, /) -> Taken | bool | None: ...

class Taken(tuple[Any, ...]):
    """``Lane.feed``: the frames it took."""

    @property
    def payloads(self) -> list[bytes]: ...
    @property
    def last_ts(self) -> int: ...
    @property
    def ts_epoch(self) -> int: ...
    @property
    def last_time(self) -> float: ...

class LaneAfter(tuple[Any, ...]):
    """The assembler's state the reader thread left (``FrameAssembler``'s names)."""

    @property
    def next_seq(self) -> int: ...
    @property
    def last_fc(self) -> int: ...
    @property
    def last_ts(self) -> int: ...
    @property
    def ts_epoch(self) -> int: ...
    @property
    def last_time(self) -> float: ...

class Declined(tuple[Any, ...]):
    @property
    def data(self) -> bytes: ...
    @property
    def t(self) -> float: ...

class Unsent(tuple[Any, ...]):
    @property
    def packets(self) -> bytes: ...
    @property
    def written(self) -> int: ...
    @property
    def payloads(self) -> list[bytes]: ...
    @property
    def t(self) -> float: ...

class Settled(tuple[Any, ...]):
    """``Stream.settle()``: why it parked (``stream.Park``), errno, frames taken, frames sent,
    bytes read, last read time, latencies, next watchdog ping, the assembler's state, a
    declined read, an unfinished write."""

    @property
    def reason(self) -> int: ...
    @property
    def error(self) -> int: ...
    @property
    def frames(self) -> int: ...
    @property
    def sent(self) -> int: ...
    @property
    def bytes_read(self) -> int: ...
    @property
    def last_read(self) -> float: ...
    @property
    def latencies(self) -> list[float]: ...
    @property
    def next_ping(self) -> float: ...
    @property
    def lane(self) -> LaneAfter: ...
    @property
    def declined(self) -> Declined | None: ...
    @property
    def unsent(self) -> Unsent | None: ...

class Stream:
    def __init__(self, lane: Lane, fixed_headers: bytes) -> None: ...
    @property
    def wake_fd(self) -> int: ...
    def grant(self, g: Grant, /) -> None: ...
    def pause(self) -> None: ...
    def settle(self) -> Settled | None: ...
