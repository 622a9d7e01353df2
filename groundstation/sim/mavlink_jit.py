"""The lockstep frame's inbound MAVLink fields in one compiled call: ``mavlink_fast.hot_fields``, compiled by numba.

Every lockstep frame the vehicle receives an RC_CHANNELS_OVERRIDE and a TIMESYNC; ``mavlink_fast.hot_fields`` checks
each (one unsigned MAVLink 2 packet, incompat flags 0, a hot type, the CRC-16/MCRF4XX with CRC_EXTRA) and reads its
fields. It is one plain function: ``HOT_FIELDS`` is that function compiled (numba ``njit``, cached on disk, no
fastmath) where numba is installed and ``GS_SIM_NO_JIT`` is unset, else the function itself (CPython).
``tests/test_sim_mavlink_jit.py`` runs it both ways against pymavlink's own decode.
"""

from __future__ import annotations

from collections.abc import Callable

from controllers.jit import njit
from groundstation.sim.jit_ptr import jit_available
from groundstation.sim.mavlink_fast import hot_fields

MAVLINK_JIT_AVAILABLE = jit_available()
HOT_FIELDS: Callable[[bytes], tuple[int, ...]] = njit(hot_fields) if MAVLINK_JIT_AVAILABLE else hot_fields
"""``hot_fields``, compiled where ``MAVLINK_JIT_AVAILABLE`` (the vehicle's decode of its hot datagrams)."""
