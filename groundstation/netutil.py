"""Loopback ports for the runs that start their own sockets and processes (lockstep rigs, benches, the demo)."""

from __future__ import annotations

import socket


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A free port on loopback, UDP (``kind`` ``socket.SOCK_STREAM``: TCP); bound and released, the caller binds it
    again at once."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
