"""Fill settings: the paper's a, gamma and weights, each explicit or ``auto``, how end velocities
are estimated, and the named presets.

Every field carries its type (``Literal`` for choices), its default and
``metadata={"doc": ..., "min": ..., "max": ..., "unit": ...}`` (``"above"``: an exclusive
minimum, for scales that must be positive); validation reads them (:func:`_fits`, and
:func:`_said` for the message), so a setting is declared in one place. ``docs/interp.md`` gives
the measured reason for each default.
"""

from __future__ import annotations

import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from functools import cache
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
Curve = Literal["quadratic", "cubic"]
Auto = Literal["auto"]

GAMMA_RANGE = (0.25, 4.0)
"""auto gamma is clipped to this range: beyond it one end of the arc would crawl."""
_EQUAL_WEIGHTS = np.ones(4)
_EQUAL_WEIGHTS.setflags(write=False)


def _meta(doc: str, **limits: float | str) -> dict[str, object]:
    return {"doc": doc, **limits}


@dataclass(frozen=True)
class FillSettings:
    """How :func:`mocapd.interp.fill_gaps` fills a gap (see ``docs/interp.md``)."""

    curve: Curve = field(
        default="cubic",
        metadata=_meta(
            "Direction curve of segments and root orientations: quadratic (great circle, eq. 1-3)"
            " or cubic ((theta, phi) rational cubic, eq. 4); cubic follows the measured rates."
        ),
    )
    segment_curve: Mapping[int, Curve] = field(
        default_factory=dict,
        metadata=_meta(
            "Per-station override of curve, e.g. {3: quadratic} (the paper's example arm);"
            " stations not listed use curve."
        ),
    )
    twist_curve: Curve = field(
        default="cubic",
        metadata=_meta(
            "Twist about the segment: quadratic (Ay on the arc, speed by twist_gamma, the paper)"
            " or cubic (the angle on eq. 4 with the measured twist rates)."
        ),
    )
    anchor_frame: Literal["parent", "world"] = field(
        default="world",
        metadata=_meta(
            "Frame of a child whose parent is also filled: parent (the paper) or world (the"
            " transmitter's axes at the parent's position: the parent's error does not carry)."
        ),
    )
    a: float | Auto = field(
        default="auto",
        metadata=_meta(
            "Cubic control distance, P1 = P0 + a v0 (v0 per frame); auto = (n+1)/3 (times the"
            " weight ratio): the measured end velocity is kept (C1).",
            above=0.0,
        ),
    )
    gamma: float | Auto = field(
        default="auto",
        metadata=_meta(
            "Speed ratio of the quadratic direction arc (end/start speed = 1/gamma^2); auto ="
            " sqrt(speed before / speed after).",
            above=0.0,
        ),
    )
    twist_gamma: float | Auto = field(
        default="auto",
        metadata=_meta(
            "gamma of the quadratic twist (twist_curve: quadratic), the paper's own gamma for Ay;"
            " auto as gamma, from the twist rates.",
            above=0.0,
        ),
    )
    weights: tuple[float, float, float, float] | Auto = field(
        default="auto",
        metadata=_meta(
            "Cubic weights w0..w3 (speed along the curve); auto = all 1, with a auto the cubic"
            " Hermite curve.",
            above=0.0,
        ),
    )
    context_frames: int = field(
        default=6,
        metadata=_meta(
            "Measured frames read before the gap: the end-velocity fits and the spline of short"
            " smooth gaps; the daemon's look-ahead follows it.",
            min=1,
            unit="frames",
        ),
    )
    lookahead_frames: int | None = field(
        default=None,
        metadata=_meta(
            "Measured frames after the gap read for the end velocity (null: context_frames).",
            min=0,
            unit="frames",
        ),
    )
    velocity_degree: Literal[1, 2] | Auto = field(
        default="auto",
        metadata=_meta(
            "Degree of the polynomial fitted to the context frames for the end velocities; auto"
            " picks window and degree per gap end by one-step prediction."
        ),
    )
    noise_shrink: float | None = field(
        default=5.0,
        metadata=_meta(
            "With velocity_degree auto: end velocities of positions shrunk towards the chord by"
            " max(0, 1 - k var / |v - c|^2) (James-Stein); null: not shrunk.",
            min=0.0,
        ),
    )
    noise_gate: float | None = field(
        default=-0.5,
        metadata=_meta(
            "With velocity_degree auto: windows whose third differences correlate below this"
            " (white noise -0.75, smooth motion +1) count as noisy.",
            min=-1.0,
            max=1.0,
        ),
    )
    short_gap_frames: int | None = field(
        default=10,
        metadata=_meta(
            "Gaps up to this long: on smooth windows the angles follow the polynomial through"
            " both sides, on noisy windows positions the quadratic (no third-order term).",
            min=1,
            unit="frames",
        ),
    )
    aim_frames: int | None = field(
        default=20,
        metadata=_meta(
            "World-anchored children of gaps at least this long point their segment at their own"
            " position curve (from half this, gradually) and take their rotation on the"
            " parent's: errors do not add along a chain.",
            min=2,
            unit="frames",
        ),
    )
    max_gap_frames: int | None = field(
        default=None,
        metadata=_meta(
            "Runs of more missing frames are not filled (left NaN); null: no limit.",
            min=1,
            unit="frames",
        ),
    )

    def __post_init__(self) -> None:
        for f in fields(self):  # the first value that is no member of its field's type
            if not _fits(t := _hints()[f.name], v := getattr(self, f.name), f.metadata):
                *head, last = _said(t, f.metadata)
                words = f"{', '.join(head)} or {last}" if head else last
                raise ValueError(f"{f.name}: {v!r} is not {words}")

    @property
    def noise_aware(self) -> bool:
        """Whether end velocities are adjusted to the noise the samples show (``noise_shrink``,
        ``noise_gate``): only with the automatic fits, whose scores give the noise."""
        return self.velocity_degree == "auto"

    @property
    def after_frames(self) -> int:
        return self.context_frames if self.lookahead_frames is None else self.lookahead_frames

    @classmethod
    def from_mapping(cls, m: Mapping[str, object]) -> FillSettings:
        """Settings from a config mapping; ``preset`` (see :data:`PRESETS`) gives the starting
        values, the other keys override them. Raises ValueError("<key>: <problem>")."""
        known = {f.name for f in fields(cls)}
        values: dict[str, object] = {}
        preset = m.get("preset")
        if preset is not None:
            if preset not in PRESETS:
                raise ValueError(f"preset: {preset!r} is not one of {', '.join(PRESETS)}")
            values.update(PRESETS[str(preset)])
        for key, value in m.items():
            if key == "preset":
                continue
            if key not in known:
                raise ValueError(
                    f"{key}: unknown setting (known: {', '.join(sorted([*known, 'preset']))})"
                )
            if isinstance(value, list):
                value = tuple(value)
            values[key] = value
        return cls(**values)  # type: ignore[arg-type]

    def quadratic(self, stations: NDArray[np.intp]) -> NDArray[np.bool_]:
        """Which of the station ids ``stations`` (G,) take the quadratic direction curve."""
        if not self.segment_curve:  # (np.zeros and a fill: np.full is a Python wrapper)
            every = np.zeros(stations.shape, bool)
            every.fill(self.curve == "quadratic")
            return every
        curves = [self.segment_curve.get(int(s), self.curve) for s in stations.tolist()]
        return np.array([c == "quadratic" for c in curves], dtype=bool).reshape(stations.shape)

    def aim_weight(self, n: NDArray[np.intp]) -> FloatArray:
        """Weight (G,) of the aim for gaps of ``n`` missing frames: 0 up to aim_frames / 2,
        rising linearly to 1 at aim_frames (see ``aim_frames``)."""
        if self.aim_frames is None:
            return np.zeros(n.shape)
        half = self.aim_frames / 2
        return np.asarray(np.minimum(np.maximum((n - half) / half, 0.0), 1.0), dtype=np.float64)

    def follows(self, n: NDArray[np.intp]) -> NDArray[np.bool_]:
        """Which world-anchored children, of gaps of ``n`` missing frames, take their rotation
        in their parent's frame: the fully aimed ones (see ``aim_frames``)."""
        if self.aim_frames is None:
            return np.zeros(n.shape, bool)
        return np.asarray(n >= self.aim_frames, dtype=bool)

    def cubic_weights(self) -> FloatArray:
        """(4,) the weights w0..w3 in use (read-only)."""
        if self.weights == "auto":
            return _EQUAL_WEIGHTS  # asked twice a fill: np.ones costs more than the arithmetic
        w = np.asarray(self.weights, dtype=np.float64)
        w.setflags(write=False)
        return w

    def control_distances(self, steps: FloatArray) -> tuple[FloatArray, FloatArray]:
        """a at the start and at the end, per gap of ``steps`` = n + 1 frame steps (G,).

        The cubic leaves P0 with velocity 3 (w1/w0)(P1 - P0) per unit t, i.e. 3 (w1/w0) a v0 / (n+1)
        per frame; equal to v0 when a = (n+1)/3 * w0/w1 (and symmetrically at the end)."""
        if self.a != "auto":
            a = np.full_like(steps, float(self.a), dtype=np.float64)
            return a, a
        third = steps / 3
        if self.weights == "auto":  # all 1: the ratios would multiply and divide by 1 exactly
            return third, third
        w = self.cubic_weights()
        return third * w[0] / w[1], third * w[3] / w[2]

    def arc_gamma(
        self,
        speed_start: FloatArray,
        speed_end: FloatArray,
        mean_speed: FloatArray,
        known: NDArray[np.bool_],
        *,
        twist: bool = False,
    ) -> FloatArray:
        """gamma (``twist_gamma`` with ``twist``) per gap from the signed speeds along the arc
        just before and after the gap.

        The arc's speed ratio end/start is 1/gamma^2, so gamma = sqrt(v_start / v_end). Speeds are
        floored at a tenth of the mean speed the gap needs (so a pause at one end does not drive
        gamma to its limit) and gamma is clipped to GAMMA_RANGE; gaps with no measured
        neighbours get 1."""
        gamma = self.twist_gamma if twist else self.gamma
        if gamma != "auto":
            return np.full_like(speed_start, float(gamma), dtype=np.float64)
        floor = np.maximum(0.1 * mean_speed, 1e-12)
        g = np.sqrt(np.maximum(speed_start, floor) / np.maximum(speed_end, floor))
        return np.where(known, np.clip(g, *GAMMA_RANGE), 1.0)


PRESETS: dict[str, dict[str, object]] = {
    "paper": {
        "curve": "quadratic",
        "twist_curve": "quadratic",
        "gamma": 1.0,
        "twist_gamma": 1.0,
        "anchor_frame": "parent",
        "context_frames": 1,
        "velocity_degree": 1,
        "aim_frames": None,
    },
    "paper-cubic": {
        "curve": "cubic",
        "twist_curve": "quadratic",
        "a": 10.0,
        "weights": (1.0, 1.0, 1.0, 1.0),
        "gamma": 1.0,
        "twist_gamma": 1.0,
        "anchor_frame": "parent",
        "context_frames": 1,
        "velocity_degree": 1,
        "aim_frames": None,
    },
}
"""Named starting points of ``fill: {preset: ...}``: ``paper`` is exactly the paper's method
(quadratic great-circle direction with gamma, twist of Ay on the quadratic arc with its own
gamma, each segment in its parent's frame, end tangents from one frame), ``paper-cubic`` its
(theta, phi) rational cubic with the example's a = 10 and equal weights, twist as ``paper``
(``segment_curve`` then picks the quadratic, gamma 1, for some segments, as the paper's example
arm does for the forearm)."""


# --- validation from the fields' types and metadata: what fits, and what fits in words ------------
_hints = cache(lambda: typing.get_type_hints(FillSettings))


def _fits(t: Any, v: object, md: Mapping[str, Any]) -> bool:
    o, args = typing.get_origin(t), typing.get_args(t)
    if o in (typing.Union, types.UnionType, Literal):
        return any(type(v) is type(a) and v == a if o is Literal else _fits(a, v, md) for a in args)
    if o is tuple:
        return isinstance(v, tuple) and len(v) == len(args) and all(_fits(float, x, md) for x in v)
    if o is Mapping:  # of station numbers
        return isinstance(v, Mapping) and all(_fits(int, k, {}) and _fits(args[1], x, {})
                                              for k, x in v.items())  # fmt: skip
    if isinstance(v, bool) or not isinstance(v, int | float) or t is type(None):
        return t is type(None) and v is None
    lo, hi, gt = md.get("min", -math.inf), md.get("max", math.inf), md.get("above", -math.inf)
    return (isinstance(v, int) or (t is float and abs(v) < math.inf)) and lo <= v <= hi and v > gt


def _said(t: Any, md: Mapping[str, Any]) -> list[str]:
    o, args = typing.get_origin(t), typing.get_args(t)
    if o in (typing.Union, types.UnionType, Literal):
        return [s for a in args for s in ([repr(a)] if o is Literal else _said(a, md))]
    if o is Mapping:
        return [f"a mapping of station numbers to {' or '.join(_said(args[1], {}))}"]
    hi, (lo, op) = md.get("max"), (md["above"], ">") if "above" in md else (md.get("min"), ">=")
    bound = f" in [{lo:g}, {hi:g}]" if hi is not None else f" {op} {lo:g}" if lo is not None else ""
    what = {int: "an integer", float: "a number", type(None): "null"}.get(t, f"{len(args)} numbers")
    return [what + bound * (t is not type(None))]
