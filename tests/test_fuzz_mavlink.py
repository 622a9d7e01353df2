"""Fuzzing the MAVLink-facing handlers with hypothesis: the fake vehicle's ``ArduCopterSim.handle`` and the
ground station's ``MavlinkLink`` message handling (``_handle``, what its socket reader calls).

Messages are built with every field drawn over its whole wire range (NaN/inf floats, any integer, any
bytes in strings), packed and parsed back like a datagram from the network, from a random system id
(the GCS 255, the vehicle 1, anyone). Each handler must never raise; the autopilot's outputs to the
physics stay finite and in range; the link's status stays consistent. Raw byte garbage goes through the
parser both sides use.
"""

from __future__ import annotations

import math
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav2

from groundstation.link.config import LinkConfig
from groundstation.link.mavlink import MavlinkLink
from groundstation.sim.autopilot import ArduCopterSim
from groundstation.sim.interface import PhysicsState

FUZZ = settings(max_examples=120, deadline=None, suppress_health_check=list(HealthCheck))

TO_VEHICLE = ["HEARTBEAT", "RC_CHANNELS_OVERRIDE", "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_REQUEST_LIST",
              "PARAM_REQUEST_READ", "PARAM_SET", "SET_ATTITUDE_TARGET", "TIMESYNC", "REQUEST_DATA_STREAM"]
TO_GCS = ["HEARTBEAT", "COMMAND_ACK", "STATUSTEXT", "PARAM_VALUE", "SYS_STATUS", "ATTITUDE", "BATTERY_STATUS",
          "RC_CHANNELS", "SERVO_OUTPUT_RAW", "TIMESYNC", "AUTOPILOT_VERSION"]
_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-2**15, 2**15 - 1), "uint16_t": (0, 2**16 - 1),
               "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
               "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255)}
# commands the autopilot acts on, so that random COMMAND_LONGs often hit a real handler
_COMMANDS = [400, 176, 183, 511, 512, 520, 21, 246, 11, 66, 0]


def _value(draw: st.DrawFn, ftype: str, n: int, name: str) -> Any:
    if ftype == "char":
        return draw(st.binary(max_size=n))
    if ftype in ("float", "double"):
        one = st.floats(allow_nan=True, allow_infinity=True, width=32 if ftype == "float" else 64)
        return [draw(one) for _ in range(n)] if n else draw(one)
    lo, hi = _INT_RANGES[ftype]
    one_i = st.integers(lo, hi)
    if name == "command":
        one_i = st.one_of(st.sampled_from(_COMMANDS), one_i)
    if name in ("target_system", "target_component"):
        one_i = st.sampled_from([0, 1, 255, lo, hi])
    if n:
        return [draw(one_i) for _ in range(n)]
    return draw(one_i)


@st.composite
def received(draw: st.DrawFn, names: list[str]) -> Any:
    """One message as the receiver decodes it (packed by a random sender, parsed back)."""
    name = draw(st.sampled_from(names))
    cls = mav2.mavlink_map[getattr(mav2, f"MAVLINK_MSG_ID_{name}")]
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))  # wire order
    args = [_value(draw, ftype, lengths[fname], fname)
            for fname, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True)]
    src = draw(st.sampled_from([255, 1, 0, 42]))
    enc = mav2.MAVLink(None, srcSystem=src, srcComponent=draw(st.sampled_from([1, 190, 0])))
    data = cls(*args).pack(enc)
    parser = mav2.MAVLink(None, srcSystem=0, srcComponent=0)
    parser.robust_parsing = True
    msgs = parser.parse_buffer(data) or []
    return msgs[0] if msgs else None


def _state(t: float, airborne: bool) -> PhysicsState:
    return PhysicsState(t_s=t, p_enu_m=(0.0, 0.0, 1.0 if airborne else 0.05), v_enu_m_s=(0.0, 0.0, 0.0),
                        q_wxyz=(1.0, 0.0, 0.0, 0.0), gyro_frd_rad_s=(0.0, 0.0, 0.0), arm_angle_rad=1.57,
                        gripper_closed=False, grasped_load=None, on_ground=not airborne,
                        motor_thrust_N=(3.5, 3.5, 3.5, 3.5), battery_v=12.4, battery_remaining_01=0.9, crashed=False)


def _check_outputs(ap: ArduCopterSim) -> None:
    f = ap.flight
    assert all(math.isfinite(x) for x in f.rate_sp_frd_rad_s), f
    assert math.isfinite(f.throttle_01) and 0.0 <= f.throttle_01 <= 1.0, f
    # RC6/RC7 passthrough is constrained to SERVOn_MIN/MAX (tests/test_sim_fast_paths.py); DO_SET_SERVO is not,
    # so here only that the outputs are integers a servo model can take
    assert isinstance(ap.servo.arm_pwm_us, int) and isinstance(ap.servo.gripper_pwm_us, int), ap.servo


@FUZZ
@given(st.lists(received(TO_VEHICLE), min_size=1, max_size=15), st.booleans(), st.booleans())
def test_autopilot_handle_any_message(msgs: list[Any], airborne: bool, armed_first: bool) -> None:
    ap = ArduCopterSim(gcs_timesync_is_ack=False)
    t = 0.0
    ap.update(_state(t, airborne))
    if armed_first:
        ap.arm(force=True)
    for m in msgs:
        if m is None:
            continue
        ap.handle(m)
        t += 0.005
        ap.update(_state(t, airborne))
        _check_outputs(ap)
        for pkt in ap.drain():  # what it sends back is valid MAVLink
            back = mav2.MAVLink(None).parse_buffer(pkt)
            assert back and back[0].get_type() != "BAD_DATA"


@FUZZ
@given(st.lists(received(TO_GCS), min_size=1, max_size=25))
def test_link_handles_any_message(msgs: list[Any]) -> None:
    link = MavlinkLink(LinkConfig(url="udpout:127.0.0.1:9"))
    for m in msgs:
        if m is None:
            continue
        # _dispatch, not _handle: _handle would catch (and count) an exception; none may happen at all
        link._dispatch(m)  # noqa: SLF001  (what the socket reader calls for each decoded message)
        st_ = link.status()
        assert isinstance(st_.connected, bool) and isinstance(st_.armed, bool)
        assert st_.mode and isinstance(st_.mode, str)
        assert math.isnan(st_.battery_v) or math.isfinite(st_.battery_v)
    assert link.messages_received <= len(msgs)


@FUZZ
@given(st.binary(max_size=2000))
def test_parser_on_garbage_bytes(data: bytes) -> None:
    """The pymavlink parser both sides use (robust mode) turns any bytes into messages or BAD_DATA."""
    parser = mav2.MAVLink(None, srcSystem=0, srcComponent=0)
    parser.robust_parsing = True
    msgs = parser.parse_buffer(data) or []
    link = MavlinkLink(LinkConfig(url="udpout:127.0.0.1:9"))
    ap = ArduCopterSim()
    for m in msgs:
        link._handle(m)  # noqa: SLF001
        if m.get_type() != "BAD_DATA":
            ap.handle(m)
    ap.update(_state(0.01, False))
    _check_outputs(ap)
