"""ACRO's trainer-less output in one compiled call: ``ArduCopterSim._run_acro``'s arithmetic, numba ``njit``.

Armed ACRO with ACRO_TRAINER 0 (what a GCS flying rates sets) outputs body rates and a throttle that are functions
of the sticks, the throttle stick and five parameters only: ``ModeAcro::get_pilot_desired_angle_rates`` (the
circular roll/pitch limit, ACRO_RP_RATE / ACRO_Y_RATE x ``input_expo``) and ``get_pilot_desired_throttle`` (mid stick
= ACRO_THR_MID or MOT_THST_HOVER). In the lockstep frame that is ~250 CPython bytecodes after every RC override;
``acro_output`` runs the same floating-point operations in the same order (no fastmath) on constants computed once
per parameter view (``acro_constants``, by the same Python expressions as the pass). The roll/pitch stick norm is
CPython's ``math.hypot``, passed in (a C library's ``hypot`` need not round as CPython's does).
``tests/test_sim_rc_decode.py`` checks ACRO's pass against the module's helpers with and without the kernel on
random sticks, throttles and parameters. Unavailable (no numba, ``GS_SIM_NO_JIT`` set): ``ACRO_JIT_AVAILABLE`` is
False and the pass runs in Python.
"""

from __future__ import annotations

import math

import numpy as np

from groundstation.sim.jit_ptr import _jit, jit_available

ACRO_JIT_AVAILABLE = jit_available()
# acro_constants' layout (float64)
K_RP_CDS = 0  # ACRO_RP_RATE x 100: full-stick roll/pitch rate, centidegrees/s
K_Y_CDS = 1  # ACRO_Y_RATE x 100, centidegrees/s
K_RP_EXPO, K_Y_EXPO = 2, 3  # ACRO_RP_EXPO, ACRO_Y_EXPO
K_THR_EXPO = 4  # get_pilot_desired_throttle's expo for the mid-stick throttle
N_K = 5


def acro_constants(acro_rp_rate_dps: float, acro_y_rate_dps: float, acro_rp_expo: float, acro_y_expo: float,
                   thr_mid: float) -> np.ndarray:
    """``acro_output``'s constants from the parameters (ACRO_THR_MID, or MOT_THST_HOVER where it is 0: ``thr_mid``)."""
    e = -(thr_mid - 0.5) / 0.375
    expo = -0.5 if e < -0.5 else 1.0 if e > 1.0 else e
    k = np.zeros(N_K)
    k[K_RP_CDS], k[K_Y_CDS] = acro_rp_rate_dps * 100.0, acro_y_rate_dps * 100.0
    k[K_RP_EXPO], k[K_Y_EXPO], k[K_THR_EXPO] = acro_rp_expo, acro_y_expo, expo
    return k


@_jit
def _expo(x: float, e: float) -> float:
    """``input_expo``: the stick clamped to [-1, 1], then (1 - e) x / (1 - e |x|) below e = 0.95."""
    x = -1.0 if x < -1.0 else 1.0 if x > 1.0 else x
    return (1.0 - e) * x / (1.0 - e * abs(x)) if e < 0.95 else x


@_jit
def acro_output(k: np.ndarray, r_in: float, p_in: float, y_in: float, thr_in: float,
                rp_norm: float) -> tuple[float, float, float, float]:
    """(roll, pitch, yaw rate FRD rad/s, throttle 0..1) of ACRO without the trainer for the sticks in [-1, 1], the
    throttle stick ``thr_in`` (0..1000, above zero) and ``rp_norm`` = ``math.hypot(r_in, p_in)``."""
    if rp_norm > 1.0:
        r_in, p_in = r_in / rp_norm, p_in / rp_norm
    rp = k[K_RP_CDS]
    cd_to_rad = math.pi / 18000.0
    er = _expo(r_in, k[K_RP_EXPO])
    ep = _expo(p_in, k[K_RP_EXPO])
    ey = _expo(y_in, k[K_Y_EXPO])
    c = 0.0 if thr_in < 0.0 else 1000.0 if thr_in > 1000.0 else thr_in
    t_in = c * 0.5 / 500.0 if c < 500.0 else 0.5 + (c - 500.0) * 0.5 / 500.0
    expo = k[K_THR_EXPO]
    thr = t_in * (1.0 - expo) + expo * t_in * t_in * t_in
    return (rp * er * cd_to_rad, rp * ep * cd_to_rad, k[K_Y_CDS] * ey * cd_to_rad, thr)
