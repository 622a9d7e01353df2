"""Tasks run by the control loop (docs/runtime.md §Tasks): the registry and the built-in tasks."""

from __future__ import annotations

from groundstation.snapshot import SupervisorState
from groundstation.tasks.base import (
    BodyObs,
    BodyRole,
    Task,
    TaskContext,
    TaskInfo,
    TaskInputs,
    TaskOutputs,
    TaskParamError,
    TaskRefused,
    TaskRegistry,
    TaskRunner,
    TaskStatus,
)
from groundstation.tasks.flights import (
    FlightTestParams,
    InspectionParams,
    TakeoffHoverLandParams,
    make_flight_test,
    make_inspection,
    make_takeoff_hover_land,
)
from groundstation.tasks.pick_and_place import PickAndPlaceParams, make_pick_and_place


def default_registry() -> TaskRegistry:
    """The built-in tasks (the thesis's "dictionary of tasks")."""
    reg = TaskRegistry()
    reg.register("pick_and_place", "§10.3/§11.2: pick the load (mocap body or pick_m), place it on the target "
                 "(mocap body or place_m), return home and land", PickAndPlaceParams, make_pick_and_place)
    reg.register("takeoff_hover_land", "take off, hover for hover_s, land and disarm", TakeoffHoverLandParams,
                 make_takeoff_hover_land)
    reg.register("flight_test_11_1", "the §11.1 flight test: (0,0,2), (0,1,2), (1,-1,2), circle, back; then land",
                 FlightTestParams, make_flight_test)
    reg.register("inspection_circle", "circle a point facing it, the arm pointing at it (gamma); then hold",
                 InspectionParams, make_inspection, frozenset({SupervisorState.FLYING}))
    return reg


__all__ = ["BodyObs", "BodyRole", "Task", "TaskContext", "TaskInfo", "TaskInputs", "TaskOutputs", "TaskParamError",
           "TaskRefused", "TaskRegistry", "TaskRunner", "TaskStatus", "default_registry"]
