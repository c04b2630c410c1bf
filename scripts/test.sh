#!/usr/bin/env bash
# The project's test command (the README names it; .ci/run calls it).
# Creates .venv if needed, installs mocapd with its dev extras, then runs
# ruff (lint and format), mypy --strict, the import contracts and the test suite. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --disable-pip-version-check -c constraints.txt -e '.[dev]'
.venv/bin/ruff check mocapd tests bench
.venv/bin/ruff format --check mocapd tests bench
.venv/bin/mypy
.venv/bin/lint-imports
.venv/bin/python -m pytest "$@"
