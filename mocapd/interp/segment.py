"""Segment poses across gaps (paper steps 2 and 3), batched over every gap of a fill.

A batch holds G gaps. For each, the samples around it: (G, 2, K+1, ...) arrays, side 0 the
frames before the gap (index 0 = its start frame, index i = i frames earlier), side 1 the frames
after it (index 0 = its end frame). A *local* gap (a child whose parent has a pose) carries the
segment vector and rotation in the parent's frame; the others carry the world position and
rotation, and their direction is the sensor axis Ax (paper: a root's orientation with the same
direction + twist scheme on its own axes).
"""

from __future__ import annotations

from typing import NamedTuple, TypeVar

import numpy as np
from numpy.typing import NDArray

from mocapd.interp.bezier import cubic_rise, great_circle, rational_cubic
from mocapd.interp.noise import (
    SMOOTH_SERIAL,
    SMOOTH_WINDOWS,
    noise_aware_velocities,
    smooth_window,
    through_both_sides,
    window_serial,
)
from mocapd.interp.rotations import (
    anywhere,
    count_nonzero,
    cross,
    cross_matrix,
    dot,
    min_rotation,
    per_vector,
    rotation_about,
    rotation_log,
    times_shared,
    unit,
)
from mocapd.interp.settings import FillSettings
from mocapd.interp.sphere import (
    SphereFrame,
    gap_frame,
    on_sphere,
    to_spherical,
    to_world,
    unwrap_phi,
)
from mocapd.interp.spline import MIN_SIDE, rotations_through, spline_through
from mocapd.interp.velocity import candidates, end_velocities

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]
_Scalar = TypeVar("_Scalar", bound=np.generic)

# channels of the velocity estimate: (theta, phi) of the direction, twist about it, vector
_GROUPS = (2, 1, 3)
_SIDE_SIGN = np.array([-1.0, 1.0])
"""Sign of time going away from the gap: side 0 (before) counts back, side 1 forward."""


class GapSamples(NamedTuple):
    V: FloatArray
    """(G, 2, K+1, 3) segment vector in the parent frame (local) or world position."""
    W: FloatArray
    """(G, 2, K+1, 3) world position of the station itself (= V for gaps that are not local)."""
    A: FloatArray
    """(G, 2, K+1, 3, 3) rotation in the parent frame (local) or world rotation."""
    valid: BoolArray
    """(G, 2, K+1) measured and contiguous with the gap (index 0 always)."""
    local: BoolArray
    """(G,) whether the gap is a child in its parent's frame."""
    trusted: BoolArray
    """(G, 2) whether the segment length at the start / end frame is a measurement (the parent
    is measured there too, not filled)."""
    steps: FloatArray
    """(G,) n + 1 frame steps from start frame to end frame."""
    t: FloatArray
    """(G, T) Bézier parameter of each gap frame, k / (n + 1)."""
    quadratic: BoolArray
    """(G,) whether the gap's direction takes the quadratic arc (``FillSettings.curve``,
    ``FillSettings.segment_curve``) instead of the cubic."""
    world: FloatArray
    """(G, 2, K+1, 3, 3) world rotation of the station (= A for gaps that are not local or keep
    the transmitter's axes)."""
    anchored: BoolArray
    """(G,) whether the gap is a child in the transmitter's axes at its parent's position
    (world-anchored: V = W - the parent's position)."""


class Velocities(NamedTuple):
    """Per-frame velocities at both ends (G, 2, 6) of every channel, and where measured (G, 2);
    the noise of the samples, the chosen fits' gains and the serial correlation of the third
    differences per channel group (G, 2, 3), (G, 2, 3, 2) and (G, 2, 3) (see
    :class:`mocapd.interp.velocity.EndFits`)."""

    v: FloatArray
    known: BoolArray
    jitter: FloatArray
    gain: FloatArray
    serial: FloatArray


def velocities(
    Y: FloatArray, valid: BoolArray, settings: FillSettings, groups: tuple[int, ...] = _GROUPS
) -> Velocities:
    """Velocities of the channels Y (G, 2, K+1, D) at both ends of each gap (forward time), in
    channel ``groups`` (default: the direction, twist and position of :func:`interpolate`)."""
    G, _, K1, D = Y.shape
    direction = _SIDE_SIGN[None].repeat(G, axis=0).reshape(-1)  # broadcast_to is slower
    context = max(settings.context_frames, settings.after_frames)
    fits = candidates(context, settings.velocity_degree)
    got = end_velocities(
        Y.reshape(2 * G, K1, D),
        valid.reshape(2 * G, K1),
        direction,
        fits,
        groups,
        settings.velocity_degree == "auto",
    )
    n = len(groups)
    return Velocities(
        got.v.reshape(G, 2, D),
        got.known.reshape(G, 2),
        got.jitter.reshape(G, 2, n),
        got.gain.reshape(G, 2, n, 2),
        got.serial.reshape(G, 2, n),
    )


class Spun(NamedTuple):
    """Gaps (g,) whose rotations run on the spline through both sides, and those rotations
    (g, T, 3, 3), in world axes."""

    gaps: IntArray
    world: FloatArray


class Interpolated(NamedTuple):
    """The gap frames of a batch: ``vec`` (G, T, 3) (local: segment vector; else position),
    ``free`` (G, T, 3) the station's own position curve (its world position on the Cartesian
    cubic, as if it had no parent; = ``vec`` for gaps that are not local), ``direction``
    (G, T, 3) the interpolated direction, and the rotations, made on request for these or other
    directions (a child whose segment is turned after connection turns its sensor with it)."""

    vec: FloatArray
    free: FloatArray
    direction: FloatArray
    twist: Twist
    angle: FloatArray
    t: FloatArray
    spun: Spun | None
    """World rotations on the spline of the gaps whose sensor is loose on its segment (see
    :func:`mocapd.interp.spline.rotations_through`), None when there are none."""
    aimed: IntArray | None
    """The world-anchored children's short gaps whose segment points at their own position
    curve (:func:`left_out_choices`), None when there are none."""

    def rotations(self, direction: FloatArray | None = None) -> FloatArray:
        """(G, T, 3, 3) along ``direction`` (G, T, 3) (default: the interpolated one)."""
        d = self.direction if direction is None else direction
        return self.twist.rotations(self.angle, d, self.t)


def interpolate(
    s: GapSamples,
    settings: FillSettings,
    *,
    spline: BoolArray | None = None,
    turns: bool = False,
) -> Interpolated:
    """The batch's gap frames (see :class:`Interpolated`). ``spline`` (G,): the batch is the
    variants that :func:`left_out_choices` scores, and these are the short gaps whose
    positions take the spline (their gaps' choice); their own aim and spline of rotations are
    not asked, and their rotations are constructed in full only with ``turns`` (variants
    whose rotations are not asked read none)."""
    G = s.V.shape[0]
    # the segment's direction, or the sensor axis Ax for gaps that are not local: rows of a
    # fresh array set by the mask (np.where broadcasting a (G, 1, 1, 1) mask costs several
    # times as much), as for the result below
    d = unit(s.V)
    own = ~s.local
    roots = anywhere(own)  # (a child's gap alone, the daemon's usual fill, has none)
    if roots:
        d[own] = s.A[own][..., 0]
    d0, d1 = d[:, 0, 0], d[:, 1, 0]
    frame = gap_frame(d0, d1, lambda: (d0 - d[:, 0, 1]) + (d[:, 1, 1] - d1))
    tp = to_spherical(d, frame)
    psi = tp[:, 1, 0, 1].copy()  # the end direction's angle from the start (0..180 degrees)
    ref = np.zeros((G, 2, 1))  # phi of the start (0) and end (psi) directions
    ref[:, 1, 0] = psi
    unwrap_phi(tp, ref)
    # twist samples: rotation since the end frame, about the end's direction (d0 or d1)
    sides = s.A.reshape(2 * G, *s.A.shape[2:])  # each side against its end rotation
    since_end = times_shared(sides, sides[:, 0].swapaxes(-1, -2))
    twist = rotation_about(since_end, d[:, :, 0].reshape(2 * G, 3)).reshape(*s.valid.shape, 1)
    Y = np.concatenate([tp, twist, s.W], axis=-1)  # (phi after the gap: before its turn below)
    vel = velocities(Y, s.valid, settings)
    both = vel.known[:, 0] & vel.known[:, 1]  # .all(axis=1) goes through a Python wrapper
    tw = Twist.start(s.A[:, 0, 0], s.A[:, 1, 0], d0, d1, frame.pole)
    # a turn of more than 180 degrees in the gap: the short way round contradicts the measured
    # velocities; the cubic then goes the long way (angles one full turn apart)
    short = np.empty((G, 2))
    short[:, 0], short[:, 1] = psi, tw.total
    phi_end, total = way_round(short, vel.v[:, :, 1:3], s.steps[:, None], both[:, None]).T
    tp[:, 1, :, 1] += (phi_end - psi)[:, None]
    # one eq.-4 batch for the cubic channels: (theta, phi), twist angle, free position
    ends = np.empty((G, 2, 6))
    ends[..., :2] = tp[:, :, 0]
    ends[:, 0, 2], ends[:, 1, 2] = 0.0, total
    ends[..., 3:] = s.W[:, :, 0]
    secant = (ends[:, 1] - ends[:, 0]) / s.steps[:, None]
    ends_vel = np.where(vel.known[..., None], vel.v, secant[:, None])
    # which gaps are short (``short_gap_frames``), and how their windows' third differences
    # correlate: asked by the noise rules and by the spline below, made once
    limit = settings.short_gap_frames
    within = s.steps <= limit + 1 if limit is not None else None
    noise = settings.noise_aware and settings.noise_gate is not None
    serial = window_serial(vel.serial) if noise else None
    straight: BoolArray | None = None  # short gaps of noisy windows
    if serial is not None and within is not None:
        assert settings.noise_gate is not None  # (serial is made only with it)
        straight = within & (serial < settings.noise_gate)
    loose = tw.loose()  # (one reduction: asked by the short gaps' rules below)
    through: list[tuple[IntArray, FloatArray]] = []
    if settings.noise_aware:
        ends_vel[..., 3:] = position_rates(
            ends_vel[..., 3:], secant[:, 3:], vel.jitter[..., 2], vel.gain[..., 2, :], s.steps,
            straight, settings,
        )  # fmt: skip
        through = _noise_aware(ends_vel, secant, tp, twist, total, s, vel, within, serial, settings)
    curves = cubic_curve(
        ends[:, 0], ends_vel[:, 0], ends[:, 1], ends_vel[:, 1], s.steps, s.t, settings
    )
    for g, values in through:  # smooth windows: the angles through both sides instead
        curves[g, :, :3] = values
    spun: Spun | None = None
    aimed: IntArray | None = None
    stretch: tuple[IntArray, FloatArray] | None = None
    splined = np.zeros(G, bool)  # the gaps whose positions took the spline
    if serial is not None and within is not None and anywhere(within):
        # short gaps: positions on the spline through the neighbours where it predicts the
        # samples beside the gap better than the cubic does; loose sensors' rotations on it
        # wherever the window is not noisy (see spline.py)
        assert settings.noise_gate is not None  # (serial is made only with it, as above)
        # (a local gap's own position curve is read only where it is or may be aimed; the
        # variants of left_out_choices are all asked)
        missing = (s.steps - 1).astype(np.intp)
        aimable = s.anchored if spline is not None else s.anchored & loose
        asked = within & (~s.local | aimable | (settings.aim_weight(missing) > 0))
        if anywhere(asked):
            g = asked.nonzero()[0]
            values, ok = spline_through(s.W[g], s.valid[g], s.steps[g], s.t.shape[1])
            noisy = None if straight is None else straight[g]
            if spline is None:
                ok = ok & spline_predicts_better(s.W[g], s.valid[g], s.steps[g], noisy, settings)
            else:
                ok = ok & spline[g]
            curves[g[ok], :, 3:] = values[ok]
            splined[g[ok]] = True
        smooth = within & (serial >= settings.noise_gate)
        if spline is None:
            # rotations on the spline: two signs favour it, a smooth window and a sensor
            # loose on its segment (a root has none); with both it is taken, with one it is
            # taken where it predicts the rotations left out beside the gap better than the
            # construction, with neither the construction stays (decision 019)
            taken = smooth & loose
            asked = (smooth | (within & loose)) & ~taken
            # world-anchored loose children's short gaps: their segment is pointed at their own
            # position curve where that predicts better (a rigid sensor's construction leads);
            # both questions are answered by one batch of variants (the positions' choice is
            # made: splined is known)
            near = within & s.anchored & loose & bool(settings.aim_frames)
            choices = left_out_choices(s, asked, near, splined, settings)
            spun = _spun(s, (taken | choices.spin).nonzero()[0])
            if anywhere(choices.aim):
                aimed = choices.aim.nonzero()[0]
        stretch = _lengths_through(s, smooth)
    quadratic = count_nonzero(s.quadratic)
    xyz: FloatArray | None = None
    if quadratic < G:
        xyz = on_sphere(curves[..., :2])
        dt = to_world(xyz, frame)
    if quadratic:
        # at the equator of the gap frame the speed along the arc is d(phi)/d(frame)
        gamma = settings.arc_gamma(ends_vel[:, 0, 1], ends_vel[:, 1, 1], psi / s.steps, both)
        arc = great_circle(d0, d1, gamma, s.t, frame.pole)
        dt = arc if xyz is None else np.where(s.quadratic[:, None, None], arc, dt)
    if settings.twist_curve == "cubic":
        angle = curves[..., 2]
        # a quadratic direction stays on the great circle through d0: it encloses no area
        # (variants whose rotations are not asked read none)
        if xyz is not None and (spline is None or turns):
            phase = _transport_phase(xyz, d1, frame, s.t, settings.cubic_weights())
            angle = angle + (phase if not quadratic else np.where(s.quadratic[:, None], 0, phase))
    else:
        sense = np.where(tw.total < 0, -1.0, 1.0)[:, None]
        gamma = settings.arc_gamma(
            sense[:, 0] * ends_vel[:, 0, 2],
            sense[:, 0] * ends_vel[:, 1, 2],
            np.abs(tw.total) / s.steps,
            both,
            twist=True,
        )
        angle = sense * great_circle_angle(np.abs(tw.total), gamma, s.t)
    r = np.sqrt(dot(s.V[:, :, 0], s.V[:, :, 0]))  # (G, 2)
    # a length seen against a filled parent is an estimate: the measured end's length wins
    # (nothing to pick when both ends are trusted everywhere, the usual case)
    if count_nonzero(s.trusted) < s.trusted.size:
        r = np.where(s.trusted == s.trusted[:, ::-1], r, np.where(s.trusted, r, r[:, ::-1]))
    r0, r1 = r[:, 0], r[:, 1]
    along = per_vector(r0[:, None] + s.t * (r1 - r0)[:, None]) * dt
    if stretch is not None:
        along[stretch[0]] = stretch[1] * dt[stretch[0]]
    free = curves[..., 3:]
    if roots:
        along[own] = free[own]  # (along is a fresh array)
    return Interpolated(along, free, dt, tw, angle, s.t, spun, aimed)


def _lengths_through(s: GapSamples, short: BoolArray) -> tuple[IntArray, FloatArray] | None:
    """The segment lengths (g, T, 1) of the ``short`` children's gaps on the spline through the
    lengths measured on both sides; a rigid segment's are constant, and so is their spline."""
    g = (short & s.local & s.trusted[:, 0] & s.trusted[:, 1]).nonzero()[0]
    if not g.size:
        return None
    V = s.V[g]
    # (np.add.reduce: ndarray.sum without its Python wrapper)
    L, ok = spline_through(np.sqrt(np.add.reduce(V * V, axis=-1, keepdims=True)), s.valid[g],
                           s.steps[g], s.t.shape[1])  # fmt: skip
    return (g[ok], L[ok]) if anywhere(ok) else None


def _spun(s: GapSamples, g: IntArray) -> Spun | None:
    """The rotations of the gaps ``g`` on the spline through both sides."""
    if not g.size:
        return None
    R, ok = rotations_through(s.world[g], s.valid[g], s.steps[g], s.t.shape[1])
    return Spun(g[ok], R[ok]) if anywhere(ok) else None


def position_rates(
    v: FloatArray,
    chord: FloatArray,
    jitter: FloatArray,
    gain: FloatArray,
    steps: FloatArray,
    straight: BoolArray | None,
    settings: FillSettings,
) -> FloatArray:
    """The end velocities (G, 2, 3) of the position cubic from the fitted ones ``v`` (the
    chord where no fit): shrunk towards the ``chord`` (G, 3) by the samples' ``jitter`` (G, 2)
    through the fits' ``gain`` (G, 2, 2) (:func:`mocapd.interp.noise.noise_aware_velocities`),
    and on the ``straight`` gaps (short gaps of noisy windows) less their common departure from
    the chord: the quadratic through both end samples."""
    v = noise_aware_velocities(steps, v, chord, jitter, gain, settings.noise_shrink or 0.0)
    if straight is not None and anywhere(straight):
        q = straight.nonzero()[0]
        v[q] -= (0.5 * (v[q, 0] + v[q, 1]) - chord[q])[:, None]
    return v


LEFT_OUT = ((0, 1), (0, 2), (1, 1), (1, 2))
"""(side, j): the variants of a gap that :func:`spline_predicts_better` and
:func:`left_out_choices` fill again, each with the j samples nearest the gap on that side
left out."""


class LeftOut(NamedTuple):
    """The variants of g gaps with samples left out (:data:`LEFT_OUT`, those that leave at
    least ``MIN_SIDE`` samples on their side): n per gap, m = n g rows, variant-major."""

    left_out: tuple[tuple[int, int], ...]
    g: int
    valid: BoolArray
    """(m, 2, K+1) the variants' usable samples."""
    steps: FloatArray
    """(m,) the variants' frame steps (the gap's plus j)."""
    frames: IntArray
    """(m, 2) the left-out samples' frames in the variant's gap, 1-based (one sample left out:
    it twice)."""
    out: IntArray
    """(n, 2) the left-out samples' indices on their side, in the same order."""

    @classmethod
    def of(cls, valid: BoolArray, steps: FloatArray) -> LeftOut | None:
        g, _, K1 = valid.shape
        left_out = tuple((side, j) for side, j in LEFT_OUT if K1 - j >= MIN_SIDE)
        if not left_out:
            return None
        n = len(left_out)
        out = np.minimum(np.arange(2)[None], np.array([j for _, j in left_out])[:, None] - 1)
        frames = np.empty((n, g, 2), np.intp)
        sv = np.empty((n, g))
        for i, (side, j) in enumerate(left_out):
            sv[i] = steps + j
            frames[i] = (j - out[i])[None] if side == 0 else steps[:, None] + out[i]
        self = cls(left_out, g, valid, sv.reshape(-1), frames.reshape(-1, 2), out)
        seen = self.shift(valid)
        for i, (side, j) in enumerate(left_out):
            seen[i * g : (i + 1) * g, side, K1 - j :] = False
        return self._replace(valid=seen)

    def shift(self, X: NDArray[_Scalar]) -> NDArray[_Scalar]:
        """The variants (m, 2, K+1, ...) of per-sample X (g, 2, K+1, ...): on its side, the
        samples beyond those left out move up to the end, the freed places repeat the new end
        sample (as invalid samples do)."""
        K1 = X.shape[2]
        Y = np.repeat(X[None], len(self.left_out), axis=0)
        for i, (side, j) in enumerate(self.left_out):
            Y[i, :, side, : K1 - j] = X[:, side, j:]
            Y[i, :, side, K1 - j :] = X[:, side, j : j + 1]
        return Y.reshape(-1, *X.shape[1:])

    def left(self, X: FloatArray) -> FloatArray:
        """The left-out samples (m, 2, ...) of per-sample X (g, 2, K+1, ...)."""
        parts = [X[:, side][:, self.out[i]] for i, (side, _) in enumerate(self.left_out)]
        return np.concatenate(parts, axis=0)

    def at_frames(self, Y: FloatArray) -> FloatArray:
        """Per-frame values Y (m, T, ...) of the variants at their left-out samples' frames."""
        return Y[np.arange(len(self.frames))[:, None], self.frames - 1]

    def samples(self, s: GapSamples, g: IntArray) -> GapSamples:
        """The variants of the gaps ``g`` of ``s`` as a batch of their own."""
        n = len(self.left_out)
        T = int(self.steps.max()) - 1
        t = np.minimum(np.arange(1, T + 1)[None], self.steps[:, None] - 1) / self.steps[:, None]
        return GapSamples(
            self.shift(s.V[g]), self.shift(s.W[g]), self.shift(s.A[g]), self.valid,
            np.tile(s.local[g], n), self.trusted(s.trusted[g]), self.steps, t,
            np.tile(s.quadratic[g], n), self.shift(s.world[g]), np.tile(s.anchored[g], n),
        )  # fmt: skip

    def trusted(self, trusted: BoolArray) -> BoolArray:
        """The variants' ``GapSamples.trusted`` (m, 2) from the gaps' (g, 2): a new end sample
        is valid only with its parent measured there (``_Work.samples``)."""
        out = np.tile(trusted, (len(self.left_out), 1))
        for i, (side, _) in enumerate(self.left_out):
            out[i * self.g : (i + 1) * self.g, side] = True
        return out

    def scored(self, ok: BoolArray) -> BoolArray:
        """Which variants (m,) count: ``ok`` ones whose end samples are measured."""
        return np.asarray(ok & self.valid[:, 0, 0] & self.valid[:, 1, 0], dtype=bool)

    def summed(self, miss: FloatArray, scored: BoolArray) -> FloatArray:
        """Per gap (g,): the squared misses (m, 2, D) of the scored variants, summed."""
        d = np.add.reduce((miss * miss).reshape(len(miss), -1), axis=1)
        total: FloatArray = np.add.reduce(np.where(scored, d, 0.0).reshape(-1, self.g), axis=0)
        return total


class Choices(NamedTuple):
    """What the samples left out chose, per gap of a batch (G,)."""

    spin: BoolArray
    """Rotations on the spline through both sides (``spline.rotations_through``)."""
    aim: BoolArray
    """The segment pointed at the station's own position curve (``FillSettings.aim_frames``)."""


def left_out_choices(
    s: GapSamples, spin: BoolArray, aim: BoolArray, splined: BoolArray, settings: FillSettings
) -> Choices:
    """Where (G,) the short gaps asked predict the samples beside them better by the other
    curve than by the direction + twist construction: the rotations of the ``spin`` gaps on the
    spline through both sides, the segments of the ``aim`` gaps (world-anchored children)
    pointed at their own position curve (the aim of ``FillSettings.aim_frames``, full).

    The variants of the gaps asked, with samples left out (:class:`LeftOut`), are filled in one
    batch, each scored by its summed squared miss of what was left out (rotations: the
    matrices' difference, whose norm grows with the angle between them), as the positions'
    spline is chosen (:func:`spline_predicts_better`). ``splined`` (G,): the gaps whose
    positions run on the spline; their variants' do too. A tie, or no variant scored, keeps
    the construction.

    A sensor that turns with its segment, or a root whose end rates are well fitted, keeps the
    construction's lead; a marker cluster on skin, or a fast turn at a low rate, shows the
    spline's. A chain whose segments stretch is better followed by its own curves; a rigid one
    by the construction, which keeps its length: only loose sensors' gaps are aimed
    (``Twist.loose``)."""
    chose = Choices(np.zeros_like(spin), np.zeros_like(aim))
    g = (spin | aim).nonzero()[0]
    lo = LeftOut.of(s.valid[g], s.steps[g]) if g.size else None
    if lo is None:
        return chose
    variants = lo.samples(s, g)
    turns = anywhere(spin)
    got = interpolate(variants, settings, spline=np.tile(splined[g], len(lo.left_out)), turns=turns)
    if turns:
        built = lo.at_frames(got.rotations())
        R, ok = rotations_through(variants.world, lo.valid, lo.steps, variants.t.shape[1])
        scored = lo.scored(ok)
        on_spline = lo.summed(lo.at_frames(R) - lo.left(s.world[g]), scored)
        chose.spin[g] = spin[g] & (on_spline < lo.summed(built - lo.left(s.A[g]), scored))
    if anywhere(aim):
        V, W = lo.left(s.V[g]), lo.left(s.W[g])
        origin = W - V  # the parent's measured position there
        vec, free = lo.at_frames(got.vec), lo.at_frames(got.free)
        length = np.sqrt(np.add.reduce(vec * vec, axis=-1, keepdims=True))
        aimed = origin + length * unit(free - origin)
        scored = lo.scored(np.ones(len(lo.frames), bool))
        chose.aim[g] = aim[g] & (lo.summed(aimed - W, scored) < lo.summed(vec - V, scored))
    return chose


def spline_predicts_better(
    W: FloatArray, valid: BoolArray, steps: FloatArray, straight: BoolArray | None,
    settings: FillSettings,
) -> BoolArray:  # fmt: skip
    """Whether (g,) the spline through both sides predicts the measured positions beside each
    gap better than the cubic from the fitted end rates (:func:`position_rates`), by leaving
    them out: each gap is filled again by both with the end sample, then the end sample and
    the one beyond it, of one side left out (:data:`LEFT_OUT`), and each curve is scored by
    its summed squared miss of what was left out. Noise-free smooth motion favours the spline,
    white noise the cubic's averaged rates, and the samples decide, with no threshold; the
    variants' gaps are longer than the gap, which favours the cubic near the length where the
    two are level. ``W`` (g, 2, K+1, 3), ``valid`` (g, 2, K+1) and ``steps`` (g,) as in
    :class:`GapSamples`; ``straight`` (g,) as for :func:`position_rates`, kept for each
    variant (its window is the gap's). A variant with too few samples left on its side scores
    nothing; a gap with no variant scored, or a tie, keeps the cubic."""
    lo = LeftOut.of(valid, steps)
    if lo is None:
        return np.zeros(len(W), bool)
    Y = lo.shift(W)
    spline, ok = spline_through(Y, lo.valid, lo.steps, int(lo.steps.max()) - 1)
    fits = velocities(Y, lo.valid, settings, (3,))
    secant = (Y[:, 1, 0] - Y[:, 0, 0]) / lo.steps[:, None]
    v = np.where(fits.known[..., None], fits.v, secant[:, None])
    if settings.noise_aware:
        v = position_rates(
            v, secant, fits.jitter[..., 0], fits.gain[..., 0, :], lo.steps,
            None if straight is None else np.tile(straight, len(lo.left_out)), settings,
        )  # fmt: skip
    t = lo.frames / lo.steps[:, None]
    cubic = cubic_curve(Y[:, 0, 0], v[:, 0], Y[:, 1, 0], v[:, 1], lo.steps, t, settings)
    left, scored = lo.left(W), lo.scored(ok)
    return np.asarray(
        lo.summed(lo.at_frames(spline) - left, scored) < lo.summed(cubic - left, scored),
        dtype=bool,
    )


def _noise_aware(
    ends_vel: FloatArray,
    secant: FloatArray,
    tp: FloatArray,
    twist: FloatArray,
    total: FloatArray,
    s: GapSamples,
    vel: Velocities,
    within: BoolArray | None,
    serial: FloatArray | None,
    settings: FillSettings,
) -> list[tuple[IntArray, FloatArray]]:
    """Adjust the angles' end velocities (G, 2, 6) in place to the noise of the samples (see
    :mod:`mocapd.interp.noise`; the positions': :func:`position_rates`): the direction angles'
    (``tp``) and the twist's (``twist``, each side since its end frame: after the gap offset by
    ``total``, so that one curve runs through both sides) only on windows found noisy. Returns,
    for gaps of up to ``short_gap_frames`` frames on smooth windows, the angles (theta, phi,
    twist) at their gap frames from the polynomial through both sides (gap indices, values
    (g, T, 3)) per window. ``within`` marks those short gaps (None without
    ``short_gap_frames``), ``serial`` is :func:`window_serial` of the gaps (None without
    ``noise_gate``)."""
    k = settings.noise_shrink or 0.0

    def adjust(channels: slice, group: int, only: BoolArray | None = None) -> None:
        jitter = vel.jitter[..., group]
        if only is not None:
            jitter = np.where(only[:, None], jitter, 0.0)
        ends_vel[..., channels] = noise_aware_velocities(
            s.steps,
            ends_vel[..., channels],
            secant[:, channels],
            jitter,
            vel.gain[..., group, :],
            k,
        )

    through: list[tuple[IntArray, FloatArray]] = []
    if settings.noise_gate is None or serial is None:
        return through
    among = serial < settings.noise_gate
    noisy, smooth = anywhere(among), False
    if within is not None:
        short = within & (serial > SMOOTH_SERIAL)
        smooth = anywhere(short)
    if noisy:
        adjust(slice(0, 2), 0, among)
        adjust(slice(2, 3), 1, among)
    if smooth:
        angles = np.concatenate([tp, twist], axis=-1)
        angles[:, 1, :, 2] += total[:, None]  # the twist after the gap, from the start's
        window = smooth_window(s.steps)
        for w in SMOOTH_WINDOWS:
            if s.valid.shape[2] <= w:
                continue  # a context too short for this window
            ok = short & (window == w)
            if not anywhere(ok):
                continue
            ok &= np.logical_and.reduce(s.valid[:, :, : w + 1].reshape(len(ok), -1), axis=1)
            if anywhere(ok):
                g = ok.nonzero()[0]
                through.append((g, through_both_sides(angles[g], s.steps[g], s.t[g], w)))
    return through


def way_round(
    short: FloatArray, rates: FloatArray, steps: FloatArray, known: BoolArray
) -> FloatArray:
    """The angles (G, A) from start to end: ``short`` (within 180 degrees) or one full turn the
    other way, the long way only when both measured end rates (G, 2, A) turn that way and each
    of them, held across the gap, covers more than a half turn and at least
    ``LONG_WAY_COVERED`` of the long way (``steps`` and ``known`` broadcast against (G, A)):
    only then do both ends look like one steady turn that gets there. End rates of opposite
    sense mean the motion reverses inside the gap, and so may a slow rate at one end, or rates
    that would cover the long way only in part (see ``LONG_WAY_COVERED``). The long way is
    then also the one nearer what the rates integrate to, steps (v0 + v3)/2, as the midpoint
    of the two ways lies 180 - |short| degrees to the long side."""
    other = short - np.copysign(2 * np.pi, short)
    toward = rates * other[:, None]  # > 0 where an end rate turns the long way
    slower = np.minimum(toward[:, 0], toward[:, 1])  # the slower end's rate, times other
    need = np.maximum(np.pi * np.abs(other), LONG_WAY_COVERED * other * other)
    better = known & (slower > 0) & (slower * steps > need)
    return np.where(better, other, short)


LONG_WAY_COVERED = 0.75
"""How much of the long way each end rate, held across the gap, must cover for
:func:`way_round` to take it (beyond a half turn). A rule on the mean of the two rates took the
long way for a fast turn away from the end direction that turns back and arrives slowly (BVH
wrist, 40 frames: -8.4 and -1.3 deg/frame, up to 39 cm off) and for an elbow twisting at
-4.4 and -4.8 deg/frame with a short way of +27 degrees (167 degrees off at mid-gap); with
the slower end covering 3/4 of the long way, 25 40-frame rows of ten seeds were 3-30 % better
and one 2 % worse; 0.6 and 0.9 measured the same as 0.75."""


def cubic_curve(
    p0: FloatArray,
    v0: FloatArray,
    p3: FloatArray,
    v3: FloatArray,
    steps: FloatArray,
    t: FloatArray,
    settings: FillSettings,
) -> FloatArray:
    """Eq. 4 from end points and per-frame end velocities (G, D): P1 = P0 + a v0, P2 = P3 - a v3."""
    a0, a3 = settings.control_distances(steps)
    w = settings.cubic_weights()[None]  # (1, 4): broadcasts against the G gaps
    return rational_cubic(p0, p0 + a0[:, None] * v0, p3 - a3[:, None] * v3, p3, w, t)


_E1 = np.array([[1.0], [0.0], [0.0]])
_E1.setflags(write=False)
_ANTIPODE = -0.9
"""Paths that come this near the start's antipode (cos) keep the shortest rotation: the geodesic
back to d0, and so the enclosed area, is undefined at -d0."""


def _transport_phase(
    xyz: FloatArray, d1: FloatArray, frame: SphereFrame, t: FloatArray, w: FloatArray
) -> FloatArray:
    """What to add (G, T) to the twist cubic so that it is the cubic against the parallel
    transport along the path d, given in the gap frame as planes ``xyz`` (3, G, T)
    (:func:`on_sphere`), at the gap parameters ``t``
    (G, T), with the cubic weights ``w`` (4,).

    The transported across axis is the shortest-rotation one turned by +Omega(t) about d, Omega
    the solid angle enclosed by the path d0 -> d(t) and the geodesic back. It is summed over
    the triangles (d0, p_j, p_j+1) of consecutive frames (Van Oosterom-Strackee:
    tan(Omega_j / 2) = d0 . (p_j x p_j+1) / (1 + d0 . p_j + p_j . p_j+1 + p_j+1 . d0)), in the
    gap frame, where d0 = e1. The triangles are thin (one frame's step), so Omega_j / 2 is taken
    for its tangent (relative error Omega_j^2 / 12: 5e-5 for a step of 0.05 rad a radian from
    d0). The cubic against the transport ends at total - Omega(1), with the same end
    rates; as eq. 4 is linear in the end values, it is the shortest-rotation cubic minus
    Omega(1) times the curve from 0 to 1 with zero end rates, and the angle about d is that
    plus Omega(t)."""
    _, G, T = xyz.shape
    # the path d0 (e1), the gap frames (padding repeats them: no area), d1, in the gap frame, as
    # planes: the sums below then run on rows (on (G, T, 3) coordinates each costs twice that)
    path = np.empty((3, G, T + 2))
    path[:, :, 0] = _E1
    path[:, :, 1:-1] = xyz
    path[:, :, -1] = (d1[:, None] @ frame.basis)[:, 0].T
    x1, y, z = 1 + path[0], path[1], path[2]
    # (in place: each temporary costs as much as its arithmetic on these small arrays)
    num = y[:, :-1] * z[:, 1:]
    num -= z[:, :-1] * y[:, 1:]
    num *= 2
    den = x1[:, :-1] * x1[:, 1:]
    den += y[:, :-1] * y[:, 1:]
    den += z[:, :-1] * z[:, 1:]
    num /= den
    omega = num.cumsum(axis=1)
    phase: FloatArray = omega[:, :T] - omega[:, T:] * cubic_rise(w, t)
    # (np.minimum.reduce: ndarray.min without its Python wrapper)
    if np.minimum.reduce(x1, axis=None) > 1 + _ANTIPODE:
        return phase
    clear = np.minimum.reduce(x1, axis=1) > 1 + _ANTIPODE
    return np.asarray(np.where(clear[:, None], phase, 0.0))


def great_circle_angle(psi: FloatArray, gamma: FloatArray, t: FloatArray) -> FloatArray:
    """Angle (G, T) travelled from P0 by the quadratic arc of angle psi (G,), as evaluated by
    :func:`great_circle` in the plane of the arc."""
    e1 = np.broadcast_to(np.array([1.0, 0.0, 0.0]), (psi.shape[0], 3))
    p2 = np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], axis=-1)
    normal = np.broadcast_to(np.array([0.0, 0.0, 1.0]), (psi.shape[0], 3))
    xy = great_circle(e1, p2, gamma, t, normal)
    return np.asarray(np.arctan2(xy[..., 1], xy[..., 0]), dtype=np.float64)


class Twist(NamedTuple):
    """Paper section 4, the twist of a sensor about its segment across a gap.

    The end rotation A1 is turned by the smallest rotation taking d1 to d0, so both ends share
    that axis; a sensor axis across it (the one least aligned with d0: Ay when Ax is the
    segment) then differs between the ends by a turn ``total`` about d0, which is interpolated
    (``twist_curve="quadratic"``: the paper's quadratic arc, speed set by gamma, always one way
    round; ``"cubic"``: the angle on eq. 4 with the twist rates measured at both ends, so a
    twist that reverses inside the gap is followed); each frame is then turned by the smallest
    rotation from d0 to its direction d. A sensor not exactly along its segment (noise, a loose
    strap) leaves a small residual rotation between the two aligned ends; it is spread evenly
    so both end rotations are met exactly.
    """

    axes: FloatArray
    """(9, G) the axes y0 (the across axis at the start), z0 = d0 x y0 and d0 of the start frame
    F0 = [d0, y0, z0], a row per component (the layout :meth:`rotations` works in)."""
    B0: FloatArray
    """(G, 3, 3) the start rotation in F0's frame."""
    residual: FloatArray | None
    """(G, 3) rotation vector of the residual, None when every sensor is rigid on its segment."""
    total: FloatArray
    """(G,) signed twist angle about d0 from the start to the aligned end, radians."""
    d0: FloatArray
    normal: FloatArray

    @classmethod
    def start(
        cls, A0: FloatArray, A1: FloatArray, d0: FloatArray, d1: FloatArray, normal: FloatArray
    ) -> Twist:
        G = A0.shape[0]
        # arrays filled in place below: np.stack costs more than the arithmetic here
        ends = np.empty((G, 2, 3, 3))
        ends[:, 0] = A0
        ends[:, 1] = min_rotation(d1, d0, normal) @ A1  # A1 aligned: its direction is d0
        g = np.arange(G)
        col = np.abs((d0[:, None] @ A0)[:, 0]).argmin(axis=-1)  # einsum costs more
        y0, y1 = _across(ends[g, :, :, col], d0).transpose(1, 0, 2)
        z0 = cross(d0, y0)
        axes = np.concatenate([y0, z0, d0], axis=1).T
        total = np.arctan2(dot(y1, z0), dot(y1, y0))
        # both ends in their frames: F0 at the start, F0 turned by the total twist at the end
        c, s = np.cos(total)[:, None], np.sin(total)[:, None]
        frames = np.empty((G, 2, 3, 3))
        frames[..., 0] = d0[:, None]
        frames[:, 0, :, 1], frames[:, 0, :, 2] = y0, z0
        frames[:, 1, :, 1], frames[:, 1, :, 2] = c * y0 + s * z0, c * z0 - s * y0
        B = frames.swapaxes(-1, -2) @ ends
        B0, B1 = B[:, 0], B[:, 1]
        residual = rotation_log(B1 @ B0.swapaxes(-1, -2))
        rigid = np.maximum.reduce(np.abs(residual), axis=None, initial=0.0) < _RIGID
        return cls(axes, B0, None if rigid else residual, total, d0, normal)

    def loose(self) -> BoolArray:
        """(G,) whether the sensor is not rigid on its segment: a residual between the aligned
        ends (roots have none: their direction is their own axis)."""
        if self.residual is None:
            return np.zeros(len(self.total), bool)
        # (np.maximum.reduce: ndarray.max without its Python wrapper)
        return np.asarray(np.maximum.reduce(np.abs(self.residual), axis=1) >= _RIGID, dtype=bool)

    def rotations(self, angle: FloatArray, d: FloatArray, t: FloatArray) -> FloatArray:
        """(G, T, 3, 3) for twist angles (G, T) about d0 and directions d (G, T, 3).

        The across axis, twisted about d0, is carried to each d by the smallest rotation from d0
        (Rodrigues on the vector, y - (d . y) (d0 + d) / (1 + c) for y perpendicular to d0,
        c = d0 . d);
        the frame is then [d, y, d x y], and the sensor's rotation in that frame is B.

        The frames' vectors are worked as planes (3, G T), a row of values per component, with
        the start frame's axes repeated along the gap: every operation then runs on whole rows
        (on (G, T, 3) vectors a per-frame scalar, or a per-gap vector, broadcasts with numpy's
        inner loop once per 3-vector, and the cross product gathers one number at a time: the
        planes cost 30 % less)."""
        T = angle.shape[1]
        y0, z0, d0 = self.axes.repeat(T, axis=1).reshape(3, 3, -1)
        dp = np.ascontiguousarray(d.reshape(-1, 3).T)
        y = np.cos(angle).reshape(1, -1) * y0
        y += np.sin(angle).reshape(1, -1) * z0
        cos_turn = dot(d0, dp, axis=0)
        if anywhere(cos_turn < -1 + 1e-6):  # d (nearly) opposite d0: the axis comes from the hint
            S = min_rotation(d0.T, d.reshape(-1, 3), self.normal.repeat(T, axis=0))
            y = (S @ y.T[..., None])[..., 0].T
        else:
            # Rodrigues y + v x y + v x (v x y) / (1 + c) with v = d0 x d reduces, for y
            # perpendicular to d0, to y - (d . y) (d0 + d) / (1 + c): no cross products
            y -= dot(dp, y, axis=0) / (1 + cos_turn) * (d0 + dp)
        F = np.empty((*d.shape, 3))  # columns d, y, d x y (np.stack costs more)
        F[..., 0] = d
        columns = F.reshape(-1, 3, 3)
        for i, (yi, wi) in enumerate(zip(y, cross(dp, y, axis=0), strict=True)):
            columns[:, i, 1], columns[:, i, 2] = yi, wi  # (a row at a time: a third the cost)
        if self.residual is None:
            return times_shared(F, self.B0)
        return F @ self._residual_turns(t)

    def _residual_turns(self, t: FloatArray) -> FloatArray:
        """(G, T, 3, 3) the residual's turn by the fraction ``t`` of its angle, times B0.

        The turn is about the residual's fixed axis: Rodrigues, I + sin(a) K + (1 - cos a) K^2
        with K its cross-product matrix, so times B0 it is B0 + sin(a) K B0 + (1 - cos a) K^2 B0:
        per gap one (T, 3) @ (3, 9) product of the frames' weights with those three matrices,
        no rotation made per frame (a rotation_exp of every frame's vector and a product per
        gap cost twice as much, broadcast products of the weights half again as much)."""
        assert self.residual is not None
        angle = np.sqrt(dot(self.residual, self.residual))
        axis = self.residual / np.where(angle > 0, angle, 1.0)[:, None]
        G, T = t.shape
        K = cross_matrix(axis)
        parts = np.empty((G, 3, 3, 3))  # K B0, K^2 B0, B0
        parts[:, 0] = K @ self.B0
        parts[:, 1] = K @ parts[:, 0]
        parts[:, 2] = self.B0
        a = t * angle[:, None]
        weights = np.empty((G, T, 3))
        weights[..., 0], weights[..., 1], weights[..., 2] = np.sin(a), 1 - np.cos(a), 1.0
        return (weights @ parts.reshape(G, 3, 9)).reshape(G, T, 3, 3)


_RIGID = 1e-12
"""A residual below this (radians, each component) is rounding: the sensor is rigid on its
segment."""


def _across(y: FloatArray, d0: FloatArray) -> FloatArray:
    """The parts of y (G, E, 3) perpendicular to d0 (G, 3), as unit vectors."""
    return unit(y - dot(y, d0[:, None])[..., None] * d0[:, None])
