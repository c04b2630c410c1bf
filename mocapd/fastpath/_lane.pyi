"""Types of the compiled steady lane (``_lane.c``); see ``lane.py``."""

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
    ) -> None: ...
    def learn(self, frame: bytes, allowed: bytes, /) -> None: ...
    def retext(self, texts: tuple[bytes, ...], /) -> None: ...
    def feed(
        self,
        data: bytes,
        t: float,
        next_seq: int,
        last_fc: int,
        last_ts: int,
        ts_epoch: int,
        anchor_time: float,
        anchor_seq: int,
        /,
    ) -> tuple[list[bytes], int, int, float] | bool | None: ...

Settled = tuple[
    int,
    int,
    int,
    int,
    int,
    float,
    list[float],
    float,
    tuple[int, int, int, int, float],
    tuple[bytes, float] | None,
    tuple[bytes, int, list[bytes], float] | None,
]
"""``Stream.settle()``: why it parked (``_lane.c``'s PARK_*), errno, frames taken, frames sent,
bytes read, last read time, latencies, next watchdog ping, the assembler's state (next seq,
last counter, last timestamp, epoch, last time), a declined read, an unfinished write."""

class Stream:
    def __init__(self, lane: Lane) -> None: ...
    @property
    def wake_fd(self) -> int: ...
    def grant(
        self,
        port_fd: int,
        sock_fd: int,
        topic_head: bytes,
        next_seq: int,
        last_fc: int,
        last_ts: int,
        ts_epoch: int,
        anchor_time: float,
        anchor_seq: int,
        notify_fd: int,
        watchdog_s: float,
        next_ping: float,
        heartbeat_s: float,
        /,
    ) -> None: ...
    def pause(self) -> None: ...
    def settle(self) -> Settled | None: ...
