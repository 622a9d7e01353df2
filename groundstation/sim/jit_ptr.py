"""The simulator's numba helpers: the ``GS_SIM_NO_JIT`` switch, the decorator of its kernels, raw-address views.

* ``jit_available()``: numba imports and ``GS_SIM_NO_JIT`` is not set (the simulator's switch, apart from the
  ground station's ``GS_NO_JIT``, so that either side can be A/B-tested alone).
* The kernels are compiled by ``controllers.jit.njit`` (no fastmath, ``error_model="python"``, cached on disk;
  compiled lazily on the first call), as every kernel of the tree.
* The kernels take the arrays they work on as (address, length) entries of one int64 vector instead of as array
  arguments: numba unboxes every array argument at every call (~0.15-0.2 us apiece), a kernel called once per frame
  pays that for each. ``f64_ptr`` / ``u8_ptr`` turn such an address back into a ``float64*`` / ``uint8*`` inside a
  kernel; the caller keeps the buffers alive as long as it passes their addresses. Only defined with numba.
* ``flush_if_callees_changed`` (``controllers.jit``): numba's disk cache keys a kernel on its own file's stamp only,
  so a kernel that inlines code of other modules (a callee, a table, these intrinsics) would load stale from the
  cache after those change.
"""

from __future__ import annotations

from typing import Any

from controllers.jit import flush_if_callees_changed, jit_enabled, load_numba, numba_installed

# numba is a declared dependency; the sim's Python paths are the fallback. Loaded through controllers.jit: the
# ``jitable`` functions (``rate_loop.acro_update``...) are then callable from the kernels compiled here.
_numba: Any = load_numba() if numba_installed() else None

__all__ = ["flush_if_callees_changed", "jit_available"]


def jit_available() -> bool:
    """numba imports and ``GS_SIM_NO_JIT`` is not set."""
    return jit_enabled("GS_SIM_NO_JIT")


def _pointer_intrinsic(element: Any) -> Any:
    """An intrinsic ``(int64 address) -> element*``."""
    from numba import types
    from numba.extending import intrinsic

    ptr_type = types.CPointer(element)

    def _ptr(typingctx: Any, addr: Any) -> Any:
        sig = ptr_type(types.int64)

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.inttoptr(args[0], context.get_value_type(ptr_type))

        return sig, codegen

    _ptr.__name__ = f"{element}_ptr"
    return intrinsic(_ptr)


if _numba is not None:
    from numba import types as _types

    f64_ptr = _pointer_intrinsic(_types.float64)
    u8_ptr = _pointer_intrinsic(_types.uint8)
