"""Whether the stream bears out the configured frame rate.

A wrong ``tracker.rate_hz`` does not fail loudly: frames that come at a third of the assumed
rate look like two frames dropped out of every three (a FASTRAK with three stations at the
single-station 120 Hz). So the rate the stream shows is measured over windows of
:data:`WINDOW_S` and compared: frames numbered by the device counter per second of the device
clock (or of host time without one), or frames received per second where the device numbers
nothing (drops can only lower that figure, so only a configured rate well above it, or below
it, is a contradiction).
"""

from __future__ import annotations

WINDOW_S = 2.0
"""Length of one measurement: long enough for a few dozen frames at any device's rate."""
TOLERANCE = 0.25
"""Relative difference from the configured rate that counts as a contradiction: far beyond
clock mismatch, well below the next rate a device could be set to."""


class RateWatch:
    """Counts frames against a clock and keeps the last window's rate."""

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.start: float | None = None
        self.count = 0
        self.seen_hz = 0.0
        """The last window's rate (0: none measured yet)."""
        self.contradicted = 0
        """Windows whose rate differed from the configured one by more than the tolerance."""

    def add(self, frames: int, clock: float) -> None:
        """``frames`` more frames, the last of them at ``clock`` (seconds)."""
        if self.start is None or clock < self.start:
            self.start, self.count = clock, 0
            return
        self.count += frames
        span = clock - self.start
        if span >= WINDOW_S:
            self.seen_hz = self.count / span
            if abs(self.seen_hz - self.rate_hz) > TOLERANCE * self.rate_hz:
                self.contradicted += 1
            self.start, self.count = clock, 0
