"""A loopback-only network namespace for SITL (it binds 0.0.0.0, and any UDP sender to its port 5501 moves the
sticks): SITL and everything that talks to it run as one process tree inside it, nothing outside can reach it."""

from __future__ import annotations

import fcntl
import os
import shutil
import socket
import struct
from collections.abc import Sequence
from pathlib import Path


def interfaces() -> tuple[str, ...]:
    """The network interfaces of the calling process's namespace (``/proc/self/net/dev``: per namespace, unlike
    ``/sys/class/net``, which shows the namespace sysfs was mounted in)."""
    try:
        lines = Path("/proc/self/net/dev").read_text().splitlines()[2:]
    except OSError:
        return ()
    return tuple(sorted(line.split(":", 1)[0].strip() for line in lines if ":" in line))


def _lo_up() -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            req = fcntl.ioctl(s.fileno(), 0x8913, struct.pack("16sH14s", b"lo", 0, b""))  # SIOCGIFFLAGS
        except OSError:
            return False
    return bool(struct.unpack("16sH14s", req)[1] & 0x1)  # IFF_UP


def isolated() -> bool:
    """True when this process's network namespace has the loopback interface only (and it is up)."""
    return interfaces() == ("lo",) and _lo_up()


def unavailable_reason() -> str | None:
    """Why ``wrap`` cannot give a namespace here (None: it can)."""
    if shutil.which("unshare") is None:
        return "util-linux 'unshare' not found"
    if shutil.which("ip") is None:
        return "iproute2 'ip' not found (needed to bring up lo in the namespace)"
    if os.geteuid() != 0 and not Path("/proc/sys/user/max_user_namespaces").exists():
        return "not root and no user namespaces"
    return None


def wrap(argv: Sequence[str]) -> list[str]:
    """``argv`` run in a new network namespace with only ``lo``, brought up (root: ``unshare -n``; otherwise
    ``unshare -rn``, a user namespace)."""
    flags = ["-n"] if os.geteuid() == 0 else ["-r", "-n"]
    return ["unshare", *flags, "--", "sh", "-c", 'ip link set lo up && exec "$@"', "sh", *argv]
