"""Attacks on the MAVLink link (issue 16; docs/reliability.md §Threat model): forged senders and floods.

The attacker is outside the project: plain UDP sockets sending CRC-valid MAVLink 2 (built with pymavlink, as any
attacker would) or junk to the ground station's MAVLink port while the real runtime flies the fake vehicle in
lockstep (the fault rig: the link to the vehicle through ``MavlinkFaultProxy``, whose address the link pins).

* a forged disarmed HEARTBEAT (sysid 1) from another address: before, the station logged "vehicle reports
  disarmed", set throttle low, and the vehicle fell;
* forged disarmed heartbeats from the pinned peer's own address (spoofed) while the genuine stream goes on:
  never believed; the same with the genuine downlink cut (only the forged ones arrive): confirmed, then answered
  by a closed-loop landing, never throttle low in the air;
* 10 000 forged datagrams in 1 s from one address, then from 1000 addresses: no thrust cut, no landing, nothing
  sent to a forged sender, the tick time's p99 printed (not asserted: shared machines);
* ``udpin`` with 3000 senders: no client list, commands to the autopilot only, per-command cost printed.

Bounded: each lockstep flight has the rig's wall limit; the real-time parts are bounded by ``async_helpers.run``.
"""

from __future__ import annotations

import asyncio
import math
import socket
import statistics
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from async_helpers import run, started, until
from pymavlink.dialects.v20 import ardupilotmega as mav2
from test_faults import ALT_M, S, Watch, events_text, fly, hover_steady, take_off
from test_link_mavlink import free_udp_port

from groundstation.faults.proxy import LinkFault, LinkFaultKind
from groundstation.faults.rig import FaultRig
from groundstation.interfaces import RateThrustCommand
from groundstation.link.config import LinkConfig
from groundstation.link.mavlink import MavlinkLink
from groundstation.snapshot import Failsafe, Snapshot

W = 1.442 * 9.81
_ACRO = 1
_LAND = 9


def _enc(sysid: int = 1, compid: int = 1) -> Any:
    return mav2.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def heartbeat(armed: bool = False, custom_mode: int = _ACRO, sysid: int = 1) -> bytes:
    enc = _enc(sysid)
    base = mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return bytes(enc.heartbeat_encode(mav2.MAV_TYPE_QUADROTOR, mav2.MAV_AUTOPILOT_ARDUPILOTMEGA, base, custom_mode,
                                      mav2.MAV_STATE_ACTIVE).pack(enc))


def statustext(text: str, severity: int = mav2.MAV_SEVERITY_EMERGENCY) -> bytes:
    enc = _enc()
    return bytes(enc.statustext_encode(severity, text.encode()).pack(enc))


def sys_status() -> bytes:
    enc = _enc()
    return bytes(enc.sys_status_encode(0, 0, 0, 500, 12150, -1, 87, 0, 0, 0, 0, 0, 0).pack(enc))


def forged_mix() -> list[bytes]:
    """What a forger sends: disarmed and LAND-mode heartbeats, an EMERGENCY text, an ACK, junk."""
    enc = _enc()
    ack = bytes(enc.command_ack_encode(mav2.MAV_CMD_COMPONENT_ARM_DISARM, mav2.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)
                .pack(enc))
    return [heartbeat(False), heartbeat(True, _LAND), statustext("FORGED: motors off"), ack, b"\xfd", b"\x00" * 40]


def _addr_text(addr: tuple[str, int]) -> str:
    return f"{addr[0]}:{addr[1]}"


def gcs_address(rig: FaultRig) -> tuple[str, int]:
    link = rig.gate.inner
    assert isinstance(link, MavlinkLink)
    addr = link.local_address
    assert addr is not None
    return addr


class Flood:
    """``n`` datagrams over ``duration_s`` of wall time from ``n_addresses`` sockets (a thread), each socket kept
    open to the end so that anything the ground station sends it can be counted (``received``)."""

    def __init__(self, target: tuple[str, int], n: int, n_addresses: int, duration_s: float = 1.0) -> None:
        self.target, self.n, self.duration_s = target, n, duration_s
        self.socks = []
        for _ in range(n_addresses):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            self.socks.append(s)
        self.sent = 0
        self.received = 0
        self.wall_s = math.nan
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> Flood:
        self._thread.start()
        return self

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        mix = forged_mix()
        t0 = time.monotonic()
        batch = 100
        for i in range(0, self.n, batch):
            for j in range(i, min(i + batch, self.n)):
                try:
                    self.socks[j % len(self.socks)].sendto(mix[j % len(mix)], self.target)
                    self.sent += 1
                except OSError:  # (a full socket buffer: the datagram is lost, as on a real network)
                    pass
            lag = t0 + self.duration_s * (i + batch) / self.n - time.monotonic()
            if lag > 0:
                time.sleep(lag)
        self.wall_s = time.monotonic() - t0

    def close(self) -> int:
        self._thread.join(10.0)
        for s in self.socks:
            while True:
                try:
                    s.recv(65535)
                except OSError:
                    break
                self.received += 1
            s.close()
        return self.received


def _no_disarm_or_landing(log: list[Snapshot], since_t_s: float) -> None:
    after = [s for s in log if s.t_s >= since_t_s]
    assert all(s.supervisor.state is S.FLYING and s.supervisor.failsafe is Failsafe.NONE for s in after), \
        next(s.supervisor for s in after if s.supervisor.state is not S.FLYING or s.supervisor.failsafe.value != "none")
    text = events_text(log)
    assert "reports disarmed" not in text and "FORGED" not in text


def _holds(watch: Watch, since_t_s: float) -> float:
    """The largest |z - ALT_M| of the ground truth since ``since_t_s`` (m); the vehicle never fell."""
    zs = [st.p_enu_m[2] for st in watch.truths if st.t_s >= since_t_s]
    return max(abs(z - ALT_M) for z in zs)


# ------------------------------------------------------------------------------------------- lockstep flights
def test_forged_disarmed_heartbeat_from_another_address_changes_nothing(tmp_path: Path) -> None:
    """Issue 16 item 1: one forged HEARTBEAT (sysid 1, disarmed) from another address, then a LAND-mode one and an
    EMERGENCY text: the link drops them unparsed (counted), the vehicle holds, the dashboard shows no text."""

    async def script(rig: FaultRig, watch: Watch) -> tuple[Snapshot, float, int, str]:
        s0 = await take_off(rig)
        rig.release()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as atk:
            atk.bind(("127.0.0.1", 0))
            atk.setblocking(False)
            atk.sendto(heartbeat(False), gcs_address(rig))  # alone: the attack
            await hover_steady(rig, 3.0)
            for data in forged_mix():
                atk.sendto(data, gcs_address(rig))
            s = await hover_steady(rig, 2.0)
            got = 0
            while True:
                try:
                    atk.recv(65535)
                except OSError:
                    break
                got += 1
        return s, s0.t_s, got, _addr_text(rig.link.address)

    watch, (s, t0, got, peer), log = fly(tmp_path, script)
    _no_disarm_or_landing(log, t0)
    assert s.link.armed and s.link.mode == "ACRO" and s.link.connected
    assert s.link.packets_foreign >= 1 + len(forged_mix()) and s.link.peer == peer
    assert got == 0  # the forger got nothing (no command stream)
    assert _holds(watch, t0) < 0.1


def test_disarmed_heartbeats_spoofing_the_pinned_peer_while_the_genuine_stream_goes_on(tmp_path: Path) -> None:
    """Forged disarmed heartbeats from the pinned peer's own address (a spoofed source), 5 a second for 4 s, each
    burst right after the genuine 1 Hz heartbeat saying armed: never confirmed (the genuine one resets the count),
    the vehicle flies on."""

    async def script(rig: FaultRig, watch: Watch) -> tuple[Snapshot, float]:
        s0 = await take_off(rig)
        rig.release()
        for _ in range(20):
            for _ in range(3):
                assert rig.link.send_to_gcs(heartbeat(False))
            await rig.wait_sim(0.2)
        s = await hover_steady(rig, 2.0)
        return s, s0.t_s

    watch, (s, t0), log = fly(tmp_path, script)
    assert any(s.link.disarmed_heartbeats >= 3 for s in log)  # the forgeries did reach the link
    assert "not believed" in events_text(log)  # shown, once
    after = [x for x in log if x.t_s >= t0]
    assert all(x.supervisor.state is S.FLYING and x.supervisor.failsafe is Failsafe.NONE for x in after)
    assert s.link.armed
    assert _holds(watch, t0) < 0.1


def test_confirmed_disarmed_reports_in_the_air_land_never_throttle_low(tmp_path: Path) -> None:
    """The genuine downlink cut for 10 s; only forged heartbeats saying disarmed arrive, from the pinned peer's
    address, 4 a second (with telemetry, so the link stays up): confirmed after 3 over 2 s, but the mocap shows the
    vehicle flying, so the answer is a closed-loop landing. Before: throttle low at once, and a fall."""

    async def script(rig: FaultRig, watch: Watch) -> tuple[Snapshot, float]:
        s0 = await take_off(rig)
        rig.release()
        rig.link.inject(LinkFault(LinkFaultKind.CUT_DOWNLINK, 10.0))
        t_end = s0.t_s + 9.0
        s = s0
        while s.t_s < t_end:
            rig.link.send_to_gcs(heartbeat(False))
            rig.link.send_to_gcs(sys_status())
            s = await rig.wait_sim(0.25)
            if s.supervisor.state in (S.LANDED, S.CONNECTED, S.READY):
                break
        return s, s0.t_s

    watch, (s, t0), log = fly(tmp_path, script)
    states = [x.supervisor for x in log if x.t_s >= t0]
    landing = next(x for x in states if x.state is S.LANDING)
    assert landing.failsafe is Failsafe.VEHICLE_STATE and "disarmed in the air" in landing.failsafe_reason
    t_land = next(x.t_s for x in log if x.t_s >= t0 and x.supervisor.state is S.LANDING)
    assert t_land - t0 >= 2.0  # confirmed first
    # never throttle low in the air: the vehicle came down at the landing speed, it did not fall
    vz_min = min(st.v_enu_m_s[2] for st in watch.truths if st.t_s >= t0)
    assert vz_min > -1.0, f"fell: vz {vz_min:.2f} m/s"
    air = [x for x in log if x.t_s >= t0 and x.com is not None and x.com.p_m[2] > 0.3 and x.command is not None]
    assert air and min(x.command.thrust_N for x in air) > 0.5 * W
    print(f"\nconfirmed disarmed reports in the air: landing {t_land - t0:.2f} s after the first; lowest vz "
          f"{vz_min:.2f} m/s; ends {s.supervisor.state}")


@pytest.mark.parametrize("n_addresses", [1, 1000])
def test_flood_of_10000_forged_datagrams_in_1s(tmp_path: Path, n_addresses: int) -> None:
    """10 000 forged datagrams (heartbeats disarmed / LAND, EMERGENCY texts, ACKs, junk) in 1 s of wall time while
    hovering, from one address or from 1000: nothing changes for the vehicle and the forgers receive nothing."""
    ticks_us: list[float] = []
    cpu_us: list[float] = []

    async def script(rig: FaultRig, watch: Watch) -> tuple[Snapshot, float, Flood, list[float]]:
        s0 = await take_off(rig)
        rig.release()
        base = rig.on_snapshot
        quiet: list[float] = []

        def sample(s: Snapshot) -> None:
            if base is not None:
                base(s)
            ticks_us.append(s.loop.tick_us_last)
            cpu_us.append(s.loop.tick_cpu_us_last)
        rig.on_snapshot = sample
        await hover_steady(rig, 1.0)
        quiet.extend(ticks_us)
        ticks_us.clear()
        cpu_us.clear()
        flood = Flood(gcs_address(rig), 10_000, n_addresses).start()
        while flood.alive:
            await rig.wait_sim(0.05)
        rig.release()
        s = await hover_steady(rig, 2.0)
        rig.on_snapshot = base
        flood.close()
        return s, s0.t_s, flood, quiet

    watch, (s, t0, flood, quiet), log = fly(tmp_path, script)
    _no_disarm_or_landing(log, t0)
    assert s.link.armed and s.link.connected and s.link.mode == "ACRO"
    assert flood.received == 0  # no command stream to any forger
    assert s.link.packets_foreign > 0.5 * flood.sent  # (the rest, if any, the kernel dropped: full socket buffer)
    assert _holds(watch, t0) < 0.1
    p99 = statistics.quantiles(ticks_us, n=100)[98]
    q99 = statistics.quantiles(quiet, n=100)[98]
    c99 = statistics.quantiles(cpu_us, n=100)[98]
    print(f"\nflood from {n_addresses} address(es): {flood.sent} datagrams in {flood.wall_s:.2f} s wall; link dropped "
          f"{s.link.packets_foreign} as foreign; tick p99 {p99:.0f} us during ({len(ticks_us)} ticks; CPU time "
          f"{c99:.0f} us), {q99:.0f} us before; lockstep on a shared machine: the real-time figures are `groundstation "
          f"bench --only mavlink_attack`; max |z - {ALT_M}| {_holds(watch, t0) * 100:.1f} cm")


# ------------------------------------------------------------------------------------------- udpin, real time
class UdpAutopilot:
    """A minimal autopilot for a ``udpin`` ground station: heartbeats (disarmed) and SYS_STATUS every 0.1 s from
    its own socket to the station, and the RC overrides it receives counted (a thread, bounded: 60 s)."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.address: tuple[str, int] = self.sock.getsockname()
        self.target = target
        self.rc = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> UdpAutopilot:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.sock.close()

    def _run(self) -> None:
        parser = mav2.MAVLink(None)
        parser.robust_parsing = True
        t_end, next_hb = time.monotonic() + 60.0, 0.0
        while not self._stop.is_set() and time.monotonic() < t_end:
            if time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 0.1
                self.sock.sendto(heartbeat(False) + sys_status(), self.target)
            try:
                data = self.sock.recv(65535)
            except OSError:
                continue
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "RC_CHANNELS_OVERRIDE":
                    self.rc += 1


def test_udpin_many_senders_no_client_list_commands_to_the_autopilot_only() -> None:
    """Issue 16 item 2: pymavlink's udpin made each of 3000 senders a permanent client (each tick wrote to all of
    them: 19-30 ms a tick, and every sender got the command stream). Now: pinned to the autopilot, 3000 one-byte
    datagrams (and forged heartbeats) from 3000 ports are counted and dropped, commands reach the autopilot only."""
    port = free_udp_port()

    async def body() -> None:
        link = MavlinkLink(LinkConfig(url=f"udpin:127.0.0.1:{port}", ack_timeout_s=0.5))
        async with started(link):
            with UdpAutopilot(("127.0.0.1", port)) as ap:
                assert await until(lambda: link.status().connected)
                assert link.status().peer == _addr_text(ap.address)
                cost_before = _command_cost_us(link)
                kept: list[socket.socket] = []
                for i in range(30):  # 3000 source ports, 100 sockets at a time (fd limits), 10 kept to the end
                    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(100)]
                    for s in socks:
                        s.bind(("127.0.0.1", 0))
                        s.sendto(b"\x00" if i % 2 else heartbeat(False), ("127.0.0.1", port))
                    await until(lambda n=100 * (i + 1): link.status().packets_foreign >= n, timeout=2.0)
                    kept.extend(socks[:1] if i < 10 else [])
                    for s in socks[1 if i < 10 else 0:]:
                        s.close()
                assert await until(lambda: link.status().packets_foreign >= 3000)
                assert len(getattr(link._conn, "clients", ())) == 0  # noqa: SLF001 (pymavlink's client list)
                n_rc = ap.rc
                cost_after = _command_cost_us(link)
                assert await until(lambda: ap.rc >= n_rc + 100)  # the commands reach the autopilot
                await asyncio.sleep(0.1)
                got = 0
                for s in kept:
                    s.setblocking(False)
                    while True:
                        try:
                            s.recv(65535)
                        except OSError:
                            break
                        got += 1
                    s.close()
                assert got == 0  # nothing to the forgers (before: every command and heartbeat)
                st = link.status()
                assert st.connected and st.peer == _addr_text(ap.address)
                print(f"\nudpin, 3000 senders: {st.packets_foreign} foreign datagrams dropped; send_command "
                      f"{cost_before:.1f} us before, {cost_after:.1f} us after (median of 200)")

    run(body, timeout=60.0)


def _command_cost_us(link: MavlinkLink) -> float:
    cmd = RateThrustCommand((0.0, 0.0, 0.0), W)
    times = []
    for _ in range(200):
        t = time.perf_counter()
        link.send_command(cmd)
        times.append((time.perf_counter() - t) * 1e6)
    return statistics.median(times)
