"""The published frame format (version 1): the one module that knows the JSON field names.

One JSON object per frame (see ``docs/wire-format.md``)::

    {"v":1,"seq":1234,"time":5.141667,"stations":[
      {"id":1,"state":"measured","pos":[x,y,z],"euler":[az,el,roll],"quat":[w,x,y,z]},
      {"id":2,"state":"filled","reason":"dropped","pos":[...],"euler":[...],"quat":[...]},
      {"id":3,"state":"lost","reason":"dropped"}]}

Encoding runs for every frame (240 Hz x 16 stations live; an hour of that in a replay), so it
is vectorised: numbers are printed with digit tables into a byte matrix for a whole batch of
frames at once, one row per frame, with the byte 0 as padding that is squeezed out in one pass
(0 never occurs in JSON text). Per frame, Python only prints the short header.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mocapd.daemon.frames import Reason, State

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
"""Integer digits a number may have (|v| < 100000: 100 m in mm); beyond that an entry is lost."""
_MAX_DEC = 6
_LIMIT = 10.0**_INT_DIGITS
_CELL = 16
"""Bytes per printed number: two little-endian words, ``[sign 0 0 i i i i i][. f f f f f f 0]``
(integer digits right-aligned, the 0 padding squeezed out later)."""

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
U8 = NDArray[np.uint8]
U64 = NDArray[np.uint64]


def _word_table(texts: list[str], offset: int) -> U64:
    """Each text (spaces = padding) placed at byte ``offset`` of a little-endian 64-bit word."""
    width = len(texts[0])
    chars = np.frombuffer("".join(texts).replace(" ", "\0").encode(), np.uint8)
    raw = np.zeros((len(texts), 8), dtype=np.uint8)
    raw[:, offset : offset + width] = chars.reshape(len(texts), width)
    return raw.view("<u8")[:, 0].copy()


_INT_WORD = _word_table([f"{i:>{_INT_DIGITS}d}" for i in range(10**_INT_DIGITS)], 3)
_FRAC_HI = _word_table([f".{i:02d}" for i in range(100)], 0)
_FRAC_LO = _word_table([f"{i:04d}" for i in range(10_000)], 3)
_MINUS = np.uint64(ord("-"))


def _frac_mask(decimals: NDArray[np.int64]) -> U64:
    """(K,) word masks keeping the point and each column's fraction digits."""
    raw = np.zeros((decimals.size, 8), dtype=np.uint8)
    for k, d in enumerate(decimals.tolist()):
        raw[k, : 1 + d] = 0xFF
    return raw.view("<u8")[:, 0].copy()


def format_numbers(values: FloatArray, decimals: NDArray[np.int64], mask: U64 | None = None) -> U8:
    """(..., K) numbers -> (..., K, 16) ASCII with 0 padding; ``decimals`` (K,) per column.

    Rounds half to even at ``decimals`` (of the binary value scaled); no sign on a number that
    rounds to 0. Values must be finite and below ``_LIMIT`` in magnitude (the caller checks).
    All arithmetic is on floats (exact on integers below 2**53), the digits come from tables.
    ``mask``: :func:`_frac_mask` of ``decimals``, when the caller keeps it.
    """
    scale = 10.0 ** decimals.astype(np.float64)
    x = np.abs(values)  # in place from here: these arrays are large in a replay
    x *= scale
    np.rint(x, out=x)
    # Integer parts by a floored quotient, exact here (x < 2**53 is an integer, and the
    # quotient's rounding error, below ip * 2**-52, is far less than 1 / scale): four times
    # cheaper than np.divmod on floats.
    ip = _floor_div(x, scale)
    frac = x - ip * scale
    frac *= 10.0 ** (_MAX_DEC - decimals)
    hi = _floor_div(frac, 1e4)
    lo = frac - hi * 1e4
    out = np.empty((*values.shape, 2), dtype="<u8")
    # np.take with mode="clip" skips the bounds checks of fancy indexing (the indices are in
    # range by construction), and the sign is or-ed in arithmetically, not by a mask.
    w0 = np.take(_INT_WORD, ip.astype(np.intp), mode="clip")
    neg = values < 0
    neg &= x != 0
    w0 |= neg * _MINUS
    out[..., 0] = w0
    if mask is None:
        mask = _frac_mask(decimals)
    w1 = np.take(_FRAC_HI, hi.astype(np.intp), mode="clip")
    w1 |= np.take(_FRAC_LO, lo.astype(np.intp), mode="clip")
    w1 &= mask
    out[..., 1] = w1
    return out.view(np.uint8).reshape(*values.shape, _CELL)


def _floor_div(x: FloatArray, d: FloatArray | float) -> FloatArray:
    """``floor(x / d)`` for integer-valued ``x`` and powers of ten ``d`` as in the callers."""
    q = x / d
    np.floor(q, out=q)
    return q


def _ascii(s: str) -> U8:
    return np.frombuffer(s.encode(), dtype=np.uint8)


@dataclass(frozen=True)
class Batch:
    """Frames to encode, as arrays: N frames of S stations (the configured order).

    ``state``/``reason`` hold :class:`State`/:class:`Reason` codes; numbers of ``lost`` entries
    are ignored. ``error`` is the device's error code per entry (0: none).
    """

    seq: IntArray  # (N,)
    time: FloatArray  # (N,)
    state: NDArray[np.int8]  # (N, S)
    reason: NDArray[np.int8]  # (N, S)
    pos: FloatArray  # (N, S, 3), published unit
    euler: FloatArray  # (N, S, 3), degrees
    quat: FloatArray  # (N, S, 4), w first
    error: IntArray  # (N, S)


class Encoder:
    """Turns :class:`Batch` es into payloads; built once per configuration (tables per station)."""

    def __init__(self, stations: Sequence[int], units: str) -> None:
        self.stations = tuple(stations)
        n_s = len(self.stations)
        self._decimals = np.array(
            [POSITION_DECIMALS[units]] * 3 + [EULER_DECIMALS] * 3 + [QUAT_DECIMALS] * 4,
            dtype=np.int64,
        )
        self._mask = _frac_mask(self._decimals)
        # Entry prefix per (station, state, reason): '{"id":2,"state":"filled","reason":"stale"'
        # with the separating comma for every station but the first, padded with 0.
        prefixes: list[list[bytes]] = []
        for j, sid in enumerate(self.stations):
            row = []
            for code in range(len(State) * len(Reason)):
                st, rs = divmod(code, len(Reason))
                text = ("," if j else "") + f'{{"id":{sid},"state":"{STATE_NAMES[st]}"'
                if rs != Reason.NONE:
                    text += f',"reason":"{REASON_NAMES[rs]}"'
                row.append(text.encode())
            prefixes.append(row)
        width = max(len(p) for row in prefixes for p in row)
        self._prefix = np.zeros((n_s, len(State) * len(Reason), width), dtype=np.uint8)
        for j, row in enumerate(prefixes):
            for code, p in enumerate(row):
                self._prefix[j, code, : len(p)] = np.frombuffer(p, dtype=np.uint8)
        # An entry: the prefix, a label before each number cell, ']', room for the error
        # field, '}'. The constant bytes live in one template row; cells are copied in.
        labels = [',"pos":[', ",", ",", '],"euler":[', ",", ",", '],"quat":[', ",", ",", ","]
        parts: list[U8] = [np.zeros(width, dtype=np.uint8)]
        self._cell_slices: list[slice] = []
        pos = width
        for lab in labels:
            parts.append(_ascii(lab))
            pos += len(lab)
            self._cell_slices.append(slice(pos, pos + _CELL))
            parts.append(np.zeros(_CELL, dtype=np.uint8))
            pos += _CELL
        parts.append(_ascii("]"))
        self._body = slice(width, pos + 1)
        self._err_label = _ascii(',"error":')
        self._err = slice(pos + 1, pos + 1 + self._err_label.size + 8)
        parts += [np.zeros(self._err.stop - self._err.start, dtype=np.uint8), _ascii("}")]
        self._template = np.concatenate(parts)
        self._columns = np.arange(n_s)[None, :]
        self._frame_end = _ascii("]}\n")
        # Each frame's header by one bytes %-format (half the cost of str formatting + encode).
        self._heads = {
            corr: (
                f'{{"v":{VERSION},"seq":%d,"time":%.{TIME_DECIMALS}f'
                + (',"correction":true' if corr else "")
                + ',"stations":['
            ).encode()
            for corr in (False, True)
        }

    def encode(self, b: Batch, correction: bool = False) -> list[bytes]:
        """One compact JSON payload (no newline) per frame of ``b``."""
        n, n_s = b.state.shape
        if n == 0:
            return []
        nums = np.concatenate([b.pos, b.euler, b.quat], axis=2)  # (N, S, 10)
        lost = (b.state == _LOST) | ~(np.abs(nums) < _LIMIT).all(axis=2)
        # Not finite or not printable: never invent a number, the entry goes out lost.
        any_lost = bool(lost.any())  # mostly not: skip the masked work (live calls are small)
        state = np.where(lost, np.int8(_LOST), b.state) if any_lost else b.state
        if any_lost:
            nums[lost] = 0.0  # printable placeholders, blanked below
        w = self._template.size
        rows = np.empty((n, n_s * w + self._frame_end.size), dtype=np.uint8)
        rows[:, n_s * w :] = self._frame_end
        ent = rows[:, : n_s * w].reshape(n, n_s, w)
        ent[:] = self._template
        ent[..., : self._body.start] = self._prefix[self._columns, state * _N_REASONS + b.reason]
        cells = format_numbers(nums, self._decimals, self._mask)
        for k, sl in enumerate(self._cell_slices):  # strided copies, not a fancy-index scatter
            ent[..., sl] = cells[:, :, k]
        if any_lost:  # a lost entry carries no numbers
            ent[lost, self._body] = 0
        flagged = b.error != 0
        if flagged.any():
            lab = self._err_label.size
            field = np.empty((int(flagged.sum()), lab + 8), dtype=np.uint8)
            field[:, :lab] = self._err_label
            # Device error codes are a byte or a 16-bit status word: five digits hold them.
            digits = _INT_WORD[np.clip(b.error[flagged], 0, 10**_INT_DIGITS - 1)]
            field[:, lab:] = digits.astype("<u8").view(np.uint8).reshape(-1, 8)
            ent[flagged, self._err] = field
        # bytes.translate deletes the padding in one C pass, faster than a boolean mask.
        squeezed = rows.tobytes().translate(None, b"\0").split(b"\n")
        head = self._heads[correction]
        return [
            head % (seq, t) + body_bytes
            for seq, t, body_bytes in zip(b.seq.tolist(), b.time.tolist(), squeezed, strict=False)
        ]


_LOST = int(State.LOST)
_N_REASONS = len(Reason)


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


@dataclass(frozen=True)
class Frame:
    """A decoded message."""

    seq: int
    time: float
    correction: bool
    stations: tuple[Entry, ...]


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
            )
            for e in obj["stations"]
        )
        return Frame(int(obj["seq"]), float(obj["time"]), bool(obj.get("correction")), entries)
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        if isinstance(e, WireError):
            raise
        raise WireError(f"not a frame: {e}") from None


def _tuple(v: object) -> tuple[float, ...] | None:
    if v is None:
        return None
    if not isinstance(v, list):
        raise TypeError(f"expected a list of numbers, not {v!r}")
    return tuple(float(x) for x in v)
