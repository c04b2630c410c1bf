"""Fault injection for the emulator: what can go wrong between a tracker and the host.

``--fault KIND=VALUE`` (repeatable). VALUE is a probability (``drop_frame=0.01``: each frame
with probability 0.01; for the per-record kinds, each station record) or a schedule of frame
indices, written ``KIND=@100-104,200`` or with the plural name ``drop_frames=100-104,200``;
a schedule may name the stations hit, ``drop_records=100-104:2+3`` (default: one station,
chosen by the seeded generator). Frame indices count the frames streamed since ``C``.

Kinds: ``drop_frame`` (the whole frame is not sent; the device frame counter still advances),
``drop_record`` (one station's record is not sent), ``truncate`` (a record is cut short at a
random byte), ``bitflip`` (one random bit of a record flips; a flip in a float's mantissa is
undetectable by any framing), ``garbage`` (a burst of random bytes before a record),
``stall`` (output stops for ``stall_s`` seconds, then everything held comes in one burst),
``out_of_range`` (a station reports the device's out-of-range indication for
``out_of_range_frames`` frames), ``unplug`` (the pty closes; ``--reopen-after`` brings a new
one up at the same ``--link``). Parameters: ``stall_s`` (default 0.5), ``garbage_max``
(bytes, default 64), ``out_of_range_frames`` (default 48).

Every injected fault is one JSON object for the fault log, naming the frame index, the
device frame counter, the motion sample and the stations affected.
"""

from __future__ import annotations

import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from mocapd.emulator.device import Frame

KINDS = (
    "drop_frame",
    "drop_record",
    "truncate",
    "bitflip",
    "garbage",
    "stall",
    "out_of_range",
    "unplug",
    "reset",
)
PER_RECORD = frozenset({"drop_record", "truncate", "bitflip", "out_of_range"})
PARAMS: dict[str, float] = {"stall_s": 0.5, "garbage_max": 64, "out_of_range_frames": 48}


@dataclass(frozen=True)
class Schedule:
    """Frames (and optionally stations) a scheduled fault hits."""

    frames: frozenset[int]
    stations: tuple[int, ...] = ()


@dataclass
class FaultSpec:
    """The parsed ``--fault`` options."""

    rates: dict[str, float] = field(default_factory=dict)
    schedules: dict[str, list[Schedule]] = field(default_factory=dict)
    params: dict[str, float] = field(default_factory=lambda: dict(PARAMS))

    @property
    def empty(self) -> bool:
        return not self.rates and not self.schedules


def _parse_frames(text: str) -> frozenset[int]:
    frames: set[int] = set()
    for part in text.split(","):
        lo, sep, hi = part.partition("-")
        a = int(lo)
        b = int(hi) if sep else a
        if a < 0 or b < a:
            raise ValueError(f"bad frame range {part!r}")
        frames.update(range(a, b + 1))
    return frozenset(frames)


def parse_faults(options: Sequence[str]) -> FaultSpec:
    """Parse ``KIND=VALUE`` strings; ``ValueError`` naming the option and the problem."""
    spec = FaultSpec()
    for option in options:
        key, sep, value = option.partition("=")
        key, value = key.strip(), value.strip()
        try:
            if not sep or not value:
                raise ValueError("want KIND=VALUE")
            if key in PARAMS:
                number = float(value)
                if number < 0:
                    raise ValueError("must not be negative")
                spec.params[key] = number
                continue
            kind = key[:-1] if key.endswith("s") and key[:-1] in KINDS else key
            if kind not in KINDS:
                raise ValueError(f"unknown kind; known: {', '.join(KINDS)}, {', '.join(PARAMS)}")
            if key != kind or value.startswith("@"):
                frames, _, stations = value.lstrip("@").partition(":")
                spec.schedules.setdefault(kind, []).append(
                    Schedule(
                        _parse_frames(frames),
                        tuple(int(s) for s in stations.split("+")) if stations else (),
                    )
                )
            else:
                rate = float(value)
                if not 0.0 <= rate <= 1.0:
                    raise ValueError("a rate must be between 0 and 1")
                spec.rates[kind] = rate
        except ValueError as exc:
            raise ValueError(f"--fault {option}: {exc}") from None
    return spec


@dataclass
class Output:
    """What the runner does with one frame after the faults: write ``data``, then maybe stall
    for ``stall_s`` seconds (holding output), unplug, or restart the device's frame counter and
    clock (``reset``: a power blip or a firmware restart; it keeps streaming as set up)."""

    data: bytes
    stall_s: float = 0.0
    unplug: bool = False
    reset: bool = False


class FaultInjector:
    """Applies a :class:`FaultSpec` to frames, seeded so a fault pattern replays exactly."""

    def __init__(self, spec: FaultSpec, seed: int, log: Callable[[dict[str, Any]], None]) -> None:
        self._spec = spec
        self._rng = random.Random(seed)
        self._log = log
        self._out_of_range: dict[int, int] = {}
        """station -> last frame index of its out-of-range spell."""

    def _hits(self, kind: str, index: int, stations: Sequence[int]) -> list[int]:
        """Stations a fault of ``kind`` hits in frame ``index`` (empty: none).

        Frame-wide kinds return all stations when they strike.
        """
        hit: set[int] = set()
        for schedule in self._spec.schedules.get(kind, ()):
            if index in schedule.frames:
                if schedule.stations:
                    hit.update(s for s in schedule.stations if s in stations)
                elif kind in PER_RECORD:
                    hit.add(self._rng.choice(list(stations)))
                else:
                    hit.update(stations)
        rate = self._spec.rates.get(kind, 0.0)
        if rate > 0.0:
            if kind in PER_RECORD:
                hit.update(s for s in stations if self._rng.random() < rate)
            elif self._rng.random() < rate:
                hit.update(stations)
        return sorted(hit)

    def out_of_range(self, index: int, stations: Sequence[int]) -> frozenset[int]:
        """Stations out of range in frame ``index`` (asked before the frame is built)."""
        spell = int(self._spec.params["out_of_range_frames"])
        for s in self._hits("out_of_range", index, stations):
            if s not in self._out_of_range or self._out_of_range[s] < index:
                self._out_of_range[s] = index + spell - 1
                self._log(
                    {"fault": "out_of_range", "frame": index, "stations": [s], "frames": spell}
                )
        return frozenset(s for s, last in self._out_of_range.items() if index <= last)

    def apply(self, frame: Frame) -> Output:
        """The bytes that go out for ``frame`` and what happens after."""
        stations = [r.station for r in frame.records]
        where = {
            "frame": frame.index,
            "device_frame": frame.device_frame,
            "motion_frame": frame.motion_frame,
        }
        records = frame.records
        if self._hits("drop_frame", frame.index, stations):
            self._log({"fault": "drop_frame", **where, "stations": stations})
            records = []
        dropped = set(self._hits("drop_record", frame.index, stations)) if records else set()
        if dropped:
            self._log({"fault": "drop_record", **where, "stations": sorted(dropped)})
            records = [r for r in records if r.station not in dropped]
        parts = [r.data for r in records]
        kept = [r.station for r in records]
        for s in self._hits("truncate", frame.index, kept):
            i = kept.index(s)
            keep = self._rng.randrange(1, len(parts[i]))
            parts[i] = parts[i][:keep]
            self._log({"fault": "truncate", **where, "stations": [s], "kept_bytes": keep})
        for s in self._hits("bitflip", frame.index, kept):
            i = kept.index(s)
            bit = self._rng.randrange(len(parts[i]) * 8)
            flipped = bytearray(parts[i])
            flipped[bit >> 3] ^= 1 << (bit & 7)
            parts[i] = bytes(flipped)
            self._log(
                {"fault": "bitflip", **where, "stations": [s], "byte": bit >> 3, "bit": bit & 7}
            )
        if self._hits("garbage", frame.index, stations):
            n = self._rng.randint(1, max(1, int(self._spec.params["garbage_max"])))
            at = self._rng.randrange(len(parts) + 1)
            parts.insert(at, self._rng.randbytes(n))
            before = kept[at] if at < len(kept) else None
            self._log(
                {
                    "fault": "garbage",
                    **where,
                    "stations": [] if before is None else [before],
                    "bytes": n,
                }
            )
        out = Output(b"".join(parts))
        if self._hits("stall", frame.index, stations):
            out.stall_s = self._spec.params["stall_s"]
            self._log({"fault": "stall", **where, "stations": stations, "seconds": out.stall_s})
        if self._hits("reset", frame.index, stations):
            out.reset = True
            self._log({"fault": "reset", **where, "stations": stations})
        if self._hits("unplug", frame.index, stations):
            out.unplug = True
            self._log({"fault": "unplug", **where, "stations": stations})
        return out
