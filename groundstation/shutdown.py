"""Ctrl-C / SIGTERM with the operator still watching: land and disarm while REST and the dashboard stay up.

``run_server`` used to ask uvicorn to exit at the first signal: REST closed at once and the lifespan stopped the
dashboard before it landed the vehicle, so nobody could watch the landing. Now the first signal runs
``land_before_exit`` on the REST server's event loop, through the one command queue like any operator command
(audited): a flying vehicle is landed, one on the ground (or landed) disarmed, and only once the vehicle reports
disarmed does the server stop (the lifespan's own landing, ``RuntimeHandle.stop(land_first=True)``, then finds
nothing to do and stays the backstop). A vehicle that took off again meanwhile is landed again.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from typing import Any

from groundstation import commands_api as ca
from groundstation.snapshot import Snapshot, SupervisorState

log = logging.getLogger(__name__)
_ARMED = frozenset((SupervisorState.ARMED, SupervisorState.FLYING, SupervisorState.LANDING, SupervisorState.LANDED))


def needs_landing(s: Snapshot) -> bool:
    """The vehicle is armed (by the supervisor's state or by its own heartbeat): it must be landed/disarmed."""
    return s.supervisor.state in _ARMED or (s.link.connected and s.link.armed)


async def land_before_exit(latest: Callable[[], Snapshot], commands: Any, timeout_s: float = 120.0,
                           say: Callable[[str], None] = lambda line: None) -> bool:
    """Land and disarm through ``commands`` (``call(cmd, timeout_s)``) until the snapshots show a disarmed vehicle;
    True then, False after ``timeout_s`` (the caller then leaves it to the runtime's own shutdown landing)."""
    t_end = time.monotonic() + timeout_s
    last = ""
    while time.monotonic() < t_end:
        s = latest()
        if not needs_landing(s):
            return True
        st = s.supervisor.state
        if st is not SupervisorState.LANDING and st.value != last:
            last = st.value
            say(f"  vehicle {st.value}: " + ("landing" if st is SupervisorState.FLYING else "disarming"))
        try:
            if st is SupervisorState.FLYING:
                await commands.call(ca.Land(), timeout_s=5.0)
            elif st in (SupervisorState.ARMED, SupervisorState.LANDED):
                await commands.call(ca.Disarm(), timeout_s=5.0)
        except Exception as exc:  # the runtime's shutdown landing remains
            log.warning("shutdown: landing command failed: %r", exc)
        await asyncio.sleep(0.1)
    return False
