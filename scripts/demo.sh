#!/usr/bin/env bash
# One command from a fresh clone to the main job: installs mocapd into .venv, then runs
# `mocapd demo`: an emulated LIBERTY on a pseudo-terminal playing a generated arm motion with
# dropped frames, read by the daemon, the repaired frames printed, and a summary of the fills.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --disable-pip-version-check -c constraints.txt -e '.[plot]'
exec .venv/bin/mocapd demo "$@"
