"""MavlinkLink against a small pymavlink autopilot peer on loopback (real UDP sockets).

The peer is the vehicle's side of the test (it may use pymavlink): heartbeats, COMMAND_ACK,
PARAM_VALUE, STATUSTEXT, and it records what the ground station sends.
"""

from __future__ import annotations

import asyncio
import math
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

import pytest
from async_helpers import run, started, until

from groundstation.interfaces import CommandResult, RateThrustCommand
from groundstation.link.config import CommandBackendKind, LinkConfig
from groundstation.link.mavlink import ARDUCOPTER_MODES, MavlinkLink, mavlink, mavutil

W = 1.442 * 9.81


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ManualClock:
    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def now_s(self) -> float:
        return self.t


class FakeAutopilot:
    """An ArduCopter-like MAVLink peer in a thread (bounded: stops when told or after 60 s)."""

    def __init__(self, port: int, params: dict[str, float] | None = None, scheme: str = "udpin") -> None:
        self.port = port
        self.params = dict(params or {})
        self.heartbeats = True
        self.telemetry_alone = False  # with heartbeats off: SYS_STATUS still streams (heartbeats lost on the wire)
        self.armed = False
        self.custom_mode = 0
        self.refuse_arm_text: str | None = None
        self.ignore_commands = 0  # drop this many COMMAND_LONGs (tests retries)
        self.ignore_param_reads: dict[str, int] = {}
        self.silent = False  # answer nothing at all
        self.gcs_heartbeats: list[tuple[int, int, int]] = []  # (sysid, compid, mavlink version)
        self.commands: list[Any] = []
        self.rc: list[tuple[int, ...]] = []
        self.timesync: list[tuple[int, int]] = []
        self.attitude_targets: list[Any] = []
        self.param_sets: list[tuple[str, float]] = []
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.conn: Any = mavutil.mavlink_connection(f"{scheme}:127.0.0.1:{port}", source_system=1, source_component=1)
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> FakeAutopilot:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.conn.close()

    def send(self, fn: Callable[[Any], None]) -> None:
        with self._lock:
            clients = getattr(self.conn, "clients", None)  # udpin: peers seen; tcpin: the accepted socket
            if clients if clients is not None else self.conn.port is not None:
                fn(self.conn.mav)

    def write_raw(self, data: bytes) -> None:
        with self._lock:
            for addr in self.conn.clients:
                self.conn.port.sendto(data, addr)

    def statustext(self, text: str, severity: int = 4) -> None:
        self.send(lambda m: m.statustext_send(severity, text.encode()))

    def _run(self) -> None:
        t_end = time.monotonic() + 60.0
        next_hb = 0.0
        while not self._stop.is_set() and time.monotonic() < t_end:
            now = time.monotonic()
            if self.heartbeats and not self.silent and now >= next_hb:
                next_hb = now + 0.1
                base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                    mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                self.send(lambda m, b=base: m.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR,
                                                              mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, b,
                                                              self.custom_mode, mavlink.MAV_STATE_STANDBY))
                self.send(lambda m: m.sys_status_send(0, 0, 0, 500, 12150, -1, 87, 0, 0, 0, 0, 0, 0))
            elif self.telemetry_alone and not self.silent and now >= next_hb:
                next_hb = now + 0.1
                self.send(lambda m: m.sys_status_send(0, 0, 0, 500, 12150, -1, 87, 0, 0, 0, 0, 0, 0))
            with self._lock:
                try:
                    msg = self.conn.recv_match(blocking=False)
                except Exception:
                    msg = None
            if msg is None:
                time.sleep(0.002)
                continue
            if not self.silent:
                self._handle(msg)

    def _handle(self, msg: Any) -> None:
        t = msg.get_type()
        if t == "HEARTBEAT":
            self.gcs_heartbeats.append((msg.get_srcSystem(), msg.get_srcComponent(),
                                        2 if msg.get_msgbuf()[0] == 0xFD else 1))
        elif t == "RC_CHANNELS_OVERRIDE":
            self.rc.append(tuple(getattr(msg, f"chan{i}_raw") for i in range(1, 9)))
        elif t == "TIMESYNC":
            self.timesync.append((msg.tc1, msg.ts1))
        elif t == "SET_ATTITUDE_TARGET":
            self.attitude_targets.append(msg)
        elif t == "COMMAND_LONG":
            self.commands.append(msg)
            if self.ignore_commands > 0:
                self.ignore_commands -= 1
                return
            result = mavlink.MAV_RESULT_ACCEPTED
            if msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                if msg.param1 == 1.0 and self.refuse_arm_text is not None:
                    self.statustext(self.refuse_arm_text)
                    result = mavlink.MAV_RESULT_FAILED
                else:
                    self.armed = msg.param1 == 1.0
            elif msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                self.custom_mode = int(msg.param2)
            else:
                result = mavlink.MAV_RESULT_UNSUPPORTED
            self.send(lambda m: m.command_ack_send(msg.command, result, 0, 0, 255, 190))
        elif t == "PARAM_REQUEST_READ":
            name = msg.param_id
            if self.ignore_param_reads.get(name, 0) > 0:
                self.ignore_param_reads[name] -= 1
                return
            if name in self.params:
                self._param_value(name)
        elif t == "PARAM_SET":
            self.param_sets.append((msg.param_id, msg.param_value))
            self.params[msg.param_id] = msg.param_value
            self._param_value(msg.param_id)

    def _param_value(self, name: str) -> None:
        names = sorted(self.params)
        self.send(lambda m: m.param_value_send(name.encode(), self.params[name], mavlink.MAV_PARAM_TYPE_REAL32,
                                               len(names), names.index(name)))




def make_link(port: int, clock: Any = None, **kw: Any) -> MavlinkLink:
    return MavlinkLink(LinkConfig(url=f"udpout:127.0.0.1:{port}", ack_timeout_s=0.5, **kw), clock)


def test_heartbeat_status_and_gcs_identity() -> None:
    port = free_udp_port()

    async def body() -> None:
        with FakeAutopilot(port) as ap:
            link = make_link(port)
            async with started(link):
                assert await until(lambda: link.status().connected)
                st = link.status()
                assert st.system_id == 1 and st.mode == "STABILIZE" and not st.armed
                assert await until(lambda: not math.isnan(link.status().battery_v))
                assert link.status().battery_v == pytest.approx(12.15)
                assert link.status().battery_remaining_pct == 87.0
                assert await until(lambda: len(ap.gcs_heartbeats) >= 1)
                assert ap.gcs_heartbeats[0] == (255, 190, 2)  # sysid 255, compid 190, MAVLink 2 framing

    run(body)


def test_arm_disarm_mode_land_with_acks() -> None:
    port = free_udp_port()

    async def body() -> None:
        with FakeAutopilot(port) as ap:
            link = make_link(port)
            async with started(link):
                assert await until(lambda: link.status().connected)
                r = await link.set_mode("ACRO")
                assert r.result is CommandResult.ACCEPTED, r
                assert ap.custom_mode == ARDUCOPTER_MODES["ACRO"]
                assert await until(lambda: link.status().mode == "ACRO")
                r = await link.arm()
                assert r.result is CommandResult.ACCEPTED
                assert await until(lambda: link.status().armed)
                r = await link.land()
                assert r.result is CommandResult.ACCEPTED and ap.custom_mode == ARDUCOPTER_MODES["LAND"]
                r = await link.disarm(force=True)
                assert r.result is CommandResult.ACCEPTED and not ap.armed
                assert ap.commands[-1].param2 == 21196.0  # force magic
                assert (await link.set_mode("WARP_DRIVE")).result is CommandResult.UNSUPPORTED

    run(body)


def test_refusal_carries_statustext_and_retry_and_timeout() -> None:
    port = free_udp_port()

    async def body() -> None:
        with FakeAutopilot(port) as ap:
            link = make_link(port, command_retries=1)
            async with started(link):
                assert await until(lambda: link.status().connected)
                ap.refuse_arm_text = "PreArm: Throttle too high"
                r = await link.arm()
                assert r.result is CommandResult.FAILED
                assert "PreArm: Throttle too high" in r.detail
                assert any("Throttle too high" in s for s in link.status().statustext)
                ap.refuse_arm_text = None
                ap.ignore_commands = 1  # first attempt lost: the retry must get through
                r = await link.arm()
                assert r.result is CommandResult.ACCEPTED
                assert [c.confirmation for c in ap.commands[-2:]] == [0, 1]
                ap.ignore_commands = 10
                r = await link.disarm()
                assert r.result is CommandResult.TIMEOUT and "COMPONENT_ARM_DISARM" in r.detail

    run(body)


def test_params_read_with_retry_preflight_and_opt_in_fix() -> None:
    port = free_udp_port()
    params = {"ACRO_RP_RATE": 180.0, "ACRO_Y_RATE": 90.0, "ACRO_RP_EXPO": 0.0, "ACRO_Y_EXPO": 0.0,
              "ACRO_TRAINER": 2.0, "MOT_THST_HOVER": 0.45, "MOT_THST_EXPO": 0.65, "RC_OVERRIDE_TIME": 1.0,
              "ACRO_THR_MID": 0.0,
              **{f"RC{n}_{k}": v for n in (1, 2, 4) for k, v in (("MIN", 1100), ("MAX", 1900), ("TRIM", 1500),
                                                                   ("DZ", 20))},
              "RC3_MIN": 1100, "RC3_MAX": 1900, "RC3_DZ": 30}

    async def body() -> None:
        with FakeAutopilot(port, params) as ap:
            ap.ignore_param_reads = {"ACRO_RP_RATE": 2}  # lost twice: must be re-requested
            link = make_link(port)
            async with started(link):
                assert await until(lambda: link.status().connected)
                report = await link.preflight()
                assert link.params()["ACRO_RP_RATE"] == 180.0
                assert not report.ok and report.fixes() == (("ACRO_TRAINER", 0.0),)
                assert ap.param_sets == []  # no fix without opt-in
                assert report.acro.rp_rate_deg_s == 180.0 and report.hover_throttle == pytest.approx(0.45)
                # the backend now uses the vehicle's ACRO rate: 180 deg/s is full stick
                link.send_command(RateThrustCommand((math.radians(180.0), 0.0, 0.0), W))
                assert link.status().last_pwm_us[0] == 1900
                assert link.last_rc is not None and link.last_rc.thrust_demand_01 == pytest.approx(0.45)
            fixing = make_link(port, fix_params=True)
            async with started(fixing):
                report = await fixing.preflight()
                assert ("ACRO_TRAINER", 0.0) in ap.param_sets
                assert report.ok, report.summary()

    run(body)


def test_link_loss_detected_within_2s_on_the_injected_clock() -> None:
    port = free_udp_port()
    clock = ManualClock(100.0)

    async def body() -> None:
        with FakeAutopilot(port) as ap:
            link = make_link(port, clock)
            async with started(link):
                assert await until(lambda: link.status().connected)
                ap.heartbeats = False
                await asyncio.sleep(0.3)  # let in-flight heartbeats land
                clock.t += 1.4
                assert link.status().connected  # within the 1.5 s timeout
                clock.t += 0.5
                st = link.status()
                assert not st.connected and 1.5 < st.heartbeat_age_s <= 2.0
                ap.heartbeats = True
                assert await until(lambda: link.status().connected)  # resumes

    run(body)


def test_liveness_counts_any_valid_autopilot_message_heartbeat_bounded() -> None:
    """Heartbeats lost on the wire while telemetry still arrives (a 1 Hz heartbeat corrupted twice in a row):
    connected, up to 3 link-loss timeouts without a heartbeat; another component's messages keep nothing alive."""
    port = free_udp_port()
    clock = ManualClock(0.0)
    other = mavlink.MAVLink(None, srcSystem=1, srcComponent=154)  # a gimbal on the same vehicle

    async def body() -> None:
        with FakeAutopilot(port) as ap:
            link = make_link(port, clock)
            async with started(link):
                assert await until(lambda: link.status().connected)
                ap.heartbeats, ap.telemetry_alone = False, True
                await asyncio.sleep(0.3)
                for _ in range(4):  # 4.4 s without a heartbeat, telemetry arriving throughout
                    clock.t += 1.1
                    await asyncio.sleep(0.25)
                    st = link.status()
                    assert st.connected and st.heartbeat_age_s > clock.t - 0.5 - 1e-9, st
                clock.t += 0.3  # heartbeat 4.7 s old > 3 x 1.5 s: lost, however much telemetry arrives
                await asyncio.sleep(0.25)
                assert not link.status().connected
                ap.heartbeats = True
                assert await until(lambda: link.status().connected)
                ap.heartbeats, ap.telemetry_alone = False, False
                await asyncio.sleep(0.3)
                for _ in range(8):  # only the gimbal talks
                    ap.write_raw(other.sys_status_encode(0, 0, 0, 500, 12150, -1, 87, 0, 0, 0, 0, 0, 0).pack(other))
                    await asyncio.sleep(0.02)
                clock.t += 1.6
                st = link.status()
                assert not st.connected, st

    run(body)


def test_link_loss_on_the_real_clock() -> None:
    port = free_udp_port()

    async def body() -> None:
        with FakeAutopilot(port) as ap:
            link = make_link(port, link_loss_timeout_s=0.3)
            async with started(link):
                assert await until(lambda: link.status().connected)
                ap.heartbeats = False
                assert await until(lambda: not link.status().connected, timeout=5.0)
                ap.heartbeats = True
                assert await until(lambda: link.status().connected)

    run(body)


def test_gcs_heartbeat_follows_the_injected_clock() -> None:
    port = free_udp_port()
    clock = ManualClock(0.0)

    async def body() -> None:
        # with the station-death failsafes required the heartbeat comes every link.gcs_failsafe_timeout_s / 4
        assert make_link(port)._hb_period_s == 0.075
        with FakeAutopilot(port) as ap:
            link = make_link(port, clock, station_failsafe_required=False)  # heartbeat_period_s (1 s) as it is
            async with started(link):
                assert await until(lambda: len(ap.gcs_heartbeats) == 1)
                await asyncio.sleep(0.2)
                assert len(ap.gcs_heartbeats) == 1  # wall time passes, the clock does not: no heartbeat
                for k in range(1, 51):  # 5 s of simulated time in 0.1 s lockstep frames
                    clock.t = 0.1 * k
                    link.lockstep_ack(clock.t)
                assert await until(lambda: len(ap.timesync) == 50)
                assert await until(lambda: len(ap.gcs_heartbeats) == 6)  # t = 0, 1, 2, 3, 4, 5
                await asyncio.sleep(0.1)
                assert len(ap.gcs_heartbeats) == 6
                assert ap.timesync[0] == (0, 100_000_000) and ap.timesync[-1] == (0, 5_000_000_000)

    run(body)


def test_commands_release_and_garbage() -> None:
    port = free_udp_port()

    async def body() -> None:
        with FakeAutopilot(port) as ap:
            link = make_link(port)
            async with started(link):
                assert await until(lambda: link.status().connected)
                link.send_command(RateThrustCommand((0.0, 0.5, 0.0), W, arm_angle_rad=math.pi / 2,
                                                    gripper_closed=True))
                assert await until(lambda: len(ap.rc) == 1)
                ch = ap.rc[0]
                assert ch[1] < 1480 and ch[0] == 1500 and ch[3] == 1500  # FLU +q: nose down: pitch low
                assert ch[5] == 1460 and ch[6] == 1600 and ch[4] == 65535 and ch[7] == 65535
                link.release()
                assert await until(lambda: len(ap.rc) == 2)
                assert ap.rc[1] == (0,) * 8 and link.status().last_pwm_us == (0,) * 8
                n_before = link.messages_received
                ap.write_raw(b"\x00\x01garbage that is not mavlink\xfe\x05\x00")
                ap.write_raw(bytes(range(256)))
                assert await until(lambda: link.status().packets_bad > 0)
                assert await until(lambda: link.messages_received > n_before + 3)  # still parsing
                assert link.status().connected
                with pytest.raises(ValueError):
                    link.send_command(RateThrustCommand((math.nan, 0.0, 0.0), W))
                assert len(ap.rc) == 2  # nothing sent for a NaN command
            assert await until(lambda: len(ap.rc) == 3)  # stop() releases the channels
            assert ap.rc[-1] == (0,) * 8

    run(body)


def test_attitude_target_backend_on_the_wire() -> None:
    port = free_udp_port()

    async def body() -> None:
        with FakeAutopilot(port) as ap:
            link = make_link(port, backend="attitude_target")
            async with started(link):
                link.send_command(RateThrustCommand((0.1, 0.2, 0.3), W))
                assert await until(lambda: len(ap.attitude_targets) == 1)
                m = ap.attitude_targets[0]
                assert (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate) == pytest.approx((0.1, -0.2, -0.3))
                assert m.thrust == pytest.approx(0.39) and m.type_mask == 128

    run(body)


def test_fast_rc_override_frames_match_pymavlink() -> None:
    """The per-tick RC_CHANNELS_OVERRIDE framing is byte-identical to pymavlink's own pack."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(2.0)

    async def body() -> None:
        link = make_link(sink.getsockname()[1])
        async with started(link):
            sink.recv(512)  # the first GCS heartbeat
            mav = link._conn.mav
            for pwm in [(1500, 1600, 1100, 1400, 65535, 920, 1600, 65535), (0,) * 8, (1, 0, 0, 0, 0, 0, 0, 0)]:
                seq = mav.seq
                link._send_rc(pwm)
                ours = sink.recv(512)
                mav.seq = seq
                mav.rc_channels_override_send(1, 1, *pwm)
                assert ours == sink.recv(512)

    try:
        run(body)
    finally:
        sink.close()


def test_fast_attitude_target_frames_match_pymavlink() -> None:
    """The per-tick SET_ATTITUDE_TARGET framing (attitude-target backend) is byte-identical to pymavlink's."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(2.0)

    async def body() -> None:
        link = MavlinkLink(LinkConfig(url=f"udpout:127.0.0.1:{sink.getsockname()[1]}",
                                      backend=CommandBackendKind.ATTITUDE_TARGET))
        await link.start()
        try:
            sink.recv(512)  # the first GCS heartbeat
            mav = link._conn.mav
            for cmd in (RateThrustCommand((0.1, -0.2, 0.3), 9.0), RateThrustCommand((0.0, 0.0, 0.0), 0.0),
                        RateThrustCommand((-1.5, 2.0, -0.01), 40.0)):
                seq = mav.seq
                link.send_command(cmd)
                ours = sink.recv(512)
                att = link.last_attitude_target
                assert att is not None
                t_ms = int.from_bytes(ours[10:14], "little")  # the time_boot_ms the link chose
                mav.seq = seq
                mav.set_attitude_target_send(t_ms, 1, 1, 0b1000_0000, (1.0, 0.0, 0.0, 0.0), *att.rates_frd_rad_s,
                                             att.thrust_01)
                assert ours == sink.recv(512)
        finally:
            await link.stop()

    try:
        run(body)
    finally:
        sink.close()


def test_tcp_reconnects_after_the_vehicle_restarts() -> None:
    port = free_udp_port()  # the same number is free for TCP in practice; a clash fails loudly at bind

    async def body() -> None:
        link = MavlinkLink(LinkConfig(url=f"tcp:127.0.0.1:{port}", link_loss_timeout_s=0.3, ack_timeout_s=0.5))
        await link.start()  # nothing listening yet: retried in the background, no exception
        try:
            assert not link.status().connected
            with FakeAutopilot(port, scheme="tcpin"):
                assert await until(lambda: link.status().connected, timeout=10.0)
                assert (await link.set_mode("ACRO")).result is CommandResult.ACCEPTED
            assert await until(lambda: not link.status().connected, timeout=5.0)
            bad_after_loss = link.status().packets_bad
            await asyncio.sleep(0.3)
            assert link.status().packets_bad - bad_after_loss <= 1  # EOF handled once, no busy loop
            with FakeAutopilot(port, scheme="tcpin"):
                assert await until(lambda: link.status().connected, timeout=10.0)
                assert (await link.set_mode("LAND")).result is CommandResult.ACCEPTED
        finally:
            await link.stop()

    run(body, timeout=40.0)
