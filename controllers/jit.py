"""numba, optional: one plain function is both the reference and, where numba is installed, the compiled kernel.

* ``jitable(fn)`` returns ``fn`` itself (CPython calls it as it is); when a kernel is first compiled, every
  ``jitable`` function is registered with numba (``numba.extending.register_jitable``) so that a kernel calling
  it compiles it in.
* ``Kernel(fn, signature)`` gives ``fn`` compiled for one signature (``entry()``) when ``jit_enabled()``, else
  ``fn`` itself. The compilation is numba ``njit`` with no fastmath (no reassociation, no fused multiply-add;
  sqrt is IEEE, sin and cos the C library's, as CPython's ``math``), ``error_model="python"``, cached on disk.
  ``entry()`` returns the specialisation's entry point, which skips the dispatcher's per-call type resolution;
  arguments of other types raise ``TypeError`` there, and the caller then runs ``fn`` itself.
* ``jit_enabled(env)``: numba is installed and the environment variable ``env`` (``GS_NO_JIT``) is not set. Read
  when a ``Kernel`` is asked for its entry, i.e. when the object that owns the kernel's memory is built, so a
  test can select either way with ``monkeypatch.setenv``.

numba is imported only when a kernel is first compiled, never by importing a module that defines one: the
server's process (the loop in a process of its own) imports the estimator and the pose guard but builds neither,
and stays without numba's ~80 MB (tests/test_loop_process.py).
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])
NO_JIT_ENV = "GS_NO_JIT"

_pending: list[Callable[..., Any]] = []  # ``jitable`` functions not yet registered with numba
_installed: bool | None = None


def numba_installed() -> bool:
    """numba can be imported (looked up, not imported)."""
    global _installed
    if _installed is None:
        _installed = importlib.util.find_spec("numba") is not None
    return _installed


def jit_enabled(env: str = NO_JIT_ENV) -> bool:
    """numba is installed and ``env`` is not set."""
    return numba_installed() and not os.environ.get(env)


def jitable(fn: F) -> F:
    """``fn`` unchanged; once numba is in use also callable from compiled kernels (compiled into them)."""
    _pending.append(fn)
    return fn


def _register_pending() -> None:
    from numba.extending import register_jitable

    while _pending:
        register_jitable(error_model="python")(_pending.pop(0))


def njit(fn: Callable[..., Any]) -> Any:
    """``fn`` as a numba dispatcher (lazy, cached; see the module doc); requires numba."""
    import numba

    _register_pending()
    return numba.njit(cache=True, fastmath=False, error_model="python")(fn)


class Kernel:
    """``fn`` and, where ``jit_enabled(env)``, its compilation for ``signature(numba.types)``."""

    __slots__ = ("fn", "_signature", "_env", "_entry")

    def __init__(self, fn: Callable[..., Any], signature: Callable[[Any], tuple[Any, ...]],
                 env: str = NO_JIT_ENV) -> None:
        self.fn = fn
        self._signature = signature
        self._env = env
        self._entry: Callable[..., Any] | None = None

    def entry(self) -> Callable[..., Any]:
        """The compiled entry point (compiled, or loaded from the disk cache, on the first call), or ``fn``."""
        if not jit_enabled(self._env):
            return self.fn
        if self._entry is None:
            from numba import types

            dispatcher = njit(self.fn)
            sig = self._signature(types)
            dispatcher.compile(sig)
            self._entry = dispatcher.overloads[sig].entry_point
        return self._entry
