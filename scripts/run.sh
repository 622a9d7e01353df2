#!/usr/bin/env bash
# The one run command (README): venv, install, then fly the simulated vehicle with the dashboard.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --disable-pip-version-check -e .
exec .venv/bin/groundstation demo "$@"
