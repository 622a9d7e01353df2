"""``controllers._fastinit.fast_init`` on the simulator's per-frame value classes: their dataclass contract is kept.

The decorated ``__init__`` must store exactly what the dataclass's own would (positional, keyword, defaults),
keep the signature, and leave the instances frozen, comparable and hashable; classes it does not fit are
returned untouched.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any

import pytest

from controllers._fastinit import fast_init
from groundstation.sim.autopilot import PassFlags
from groundstation.sim.interface import BodyPose, FlightInputs, PhysicsState, ServoInputs
from groundstation.sim.mocap_stream import CapturedFrame

CLASSES = (FlightInputs, ServoInputs, PhysicsState, BodyPose, PassFlags, CapturedFrame)


def _reference(cls: type) -> Any:
    """The same fields as a plain frozen, slotted dataclass (its generated ``__init__``)."""
    spec = [(f.name, f.type, dataclasses.field(default=f.default)) if f.default is not dataclasses.MISSING
            else (f.name, f.type) for f in dataclasses.fields(cls)]
    return dataclasses.make_dataclass("Ref" + cls.__name__, spec, frozen=True, slots=True)


def _values(cls: type, salt: int) -> list[Any]:
    return [(salt, f.name, k) for k, f in enumerate(dataclasses.fields(cls))]  # distinct, hashable


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_fast_init_stores_what_the_dataclass_init_stores(cls: type) -> None:
    assert cls.__init__.__code__.co_filename == "<string>"  # the decorator applied (plain fields, slots)
    ref = _reference(cls)
    assert inspect.signature(cls.__init__) == inspect.signature(ref.__init__)
    names = [f.name for f in dataclasses.fields(cls)]
    for salt in range(3):
        vals = _values(cls, salt)
        a, b = cls(*vals), ref(*vals)
        assert dataclasses.astuple(a) == dataclasses.astuple(b) == tuple(vals)
        assert cls(**dict(zip(names, vals, strict=True))) == a and hash(cls(*vals)) == hash(a)
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(a, names[0], None)
    required = [f for f in dataclasses.fields(cls) if f.default is dataclasses.MISSING]
    got = cls(*_values(cls, 9)[: len(required)])  # the defaults fill the rest, as the reference's do
    want = ref(*_values(cls, 9)[: len(required)])
    assert dataclasses.astuple(got) == dataclasses.astuple(want)
    with pytest.raises(TypeError):
        cls(*_values(cls, 0), "one too many")
    if required:
        with pytest.raises(TypeError):
            cls()


def test_fast_init_keeps_validation_and_leaves_unslotted_classes() -> None:
    """(The general contract is tests/test_fastinit.py's; here the two cases a simulator value class could hit.)"""

    @fast_init
    @dataclasses.dataclass(frozen=True, slots=True)
    class WithPostInit:
        x: int

        def __post_init__(self) -> None:
            if self.x < 0:
                raise ValueError("x")

    @dataclasses.dataclass(frozen=True)
    class NoSlots:
        x: int

    init = NoSlots.__init__
    assert fast_init(NoSlots) is NoSlots and NoSlots.__init__ is init
    assert WithPostInit(1).x == 1
    with pytest.raises(ValueError):
        WithPostInit(-1)
