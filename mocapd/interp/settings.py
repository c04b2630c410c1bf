"""Fill settings: the paper's a, gamma and weights, each explicit or ``auto``, and how end
velocities are estimated. The ``auto`` formulas live here, next to the settings they resolve;
``docs/interp.md`` derives them."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Literal

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
Curve = Literal["quadratic", "cubic"]
Auto = Literal["auto"]

GAMMA_RANGE = (0.25, 4.0)
"""auto gamma is clipped to this range: beyond it one end of the arc would crawl."""
_EQUAL_WEIGHTS = np.ones(4)
_EQUAL_WEIGHTS.setflags(write=False)


@dataclass(frozen=True)
class FillSettings:
    curve: Curve = "cubic"
    """Direction curve of segments and root orientations: ``quadratic`` (great circle, eq. 1-3)
    or ``cubic`` ((theta, phi) rational cubic, eq. 4). Root positions always use the cubic."""
    twist_curve: Curve = "cubic"
    """Twist about the segment (section 4): ``quadratic`` (the paper: Ay on the quadratic arc,
    speed set by gamma) or ``cubic`` (the twist angle on eq. 4 with the measured twist rates)."""
    anchor_frame: Literal["parent", "world"] = "world"
    """Frame of a child whose parent is itself filled somewhere in the child's gap: ``parent``
    (the paper: the parent sensor's frame, so the parent's orientation error carries into the
    child) or ``world`` (the transmitter's axes, anchored at the parent's position). Either way
    the segment keeps its length; a parent measured across the gap always gives its frame."""
    a: float | Auto = "auto"
    """Cubic control-point distance: P1 = P0 + a v0 (v0 per frame; the paper's P0 - P0').
    ``auto``: (n+1)/3 * w0/w1 at the start, (n+1)/3 * w3/w2 at the end: velocity continuity."""
    gamma: float | Auto = "auto"
    """Speed ratio of the quadratic arc (``curve`` / ``twist_curve`` = ``quadratic``).
    ``auto``: sqrt(speed before / speed after), measured along the arc."""
    weights: tuple[float, float, float, float] | Auto = "auto"
    """Cubic weights w0..w3. ``auto``: all 1 (a = auto then makes the curve a cubic Hermite)."""
    context_frames: int = 10
    """Measured frames before the gap looked at for the start velocity."""
    lookahead_frames: int | None = None
    """Measured frames after the gap used for the end velocity (``None``: context_frames)."""
    velocity_degree: int | Auto = "auto"
    """Degree of the polynomial fitted to the context frames for the end velocities; ``auto``:
    window (2, 4 or 8 frames) and degree (1 or 2) chosen per gap end by one-step prediction
    (see :mod:`mocapd.interp.velocity`)."""
    noise_shrink: float | None = 5.0
    """With ``velocity_degree="auto"``: how strongly the end velocities of positions (roots, and
    the position curve children aim at) are shrunk towards the straight line across the gap by
    the noise the samples show: the departure v - c from the chord c is scaled by
    max(0, 1 - k var / |v - c|^2), var its noise variance (see :mod:`mocapd.interp.noise`).
    Smooth motion keeps its velocities, jitter as large as the departure gives a line.
    ``None``: not shrunk."""
    joint_frames: int | None = 5
    """With ``velocity_degree="auto"``: gaps of up to this many missing frames take the end
    velocities of positions from one cubic fitted to 4 samples on each side together (averages
    the jitter of both sides), on gaps of over 2 frames only where that cubic fits to within
    the noise (see :mod:`mocapd.interp.noise`). ``None``: never."""
    noise_gate: float | None = -0.5
    """With ``velocity_degree="auto"``: windows whose samples look like white noise get the
    direction and twist angles' end velocities adjusted as positions' always are
    (``noise_shrink``, ``joint_frames``), and where the joint cubic is taken on its fit (gaps
    of 3 to ``joint_frames`` frames) the position curve runs along it, from and to its values
    at the end frames instead of the noisy end samples. A window looks like noise when the
    mean serial correlation of its third differences (both ends, every quantity) is below
    this: white noise gives -0.75 (about -0.65 from a window's few samples), smooth motion
    near +1 (its third differences follow the jerk); -0.5 means that about 6/7 of their
    variance is white. On noise-free motion capture the angles' third differences are real
    jerk, and shrinking them made short gaps worse. Windows whose mean is above 0 are smooth
    (the third differences follow the motion): see ``smooth_frames``. Positions whose own third
    differences correlate above 0.5 keep their one-sided fits on gaps of up to
    ``joint_frames`` frames (no joint cubic, no shrink: that is jerk, not noise). ``None``: none
    of it."""
    smooth_frames: int | None = 10
    """With ``velocity_degree="auto"`` and ``noise_gate`` set: on smooth windows (mean serial
    correlation of the third differences above 0), gaps of up to this many missing frames take
    their direction and twist angles (cubic curves) from the polynomial through the end sample
    and 2 more on each side (degree 5; gaps of up to 2 frames) or 3 more (degree 7; longer
    gaps), not from the cubic with one-sided end rates: on smooth motion it is far closer
    inside a short gap (BVH arm, 2-10 frames: 10-50 % smaller orientation errors, but one row
    worse: parent+child 2-frame gaps of seed 1, 0.0133 -> 0.0158 deg), on 20-frame gaps it
    measured mixed. Roots and children alike; positions keep their cubic (a child's
    follows its direction, so its length stays exact). Roots' longer gaps: see
    ``acceleration_weight`` (which with ``None`` here bends every gap length). ``None``:
    never."""
    aim_frames: int | None = 20
    """Children whose parent is itself filled in the same gap (world-anchored): in gaps of at
    least this many frames the segment points from the parent's filled position towards the
    child's own position curve (the Cartesian cubic a root would get), its length still exact;
    from half this length the direction turns towards it gradually. Errors along a chain of
    filled segments then no longer add up, which measures better from ~15 frames on; shorter
    gaps keep the interpolated direction (better there). ``None``: never."""
    follow_frames: int | None = 20
    """Children whose parent is itself filled in the same gap (world-anchored): in gaps of at
    least this many frames the child's rotation is interpolated in its parent's frame and
    follows the parent's filled rotation (the joint angle, as the paper does it), while its
    position still follows ``aim_frames`` (so this must be at least ``aim_frames``: such
    segments are fully aimed). The sensor is then no longer held at the angle it had to its
    segment: over long gaps the joint angle is the better guess (BVH arm, 40-frame gaps:
    parent+child 7.77 -> 7.10 deg, whole arm 7.26 -> 6.73 deg on seed 1; 20 frames 2.81 ->
    2.71 and 1.38 -> 1.33 deg), on short gaps the world-anchored twist measured better.
    ``None``: never."""
    twist_reference: Literal["transport", "shortest"] = "transport"
    """What the cubic twist angle (``twist_curve="cubic"``) is measured against: ``transport``,
    the across axis carried along the interpolated direction without turning about it (parallel
    transport), or ``shortest``, the across axis turned by the shortest rotation from the start
    direction (before session 3's twist change). They differ by the solid angle the direction's
    path encloses with the geodesic back to its start. A segment turning about an axis other
    than its own keeps a steady twist rate against the transport, and the end rates measured
    next to each end are rates against it (at the end frame the shortest rotation from the
    start is not)."""
    quadratic_frames: int | None = 10
    """With ``velocity_degree="auto"`` and ``noise_gate`` set: on windows found noisy, gaps of
    up to this many missing frames fill positions (roots', and the curve an aimed child points
    at) with the quadratic through the curve's two end values whose end velocities differ as
    the noise-aware ones do: both end velocities lose their common departure from the chord,
    (v0 + v3) / 2 - c, which is the cubic's third-order term. On a jittery device over a few
    frames that term is noise (FASTRAK drops samples without repeating them, so the steps
    between frames vary by whole frames, and both end fits then see the motion faster or slower
    than the chord does): FASTRAK positions 0.03-0.23 % better on 2-frame gaps (seed 2 6.4679
    -> 6.4571 mm, ahead of linear's 6.4576), 0.5-1.7 % on 5-frame and 1.3-3.3 % on 10-frame
    gaps, on six seeds; BVH rows move by at most 0.0007 mm (a few windows found noisy); on
    20-frame gaps mixed, on 40 much worse (seed 1 36.0 -> 38.8), hence 10. The angles the same
    way: worse (FASTRAK 10-frame orientation 0.730 -> 0.745 deg). ``None``: never."""
    acceleration_weight: float | None = 0.5
    """With ``velocity_degree="auto"``, ``noise_gate`` set and ``a``, ``weights`` auto: on
    smooth windows (see ``smooth_frames``), gaps of a root longer than ``smooth_frames`` frames
    (every gap when that is ``None``) bend their direction and twist angles' cubic this far
    towards the quintic that also meets the accelerations measured at both ends (the second
    difference of the end sample and the two beyond it): the quintic Hermite curve (the
    minimum-jerk curve through both ends with these rates and accelerations) with end
    accelerations moved from the cubic's own by this fraction of the difference. The end values
    and rates stay; the cubic's accelerations at the ends are whatever its end values and rates
    make them, which over a long gap can be far from what the samples show. BVH root
    orientation 20 frames 0.444 -> 0.399 / 0.432 -> 0.386 deg (seeds 1 / 2), 40 frames
    1.495 -> 1.415 / 1.492 -> 1.405 (RotationSpline 1.517 / 1.469), seeds 3-6 4-16 % better;
    through the shoulder whole-arm gaps 0.7-1.3 % better. 0.25 as good (1.417 / 1.421), 0.75
    (1.485 / 1.472) and 1 (the quintic itself, 1.58) worse. With ``smooth_frames`` null 2-frame
    gaps get worse (0.0078 -> 0.0096 deg), 5-10-frame ones better (less than with the
    polynomial). Positions the same way: worse (BVH root 20 frames 3.18 -> 3.62 mm); children
    too: mixed (parent+child 40 frames 7.77 -> 8.25 deg, child 40 frames 5.29 -> 4.44).
    ``None``: never."""
    max_gap_frames: int | None = None
    """Runs of more missing frames than this are not filled (left NaN). ``None``: no limit."""

    def __post_init__(self) -> None:
        problems = _problems(self)
        if problems:
            raise ValueError("; ".join(problems))

    @property
    def noise_aware(self) -> bool:
        """Whether end velocities of positions are adjusted to the noise (``noise_shrink``,
        ``joint_frames``): only with the automatic fits, whose scores give the noise."""
        return self.velocity_degree == "auto" and (
            self.noise_shrink is not None or self.joint_frames is not None
        )

    @property
    def after_frames(self) -> int:
        return self.context_frames if self.lookahead_frames is None else self.lookahead_frames

    @classmethod
    def from_mapping(cls, m: Mapping[str, object]) -> FillSettings:
        """Settings from a config mapping; raises ValueError("<key>: <problem>")."""
        known = {f.name for f in fields(cls)}
        kwargs: dict[str, object] = {}
        for key, value in m.items():
            if key not in known:
                raise ValueError(f"{key}: unknown setting (known: {', '.join(sorted(known))})")
            if key == "weights" and isinstance(value, list | tuple):
                value = tuple(value)
            kwargs[key] = value
        try:
            return cls(**kwargs)  # type: ignore[arg-type]
        except ValueError as e:
            raise ValueError(str(e)) from None

    def aim_weight(self, n: NDArray[np.intp]) -> FloatArray:
        """Weight (G,) of the aim for gaps of ``n`` missing frames: 0 up to aim_frames / 2,
        rising linearly to 1 at aim_frames (see ``aim_frames``)."""
        if self.aim_frames is None:
            return np.zeros(n.shape)
        half = self.aim_frames / 2
        return np.asarray(np.minimum(np.maximum((n - half) / half, 0.0), 1.0), dtype=np.float64)

    def follows(self, n: NDArray[np.intp]) -> NDArray[np.bool_]:
        """Which world-anchored children, of gaps of ``n`` missing frames, take their rotation
        in their parent's frame (see ``follow_frames``)."""
        if self.follow_frames is None:
            return np.zeros(n.shape, bool)
        return np.asarray(n >= self.follow_frames, dtype=bool)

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
    ) -> FloatArray:
        """gamma per gap from the signed speeds along the arc just before and after the gap.

        The arc's speed ratio end/start is 1/gamma^2, so gamma = sqrt(v_start / v_end). Speeds are
        floored at a tenth of the mean speed the gap needs (so a pause at one end does not drive
        gamma to its limit) and gamma is clipped to GAMMA_RANGE; gaps with no measured
        neighbours get 1."""
        if self.gamma != "auto":
            return np.full_like(speed_start, float(self.gamma), dtype=np.float64)
        floor = np.maximum(0.1 * mean_speed, 1e-12)
        g = np.sqrt(np.maximum(speed_start, floor) / np.maximum(speed_end, floor))
        return np.where(known, np.clip(g, *GAMMA_RANGE), 1.0)


def _problems(s: FillSettings) -> list[str]:
    out: list[str] = []
    for key in ("curve", "twist_curve"):
        if getattr(s, key) not in ("quadratic", "cubic"):
            out.append(f"{key}: {getattr(s, key)!r} is not 'quadratic' or 'cubic'")
    anchor: object = s.anchor_frame  # a mapping may hold anything: check the value, not the type
    if anchor not in ("parent", "world"):
        out.append(f"anchor_frame: {anchor!r} is not 'parent' or 'world'")
    for key in ("a", "gamma"):
        v = getattr(s, key)
        if v != "auto" and not (_is_number(v) and float(v) > 0):
            out.append(f"{key}: {v!r} is not 'auto' or a positive number")
    if s.weights != "auto" and not (
        isinstance(s.weights, tuple)
        and len(s.weights) == 4
        and all(_is_number(w) and float(w) > 0 for w in s.weights)
    ):
        out.append(f"weights: {s.weights!r} is not 'auto' or four positive numbers")
    if not (_is_int(s.context_frames) and s.context_frames >= 1):
        out.append(f"context_frames: {s.context_frames!r} is not an integer >= 1")
    if s.lookahead_frames is not None and not (
        _is_int(s.lookahead_frames) and s.lookahead_frames >= 0
    ):
        out.append(f"lookahead_frames: {s.lookahead_frames!r} is not an integer >= 0 or null")
    if s.velocity_degree != "auto" and not (
        _is_int(s.velocity_degree) and 1 <= int(s.velocity_degree) <= 2
    ):
        out.append(f"velocity_degree: {s.velocity_degree!r} is not 'auto', 1 or 2")
    if s.noise_shrink is not None and not (_is_number(s.noise_shrink) and s.noise_shrink >= 0):
        out.append(f"noise_shrink: {s.noise_shrink!r} is not a number >= 0 or null")
    if s.joint_frames is not None and not (_is_int(s.joint_frames) and s.joint_frames >= 1):
        out.append(f"joint_frames: {s.joint_frames!r} is not an integer >= 1 or null")
    if s.noise_gate is not None and not (_is_number(s.noise_gate) and -1 <= s.noise_gate <= 1):
        out.append(f"noise_gate: {s.noise_gate!r} is not a number in [-1, 1] or null")
    if s.smooth_frames is not None and not (_is_int(s.smooth_frames) and s.smooth_frames >= 1):
        out.append(f"smooth_frames: {s.smooth_frames!r} is not an integer >= 1 or null")
    if s.aim_frames is not None and not (_is_int(s.aim_frames) and s.aim_frames >= 2):
        out.append(f"aim_frames: {s.aim_frames!r} is not an integer >= 2 or null")
    if s.follow_frames is not None and not (_is_int(s.follow_frames) and s.follow_frames >= 2):
        out.append(f"follow_frames: {s.follow_frames!r} is not an integer >= 2 or null")
    elif (
        s.follow_frames is not None
        and _is_int(s.aim_frames)
        and s.aim_frames is not None
        and s.follow_frames < s.aim_frames
    ):
        out.append(
            f"follow_frames: {s.follow_frames} is below aim_frames ({s.aim_frames}): a followed "
            "child must be fully aimed"
        )
    reference: object = s.twist_reference
    if reference not in ("transport", "shortest"):
        out.append(f"twist_reference: {reference!r} is not 'transport' or 'shortest'")
    if s.quadratic_frames is not None and not (
        _is_int(s.quadratic_frames) and s.quadratic_frames >= 1
    ):
        out.append(f"quadratic_frames: {s.quadratic_frames!r} is not an integer >= 1 or null")
    w = s.acceleration_weight
    if w is not None and not (_is_number(w) and 0 <= w <= 1):
        out.append(f"acceleration_weight: {w!r} is not a number in [0, 1] or null")
    if s.max_gap_frames is not None and not (_is_int(s.max_gap_frames) and s.max_gap_frames >= 1):
        out.append(f"max_gap_frames: {s.max_gap_frames!r} is not an integer >= 1 or null")
    return out


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and bool(np.isfinite(v))


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)
