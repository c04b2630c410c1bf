"""The Polhemus device controls (hemisphere, alignment, boresight, tip offset) as set-up steps.

LIBERTY/PATRIOT and FASTRAK share the ASCII commands (reference 1.2 and 2.4):
``H<st>,x,y,z`` (hemisphere vector; ``0,0,0`` turns on hemisphere tracking),
``A<st>,Ox,Oy,Oz,Xx,Xy,Xz,Yx,Yy,Yz`` (alignment frame: origin, a point on its +X axis, a point
in its XY plane), ``N<st>,x,y,z`` (tip offset) and the boresight (LIBERTY
``B<st>,az,el,roll,0``; FASTRAK ``G<st>,az,el,roll`` for the reference angles, then ``B<st>``).
The same command without its values asks for them, which is how each setting is checked.

Readings chosen where no source shows the bytes (see ``docs/decisions/070-device-controls.md``):
a LIBERTY in binary mode answers a query with a record header whose initiating command is the
query's letter and whose payload is the values as float32; a FASTRAK (set up in ASCII, before
``f``) answers ``2<st><letter>`` then the values as text and CR LF. The boresight is not
queried: without values ``B<st>`` would boresight again.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Callable

from mocapd.drivers.base import (
    HEMISPHERES,
    Alignment,
    DeviceSettings,
    SetupStep,
    UnexpectedReply,
    Vec3,
)
from mocapd.drivers.replies import ExactReply

TOLERANCE = 1e-3
"""How far a value read back may be from the one sent (the device prints 3 decimals in ASCII)."""


def hemisphere_vector(hemisphere: str) -> Vec3:
    """The ``H`` command's vector: the hemisphere's axis, or ``0,0,0`` to track it."""
    return HEMISPHERES.get(hemisphere, (0.0, 0.0, 0.0))


def alignment_points(a: Alignment) -> tuple[float, ...]:
    """The nine values of ``A``: the origin, the origin plus the frame's X axis, the origin
    plus its Y axis (the axes as R = Rz(az) Ry(el) Rx(roll) gives them, in the transmitter's
    frame; the device takes any points along them)."""
    az, el, roll = (math.radians(v) for v in a.angles)
    ca, sa, ce, se, cr, sr = (
        math.cos(az),
        math.sin(az),
        math.cos(el),
        math.sin(el),
        math.cos(roll),
        math.sin(roll),
    )
    x_axis = (ca * ce, sa * ce, -se)
    y_axis = (ca * se * sr - sa * cr, sa * se * sr + ca * cr, ce * sr)
    o = a.origin
    return (
        *o,
        *(oi + xi for oi, xi in zip(o, x_axis, strict=True)),
        *(oi + yi for oi, yi in zip(o, y_axis, strict=True)),
    )


def _numbers(values: tuple[float, ...]) -> bytes:
    """Comma-separated, 6 decimals at most, no trailing zeros (``1,0,-0.5``)."""
    texts = ((b"%.6f" % v).rstrip(b"0").rstrip(b".") for v in values)
    return b",".join(b"0" if t in (b"", b"-0") else t for t in texts)


def _same(got: tuple[float, ...], want: tuple[float, ...], what: str) -> None:
    if len(got) != len(want) or any(
        abs(g - w) > TOLERANCE * max(1.0, abs(w)) for g, w in zip(got, want, strict=True)
    ):
        raise UnexpectedReply(f"{what} reads back {_show(got)}, sent {_show(want)}")


def _show(values: tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{v:g}" for v in values) + ")"


QueryCheck = Callable[[int, bytes, tuple[float, ...], str], SetupStep]
"""Builds the step that asks station ``st`` for ``letter`` and checks the values."""


def liberty_query(preamble: bytes) -> QueryCheck:
    """The query step of a LIBERTY/PATRIOT in binary mode (a reading, see the module doc)."""
    header = struct.Struct("<2sBBBBH")

    def step(station: int, letter: bytes, want: tuple[float, ...], what: str) -> SetupStep:
        size = header.size + 4 * len(want)

        def verify(data: bytes) -> None:
            pre, st, cmd, err, _res, n = header.unpack_from(data)
            if pre != preamble or st != station or cmd != letter[0] or n != 4 * len(want):
                raise UnexpectedReply(f"not the {letter.decode()} reply of station {station}")
            if err not in (0, 0x20):
                raise UnexpectedReply(f"the device refused it (error {err})")
            _same(struct.unpack_from(f"<{len(want)}f", data, header.size), want, what)

        return SetupStep(
            letter + b"%d\r" % station,
            f"station {station}: {what} (read back)",
            ExactReply(size, verify, f"{size} bytes: header '{letter.decode()}' + floats"),
        )

    return step


class FastrakQueryReply:
    """``2<st><letter>`` then numbers separated by spaces, then CR LF."""

    def __init__(self, station: int, letter: bytes, want: tuple[float, ...], what: str) -> None:
        self._head = b"2%d%s" % (station, letter)
        self._want = want
        self._what = what
        self.description = f"'{self._head.decode()}' and {len(want)} numbers, CR LF"

    def __call__(self, received: bytes) -> int | None:
        end = received.find(b"\r\n")
        if end < 0:
            if len(received) > 256:
                raise UnexpectedReply("no CR LF")
            return None
        line = received[:end]
        if not line.startswith(self._head):
            raise UnexpectedReply(f"not a '{self._head.decode()}' reply")
        try:
            got = tuple(float(v) for v in re.split(rb"[ ,]+", line[3:].strip()))
        except ValueError:
            raise UnexpectedReply(f"not numbers: {line[3:]!r}") from None
        _same(got, self._want, self._what)
        return end + 2


def fastrak_query(station: int, letter: bytes, want: tuple[float, ...], what: str) -> SetupStep:
    return SetupStep(
        letter + b"%d\r" % station,
        f"station {station}: {what} (read back)",
        FastrakQueryReply(station, letter, want, what),
    )


def polhemus_control_steps(
    settings: DeviceSettings, query: QueryCheck, boresight: Callable[[int, Vec3], list[SetupStep]]
) -> list[SetupStep]:
    """The steps that set (and read back) every configured control, station by station."""
    steps: list[SetupStep] = []
    for st, c in settings.controls:
        if c.hemisphere is not None:
            vec = hemisphere_vector(c.hemisphere)
            steps.append(
                SetupStep(
                    b"H%d,%s\r" % (st, _numbers(vec)), f"station {st}: hemisphere {c.hemisphere}"
                )
            )
            steps.append(query(st, b"H", vec, f"hemisphere {c.hemisphere}"))
        if c.tip_offset is not None:
            steps.append(
                SetupStep(b"N%d,%s\r" % (st, _numbers(c.tip_offset)), f"station {st}: tip offset")
            )
            steps.append(query(st, b"N", c.tip_offset, "tip offset"))
        if c.alignment is not None:
            points = alignment_points(c.alignment)
            steps.append(
                SetupStep(b"A%d,%s\r" % (st, _numbers(points)), f"station {st}: alignment frame")
            )
            steps.append(query(st, b"A", points, "alignment frame"))
        if c.boresight is not None:
            steps.extend(boresight(st, c.boresight))
    return steps


def liberty_boresight(station: int, angles: Vec3) -> list[SetupStep]:
    """``B<st>,az,el,roll,0``: the sensor's orientation now reads as ``angles`` (the origin
    is not reset)."""
    return [
        SetupStep(
            b"B%d,%s,0\r" % (station, _numbers(angles)),
            f"station {station}: boresight to {_show(angles)}",
            once=True,
        )
    ]


def fastrak_boresight(station: int, angles: Vec3) -> list[SetupStep]:
    """``G<st>,az,el,roll`` (reference angles, read back), then ``B<st>`` (boresight now)."""
    return [
        SetupStep(
            b"G%d,%s\r" % (station, _numbers(angles)),
            f"station {station}: boresight reference angles",
            once=True,
        ),
        SetupStep(b"B%d\r" % station, f"station {station}: boresight", once=True),
    ]
