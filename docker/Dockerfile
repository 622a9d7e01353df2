# The ground station (REST on 8000, MAVLink udp 14550, MCP1 mocap udp 5005; no dashboard beyond loopback).
# Build from the repository root:  docker build -f docker/Dockerfile -t groundstation .
# Run: see docker/README.md (fake vehicle: docker compose -f docker/compose.yaml up).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# an unprivileged user owns nothing but its home (recordings go to /home/gs/data)
RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin gs

WORKDIR /src
COPY pyproject.toml README.md ./
COPY controllers ./controllers
COPY groundstation ./groundstation
COPY web ./web
RUN pip install . && rm -rf /src/build /src/*.egg-info
COPY docker/healthcheck.py /usr/local/bin/gs-healthcheck

USER gs
WORKDIR /home/gs
# bind the REST API on every interface of the container (loopback by default on a host); beyond loopback the
# ground station wants a bearer token: pass GS_API__SECURITY__TOKEN (or _TOKEN_FILE) at run time
ENV GS_API__HOST=0.0.0.0 \
    GS_API__PORT=8000 \
    GS_DATA_DIR=/home/gs/data \
    NUMBA_CACHE_DIR=/tmp/numba
EXPOSE 8000 14550/udp 5005/udp

HEALTHCHECK --interval=10s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "/usr/local/bin/gs-healthcheck"]

ENTRYPOINT ["groundstation"]
# the fake vehicle in-process (subprocess) + ground station + REST; a real vehicle: `serve --mavlink ... --mocap ...`
CMD ["demo", "--no-dashboard"]
