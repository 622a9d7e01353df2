"""The physics' free-flight fast path: the onboard-loop ticks and MuJoCo's steps of one ``step`` call in one kernel.

In free flight (no contact possible, no free load, no gusts, no ground effect: the bench's and most of a
closed-loop flight's situation, battery sag or not) ``QuadArmPhysics._tick`` is plain arithmetic on a handful of
MjData entries between ``mj_step`` calls, yet costs ~15 us of CPython per 400 Hz tick, three MuJoCo steps' worth.
``free_flight`` runs, in one numba ``njit`` call, what the Python loop of ``QuadArmPhysics.step`` does for such
ticks, by calling the same functions the Python tick calls (one source each, compiled in here): the
contact-possibility check, the tick schedule, the servo slew and the crash check (``equations``), ArduCopter's
controller (``rate_loop.acro_update``), the battery, the rotor thrust and the drag (``disturbances``); then
``mj_step`` of libmujoco itself (called through its C symbol on the addresses of the same ``MjModel`` and
``MjData``). What is its own is the orchestration: the loop, the hand-backs and the state it carries in ``f``/``iv``.
It hands back to Python, untouched, at the first tick that needs anything else (a possible contact): the Python
tick then runs it; and at ``iv[I_PROBE]`` if the crash flag is set there (the physics' ``step(...,
probe_steps=...)``: the vehicle's autopilot pass at that step must then run). ``tests/test_sim_physics_jit.py``
checks that this orchestration flies the trajectories of the Python loop bit for bit (take-off, flight, hand-backs,
rebuilds); ``tests/test_sim_equations.py`` checks each equation compiled against CPython. A MuJoCo *error* (not a
warning) inside this ``mj_step`` would abort the process instead of raising ``mujoco.FatalError``; its step
errors are arena overflows, which need contacts (none here: free flight).

The call is ``free_flight(f, iv, n_steps)``: the arrays it works on (MjData's qpos, qvel, ctrl, act, the vehicle's
xfrc_applied row, the controller's state and constants) are written into ``iv`` once as (address, length) by
``bind`` and viewed in the kernel with ``numba.carray`` (numba unboxes every array argument at every call: nine
of them cost ~1-2 us a call, the kernel's own work for a 10 ms frame is ~20). The caller keeps the arrays alive
and rebinds after a rebuild (``QuadArmPhysics._ff_setup``).

Unavailable (no numba, ``GS_SIM_NO_JIT`` set, libmujoco not found): ``FREE_FLIGHT_AVAILABLE`` is False and the
physics uses its Python loop only.
"""

from __future__ import annotations

import glob
import math
import os
from typing import Any

import numpy as np

from controllers.jit import njit
from groundstation.sim import disturbances, equations
from groundstation.sim.disturbances import battery_step, drag_force_enu, resting_voltage_v, rotor_thrusts_N
from groundstation.sim.equations import contact_possible, cos_tilt, crash_step, servo_slew, tick_schedule
from groundstation.sim.jit_ptr import _numba, jit_available
from groundstation.sim.rate_loop import S_BATT_V, acro_update

# float state/constant vector layout (float64), shared with QuadArmPhysics
F_DT = 0  # physics step, s
F_REACH = 1  # vehicle reach, m
F_TB_X, F_TB_Y, F_TB_HX, F_TB_HY, F_TB_TOP = 3, 4, 5, 6, 7  # equations.contact_possible's table box (2: unused)
F_DRAG_LIN, F_DRAG_QUAD = 8, 9
F_WIND = 10  # 10..12 constant wind ENU, m/s
F_TM = 13  # 13..16 per-rotor max thrust, N
F_EXPO = 17  # true thrust expo
F_SCALE = 18  # battery thrust scale (1 without sag)
F_SERVO_ON = 19  # 1: the servo's target is rate limited (an arm, not in torque mode)
F_SERVO_SPEED = 20  # rad/s
F_SERVO_TGT, F_SERVO_CMD = 21, 22  # rad (in/out: the target moves)
F_COS_LIM, F_LIM_RAD, F_CRASH_T = 23, 24, 25  # crash check: cos(angle), angle, time
F_CRASH_TIMER, F_CRASHED, F_LAST_SPEED = 26, 27, 28  # crash check state (in/out)
F_ATT_ERR = 29  # out: the controller's attitude error of the last tick
F_PWM = 30  # 30..33 out: ESC PWMs of the last tick
F_SPOOL = 34  # out: the spool code of the last tick
F_ARMED, F_R0, F_R1, F_R2, F_THR = 35, 36, 37, 38, 39  # the held flight inputs
F_BAT_ON = 40  # 1: battery sag (Battery.step each tick)
F_BAT_W, F_BAT_P, F_BAT_CELLS, F_BAT_R, F_BAT_CAP, F_BAT_VFULL, F_BAT_EXPO = 41, 42, 43, 44, 45, 46, 47
F_BAT_SOC, F_BAT_I, F_BAT_MAH, F_BAT_V = 48, 49, 50, 51  # battery state (in/out); F_SCALE is its thrust scale
N_F = 52
# int state vector layout (int64)
I_STEP, I_TICK, I_NEXT_TICK = 0, 1, 2  # step count, tick index, step of the next tick (in/out)
I_TICK_NUM, I_TICK_DEN = 3, 4  # steps per tick = num / den
I_VQ, I_VD, I_SERVO_ACT = 5, 6, 7  # qpos/qvel address of the free joint, servo actuator id
I_TICKS = 8  # out: ticks run by the last call
I_PROBE = 9  # in: a step at which to stop if the crash flag is set (QuadArmPhysics.step's probe), -1: none
# the arrays the kernel works on, as (address, length) of C-contiguous float64 buffers (``free_flight``'s call
# takes only f and iv: numba unboxes each array argument at every call, ~0.15 us apiece); set by ``bind``
I_M, I_D = 10, 11  # MjModel*, MjData*
I_QPOS, I_QVEL, I_CTRL, I_ACT, I_XFRC, I_S, I_C = 12, 14, 16, 18, 20, 22, 24  # address; length at +1
N_I = 26
_BOUND = ((I_QPOS, "qpos"), (I_QVEL, "qvel"), (I_CTRL, "ctrl"), (I_ACT, "act"), (I_XFRC, "xfrc"), (I_S, "s"),
          (I_C, "c"))


def bind(iv: np.ndarray, m_addr: int, d_addr: int, **arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """Write the model/data addresses and the arrays' (address, length) into ``iv`` for ``free_flight``.

    ``arrays``: qpos, qvel, ctrl, act, xfrc (the vehicle's row of xfrc_applied), s, c (the controller's state and
    constants), each a C-contiguous float64 vector. Returns them: the caller keeps them (and the MjModel/MjData)
    alive as long as it calls the kernel with this ``iv``; they are read and written in place.
    """
    iv[I_M], iv[I_D] = m_addr, d_addr
    kept = []
    for i, name in _BOUND:
        a = arrays[name]
        if a.dtype != np.float64 or a.ndim != 1 or not a.flags.c_contiguous:
            raise ValueError(f"free_flight: {name} must be a contiguous float64 vector")
        iv[i], iv[i + 1] = a.ctypes.data, a.shape[0]
        kept.append(a)
    return tuple(kept)


def libmujoco_path() -> str | None:
    """The libmujoco the ``mujoco`` bindings load (the same process image: its symbols are theirs), or None."""
    import mujoco

    here = os.path.dirname(mujoco.__file__)
    for pattern in ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll"):
        found = sorted(glob.glob(os.path.join(here, pattern)))
        if found:
            return found[0]
    return None


_mj_step: Any = None
if _numba is not None and jit_available():
    _lib = libmujoco_path()
    if _lib is not None:
        try:
            import llvmlite.binding as _llvm
            from numba import types as _types

            _llvm.load_library_permanently(_lib)  # the same libmujoco the bindings loaded: one process image
            # mj_step(const mjModel* m, mjData* d); pointers passed as intp (same register class in the C ABI)
            _mj_step = _types.ExternalFunction("mj_step", _types.void(_types.intp, _types.intp))
        except Exception:  # pragma: no cover - a platform where the symbol cannot be bound: Python loop only
            _mj_step = None

FREE_FLIGHT_AVAILABLE = _mj_step is not None


def _unavailable(*_args: Any) -> int:
    raise RuntimeError("free-flight kernel unavailable (FREE_FLIGHT_AVAILABLE is False)")


if FREE_FLIGHT_AVAILABLE:
    from groundstation.sim.jit_ptr import f64_ptr

    mj_step_c = _mj_step

    @njit
    def _vec(iv: np.ndarray, i: int) -> np.ndarray:
        return _numba.carray(f64_ptr(iv[i]), (iv[i + 1],))

    @njit
    def _free_flight(m_addr: int, d_addr: int, qpos: np.ndarray, qvel: np.ndarray, ctrl: np.ndarray,
                     act: np.ndarray, xfrc: np.ndarray, s: np.ndarray, c: np.ndarray, f: np.ndarray, iv: np.ndarray,
                     n_steps: int) -> int:
        """Up to ``n_steps`` physics steps of ``QuadArmPhysics.step``'s loop; returns the steps not done.

        Stops before a tick that may touch (the Python tick runs that one). ``s``/``c``: the controller's
        state and constants; ``f``/``iv``: the layouts above.
        """
        vq, vd = iv[I_VQ], iv[I_VD]
        dt_s = f[F_DT]
        armed = f[F_ARMED] != 0.0
        r0, r1, r2, thr = f[F_R0], f[F_R1], f[F_R2], f[F_THR]
        remaining = n_steps
        ticks = 0
        probe = iv[I_PROBE]
        while remaining > 0:
            step = iv[I_STEP]
            if step == probe and f[F_CRASHED] != 0.0:
                break  # the caller's autopilot pass at the probe must see the crash: hand back there
            if step == iv[I_NEXT_TICK]:
                px, py, z = qpos[vq], qpos[vq + 1], qpos[vq + 2]
                vx, vy, vz = qvel[vd], qvel[vd + 1], qvel[vd + 2]
                if contact_possible(px, py, z, vx, vy, vz, f[F_REACH],
                                    (f[F_TB_X], f[F_TB_Y], f[F_TB_HX], f[F_TB_HY], f[F_TB_TOP])):
                    break  # a contact is possible: the Python tick decides
                nxt, dt = tick_schedule(iv[I_TICK], iv[I_NEXT_TICK], iv[I_TICK_NUM], iv[I_TICK_DEN], dt_s)
                iv[I_TICK] += 1
                iv[I_NEXT_TICK] = nxt
                qw, qx, qy, qz = qpos[vq + 3], qpos[vq + 4], qpos[vq + 5], qpos[vq + 6]
                a0, a1, a2, a3, p0, p1, p2, p3, spool, err = acro_update(
                    s, c, armed, r0, r1, r2, thr, qw, qx, qy, qz, qvel[vd + 3], -qvel[vd + 4], -qvel[vd + 5],
                    False, dt)
                f[F_PWM], f[F_PWM + 1], f[F_PWM + 2], f[F_PWM + 3] = p0, p1, p2, p3
                f[F_SPOOL] = spool
                f[F_ATT_ERR] = err
                # battery: drained by the thrust actually produced (the lagged actuator state)
                if f[F_BAT_ON] != 0.0:
                    f[F_BAT_SOC], f[F_BAT_I], f[F_BAT_MAH], f[F_BAT_V], f[F_SCALE] = battery_step(
                        f[F_BAT_SOC], f[F_BAT_MAH], act[0] + act[1] + act[2] + act[3], dt, f[F_BAT_W], f[F_BAT_P],
                        f[F_BAT_CELLS], f[F_BAT_R], f[F_BAT_CAP], f[F_BAT_VFULL], f[F_BAT_EXPO])
                    # the next tick's voltage compensation reads the resting voltage (rate_loop.S_BATT_V)
                    s[S_BATT_V] = resting_voltage_v(f[F_BAT_V], f[F_BAT_I], f[F_BAT_R])
                # rotor thrust: true curve x battery scale (no ground effect here)
                ctrl[0], ctrl[1], ctrl[2], ctrl[3] = rotor_thrusts_N(
                    (f[F_TM], f[F_TM + 1], f[F_TM + 2], f[F_TM + 3]), (a0, a1, a2, a3), f[F_EXPO], f[F_SCALE])
                # airframe drag against the constant wind (no turbulence: + 0.0 as the Python tick adds it)
                dx, dy, dz = drag_force_enu((vx, vy, vz), (f[F_WIND], f[F_WIND + 1], f[F_WIND + 2]), f[F_DRAG_LIN],
                                            f[F_DRAG_QUAD])
                xfrc[0] = dx + 0.0
                xfrc[1] = dy + 0.0
                xfrc[2] = dz + 0.0
                # arm servo target, speed limited
                if f[F_SERVO_ON] != 0.0:
                    f[F_SERVO_TGT] = servo_slew(f[F_SERVO_TGT], f[F_SERVO_CMD], f[F_SERVO_SPEED], dt)
                    ctrl[iv[I_SERVO_ACT]] = f[F_SERVO_TGT]
                # crash check (not touching: the kernel runs only where no contact is possible)
                speed = math.sqrt(vx * vx + vy * vy + vz * vz)
                crashed, f[F_CRASH_TIMER] = crash_step(
                    f[F_CRASHED] != 0.0, f[F_CRASH_TIMER], False, f[F_LAST_SPEED], armed and thr > 0.0, False,
                    cos_tilt(qx, qy), err, speed, dt, f[F_COS_LIM], f[F_LIM_RAD], f[F_CRASH_T], 0.0)
                f[F_CRASHED] = 1.0 if crashed else 0.0
                f[F_LAST_SPEED] = speed
                ticks += 1
            kk = iv[I_NEXT_TICK] - step
            if kk > remaining:
                kk = remaining
            if step < probe < step + kk:
                kk = probe - step  # stop at the probe to look at the crash flag (the same mj_steps, one by one)
            for _ in range(kk):
                mj_step_c(m_addr, d_addr)
            iv[I_STEP] = step + kk
            remaining -= kk
        iv[I_TICKS] = ticks
        return remaining

    @njit
    def _free_flight_bound(f: np.ndarray, iv: np.ndarray, n_steps: int) -> int:
        """``_free_flight`` on the arrays ``bind`` wrote into ``iv``."""
        return _free_flight(iv[I_M], iv[I_D], _vec(iv, I_QPOS), _vec(iv, I_QVEL), _vec(iv, I_CTRL), _vec(iv, I_ACT),
                            _vec(iv, I_XFRC), _vec(iv, I_S), _vec(iv, I_C), f, iv, n_steps)

    def _drop_stale_cache() -> None:
        """``_free_flight`` (and ``_free_flight_bound``, compiled with it) inlines ``rate_loop.acro_update``, the
        equations of ``disturbances``, ``equations`` and ``controllers.geometry`` and ``jit_ptr``'s pointer intrinsic,
        which numba's disk cache does not track: a change there would leave a stale compiled kernel (old gains law,
        old limits). Their source hash is kept beside the cache; a change flushes this module's cached kernels
        (recompiled once, ~5 s)."""
        from controllers import geometry
        from groundstation.sim import jit_ptr, rate_loop

        jit_ptr.flush_if_callees_changed((_free_flight, _free_flight_bound, _vec),
                                         (rate_loop, disturbances, equations, geometry, jit_ptr),
                                         "physics_jit.callees.sha256")

    _drop_stale_cache()
else:
    _free_flight = _free_flight_bound = _unavailable

# ``free_flight(f, iv, n_steps)``: ``_free_flight`` on the arrays bound into ``iv`` (``bind``); returns the steps left
# for the Python loop. The compiled dispatcher itself (it returns a Python int: no wrapper call per physics step).
free_flight: Any = _free_flight_bound
