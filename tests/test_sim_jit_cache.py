"""A stale compiled kernel cannot fly: ``physics_jit._free_flight`` inlines ``rate_loop.acro_update``, which numba's
disk cache does not track, so (a) a change of the callees' source flushes the cached kernels, and (b) the compiled
path (free-flight kernel + compiled rate loop) flies the current default tune exactly as the pure-Python path
(``rate_loop.acro_update`` run by CPython + the Python tick loop) on a short ACRO flight with a yaw-rate step."""

from __future__ import annotations

import hashlib
from dataclasses import replace
from pathlib import Path

import pytest

from controllers import geometry
from groundstation.sim import disturbances, equations, jit_ptr, mocap_jit, physics_jit, rate_loop
from groundstation.sim.config import ArmKind, PhysicsConfig
from groundstation.sim.interface import FlightInputs, PhysicsState, ServoInputs
from groundstation.sim.physics import QuadArmPhysics

needs_kernel = pytest.mark.skipif(not physics_jit.FREE_FLIGHT_AVAILABLE, reason="no free-flight kernel (GS_SIM_NO_JIT)")


def _yaw_step_flight(compiled: bool) -> tuple[list[PhysicsState], int]:
    """Take-off, hover, a 1.5 rad/s yaw-rate demand for 1 s, hover (the default ACRO tune, attitude target on)."""
    cfg = replace(PhysicsConfig(), arm_kind=ArmKind.NONE)
    ph = QuadArmPhysics(cfg, seed=1, compiled_free_flight=compiled)
    out, i = [], 0
    while ph.time_s < 5.0:
        t = ph.time_s
        yaw = 1.5 if 2.5 < t < 3.5 else 0.0
        thr = 0.6 if t < 1.5 else 0.42
        ph.step(FlightInputs(armed=t > 0.2, rate_sp_frd_rad_s=(0.0, 0.0, yaw), throttle_01=thr), ServoInputs(), 5)
        out.append(ph.state())
        i += 1
    return out, i


@needs_kernel
def test_compiled_path_flies_the_current_tune_like_pure_python(monkeypatch: pytest.MonkeyPatch) -> None:
    assert physics_jit.FREE_FLIGHT_AVAILABLE  # numba is a dependency: the compiled path exists here
    fast, _ = _yaw_step_flight(True)
    assert QuadArmPhysics(PhysicsConfig())._controller.compiled
    monkeypatch.setenv("GS_SIM_NO_JIT", "1")  # the controller built next runs acro_update in CPython
    assert not QuadArmPhysics(PhysicsConfig())._controller.compiled
    slow, _ = _yaw_step_flight(False)
    assert max(abs(s.gyro_frd_rad_s[2]) for s in fast) > 1.0  # the yaw loop was exercised
    assert max(s.p_enu_m[2] for s in fast) > 0.5  # airborne
    for a, b in zip(fast, slow, strict=True):
        assert a == b, (a.t_s, a, b)


class _FakeCache:
    def __init__(self, path: Path) -> None:
        self._cache_path = str(path)
        self.flushes = 0

    def flush(self) -> None:
        self.flushes += 1


@needs_kernel
def test_callee_change_flushes_the_cached_kernels(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    caches = {name: _FakeCache(tmp_path) for name in ("_free_flight_bound", "_vec", "_free_flight")}
    for name, cache in caches.items():
        monkeypatch.setattr(getattr(physics_jit, name), "_cache", cache)
    stamp = tmp_path / "physics_jit.callees.sha256"
    stamp.write_text("0" * 64)  # the hash of an older rate_loop.py
    physics_jit._drop_stale_cache()
    assert all(c.flushes == 1 for c in caches.values())
    h = hashlib.sha256()
    for mod in (rate_loop, disturbances, equations, geometry, jit_ptr):
        h.update(Path(str(mod.__file__)).read_bytes())
    assert stamp.read_text() == h.hexdigest()
    physics_jit._drop_stale_cache()  # unchanged sources: the cache is kept
    assert all(c.flushes == 1 for c in caches.values())


@pytest.mark.skipif(not mocap_jit.MOCAP_JIT_AVAILABLE, reason="numba unavailable or GS_SIM_NO_JIT set")
def test_mocap_kernel_cache_follows_the_pointer_intrinsics(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``mocap_jit._encode`` inlines ``jit_ptr``'s intrinsics and ``equations``' functions: a change of either flushes
    its cache once."""
    caches = {name: _FakeCache(tmp_path) for name in ("_encode",)}
    for name, cache in caches.items():
        monkeypatch.setattr(getattr(mocap_jit, name), "_cache", cache)
    stamp = tmp_path / "mocap_jit.callees.sha256"
    stamp.write_text("0" * 64)
    jit_ptr.flush_if_callees_changed((mocap_jit._encode,), (jit_ptr, equations), "mocap_jit.callees.sha256")
    assert all(c.flushes == 1 for c in caches.values())
    h = hashlib.sha256()
    for mod in (jit_ptr, equations):
        h.update(Path(str(mod.__file__)).read_bytes())
    assert stamp.read_text() == h.hexdigest()
    jit_ptr.flush_if_callees_changed((mocap_jit._encode,), (jit_ptr, equations), "mocap_jit.callees.sha256")
    assert all(c.flushes == 1 for c in caches.values())
