"""numba, optional: one plain function is both the reference and, where numba is installed, the compiled kernel.

* ``jitable(fn)`` returns ``fn`` itself (CPython calls it as it is); where numba imports, it is also registered
  (``numba.extending.register_jitable``) so that a compiled kernel calling it compiles it in.
* ``Kernel(fn, signature)`` gives ``fn`` compiled for one signature (``entry()``) when ``jit_enabled()``, else
  ``fn`` itself. The compilation is numba ``njit`` with no fastmath (no reassociation, no fused multiply-add;
  sqrt is IEEE, sin and cos the C library's, as CPython's ``math``), ``error_model="python"``, cached on disk
  (numba writes it into ``__pycache__`` beside the source, as CPython does its bytecode). ``entry()`` calls the
  specialisation's entry point, skipping the dispatcher's per-call type resolution; arguments of other types
  raise ``TypeError`` there, and the caller then runs ``fn`` itself.
* ``jit_enabled(env)``: numba imports and the environment variable ``env`` (``GS_NO_JIT``; the simulator's
  ``GS_SIM_NO_JIT``) is not set. Read when a ``Kernel`` is first asked for its entry, i.e. when the object that
  owns the kernel's memory is built, so a test can select either way with ``monkeypatch.setenv``.

numba's disk cache keys a kernel on its own file's stamp only; a kernel that compiles in functions of other
modules names them (``callees``) and its cache is flushed when their source changes (``flush_if_callees_changed``).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import os
from collections.abc import Callable, Iterable
from types import ModuleType
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])
NO_JIT_ENV = "GS_NO_JIT"
_pending: list[Callable[..., Any]] = []  # jitable functions not yet registered with numba
_numba: Any = None


def numba_installed() -> bool:
    """numba can be imported (it is not imported here: a process that builds no kernel never loads it, ~80 MB)."""
    return _numba is not None or importlib.util.find_spec("numba") is not None


def jit_enabled(env: str = NO_JIT_ENV) -> bool:
    """numba is installed and ``env`` is not set."""
    return not os.environ.get(env) and numba_installed()


def jitable(fn: F) -> F:
    """``fn`` unchanged; where numba is installed, also callable from the compiled kernels (compiled into them:
    registered with ``numba.extending.register_jitable`` when the first kernel is compiled)."""
    if _numba is None:
        _pending.append(fn)
    else:
        _numba.extending.register_jitable(error_model="python")(fn)
    return fn


def load_numba() -> Any:
    """Import numba and register the ``jitable`` functions with it (for modules that compile kernels of their own
    calling them); returns the module."""
    global _numba
    if _numba is None:
        import numba
        import numba.extending

        for fn in _pending:
            numba.extending.register_jitable(error_model="python")(fn)
        _pending.clear()
        _numba = numba
    return _numba


def flush_if_callees_changed(dispatchers: Iterable[Any], callees: Iterable[ModuleType], stamp_name: str) -> None:
    """Flush the cached compilations of ``dispatchers`` (numba ``njit`` dispatchers of one module) when the source
    of ``callees`` changed since the hash kept beside the cache in ``stamp_name`` (then recompiled once, on the next
    call). No disk cache, or a read-only one: nothing stale to load, nothing done."""
    dispatchers = list(dispatchers)
    h = hashlib.sha256()
    for mod in callees:
        with open(str(mod.__file__), "rb") as fh:
            h.update(fh.read())
    digest = h.hexdigest()
    try:
        stamp = os.path.join(dispatchers[0]._cache._cache_path, stamp_name)
        with contextlib.suppress(OSError), open(stamp) as fh:
            if fh.read().strip() == digest:
                return
        for dispatcher in dispatchers:
            dispatcher._cache.flush()
        with open(stamp, "w") as fh:
            fh.write(digest)
    except (AttributeError, OSError):
        pass


def njit(fn: Callable[..., Any]) -> Any:
    """``fn`` as a numba dispatcher (lazy, cached; see the module doc); requires numba."""
    return load_numba().njit(cache=True, fastmath=False, error_model="python")(fn)


class Kernel:
    """``fn`` and, where ``jit_enabled(env)``, its compilation for ``signature(numba.types)``."""

    __slots__ = ("fn", "_signature", "_callees", "_env", "_entry")

    def __init__(self, fn: Callable[..., Any], signature: Callable[[Any], tuple[Any, ...]],
                 callees: tuple[ModuleType, ...] = (), env: str = NO_JIT_ENV) -> None:
        self.fn = fn
        self._signature = signature
        self._callees = callees
        self._env = env
        self._entry: Callable[..., Any] | None = None

    def entry(self) -> Callable[..., Any]:
        """The compiled entry point (compiled, or loaded from the disk cache, on the first call), or ``fn``."""
        if not jit_enabled(self._env):
            return self.fn
        if self._entry is None:
            dispatcher = njit(self.fn)
            if self._callees:
                flush_if_callees_changed((dispatcher,), self._callees, f"{self.fn.__name__}.callees.sha256")
            sig = self._signature(load_numba().types)
            dispatcher.compile(sig)
            self._entry = dispatcher.overloads[sig].entry_point
        return self._entry
