"""REST API (FastAPI; OpenAPI at /docs). The lifespan owns the runtime: the control loop's thread, sockets, dashboard.

The REST server's event loop is not the control loop's: ``Runtime.start`` runs the loop on its own thread with
its own event loop (``app.LoopThread``), so a slow handler here delays other requests, never a tick.

Handlers never touch loop state: they put a typed command on the one ``CommandQueue`` and await
its ``CommandOutcome``, or read the latest immutable ``Snapshot``. Errors leave the state unchanged:

* 422: the request is invalid (pydantic bound, gain condition, trajectory limit); the message names
  the field and the bound;
* 409: valid, but unsafe or impossible now (e.g. arming when not ready, or the vehicle said no); the
  message gives the reason;
* 502: the vehicle did not answer.

Before any handler (``security.RequestGuard``, always installed): 403 for a foreign Host on loopback or a
cross-site state change, 415 for a state change that is not ``application/json``, 413 for a body over 1 MiB,
422 for a non-finite number anywhere in a body. A validation error never echoes a non-finite number or a long
input back (``validation_error_body``: JSON-safe and bounded). ``GET /state`` answers 503 with the last snapshot
once the control loop is gone (its thread or process died, or stalled): never a stale "flying, armed" as 200.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections.abc import AsyncIterator, Callable, Iterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import FastAPI, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import FileResponse, JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from controllers import trajectory as tr
from controllers.types import ControllerConfig
from groundstation import commands_api as ca
from groundstation.app import RuntimeHandle as Runtime
from groundstation.audit import FILE_NAME as AUDIT_FILE
from groundstation.audit import AuditedCommands, AuditLog, clip, refusal_record
from groundstation.commands_api import CommandOutcome, OutcomeStatus
from groundstation.security import (
    SCOPE_COMMAND_AUDITED,
    Scope,
    SecurityError,
    SecuritySettings,
    check_dashboard_bind,
    install,
)
from groundstation.settings import GainRequest, GainSettings, Settings
from groundstation.snapshot import Snapshot

log = logging.getLogger(__name__)
_SNAPSHOT = TypeAdapter(Snapshot)
_PI = math.pi


# ------------------------------------------------------------------------------------------ models
class _Req(BaseModel):
    # strict: no silent coercion ("force": 0 or "yes" is not a bool, "1.5" is not a number); found by
    # schemathesis (tests/test_fuzz_api.py). JSON arrays for tuples stay allowed (Vec3Model).
    model_config = ConfigDict(extra="forbid", strict=True)


class ArmRequest(_Req):
    force: bool = Field(False, description="skip the vehicle's pre-arm checks (the supervisor still requires ready)")


class DisarmRequest(_Req):
    force: bool = Field(False, description="disarm even in the air (motors stop!)")


class ModeRequest(_Req):
    mode: str = Field(min_length=1, max_length=32, description="ArduCopter mode name, e.g. ACRO, LAND")


class TakeoffRequest(_Req):
    altitude_m: float = Field(1.0, gt=0.2, le=10.0, description="hover height of the CoM, world ENU z, m")
    speed_m_s: float = Field(0.5, gt=0.0, le=2.0, description="peak climb speed, m/s")


class LandRequest(_Req):
    speed_m_s: float = Field(0.3, gt=0.0, le=1.5, description="peak descent speed, m/s")


Vec3Model = Annotated[tuple[float, float, float], Field(strict=False)]  # a JSON array of 3 numbers


class HoldTrajectory(_Req):
    kind: Literal["hold"] = "hold"
    p_m: Vec3Model | None = Field(None, description="point, world ENU, m (null: the current reference)")
    yaw_rad: float | None = Field(None, ge=-_PI, le=_PI, description="heading psi*, ENU, rad (null: current)")


class GotoTrajectory(_Req):
    kind: Literal["goto"] = "goto"
    target_m: Vec3Model = Field(description="target CoM position, world ENU, m")
    yaw_rad: float | None = Field(None, ge=-_PI, le=_PI, description="final heading, rad (null: current)")
    duration_s: float | None = Field(None, gt=0.0, le=600.0, description="move time, s (or give speed_m_s)")
    speed_m_s: float | None = Field(0.5, gt=0.0, le=2.0, description="peak speed, m/s (ignored with duration_s)")


class CircleTrajectory(_Req):
    kind: Literal["circle"] = "circle"
    centre_m: Vec3Model = Field(description="circle centre, world ENU, m")
    radius_m: float = Field(gt=0.0, le=5.0, description="radius, m")
    omega_rad_s: float = Field(ge=-3.0, le=3.0, description="angular speed (positive: CCW from above), rad/s")
    duration_s: float = Field(gt=0.0, le=3600.0, description="time on the circle, s")
    tilt_rad: float = Field(0.0, ge=-_PI / 2, le=_PI / 2, description="plane tilt about world x, rad")
    approach_speed_m_s: float = Field(0.5, gt=0.0, le=2.0, description="peak speed of the entry move, m/s")
    ramp_s: float = Field(0.0, ge=0.0, le=60.0, description="smooth rise and fall of the angular speed at the start "
                          "and the end, inside duration_s, s (0: the speed jumps)")


class LandTrajectory(_Req):
    kind: Literal["land"] = "land"
    speed_m_s: float = Field(0.3, gt=0.0, le=1.5, description="peak descent speed, m/s")


class ThesisSequenceTrajectory(_Req):
    kind: Literal["thesis_sequence"] = "thesis_sequence"
    leg_s: float = Field(30.0, gt=1.0, le=600.0, description="duration of each of the five legs (§11.1), s")
    smooth: bool = Field(True, description="min-jerk moves between the points (false: the thesis's steps)")
    move_s: float = Field(6.0, gt=0.5, le=60.0, description="duration of each smooth move, s")


class PlannerTrajectory(_Req):
    kind: Literal["planner"] = "planner"
    text: str = Field(min_length=1, max_length=20000, description="old GUI planner text: 'time_s: command' lines")


LegModel = Annotated[HoldTrajectory | GotoTrajectory | CircleTrajectory, Field(discriminator="kind")]


class SequenceTrajectory(_Req):
    kind: Literal["sequence"] = "sequence"
    legs: list[LegModel] = Field(min_length=1, max_length=100, description="legs flown in order")
    hold_s: list[float] | None = Field(None, description="per leg: hold time after it, s (hold legs only)")


TrajectoryRequest = Annotated[
    HoldTrajectory | GotoTrajectory | CircleTrajectory | LandTrajectory | ThesisSequenceTrajectory
    | PlannerTrajectory | SequenceTrajectory,
    Field(discriminator="kind"),
]


class ManipulatorRequest(_Req):
    arm_angle_rad: float | None = Field(None, ge=0.0, le=_PI, description="arm joint gamma (0 fwd, pi/2 down), rad")
    gripper_closed: bool | None = Field(None, description="close (true) or open (false) the gripper")
    m_load_kg: float | None = Field(None, ge=0.0, le=2.0, description="grasped load mass for the CoM model, kg")


class RobotModelRequest(_Req):
    m_vehicle_kg: float | None = Field(None, ge=0.1, le=20.0, description="vehicle with battery m_q, kg (null: keep)")
    attachment: Literal["none", "arm", "bar"] | None = Field(
        None, description="fitted under the vehicle: nothing, the arm + gripper (§9.4), the fixed bar (§11.1)")
    m_load_kg: float | None = Field(None, ge=0.0, le=2.0, description="grasped load m_L, kg (needs the arm)")
    oblivious: bool | None = Field(None, description="controller ignores arm/bar/load (§11.1 (c)); false: CoM-aware")


class MocapRequest(_Req):
    vehicle_body_id: int | None = Field(None, ge=0, le=65535, description="mocap rigid-body id of the vehicle "
                                        "(null: keep)")
    kind: Literal["udp", "qualisys", "motioncapture"] | None = Field(
        None, description="switch the mocap source (null: keep); needs address; disarmed only")
    address: str | None = Field(None, min_length=1, max_length=200,
                                description="the new source's address: udp bind host:port, qualisys QTM host[:port], "
                                            "motioncapture '<type>:<host>'")


class RecorderStartRequest(_Req):
    name: str | None = Field(None, pattern=r"^[A-Za-z0-9_.-]{1,64}$", description="file stem (null: timestamp)")


class Outcome(BaseModel):
    status: str = Field(description="ok")
    detail: str = Field(description="what was done")
    supervisor_state: str


# ------------------------------------------------------------------------------------------ helpers
def _leg_spec(m: HoldTrajectory | GotoTrajectory | CircleTrajectory) -> tr.LegSpec:
    if isinstance(m, HoldTrajectory):
        return tr.HoldSpec(m.p_m, m.yaw_rad)
    if isinstance(m, GotoTrajectory):
        return tr.GotoSpec(m.target_m, m.yaw_rad, m.duration_s, m.speed_m_s)
    return tr.CircleSpec(m.centre_m, m.radius_m, m.omega_rad_s, m.duration_s, m.tilt_rad, m.approach_speed_m_s,
                         m.ramp_s)


def trajectory_spec(m: Any) -> tr.TrajectorySpec:
    """REST model -> ``controllers.trajectory`` spec."""
    if isinstance(m, HoldTrajectory | GotoTrajectory | CircleTrajectory):
        return _leg_spec(m)
    if isinstance(m, LandTrajectory):
        return tr.LandSpec(speed_m_s=m.speed_m_s)
    if isinstance(m, ThesisSequenceTrajectory):
        return tr.ThesisSequenceSpec(m.leg_s, m.smooth, m.move_s)
    if isinstance(m, PlannerTrajectory):
        return tr.PlannerTextSpec(m.text)
    legs: list[tr.LegSpec] = []
    for i, leg in enumerate(m.legs):
        spec = _leg_spec(leg)
        if isinstance(spec, tr.HoldSpec):
            hold = m.hold_s[i] if m.hold_s is not None and i < len(m.hold_s) else (
                math.inf if i == len(m.legs) - 1 else 0.0)
            spec = tr.HoldSpec(spec.p_m, spec.yaw_rad, hold)
        legs.append(spec)
    return tr.SequenceSpec(tuple(legs))


def _reply(runtime: Runtime, out: CommandOutcome) -> JSONResponse:
    state = out.supervisor_state or runtime.loop.latest().supervisor.state.value
    if out.status is OutcomeStatus.OK:
        return JSONResponse({"status": "ok", "detail": out.detail, "supervisor_state": state})
    if out.status is OutcomeStatus.REFUSED:
        return JSONResponse({"detail": out.detail, "supervisor_state": state}, status_code=409)
    if out.status is OutcomeStatus.INVALID:
        return JSONResponse({"detail": [{"loc": ["body", out.field or "body"], "msg": out.detail,
                                         "type": "value_error"}]}, status_code=422)
    return JSONResponse({"detail": out.detail, "supervisor_state": state}, status_code=502)


_CMD_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {"model": Outcome},
    400: {"description": "the body is not valid JSON; state unchanged"},
    401: {"description": "the API token is needed (Authorization: Bearer <token>); state unchanged"},
    403: {"description": "cross-site request, or a Host not allowed (DNS rebinding); state unchanged"},
    409: {"description": "unsafe or impossible now (or the vehicle refused); state unchanged"},
    413: {"description": "request body over 1 MiB; state unchanged"},
    415: {"description": "not Content-Type: application/json; state unchanged"},
    422: {"description": "invalid (names the field and bound), or a non-finite number; state unchanged"},
    502: {"description": "the vehicle did not answer"},
}


def _safe(x: Any, depth: int = 0) -> Any:
    """JSON-safe and bounded: non-finite floats as text, long strings and inputs clipped, objects as text."""
    if depth > 6:
        return "..."
    if isinstance(x, dict):
        return {str(k): _safe(v, depth + 1) for k, v in list(x.items())[:20]}
    if isinstance(x, list | tuple):
        return [_safe(v, depth + 1) for v in list(x)[:20]]
    if isinstance(x, float):
        return x if math.isfinite(x) else repr(x).replace("inf", "Infinity").replace("nan", "NaN")
    if isinstance(x, bool) or x is None:
        return x
    if isinstance(x, int):
        return x if abs(x) < 1 << 63 else clip(str(x), 40)
    return clip(x if isinstance(x, str) else str(x))


def _wire_schema(x: Any) -> Any:
    """The snapshot's JSON schema as its JSON is sent: a float NaN/Infinity (not available) goes out as null, so
    every number may be null, and a non-finite default is null (a schema with NaN in it is not JSON at all)."""
    if isinstance(x, dict):
        out = {k: _wire_schema(v) for k, v in x.items()}
        if out.get("type") == "number":
            out["type"] = ["number", "null"]
        return out
    if isinstance(x, list):
        return [_wire_schema(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def validation_error_body(errors: Any) -> dict[str, Any]:
    """FastAPI's 422 body (``{"detail": [{"loc", "msg", "type", "input", "ctx"}...]}``), JSON-safe and bounded:
    the default handler JSON-encodes the bad input itself, and NaN/Infinity there made it a 500 (issue 16)."""
    out = []
    for e in list(errors)[:20]:
        d: dict[str, Any] = dict(e) if isinstance(e, dict) else {"msg": str(e)}
        if "input" in d:
            d["input"] = _safe(d["input"])
        ctx = d.get("ctx")
        if isinstance(ctx, dict):  # values may be exceptions (a validator's ValueError): as text
            d["ctx"] = {str(k): _safe(v if isinstance(v, int | float | str | bool) or v is None else str(v))
                        for k, v in ctx.items()}
        elif ctx is not None:
            d["ctx"] = _safe(str(ctx))
        d.pop("url", None)
        out.append({str(k): _safe(v) if k not in ("input", "ctx") else v for k, v in d.items()})
    return {"detail": out}


def _rt(request: Request) -> Runtime:
    rt: Runtime | None = getattr(request.app.state, "runtime", None)
    if rt is None:
        raise HTTPException(503, "runtime not started")
    return rt


class _JsonCache:
    """The latest snapshot's JSON, serialised once however many clients read it (found by the load test,
    docs/reliability.md: 50 REST + 20 telemetry clients serialising each snapshot themselves saturated the
    event loop the control loop runs on). Keyed on the snapshot object itself (immutable); one entry."""

    def __init__(self) -> None:
        self._entry: tuple[Snapshot | None, bytes] = (None, b"")

    def get(self, s: Snapshot) -> bytes:
        snap, data = self._entry  # one tuple read: consistent from any thread
        if snap is s:
            return data
        data = _SNAPSHOT.dump_json(s)
        self._entry = (s, data)
        return data


_JSON = _JsonCache()


def _snapshot_json(s: Snapshot) -> bytes:
    return _JSON.get(s)


# ------------------------------------------------------------------------------------------ app
def create_app(make_runtime: Callable[[], Runtime], start_dashboard: bool = False,
               security: SecuritySettings | None = None, host: str = "127.0.0.1",
               dashboard_options: dict[str, Any] | None = None) -> FastAPI:
    """The FastAPI app. ``make_runtime`` is called in the lifespan (so sockets open with the server).

    ``start_dashboard``: the lifespan starts ``web.dashboard`` (``dashboard_options`` go to its ``start``,
    e.g. ``simulator=``); if it cannot (port taken, ...), start-up fails: the runtime is stopped again, the
    error is kept in ``app.state.startup_error`` and raised (uvicorn then exits), never a REST-only fallback.

    ``security`` (groundstation/security.py) installs the token/CORS policy for a server bound on ``host``
    (raises ``InsecureBindError`` for a bind it refuses). Every command is audited (``data_dir/audit.jsonl``).
    """

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        rt = make_runtime()
        audit = AuditLog(rt.settings.data_dir / AUDIT_FILE)
        app.state.audit = audit
        await rt.start()
        app.state.runtime = rt
        if start_dashboard:
            try:
                app.state.dashboard = start_dashboard_for(rt, audit, dashboard_options or {})
                rt.boost_other_threads()  # its threads too (loop.realtime_priority - 1; Runtime.boost_other_threads)
            except Exception as exc:
                app.state.startup_error = exc
                app.state.runtime = None
                await rt.stop(land_first=True, land_timeout_s=10.0)  # nothing flies yet: a quick stop
                audit.close()
                raise
        try:
            yield
        finally:
            app.state.runtime = None
            for extra in rt.extras:
                stop = getattr(extra, "stop", None)
                if callable(stop):
                    with contextlib.suppress(Exception):
                        res = stop()
                        if asyncio.iscoroutine(res):
                            await res
            await rt.stop(land_first=True)
            audit.close()

    app = FastAPI(title="Aerial-manipulator ground station", version="0.1.0", lifespan=lifespan,
                  description="Control, telemetry and recording. All units SI; frames world ENU / body FLU.")

    def on_refusal(scope: Scope, status: int, reason: str) -> None:
        audit: AuditLog | None = getattr(app.state, "audit", None)
        if audit is None:
            return
        hdrs = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        client = scope.get("client") or ("?", 0)
        what = str(scope.get("method", "WS")) if scope["type"] == "http" else "WS"
        audit.record_refusal(refusal_record(time.time(), f"rest {client[0]} {what} {scope.get('path', '')}",
                                            status, reason, hdrs.get("origin"), hdrs.get("user-agent"),
                                            hdrs.get("host")))

    # the guard (Host, cross-site, JSON only, body size, non-finite numbers, refusal audit) is always installed
    install(app, security if security is not None else SecuritySettings(), host, on_refusal=on_refusal)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse(validation_error_body(exc.errors()), status_code=422)

    def openapi() -> dict[str, Any]:
        """The schema, with the snapshot's models under components/schemas (where its $refs point)."""
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
        snap = _wire_schema(_SNAPSHOT.json_schema(ref_template="#/components/schemas/{model}"))
        defs = snap.pop("$defs", {})
        comps = schema.setdefault("components", {}).setdefault("schemas", {})
        for name, d in defs.items():
            comps.setdefault(name, d)
        comps.setdefault("Snapshot", snap)
        content = schema["paths"]["/state"]["get"]["responses"]["200"]["content"]["application/json"]
        content["schema"] = {"$ref": "#/components/schemas/Snapshot"}
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]

    async def run(request: Request, cmd: ca.Command) -> JSONResponse:
        rt = _rt(request)
        client = request.client.host if request.client else "?"
        request.scope[SCOPE_COMMAND_AUDITED] = True  # the command record covers this request, refused or not
        audited = AuditedCommands(rt.commands, request.app.state.audit,
                                  f"rest {client} {request.method} {request.url.path}")
        return _reply(rt, await audited.call(cmd, timeout_s=10.0))

    @app.get("/health", summary="liveness: loop ticking, supervisor state")
    async def health(request: Request) -> dict[str, Any]:
        rt = _rt(request)
        s = rt.loop.latest()
        failure = rt.failure()
        if failure:  # the loop's thread or process died: nothing flies the vehicle (its RC timeout will)
            return JSONResponse({"status": "failed", "detail": failure, "ticks": s.seq,  # type: ignore[return-value]
                                 "supervisor_state": s.supervisor.state.value}, status_code=503)
        grant = getattr(rt, "scheduling", None)  # what the OS granted the loop, what it refused and how to allow it
        return {"status": "ok", "ticks": s.seq, "t_s": s.t_s, "supervisor_state": s.supervisor.state.value,
                "link_connected": s.link.connected, "mocap_frames": s.mocap.frames,
                "scheduling": grant.as_dict() if grant is not None else None}

    @app.get("/state", summary="latest snapshot (SI units, ENU/FLU; null = not available)",
             responses={200: {"content": {"application/json": {"schema": {}}}},  # Snapshot: see openapi()
                        503: {"description": "the control loop is gone (died or stalled): 'detail' says why, "
                                             "'last_snapshot' is what it published last (stale: the vehicle "
                                             "may have landed since)"}})
    async def state(request: Request) -> Response:
        rt = _rt(request)
        failure = rt.failure()
        if failure:  # never a stale "flying, armed" as if it were now (issue 16)
            last = _snapshot_json(rt.loop.latest()).decode()
            body = f'{{"status":"stale","detail":{json.dumps(failure)},"last_snapshot":{last}}}'
            return Response(body, status_code=503, media_type="application/json")
        return Response(_snapshot_json(rt.loop.latest()), media_type="application/json")

    @app.websocket("/telemetry")
    async def telemetry(ws: WebSocket, rate_hz: float = 10.0) -> None:
        """Snapshots at ``rate_hz`` (bounded by settings.api.telemetry_rate_max_hz) until the client leaves."""
        rt: Runtime | None = getattr(ws.app.state, "runtime", None)
        await ws.accept()
        if rt is None or not (math.isfinite(rate_hz) and rate_hz > 0):
            await ws.close(code=1008, reason="rate_hz must be > 0")
            return
        period = 1.0 / min(rate_hz, rt.settings.api.telemetry_rate_max_hz)
        last_seq = -1
        try:
            while True:
                s = rt.loop.latest()
                failure = rt.failure()
                if failure:  # the loop is gone: say so and close, never stream its last snapshot as current
                    await ws.send_text(json.dumps({"status": "stale", "detail": failure}))
                    await ws.close(code=1011, reason="control loop gone")
                    return
                if s.seq != last_seq:
                    await ws.send_text(_snapshot_json(s).decode())
                    last_seq = s.seq
                await asyncio.sleep(period)
        except (WebSocketDisconnect, RuntimeError):
            return

    @app.post("/arm", responses=_CMD_RESPONSES, summary="arm with the throttle held low (needs 'ready')")
    async def arm(request: Request, body: ArmRequest | None = None) -> JSONResponse:
        return await run(request, ca.Arm((body or ArmRequest()).force))

    @app.post("/disarm", responses=_CMD_RESPONSES, summary="disarm (refused in the air unless force)")
    async def disarm(request: Request, body: DisarmRequest | None = None) -> JSONResponse:
        return await run(request, ca.Disarm((body or DisarmRequest()).force))

    @app.post("/mode", responses=_CMD_RESPONSES, summary="set the vehicle's flight mode")
    async def mode(request: Request, body: ModeRequest) -> JSONResponse:
        return await run(request, ca.SetMode(body.mode))

    @app.post("/takeoff", responses=_CMD_RESPONSES, summary="take off vertically and hover (needs 'armed')")
    async def takeoff(request: Request, body: TakeoffRequest | None = None) -> JSONResponse:
        b = body or TakeoffRequest()
        return await run(request, ca.Takeoff(b.altitude_m, b.speed_m_s))

    @app.post("/land", responses=_CMD_RESPONSES, summary="land vertically below the current reference")
    async def land(request: Request, body: LandRequest | None = None) -> JSONResponse:
        return await run(request, ca.Land((body or LandRequest()).speed_m_s))

    @app.get("/controller", summary="controller variant and gains")
    async def get_controller(request: Request) -> GainSettings:
        s = _rt(request).loop.latest()
        g, c = s.gains, s.controller
        return GainSettings(kb=g.kb, ks=g.ks, kn=g.kn, ky=g.ky, k_i=g.k_i, k_tilde=g.k_tilde, c_tilde=g.c_tilde,
                            k1=g.k1, k2=g.k2, delta_max_m_s2=g.delta_max_m_s2, omega_y_max_rad_s=g.omega_y_max_rad_s,
                            variant=c.variant, integral_enabled=c.integral_enabled,
                            omega_star_mode=c.omega_star_mode, heading_enabled=c.heading_enabled)

    @app.put("/controller", responses=_CMD_RESPONSES,
             summary="set variant + gains (validated: sigma~ <= 1, [4.2.36]); in flight delta-hat carries over")
    async def put_controller(request: Request, body: GainRequest) -> JSONResponse:
        cfg: ControllerConfig = body.controller_config()
        return await run(request, ca.SetGains(body.flight_gains(), cfg))

    @app.post("/controller/reset_integral", responses=_CMD_RESPONSES,
              summary="delta-hat := 0 (in flight only while |delta-hat| <= 0.5 m/s^2: it holds the hover correction)")
    async def reset_integral(request: Request) -> JSONResponse:
        return await run(request, ca.ResetIntegral())

    @app.get("/model", summary="the CoM model in use [10.2.2]: vehicle mass, arm/bar, load, oblivious")
    async def get_model(request: Request) -> dict[str, Any]:
        s = _rt(request).loop.latest()
        m = s.model
        attachment = "arm" if m.arm is not None else ("bar" if m.bar is not None else "none")
        return {"m_vehicle_kg": m.m_vehicle_kg, "attachment": attachment, "m_load_kg": m.m_load_kg,
                "oblivious": m.oblivious, "arm_angle_rad": m.arm_angle_rad, "m_total_kg": s.m_total_kg}

    @app.put("/model", responses=_CMD_RESPONSES,
             summary="change the CoM model (validated; applied at once while disarmed, 409 while armed)")
    async def put_model(request: Request, body: RobotModelRequest) -> JSONResponse:
        att = None if body.attachment is None else ca.Attachment(body.attachment)
        return await run(request, ca.SetRobotModel(body.m_vehicle_kg, att, body.m_load_kg, body.oblivious))

    @app.post("/link/reconnect", responses=_CMD_RESPONSES,
              summary="close and reopen the MAVLink connection (409 while armed)")
    async def link_reconnect(request: Request) -> JSONResponse:
        return await run(request, ca.ReconnectLink())

    @app.post("/trajectory", responses=_CMD_RESPONSES,
              summary="fly a trajectory from the current reference (refused outside the fence or if it breaks "
                      "[4.2.36])")
    async def trajectory(request: Request, body: TrajectoryRequest) -> JSONResponse:
        return await run(request, ca.FlyTrajectory(trajectory_spec(body)))

    @app.put("/manipulator", responses=_CMD_RESPONSES, summary="arm joint angle, gripper, load mass")
    async def manipulator(request: Request, body: ManipulatorRequest) -> JSONResponse:
        return await run(request, ca.SetManipulator(body.arm_angle_rad, body.gripper_closed, body.m_load_kg))

    @app.get("/mocap", summary="mocap source, configured bodies and stats")
    async def get_mocap(request: Request) -> dict[str, Any]:
        rt = _rt(request)
        s = rt.loop.latest()
        st = s.mocap
        cfg = rt.loop.mocap_config
        return {"source": s.mocap_source, "kind": cfg.kind.value, "address": cfg.address,
                "vehicle_body_id": s.vehicle_body_id,
                "bodies": [b.model_dump(mode="json") for b in rt.settings.mocap.bodies],
                "stats": json.loads(TypeAdapter(type(st)).dump_json(st))}

    @app.put("/mocap", responses=_CMD_RESPONSES,
             summary="switch the mocap source (kind + address) and/or the vehicle's rigid body (not while armed)")
    async def put_mocap(request: Request, body: MocapRequest) -> JSONResponse:
        if (body.kind is None) != (body.address is None) or (body.kind is None and body.vehicle_body_id is None):
            loc = "address" if body.kind is not None and body.address is None else "kind"
            return JSONResponse({"detail": [{"loc": ["body", loc], "type": "value_error",
                                             "msg": "give kind and address together, and/or vehicle_body_id"}]},
                                status_code=422)
        if body.kind is not None and body.address is not None:
            out = await run(request, ca.SetMocapSource(body.kind, body.address))
            if out.status_code != 200 or body.vehicle_body_id is None:
                return out
        assert body.vehicle_body_id is not None
        return await run(request, ca.SetMocapBody(body.vehicle_body_id))

    @app.post("/recorder/start", responses=_CMD_RESPONSES, summary="start a CSV recording")
    async def recorder_start(request: Request, body: RecorderStartRequest | None = None) -> JSONResponse:
        return await run(request, ca.RecorderStart((body or RecorderStartRequest()).name))

    @app.post("/recorder/stop", responses=_CMD_RESPONSES, summary="stop; summary + plots are written after")
    async def recorder_stop(request: Request) -> JSONResponse:
        return await run(request, ca.RecorderStop())

    # File I/O: plain ``def`` handlers run in the threadpool, so a data directory with hundreds of recordings
    # cannot stall the control loop's event loop (it did: 640 ms, tests/test_load.py::test_slow_handlers)
    @app.get("/recorder", summary="recorder status and the recordings in the data directory")
    def recorder_list(request: Request) -> dict[str, Any]:
        rt = _rt(request)
        st = rt.recorder.status()
        files = []
        for p in rt.recorder.list():
            summ = p.with_suffix("").as_posix() + ".summary.json"
            summary = None
            with contextlib.suppress(OSError, ValueError):
                summary = json.loads(Path(summ).read_text())
            files.append({"name": p.name, "bytes": p.stat().st_size, "summary": summary,
                          "plot": p.with_suffix(".png").name if p.with_suffix(".png").is_file() else None})
        return {"recording": st.recording, "path": st.path, "rows": st.rows, "dropped_rows": st.dropped_rows,
                "error": st.error, "files": files}

    @app.get("/recorder/{name}", summary="download a recording (csv), its plot (png) or summary (json)",
             responses={404: {"description": "no such file in the data directory"}})
    def recorder_download(request: Request, name: str) -> FileResponse:
        p = _rt(request).recorder.path_of(name)
        if p is None or p.name == AUDIT_FILE or p.name.startswith("audit."):  # the audit log is not served
            raise HTTPException(404, f"no recording file named {name!r}")
        media = {".csv": "text/csv", ".png": "image/png", ".json": "application/json"}.get(p.suffix,
                                                                                            "application/octet-stream")
        return FileResponse(p, media_type=media, filename=p.name)

    # ------------------------------------------------------------------ tasks (docs/runtime.md §Tasks)
    @app.get("/tasks", summary="the registered tasks, each with its parameter JSON schema")
    async def tasks_list(request: Request) -> list[dict[str, Any]]:
        return [{"name": t.name, "description": t.description, "params_schema": t.params_schema}
                for t in _rt(request).loop.tasks.list()]

    @app.get("/tasks/status", summary="the active (or last) task: name, status, phase, progress, pause, events")
    async def tasks_status(request: Request) -> dict[str, Any]:
        out: dict[str, Any] = json.loads(TypeAdapter(type(_rt(request).loop.latest().task)).dump_json(
            _rt(request).loop.latest().task))
        return out

    @app.post("/tasks/pause", responses=_CMD_RESPONSES, summary="pause the task: hold position")
    async def tasks_pause(request: Request) -> JSONResponse:
        return await run(request, ca.PauseTask())

    @app.post("/tasks/resume", responses=_CMD_RESPONSES, summary="resume the paused task's current phase")
    async def tasks_resume(request: Request) -> JSONResponse:
        return await run(request, ca.ResumeTask())

    @app.post("/tasks/abort", responses=_CMD_RESPONSES,
              summary="abort: hover in place, land after the timeout; a second abort lands at once")
    async def tasks_abort(request: Request) -> JSONResponse:
        return await run(request, ca.AbortTask())

    @app.post("/tasks/{name}/start", responses=_CMD_RESPONSES,
              summary="start a task with parameters (422: unknown task / bad params / unreachable; 409: not now)")
    async def tasks_start(request: Request, name: str, body: dict[str, Any] | None = None) -> JSONResponse:
        return await run(request, ca.StartTask(name, dict(body or {})))

    @app.get("/settings", summary="the settings in use (read-only)")
    async def settings_view(request: Request) -> dict[str, Any]:
        return _rt(request).settings.model_dump(mode="json")

    return app


def start_dashboard_for(rt: Runtime, audit: AuditLog, options: dict[str, Any]) -> Any:
    """Start ``web.dashboard`` on the runtime (snapshots in, audited commands out, like REST) and return its
    handle (also appended to ``rt.extras``, whose ``stop`` the lifespan calls). Raises what ``start`` raises,
    e.g. ``web.dashboard.DashboardPortError`` when the configured port is taken."""
    from web import dashboard

    handle = dashboard.start(snapshots=rt.loop, commands=AuditedCommands(rt.commands, audit, "dashboard"),
                             settings=rt.settings, tasks=rt.loop.tasks, recordings=rt.recorder, **options)
    rt.extras.append(handle)
    return handle




def run_server(settings: Settings, make_runtime: Callable[[], Runtime], dashboard: bool = True,
               banner: Callable[[str], None] | None = None, dashboard_options: dict[str, Any] | None = None) -> int:
    """Serve REST (+dashboard) until Ctrl-C/SIGTERM; the lifespan then lands and disarms before exit.

    Returns 0 after a clean run, 2 for a refused configuration (insecure bind, dashboard port taken, checked
    before anything starts), 1 when start-up failed (e.g. the dashboard port was taken meanwhile); the
    reason goes to ``banner``.

    Signals are handled here, not by uvicorn or asyncio.run (either would cancel the lifespan, and so
    the landing): the first Ctrl-C/SIGTERM asks the server to stop, which runs the lifespan shutdown
    (land, disarm, stop); a third one forces the exit.
    """
    import signal

    import uvicorn

    class _Server(uvicorn.Server):
        @contextlib.contextmanager
        def capture_signals(self) -> Iterator[None]:  # we install our own handlers
            yield

    from web.dashboard import DashboardPortError, ensure_port_free

    say = banner or (lambda line: None)
    try:
        if dashboard:
            check_dashboard_bind(settings.api.dashboard_bind_host(), settings.api.security)  # token proxy?
            ensure_port_free(settings.api.dashboard_bind_host(), settings.api.dashboard_port)  # fail before start
        app = create_app(make_runtime, start_dashboard=dashboard, security=settings.api.security,
                         host=settings.api.host, dashboard_options=dashboard_options)
    except (SecurityError, DashboardPortError) as exc:
        log.error("%s", exc)
        say(f"refused: {exc}")
        return 2
    config = uvicorn.Config(app, host=settings.api.host, port=settings.api.port, log_level="warning",
                            lifespan="on", ws="auto")
    server = _Server(config)
    hits = {"n": 0}

    def on_signal() -> None:
        hits["n"] += 1
        if hits["n"] == 1:  # land with REST and the dashboard still up, then stop (groundstation/shutdown.py)
            asyncio.get_running_loop().create_task(_land_then_exit(), name="gs-land-before-exit")
        elif hits["n"] >= 3:
            say("forced exit")
            server.force_exit = True
            for task in asyncio.all_tasks():
                task.cancel()

    async def _land_then_exit() -> None:
        from groundstation.shutdown import land_before_exit, needs_landing

        rt = getattr(app.state, "runtime", None)
        try:
            if rt is not None and needs_landing(rt.loop.latest()):
                say("stopping: landing and disarming first; the dashboard and REST stay up until the vehicle is "
                    "disarmed (Ctrl-C twice more to force)")
                cmds = AuditedCommands(rt.commands, app.state.audit, "shutdown (Ctrl-C)")
                if await land_before_exit(rt.loop.latest, cmds, say=say):
                    say("vehicle disarmed: stopping")
            else:
                say("stopping (the vehicle is disarmed)")
        finally:
            server.should_exit = True

    async def main() -> None:
        aloop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                aloop.add_signal_handler(sig, on_signal)
        serve = asyncio.create_task(server.serve())
        while not server.started and not serve.done():
            await asyncio.sleep(0.05)
        if server.started:
            port = settings.api.port
            with contextlib.suppress(AttributeError, IndexError, OSError):  # the port really bound (0: any free port)
                port = server.servers[0].sockets[0].getsockname()[1]
            say(f"REST:      http://{settings.api.host}:{port}  (OpenAPI: /docs)")
            handle = getattr(app.state, "dashboard", None)
            if handle is not None:
                say(f"dashboard: {handle.url}")
        with contextlib.suppress(asyncio.CancelledError):
            await serve

    asyncio.run(main())
    if not server.started:
        err = getattr(app.state, "startup_error", None)
        say(f"start-up failed: {err}" if err is not None else "start-up failed (see the log)")
        return 1
    return 0


__all__ = ["create_app", "run_server", "trajectory_spec"]
