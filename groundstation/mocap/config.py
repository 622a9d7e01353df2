"""Settings of the mocap source (frozen pydantic models, importable without side effects)."""

from __future__ import annotations

import ipaddress
from enum import StrEnum

from pydantic import BaseModel, ConfigDict, Field, model_validator

SOURCE_ANY = ""
SOURCE_FIRST = "first"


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
    max_lead_s: float = Field(0.05, gt=0.0, le=1.0, description="udp: a frame's capture time may lead the arrival "
                              "clock's prediction (the stream's clock offset) by at most this, s; a frame further "
                              "ahead is dropped (MocapStats.future). Above the network's jitter, below the mocap "
                              "timeout (docs/reliability.md §Threat model)")
    capture_rate_max: float = Field(1.001, ge=1.0, le=1000.0, description="udp: how much faster than this host's "
                                    "clock the capture clock may run (the anchored offset follows it no faster): "
                                    "1.001 for real clocks; a lockstep simulation runs faster than real time")
    source: str = Field(SOURCE_ANY, description="udp: the sender accepted: '' any; 'first' the first sender of a "
                        "valid frame (host and port, until the receiver restarts); 'host' (an IP address, any "
                        "port) or 'host:port' ('[v6]:port'). Others' datagrams are dropped undecoded "
                        "(MocapStats.foreign)")

    @model_validator(mode="after")
    def _unique(self) -> MocapConfig:
        ids = [b.id for b in self.bodies]
        names = [b.name for b in self.bodies]
        if len(set(ids)) != len(ids) or len(set(names)) != len(names):
            raise ValueError(f"body ids and names must be unique, got ids {ids} names {names}")
        return self

    @model_validator(mode="after")
    def _addresses(self) -> MocapConfig:
        if self.kind is MocapKind.UDP:
            check_host_port(self.address, "mocap.address", allow_empty_host=True)
        elif self.kind is MocapKind.QUALISYS:
            check_host_port(self.address, "mocap.address", allow_names=True)
        if self.source not in (SOURCE_ANY, SOURCE_FIRST):
            if self.kind is not MocapKind.UDP:
                raise ValueError(f"mocap.source {self.source!r}: pinning a sender is for kind 'udp' (the others "
                                 "connect to the configured host themselves)")
            parse_source(self.source)
        return self

    def vehicle_body(self) -> BodyConfig | None:
        for b in self.bodies:
            if b.role is BodyRole.VEHICLE:
                return b
        return None


def _split_host_port(address: str) -> tuple[str, str | None]:
    """'host:port', 'host', ':port', '[v6]:port', '[v6]' -> (host, port text or None)."""
    if address.startswith("["):
        end = address.find("]")
        if end < 0:
            raise ValueError(f"{address!r}: unclosed '['")
        rest = address[end + 1:]
        if rest and not rest.startswith(":"):
            raise ValueError(f"{address!r}: expected '[v6]:port'")
        return address[1:end], rest[1:] if rest else None
    if address.count(":") > 1:  # a bare IPv6 address
        return address, None
    host, sep, port = address.rpartition(":")
    return (host, port) if sep else (address, None)


def _check_port(text: str, what: str, address: str) -> int:
    if not text.isdigit() or not 0 <= int(text) <= 65535:
        raise ValueError(f"{what} {address!r}: port {text!r} is not a number 0..65535")
    return int(text)


def check_host_port(address: str, what: str, *, allow_empty_host: bool = False, allow_names: bool = False) -> None:
    """A clear error for an address the receiver cannot use (issue 16: a mocap address of "0" was accepted and the
    mocap silently disappeared): the host an IP address ('localhost' too; with ``allow_names`` any DNS name that
    is not all digits and dots), the port 0..65535."""
    try:
        host, port = _split_host_port(address.strip())
    except ValueError as exc:
        raise ValueError(f"{what} {exc}") from None
    if port is not None:
        _check_port(port, what, address)
    if not host:
        if allow_empty_host and port is not None:
            return  # ':port': every interface
        raise ValueError(f"{what} {address!r}: no host (expected host:port, e.g. '0.0.0.0:5005')")
    if host == "localhost":
        return
    try:
        ipaddress.ip_address(host)
        return
    except ValueError:
        pass
    if allow_names and not all(c.isdigit() or c == "." for c in host) and all(
            c.isalnum() or c in "-." for c in host):
        return
    example = "QTM's host[:port], e.g. '192.168.1.10'" if allow_names else \
        "host:port, e.g. '0.0.0.0:5005' to listen on every interface"
    raise ValueError(f"{what} {address!r}: {host!r} is not an IP address" + (" or a host name" if allow_names else "")
                     + f" (expected {example})")


def parse_source(source: str) -> tuple[str, int | None] | None:
    """``MocapConfig.source`` -> (IP address, port or None for any), None for any sender (``SOURCE_FIRST``: None,
    the receiver pins it itself). ValueError with the reason otherwise."""
    if source in (SOURCE_ANY, SOURCE_FIRST):
        return None
    host, port = _split_host_port(source.strip())
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        raise ValueError(f"mocap.source {source!r}: {host!r} is not an IP address (expected '', 'first', 'host' or "
                         "'host:port')") from None
    return ip.compressed, None if port is None else _check_port(port, "mocap.source", source)
