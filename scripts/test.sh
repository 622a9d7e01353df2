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
if [ $# -eq 0 ]; then
  # Each compiled equation is one plain function (controllers/jit.py): the default run below checks it compiled;
  # its finite-difference, property and closed-loop tests run here on it in CPython too (docs/runtime.md).
  GS_NO_JIT=1 GS_SIM_NO_JIT=1 .venv/bin/python -m pytest -q -p no:cacheprovider tests/test_flight_controller.py \
    tests/test_saturation.py tests/test_properties.py tests/test_closed_loop_ideal.py tests/test_link_backends.py \
    tests/test_backends_fast_encode.py tests/test_sim_rate_loop.py tests/test_sim_rc_decode.py tests/test_sim_control.py
fi
exec .venv/bin/python -m pytest -q "$@"
