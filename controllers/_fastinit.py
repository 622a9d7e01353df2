"""Positional constructors for the frozen, slotted message dataclasses, for the controller hot path.

A frozen dataclass's ``__init__`` sets every field through ``object.__setattr__``; on this machine that
costs about 0.26 us a field (3.4 us for ``ControlOutput``'s 13, a sixth of the 20 us step budget).
Writing the slots through their member descriptors does exactly the same stores in half the time.

``fast_constructor(cls)`` returns such a constructor only when it is equivalent to ``cls(*args)``:
``cls`` is a dataclass whose ``__slots__`` are exactly its fields (all set by ``__init__``), with no
``__post_init__``, and the caller passes every field positionally. Otherwise it returns ``cls`` itself, so
a later change to the dataclass (a new field, a validator) silently falls back to the safe path.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


def fast_constructor(cls: type[T], n_args: int) -> Callable[..., T]:
    """A constructor taking exactly the ``n_args`` fields of ``cls`` positionally (see module doc)."""
    if not dataclasses.is_dataclass(cls):
        return cls
    fields = dataclasses.fields(cls)
    names = tuple(f.name for f in fields)
    if (
        len(names) != n_args
        or tuple(getattr(cls, "__slots__", ())) != names
        or hasattr(cls, "__post_init__")
        or not all(f.init for f in fields)
    ):
        return cls
    setters = [getattr(cls, n).__set__ for n in names]
    args = ", ".join(f"a{i}" for i in range(n_args))
    body = "\n".join(f"    s{i}(o, a{i})" for i in range(n_args))
    src = f"def make({args}):\n    o = new(cls)\n{body}\n    return o\n"
    env: dict[str, Any] = {"new": object.__new__, "cls": cls}
    env.update({f"s{i}": s for i, s in enumerate(setters)})
    exec(src, env)  # noqa: S102 - generated from field names only, like dataclasses itself does
    make: Callable[..., T] = env["make"]
    return make
