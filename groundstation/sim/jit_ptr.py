"""Raw-address views for the sim's numba kernels: an int64 address as a typed pointer, for ``numba.carray``.

The kernels take the arrays they work on as (address, length) entries of one int64 vector instead of as array
arguments: numba unboxes every array argument at every call (~0.15-0.2 us apiece), a kernel called once per frame
pays that for each. ``f64_ptr`` / ``u8_ptr`` turn such an address back into a ``float64*`` / ``uint8*`` inside a
kernel; the caller keeps the buffers alive as long as it passes their addresses. Only defined with numba
(``rate_loop_jit._numba``).
"""

from __future__ import annotations

from typing import Any

from groundstation.sim.rate_loop_jit import _numba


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
