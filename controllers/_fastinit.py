"""Positional constructors for the frozen, slotted message dataclasses, for the controller hot path.

A frozen dataclass's ``__init__`` sets every field through ``object.__setattr__``; on this machine that
costs about 0.26 us a field (3.4 us for ``ControlOutput``'s 13, a sixth of the 20 us step budget).
Writing the slots through their member descriptors does exactly the same stores in half the time.

``fast_init`` installs the same stores as the class's own ``__init__`` (signature, defaults and factories
kept), for the messages built once a tick by code that calls the class normally.

``fast_constructor(cls)`` returns such a constructor only when it is equivalent to ``cls(*args)``:
``cls`` is a dataclass whose ``__slots__`` are exactly its fields (all set by ``__init__``), with no
``__post_init__``, and the caller passes every field positionally. Otherwise it returns ``cls`` itself, so
a later change to the dataclass (a new field, a validator) silently falls back to the safe path.
"""

from __future__ import annotations

import dataclasses
import inspect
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


_FACTORY = object()  # sentinel default of a ``default_factory`` field in a generated ``__init__``


def fast_init(cls: type[T]) -> type[T]:
    """Class decorator (below ``@dataclass(frozen=True, slots=True)``): the same ``__init__``, faster.

    A frozen dataclass's generated ``__init__`` stores each field with ``object.__setattr__`` (it must bypass
    the frozen ``__setattr__``). For a slotted class this ``__init__`` stores them through the slots' member
    descriptors instead: the same stores, the same signature (positional-or-keyword, the same defaults,
    ``default_factory`` called per instance), ``__post_init__`` called when defined, about half the cost (twice
    less again when the code is cold in the caches, as on a control tick). Classes it does not fit (no slots
    matching the fields, ``init=False`` or keyword-only fields, ``InitVar``) are returned unchanged.
    """
    if not dataclasses.is_dataclass(cls):
        return cls
    fields = dataclasses.fields(cls)
    names = tuple(f.name for f in fields)
    if tuple(getattr(cls, "__slots__", ())) != names or not all(f.init and not f.kw_only for f in fields):
        return cls
    env: dict[str, Any] = {"_FACTORY": _FACTORY}
    params, body = [], []
    for i, f in enumerate(fields):
        env[f"s{i}"] = getattr(cls, f.name).__set__
        if f.default is not dataclasses.MISSING:
            env[f"d{i}"] = f.default
            params.append(f"{f.name}=d{i}")
        elif f.default_factory is not dataclasses.MISSING:
            env[f"f{i}"] = f.default_factory
            params.append(f"{f.name}=_FACTORY")
            body.append(f"    if {f.name} is _FACTORY:\n        {f.name} = f{i}()")
        else:
            params.append(f.name)
        body.append(f"    s{i}(self, {f.name})")
    if hasattr(cls, "__post_init__"):
        body.append("    self.__post_init__()")
    src = f"def __init__(self, {', '.join(params)}):\n" + "\n".join(body or ["    pass"]) + "\n"
    exec(src, env)  # noqa: S102 - generated from field names only, like dataclasses itself does
    init = env["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    init.__signature__ = inspect.signature(cls.__init__)  # the dataclass's (shows <factory>, not the sentinel)
    init.__fast_init__ = True
    setattr(cls, "__init__", init)  # noqa: B010 - replacing the dataclass-generated method
    return cls
