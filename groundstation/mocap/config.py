"""Settings of the mocap source (frozen pydantic models, importable without side effects)."""

from __future__ import annotations

from enum import StrEnum

from pydantic import BaseModel, ConfigDict, Field, model_validator


class MocapKind(StrEnum):
    UDP = "udp"  # the project's MCP1 datagrams (fake vehicle, bridges)
    QUALISYS = "qualisys"  # QTM real-time protocol through qtm-rt
    MOTIONCAPTURE = "motioncapture"  # Vicon / OptiTrack / VRPN / ... through libmotioncapture


class BodyRole(StrEnum):
    VEHICLE = "vehicle"
    LOAD = "load"
    TARGET = "target"


class UpAxis(StrEnum):
    """The mocap system's vertical axis. The receiver converts to ENU/FLU (z up)."""

    Z = "z"  # Qualisys, Vicon default: x, y horizontal, z up; taken as ENU directly
    Y = "y"  # OptiTrack/Motive default (y up, z toward the viewer): (x, y, z) -> (x, -z, y)


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class BodyConfig(_Frozen):
    id: int = Field(ge=0, le=65535, description="body id in MocapPose (MCP1 body_id; for Qualisys/motioncapture "
                    "the id this name is given)")
    name: str = Field(min_length=1, max_length=64, description="name in the mocap system")
    role: BodyRole = BodyRole.VEHICLE


class MocapConfig(_Frozen):
    kind: MocapKind = MocapKind.UDP
    address: str = Field("0.0.0.0:5005", description="udp: bind host:port; qualisys: QTM host[:port]; "
                         "motioncapture: '<type>:<host>' e.g. 'vicon:192.168.1.2', 'optitrack:10.0.0.5', "
                         "'vrpn:localhost'")
    bodies: tuple[BodyConfig, ...] = (BodyConfig(id=1, name="vehicle", role=BodyRole.VEHICLE),)
    stale_timeout_s: float = Field(0.1, gt=0.0, le=10.0, description="no new frame for this long = stale")
    up_axis: UpAxis = UpAxis.Z
    clocks_comparable: bool = Field(False, description="capture time is on this host's monotonic clock (or synced): "
                                    "report absolute latency; else only the latency above the best seen")

    @model_validator(mode="after")
    def _unique(self) -> MocapConfig:
        ids = [b.id for b in self.bodies]
        names = [b.name for b in self.bodies]
        if len(set(ids)) != len(ids) or len(set(names)) != len(names):
            raise ValueError(f"body ids and names must be unique, got ids {ids} names {names}")
        return self

    def vehicle_body(self) -> BodyConfig | None:
        for b in self.bodies:
            if b.role is BodyRole.VEHICLE:
                return b
        return None
