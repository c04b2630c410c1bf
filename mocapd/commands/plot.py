"""``mocapd plot RUN.jsonl -o OUT.png``: trajectories per station, filled and lost spans marked.

Reads what a subscriber got (``replay -o`` or ``run --jsonl``), applies corrections, and draws
x, y, z of each station against time, with filled (or predicted) entries shaded in one colour
and lost ones in another, so a reader sees at a glance where the daemon invented motion.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mocapd.live.jsonl import JsonlError, final_frames, read_frames
from mocapd.pipeline.wire import Frame

HELP = "plot a run's trajectories (JSONL) with filled and lost spans marked, as PNG"

SPAN_COLOURS = {"filled": "tab:orange", "predicted": "tab:purple", "lost": "0.6"}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", metavar="RUN.jsonl", help="frames as written by replay -o")
    parser.add_argument("-o", "--output", required=True, metavar="OUT.png", help="image to write")
    parser.add_argument("--title", help="figure title (default: the input file name)")


def main(args: argparse.Namespace) -> int:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print(
            "mocapd plot: needs matplotlib, which is not installed (pip install 'mocapd[plot]')",
            file=sys.stderr,
        )
        return 1
    try:
        frames = final_frames(read_frames(args.run))
    except OSError as e:
        print(f"mocapd plot: {args.run}: {e.strerror or e}", file=sys.stderr)
        return 1
    except JsonlError as e:
        print(f"mocapd plot: {e}", file=sys.stderr)
        return 1
    if not frames:
        print(f"mocapd plot: {args.run}: no frames", file=sys.stderr)
        return 1
    tracks = station_tracks(frames)
    fig, axes = plt.subplots(
        len(tracks), 1, figsize=(10, 2.4 * len(tracks) + 0.6), sharex=True, squeeze=False
    )
    for ax, (sid, (t, pos, states)) in zip(axes[:, 0], sorted(tracks.items()), strict=True):
        _draw(ax, sid, t, pos, states)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(args.title or str(args.run))
    fig.tight_layout()
    try:
        fig.savefig(args.output, dpi=110)
    except OSError as e:
        print(f"mocapd plot: {args.output}: {e.strerror or e}", file=sys.stderr)
        return 1
    finally:
        plt.close(fig)
    return 0


Track = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.str_]]


def station_tracks(frames: list[Frame]) -> dict[int, Track]:
    """Per station id: times (F,), positions (F, 3) with NaN where lost, states (F,)."""
    ids = sorted({e.id for f in frames for e in f.stations})
    col = {sid: k for k, sid in enumerate(ids)}
    n = len(frames)
    t = np.array([f.time for f in frames])
    pos = np.full((len(ids), n, 3), np.nan)
    states = np.full((len(ids), n), "lost", dtype="<U9")
    for i, f in enumerate(frames):
        for e in f.stations:
            states[col[e.id], i] = e.state
            if e.pos is not None:
                pos[col[e.id], i] = e.pos
    return {sid: (t, pos[k], states[k]) for sid, k in col.items()}


def spans(states: NDArray[np.str_], name: str) -> list[tuple[int, int]]:
    """Runs ``[a, b)`` of consecutive frames in state ``name``."""
    hit = np.concatenate([[False], states == name, [False]])
    edges = np.flatnonzero(hit[1:] != hit[:-1])
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _draw(
    ax: Any, sid: int, t: NDArray[np.float64], pos: NDArray[np.float64], states: NDArray[np.str_]
) -> None:
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    for k, axis in enumerate("xyz"):
        ax.plot(t, pos[:, k], lw=0.9, label=axis)
    for name, colour in SPAN_COLOURS.items():
        for n, (a, b) in enumerate(spans(states, name)):
            ax.axvspan(
                t[a] - dt / 2,
                t[b - 1] + dt / 2,
                color=colour,
                alpha=0.35,
                lw=0,
                label=name if n == 0 else None,
            )
    ax.set_ylabel(f"station {sid}")
    ax.legend(loc="upper right", fontsize="small", ncol=6)
