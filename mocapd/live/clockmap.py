"""The device's clock mapped onto the host's: when, on the host clock, a frame was measured.

A frame's ``time`` is the device's clock (its timestamp, or its frame count over the nominal
rate), which runs at its own rate from its own origin. What the host knows of it is when the
bytes of each frame arrived, and that is the measurement time plus a delay that is never
negative and varies (serial transfer, USB polling, the kernel, a frame held behind a gap). So
the host time of a device time is read off the *lower envelope* of (device time, arrival time
- device time): per block of device time the least-delayed frame, and a straight line fitted
through the blocks of the last half minute gives the offset and the drift. Frames that waited
(held, released in a burst, published by a timer) lie above it and change nothing.

The mapping put out moves smoothly: between two frames it advances by the device's interval
times (1 + drift) and turns towards the fitted line by at most :data:`MAX_SLEW` of that
interval, so differences of mapped times are the device's differences to within a few
microseconds, while the offset follows the envelope (the outlet maps its first quarter second
of frames only once it has seen all of it, so it starts on their least delay, not the first
frame's). A device time that goes back (a device restart) or jumps ahead of the arrivals
starts a new mapping.
"""

from __future__ import annotations

import math
from collections import deque

BLOCK_S = 1.0
"""Device time per block: a lower-envelope point each second, enough frames in it (60 at the
slowest tracker) that one of them came through with the least delay."""
WINDOW_BLOCKS = 30
"""Blocks the line is fitted through: half a minute, over which a crystal's drift (tens of ppm,
changing with temperature over minutes) is a straight line."""
MAX_SLEW = 2e-3
"""How fast (s per s of device time) the mapping may turn towards the fitted line: 8 us per
frame at 240 Hz (33 us at 60 Hz), and 2 ms of error gone within a second."""
FIT_BLOCKS = 10
"""Blocks before the drift is fitted (zero until then): over fewer, the minima's jitter (tens
of microseconds on a loaded host) makes a drift of tens of ppm out of nothing."""
JUMP_S = 0.1
"""A frame that arrived this long before the mapping says it was measured: no delay explains
that (delays make arrivals later), so the device's clock jumped forward; one that goes back
(a device restarting its clock) starts a new mapping too. Late frames (held, stalled) never
do: they only lie above the envelope."""
MAX_DRIFT = 1e-3
"""Largest drift believed: crystals are within 100 ppm; a steeper fit is noise (two blocks)."""


class DeviceClock:
    """Device time -> host time, learnt from the arrival times of the frames.

    :meth:`observe` takes a frame's device time and the host time its bytes arrived at;
    :meth:`map` gives the host time of a device time, in publication order (device times
    that do not go back, except across a restart, which :meth:`observe` notices).
    """

    def __init__(self, jump_s: float = JUMP_S) -> None:
        self.jump_s = jump_s
        """A frame that arrived this long before the mapping's time of its measurement starts
        a new mapping (see :data:`JUMP_S`)."""
        self.restarts = 0
        """New mappings begun once times were put out (device restarts, clock jumps)."""
        self._blocks: deque[tuple[float, float]] = deque(maxlen=WINDOW_BLOCKS)
        """(device time, arrival - device) of the least-delayed frame of each closed block."""
        self._block_end = math.nan
        self._block_min = (math.nan, math.inf)
        self._alpha = math.nan
        """The fitted line: offset (host - device) at device time ``_ref``, slope ``_drift``."""
        self._ref = 0.0
        self._drift = 0.0
        self._last_device = math.nan
        self._last_offset = math.nan
        """Offset (host - device) put out for the device time of the last :meth:`map`."""

    @property
    def started(self) -> bool:
        return not math.isnan(self._alpha)

    @property
    def drift(self) -> float:
        """The fitted drift: host seconds per device second, minus one."""
        return self._drift

    def observe(self, device_t: float, arrived: float) -> None:
        """A frame measured at ``device_t`` (device clock) whose bytes arrived at ``arrived``."""
        d = arrived - device_t
        if not self.started:
            self._start(device_t, d)
            return
        if device_t < self._last_device or d < self._line(device_t) - self.jump_s:
            if not math.isnan(self._last_offset):  # before any map it is a better start
                self.restarts += 1
            self._start(device_t, d)
            return
        if device_t >= self._block_end:
            self._close_block(device_t)
        if d < self._block_min[1]:
            self._block_min = (device_t, d)
        below = self._line(device_t) - d
        if below > 0:  # an earlier arrival than the line allows: the envelope is lower
            self._alpha -= below

    def map(self, device_t: float) -> float:
        """The host time at which the device measured at ``device_t``."""
        if math.isnan(self._last_offset):
            offset = self._line(device_t)
        else:
            step = device_t - self._last_device
            if step < 0:  # out of order (never, short of a restart): no turn backwards
                return device_t + self._last_offset + self._drift * step
            ahead = self._last_offset + self._drift * step
            limit = MAX_SLEW * step
            offset = ahead + max(-limit, min(limit, self._line(device_t) - ahead))
        self._last_offset = offset
        self._last_device = device_t
        return device_t + offset

    # -- the envelope ---------------------------------------------------------------------------

    def _start(self, device_t: float, d: float) -> None:
        self._blocks.clear()
        self._block_end = device_t + BLOCK_S
        self._block_min = (device_t, d)
        self._alpha, self._ref, self._drift = d, device_t, 0.0
        self._last_device = device_t
        self._last_offset = math.nan  # the next map begins on the line

    def _line(self, device_t: float) -> float:
        return self._alpha + self._drift * (device_t - self._ref)

    def _close_block(self, device_t: float) -> None:
        self._blocks.append(self._block_min)
        self._block_min = (device_t, math.inf)
        self._block_end = device_t + BLOCK_S
        n = len(self._blocks)
        if n < FIT_BLOCKS:  # no drift yet: the line is the least delay so far
            self._alpha = min(self._alpha, min(y for _, y in self._blocks))
            return
        # Least squares through the blocks' minima, then lowered onto the lowest of them: the
        # envelope is under every point, touching one.
        mx = sum(x for x, _ in self._blocks) / n
        my = sum(y for _, y in self._blocks) / n
        sxx = sum((x - mx) ** 2 for x, _ in self._blocks)
        sxy = sum((x - mx) * (y - my) for x, y in self._blocks)
        drift = sxy / sxx if sxx > 0 else 0.0
        self._drift = max(-MAX_DRIFT, min(MAX_DRIFT, drift))
        self._ref = mx
        self._alpha = min(y - self._drift * (x - mx) for x, y in self._blocks)
