"""The published frame format (version 1): the one module that knows the JSON field names.

One JSON object per frame (see ``docs/wire-format.md``)::

    {"v":1,"seq":1234,"time":5.141667,"stations":[
      {"id":1,"state":"measured","pos":[x,y,z],"euler":[az,el,roll],"quat":[w,x,y,z]},
      {"id":2,"state":"filled","reason":"dropped","pos":[...],"euler":[...],"quat":[...]},
      {"id":3,"state":"lost","reason":"dropped"}]}

Encoding runs for every frame (240 Hz x 16 stations live, one frame a call; an hour of that in
a replay, thousands a call), so it is vectorised: numbers are printed with digit tables into
rows of 64-bit words for a whole batch of frames at once, one row per frame, with the byte 0 as
padding that is squeezed out in one pass (0 never occurs in JSON text). Per frame, Python only
prints the short header. Live and replay run the same code: a replay publishes byte for byte
what the live daemon did.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mocapd.pipeline.frames import Batch, Reason, State

VERSION = 1
"""Bumped on any change a subscriber could notice; additions of optional fields keep it."""

STATE_NAMES: dict[int, str] = {
    State.MEASURED: "measured",
    State.FILLED: "filled",
    State.PREDICTED: "predicted",
    State.LOST: "lost",
}
REASON_NAMES: dict[int, str] = {
    Reason.DROPPED: "dropped",
    Reason.CORRUPT: "corrupt",
    Reason.STALE: "stale",
    Reason.GLITCH: "glitch",
    Reason.DEVICE_ERROR: "device_error",
}
POSITION_DECIMALS: dict[str, int] = {"cm": 4, "in": 4, "mm": 3, "m": 6}
"""1 micrometre (1/25 000 inch) in every unit: below any magnetic tracker's resolution."""
EULER_DECIMALS = 4
"""0.0001 degree, ten times finer than the LIBERTY's 0.0012 degree resolution."""
QUAT_DECIMALS = 6
"""1e-6 per component, about 0.0001 degree."""
TIME_DECIMALS = 6
"""Microseconds."""

_INT_DIGITS = 5
"""Integer digits a number may have (100 m in mm): an entry with a number that rounds to 100000
or more in magnitude goes out lost."""
_FIXED = 6
"""Numbers are handled as integer counts of 1e-6 of their unit, whatever their decimals: exact
in floats and in int64 (below 10**11 < 2**53), and one digit split serves every column."""
_LIMIT = 10.0 ** (_INT_DIGITS + _FIXED)
_GROUP = 1000
"""The six fraction digits come from two tables of three digits each (cache-resident, where one
table of six digits would be 8 MB)."""
_CHUNK = 128
"""Frames encoded per pass of a large batch (a replay): the working arrays (about 2 MB for 16
stations) stay in the CPU cache; one pass over 4096 frames would stream them through memory
again and again. 64 to 256 encode a replay equally fast."""
_FIRST_CAPACITY = 8
"""Frames the working arrays hold at first: what a live read brings, with a gap's held frames
(160 kB for 16 stations)."""

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
U64 = NDArray[np.uint64]


def _word_table(texts: list[str], offset: int) -> U64:
    """Each text (spaces = padding) placed at byte ``offset`` of a little-endian 64-bit word."""
    width = len(texts[0])
    chars = np.frombuffer("".join(texts).replace(" ", "\0").encode(), np.uint8)
    raw = np.zeros((len(texts), 8), dtype=np.uint8)
    raw[:, offset : offset + width] = chars.reshape(len(texts), width)
    return raw.view("<u8")[:, 0].copy()


def _int_table(*extra: int) -> U64:
    """The integers 0 to 10**_INT_DIGITS - 1 right-aligned in bytes 3-7 of a word, leading zeros
    as padding: ``_word_table`` of their texts at offset 3, made from their digits (the texts
    are 100,000 strings: 38 ms and several MB at import), then the words ``extra``. A minus
    sign goes into byte 2 by :data:`_MINUS`. One table, made in place: it is the largest thing
    the encoder keeps (0.8 MB)."""
    n = 10**_INT_DIGITS
    i = np.arange(n)
    table = np.empty(n + len(extra), dtype="<u8")
    raw = table[:n].view(np.uint8).reshape(n, 8)
    raw[:] = 0
    for k in range(_INT_DIGITS):  # the digit worth 10**k, in the word's byte 7 - k
        raw[:, 7 - k] = np.where(i >= 10**k, ord("0") + (i // 10**k) % 10, 0)
    raw[0, 7] = ord("0")
    table[n:] = extra
    return table


def _text_words(text: str, words: int) -> U64:
    """``text`` as ``words`` little-endian 64-bit words, padded with 0 bytes."""
    raw = np.zeros(8 * words, dtype=np.uint8)
    raw[: len(text)] = np.frombuffer(text.encode(), np.uint8)
    return raw.view("<u8").copy()


def _n_words(text: str) -> int:
    return -(-len(text) // 8)


# A number is printed into a cell of two words, [0 0 sign i i i i i][. f f f g g g close]: the
# integer digits (right-aligned) from _INT, the sign OR-ed in (_MINUS), the first three fraction
# digits from _HI, the others and the character after the number (',' or ']' or none) from a
# section of _LO chosen per column by its decimals (3 to 6) and its place in its list. The second
# word is _HI ^ _LO: their bytes do not overlap.
_MIN_DEC = 3
_CLOSE = " ,]"
_HI = _word_table([f".{i:03d}" for i in range(_GROUP)], 0)
# The labels between the lists, '],"euler":[' and '],"quat":[', fill two cells of their own,
# printed like numbers: their value points past the integers of _INT at the label's
# first word, and their _LO entry is the second word xor _HI[0]. So all 12 cells of an entry
# share one stride and are written by the same calls.
_LABELS = ('],"euler":[', '],"quat":[')
_LABEL_WORDS = [_text_words(t, 2) for t in _LABELS]
_INT = _int_table(*(int(w[0]) for w in _LABEL_WORDS))
_LO = np.concatenate(
    [
        _word_table([f"{f'{i:03d}'[: d - _MIN_DEC]:<3}{close}" for i in range(_GROUP)], 4)
        for d in range(_MIN_DEC, _FIXED + 1)
        for close in _CLOSE
    ]
    + [np.array([w[1] ^ _HI[0] for w in _LABEL_WORDS])]
)
_MINUS = np.uint64(ord("-") << 16)
"""A negative number's sign, OR-ed into its _INT word: the byte before the integer digits."""
_COLON = np.uint64(ord(":"))
_ERROR_LABEL = _text_words(',"error"', 1)[0]
_BUTTON_LABEL = _text_words(',"button', 1)[0]
_QUOTE_COLON = np.uint64(ord('"') | ord(":") << 8)
"""The label's closing quote and the colon, in the bytes before the digits of an _INT word."""
_CELLS = 12
"""Cells per entry: position (3), the euler label, euler (3), the quat label, quaternion (4)."""
_LABEL_CELLS = (3, 7)


class Encoder:
    """Turns :class:`Batch` es into payloads; built once per configuration (tables per station).

    Each frame is one row of 64-bit words with the byte 0 as padding, one block per station: the
    prefix (``},{"id":2,"state":"filled","reason":"stale","pos":[``, from a table per station,
    state and reason), 12 cells, and two words for the error code when the batch has any. Every
    row ends in a newline; one ``bytes.translate`` pass deletes the padding (0 never occurs in
    JSON text) and a split cuts the frames apart. Per frame, Python only prints the header.

    A batch costs a fixed number of numpy calls whatever its size: a live frame pays their
    overhead, a replay their per-element cost. For both, every call works on contiguous arrays
    of one shape, kept from call to call (``[:n]`` of up to 128 frames, which a replay's
    batches are cut into): no allocation, no broadcasting, and the arrays stay in the CPU
    cache. So an encoder is not reentrant (the pipeline owns one).
    """

    def __init__(self, stations: Sequence[int], units: str) -> None:
        self.stations = tuple(stations)
        n_s = len(self.stations)
        self.decimals = (POSITION_DECIMALS[units], EULER_DECIMALS, QUAT_DECIMALS)
        """Decimals of positions, Euler angles, quaternions."""
        decimals = [self.decimals[0]] * 3 + [EULER_DECIMALS] * 3 + [QUAT_DECIMALS] * 4
        assert all(_MIN_DEC <= d <= _FIXED for d in decimals)
        close = [1, 1, 0, 1, 1, 0, 1, 1, 1, 2]  # index into _CLOSE: ',' or none or ']'
        numbers = [c for c in range(_CELLS) if c not in _LABEL_CELLS]
        scale, up, limit = np.ones(_CELLS), np.ones(_CELLS), np.full(_CELLS, np.inf)
        scale[numbers] = 10.0 ** np.array(decimals)
        up[numbers] = 10.0 ** (_FIXED - np.array(decimals))
        limit[numbers] = _LIMIT
        # Cell values of an entry that goes out lost; those of the label cells point at the
        # label words (scale 1, no limit).
        self._blank = np.zeros(_CELLS)
        lo_offset = np.zeros(_CELLS, dtype=np.int64)
        for c, d, cl in zip(numbers, decimals, close, strict=True):
            lo_offset[c] = ((d - _MIN_DEC) * len(_CLOSE) + cl) * _GROUP
        for k, c in enumerate(_LABEL_CELLS):
            self._blank[c] = (10**_INT_DIGITS + k) * 10.0**_FIXED
            lo_offset[c] = _LO.size - len(_LABEL_CELLS) + k
        self._cells = (scale, up, limit, lo_offset)
        # Prefixes per (station, state, reason); '},' closes the entry before.
        texts = [
            [_prefix_text(j, sid, code) for code in range(len(State) * len(Reason))]
            for j, sid in enumerate(self.stations)
        ]
        self._p_any = max((_n_words(t) for row in texts for t in row), default=0)
        self._prefix = np.array(
            [[_text_words(t, self._p_any) for t in row] for row in texts], dtype=np.uint64
        ).reshape(n_s, len(State), len(Reason), self._p_any)
        self._station_index = np.arange(n_s)[None, :]
        self._end_text = ("}" if n_s else "") + "]}"
        self._end = _text_words(self._end_text + "\n", 1)[0]
        # All measured and no error codes (the steady state): a narrower prefix (fewer padding
        # bytes to delete), and rows kept with their prefixes and ends in place.
        self._p_steady = max((_n_words(row[0]) for row in texts), default=0)
        self._work: dict[int, _Work] = {}
        self._allocate(_FIRST_CAPACITY)
        self.epoch = 0
        self._heads = self._head_formats()

    def set_epoch(self, epoch: int) -> None:
        """Frames from now on belong to numbering ``epoch`` (0: the first; printed only
        from 1 on, so a stream that never restarts reads as it always did)."""
        self.epoch = epoch
        self._heads = self._head_formats()

    def _head_formats(self) -> dict[bool, bytes]:
        """Each frame's header by one bytes %-format (half the cost of str formatting +
        encode), plain and for corrections."""
        epoch = f',"epoch":{self.epoch}' if self.epoch else ""
        return {
            corr: (
                f'{{"v":{VERSION},"seq":%d{epoch},"time":%.{TIME_DECIMALS}f'
                + (',"correction":true' if corr else "")
                + ',"stations":['
            ).encode()
            for corr in (False, True)
        }

    def steady_texts(self) -> tuple[bytes, ...]:
        """The texts of a frame with every entry measured and no error code, for code that
        prints such frames itself (the steady lane, ``mocapd/fastpath/lane.py``): the header
        before the seq, between seq and time, after the time; the Euler and quaternion labels;
        the end; then each station's prefix. Numbers go between them as :meth:`encode` prints
        them (see ``docs/wire-format.md``)."""
        head = self._heads[False]
        before_seq, rest = head.split(b"%d")
        before_time, after_time = rest.split(b"%%.%df" % TIME_DECIMALS)
        prefixes = [_prefix_text(j, sid, 0).encode() for j, sid in enumerate(self.stations)]
        labels = [t.encode() for t in _LABELS]
        return (before_seq, before_time, after_time, *labels, self._end_text.encode(), *prefixes)

    def encode(self, b: Batch, correction: bool = False) -> list[bytes]:
        """One compact JSON payload (no newline) per frame of ``b``."""
        n = b.state.shape[0]
        if n <= _CHUNK:
            return self._encode(b, correction)
        out: list[bytes] = []
        for a in range(0, n, _CHUNK):
            z = slice(a, a + _CHUNK)
            part = Batch(
                b.seq[z],
                b.time[z],
                b.state[z],
                b.reason[z],
                b.pos[z],
                b.euler[z],
                b.quat[z],
                b.error[z],
                None if b.button is None else b.button[z],
            )
            out += self._encode(part, correction)
        return out

    def _encode(self, b: Batch, correction: bool) -> list[bytes]:
        n = b.state.shape[0]
        if n == 0:
            return []
        w = self._work.get(n) or self._make_work(n)
        y = np.concatenate((b.pos, w.euler_label, b.euler, w.quat_label, b.quat), axis=2)
        # Rounding: half to even of the binary value scaled (np.rint), then exact integers.
        np.multiply(y, w.scale, out=y)
        np.rint(y, out=y)
        neg = y < 0  # not -0.0: a number that rounds to 0 is printed without a sign
        np.abs(y, out=y)
        np.multiply(y, w.up, out=y)
        ok = y < w.limit
        bad: NDArray[np.bool_] | None = None
        if np.count_nonzero(ok) != ok.size:
            # Not finite or not printable: never invent a number, the entry goes out lost.
            bad = ~np.all(ok, axis=2)
            y[bad] = self._blank
            neg[bad] = False
        np.multiply(neg, _MINUS, out=w.minus)  # the sign bytes, OR-ed in after the digits
        # Table indices: integer digits, then the fraction digits by three.
        ip, hi, lo = w.ip, w.hi, w.lo
        lo[...] = y  # exact: integers below 2**53
        # x - (x // d) * d, not x % d: numpy's int64 remainder has no fast path for a scalar
        # divisor (floor_divide has), four times the cost in a replay.
        tmp = w.tmp
        np.floor_divide(lo, _GROUP * _GROUP, out=ip)
        np.floor_divide(lo, _GROUP, out=hi)
        np.multiply(hi, _GROUP, out=tmp)
        lo -= tmp
        lo += w.lo_offset
        np.multiply(ip, _GROUP, out=tmp)
        hi -= tmp
        if bad is None and not (
            np.count_nonzero(b.state)
            or np.count_nonzero(b.reason)
            or np.count_nonzero(b.error)
            or (b.button is not None and bool((b.button >= 0).any()))
        ):
            rows, first, second = w.rows, w.first, w.second
            dead = None
        else:
            rows, first, second, dead = self._general_rows(b, bad)
        # ndarray.take with mode="clip": no bounds checks (the indices are in range by
        # construction) and none of np.take's Python-level dispatch.
        _INT.take(ip, out=first, mode="clip")
        np.bitwise_or(first, w.minus, out=first)
        cell = _HI.take(hi, mode="clip")
        cell ^= _LO.take(lo, mode="clip")
        second[...] = cell
        if dead is not None:  # a lost entry carries no numbers
            p = self._p_any
            rows[:, :-1].reshape(*dead.shape, -1)[:, :, p : p + 2 * _CELLS][dead] = 0
        # bytes.translate deletes the padding in one C pass, faster than a boolean mask.
        squeezed = rows.tobytes().translate(None, b"\0")
        head = self._heads[correction]
        if n == 1:  # live: no split (a scan of the whole text), one copy for the payload
            return [head % (b.seq.item(), b.time.item()) + memoryview(squeezed)[:-1]]
        bodies = squeezed.split(b"\n")
        return [
            head % (seq, t) + body_bytes
            for seq, t, body_bytes in zip(b.seq.tolist(), b.time.tolist(), bodies, strict=False)
        ]

    def _general_rows(
        self, b: Batch, bad: NDArray[np.bool_] | None
    ) -> tuple[U64, U64, U64, NDArray[np.bool_]]:
        """Rows for frames with other states or error codes: prefixes per entry, the error
        fields when any; the cell views, and the entries that go out lost."""
        n, n_s = b.state.shape
        dead = b.state == _LOST
        if bad is not None:
            dead |= bad
        flagged = b.error != 0
        has_error = bool(np.count_nonzero(flagged))
        # The stylus buttons of measured entries (never of a fill: it was not pressed).
        pressed = None if b.button is None else (b.button >= 0) & (b.state == State.MEASURED)
        has_button = pressed is not None and bool(pressed.any())
        p = self._p_any
        width = p + 2 * _CELLS + (2 if has_error else 0) + (2 if has_button else 0)
        rows = np.empty((n, n_s * width + 1), dtype=np.uint64)
        rows[:, -1] = self._end
        ent = rows[:, :-1].reshape(n, n_s, width)
        state = b.state if bad is None else np.where(dead, np.int8(_LOST), b.state)
        ent[:, :, :p] = self._prefix[self._station_index, state, b.reason]
        at = p + 2 * _CELLS
        if has_error:
            # Device error codes are a byte or a 16-bit status word: five digits hold them.
            digits = _INT.take(np.clip(b.error, 0, 10**_INT_DIGITS - 1), mode="clip")
            ent[:, :, at] = np.where(flagged, _ERROR_LABEL, 0)
            ent[:, :, at + 1] = np.where(flagged, digits | _COLON, 0)
            at += 2
        if has_button:
            assert b.button is not None and pressed is not None
            digits = _INT.take(np.clip(b.button, 0, 10**_INT_DIGITS - 1), mode="clip")
            ent[:, :, at] = np.where(pressed, _BUTTON_LABEL, 0)
            ent[:, :, at + 1] = np.where(pressed, digits | _QUOTE_COLON, 0)
        body = ent[:, :, p : p + 2 * _CELLS]
        return rows, body[:, :, 0::2], body[:, :, 1::2], dead

    def _allocate(self, capacity: int) -> None:
        """The kept arrays, for batches of up to ``capacity`` frames. A live daemon encodes a
        frame or a few at a time and keeps them small (a replay's take 2 MB for 16 stations);
        :meth:`_make_work` grows them, by doubling, up to :data:`_CHUNK`."""
        n_s = len(self.stations)
        shape = (capacity, n_s, _CELLS)
        scale, up, limit, lo_offset = self._cells
        self._scale = np.broadcast_to(scale, shape).copy()
        self._up = np.broadcast_to(up, shape).copy()
        self._limit = np.broadcast_to(limit, shape).copy()
        self._lo_offset = np.broadcast_to(lo_offset, shape).copy()
        labels = np.broadcast_to(self._blank[list(_LABEL_CELLS)], (capacity, n_s, 2))
        self._euler_label, self._quat_label = labels[:, :, :1].copy(), labels[:, :, 1:].copy()
        self._minus = np.empty(shape, dtype=np.uint64)
        self._int = np.empty(shape, dtype=np.int64)
        self._hi = np.empty(shape, dtype=np.int64)
        self._lo = np.empty(shape, dtype=np.int64)
        self._tmp = np.empty(shape, dtype=np.int64)
        width = self._p_steady + 2 * _CELLS
        self._steady = np.empty((capacity, n_s * width + 1), dtype=np.uint64)
        self._steady[:, -1] = self._end
        steady_ent = self._steady[:, :-1].reshape(capacity, n_s, width)
        steady_ent[:, :, : self._p_steady] = self._prefix[:, 0, 0, : self._p_steady]
        self._work.clear()  # views of the arrays replaced

    def _make_work(self, n: int) -> _Work:
        """The views of the kept arrays for batches of ``n`` frames (made once per ``n``)."""
        if n > len(self._steady):
            capacity = len(self._steady)
            while capacity < n:
                capacity *= 2
            self._allocate(min(capacity, _CHUNK))
        p = self._p_steady
        rows = self._steady[:n]
        body = rows[:, :-1].reshape(n, len(self.stations), p + 2 * _CELLS)[:, :, p:]
        w = _Work(
            self._euler_label[:n],
            self._quat_label[:n],
            self._scale[:n],
            self._up[:n],
            self._limit[:n],
            self._minus[:n],
            self._int[:n],
            self._hi[:n],
            self._lo[:n],
            self._tmp[:n],
            self._lo_offset[:n],
            rows,
            body[:, :, 0::2],
            body[:, :, 1::2],
        )
        self._work[n] = w
        return w


@dataclass(frozen=True)
class _Work:
    """Views of an encoder's kept arrays for one batch size (slicing them anew costs more)."""

    euler_label: FloatArray
    quat_label: FloatArray
    scale: FloatArray
    up: FloatArray
    limit: FloatArray
    minus: U64
    ip: IntArray
    hi: IntArray
    lo: IntArray
    tmp: IntArray
    lo_offset: IntArray
    rows: U64
    first: U64
    second: U64


def _prefix_text(j: int, sid: int, code: int) -> str:
    """The text before the numbers of station ``sid`` (the ``j``-th) for a (state, reason)."""
    st, rs = divmod(code, len(Reason))
    text = ("}," if j else "") + f'{{"id":{sid},"state":"{STATE_NAMES[st]}"'
    if rs != Reason.NONE:
        text += f',"reason":"{REASON_NAMES[rs]}"'
    return text + (',"pos":[' if st != State.LOST else "")


_LOST = int(State.LOST)


# --- reading frames back (plot, tests, goldens) ---------------------------------------------


@dataclass(frozen=True)
class Entry:
    """One station of a decoded frame; numbers are ``None`` for a lost entry."""

    id: int
    state: str
    reason: str | None
    pos: tuple[float, ...] | None
    euler: tuple[float, ...] | None
    quat: tuple[float, ...] | None
    error: int
    button: int | None = None
    """The stylus buttons pressed (bit 0: the first), where the device sends them."""


@dataclass(frozen=True)
class Frame:
    """A decoded message."""

    seq: int
    time: float
    correction: bool
    stations: tuple[Entry, ...]
    epoch: int = 0
    """The numbering ``seq`` belongs to (see ``docs/wire-format.md``)."""


class WireError(ValueError):
    """A line is not a frame of a version this module reads."""


def decode(payload: bytes | str) -> Frame:
    """Parse one message; raises :class:`WireError` naming the problem."""
    try:
        obj = json.loads(payload)
        if obj.get("v") != VERSION:
            raise WireError(f"unsupported version {obj.get('v')!r} (this reads {VERSION})")
        entries = tuple(
            Entry(
                id=int(e["id"]),
                state=str(e["state"]),
                reason=e.get("reason"),
                pos=_tuple(e.get("pos")),
                euler=_tuple(e.get("euler")),
                quat=_tuple(e.get("quat")),
                error=int(e.get("error", 0)),
                button=None if e.get("button") is None else int(e["button"]),
            )
            for e in obj["stations"]
        )
        return Frame(
            int(obj["seq"]),
            float(obj["time"]),
            bool(obj.get("correction")),
            entries,
            int(obj.get("epoch", 0)),
        )
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        if isinstance(e, WireError):
            raise
        raise WireError(f"not a frame: {e}") from None


STATE_CODES: dict[str, int] = {name: code for code, name in STATE_NAMES.items()}


def decode_numbers(payload: bytes) -> tuple[int, float, list[int], list[float | None]]:
    """The numbers of a frame for a numeric stream (the LSL outlet), at a third of
    :func:`decode`'s cost (no object per entry): ``seq``, ``time``, the station ids, and per
    station ``pos`` and ``quat`` (7 numbers, ``None`` for a lost entry's) then its state code
    (``frames.State``). Raises :class:`WireError`."""
    try:
        obj = json.loads(payload)
        if obj.get("v") != VERSION:
            raise WireError(f"unsupported version {obj.get('v')!r} (this reads {VERSION})")
        ids: list[int] = []
        values: list[float | None] = []
        for e in obj["stations"]:
            ids.append(e["id"])
            pos = e.get("pos")
            if pos is None:
                values += _NONE7
            else:
                values += pos
                values += e["quat"]
            values.append(STATE_CODES[e["state"]])
        return obj["seq"], obj["time"], ids, values
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        if isinstance(e, WireError):
            raise
        raise WireError(f"not a frame: {e}") from None


_NONE7: list[float | None] = [None] * 7


def _tuple(v: object) -> tuple[float, ...] | None:
    if v is None:
        return None
    if not isinstance(v, list):
        raise TypeError(f"expected a list of numbers, not {v!r}")
    return tuple(float(x) for x in v)
