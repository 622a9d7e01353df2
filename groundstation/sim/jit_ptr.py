"""Raw-address views for the sim's numba kernels, and the disk cache's staleness check for what a kernel inlines.

The kernels take the arrays they work on as (address, length) entries of one int64 vector instead of as array
arguments: numba unboxes every array argument at every call (~0.15-0.2 us apiece), a kernel called once per frame
pays that for each. ``f64_ptr`` / ``u8_ptr`` turn such an address back into a ``float64*`` / ``uint8*`` inside a
kernel; the caller keeps the buffers alive as long as it passes their addresses. Only defined with numba
(``rate_loop_jit._numba``).

``flush_if_callees_changed``: numba's disk cache keys a kernel on its own file's stamp only, so a kernel that inlines
code of other modules (a callee, a table, these intrinsics) would load stale from the cache after those change.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Iterable
from types import ModuleType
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


if _numba is not None:
    from numba import types as _types

    f64_ptr = _pointer_intrinsic(_types.float64)
    u8_ptr = _pointer_intrinsic(_types.uint8)
