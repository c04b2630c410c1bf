"""The export formats: CSV (every field, a state column per station), TRC (OpenSim's marker
file: positions, lost entries blank) and C3D (ezc3d: positions with their residual as the fill
state, and rotations).

Numbers are written as the shortest text that reads back as the same double (``repr``), so a
CSV or TRC value equals the published one; a C3D stores 32-bit floats, as the format does.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from mocapd.exports.table import FloatArray, Table
from mocapd.interp.rotations import quat_to_matrix

RESIDUAL_MEASURED = 1.0
"""C3D residual of a measured point: any positive value means measured (the device gives no
fit residual); 0 marks a filled or predicted point, -1 a lost one."""
RESIDUAL_FILLED = 0.0
RESIDUAL_LOST = -1.0
FORMATS = ("csv", "trc", "c3d")


def label(station: int) -> str:
    """A station's marker label in every format."""
    return f"S{station}"


def _number(x: float) -> str:
    return "" if math.isnan(x) else repr(float(x))


def csv_columns(table: Table) -> list[str]:
    """Header of the CSV: frame, seq, time, then per station state, reason and the values, the
    unit in each column's name."""
    u = table.units
    cols = ["frame", "seq", "time_s"]
    for sid in table.ids:
        s = label(sid)
        cols += [f"{s}_state", f"{s}_reason", f"{s}_x_{u}", f"{s}_y_{u}", f"{s}_z_{u}"]
        cols += [f"{s}_azimuth_deg", f"{s}_elevation_deg", f"{s}_roll_deg"]
        cols += [f"{s}_qw", f"{s}_qx", f"{s}_qy", f"{s}_qz"]
    return cols


def write_csv(table: Table, path: Path) -> None:
    with path.open("w", newline="", encoding="utf-8") as f:
        out = csv.writer(f)
        out.writerow(csv_columns(table))
        for i in range(table.frames):
            row = [str(i + 1), str(table.seq[i]), _number(table.time[i])]
            for j in range(len(table.ids)):
                row += [table.state[i, j], table.reason[i, j]]
                values = (table.pos[i, j], table.euler[i, j], table.quat[i, j])
                row += [_number(x) for v in values for x in v]
            out.writerow(row)


def write_trc(table: Table, path: Path) -> None:
    """OpenSim's layout: two header lines of file facts, the marker names (each over its three
    columns), the X/Y/Z line, a blank line, then ``Frame#``, ``Time`` and the coordinates, tab
    separated. A lost entry leaves its three cells empty (OpenSim reads them as missing)."""
    n, s = table.frames, len(table.ids)
    rate = f"{table.rate_hz:.6g}"
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame"
        "\tOrigNumFrames",
        f"{rate}\t{rate}\t{n}\t{s}\t{table.units}\t{rate}\t1\t{n}",
        "\t".join(["Frame#", "Time", *(f"{label(i)}\t\t" for i in table.ids)]).rstrip("\t"),
        "\t".join(["", "", *(f"X{k}\tY{k}\tZ{k}" for k in range(1, s + 1))]),
        "",
    ]
    for i in range(n):
        cells = [str(i + 1), _number(table.time[i])]
        cells += [_number(x) for x in table.pos[i].reshape(-1)]
        lines.append("\t".join(cells))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _homogeneous(table: Table) -> FloatArray:
    """(4, 4, s, n) rotation and position of each entry (NaN where lost), as C3D stores them."""
    n, s = table.frames, len(table.ids)
    out = np.full((n, s, 4, 4), np.nan)
    known = table.state != "lost"
    out[known, :3, :3] = quat_to_matrix(table.quat[known])
    out[known, :3, 3] = table.pos[known]
    out[known, 3] = (0.0, 0.0, 0.0, 1.0)
    return out.transpose(2, 3, 1, 0)


def write_c3d(table: Table, path: Path) -> None:
    """A C3D file (ezc3d): points at ``POINT:RATE`` in ``POINT:UNITS``, labelled ``S<id>``,
    each with its residual as the fill state, and the stations' rotations (``ROTATION``)."""
    import ezc3d  # the `export` extra: only this format needs it

    n, s = table.frames, len(table.ids)
    c3d = ezc3d.c3d()
    point = c3d["parameters"]["POINT"]
    point["RATE"]["value"] = [table.rate_hz]
    point["LABELS"]["value"] = [label(i) for i in table.ids]
    point["DESCRIPTIONS"]["value"] = [f"station {i}" for i in table.ids]
    point["UNITS"]["value"] = [table.units]
    points = np.ones((4, s, n))
    points[:3] = table.pos.transpose(2, 1, 0)
    residuals = np.full((1, s, n), RESIDUAL_MEASURED)
    state = table.state.T
    residuals[0][(state == "filled") | (state == "predicted")] = RESIDUAL_FILLED
    residuals[0][state == "lost"] = RESIDUAL_LOST
    c3d["data"]["points"] = points
    c3d["data"]["meta_points"] = {
        "residuals": residuals,
        "camera_masks": np.zeros((7, s, n), dtype=bool),
    }
    c3d["data"]["rotations"] = _homogeneous(table)
    c3d.add_parameter("ROTATION", "LABELS", [label(i) for i in table.ids])
    c3d.add_parameter("ROTATION", "RATE", [table.rate_hz])
    c3d.write(str(path))
