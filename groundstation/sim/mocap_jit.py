"""The lockstep frame's MCP1 datagram in one compiled call: the vehicle's mocap pose read from MjData, packed, CRC'd.

Per 100 Hz frame the fake vehicle's mocap costs ~375 CPython bytecodes (``QuadArmPhysics.mocap_split``: the free
joint's pose through the rigid body's origin and axes; ``MocapStreamer.capture_split``: the quaternion normalised,
the header and the vehicle's body packed, the CRC). When the other bodies are only the fixed targets (no bar, no
loads) and the stream is exact (no noise, no dropouts), everything in the datagram but the frame number, the
capture time and the vehicle's pose is the same every frame. ``Mcp1VehicleFrame`` keeps that datagram in a buffer
and ``_encode`` (numba ``njit``) rewrites the variable parts from ``qpos`` in place: the pose by the functions
``mocap_split`` and ``capture_split`` call (``equations.rigid_body_pose``, ``geometry.unit_quat``: one source,
compiled in here), the doubles' bytes as ``struct`` packs them (little-endian IEEE 754), and the CRC by zlib's own
C ``crc32`` (the function ``zlib.crc32`` calls), bound as an external function. ``tests/test_sim_mocap_jit.py``
compares its datagrams with ``capture_split``'s byte for byte on random poses, rigid-body definitions and target
sets (the byte layout is the kernel's own: the offsets below, checked against wire's formats at import).

The kernel takes one int64 vector (``I_*``: the buffer's, the constants' and qpos's addresses) and two integers:
numba unboxes each array argument at every call. Unavailable (no numba, ``GS_SIM_NO_JIT`` set, no libz to bind):
``MOCAP_JIT_AVAILABLE`` is False and the vehicle keeps ``capture_split``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import struct
import sys
import zlib
from typing import Any

import numpy as np

from controllers.geometry import unit_quat
from controllers.jit import njit
from groundstation.mocap import wire
from groundstation.sim.equations import rigid_body_pose
from groundstation.sim.interface import BodyPose, Quat, Vec3
from groundstation.sim.jit_ptr import _numba, jit_available

_HEADER = struct.Struct(wire.HEADER_FORMAT)
# byte offsets in the datagram of what changes from frame to frame (wire's header, then the first body)
FRAME_AT = 8  # uint32 frame number
T_US_AT = 12  # uint64 capture time, us
POSE_AT = _HEADER.size + 20  # the vehicle body's p (3 doubles), q (4 doubles), after id, flags, name: byte 44
if (wire.HEADER_FORMAT, wire.BODY_FORMAT) != ("<4sBBHIQI", "<HH16s3d4dI"):  # magic..frame, t_us; id, flags, name
    raise RuntimeError("MCP1 layouts changed: mocap_jit's offsets no longer hold")
# the int64 vector: the datagram buffer (address, length), the constants (origin xyz, axes wxyz, 7 doubles),
# a 7-double scratch for the pose, qpos's address and the free joint's qpos index
I_BUF, I_LEN, I_CONST, I_POSE, I_QPOS, I_VQ = 0, 1, 2, 3, 4, 5
N_I = 6


if zlib.crc32(b"123456789") != 0xCBF43926:  # pragma: no cover - the standard check value
    raise RuntimeError("zlib.crc32 is not the CRC-32 of MCP1")


def _zlib_crc32() -> Any:
    """zlib's own ``crc32(crc, buf, len)`` (the C function ``zlib.crc32`` calls: CPython's zlib module links the
    same libz) as a numba external function; None where libz cannot be found or bound."""
    path = ctypes.util.find_library("z")
    if path is None:
        return None
    try:
        import llvmlite.binding as llvm
        from numba import types

        llvm.load_library_permanently(path)
        # uLong crc32(uLong crc, const Bytef *buf, uInt len): LP64 (uLong 64-bit), the pointer as intp
        return types.ExternalFunction("crc32", types.uint64(types.uint64, types.intp, types.uint32))
    except Exception:  # pragma: no cover - a platform where the symbol cannot be bound: Python encoder only
        return None


_crc32_c = _zlib_crc32() if (jit_available() and sys.byteorder == "little" and ctypes.sizeof(ctypes.c_ulong) == 8) \
    else None
MOCAP_JIT_AVAILABLE = _crc32_c is not None  # the kernel writes the doubles' own bytes (little-endian)

if MOCAP_JIT_AVAILABLE:
    from groundstation.sim.jit_ptr import f64_ptr, u8_ptr

    zlib_crc32: Any = _crc32_c

    @njit
    def _encode(iv: np.ndarray, frame_u32: int, t_us: int) -> None:
        """The datagram's frame number, capture time, vehicle pose and CRC, rewritten in the buffer from qpos."""
        buf = _numba.carray(u8_ptr(iv[I_BUF]), (iv[I_LEN],))
        k = _numba.carray(f64_ptr(iv[I_CONST]), (7,))
        pose = _numba.carray(f64_ptr(iv[I_POSE]), (7,))
        qp = _numba.carray(f64_ptr(iv[I_QPOS]), (iv[I_VQ] + 7,))
        vq = iv[I_VQ]
        # QuadArmPhysics.mocap_split's pose and MocapStreamer.capture_split's unit quaternion: the same functions
        p, q = rigid_body_pose((qp[vq], qp[vq + 1], qp[vq + 2]), (qp[vq + 3], qp[vq + 4], qp[vq + 5], qp[vq + 6]),
                               (k[0], k[1], k[2]), (k[3], k[4], k[5], k[6]))
        u = unit_quat(q)
        pose[0], pose[1], pose[2] = p
        pose[3], pose[4], pose[5], pose[6] = u
        pb = pose.view(np.uint8)  # the doubles' little-endian bytes, as struct's "<d"
        for i in range(56):
            buf[POSE_AT + i] = pb[i]
        for i in range(4):
            buf[FRAME_AT + i] = (frame_u32 >> (8 * i)) & 0xFF
        for i in range(8):
            buf[T_US_AT + i] = (t_us >> (8 * i)) & 0xFF
        m = iv[I_LEN] - 4
        crc = zlib_crc32(0, iv[I_BUF], m)  # zlib.crc32 of the bytes before the trailer: zlib's C function itself
        for i in range(4):
            buf[m + i] = (crc >> (8 * i)) & 0xFF

    from controllers import geometry
    from groundstation.sim import equations, jit_ptr

    # the kernel inlines jit_ptr's intrinsics and equations' and geometry's functions, which numba's disk cache does
    # not track
    jit_ptr.flush_if_callees_changed((_encode,), (jit_ptr, equations, geometry), "mocap_jit.callees.sha256")
else:
    _encode = None


class Mcp1VehicleFrame:
    """The exact MCP1 datagram of one body set: the vehicle (``body_id``, ``name``) first, then ``rest`` (fixed poses).

    ``encode(frame, t_us)`` returns the datagram ``MocapStreamer.capture_split`` makes for frame number ``frame``
    at ``t_us`` from the vehicle pose in the qpos bound by ``bind`` (the free joint at ``vq``; the rigid body's
    ``origin_body_m`` and ``axes_q_wxyz`` as ``QuadArmPhysics.mocap_split`` applies them). The caller keeps the
    qpos buffer alive while bound (rebinds after a new MjData) and checks that the body set is still this one.
    """

    __slots__ = ("rest", "origin_body_m", "axes_q_wxyz", "_buf", "_k", "_pose", "_iv", "_mv", "_bound")

    def __init__(self, body_id: int, name: str, rest: tuple[BodyPose, ...], origin_body_m: Vec3,
                 axes_q_wxyz: Quat) -> None:
        """Raises wire's ``WireError`` where ``capture`` would (too many bodies, a name over 16 bytes)."""
        if _encode is None:
            raise RuntimeError("mocap_jit: numba unavailable (or GS_SIM_NO_JIT set)")
        # the datagram by the one codec (capture's normalised quaternions); the kernel rewrites the variable parts
        template = wire.encode(wire.WireFrame(0, 0, (
            wire.WireBody(body_id, name, True, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),
            *(wire.WireBody(b.body_id, b.name, True, b.p_enu_m, unit_quat(b.q_wxyz)) for b in rest))))
        self.rest = rest
        self.origin_body_m = origin_body_m
        self.axes_q_wxyz = axes_q_wxyz
        self._buf = np.frombuffer(bytearray(template), dtype=np.uint8)
        self._k = np.array([*origin_body_m, *axes_q_wxyz], dtype=np.float64)
        self._pose = np.zeros(7)
        self._iv = np.zeros(N_I, dtype=np.int64)
        self._iv[I_BUF], self._iv[I_LEN] = self._buf.ctypes.data, self._buf.shape[0]
        self._iv[I_CONST], self._iv[I_POSE] = self._k.ctypes.data, self._pose.ctypes.data
        self._mv = self._buf.data
        self._bound: np.ndarray | None = None

    def bind(self, qpos: np.ndarray, vq: int) -> None:
        """Read the vehicle's free joint at ``qpos[vq:vq + 7]`` (a contiguous float64 vector, kept alive here)."""
        if qpos.dtype != np.float64 or qpos.ndim != 1 or not qpos.flags.c_contiguous or not 0 <= vq <= qpos.size - 7:
            raise ValueError("Mcp1VehicleFrame.bind: qpos must be a contiguous float64 vector holding the free joint")
        self._iv[I_QPOS], self._iv[I_VQ] = qpos.ctypes.data, vq
        self._bound = qpos

    def encode(self, frame: int, t_us: int) -> bytes:
        """The datagram of frame number ``frame`` (low 32 bits on the wire) captured at ``t_us`` (0 <= t_us < 2**63)."""
        if self._bound is None:
            raise RuntimeError("Mcp1VehicleFrame.encode before bind")
        _encode(self._iv, frame & 0xFFFFFFFF, t_us)
        return self._mv.tobytes()
