# The ground station flying the fake vehicle, as two containers on one network (the same topology as a real
# vehicle: MAVLink over UDP, mocap MCP1 over UDP). Run from the repository root:
#   docker compose -f docker/compose.yaml up --build
#   (with a REST token: GS_TOKEN=$(openssl rand -hex 24) docker compose -f docker/compose.yaml up --build)
#   MAVLink between two containers is beyond loopback, so it is signed (docs/reliability.md §Threat model): create
#   the shared key once, (umask 077; openssl rand -hex 32 > docker/mavlink-signing.key)
# REST: http://localhost:8000/docs (state changes: Authorization: Bearer $GS_TOKEN)
# Against a real vehicle: see docker/README.md (drop the `vehicle` service, change the `command`).
name: groundstation

services:
  vehicle:
    # the fake vehicle (MuJoCo physics + ArduCopter emulation + mocap stream) in real time
    image: groundstation:latest
    build:
      context: ..
      dockerfile: docker/Dockerfile
    depends_on: [groundstation]  # its name must resolve before the simulator pushes telemetry to it
    command: ["sim", "--mavlink-host", "0.0.0.0", "--mavlink-port", "14555", "--gcs", "groundstation:14550",
              "--mocap-target", "groundstation:5005", "--mocap-rate", "100", "--arm", "arm",
              "--signing-key-file", "/run/secrets/mavlink_signing_key"]
    secrets: [mavlink_signing_key]
    healthcheck:
      disable: true  # the simulator serves no REST API
    restart: "no"

  groundstation:
    image: groundstation:latest
    # the dashboard (viser) cannot check a token, so it is never served beyond loopback (groundstation/security.py):
    # inside a container that means not at all; run the ground station on the host for the dashboard
    command: ["serve", "--mavlink", "udpin:0.0.0.0:14550", "--mocap", "udp:0.0.0.0:5005", "--host", "0.0.0.0",
              "--no-dashboard", "--set", "link.signing_key_file=/run/secrets/mavlink_signing_key"]
    secrets: [mavlink_signing_key]
    environment:
      GS_API__PORT: "8000"
      GS_LOOP__RATE_HZ: "35"
      # REST beyond loopback needs a bearer token (>= 16 characters)
      GS_API__SECURITY__TOKEN: "${GS_TOKEN:?set GS_TOKEN, e.g. GS_TOKEN=$(openssl rand -hex 24)}"
    ports:
      - "8000:8000"   # REST (+ OpenAPI at /docs)
    volumes:
      - gs-data:/home/gs/data   # recordings
    restart: unless-stopped

volumes:
  gs-data:

secrets:
  mavlink_signing_key:
    file: ./mavlink-signing.key
