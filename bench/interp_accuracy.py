"""Accuracy of mocapd's gap filling against the tools users already have, on real motion.

Gaps of 2, 5, 10, 20 and 40 frames are cut at seeded random places out of
  * the CMU BVH right-arm chain (shoulder -> elbow -> wrist, exact bone lengths): a child alone
    (elbow or wrist, its parent measured), parent and child together (elbow + wrist), the whole
    arm, and the root alone (shoulder);
  * the FASTRAK wrist recordings (one root sensor; the device's stale repeats count as missing,
    as the daemon treats them, and are never scored).
Each gap is filled from a window of WINDOW measured frames each side by mocapd, linear + SLERP,
CubicSpline + RotationSpline (scipy) and PyPI gapfill (positions only: it has no orientations).

Usage (from the repository root):
    .venv/bin/python bench/interp_accuracy.py                # the table (Markdown) + the PNG
    .venv/bin/python bench/interp_accuracy.py --sweep        # mocapd settings compared
    .venv/bin/python bench/interp_accuracy.py --seeds 1-10   # the gaps of ten seeds in one table

With 100 gaps per row, a row's winner can turn on one or two hard gaps (the RMSE squares
them): ``--seeds`` pools the gaps of several seeds (1000 per row with ten).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline, Slerp

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from mocapd.emulator.motion import Motion, load_motion  # noqa: E402
from mocapd.interp import FillSettings, Skeleton, fill_gaps  # noqa: E402

if not hasattr(np, "int"):
    # gapfill 0.0.7 still calls np.int, which numpy 2 removed; it meant the builtin.
    np.int = int  # type: ignore[attr-defined]
import gapfill  # noqa: E402

FloatArray = NDArray[np.float64]
GAP_LENGTHS = (2, 5, 10, 20, 40)
WINDOW = 12
"""Measured frames each side of a gap handed to every method (CubicSpline uses 10)."""
SPLINE_FRAMES = 10


@dataclass(frozen=True)
class Case:
    """One gap: a window of a motion, which entries are cut, which are scored."""

    motion: Motion
    lo: int
    hi: int
    missing: NDArray[np.bool_]
    """(hi - lo, S) entries cut (the gap plus unusable stale frames in the window)."""
    scored: NDArray[np.bool_]
    """(hi - lo, S) entries whose true value is known and which every method must fill."""

    @property
    def positions(self) -> FloatArray:
        return self.motion.positions[self.lo : self.hi]

    @property
    def rotations(self) -> FloatArray:
        return self.motion.rotations[self.lo : self.hi]


Filler = Callable[[Case], tuple[FloatArray, FloatArray | None]]
"""A method: case -> filled positions (W, S, 3) and rotations (W, S, 3, 3) or None."""


# --- the cases ---------------------------------------------------------------------------------


def shared_data() -> Path:
    for c in (REPO.parent / "shared" / "data",):
        if (c / "README.md").is_file():
            return c
    sys.exit("../shared/data not found beside the checkout: this benchmark needs the real data")


def stale(m: Motion) -> NDArray[np.bool_]:
    """(F, S) exact repeats of the previous sample: the device resent old values."""
    rep = np.zeros(m.positions.shape[:2], bool)
    rep[1:] = np.all(m.positions[1:] == m.positions[:-1], axis=-1)
    return rep


def cases(
    data: Path, scenario: str, n_gap: int, rng: np.random.Generator, count: int
) -> Iterator[Case]:
    if scenario == "root (FASTRAK)":
        files = sorted((data / "fastrak-wrist" / "pick_and_place").glob("*.traj"))
        for f in files[:count]:
            m = load_motion(f)
            rep = stale(m)
            span = n_gap + 2 * WINDOW
            if m.n_frames <= span:
                continue
            lo = int(rng.integers(0, m.n_frames - span))
            miss = rep[lo : lo + span].copy()
            gap = slice(WINDOW, WINDOW + n_gap)
            miss[gap] = True
            # the frames bounding the gap must be real measurements
            if miss[WINDOW - 1, 0] or miss[WINDOW + n_gap, 0]:
                continue
            scored = np.zeros_like(miss)
            scored[gap] = ~rep[lo : lo + span][gap]
            yield Case(m, lo, lo + span, miss, scored)
        return
    m = load_motion(data / "cmu-bvh" / "131_01.bvh")
    span = n_gap + 2 * WINDOW
    for _ in range(count):
        lo = int(rng.integers(0, m.n_frames - span))
        miss = np.zeros((span, 3), bool)
        stations = {
            "child": [int(rng.integers(1, 3))],
            "parent+child": [1, 2],
            "whole arm": [0, 1, 2],
            "root (BVH)": [0],
        }[scenario]
        miss[WINDOW : WINDOW + n_gap, stations] = True
        yield Case(m, lo, lo + span, miss, miss.copy())


SCENARIOS = ("child", "parent+child", "whole arm", "root (BVH)", "root (FASTRAK)")


# --- the methods ---------------------------------------------------------------------------------


def mocapd_filler(settings: FillSettings) -> Filler:
    def fill(c: Case) -> tuple[FloatArray, FloatArray | None]:
        sk = Skeleton.from_parents(c.motion.stations, c.motion.parents)
        r = fill_gaps(c.positions, c.rotations, c.missing, sk, settings)
        return r.positions, r.rotations

    return fill


def _per_station(c: Case) -> Iterator[tuple[int, NDArray[np.intp], NDArray[np.intp]]]:
    """(station, measured frames to use, missing frames to fill) for each station with a gap."""
    for s in range(c.missing.shape[1]):
        gap = np.flatnonzero(c.missing[:, s] & c.scored[:, s])
        if gap.size == 0:
            continue
        known = np.flatnonzero(~c.missing[:, s])
        before = known[known < gap[0]][-SPLINE_FRAMES:]
        after = known[known > gap[-1]][:SPLINE_FRAMES]
        missing = np.flatnonzero(c.missing[:, s])
        inside = missing[(missing > before[0]) & (missing < after[-1])]
        yield s, np.concatenate([before, after]), inside


def linear_slerp(c: Case) -> tuple[FloatArray, FloatArray | None]:
    P, R = c.positions.copy(), c.rotations.copy()
    for s, known, gap in _per_station(c):
        for i in range(3):
            P[gap, s, i] = np.interp(gap, known, c.positions[known, s, i])
        R[gap, s] = Slerp(known, Rotation.from_matrix(c.rotations[known, s]))(gap).as_matrix()
    return P, R


def spline(c: Case) -> tuple[FloatArray, FloatArray | None]:
    P, R = c.positions.copy(), c.rotations.copy()
    for s, known, gap in _per_station(c):
        P[gap, s] = CubicSpline(known, c.positions[known, s])(gap)
        rs = RotationSpline(known, Rotation.from_matrix(c.rotations[known, s]))
        R[gap, s] = rs(gap).as_matrix()
    return P, R


def gapfill_bspline(c: Case) -> tuple[FloatArray, FloatArray | None]:
    P = c.positions.copy()
    for s in range(c.missing.shape[1]):
        if not c.missing[:, s].any():
            continue
        track = P[:, s].copy()
        track[c.missing[:, s]] = np.nan
        gapfill.fill_marker_gap_interp(track)  # fills in place
        P[:, s] = track
    return P, None


PEERS: dict[str, Filler] = {
    "linear + SLERP": linear_slerp,
    "CubicSpline + RotationSpline": spline,
    "gapfill (B-spline)": gapfill_bspline,
}


# --- scoring -------------------------------------------------------------------------------------


@dataclass
class Score:
    pos_sq: list[float] = field(default_factory=list)
    ang: list[float] = field(default_factory=list)
    bone: list[float] = field(default_factory=list)
    bone_any: list[float] = field(default_factory=list)
    jump: list[float] = field(default_factory=list)
    unfilled: int = 0
    scored: int = 0

    def coverage(self) -> float:
        return 1 - self.unfilled / max(self.scored, 1)

    def add(self, c: Case, P: FloatArray, R: FloatArray | None) -> None:
        # scored entries a method left unfilled count in "filled", not in the errors
        m = c.scored & np.isfinite(P[..., 0])
        self.scored += int(c.scored.sum())
        self.unfilled += int((c.scored & ~m).sum())
        err = np.linalg.norm(P - c.positions, axis=-1)[m] * 10  # mm
        self.pos_sq.extend((err**2).tolist())
        if R is not None:
            rel = np.einsum("nji,njk->nik", R[m], c.rotations[m])
            cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)
            self.ang.extend(np.degrees(np.arccos(cos)).tolist())
        for child, parent in c.motion.parents.items():
            ci, pi = c.motion.stations.index(child), c.motion.stations.index(parent)
            L = np.linalg.norm(P[:, ci] - P[:, pi], axis=-1)
            L_true = np.linalg.norm(c.positions[:, ci] - c.positions[:, pi], axis=-1)
            err = np.abs(L - L_true) * 10
            # the child filled: its own segment; and every bone touching a filled entry (also a
            # measured child's segment to a filled parent, which no method here constrains)
            self.bone.extend(err[m[:, ci]].tolist())
            self.bone_any.extend(err[m[:, ci] | m[:, pi]].tolist())
        rate = c.motion.rate_hz
        for s in range(m.shape[1]):
            gap = np.flatnonzero(m[:, s])
            if gap.size == 0:
                continue
            for edge in (gap[0] - 1, gap[-1] + 1):
                if 1 <= edge < len(P) - 1 and np.isfinite(P[edge - 1 : edge + 2, s]).all():
                    dv = (P[edge + 1, s] - 2 * P[edge, s] + P[edge - 1, s]) * rate * 10
                    self.jump.append(float(np.linalg.norm(dv)))

    def row(self) -> tuple[float, float, float, float, float]:
        """Position RMSE (mm), mean orientation error (deg), max bone-length error of filled
        children (mm), RMS bone-length error of every bone touching a fill (mm), mean edge
        velocity jump (mm/s)."""
        pos = float(np.sqrt(np.mean(self.pos_sq)))
        ang = float(np.mean(self.ang)) if self.ang else float("nan")
        bone = float(np.nanmax(self.bone)) if self.bone else float("nan")
        bone_any = (
            float(np.sqrt(np.nanmean(np.square(self.bone_any)))) if self.bone_any else float("nan")
        )
        return pos, ang, bone, bone_any, float(np.mean(self.jump))


def evaluate(
    methods: dict[str, Filler],
    count: int,
    seed: int | Sequence[int],
    scenarios: tuple[str, ...] = SCENARIOS,
) -> dict[tuple[str, int, str], Score]:
    """Scores keyed (case, gap length, method), over the gaps of each seed given; "(true
    motion)" scores the truth itself, so its edge velocity jump is the motion's own, the
    reference for the others."""
    data = shared_data()
    everyone = {TRUTH: _truth, **methods}
    scores: dict[tuple[str, int, str], Score] = {}
    for one in [seed] if isinstance(seed, int) else seed:
        for scenario in scenarios:
            for n_gap in GAP_LENGTHS:
                rng = np.random.default_rng([one, n_gap, SCENARIOS.index(scenario)])
                for case in cases(data, scenario, n_gap, rng, count):
                    for name, method in everyone.items():
                        P, R = method(case)
                        scores.setdefault((scenario, n_gap, name), Score()).add(case, P, R)
    return scores


TRUTH = "(true motion)"


def _truth(c: Case) -> tuple[FloatArray, FloatArray | None]:
    return c.positions, c.rotations


def _fmt(v: float) -> str:
    if not np.isfinite(v):
        return "n/a"
    return f"{v:.1e}" if 0 < abs(v) < 0.01 else f"{v:.2f}"


def full_table(scores: dict[tuple[str, int, str], Score]) -> str:
    lines = [
        "| case | gap | method | position RMSE (mm) | orientation error (deg) "
        "| filled-child bone error, max (mm) | bone error near fills, RMS (mm) "
        "| edge velocity jump (mm/s) | filled |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for (scenario, n_gap, name), sc in scores.items():
        pos, ang, bone, bone_any, jump = sc.row()
        if name == TRUTH:
            pos = ang = bone = bone_any = float("nan")
        lines.append(
            f"| {scenario} | {n_gap} | {name} | {_fmt(pos)} | {_fmt(ang)} "
            f"| {_fmt(bone)} | {_fmt(bone_any)} | {_fmt(jump)} | {sc.coverage():.0%} |"
        )
    return "\n".join(lines)


def summary_table(scores: dict[tuple[str, int, str], Score], metric: int, title: str) -> str:
    """One metric, methods as columns (the best of each row in bold)."""
    names = list(dict.fromkeys(n for (_, _, n) in scores if n != TRUTH))
    lines = [f"| {title} | gap | " + " | ".join(names) + " |", "|---|---:|" + "---:|" * len(names)]
    for scenario, n_gap in dict.fromkeys((sc, g) for (sc, g, _) in scores):
        vals = [scores[(scenario, n_gap, n)].row()[metric] for n in names]
        finite = [v for v in vals if np.isfinite(v)]
        best = min(finite) if finite else None
        cells = [f"**{_fmt(v)}**" if v == best else _fmt(v) for v in vals]
        lines.append(f"| {scenario} | {n_gap} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


SWEEP: dict[str, FillSettings] = {
    "default": FillSettings(),
    "aim_frames=null": FillSettings(aim_frames=None),
    "follow_frames=null": FillSettings(follow_frames=None),
    "quadratic_frames=null": FillSettings(quadratic_frames=None),
    "acceleration_weight=null": FillSettings(acceleration_weight=None),
    "twist_reference=shortest (session 2)": FillSettings(twist_reference="shortest"),
    "noise_gate=null": FillSettings(noise_gate=None),
    "noise_gate=-0.3": FillSettings(noise_gate=-0.3),
    "smooth_frames=null": FillSettings(smooth_frames=None),
    "noise_shrink=null, joint_frames=null (session 2)": FillSettings(
        noise_shrink=None, joint_frames=None
    ),
    "noise_shrink=null": FillSettings(noise_shrink=None),
    "noise_shrink=2": FillSettings(noise_shrink=2.0),
    "noise_shrink=10": FillSettings(noise_shrink=10.0),
    "joint_frames=null": FillSettings(joint_frames=None),
    "joint_frames=2": FillSettings(joint_frames=2),
    "joint_frames=10": FillSettings(joint_frames=10),
    "anchor_frame=parent (paper)": FillSettings(anchor_frame="parent"),
    "paper: quadratic, 1-frame tangents": FillSettings(
        curve="quadratic", twist_curve="quadratic", context_frames=1, velocity_degree=1
    ),
    "paper: cubic a=10, quadratic twist, 1-frame": FillSettings(
        twist_curve="quadratic", context_frames=1, velocity_degree=1, a=10.0
    ),
    "cubic, 1-frame tangents": FillSettings(context_frames=1, velocity_degree=1),
    "quadratic, gamma=auto": FillSettings(curve="quadratic", twist_curve="quadratic"),
    "quadratic, gamma=1": FillSettings(curve="quadratic", twist_curve="quadratic", gamma=1.0),
    "cubic, quadratic twist": FillSettings(twist_curve="quadratic"),
    **{
        f"cubic, K={k}, deg={d}": FillSettings(context_frames=k, velocity_degree=d)
        for k, d in ((2, 2), (3, 2), (4, 1), (6, 1), (8, 1))
    },
}


def plot(path: Path, seed: int) -> None:
    """Measured vs filled wrist trajectory over one 20-frame gap of the wrist alone."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng([seed, 99])
    case = next(c for c in cases(shared_data(), "child", 20, rng, 50) if c.missing[:, 2].any())
    frames = np.arange(case.lo, case.hi)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), sharex=True)
    methods = {"mocapd": mocapd_filler(FillSettings()), **PEERS}
    gap = case.missing[:, 2]
    for k, ax in enumerate(axes):
        ax.plot(frames, case.positions[:, 2, k], "k-", lw=2.5, alpha=0.35, label="measured (truth)")
        ax.plot(frames[~gap], case.positions[~gap, 2, k], "k.", ms=4)
        for (name, method), style in zip(methods.items(), ("-", "-", "-", ":"), strict=True):
            P, _ = method(case)  # gapfill dotted: it lies on the spline
            ax.plot(frames[gap], P[gap, 2, k], style, lw=1.6, label=name)
        ax.axvspan(frames[gap][0] - 0.5, frames[gap][-1] + 0.5, color="0.9", zorder=-1)
        ax.set_title(f"wrist {'xyz'[k]} (cm)")
        ax.set_xlabel("frame (120 Hz)")
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle("CMU 131_01, wrist missing for 20 frames, elbow measured")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _seeds(text: str) -> list[int]:
    """``1-10`` or ``1,3,5`` (argparse type)."""
    first, dash, last = text.partition("-")
    if dash:
        return list(range(int(first), int(last) + 1))
    return [int(v) for v in text.split(",")]


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--count", type=int, default=100, help="gaps per case and gap length")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--seeds", type=_seeds, help="pool the gaps of these seeds (e.g. 1-10 or 1,3), not --seed"
    )
    ap.add_argument("--sweep", action="store_true", help="compare mocapd settings instead")
    ap.add_argument("--plot", type=Path, default=REPO / "docs" / "interp-gap.png")
    args = ap.parse_args()
    seeds = args.seeds or [args.seed]
    if args.sweep:
        scores = evaluate({k: mocapd_filler(v) for k, v in SWEEP.items()}, args.count, seeds)
        print(summary_table(scores, 0, "position RMSE (mm)"), end="\n\n")
        print(summary_table(scores, 1, "orientation error (deg)"))
        return
    scores = evaluate({"mocapd": mocapd_filler(FillSettings()), **PEERS}, args.count, seeds)
    print(summary_table(scores, 0, "position RMSE (mm)"), end="\n\n")
    print(summary_table(scores, 1, "orientation error (deg)"), end="\n\n")
    print(full_table(scores))
    plot(args.plot, args.seed)
    print(f"\nplot: {args.plot}")


if __name__ == "__main__":
    main()
