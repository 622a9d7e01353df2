"""``controllers._fastinit``: ``fast_init`` keeps a frozen dataclass's ``__init__`` contract (signature, defaults,
factories, ``__post_init__``, errors, frozenness) and is installed on the per-tick messages; ``fast_constructor``
builds what the class builds."""

from __future__ import annotations

import dataclasses
import inspect
import math
import random
from dataclasses import dataclass, field

import pytest

from controllers._fastinit import fast_constructor, fast_init
from controllers.types import ControlFlags, ControlOutput, FlightState, Setpoint
from groundstation.estimator import VehicleEstimate
from groundstation.interfaces import LinkStatus, RateThrustCommand
from groundstation.messages import MocapFrame, MocapPose
from groundstation.supervisor import Action, ActionKind, ControlMode, Decision, SupervisorInputs


def _pair(post_init: bool = False) -> tuple[type, type]:
    """The same frozen slotted dataclass twice: the stock one and the ``fast_init`` one."""

    def make() -> type:
        @dataclass(frozen=True, slots=True)
        class Msg:
            a: float
            b: tuple[int, ...] = (1, 2)
            c: list[int] = field(default_factory=list)
            d: str = "x"

            if post_init:
                def __post_init__(self) -> None:
                    if self.a < 0:
                        raise ValueError("a < 0")

        return Msg

    return make(), fast_init(make())


@pytest.mark.parametrize("post_init", [False, True])
def test_fast_init_builds_what_the_dataclass_builds(post_init: bool) -> None:
    stock, fast = _pair(post_init)
    assert getattr(fast.__init__, "__fast_init__", False)
    assert inspect.signature(fast) == inspect.signature(stock)
    calls: list[tuple[tuple[object, ...], dict[str, object]]] = [
        ((1.0,), {}), ((2.0, (3,)), {}), ((3.0, (), [4], "y"), {}), ((), {"a": 4.0, "d": "z"}),
        ((5.0,), {"c": [1, 2]}), ((), {"d": "w", "c": [], "b": (), "a": 6.0})]
    for args, kw in calls:
        s, f = stock(*args, **kw), fast(*args, **kw)
        assert dataclasses.astuple(s) == dataclasses.astuple(f)
    assert fast(1.0).c is not fast(1.0).c  # a fresh default per instance, as default_factory
    for args, kw in [((), {}), ((1.0, (), [], "x", 5), {}), ((1.0,), {"a": 2.0}), ((1.0,), {"e": 1})]:
        with pytest.raises(TypeError):
            stock(*args, **kw)
        with pytest.raises(TypeError):
            fast(*args, **kw)
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast(1.0).a = 2.0  # type: ignore[misc]
    if post_init:
        with pytest.raises(ValueError, match="a < 0"):
            fast(-1.0)


def test_fast_init_leaves_classes_it_does_not_fit() -> None:
    @dataclass(frozen=True)  # no slots
    class NoSlots:
        a: float

    @dataclass(frozen=True, slots=True, kw_only=True)
    class KwOnly:
        a: float

    for cls in (NoSlots, KwOnly):
        init = cls.__init__
        assert fast_init(cls) is cls and cls.__init__ is init


@pytest.mark.parametrize("cls", [Setpoint, FlightState, ControlFlags, ControlOutput, VehicleEstimate, LinkStatus,
                                 RateThrustCommand, MocapPose, MocapFrame, Action, SupervisorInputs, Decision])
def test_per_tick_messages_have_the_fast_init(cls: type) -> None:
    assert getattr(cls.__init__, "__fast_init__", False), cls


def test_per_tick_messages_keep_their_defaults() -> None:
    assert Setpoint() == Setpoint((0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, 0.0, 0.0)
    st = LinkStatus()
    assert (st.connected, st.heartbeat_age_s, st.mode, st.statustext, st.last_pwm_us) == (False, math.inf,
                                                                                          "UNKNOWN", (), ())
    assert math.isnan(st.battery_v)
    assert RateThrustCommand((0.1, 0.2, 0.3), 5.0) == RateThrustCommand((0.1, 0.2, 0.3), 5.0, None, None)
    d = Decision(ControlMode.OFF)
    assert d.actions == () and d.events == ()
    a = Action(ActionKind.DISARM, "why")
    assert a.point_m is None
    inp = SupervisorInputs(1.0, True, False, 0.5)
    assert (inp.preflight_problems, inp.com_p_m, inp.tilt_rad, inp.fault) == ((), None, 0.0, "")
    out = ControlOutput(1.0, 2.0, *((0.0, 0.0, 1.0),) * 6, 0.1, 0.2, (0.0,) * 3, (0.0,) * 3)
    assert out.flags == ControlFlags()


def test_fast_constructor_equals_the_class() -> None:
    rng = random.Random(3)
    make = fast_constructor(FlightState, 3)
    assert make is not FlightState
    for _ in range(50):
        v = tuple(rng.random() for _ in range(3))
        R = (v, v, v)
        assert make(v, v, R) == FlightState(v, v, R)
    assert fast_constructor(FlightState, 2) is FlightState  # not every field: the safe path
