"""Settings of the MAVLink link and its command backends (frozen pydantic models, no side effects).

The runtime core embeds ``LinkConfig`` in the top-level settings model. Units follow
docs/conventions.md except where ArduPilot's own parameter units are named (deg/s for ACRO rates).
"""

from __future__ import annotations

import math
from enum import StrEnum
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, model_validator

GCS_FAILSAFE_CHECK_S = 0.35  # ArduCopter runs failsafe_gcs_check in its 3.3 Hz loop: up to this late, s
DEFAULT_HOVER_MASS_KG = 1.442  # the thesis's IRIS+ with battery (m_q), for a LinkConfig without a vehicle profile


def split_host_port(address: str) -> tuple[str, int | None]:
    """'host:port' -> (host, port); 'host' -> (host, None). ValueError for an empty host or a bad port."""
    host, sep, port = address.strip().rpartition(":")
    if not sep:
        host, port = port, ""
    host = host.strip("[]")
    if not host:
        raise ValueError(f"peer {address!r}: expected 'host' or 'host:port'")
    if not port:
        return host, None
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"peer {address!r}: the port must be 1..65535")
    return host, int(port)


def exposure(url: str, peer: str | None = None) -> str | None:
    """Where a MAVLink connection string reaches beyond loopback ("udpin bind '0.0.0.0:14550'", ...); None when it
    does not (a loopback bind and peer, or a serial device: a radio is not a network socket, see the threat model)."""
    from groundstation.security import is_loopback

    scheme, sep, rest = url.partition(":")
    if sep and scheme.startswith(("udp", "tcp", "mcast", "ws")):
        host = rest.rpartition(":")[0] if ":" in rest else rest
        if scheme in ("udpbcast", "mcast") or not is_loopback(host):
            role = "bind" if scheme in ("udpin", "udp", "tcpin") else "peer"
            return f"{scheme} {role} {rest!r}"
    if peer is not None and not is_loopback(split_host_port(peer)[0]):
        return f"peer {peer!r}"
    return None


class CommandBackendKind(StrEnum):
    RC_OVERRIDE = "rc_override"  # RC_CHANNELS_OVERRIDE in ACRO (the thesis's way)
    ATTITUDE_TARGET = "attitude_target"  # SET_ATTITUDE_TARGET body rates + thrust (GUIDED_NOGPS / PX4 offboard)


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class ChannelMap(_Frozen):
    """RC channel numbers (1-based) of each input, ArduCopter's default RCMAP plus the servo channels."""

    roll: int = Field(1, ge=1, le=8)
    pitch: int = Field(2, ge=1, le=8)
    throttle: int = Field(3, ge=1, le=8)
    yaw: int = Field(4, ge=1, le=8)
    arm: int = Field(6, ge=1, le=8, description="arm joint servo (RC6 -> AUX1 in the thesis)")
    gripper: int = Field(7, ge=1, le=8, description="gripper servo (RC7 -> AUX2 in the thesis)")

    @model_validator(mode="after")
    def _distinct(self) -> ChannelMap:
        chans = [self.roll, self.pitch, self.throttle, self.yaw, self.arm, self.gripper]
        if len(set(chans)) != len(chans):
            raise ValueError(f"RC channels must be distinct, got {chans}")
        return self


class PwmRange(_Frozen):
    """One stick's RC calibration (RCn_MIN/TRIM/MAX/DZ on the vehicle), microseconds."""

    min_us: int = Field(1100, ge=800, le=2200)
    trim_us: int = Field(1500, ge=800, le=2200)
    max_us: int = Field(1900, ge=800, le=2200)
    deadzone_us: int = Field(20, ge=0, le=200, description="RCn_DZ: compensated so small rates are not lost")

    @model_validator(mode="after")
    def _ordered(self) -> PwmRange:
        if not (self.min_us < self.trim_us - self.deadzone_us and self.trim_us + self.deadzone_us < self.max_us):
            raise ValueError(f"need min < trim-dz and trim+dz < max, got {self.min_us}/{self.trim_us}/{self.max_us} "
                             f"dz {self.deadzone_us}")
        return self


class ThrottlePwm(_Frozen):
    """Throttle RC calibration (RC3_MIN/MAX/DZ); ArduCopter's throttle dead zone sits at the low end."""

    min_us: int = Field(1100, ge=800, le=2200)
    max_us: int = Field(1900, ge=800, le=2200)
    deadzone_us: int = Field(30, ge=0, le=200, description="RC3_DZ (ArduCopter default 30)")

    @model_validator(mode="after")
    def _ordered(self) -> ThrottlePwm:
        if self.min_us + self.deadzone_us >= self.max_us:
            raise ValueError(f"need min + dz < max, got {self.min_us} + {self.deadzone_us} >= {self.max_us}")
        return self


class AcroRates(_Frozen):
    """ArduCopter ACRO stick scaling: full stick = rate; expo shapes the stick curve (ArduPilot units)."""

    rp_rate_deg_s: float = Field(360.0, gt=0.0, le=1080.0, description="ACRO_RP_RATE, deg/s at full stick")
    y_rate_deg_s: float = Field(202.5, gt=0.0, le=1080.0, description="ACRO_Y_RATE, deg/s at full stick")
    rp_expo: float = Field(0.0, ge=-0.5, le=0.95, description="ACRO_RP_EXPO (inverted by the backend)")
    y_expo: float = Field(0.0, ge=-0.5, le=0.95, description="ACRO_Y_EXPO (inverted by the backend)")


class ThrustModel(_Frozen):
    """Total thrust (N) -> normalised thrust demand.

    ArduCopter: thrust demand d in [0, 1] is linear in thrust, the mixer linearises the motors with
    MOT_THST_EXPO; hover is d = MOT_THST_HOVER at weight ``hover_mass_kg * g``. So
    ``d = T * MOT_THST_HOVER / (m_hover g)``. The vehicle learns MOT_THST_HOVER carrying what it carries (the
    arm or the bar), so ``m_hover`` is by default that total mass (a 1.442 kg m_hover on a 1.732 kg robot
    over-drives the take-off by ~20 %). ``linearised_by_vehicle`` False (a vehicle that does not
    linearise, e.g. expo 0 on curved motors) makes the GCS invert ``d = (1-e) u + e u^2`` itself.
    """

    hover_throttle: float = Field(0.39, gt=0.05, lt=0.95, description="MOT_THST_HOVER, thrust demand at hover")
    thrust_expo: float = Field(0.65, ge=-1.0, le=1.0, description="MOT_THST_EXPO")
    hover_mass_kg: float | None = Field(None, gt=0.0, description="mass flown when MOT_THST_HOVER was learned, "
                                        "kg; None: the configured vehicle's, m_q plus its arm or bar (the "
                                        "top-level Settings fill it in; a LinkConfig alone: 1.442, the IRIS+)")
    g_m_s2: float = Field(9.81, gt=0.0)
    linearised_by_vehicle: bool = True
    throttle_min: float = Field(0.0, ge=0.0, le=1.0, description="lowest demand sent while armed")
    throttle_max: float = Field(0.9, ge=0.0, le=1.0, description="highest demand sent")

    def hover_mass(self) -> float:
        """``hover_mass_kg``, or ``DEFAULT_HOVER_MASS_KG`` when unset (no vehicle profile to derive it from)."""
        return DEFAULT_HOVER_MASS_KG if self.hover_mass_kg is None else self.hover_mass_kg

    @model_validator(mode="after")
    def _range(self) -> ThrustModel:
        if self.throttle_min >= self.throttle_max:
            raise ValueError(f"throttle_min {self.throttle_min} must be < throttle_max {self.throttle_max}")
        return self


class ArmServo(_Frozen):
    """Arm joint calibration: piecewise-linear (angle_rad, pwm_us) points, angles increasing.

    Thesis default: 2000 us at 0 rad (forward) down to 920 us at pi (backward).
    """

    points: tuple[tuple[float, int], ...] = ((0.0, 2000), (math.pi, 920))

    @model_validator(mode="after")
    def _monotone(self) -> ArmServo:
        if len(self.points) < 2:
            raise ValueError("need at least two calibration points")
        angles = [a for a, _ in self.points]
        if any(b <= a for a, b in zip(angles, angles[1:], strict=False)):
            raise ValueError(f"calibration angles must increase strictly, got {angles}")
        if angles[0] > 0.0 + 1e-9 or angles[-1] < math.pi - 1e-9:
            raise ValueError(f"calibration must cover [0, pi], got [{angles[0]}, {angles[-1]}]")
        if any(not 800 <= p <= 2200 for _, p in self.points):
            raise ValueError("calibration PWM must be within 800..2200 us")
        return self


class GripperServo(_Frozen):
    open_us: int = Field(1000, ge=800, le=2200)
    closed_us: int = Field(1600, ge=800, le=2200)


class ServoOutputs(_Frozen):
    """The arm joint and the gripper as autopilot servo outputs, for the backend without RC channels
    (``attitude_target``): MAV_CMD_DO_SET_SERVO, which ArduCopter accepts in any mode for an output whose
    SERVOn_FUNCTION is 0 (disabled) or an RC passthrough. The RC backend uses RC6/RC7 (``ChannelMap``) instead."""

    arm: int = Field(6, ge=5, le=16, description="SERVOn output of the arm joint (1-4 are the motors; on a Pixhawk "
                     "AUX1 is SERVO9)")
    gripper: int = Field(7, ge=5, le=16, description="SERVOn output of the gripper")
    min_interval_s: float = Field(0.1, gt=0.0, le=5.0, description="at most one DO_SET_SERVO per output this often: "
                                  "a change sooner waits, and the latest value is sent")
    refresh_s: float = Field(1.0, gt=0.0, le=60.0, description="an unchanged value is re-sent this often (a lost "
                             "COMMAND_LONG is not retried; the ACK is not awaited)")

    @model_validator(mode="after")
    def _distinct(self) -> ServoOutputs:
        if self.arm == self.gripper:
            raise ValueError(f"the arm and the gripper need distinct servo outputs, got {self.arm} for both")
        return self


class LinkConfig(_Frozen):
    """The MAVLink link to the vehicle (issue 4 §MAVLink link)."""

    url: str = Field("udpin:127.0.0.1:14550", description="pymavlink connection string: udpin:/udpout:/tcp:/tcpin:"
                     "host:port, or a serial device '/dev/ttyUSB0,57600'. Beyond loopback (a non-loopback bind such as "
                     "0.0.0.0, or a non-loopback peer) it needs signing_key_file (docs/reliability.md §Threat model)")
    peer: str | None = Field(None, min_length=1, max_length=255, description="UDP: the autopilot's address, "
                             "'host:port' (pinned from the start; udpin sends there at once) or 'host' (the first "
                             "valid autopilot from that host, any port). None: the first valid autopilot's address "
                             "(CRC and signature good, target_system/target_component, an autopilot heartbeat). "
                             "Datagrams from any other sender are dropped and counted (LinkStatus.packets_foreign)")
    repin_after_s: float | None = Field(5.0, gt=0.0, le=600.0, description="UDP, no 'host:port' peer configured: the "
                                        "pinned autopilot sent no valid message for this long -> the next valid "
                                        "autopilot may take the pin (a rebooted vehicle on a new port); None: never")
    vehicle_name: str = Field("vehicle", min_length=1, max_length=64, description="what the vehicle is, in the "
                              "messages while it is awaited, e.g. 'no vehicle heartbeat: waiting for the simulated "
                              "vehicle (udpout:...)' (groundstation demo sets 'simulated vehicle')")
    source_system: int = Field(255, ge=1, le=255)
    source_component: int = Field(190, ge=0, le=255, description="MAV_COMP_ID_MISSIONPLANNER")
    target_system: int = Field(1, ge=1, le=255)
    target_component: int = Field(1, ge=0, le=255)
    backend: CommandBackendKind = CommandBackendKind.RC_OVERRIDE
    flight_mode: str | None = Field(None, min_length=1, max_length=32, pattern=r"^[A-Za-z_][A-Za-z0-9_]*$",
                                    description="ArduCopter mode the arm procedure selects and confirms from the "
                                    "heartbeat before arming; None: the backend's (rc_override -> ACRO, "
                                    "attitude_target -> GUIDED_NOGPS)")
    command_rate_max_hz: float = Field(0.0, ge=0.0, description="0: send every command; >0: drop commands that come "
                                       "sooner than 1/rate after the previous one (slow radios)")
    channels: ChannelMap = ChannelMap()
    roll_pwm: PwmRange = PwmRange()
    pitch_pwm: PwmRange = PwmRange()
    yaw_pwm: PwmRange = PwmRange()
    throttle_pwm: ThrottlePwm = ThrottlePwm()
    rc_rate_error_feedback: bool = Field(False, description="RC backend: carry each rate stick's rounding "
                                         "residue (the demanded minus the flown rate, one microsecond of stick is "
                                         "~0.5 deg/s) into the next command, so the flown rates average to the "
                                         "demanded ones (error-feedback quantisation; docs/simulator.md "
                                         "§Tracking accuracy)")
    rc_calibration_from_vehicle: bool = Field(True, description="use the vehicle's RCn_MIN/MAX/TRIM/DZ for the "
                                              "sticks when read (else the settings, with a warning on mismatch)")
    acro: AcroRates | None = Field(None, description="None: read ACRO_* from the vehicle on connect (defaults "
                                   "until read); set: override the vehicle's values")
    thrust: ThrustModel = ThrustModel()
    thrust_params_from_vehicle: bool = Field(True, description="replace hover_throttle/thrust_expo by the vehicle's "
                                             "MOT_THST_HOVER/MOT_THST_EXPO when read")
    arm_servo: ArmServo = ArmServo()
    gripper: GripperServo = GripperServo()
    servo_outputs: ServoOutputs = ServoOutputs()
    heartbeat_period_s: float = Field(1.0, gt=0.0, le=5.0)
    link_loss_timeout_s: float = Field(
        1.5, gt=0.0, le=10.0, description="no valid autopilot message for this long (or no heartbeat for 3x) = lost")
    ack_timeout_s: float = Field(1.5, gt=0.0, le=30.0, description="COMMAND_ACK wait per attempt")
    command_retries: int = Field(2, ge=0, le=10)
    param_timeout_s: float = Field(3.0, gt=0.0, le=60.0, description="total time to read the preflight params")
    fix_params: bool = Field(False, description="opt-in: PARAM_SET the preflight fixes (ACRO_TRAINER=0, ...)")
    rc_override_time_s: float = Field(1.0, gt=0.0, le=1.0, description="RC_OVERRIDE_TIME the preflight requires at "
                                      "most (and sets when fixing), s: a dead station's last sticks are flown that "
                                      "long (with a receiver: then its throttle-low sticks)")
    gcs_failsafe_timeout_s: float = Field(0.3, gt=0.0, le=5.0, description="FS_GCS_TIMEOUT the preflight requires "
                                          "at most (and sets when fixing), s (0.3: ArduCopter SITL lands 0.36-0.57 "
                                          "s after a station death, 0.76-0.77 s with 0.5); with the RC backend it "
                                          "must end before RC_OVERRIDE_TIME (ArduCopter checks it at 3 Hz): its "
                                          "LAND then clears the overrides before a receiver's low throttle could "
                                          "take over (docs/reliability.md §Station death)")
    rc_failsafe_timeout_s: float = Field(0.2, ge=0.1, le=1.0, description="RC_FS_TIMEOUT the preflight requires at "
                                         "most with the RC backend (and sets when fixing), s: without a receiver the "
                                         "station's overrides are ArduCopter's only RC input, so a dead station's "
                                         "last sticks are flown that long before the radio failsafe lands the "
                                         "vehicle (ArduCopter's default, 1 s: 0.26 m/s picked up in SITL; 0.2 s: "
                                         "0.01-0.03 m/s). ArduCopter's minimum is 0.1 s (docs/reliability.md "
                                         "§Station death)")
    station_failsafe_required: bool = Field(True, description="preflight: require the vehicle's failsafes that "
                                            "land it when the station dies (FS_GCS_*, FS_OPTIONS, FS_THR_ENABLE, "
                                            "docs/reliability.md §Station death); False only for the lockstep fake "
                                            "vehicle, whose clock stops with the station")
    statustext_max: int = Field(50, ge=1, le=1000)
    signing_key_file: Path | None = Field(None, description="MAVLink 2 signing: file with the 32-byte key as 64 hex "
                                          "characters (groundstation/link/signing.py); None: unsigned")

    @model_validator(mode="after")
    def _signed_beyond_loopback(self) -> LinkConfig:
        """MAVLink beyond loopback needs signing, as REST beyond loopback needs a token (groundstation/security.py):
        anyone on the network could otherwise forge the autopilot (a disarmed heartbeat, a text) or command it."""
        where = exposure(self.url, self.peer)
        if where is not None and self.signing_key_file is None:
            raise ValueError(
                f"refusing MAVLink on {where}: beyond loopback anyone on the network could forge the autopilot's "
                "messages or fly the vehicle. Set link.signing_key_file (a 32-byte key as 64 hex characters, mode "
                "0600; the same key on the vehicle: groundstation/link/signing.py), or use a loopback address "
                "(udpin:127.0.0.1:14550) or a serial device.")
        if self.peer is not None:
            split_host_port(self.peer)  # a ValueError names the problem
        return self

    @model_validator(mode="after")
    def _failsafe_order(self) -> LinkConfig:
        if self.backend is CommandBackendKind.RC_OVERRIDE and not (
                self.gcs_failsafe_timeout_s + GCS_FAILSAFE_CHECK_S <= self.rc_override_time_s + 1e-9):
            raise ValueError(f"gcs_failsafe_timeout_s {self.gcs_failsafe_timeout_s:g} + {GCS_FAILSAFE_CHECK_S:g} s "
                             f"(ArduCopter's 3 Hz check) must not exceed rc_override_time_s "
                             f"{self.rc_override_time_s:g}: the overrides would time out before the GCS failsafe")
        return self

    def required_mode(self) -> str:
        """The flight mode the command backend needs (thesis: ACRO, throttle low, arm, take off)."""
        if self.flight_mode is not None:
            return self.flight_mode.upper()
        return "ACRO" if self.backend is CommandBackendKind.RC_OVERRIDE else "GUIDED_NOGPS"
