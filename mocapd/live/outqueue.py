"""The bounded hand-over between the reader and a sink's writer task.

The reader runs in the event loop's read callback and must never wait for a sink, so it only
appends here; one writer task per sink takes items out. When the sink cannot keep up (broker
down, stdout not read) the oldest item is dropped and counted: for live tracking the newest
frames matter most, and a bound keeps memory flat however long the outage lasts (aiomqtt and
paho queue without limit by default, see docs/architecture.md).
"""

from __future__ import annotations

import asyncio
from collections import deque
from typing import Generic, TypeVar

T = TypeVar("T")


class DropOldestQueue(Generic[T]):
    """A FIFO of at most ``maxsize`` items; ``put`` never blocks and evicts the oldest."""

    def __init__(self, maxsize: int) -> None:
        if maxsize < 1:
            raise ValueError(f"queue size must be at least 1, not {maxsize}")
        self._items: deque[T] = deque()
        self._maxsize = maxsize
        self._wakeup = asyncio.Event()
        self.dropped = 0
        """Items evicted because the queue was full."""
        self.peak = 0
        """Highest number of items held at once."""

    def __len__(self) -> int:
        return len(self._items)

    def put(self, item: T) -> None:
        """Append ``item``; if the queue is full, drop the oldest item first (counted)."""
        if len(self._items) >= self._maxsize:
            self._items.popleft()
            self.dropped += 1
        self._items.append(item)
        self.peak = max(self.peak, len(self._items))
        self._wakeup.set()

    def put_back(self, item: T) -> None:
        """Return an item the writer took but could not deliver, at the front.

        If new items filled the queue meanwhile, the returned item is the oldest and is the one
        dropped, so the order of what is delivered never changes.
        """
        if len(self._items) >= self._maxsize:
            self.dropped += 1
            return
        self._items.appendleft(item)

    def take_all(self) -> list[T]:
        """Everything queued now, oldest first (the writer sends batches)."""
        items = list(self._items)
        self._items.clear()
        self._wakeup.clear()
        return items

    def take(self) -> T | None:
        """The oldest item, or ``None`` when empty."""
        if not self._items:
            self._wakeup.clear()
            return None
        return self._items.popleft()

    def wake(self) -> None:
        """Wake a writer blocked in :meth:`wait` without an item (e.g. to make it stop)."""
        self._wakeup.set()

    async def wait(self) -> None:
        """Return once the queue holds an item or :meth:`wake` was called."""
        if not self._items:
            self._wakeup.clear()
            await self._wakeup.wait()
