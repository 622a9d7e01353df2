"""A faster ``__init__`` for the simulator's frozen, slotted value dataclasses (built every lockstep frame).

A frozen dataclass's generated ``__init__`` stores each field with ``object.__setattr__`` (~0.25 us a field
here, more when cold). ``slot_init`` replaces it with one that makes the same stores through the slots'
member descriptors (what ``object.__setattr__`` ends up calling for a slot), with the same signature and
defaults. It applies only to the plain case, a dataclass whose ``__slots__`` are exactly its fields, every
field an ordinary parameter with at most a plain default, and no ``__post_init__``; anything else is returned
unchanged (a later field with a factory or a validator falls back to the dataclass's own ``__init__``).
The simulator does not depend on ``controllers/`` (issue 3), so it does not use ``controllers._fastinit``.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any, TypeVar

T = TypeVar("T")


def slot_init(cls: type[T]) -> type[T]:
    """Class decorator, below ``@dataclass(frozen=True, slots=True)``: the same ``__init__``, its stores faster."""
    if not dataclasses.is_dataclass(cls) or hasattr(cls, "__post_init__"):
        return cls
    fields = dataclasses.fields(cls)
    names = tuple(f.name for f in fields)
    if tuple(getattr(cls, "__slots__", ())) != names or any(
            not f.init or f.kw_only or f.default_factory is not dataclasses.MISSING for f in fields):
        return cls
    env: dict[str, Any] = {}
    params, stores = [], []
    for i, f in enumerate(fields):
        env[f"_set{i}"] = getattr(cls, f.name).__set__  # the slot's member descriptor
        if f.default is dataclasses.MISSING:
            params.append(f.name)
        else:
            env[f"_def{i}"] = f.default
            params.append(f"{f.name}=_def{i}")
        stores.append(f"    _set{i}(self, {f.name})")
    src = f"def __init__(self, {', '.join(params)}):\n" + ("\n".join(stores) or "    pass") + "\n"
    exec(src, env)  # noqa: S102 - source built from the dataclass's own field names, as dataclasses does
    init = env["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__signature__ = inspect.signature(cls.__init__)
    setattr(cls, "__init__", init)  # noqa: B010 - replacing the generated method
    return cls
