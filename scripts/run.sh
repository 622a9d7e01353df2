#!/usr/bin/env bash
# The one run command (README): venv, install, then fly the simulated vehicle with the dashboard.
# Every step is printed with the time since this script started; the ground station goes on counting from the
# same start (GS_STARTUP_T0) until the vehicle is ready to arm.
set -euo pipefail
cd "$(dirname "$0")/.."
GS_STARTUP_T0=$(date +%s.%N)
export GS_STARTUP_T0
step() { awk -v now="$(date +%s.%N)" -v t0="$GS_STARTUP_T0" -v msg="$*" 'BEGIN { printf "[%6.1f s] %s\n", now - t0, msg }'; }
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    step "creating the virtual environment .venv ($("$PY" --version 2>&1))"
    "$PY" -m venv .venv
fi
if .venv/bin/python -m pip show -q groundstation >/dev/null 2>&1; then  # (not 'import': the checkout is on sys.path)
    step "checking the installation (pip install -e .)"
else
    step "installing the ground station and its dependencies into .venv (pip install -e .; the first time takes a few minutes)"
fi
.venv/bin/python -m pip install -q --disable-pip-version-check -e .
step "installed; starting: groundstation demo $*"
exec .venv/bin/groundstation demo "$@"
