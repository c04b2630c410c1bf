"""The real recordings in ``../shared/data`` as the interpolation tests read them: one list of
motions per data set, or a skip saying where the data was looked for."""

from __future__ import annotations

from pathlib import Path

import pytest

from mocapd.emulator.motion import Motion, load_motion


def recordings(data: Path, name: str) -> list[Motion]:
    """The motions of data set ``name`` (``cmu-bvh``, ``fastrak-wrist``: its first 12 pick and
    place recordings, ``ktk``) under ``data``."""
    if not (data / "README.md").is_file():
        pytest.skip(f"real data not found at {data} (../shared/data beside the checkout)")
    if name == "fastrak-wrist":
        files = sorted((data / name / "pick_and_place").glob("*.traj"))[:12]
    elif name == "cmu-bvh":
        files = [data / name / "131_01.bvh"]
    else:
        files = sorted((data / name).glob("*.csv"))
    return [load_motion(f) for f in files]
