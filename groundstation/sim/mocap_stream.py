"""The fake vehicle's mocap system: samples body poses and encodes MCP1 frames (docs/simulator.md §Mocap).

``MocapStreamer`` is the vehicle's side of the mocap link. It does no timing of its own: the vehicle
loop (``groundstation.sim.vehicle``) calls ``capture`` at each capture time ``t_k`` and sends the
returned datagram ``latency_s`` later. Noise and dropouts come from one seeded generator, so a run
is reproducible for a seed. Encoding is ``groundstation.mocap.wire.encode`` (the one codec).
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from controllers._fastinit import fast_init  # a dataclass utility (no controller math)
from controllers.geometry import qmul, unit_quat
from groundstation.mocap import wire
from groundstation.sim.interface import BodyPose

MAX_RATE_HZ = 500.0
_CRC = struct.Struct("<I")  # MCP1 trailer: zlib.crc32 of the preceding bytes
_HEADER = struct.Struct(wire.HEADER_FORMAT)
_BODY = struct.Struct(wire.BODY_FORMAT)
_MAGIC, _VERSION, _TRACKED = wire.MAGIC, wire.VERSION, wire.FLAG_TRACKED
_HEADER_BODY = struct.Struct(wire.HEADER_FORMAT + wire.BODY_FORMAT.lstrip("<"))  # the header and the first body
if _HEADER_BODY.size != _HEADER.size + _BODY.size or not wire.HEADER_FORMAT.startswith("<"):
    raise RuntimeError("MCP1 layouts: the header and a body no longer concatenate")


@dataclass(frozen=True, slots=True)
class MocapStreamConfig:
    """Mocap stream settings. Rates in Hz, times in seconds, noise as 1-sigma."""

    rate_hz: float = 100.0  # capture rate, 1..500 Hz
    latency_s: float = 0.0  # capture -> datagram sent (rounded to the physics step)
    pos_noise_m: float = 0.0  # Gaussian, per axis, world ENU
    rot_noise_rad: float = 0.0  # Gaussian small rotation (per axis of a rotation vector, body frame)
    frame_drop_prob: float = 0.0  # a whole datagram is lost
    body_drop_prob: float = 0.0  # a body is reported untracked in a frame (occlusion)
    target: tuple[str, int] = ("127.0.0.1", 5005)  # the ground station's default mocap port  # where the datagrams go

    def __post_init__(self) -> None:
        if not (1.0 <= self.rate_hz <= MAX_RATE_HZ):
            raise ValueError(f"mocap rate_hz {self.rate_hz!r} outside [1, {MAX_RATE_HZ:g}]")
        for name in ("latency_s", "pos_noise_m", "rot_noise_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"mocap {name} must be finite and >= 0, got {v!r}")
        for name in ("frame_drop_prob", "body_drop_prob"):
            v = getattr(self, name)
            if not (0.0 <= v < 1.0):
                raise ValueError(f"mocap {name} must be in [0, 1), got {v!r}")
        if not 0 < self.target[1] < 65536:
            raise ValueError(f"mocap target port {self.target[1]!r} invalid")


@fast_init
@dataclass(frozen=True, slots=True)
class CapturedFrame:
    """One captured frame: ``payload`` is None when the datagram is dropped."""

    frame: int
    t_capture_us: int
    payload: bytes | None


class MocapStreamer:
    """Turns ``BodyPose``s at a capture time into MCP1 datagrams with noise and dropouts."""

    def __init__(self, config: MocapStreamConfig, seed: int = 0) -> None:
        self.config = config
        self._rng = np.random.default_rng([seed, 0x4D435031])  # own stream, independent of physics
        self._frame = 0
        self.frames_captured = 0
        self.frames_dropped = 0
        self._names: dict[str, bytes] = {}  # UTF-8 of the body names seen (at most 16 bytes each)
        self._split_rest: tuple[BodyPose, ...] | None = None  # capture_split: the other bodies last packed
        self._split_tail = b""  # ... and their bytes
        self._split_cfg: MocapStreamConfig | None = None  # ... under this config (no noise, no dropouts)
        self._exact_cfg: MocapStreamConfig | None = None  # capture_encoded: the last config found exact

    def capture(self, t_capture_s: float, bodies: Sequence[BodyPose]) -> CapturedFrame:
        cfg = self.config
        self._frame += 1
        self.frames_captured += 1
        t_us = int(round(t_capture_s * 1e6))
        if _exact(cfg):  # checked each frame: the config may be swapped during a run
            return CapturedFrame(self._frame, t_us, self._encode_exact(t_us, bodies))
        dropped = cfg.frame_drop_prob > 0.0 and self._rng.random() < cfg.frame_drop_prob
        out = []
        for b in bodies:
            tracked = not (cfg.body_drop_prob > 0.0 and self._rng.random() < cfg.body_drop_prob)
            p, q = b.p_enu_m, b.q_wxyz
            if cfg.pos_noise_m > 0.0:
                n = self._rng.normal(0.0, cfg.pos_noise_m, 3)
                p = (p[0] + float(n[0]), p[1] + float(n[1]), p[2] + float(n[2]))
            if cfg.rot_noise_rad > 0.0:
                q = _perturb(q, self._rng.normal(0.0, cfg.rot_noise_rad, 3))
            out.append(wire.WireBody(b.body_id, b.name, tracked, p, unit_quat(q)))
        if dropped:
            self.frames_dropped += 1
            return CapturedFrame(self._frame, t_us, None)
        return CapturedFrame(self._frame, t_us, wire.encode(wire.WireFrame(self._frame, t_us, tuple(out))))

    def capture_split(self, t_capture_s: float, body_id: int, name: str, p_enu_m: tuple[float, float, float],
                      q_wxyz: tuple[float, float, float, float], rest: tuple[BodyPose, ...]) -> CapturedFrame:
        """``capture(t_capture_s, [BodyPose(body_id, name, p_enu_m, q_wxyz), *rest])``: the same frame, the same
        bytes (``QuadArmPhysics.mocap_split`` gives the arguments). Without noise and dropouts the header and the
        first body are packed by one struct, and ``rest``, when it is the tuple of the previous call (immutable
        poses: the fixed targets), reuses its packed bytes; anything else goes through ``capture``."""
        name_b = self._names.get(name)
        if self.config is not self._split_cfg or name_b is None or rest is not self._split_rest:
            if not self._split_setup(name, rest):  # noise or dropouts, too many bodies, a name too long
                return self.capture(t_capture_s, [BodyPose(body_id, name, p_enu_m, q_wxyz), *rest])
            name_b = self._names[name]
        self._frame += 1
        self.frames_captured += 1
        t_us = int(round(t_capture_s * 1e6))
        u0, u1, u2, u3 = unit_quat(q_wxyz)
        head = _HEADER_BODY.pack(_MAGIC, _VERSION, len(rest) + 1, 0, self._frame & 0xFFFFFFFF, t_us, 0, body_id,
                                 _TRACKED, name_b, p_enu_m[0], p_enu_m[1], p_enu_m[2], u0, u1, u2, u3, 0)
        tail = self._split_tail
        return CapturedFrame(self._frame, t_us,
                             b"".join((head, tail, _CRC.pack(zlib.crc32(tail, zlib.crc32(head))))))

    def capture_encoded(self, t_capture_s: float, encode: Callable[[int, int], bytes | None]) -> CapturedFrame | None:
        """``capture_split``'s frame with its datagram from ``encode(frame, t_us)`` (``QuadArmPhysics.mocap_frame``:
        the same bytes, compiled) when the stream is exact (no noise, no dropouts); None, with nothing counted, where
        it is not or ``encode`` declines (None): the caller then runs ``capture_split``."""
        cfg = self.config
        if cfg is not self._exact_cfg:
            if not _exact(cfg):
                return None
            self._exact_cfg = cfg  # frozen: exact as long as the streamer keeps this config
        t_us = int(round(t_capture_s * 1e6))
        payload = encode(self._frame + 1, t_us)
        if payload is None:
            return None
        self._frame += 1
        self.frames_captured += 1
        return CapturedFrame(self._frame, t_us, payload)

    def _split_setup(self, name: str, rest: tuple[BodyPose, ...]) -> bool:
        """capture_split's packed ``rest`` and first name, when its one-struct path applies (else False)."""
        if not _exact(self.config) or len(rest) + 1 > wire.MAX_BODIES:
            return False
        names = self._names
        segs = []
        for b in (None, *rest):
            nm = name if b is None else b.name
            nb = names.get(nm)
            if nb is None:
                nb = nm.encode("utf-8")
                if len(nb) > 16:
                    return False  # capture raises wire's WireError
                names[nm] = nb
            if b is not None:
                p = b.p_enu_m
                segs.append(_BODY.pack(b.body_id, wire.FLAG_TRACKED, nb, p[0], p[1], p[2], *unit_quat(b.q_wxyz), 0))
        self._split_rest = rest
        self._split_tail = b"".join(segs)
        self._split_cfg = self.config  # exact (frozen): the fast path holds while the streamer keeps this config
        return True

    def _encode_exact(self, t_us: int, bodies: Sequence[BodyPose]) -> bytes:
        """The frame with every body tracked at its true pose (``wire.encode``, the one codec)."""
        return wire.encode(wire.WireFrame(self._frame, t_us, tuple(
            wire.WireBody(b.body_id, b.name, True, b.p_enu_m, unit_quat(b.q_wxyz)) for b in bodies)))


def _exact(cfg: MocapStreamConfig) -> bool:
    """No noise and no dropouts: every body tracked with its true pose."""
    return cfg.frame_drop_prob == 0.0 and cfg.body_drop_prob == 0.0 and cfg.pos_noise_m == 0.0 \
        and cfg.rot_noise_rad == 0.0


def _perturb(q: tuple[float, float, float, float], rv: np.ndarray) -> tuple[float, float, float, float]:
    """q ⊗ exp(rv/2): a small body-frame rotation error."""
    ang = float(np.linalg.norm(rv))
    if ang < 1e-15:
        return q
    s = math.sin(ang / 2) / ang
    return qmul(q, (math.cos(ang / 2), float(rv[0]) * s, float(rv[1]) * s, float(rv[2]) * s))
