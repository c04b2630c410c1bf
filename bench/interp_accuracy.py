"""Accuracy of mocapd's gap filling against the tools users already have, on every data set in
``../shared/data``, and which settings pay on data they were not chosen on.

Data sets (each its own kind of motion):
  * ``cmu-bvh``: the CMU BVH right-arm chain (shoulder -> elbow -> wrist), 120 Hz, exact bone
    lengths, noise-free;
  * ``fastrak-wrist``: 110 Polhemus FASTRAK recordings of one wrist sensor (a root), 100 Hz,
    jittery; the device's stale repeats count as missing, as the daemon treats them, and are
    never scored;
  * ``ktk``: a tennis serve, both arms as chains of three marker-triad "sensors", 50 Hz, not
    rigid (skin markers), fast.
Cases: the root alone, a child alone (its parent measured), parent and child together; gaps of
2, 5, 10, 20 and 40 frames at seeded random places. Each gap is filled from a window of
WINDOW measured frames each side by mocapd, linear + SLERP, CubicSpline + RotationSpline
(SPLINE_FRAMES measured frames each side) and PyPI gapfill (positions only). A cell is the
median over its gaps of each gap's position RMSE (mm) and the mean orientation error of its
filled entries (deg).

Usage (from the repository root):
    .venv/bin/python bench/interp_accuracy.py              # default vs peers, margins, edges
    .venv/bin/python bench/interp_accuracy.py --sweep      # settings, leave one data set out
    .venv/bin/python bench/interp_accuracy.py --held-out   # chosen without each set, scored on it
    .venv/bin/python bench/interp_accuracy.py --count 200 --seed 2
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator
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
EDGE_FRAMES = 3
"""Measured steps this many frames beyond each gap end are the 'nearby' steps an edge step is
compared with."""
DATASETS = ("cmu-bvh", "fastrak-wrist", "ktk")
CASES = ("root", "child", "parent+child")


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
    c = REPO.parent / "shared" / "data"
    if (c / "README.md").is_file():
        return c
    sys.exit("../shared/data not found beside the checkout: this benchmark needs the real data")


def stale(m: Motion) -> NDArray[np.bool_]:
    """(F, S) exact repeats of the previous sample: the device resent old values."""
    rep = np.zeros(m.positions.shape[:2], bool)
    rep[1:] = np.all(m.positions[1:] == m.positions[:-1], axis=-1)
    return rep


_MOTIONS: dict[Path, Motion] = {}


def _load(path: Path) -> Motion:
    if path not in _MOTIONS:
        _MOTIONS[path] = load_motion(path)
    return _MOTIONS[path]


def motions(data: Path, dataset: str) -> list[Path]:
    if dataset == "cmu-bvh":
        return [data / "cmu-bvh" / "131_01.bvh"]
    if dataset == "fastrak-wrist":
        return sorted((data / "fastrak-wrist" / "pick_and_place").glob("*.traj"))
    return sorted((data / "ktk").glob("*.csv"))


def cases(
    data: Path, dataset: str, case: str, n_gap: int, rng: np.random.Generator, count: int
) -> Iterator[Case]:
    """``count`` gaps of ``n_gap`` frames (fewer where a drawn place is unusable)."""
    files = motions(data, dataset)
    span = n_gap + 2 * WINDOW
    for _ in range(count):
        m = _load(files[int(rng.integers(len(files)))])
        if m.n_frames <= span:
            continue
        lo = int(rng.integers(0, m.n_frames - span))
        rep = stale(m)[lo : lo + span] if dataset == "fastrak-wrist" else None
        miss = np.zeros((span, m.positions.shape[1]), bool) if rep is None else rep.copy()
        stations = {"root": [0], "child": [int(rng.integers(1, 3))], "parent+child": [1, 2]}[case]
        gap = slice(WINDOW, WINDOW + n_gap)
        miss[gap, stations] = True
        # the frames bounding the gap must be real measurements
        if miss[WINDOW - 1].any() or miss[WINDOW + n_gap].any():
            continue
        scored = np.zeros_like(miss)
        scored[gap, stations] = True if rep is None else ~rep[gap, stations]
        yield Case(m, lo, lo + span, miss, scored)


def applies(dataset: str, case: str) -> bool:
    return dataset != "fastrak-wrist" or case == "root"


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
    pos: list[float] = field(default_factory=list)
    """Per gap: position RMSE (mm) of its scored entries."""
    ang: list[float] = field(default_factory=list)
    """Per scored entry: orientation error (deg)."""
    bone: list[float] = field(default_factory=list)
    edges: list[tuple[float, ...]] = field(default_factory=list)
    """Per gap end: see :func:`_edges`."""
    unfilled: int = 0

    def add(self, c: Case, P: FloatArray, R: FloatArray | None) -> None:
        m = c.scored & np.isfinite(P[..., 0])
        self.unfilled += int((c.scored & ~m).sum())
        if not m.any():
            return
        err = np.linalg.norm(P - c.positions, axis=-1)[m] * 10  # mm
        self.pos.append(float(np.sqrt(np.mean(err**2))))
        if R is not None:
            rel = np.einsum("nji,njk->nik", R[m], c.rotations[m])
            cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)
            self.ang.extend(np.degrees(np.arccos(cos)).tolist())
        for child, parent in c.motion.parents.items():
            ci, pi = c.motion.stations.index(child), c.motion.stations.index(parent)
            L = np.linalg.norm(P[:, ci] - P[:, pi], axis=-1)
            L_true = np.linalg.norm(c.positions[:, ci] - c.positions[:, pi], axis=-1)
            self.bone.extend((np.abs(L - L_true) * 10)[m[:, ci]].tolist())
        for s in range(m.shape[1]):
            gap = np.flatnonzero(c.missing[:, s] & c.scored[:, s])
            if gap.size:
                self.edges.extend(_edges(c, P, s, int(gap[0]) - 1, int(gap[-1]) + 1))

    def pos_median(self) -> float:
        return float(np.median(self.pos)) if self.pos else float("nan")

    def ang_mean(self) -> float:
        return float(np.mean(self.ang)) if self.ang else float("nan")


def _edges(c: Case, P: FloatArray, s: int, start: int, end: int) -> list[tuple[float, ...]]:
    """At the start and end frames of a gap: (the fill's step from the measured end sample, the
    largest measured step within EDGE_FRAMES frames beyond that end, the jump there: how far
    the fill's step departs from the measured step beside it, |P[e+1] - 2 P[e] + P[e-1]|, and
    the largest such second difference of the measured samples within EDGE_FRAMES frames beyond
    it), mm. Ends whose neighbours beyond are not all measured are skipped."""
    known = ~c.missing[:, s]
    out: list[tuple[float, ...]] = []
    for edge, inward in ((start, 1), (end, -1)):
        away = edge - inward * np.arange(EDGE_FRAMES + 2)  # the end sample and beyond it
        if away.min() < 0 or away.max() >= len(P) or not known[away].all():
            continue
        T = c.positions[away, s]
        step = float(np.linalg.norm(P[edge + inward, s] - P[edge, s])) * 10
        jump = float(np.linalg.norm(P[edge + inward, s] - 2 * P[edge, s] + T[1])) * 10
        steps = np.linalg.norm(np.diff(T, axis=0), axis=-1) * 10
        jumps = np.linalg.norm(np.diff(T, 2, axis=0), axis=-1) * 10
        out.append((step, float(steps.max()), jump, float(jumps.max())))
    return out


Scores = dict[tuple[str, str, int, str], Score]
"""Keyed (data set, case, gap length, method)."""


def evaluate(
    methods: dict[str, Filler], count: int, seed: int, datasets: tuple[str, ...] = DATASETS
) -> Scores:
    data = shared_data()
    everyone = {TRUTH: _truth, **methods}
    scores: Scores = {}
    for d, dataset in enumerate(DATASETS):
        if dataset not in datasets:
            continue
        for k, case in enumerate(CASES):
            if not applies(dataset, case):
                continue
            for n_gap in GAP_LENGTHS:
                rng = np.random.default_rng([seed, d, k, n_gap])
                for c in cases(data, dataset, case, n_gap, rng, count):
                    for name, method in everyone.items():
                        P, R = method(c)
                        scores.setdefault((dataset, case, n_gap, name), Score()).add(c, P, R)
    return scores


TRUTH = "(true motion)"


def _truth(c: Case) -> tuple[FloatArray, FloatArray | None]:
    return c.positions, c.rotations


def _fmt(v: float) -> str:
    if not np.isfinite(v):
        return "n/a"
    return f"{v:.2e}" if 0 < abs(v) < 0.01 else f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}"


def cells(scores: Scores) -> list[tuple[str, str, int]]:
    return list(dict.fromkeys((d, c, g) for (d, c, g, _) in scores))


def metric(sc: Score, k: int) -> float:
    return sc.pos_median() if k == 0 else sc.ang_mean()


def best_peer(scores: Scores, cell: tuple[str, str, int], k: int) -> float:
    vals = [metric(scores[(*cell, p)], k) for p in PEERS if (*cell, p) in scores]
    finite = [v for v in vals if np.isfinite(v)]
    return min(finite) if finite else float("nan")


def table(scores: Scores, names: list[str]) -> str:
    """Both metrics, methods as columns, with each named method's ratio to the best peer."""
    out = []
    for k, title in ((0, "position RMSE, median (mm)"), (1, "orientation error, mean (deg)")):
        cols = [*names, *PEERS]
        lines = [
            f"| data set | case | gap | {' | '.join(cols)} | "
            + " | ".join(f"{n} / best peer" for n in names)
            + " |",
            "|---|---|---:|" + "---:|" * (len(cols) + len(names)),
        ]
        for cell in cells(scores):
            vals = [metric(scores[(*cell, n)], k) for n in cols]
            bp = best_peer(scores, cell, k)
            ratios = [
                _fmt(v / bp) if np.isfinite(bp) and bp > 0 else "n/a" for v in vals[: len(names)]
            ]
            lines.append(
                f"| {cell[0]} | {cell[1]} | {cell[2]} | "
                + " | ".join(_fmt(v) for v in vals)
                + " | "
                + " | ".join(ratios)
                + " |"
            )
        out.append(f"{title}\n\n" + "\n".join(lines))
    return "\n\n".join(out)


def edge_table(scores: Scores, names: list[str]) -> str:
    """Per data set and method, over all gap ends: the largest step from a measured end sample
    into the fill against the largest measured step nearby (EDGE_FRAMES frames beyond that
    same end), and the jump (the fill's step minus the measured step beside it) against the
    same second difference of the measured samples nearby: largest and median ratio. The true
    motion's own figures are the reference."""
    lines = [
        "| data set | method | largest edge step (mm) | largest measured step nearby (mm) "
        "| largest jump (mm) | its measured jump nearby (mm) | median jump / measured |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for dataset in DATASETS:
        for name in [TRUTH, *names, *PEERS]:
            edges = [
                e
                for (d, _, _, n), sc in scores.items()
                if d == dataset and n == name
                for e in sc.edges
            ]
            if not edges:
                continue
            a = np.array(edges)
            i, k = int(np.argmax(a[:, 0])), int(np.argmax(a[:, 2]))
            ratio = float(np.median(a[:, 2] / np.maximum(a[:, 3], 1e-9)))
            lines.append(
                f"| {dataset} | {name} | {_fmt(a[i, 0])} | {_fmt(float(a[:, 1].max()))} "
                f"| {_fmt(a[k, 2])} | {_fmt(a[k, 3])} | {_fmt(ratio)} |"
            )
    return "\n".join(lines)


def relative(scores: Scores, name: str, dataset: str) -> float:
    """Mean over a data set's cells and both metrics of log(method / best peer): below 0 the
    method is ahead on average (each cell weighs the same, whatever its units)."""
    logs = []
    for cell in cells(scores):
        if cell[0] != dataset:
            continue
        for k in (0, 1):
            v, bp = metric(scores[(*cell, name)], k), best_peer(scores, cell, k)
            if np.isfinite(v) and np.isfinite(bp) and bp > 0:
                logs.append(np.log(max(v, 1e-12) / bp))
    return float(np.mean(logs))


def worst(scores: Scores, name: str, dataset: str) -> float:
    """The largest ratio method / best peer over a data set's cells and both metrics."""
    r = []
    for cell in cells(scores):
        if cell[0] != dataset:
            continue
        for k in (0, 1):
            v, bp = metric(scores[(*cell, name)], k), best_peer(scores, cell, k)
            if np.isfinite(v) and np.isfinite(bp) and bp > 0:
                r.append(v / bp)
    return max(r)


def leave_one_out(scores: Scores, groups: dict[str, list[str]]) -> str:
    """For each group of alternatives (the values of one setting) and each data set held out:
    the alternative with the best mean log ratio to the best peer on the other data sets is
    chosen, and its figure on the held-out data set is the one reported."""
    lines = [
        "| setting | held out | chosen on the others | held-out mean log ratio | "
        "held-out worst ratio | best on the held-out set itself |",
        "|---|---|---|---:|---:|---|",
    ]
    for group, names in groups.items():
        for held in DATASETS:
            others = [d for d in DATASETS if d != held]
            chosen = min(names, key=lambda n: sum(relative(scores, n, d) for d in others))
            own = min(names, key=lambda n: relative(scores, n, held))
            lines.append(
                f"| {group} | {held} | {chosen} | {relative(scores, chosen, held):+.4f} "
                f"| {worst(scores, chosen, held):.3f} "
                f"| {own} ({relative(scores, own, held):+.4f}) |"
            )
    return "\n".join(lines)


Alternatives = dict[str, dict[str, dict[str, object]]]
"""Per setting group: label -> the keys that differ from the defaults ("default": none)."""


def sweep() -> Alternatives:
    """The alternatives of each setting, the default among them (labelled "default")."""
    out: Alternatives = {}

    def alt(group: str, **kw: object) -> None:
        label = ", ".join(f"{k}={v}" for k, v in kw.items())
        out.setdefault(group, {"default": {}})[label] = kw

    alt("noise_shrink", noise_shrink=None)
    alt("noise_gate", noise_gate=None)
    alt("short_gap_frames", short_gap_frames=None)
    alt("short_gap_frames", short_gap_frames=5)
    alt("short_gap_frames", short_gap_frames=20)
    alt("aim_frames", aim_frames=None)
    alt("aim_frames", aim_frames=10)
    alt("aim_frames", aim_frames=40)
    alt("anchor_frame", anchor_frame="parent", aim_frames=None)
    alt("curve", curve="quadratic")
    alt("twist_curve", twist_curve="quadratic")
    for k in (4, 10):
        alt("context_frames", context_frames=k)
    return out


def held_out_choices(scores: Scores, groups: Alternatives) -> dict[str, dict[str, object]]:
    """Per data set: the settings chosen without it, each group's alternative with the best
    mean log ratio to the best peer on the other data sets (groups combined)."""
    out: dict[str, dict[str, object]] = {}
    for held in DATASETS:
        others = [d for d in DATASETS if d != held]
        kw: dict[str, object] = {}
        for alts in groups.values():
            best = min(alts, key=lambda n: sum(relative(scores, n, d) for d in others))
            kw.update(alts[best])
        out[held] = kw
    return out


def held_out(count: int, seed: int) -> None:
    """Choose every setting without the data set it is scored on (gaps of ``seed``), then score
    each data set with its own choice on other gaps (``seed`` + 1000), against the peers."""
    groups = sweep()
    labels = {n: kw for alts in groups.values() for n, kw in alts.items()}
    methods = {n: mocapd_filler(FillSettings(**kw)) for n, kw in labels.items()}  # type: ignore[arg-type]
    choices = held_out_choices(evaluate({**methods, **PEERS}, count, seed), groups)
    scores: Scores = {}
    for dataset, kw in choices.items():
        print(f"{dataset}: chosen without it: {kw or 'the defaults'}")
        fill = mocapd_filler(FillSettings(**kw))  # type: ignore[arg-type]
        scores.update(
            evaluate({"mocapd (held out)": fill, **PEERS}, count, seed + 1000, (dataset,))
        )
    print()
    print(table(scores, ["mocapd (held out)"]))


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--count", type=int, default=100, help="gaps per cell")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--sweep", action="store_true", help="settings, leave one data set out")
    ap.add_argument("--presets", action="store_true", help="add the paper's presets")
    ap.add_argument("--only", help="with --sweep: these groups only (comma-separated)")
    ap.add_argument(
        "--held-out",
        action="store_true",
        help="settings chosen without each data set, scored on it",
    )
    args = ap.parse_args()
    if args.held_out:
        held_out(args.count, args.seed)
        return
    if args.sweep:
        groups = sweep()
        if args.only:
            groups = {g: v for g, v in groups.items() if g in args.only.split(",")}
        methods = {
            n: mocapd_filler(FillSettings(**kw))  # type: ignore[arg-type]
            for g in groups.values()
            for n, kw in g.items()
        }
        scores = evaluate({**methods, **PEERS}, args.count, args.seed)
        print(leave_one_out(scores, {g: list(v) for g, v in groups.items()}))
        print()
        print(
            "| alternative | " + " | ".join(f"{d}: mean log ratio / worst" for d in DATASETS) + " |"
        )
        print("|---|" + "---:|" * len(DATASETS))
        for n in methods:
            print(
                f"| {n} | "
                + " | ".join(
                    f"{relative(scores, n, d):+.4f} / {worst(scores, n, d):.3f}" for d in DATASETS
                )
                + " |"
            )
        return
    methods = {"mocapd": mocapd_filler(FillSettings())}
    if args.presets:
        methods["preset paper"] = mocapd_filler(FillSettings.from_mapping({"preset": "paper"}))
        methods["preset paper-cubic"] = mocapd_filler(
            FillSettings.from_mapping({"preset": "paper-cubic"})
        )
    scores = evaluate({**methods, **PEERS}, args.count, args.seed)
    names = list(methods)
    print(table(scores, names), end="\n\n")
    print(edge_table(scores, names), end="\n\n")
    bones = [
        b
        for (d, _, _, n), sc in scores.items()
        if n == "mocapd" and d == "cmu-bvh"
        for b in sc.bone
    ]
    if bones:
        print(
            f"mocapd, filled children's segment length error on cmu-bvh, max: {max(bones):.2e} mm"
        )


if __name__ == "__main__":
    main()
