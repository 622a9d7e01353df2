"""The ground station's ONE settings model (pydantic-settings), injected, never imported as a global.

Sources, highest priority first: CLI overrides (``--set section.key=value``), environment
(``GS_<SECTION>__<KEY>``, e.g. ``GS_LOOP__RATE_HZ=100``), a TOML file (``--config file.toml`` or
``GS_CONFIG``), then the defaults: the thesis's IRIS+ (spec §Platform figures), the §11.1 gains,
a 35 Hz loop, and a 100 ms mocap timeout.

``load_settings(config_file, overrides)`` builds one validated ``Settings``; ``app.build_runtime``
takes it as an argument.
"""

from __future__ import annotations

import json
import math
import os
from enum import StrEnum
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator, model_validator
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict, TomlConfigSettingsSource

from controllers.gains import GainError, validate_gains
from controllers.trajectory import Geofence
from controllers.types import (
    ArmGeometry,
    ControllerConfig,
    ControllerVariant,
    FixedBar,
    FlightGains,
    OmegaStarMode,
    RobotModel,
)
from groundstation.estimator import EstimatorConfig
from groundstation.link.config import LinkConfig
from groundstation.mocap.config import MocapConfig
from groundstation.security import SecuritySettings


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class ArmSettings(_Frozen):
    """The 1-DOF arm of §9.4 (FLU convention: gamma 0 forward, pi/2 down, pi back)."""

    m_arm_kg: float = Field(0.290, gt=0.0, description="arm mass m_l, kg")
    length_m: float = Field(0.140, gt=0.0, description="joint to gripper tip l, m")
    delta_l_m: float = Field(0.055, gt=0.0, description="joint to arm CoM delta_l, m")
    delta_b_m: float = Field(0.01, ge=0.0, description="joint below the vehicle CoM delta_b, m")


class BarSettings(_Frozen):
    """The fixed test bar of §11.1 [10.2.5]."""

    m_bar_kg: float = Field(0.350, gt=0.0, description="bar mass m'_l, kg")
    length_m: float = Field(0.350, gt=0.0, description="bar length l', m")
    delta_b_m: float = Field(0.01, ge=0.0, description="joint below the vehicle CoM delta_b, m")


class VehicleProfile(_Frozen):
    """The robot the CoM model [10.2.2] describes. Default: the thesis's IRIS+ without arm (§11.1 (a))."""

    name: str = "IRIS+"
    m_vehicle_kg: float = Field(1.442, gt=0.0, description="vehicle with battery m_q, kg")
    arm: ArmSettings | None = Field(None, description="fitted arm (None: no arm)")
    bar: BarSettings | None = Field(None, description="fitted fixed bar (None: no bar)")
    oblivious: bool = Field(False, description="controller ignores arm/bar/load (§11.1 configuration (c))")
    arm_angle_rad: float = Field(math.pi / 2.0, ge=0.0, le=math.pi, description="initial arm angle gamma, rad")

    def carried_mass_kg(self) -> float:
        """m_q plus the fitted arm and bar (no load), kg: what the vehicle flies when it learns its hover throttle."""
        return (self.m_vehicle_kg + (self.arm.m_arm_kg if self.arm is not None else 0.0)
                + (self.bar.m_bar_kg if self.bar is not None else 0.0))

    def robot_model(self, arm_angle_rad: float, m_load_kg: float) -> RobotModel:
        arm = None if self.arm is None else ArmGeometry(self.arm.m_arm_kg, self.arm.length_m, self.arm.delta_l_m,
                                                        self.arm.delta_b_m)
        bar = None if self.bar is None else FixedBar(self.bar.m_bar_kg, self.bar.length_m, self.bar.delta_b_m)
        return RobotModel(self.m_vehicle_kg, arm, bar, arm_angle_rad, m_load_kg, self.oblivious)


class GainSettings(_Frozen):
    """Flight-controller gains (spec §11.1 defaults) and structure; validated by ``controllers.gains``."""

    kb: float = Field(0.5, description="bounded-law gain kb [4.2.26], 1/s")
    ks: float = Field(0.15, description="attitude gain ks [3.2.6]")
    kn: float = Field(4.0, description="attitude gain kn [3.2.6], 1/s")
    ky: float = Field(5.0, description="heading gain ky [6.1.3], 1/s")
    k_i: tuple[float, float, float] = Field((1.5, 1.5, 2.0), description="integral gains k_I [5.1.10]")
    k_tilde: float = Field(0.5, description="saturation height k~ [4.3.1], m/s^2")
    c_tilde: float = Field(1.0, description="saturation width c~ [4.3.1]")
    k1: float = Field(1.0, description="PD variant k1 [3.2.3], 1/s")
    k2: float = Field(1.0, description="PD variant k2 [3.2.3], 1/s")
    delta_max_m_s2: tuple[float, float, float] = Field((3.0, 3.0, 3.0), description="box on delta-hat, m/s^2")
    omega_y_max_rad_s: float = Field(3.0, description="yaw-rate limit |omega_y| (controllers.flight), rad/s")
    variant: ControllerVariant = ControllerVariant.BOUNDED
    integral_enabled: bool = True
    omega_star_mode: OmegaStarMode = OmegaStarMode.ANALYTIC
    heading_enabled: bool = True

    def flight_gains(self) -> FlightGains:
        return FlightGains(kb=self.kb, ks=self.ks, kn=self.kn, ky=self.ky, k_i=self.k_i, k_tilde=self.k_tilde,
                           c_tilde=self.c_tilde, k1=self.k1, k2=self.k2, delta_max_m_s2=self.delta_max_m_s2,
                           omega_y_max_rad_s=self.omega_y_max_rad_s)

    def controller_config(self) -> ControllerConfig:
        return ControllerConfig(self.variant, self.integral_enabled, self.omega_star_mode, self.heading_enabled)

    @model_validator(mode="after")
    def _valid(self) -> GainSettings:
        try:
            validate_gains(self.flight_gains(), self.controller_config())
        except GainError as exc:
            raise ValueError(str(exc)) from exc
        return self


def _json_kind_ok(kind: type, value: Any) -> bool:
    """``value`` is the JSON type ``kind`` asks for: a bool for bool, a number (not a bool, not a string) for
    float, a string or the member for an enum."""
    if kind is bool:
        return isinstance(value, bool)
    if kind is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if isinstance(kind, type) and issubclass(kind, StrEnum):
        return isinstance(value, str)
    return True


class GainRequest(GainSettings):
    """``GainSettings`` as a REST body (``PUT /controller``): strict JSON types, the same fields and checks.

    The settings sources stay lax on purpose (an environment variable is the string ``"true"``), but a
    request must not be coerced: ``0``/``1`` is not a boolean, ``"1.5"`` is not a number (found by
    schemathesis, tests/test_fuzz_api.py). A wrong type is a 422 whose ``loc`` names the field.
    """

    @field_validator("*", mode="before")
    @classmethod
    def _strict_json(cls, value: Any, info: ValidationInfo) -> Any:
        name = info.field_name or "?"
        default = GainSettings.model_fields[name].default
        if isinstance(default, tuple):  # a vector: a JSON array of numbers
            ok = isinstance(value, list | tuple) and all(_json_kind_ok(float, v) for v in value)
            want = "an array of numbers"
        else:
            kind = type(default)
            ok = _json_kind_ok(kind, value)
            want = {bool: "a JSON boolean (true/false)", float: "a JSON number"}.get(kind, "a string")
        if not ok:
            raise ValueError(f"{name} must be {want}, got {value!r}")
        return value


class LoopSettings(_Frozen):
    rate_hz: float = Field(35.0, ge=0.0, le=2000.0, description="tick rate, Hz (thesis 35 Hz); 0: every mocap frame")
    lockstep: bool = Field(False, description="drive the clock from mocap timestamps and ack each frame "
                           "(fake vehicle in lockstep, docs/architecture.md §Lockstep)")
    snapshot_events_max: int = Field(50, ge=1, le=1000)
    realtime_priority: int = Field(0, ge=0, le=99, description="0: normal scheduling; 1-99: SCHED_FIFO priority of "
                                   "the control loop's thread while the runtime runs (Linux, CAP_SYS_NICE; threads "
                                   "and processes it starts stay normal); docs/runtime.md §Real-time priority")
    cpu_latency_us: int | None = Field(None, ge=0, le=100000, description="while the runtime runs, ask Linux (PM QoS, "
                                       "/dev/cpu_dma_latency, root) to keep every CPU out of idle states slower "
                                       "than this to wake, us; 0: no deep idle at all (the real-time setting, as "
                                       "cyclictest does); None: the system's idle policy. docs/runtime.md §The tick")
    spin_us: float = Field(500.0, ge=0.0, le=5000.0, description="periodic loop: the last stretch before each "
                           "deadline is spent spinning on the clock, not sleeping, us (at most 20 % of the period; "
                           "0: sleep to the deadline). A sleeping CPU wakes late: docs/runtime.md §The tick")
    guard_us: float | None = Field(None, ge=0.0, le=20000.0, description="periodic loop: the stretch before each "
                                   "deadline in which the loop serves no mocap, MAVLink or command callback (they wait "
                                   "for the tick to pass), us (at most 30 % of the period, at least spin_us). None: "
                                   "3000 with cpu_latency_us set, else 1500 (a CPU that may halt oversleeps the "
                                   "guard's sleep). A frame handled just before the deadline made that tick late: "
                                   "docs/runtime.md §The tick")
    process: bool = Field(True, description="serve/demo: run the control loop (link, mocap, estimator, supervisor, "
                          "controller, recorder) in a process of its own, so that no REST/websocket/dashboard work "
                          "shares its interpreter (docs/runtime.md §Process); false: a thread of the server's process")
    cpus: tuple[int, ...] = Field((), description="with loop.process: the CPUs the control loop's process runs on "
                                  "(sched_setaffinity; the server's process then keeps off them when others are "
                                  "left); (): no pinning. docs/runtime.md §Process")

    @field_validator("cpus")
    @classmethod
    def _cpus_exist(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        n = os.cpu_count() or 1
        bad = [c for c in v if not 0 <= c < n]
        if bad:
            raise ValueError(f"loop.cpus: no CPU {bad} on this machine (0..{n - 1})")
        if len(set(v)) != len(v):
            raise ValueError("loop.cpus: a CPU is listed twice")
        return tuple(sorted(v))


class GeofenceAction(StrEnum):
    HOLD = "hold"  # hold at the nearest point inside the fence
    LAND = "land"  # land at the nearest point inside the fence


class SafetySettings(_Frozen):
    fence_lower_m: tuple[float, float, float] = Field((-3.0, -3.0, -0.5), description="geofence box min, ENU, m")
    fence_upper_m: tuple[float, float, float] = Field((3.0, 3.0, 3.0), description="geofence box max, ENU, m")
    fence_margin_m: float = Field(0.3, ge=0.0, description="estimate may exceed the box by this before a breach, m")
    geofence_action: GeofenceAction = GeofenceAction.HOLD
    max_tilt_rad: float = Field(1.0, gt=0.0, le=math.pi / 2, description="tilt beyond this while flying = fault, rad")
    mocap_timeout_s: float = Field(0.1, gt=0.0, le=5.0, description="no fresh tracked pose for this long = lost, s")
    mocap_hold_s: float = Field(1.0, ge=0.0, le=10.0, description="after mocap loss: level hold before descent, s")
    blind_descent_m_s: float = Field(0.4, gt=0.0, le=2.0, description="open-loop descent speed without mocap, m/s")
    takeoff_altitude_m: float = Field(1.0, gt=0.0, description="default hover altitude (world z of the CoM), m")
    takeoff_speed_m_s: float = Field(0.5, gt=0.0, le=3.0)
    land_speed_m_s: float = Field(0.3, gt=0.0, le=2.0)
    ground_z_m: float = Field(0.0, description="floor height, ENU z, m")
    touchdown_height_m: float = Field(0.12, gt=0.0, description="CoM within this of its height at arming = down, m")
    touchdown_hold_s: float = Field(0.5, gt=0.0, description="down and still this long = landed, s")
    touchdown_thrust_ratio: float = Field(
        0.85, gt=0.0, lt=1.0,
        description="a touchdown above the take-off height (a table, a platform) needs the commanded thrust below "
                    "this fraction of the hover thrust learned in flight, the vehicle still and its reference more "
                    "than touchdown_height_m below it, for touchdown_hold_s; so does one at the take-off height, "
                    "once a hover thrust was learned")
    touchdown_spool_s: float = Field(
        1.5, gt=0.0, le=10.0,
        description="landing, at the take-off height, still and pressed down: the commanded thrust is capped by a "
                    "ramp from the hover thrust to zero over this time (the motors spool down on the ground instead "
                    "of being cut; a vehicle floating in ground effect settles), s")
    disarm_on_landed: bool = True
    max_speed_m_s: float = Field(2.0, gt=0.0, description="goto/approach speed limit accepted, m/s")

    @model_validator(mode="after")
    def _box(self) -> SafetySettings:
        for i, ax in enumerate("xyz"):
            if not self.fence_lower_m[i] < self.fence_upper_m[i]:
                raise ValueError(f"fence_lower_m[{ax}] must be < fence_upper_m[{ax}]")
        return self

    def geofence(self) -> Geofence:
        return Geofence(self.fence_lower_m, self.fence_upper_m)


class SimSettings(_Frozen):
    """Used by ``groundstation demo`` only: the fake vehicle on loopback."""

    seed: int = 0
    mocap_rate_hz: float = Field(100.0, gt=0.0, le=1000.0)
    mavlink_port: int = Field(14550, ge=1024, le=65535)
    mocap_port: int = Field(5005, ge=1024, le=65535)


class ApiSettings(_Frozen):
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    dashboard_port: int = Field(8080, ge=0, le=65535)
    dashboard_host: str | None = Field(None, description="dashboard bind address (None: host); beyond loopback "
                                       "it needs security.token and is served by the token proxy")
    telemetry_rate_max_hz: float = Field(50.0, gt=0.0, le=500.0)
    security: SecuritySettings = SecuritySettings()  # token, CORS, bind policy (groundstation/security.py)

    def dashboard_bind_host(self) -> str:
        """Where the dashboard listens: ``dashboard_host``, else the REST ``host``."""
        return self.host if self.dashboard_host is None else self.dashboard_host


class Settings(BaseSettings):
    """Everything configurable, validated. Build with ``load_settings``; pass it down, never import it."""

    model_config = SettingsConfigDict(env_prefix="GS_", env_nested_delimiter="__", extra="forbid", frozen=True)

    vehicle: VehicleProfile = VehicleProfile()
    gains: GainSettings = GainSettings()
    link: LinkConfig = LinkConfig()
    mocap: MocapConfig = MocapConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    loop: LoopSettings = LoopSettings()
    safety: SafetySettings = SafetySettings()
    api: ApiSettings = ApiSettings()
    sim: SimSettings = SimSettings()
    data_dir: Path = Field(Path("data"), description="recordings go here")

    @model_validator(mode="before")
    @classmethod
    def _hover_mass_from_vehicle(cls, data: Any) -> Any:
        """``link.thrust.hover_mass_kg`` unset: the vehicle profile's carried mass (m_q + arm or bar), what the
        vehicle learned MOT_THST_HOVER with. Invalid sections are left to the field validation (it names them)."""
        if not isinstance(data, dict):
            return data
        try:
            vehicle = VehicleProfile.model_validate(data.get("vehicle", {}))
            link = LinkConfig.model_validate(data.get("link", {}))
        except ValidationError:
            return data
        if link.thrust.hover_mass_kg is not None:
            return data
        thrust = link.thrust.model_copy(update={"hover_mass_kg": vehicle.carried_mass_kg()})
        return {**data, "link": link.model_copy(update={"thrust": thrust})}


def parse_override(text: str) -> tuple[list[str], Any]:
    """``section.key=value`` -> (["section", "key"], value); the value is JSON if it parses, else a string."""
    if "=" not in text:
        raise ValueError(f"override must look like section.key=value, got {text!r}")
    key, raw = text.split("=", 1)
    path = [k for k in key.strip().split(".") if k]
    if not path:
        raise ValueError(f"empty key in override {text!r}")
    try:
        value: Any = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return path, value


def overrides_to_dict(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        path, value = parse_override(item)
        node = out
        for k in path[:-1]:
            node = node.setdefault(k, {})
            if not isinstance(node, dict):
                raise ValueError(f"override {item!r} conflicts with another override")
        node[path[-1]] = value
    return out


def load_settings(config_file: Path | str | None = None, overrides: dict[str, Any] | None = None) -> Settings:
    """One validated ``Settings`` from defaults < TOML file < environment < ``overrides`` (CLI)."""
    path = config_file if config_file is not None else os.environ.get("GS_CONFIG")
    toml_path = Path(path) if path else None
    if toml_path is not None and not toml_path.is_file():
        raise FileNotFoundError(f"settings file not found: {toml_path}")

    class _Loaded(Settings):
        @classmethod
        def settings_customise_sources(
            cls,
            settings_cls: type[BaseSettings],
            init_settings: PydanticBaseSettingsSource,
            env_settings: PydanticBaseSettingsSource,
            dotenv_settings: PydanticBaseSettingsSource,
            file_secret_settings: PydanticBaseSettingsSource,
        ) -> tuple[PydanticBaseSettingsSource, ...]:
            sources: list[PydanticBaseSettingsSource] = [init_settings, env_settings]
            if toml_path is not None:
                sources.append(TomlConfigSettingsSource(settings_cls, toml_file=toml_path))
            return tuple(sources)

    return _Loaded(**(overrides or {}))


def add_settings_arguments(parser: Any) -> None:
    """``--config FILE`` and repeatable ``--set section.key=value`` on an argparse parser."""
    parser.add_argument("--config", type=Path, default=None, help="TOML settings file (or GS_CONFIG)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override one setting, e.g. --set loop.rate_hz=100 (repeatable; JSON values)")


def settings_from_args(args: Any, extra: dict[str, Any] | None = None) -> Settings:
    """Settings from ``--config``/``--set`` plus ``extra`` (explicit flags such as ``--mavlink``, which win)."""
    over = overrides_to_dict(list(getattr(args, "overrides", []) or []))
    for k, v in (extra or {}).items():
        node = over.get(k)
        if isinstance(v, dict) and isinstance(node, dict):
            node.update(v)
        else:
            over[k] = v
    return load_settings(getattr(args, "config", None), over)
