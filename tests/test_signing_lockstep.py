"""Signed lockstep is reproducible: MAVLink 2 signing timestamps follow simulated time on both ends.

The real runtime flies the fake vehicle in lockstep through the fault rig with signing on (ground station
key file, ``SimVehicleConfig.signing_key``): take-off and hover, every command given while simulated time is
held. Two runs with the same seed must agree bit for bit: the ground station's estimate, states and commands,
and every datagram each way on the wire, signatures included. Every packet is signed (RADIO_STATUS aside),
and each stream's timestamps strictly increase and follow simulated time.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav2

from groundstation.faults.rig import FaultRig
from groundstation.link.signing import LOCKSTEP_EPOCH_10US, TICKS_PER_S
from groundstation.lockstep_harness import RigConfig
from groundstation.sim.config import ArmKind, PhysicsConfig
from groundstation.sim.mocap_stream import MocapStreamConfig
from groundstation.snapshot import SupervisorState

KEY = bytes(range(32))
OVERRIDES: dict[str, Any] = {
    "link": {"fix_params": True, **{k: {"min_us": 1000, "max_us": 2000}
                                    for k in ("roll_pwm", "pitch_pwm", "yaw_pwm", "throttle_pwm")}},
    "loop": {"rate_hz": 50.0},
}


async def _quiet(wire: list[tuple[str, bytes]]) -> int:
    """While simulated time is held: wait until the relays' threads have recorded every datagram (0.2 s quiet)."""
    n = -1
    while n != len(wire):
        n = len(wire)
        await asyncio.sleep(0.2)
    return n


def _flight(tmp: Path, seed: int) -> tuple[list[tuple[Any, ...]], list[tuple[str, bytes]], float]:
    wire: list[tuple[str, bytes]] = []
    cfg = RigConfig(seed=seed, physics=PhysicsConfig(arm_kind=ArmKind.NONE), mocap=MocapStreamConfig(rate_hz=100.0),
                    settings_overrides=OVERRIDES, data_dir=tmp, wall_limit_s=100.0)

    async def main() -> tuple[list[tuple[Any, ...]], float, int, int]:
        trace: list[tuple[Any, ...]] = []
        async with FaultRig(cfg, signing_key=KEY, wire=wire) as rig:
            n_gate = await _quiet(wire)  # held at the preflight gate (a fixed frame): compare from here
            def sample(s: Any) -> None:
                trace.append((s.t_s, s.supervisor.state, s.com, s.command))  # the CoM estimate, the command sent

            rig.on_snapshot = sample
            await rig.take_off(1.0)  # every command while simulated time is held: reproducible
            s = await rig.wait_sim(1.5)  # held there: what went on the wire until now is the flight's
            n_wire = await _quiet(wire)
            assert s.link.connected and s.link.armed and s.supervisor.state is SupervisorState.FLYING, s.link
            return trace, s.t_s, n_gate, n_wire

    # the rig's exit releases the frame and stops the runtime: the datagrams meanwhile are wall-clock timing
    trace, t_end_s, n_gate, n_wire = asyncio.run(main())
    return trace, wire[n_gate:n_wire], t_end_s


def _packets(wire: list[tuple[str, bytes]], direction: str) -> list[tuple[bytes, bytes, bytes | None]]:
    """(header, payload + CRC, signature block or None) of every MAVLink 2 packet one way, in wire order."""
    out: list[tuple[bytes, bytes, bytes | None]] = []
    for d, data in wire:
        if d != direction:
            continue
        i = 0
        while i < len(data):
            assert data[i] == mav2.PROTOCOL_MARKER_V2, f"not MAVLink 2: {data[i:i + 10]!r}"
            end = i + 10 + data[i + 1] + 2
            sig = None
            if data[i + 2] & mav2.MAVLINK_IFLAG_SIGNED:
                sig = data[end:end + mav2.MAVLINK_SIGNATURE_BLOCK_LEN]
            out.append((data[i:i + 10], data[i + 10:end], sig))
            i = end + (len(sig) if sig is not None else 0)
    return out


def _messages(wire: list[tuple[str, bytes]], direction: str) -> list[tuple[int, int, int, int, bytes]]:
    """(flags, system, component, message id, payload) of every packet one way: the header without its sequence
    number, the payload without the CRC (which covers the sequence number)."""
    return [(h[2], h[5], h[6], int.from_bytes(h[7:10], "little"), body[:-2])
            for h, body, _ in _packets(wire, direction)]


def _signed_timestamps(wire: list[tuple[str, bytes]], direction: str) -> dict[tuple[int, int, int], list[int]]:
    """(link id, system, component) -> the signing timestamps of that stream, in wire order."""
    streams: dict[tuple[int, int, int], list[int]] = {}
    for h, _, sig in _packets(wire, direction):
        if sig is None:
            msgid = int.from_bytes(h[7:10], "little")
            assert msgid == mav2.MAVLINK_MSG_ID_RADIO_STATUS, f"unsigned message {msgid} on a signed link"
            continue
        streams.setdefault((sig[0], h[5], h[6]), []).append(int.from_bytes(sig[1:7], "little"))
    return streams


def test_signed_lockstep_is_bit_exact_for_a_seed(tmp_path: Path) -> None:
    trace1, wire1, t1 = _flight(tmp_path / "a", seed=3)
    trace2, wire2, t2 = _flight(tmp_path / "b", seed=3)
    assert len(trace1) > 250 and len(wire1) > 800  # (the wire from the preflight gate on)
    assert trace1 == trace2 and t1 == t2  # truth, estimate, states: bit for bit
    for direction in ("up", "down"):  # every message each way, in order (how the two directions interleave at the
        # relay is wall-clock timing). Not the bytes: the sequence numbers and signing timestamps count every packet
        # since the start, and the preflight before the gate reads parameters on wall-clock retries
        assert _messages(wire1, direction) == _messages(wire2, direction), direction
    for direction in ("up", "down"):
        streams = _signed_timestamps(wire1, direction)
        assert streams, direction
        for key, stamps in streams.items():
            assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False)), (direction, key)  # replay-proof
            first_s, last_s = ((ts - LOCKSTEP_EPOCH_10US) / TICKS_PER_S for ts in (stamps[0], stamps[-1]))
            assert 0.0 <= first_s < last_s <= t1 + 1.0, (direction, key, first_s, last_s)  # simulated time
