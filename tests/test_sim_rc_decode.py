"""The autopilot's RC decode (``ArduCopterSim._refresh_rc``) keeps each channel's decoded value per PWM for the current
parameter view: the sticks and throttle it holds are always ``norm_input_dz`` / ``throttle_control_in`` of the
channels under the calibration in force, across random overrides, calibration changes (PARAM_SET rebuilds the view)
and the cache's size limit."""

from __future__ import annotations

import random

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
