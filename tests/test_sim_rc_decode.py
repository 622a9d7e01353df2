"""The autopilot's RC decode (``ArduCopterSim._refresh_rc``) keeps each channel's decoded value per PWM for the current
parameter view: the sticks and throttle it holds are always ``norm_input_dz`` / ``throttle_control_in`` of the
channels under the calibration in force, across random overrides, calibration changes (PARAM_SET rebuilds the view)
and the cache's size limit. ACRO's trainer-less output (``acro_output``), run by CPython and compiled, is the
helpers'."""

from __future__ import annotations

import random

import pytest

from groundstation.sim import autopilot as ap_mod
from groundstation.sim.autopilot import ArduCopterSim, norm_input_dz, throttle_control_in


def _expected(ap: ArduCopterSim) -> tuple[tuple[float, float, float], float]:
    cal, rc = ap.params.view.rc, ap.rc_pwm_us()
    sticks = tuple(0.0 if rc[ch] == 0 else norm_input_dz(rc[ch], cal[ch]) for ch in (0, 1, 3))
    return sticks, 0.0 if rc[2] == 0 else throttle_control_in(rc[2], cal[2])  # type: ignore[return-value]


def test_rc_decode_memo_is_the_decode(monkeypatch: object) -> None:
    rng = random.Random(11)
    ap = ArduCopterSim()
    gcs = ap.params.view.gcs_sysid
    monkeypatch.setattr(ap_mod, "_RC_MEMO_MAX", 50)  # type: ignore[attr-defined]  # the limit is crossed often
    pwm = lambda: rng.choice([0, 1000, 1500, 2000, rng.randrange(800, 2201), rng.randrange(0, 65535)])  # noqa: E731
    for k in range(3000):
        t = k * 0.005
        ap._now_s = t  # noqa: SLF001 - the override's time
        ap.handle_rc_override(gcs, 0, tuple(pwm() if rng.random() < 0.5 else 1500 for _ in range(8)))
        if k % 97 == 13:  # a new calibration: PARAM_SET rebuilds the view
            ch = rng.choice((1, 2, 3, 4))
            name = rng.choice(("MIN", "MAX", "TRIM", "DZ"))
            value = rng.randrange(0, 201) if name == "DZ" else rng.randrange(800, 2201)
            ap.params.set(f"RC{ch}_{name}", value)
            ap._refresh_rc()  # noqa: SLF001 - as the next pass would
        sticks, thr = _expected(ap)
        assert ap._sticks == sticks and ap._thr_in == thr, k  # noqa: SLF001


@pytest.mark.parametrize("compiled", [False, True])
def test_acro_output_is_the_helpers(compiled: bool) -> None:
    """ACRO's pass (the throttle-zero hold, then ``acro_output`` run by CPython or compiled) gives what the module's
    helpers (``pilot_desired_throttle``, ``input_expo``, the circular limit) give, on random sticks,
    throttles and expo / rate / mid-throttle / hover-throttle values."""
    import math

    from controllers.jit import jit_enabled
    from groundstation.sim.autopilot import THROTTLE_ZERO_HOLD_S, input_expo, pilot_desired_throttle

    if compiled and not jit_enabled("GS_SIM_NO_JIT"):
        pytest.skip("numba unavailable or GS_SIM_NO_JIT set")
    rng = random.Random(5)
    ap = ArduCopterSim((("ACRO_TRAINER", 0),))
    ap.compiled_acro = compiled
    for k in range(4000):
        if k % 50 == 0:
            ranges = (("ACRO_RP_EXPO", -0.5, 0.95), ("ACRO_Y_EXPO", -0.5, 0.95),  # 0.95: expo off
                      ("ACRO_RP_RATE", 1.0, 1080.0), ("ACRO_Y_RATE", 1.0, 1080.0), ("ACRO_THR_MID", 0.0, 1.0),
                      ("MOT_THST_HOVER", 0.125, 0.6875))
            for name, lo, hi in ranges:
                ap.params.set(name, rng.choice([lo, hi, 0.0 if lo <= 0.0 else lo, rng.uniform(lo, hi)]))
        pv = ap.params.view
        ap._sticks = tuple(rng.choice([0.0, 1.0, -1.0, rng.uniform(-1.2, 1.2)]) for _ in range(3))  # noqa: SLF001
        ap._thr_in = rng.choice([0.0, 1000.0, rng.uniform(-5.0, 1005.0)])  # noqa: SLF001
        ap._rc_live = rng.random() < 0.9  # noqa: SLF001
        ap._now_s = k * 0.01  # noqa: SLF001
        ap._t.last_nonzero_thr_s = ap._now_s - rng.choice([0.0, THROTTLE_ZERO_HOLD_S * 2])  # noqa: SLF001
        last = ap._t.last_nonzero_thr_s  # noqa: SLF001
        ap._run_acro(0.0)  # noqa: SLF001
        c = ap._thr_in  # noqa: SLF001
        if not c > 0.0 and (ap._now_s - last > THROTTLE_ZERO_HOLD_S or not ap._rc_live):  # noqa: SLF001
            assert ap.flight.throttle_01 == 0.0 and ap.flight.rate_sp_frd_rad_s == (0.0, 0.0, 0.0)
            continue
        r_in, p_in, y_in = ap._sticks  # noqa: SLF001
        total = math.hypot(r_in, p_in)
        if total > 1.0:
            r_in, p_in = r_in / total, p_in / total
        rp, kk = pv.acro_rp_rate_dps * 100.0, math.pi / 18000.0
        want = (rp * input_expo(r_in, pv.acro_rp_expo) * kk, rp * input_expo(p_in, pv.acro_rp_expo) * kk,
                pv.acro_y_rate_dps * 100.0 * input_expo(y_in, pv.acro_y_expo) * kk)
        thr_mid = pv.acro_thr_mid if pv.acro_thr_mid > 0.0 else pv.mot_thst_hover
        assert ap.flight.rate_sp_frd_rad_s == want, k
        assert ap.flight.throttle_01 == pilot_desired_throttle(c, thr_mid), k
        assert ap._t.last_nonzero_thr_s == (ap._now_s if c > 0.0 else last)  # noqa: SLF001
