#!/usr/bin/env bash
# The one test command (README, .ci/run): venv, install with the test extra, lint, type-check, test.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --disable-pip-version-check -e '.[test]'
# MAVProxy, one of the third-party peers the fake vehicle is tested against (tests/test_sim_third_party.py), in a
# venv of its own: headless it needs none of its GUI dependencies (VTK, OpenCV: a gigabyte), which --no-deps skips
if [ ! -x .venv-peers/bin/mavproxy.py ]; then
  "$PY" -m venv .venv-peers
  .venv-peers/bin/python -m pip install -q --disable-pip-version-check --no-deps 'MAVProxy==1.8.75'
  .venv-peers/bin/python -m pip install -q --disable-pip-version-check 'pymavlink>=2.4.40,<3' pyserial defusedxml \
    pynmeagps 'numpy>=1.26,<3'
fi
# The dashboard's browser test needs Debian's Chromium (no browser download at test time).
if ! command -v chromium >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  echo "installing chromium for the browser test..."
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver) >/dev/null
fi
.venv/bin/ruff check .
.venv/bin/mypy
exec .venv/bin/python -m pytest -q "$@"
