"""`groundstation serve --mavlink <url> --mocap <source>`: fly a real (or any) vehicle.

``--mocap`` is ``udp[:host:port]`` (the project's MCP1 datagrams), ``qualisys:<host>`` (QTM via
qtm-rt) or ``vicon:<host>`` / ``optitrack:<host>`` / ``vrpn:<host>`` (libmotioncapture). Other
settings come from ``--config file.toml``, ``GS_*`` environment variables and ``--set key=value``.
Ctrl-C lands and disarms a flying vehicle first, then exits.
"""

from __future__ import annotations

import argparse
import logging
import sys
from typing import Any

from groundstation.settings import add_settings_arguments, settings_from_args

_MOTIONCAPTURE = ("vicon", "optitrack", "optitrack_closed_source", "vrpn", "qualisys_mc", "nokov", "fzmotion")


def mocap_override(source: str) -> dict[str, Any]:
    """``--mocap`` text -> settings.mocap overrides (ValueError when it cannot be read)."""
    kind, _, rest = source.partition(":")
    kind = kind.strip().lower()
    if kind == "udp":
        return {"kind": "udp", **({"address": rest} if rest else {})}
    if kind == "qualisys":
        if not rest:
            raise ValueError("qualisys needs a host: --mocap qualisys:<host>[:port]")
        return {"kind": "qualisys", "address": rest}
    if kind in _MOTIONCAPTURE:
        if not rest:
            raise ValueError(f"{kind} needs a host: --mocap {kind}:<host>")
        return {"kind": "motioncapture", "address": f"{kind}:{rest}"}
    raise ValueError(f"unknown mocap source {source!r}: use udp[:host:port], qualisys:<host>, vicon:<host>, "
                     "optitrack:<host> or vrpn:<host>")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mavlink", required=True, help="pymavlink connection string, e.g. udpin:0.0.0.0:14550, "
                   "tcp:192.168.1.5:5760, /dev/ttyUSB0,57600")
    p.add_argument("--mocap", required=True, help="udp[:host:port] | qualisys:<host> | vicon:<host> | "
                   "optitrack:<host> | vrpn:<host>")
    p.add_argument("--host", default=None, help="REST bind address (default settings.api.host)")
    p.add_argument("--port", type=int, default=None, help="REST port (default settings.api.port)")
    p.add_argument("--dashboard-host", default=None, help="dashboard bind address (default: the REST one); beyond "
                   "loopback it needs api.security.token(_file) and is served behind the token proxy")
    p.add_argument("--dashboard-port", type=int, default=None, help="dashboard port (default settings.api."
                   "dashboard_port)")
    p.add_argument("--no-dashboard", action="store_true", help="REST only")
    add_settings_arguments(p)


def run(args: argparse.Namespace) -> int:
    from groundstation.api import run_server
    from groundstation.loop_process import make_runtime

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        api: dict[str, Any] = {}
        if args.host:
            api["host"] = args.host
        if args.port is not None:
            api["port"] = args.port
        if args.dashboard_host:
            api["dashboard_host"] = args.dashboard_host
        if args.dashboard_port is not None:
            api["dashboard_port"] = args.dashboard_port
        extra: dict[str, Any] = {"link": {"url": args.mavlink}, "mocap": mocap_override(args.mocap)}
        if api:
            extra["api"] = api
        settings = settings_from_args(args, extra)
    except (ValueError, OSError) as exc:
        print(f"groundstation serve: {exc}", file=sys.stderr)
        return 2
    print(f"vehicle:   MAVLink {settings.link.url} ({settings.link.backend.value})")
    print(f"mocap:     {settings.mocap.kind.value} {settings.mocap.address}")
    return run_server(settings, lambda: make_runtime(settings), dashboard=not args.no_dashboard,
                      banner=lambda line: print(line, flush=True))
