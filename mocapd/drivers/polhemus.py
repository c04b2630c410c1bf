"""Polhemus output lists: the item table and the compiled per-list record layout.

FASTRAK (IEEE binary) and the Liberty class (LIBERTY, PATRIOT, LATUS) share the idea: a small
header, then the items of the output list in order, floats as little-endian float32. They
differ in the header and in what some item codes mean (item 11 is the quaternion on a FASTRAK
and the distortion level on a LIBERTY), so each family passes its own header and item table
to :func:`compile_layout`, and everything else (struct formats, the run regex, the record
builder, the encoder and the diagnosis of a bad record) is built here once.
"""

from __future__ import annotations

import math
import re
import struct
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from itertools import repeat
from typing import Any, Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from mocapd.drivers.base import Event, IntColumn, PackedRecords, Record, RecordArrays
from mocapd.drivers.framing import Accepted, Examined, Failed, float_top_byte_class

RecordField = Literal[
    "position", "euler", "quaternion", "timestamp_ms", "frame_count", "distortion", "button"
]


@dataclass(frozen=True)
class Item:
    """One output-list item: its bytes, the :class:`Record` field it fills, its sanity bound.

    ``literal`` items (space, CR LF) carry no value and must be those exact bytes; float items
    must be finite and below ``2**limit_exp`` in magnitude (see :func:`float_top_byte_class`).
    """

    code: int
    name: str
    count: int = 0
    fmt: str = ""
    field: RecordField | None = None
    literal: bytes = b""
    limit_exp: int = 0
    bias: int = 0
    """Subtracted from the wire's integer to give the field (an ASCII digit: ``ord('0')``)."""

    @property
    def size(self) -> int:
        return len(self.literal) or struct.calcsize("<" + self.count * self.fmt)

    @property
    def pattern(self) -> bytes:
        """The regex that the item's bytes must match."""
        if self.literal:
            return b"".join(b"\\x%02x" % b for b in self.literal)
        if self.fmt == "f":
            return (b"..." + float_top_byte_class(self.limit_exp)) * self.count
        return b"." * self.size


def space() -> Item:
    return Item(0, "space", literal=b" ")


def crlf() -> Item:
    return Item(1, "CR LF", literal=b"\r\n")


POSITION_LIMIT_EXP = 11
"""Positions must be below 2048 (cm or in): far beyond any magnetic tracker's range, yet it
rejects the huge values a flipped exponent bit makes."""
ANGLE_LIMIT_EXP = 9
"""Euler angles must be below 512 degrees (devices send -180..180)."""
UNIT_LIMIT_EXP = 1
"""Quaternion components must be below 2 (devices send unit quaternions)."""


def vector(code: int, name: str, field: RecordField, count: int, limit_exp: int) -> Item:
    return Item(code, name, count, "f", field, limit_exp=limit_exp)


def integer(code: int, name: str, field: RecordField, fmt: str) -> Item:
    return Item(code, name, 1, fmt, field)


@dataclass(frozen=True)
class Header:
    """A family's record header as the layout compiler needs it.

    ``unpack_fmt`` returns only the header values the record needs (pad bytes ``x`` for the
    rest), which ``station_expr`` and ``error_expr`` turn into the record's station and error
    (Python expressions over ``h0``, ``h1``...); ``pack_fmt`` is the full header for encoding.
    """

    unpack_fmt: str
    pack_fmt: str
    station_expr: str
    error_expr: str
    """Evaluated on single values (the record builder) and on whole columns (:class:`PackedReader`),
    so it must be arithmetic, not a conditional expression."""


@dataclass(frozen=True)
class Layout:
    """A compiled output list: sizes, formats, the regexes and the fast record builder."""

    items: tuple[Item, ...]
    header: Header
    header_size: int
    payload_size: int
    pack: struct.Struct
    payload_pattern: bytes
    build: Callable[[memoryview | bytes], list[Record]]
    """Records from a buffer of whole records, back to back (checked beforehand)."""
    packed: PackedReader
    """The same buffer read as arrays (:class:`~mocapd.drivers.base.PackedRecords`)."""

    @property
    def size(self) -> int:
        return self.header_size + self.payload_size

    def item_values(self, record: Record) -> list[Any]:
        """The values the items of this list take from ``record``, in pack order."""
        values: list[Any] = []
        for item in self.items:
            if item.literal:
                values.append(item.literal)
                continue
            assert item.field is not None
            value = getattr(record, item.field)
            if value is None:
                raise ValueError(
                    f"output item {item.code} ({item.name}): record has no {item.field}"
                )
            if item.count == 1:
                values.append(value + item.bias)
            else:
                values.extend(value)
        return values

    def diagnose(self, payload: bytes) -> str:
        """Why ``payload`` (the bytes after the header) fails the list's checks."""
        offset = 0
        for item in self.items:
            chunk = payload[offset : offset + item.size]
            if item.literal and chunk != item.literal:
                want = item.literal.hex(" ")
                return f"item {item.code} ({item.name}) is {chunk.hex(' ')}, not {want}"
            if item.fmt == "f":
                limit = 2.0**item.limit_exp
                for v in struct.unpack(f"<{item.count}f", chunk):
                    if not math.isfinite(v) or abs(v) >= limit:
                        return f"item {item.code} ({item.name}) value {v!r} is implausible"
            offset += item.size
        return "payload does not match the output list"


_FIELD_ORDER: tuple[str, ...] = Record._fields


def compile_layout(header: Header, items: Sequence[Item]) -> Layout:
    """Compile an output list into struct formats, a payload regex and a record builder.

    The builder is generated source (as :func:`collections.namedtuple` does) because it is
    the decoder's inner loop: one ``struct.iter_unpack`` over a run of records, and per record
    one tuple display, with no per-field branching or attribute lookups. That is what makes
    over a million records a second possible in pure Python.
    """
    items = tuple(items)
    unpack_parts = [header.unpack_fmt]
    pack_parts = [header.pack_fmt]
    header_struct = struct.Struct("<" + header.unpack_fmt)
    n_header = len(header_struct.unpack(bytes(header_struct.size)))
    names = [f"h{i}" for i in range(n_header)]
    exprs: dict[str, str] = {"station": header.station_expr, "error": header.error_expr}
    for k, item in enumerate(items):
        if item.literal:
            unpack_parts.append(f"{len(item.literal)}x")
            pack_parts.append(f"{len(item.literal)}s")
            continue
        unpack_parts.append(f"{item.count}{item.fmt}")
        pack_parts.append(f"{item.count}{item.fmt}")
        vals = [f"v{k}_{j}" for j in range(item.count)]
        names.extend(vals)
        assert item.field is not None
        if item.count == 1:
            exprs[item.field] = f"({vals[0]} - {item.bias})" if item.bias else vals[0]
        else:
            exprs[item.field] = "(" + ", ".join(vals) + ")"
    unpack = struct.Struct("<" + "".join(unpack_parts))
    pack = struct.Struct("<" + "".join(pack_parts))
    header_size = struct.calcsize("<" + header.pack_fmt)
    defaults = {"error": "0"}
    fields = ", ".join(exprs.get(f, defaults.get(f, "None")) for f in _FIELD_ORDER)
    src = (
        "def build(data):\n"
        f"    return list(_map(_new, _repeat(_Record), [({fields},) for {', '.join(names)},"
        " in _iter(data)]))\n"
    )
    namespace: dict[str, Any] = {
        "_map": map,
        "_new": tuple.__new__,
        "_repeat": repeat,
        "_Record": Record,
        "_iter": unpack.iter_unpack,
    }
    exec(compile(src, f"<layout {header.pack_fmt} {[i.code for i in items]}>", "exec"), namespace)
    build = namespace["build"]
    return Layout(
        items=items,
        header=header,
        header_size=header_size,
        payload_size=pack.size - header_size,
        pack=pack,
        payload_pattern=b"".join(item.pattern for item in items),
        build=build,
        packed=PackedReader(header, items, pack.size, build),
    )


_NUMPY_CODE = {"B": "u1", "H": "<u2", "I": "<u4", "i": "<i4", "f": "<f4"}
_VALUE_FIELDS = ("position", "euler", "quaternion")


class RecordOffsets(NamedTuple):
    """Where the fields of a layout's records sit, for code that reads the bytes itself (the
    daemon's steady lane, ``mocapd/fastpath/lane.py``)."""

    size: int
    header_size: int
    """The header's bytes, which alone give a record's station and error."""
    spans: tuple[tuple[int, int], ...]
    """(byte offset, float32 count) of the values: position, Euler, quaternion, as present,
    in that order, adjacent fields merged (:attr:`RecordArrays.values` reads them so)."""
    present: tuple[bool, bool, bool]
    timestamp: tuple[int, int] | None
    """(byte offset, width) of the timestamp, little-endian unsigned; ``None``: not sent (or
    not unsigned). The same for :attr:`frame_count`."""
    frame_count: tuple[int, int] | None


class PackedReader:
    """Reads whole records of one layout as arrays (the :class:`~mocapd.drivers.base.PackedLayout`
    of a run): the bytes as a (records, size) matrix, each field a column slice viewed as its
    type, the header's station and error expressions evaluated on whole columns.

    Plain slices, not a structured dtype: a structured field access costs a microsecond or
    more, and this runs on every live read."""

    def __init__(
        self,
        header: Header,
        items: tuple[Item, ...],
        size: int,
        build: Callable[[memoryview | bytes], list[Record]],
    ) -> None:
        self.records = build
        self.size = size
        self._heads: list[tuple[int, str]] = []
        at = 0
        for count, code in re.findall(r"(\d*)([xBHIifs])", header.unpack_fmt):
            if code == "x":
                at += int(count or 1)
                continue
            self._heads.append((at, _NUMPY_CODE[code]))
            at += struct.calcsize("<" + code)
        at = struct.calcsize("<" + header.pack_fmt)
        where: dict[str, tuple[int, Item]] = {}
        for item in items:
            if item.field is not None and not item.literal:
                where[item.field] = (at, item)
            at += item.size
        assert at == size
        # The header expressions are the layout's own source text, as for the record builder.
        args = ", ".join(f"h{i}" for i in range(len(self._heads)))
        self._station = eval(f"lambda {args}: {header.station_expr}")
        self._error = eval(f"lambda {args}: {header.error_expr}")
        self.present: tuple[bool, bool, bool] = (
            "position" in where,
            "euler" in where,
            "quaternion" in where,
        )
        # Byte spans of the float values in the order position, Euler, quaternion, merged
        # where they are adjacent (position then Euler, in most output lists: one span).
        spans: list[list[int]] = []
        for f in _VALUE_FIELDS:
            if f in where:
                off, item = where[f]
                if spans and spans[-1][1] == off:
                    spans[-1][1] = off + item.size
                else:
                    spans.append([off, off + item.size])
        self._spans = [(a, b) for a, b in spans]
        self._width = sum((b - a) // 4 for a, b in self._spans)
        self._ints = [
            (where[f][0], _NUMPY_CODE[where[f][1].fmt]) if f in where else None
            for f in ("timestamp_ms", "frame_count")
        ]
        self._button: tuple[int, str, int] | None = None
        """(offset, numpy code, bias) of the stylus item, where the list has one."""
        if "button" in where:
            at_b, item_b = where["button"]
            skip = item_b.fmt.count("x")  # pad bytes before the value (FASTRAK item 16)
            code = _NUMPY_CODE[item_b.fmt.replace("x", "")]
            self._button = (at_b + skip, code, item_b.bias)
        ts, fc = (
            None if c is None or "u" not in c[1] else (c[0], int(c[1][-1])) for c in self._ints
        )
        self.offsets = RecordOffsets(
            size,
            struct.calcsize("<" + header.pack_fmt),
            tuple((a, (b - a) // 4) for a, b in self._spans),
            self.present,
            ts,
            fc,
        )

    def arrays(self, data: bytes) -> RecordArrays:
        raw = np.frombuffer(data, dtype=np.uint8).reshape(-1, self.size)
        heads = [_column(raw, off, code) for off, code in self._heads]
        if len(self._spans) == 1:
            a, b = self._spans[0]
            values = raw[:, a:b].view("<f4").astype(np.float64)
        else:
            values = np.empty((raw.shape[0], self._width))
            col = 0
            for a, b in self._spans:
                w = (b - a) // 4
                values[:, col : col + w] = raw[:, a:b].view("<f4")
                col += w
        ts, fc = (None if c is None else _column(raw, *c) for c in self._ints)
        button = None
        if self._button is not None:
            at_b, code, bias = self._button
            button = _column(raw, at_b, code).astype(np.int64) - bias
        return RecordArrays(
            station=self._station(*heads),
            error=self._error(*heads),
            values=values,
            present=self.present,
            timestamp_ms=ts,
            frame_count=fc,
            button=button,
        )


def _column(raw: NDArray[np.uint8], offset: int, code: str) -> IntColumn:
    """One integer field of every record: a strided view of the bytes, not a copy (the live
    path reads a frame's run once and compares a few columns)."""
    if code == "u1":
        return raw[:, offset]
    width = int(code[-1])
    column: IntColumn = raw[:, offset : offset + width].view(code)[:, 0]
    return column


def resolve_items(output: Sequence[int], table: Mapping[int, Item]) -> tuple[list[Item], list[str]]:
    """The items of an output list, and its problems (unknown codes, two items for one field)."""
    problems: list[str] = []
    items: list[Item] = []
    seen: dict[str, int] = {}
    for code in output:
        item = table.get(code)
        if item is None:
            problems.append(f"output: item {code} unknown or not supported")
            continue
        if item.field is not None:
            if item.field in seen:
                problems.append(
                    f"output: items {seen[item.field]} and {code} both give {item.field}"
                )
            seen[item.field] = code
        items.append(item)
    if not output:
        problems.append("output: the list is empty")
    return items, problems


UNDECIDED = -1
""":meth:`FixedRecordFraming.inner_records`: a record may start inside, its bytes are not all in."""


class FixedRecordFraming(ABC):
    """The framing Polhemus binary records share: a known start, a short header, then a fixed
    length set by the output list, with no checksum (see :class:`~mocapd.drivers.framing.Framing`).

    A record is accepted when its bytes match the compiled pattern (header fields, literal
    terminators, plausible floats) and no other whole valid record starts inside it: that
    last check catches a record cut short and followed at once by the next, whose bytes can
    pass every other check. Families supply the start bytes, the header pattern and two
    hooks: :meth:`check_header` (examine one header, say why it is wrong) and
    :meth:`header_ok` (could a header start here).
    """

    def __init__(self, layout: Layout, start: bytes, header_pattern: bytes) -> None:
        self.layout = layout
        self._start = start
        self._build = layout.build
        self._size = layout.size
        pattern = header_pattern + layout.payload_pattern
        self._one = re.compile(pattern, re.DOTALL)
        self._run = re.compile(b"(?:" + pattern + b")+", re.DOTALL)
        self.emit_packed = False
        """Runs of whole records come out as one :class:`PackedRecords` each (the daemon's
        batch form) instead of as records."""

    @abstractmethod
    def check_header(self, buf: bytes, pos: int, final: bool) -> Examined | int:
        """A verdict on the whole header at ``pos``, or the station it names when it is good
        (``final``: no more bytes will come)."""

    @abstractmethod
    def header_ok(self, buf: bytes, pos: int) -> bool | None:
        """Whether a valid header starts at ``pos`` (``None``: its bytes are not all in)."""

    def run(self, buf: bytes, pos: int, out: list[Event]) -> int:
        m = self._run.match(buf, pos)
        if m is None:
            return pos
        end = m.end()
        # A record cut short and followed by the next one can pass every byte check only as
        # the last record of a run: the regex then goes on at a position inside the next
        # record, where no valid header is. So only the last record needs the inner-record
        # check; examine() judges it alone.
        if next(self.inner_records(buf, end - self._size), None) is not None:
            end -= self._size
        if end > pos:
            if self.emit_packed:
                data = buf if pos == 0 and end == len(buf) else buf[pos:end]
                out.append(PackedRecords(data, (end - pos) // self._size, self.layout.packed))
            else:
                out.extend(self._build(memoryview(buf)[pos:end]))
        return end

    @property
    def start(self) -> bytes:
        """The bytes every record starts with."""
        return self._start

    def allowed_bytes(self, record: bytes) -> bytes:
        """The values each byte of a record may take, as the record pattern judges them: for
        byte ``i`` a 256-bit set, bit ``v`` of bytes ``32 i .. 32 i + 31``.

        For code that checks records without the regex (the daemon's steady lane,
        ``lane.py``). The sets are probed from the pattern itself, with the valid ``record``
        changed one byte at a time, so there is one definition of a valid record. That is
        exact because the pattern is a sequence of one-byte atoms (a literal, a class or
        any byte), which judge each byte alone."""
        size = self._size
        if len(record) != size or self._one.fullmatch(record) is None:
            raise ValueError("allowed_bytes needs one valid record")
        sets = bytearray(32 * size)
        probe = bytearray(record)
        for i in range(size):
            for v in range(256):
                probe[i] = v
                if self._one.fullmatch(probe) is not None:
                    sets[32 * i + v // 8] |= 1 << (v % 8)
            probe[i] = record[i]
        return bytes(sets)

    def examine(self, buf: bytes, pos: int, final: bool = False) -> Examined:
        start = self._start
        head = buf[pos : pos + len(start)]
        if not start.startswith(head) or not head:
            return Failed(f"no {start.decode()!r} record start")
        cut_short = Failed("input ended inside a record", True)
        if len(head) < len(start) or len(buf) - pos < self.layout.header_size:
            return cut_short if final else None
        verdict = self.check_header(buf, pos, final)
        if not isinstance(verdict, int):
            return verdict
        station = verdict
        if len(buf) - pos < self._size:
            return cut_short._replace(station=station) if final else None
        if self._one.match(buf, pos) is None:
            payload = buf[pos + self.layout.header_size : pos + self._size]
            return Failed(self.layout.diagnose(payload), True, station)
        verdict = self.overlap_verdict(buf, pos, final)
        if verdict is None:
            return None
        if verdict:
            return Failed(f"record cut short: the next one starts at +{verdict}", True, station)
        return Accepted(self._build(buf[pos : pos + self._size])[0], self._size)

    def overlap_verdict(self, buf: bytes, pos: int, final: bool) -> int | None:
        """0 when the valid record at ``pos`` is whole; the offset of the record inside it
        when it is a record cut short; ``None`` while the bytes to decide are not all in.

        Two readings overlap when a valid record starts inside this one: this record is
        whole, or it was cut short and the next one starts inside it. The bytes that follow
        decide. If a valid record follows this one (or the input ends there), it is whole:
        a record cut short is followed by the middle of the next. If not, it was cut short,
        unless the inner record is no better reading (see :meth:`_viable`): then the inner
        one is the coincidence, this record is whole and something damaged follows it.
        """
        follows: bool | None = None
        for inner in self.inner_records(buf, pos):
            if inner == UNDECIDED:
                return 0 if final else None
            if follows is None:
                follows = self.record_at(buf, pos + self._size, final)
                if follows is None:
                    return None
            if follows:
                return 0
            viable = self._viable(buf, pos + inner, pos + self._size, final)
            if viable is None:
                return None
            if viable:
                return inner
        return 0

    def _viable(self, buf: bytes, pos: int, outer_end: int, final: bool) -> bool | None:
        """Whether the inner record at ``pos`` can be the record that cut the outer one
        (ending at ``outer_end``) short: not if a record inside it starts past the outer
        one (outer + that one explain more bytes than it alone) or is confirmed by the
        record after it."""
        for inner in self.inner_records(buf, pos):
            if inner == UNDECIDED:
                return True if final else None
            if pos + inner >= outer_end:
                return False
            confirmed = self.record_at(buf, pos + inner + self._size, final)
            if confirmed is None:
                return None
            if confirmed:
                return False
        return True

    def record_at(self, buf: bytes, pos: int, final: bool) -> bool | None:
        """Whether a whole valid record starts at ``pos`` (``True`` also at the very end of
        the input); ``None`` while its bytes are not all in."""
        if pos >= len(buf):
            return True if final else None
        ok = self.header_ok(buf, pos)
        if ok is None or (ok and len(buf) - pos < self._size):
            return True if final else None
        return bool(ok) and self._one.match(buf, pos) is not None

    def next_start(self, buf: bytes, pos: int) -> int:
        start = self._start
        i = buf.find(start, pos)
        if i >= 0:
            return i
        # A start cut off by the end of the buffer: keep it for the next feed.
        for keep in range(min(len(start) - 1, len(buf) - pos), 0, -1):
            if start.startswith(buf[len(buf) - keep :]):
                return len(buf) - keep
        return len(buf)

    def inner_records(self, buf: bytes, pos: int) -> Iterator[int]:
        """Offsets of the whole valid records starting inside the record at ``pos``.

        The search runs up to the record's last byte, so a start cut by its end counts too.
        Ends with ``UNDECIDED`` when a valid header starts inside but the rest of its record
        is not in ``buf`` yet.
        """
        start = self._start
        stop = pos + self._size + len(start) - 1
        i = buf.find(start, pos + 1, stop)
        while i >= 0:
            ok = self.header_ok(buf, i)
            if ok is None or (ok and len(buf) - i < self._size):
                yield UNDECIDED
                return
            if ok and self._one.match(buf, i):
                yield i - pos
            i = buf.find(start, i + 1, stop)
