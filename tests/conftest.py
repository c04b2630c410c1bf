"""Shared test fixtures.

``shared_data`` locates the real motion data that nobody in this project recorded
(``../shared/data`` beside the checkout, or ``$MOCAPD_SHARED_DATA``). A user's own clone does not
have it: tests that need it skip with that reason, and every test that must always run uses
motion the project generates itself.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def shared_data_dir() -> Path | None:
    env = os.environ.get("MOCAPD_SHARED_DATA")
    candidates = [Path(env)] if env else []
    candidates.append(REPO.parent / "shared" / "data")
    for c in candidates:
        if (c / "README.md").is_file():
            return c
    return None


@pytest.fixture(scope="session")
def shared_data() -> Path:
    d = shared_data_dir()
    if d is None:
        pytest.skip(
            "real motion data not found: ../shared/data is not beside this checkout "
            "(set MOCAPD_SHARED_DATA to its path to run this test)"
        )
    return d
