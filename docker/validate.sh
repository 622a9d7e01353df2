#!/usr/bin/env bash
# Validate the image's install and healthcheck without a Docker engine: a clean venv, `pip install .`,
# `groundstation demo` started from it, the HEALTHCHECK command run against it. Usage: docker/validate.sh
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
venv="${GS_VALIDATE_VENV:-/tmp/gs-docker-venv}"
port="${GS_VALIDATE_PORT:-18765}"
rm -rf "$venv"
python3.11 -m venv "$venv" 2>/dev/null || python3 -m venv "$venv"
"$venv/bin/pip" install --quiet --disable-pip-version-check "$repo"
echo "installed: $("$venv/bin/pip" show groundstation | grep -E '^(Name|Version)' | tr '\n' ' ')"
cd /tmp
"$venv/bin/groundstation" demo --no-dashboard --port "$port" --set "sim.mavlink_port=$((port + 1))" \
    --set "sim.mocap_port=$((port + 2))" >/tmp/gs-docker-demo.log 2>&1 &
pid=$!
trap 'kill "$pid" 2>/dev/null || true; wait "$pid" 2>/dev/null || true' EXIT
for _ in $(seq 1 60); do
    if GS_API__PORT="$port" "$venv/bin/python" "$repo/docker/healthcheck.py"; then
        echo "healthcheck: ok"
        exit 0
    fi
    sleep 1
done
echo "healthcheck never passed; demo log:" >&2
tail -20 /tmp/gs-docker-demo.log >&2
exit 1
