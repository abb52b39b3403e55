"""The experiment server: REST API under ``/api`` and the live stream (see ``docs/api.md``).

``create_app(db_path)`` builds the FastAPI app; its lifespan starts the run store's writer
(marking runs left ``running`` by a dead server as ``interrupted``) and, at shutdown, stops
every session and flushes the store. Every invalid input gets a 4xx whose body names the
field: ``{"detail": [{"loc": ["body", "gains", "kp"], "msg": "...", "type": "..."}]}``.
"""

from __future__ import annotations

import asyncio
import hmac
import logging
import math
import os
import re
from contextlib import asynccontextmanager
from datetime import UTC, datetime
from typing import Annotated, Any, Literal

import anyio
import numpy as np
from fastapi import Depends, FastAPI, Path, Query, Request, WebSocket
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field, StringConstraints
from starlette.exceptions import HTTPException as StarletteHTTPException

from softpneu.controllers import CONTROLLERS, PLANTS
from softpneu.params import PRESETS, Params
from softpneu.scenarios import SCENARIOS

from .errors import Conflict, FieldError, NotFound, detail
from .runs import differing, metrics_side_by_side, samples_csv
from .sessions import (
    DISTURBANCES,
    LOOPS,
    MAX_RATE,
    RIGS,
    Session,
    SessionManager,
    build_params,
    build_spec,
    fits_float,
    rig_defaults,
)
from .store import RUN_STATUSES, Store, float_list, jsonsafe
from .sweeps_api import sweeps_router
from .view3d import mount_view3d
from .web import mount_web

__all__ = ["create_app", "build_comparison", "RT_PRIORITY_ENV", "LOOP_ENV"]

log = logging.getLogger("softpneu.server")

API_VERSION = "0.1"
MAX_ID = 2**62
MAX_COMPARE = 20
#: Environment variable: real-time priority (SCHED_FIFO, 1..99) for real-time sessions' loops.
RT_PRIORITY_ENV = "SOFTPNEU_RT_PRIORITY"
#: Environment variable: where real-time sessions' loops run, ``thread`` or ``process``.
LOOP_ENV = "SOFTPNEU_LOOP"

Finite = Annotated[float, Field(allow_inf_nan=False)]
Tag = Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=64)]
RunId = Annotated[int, Path(ge=1, le=MAX_ID, description="run (= session) id")]


# -- request bodies ---------------------------------------------------------------------------------
class SetpointIn(BaseModel):
    """Bending angle theta* and bending-plane angle gamma* (rad; gamma only on the spatial plant)."""

    model_config = ConfigDict(extra="forbid")
    theta: Finite
    gamma: Finite = 0.0


class SensorsIn(BaseModel):
    """Sensor models of the simulated rig (all off by default)."""

    model_config = ConfigDict(extra="forbid")
    tracker_rate: Annotated[float, Field(gt=0, le=1e5, allow_inf_nan=False)] | None = None
    tracker_noise: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    rate_noise: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    pressure_noise: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0


class SessionIn(BaseModel):
    """Start a session: one closed loop on one rig, stored as a run."""

    model_config = ConfigDict(extra="forbid")
    rig: str = Field("sim", description="rig kind: " + ", ".join(RIGS))
    plant: str = Field("planar", description="planar or spatial")
    controller: str = Field("idapbc", description="controller name, see GET /api/controllers")
    gains: dict[str, Any] = Field(default_factory=dict, description="gains by name; missing ones take the defaults")
    setpoint: SetpointIn
    duration: Annotated[float, Field(gt=0, allow_inf_nan=False)] = Field(10.0, description="seconds")
    rate: Annotated[float, Field(ge=1, le=MAX_RATE, allow_inf_nan=False)] | None = Field(
        None, description="control Hz (default: the rig's, 1000 for sim)")
    realtime: bool = Field(True, description="paced by the wall clock; false: as fast as possible")
    wait: bool = Field(False, description="answer only when the run has ended")
    preset: str | None = Field(None, description="parameter preset, see GET /api/presets (default: the rig's: "
                                                 "paper-sim for sim, the configuration's for serial)")
    params: dict[str, Any] = Field(default_factory=dict, description="parameter overrides by name")
    disturbances: dict[str, Any] = Field(default_factory=dict, description="f0, tip_mass, self_weight, g, "
                                         "sigma_amp, sigma_freq")
    sensors: SensorsIn | None = None
    scenario: Annotated[str, StringConstraints(max_length=200)] | None = None
    tags: list[Tag] = Field(default_factory=list, max_length=50)
    notes: Annotated[str, StringConstraints(max_length=20_000)] = ""


class CheckIn(BaseModel):
    """The core's stability check for a law, its gains and the model (the panel's live badge)."""

    model_config = ConfigDict(extra="forbid")
    plant: str = "planar"
    controller: str = "idapbc"
    gains: dict[str, Any] = Field(default_factory=dict)
    setpoint: SetpointIn = Field(default_factory=lambda: SetpointIn(theta=0.5))
    rig: str = Field("sim", description="the rig whose default preset applies when preset is not given")
    preset: str | None = Field(None, description="parameter preset (default: the rig's)")
    params: dict[str, Any] = Field(default_factory=dict)
    disturbances: dict[str, Any] = Field(default_factory=dict)
    sigma0: Annotated[float, Field(ge=0, le=1e3, allow_inf_nan=False,
                                   description="bound of |sigma| <= sigma0 |q'|")] = 0.0
    c1: Annotated[float, Field(ge=0, le=1e6, allow_inf_nan=False)] | None = None
    c2: Annotated[float, Field(ge=0, le=1e6, allow_inf_nan=False)] | None = None
    local: bool = Field(False, description="also the local (linearised) analysis: slower")


class SessionPatch(BaseModel):
    model_config = ConfigDict(extra="forbid")
    setpoint: SetpointIn


class RunPatch(BaseModel):
    model_config = ConfigDict(extra="forbid")
    tags: list[Tag] | None = Field(None, max_length=50)
    notes: Annotated[str, StringConstraints(max_length=20_000)] | None = None


# -- helpers -----------------------------------------------------------------------------------------
def _store(request: Request) -> Store:
    return request.app.state.store


def _sessions(request: Request) -> SessionManager:
    return request.app.state.sessions


def _token_ok(expected: str | None, request_headers: Any, query: Any) -> bool:
    if not expected:
        return True
    given = None
    auth = request_headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        given = auth[7:].strip()
    given = given or request_headers.get("x-softpneu-token") or query.get("token")
    return given is not None and hmac.compare_digest(given.encode(), expected.encode())


def require_token(request: Request) -> None:
    """Mutating routes: when the server has a token, the request must carry it."""
    if not _token_ok(request.app.state.token, request.headers, request.query_params):
        raise _AuthError(("header", "authorization"), "a valid token is required (Authorization: Bearer TOKEN)")


class _AuthError(FieldError):
    status = 401
    kind = "unauthorized"


Auth = [Depends(require_token)]


def _run_or_404(store: Store, run_id: int) -> dict[str, Any]:
    run = store.get_run(run_id)
    if run is None:
        raise NotFound(("path", "id"), f"no run {run_id}")
    return run


def _session_or_404(request: Request, sid: int) -> Session:
    s = _sessions(request).get(sid)
    if s is None:
        raise NotFound(("path", "id"), f"no live session {sid}")
    return s


def _run_as_session(run: dict[str, Any]) -> dict[str, Any]:
    """A stored run in the shape of a session snapshot (sessions no longer in memory)."""
    keys = ("status", "error", "rig", "plant", "controller", "gains", "setpoint", "duration", "rate", "realtime",
            "ticks", "skipped", "overruns", "channels", "created", "started", "ended", "metrics")
    out = {k: run.get(k) for k in keys}
    out.update(id=run["id"], run_id=run["id"], t=None, latest=None, lateness_ms=None)
    return out


def _parse_channels(run: dict[str, Any], text: str | None, loc: tuple) -> list[str]:
    have = list(run.get("channels") or [])
    if not text:
        return have
    want = [c.strip() for c in text.split(",") if c.strip()]
    for c in want:
        if c not in have:
            raise FieldError(loc, f"run {run['id']} has no channel {c!r} (channels: {', '.join(have)})")
    if "t" not in want:
        want.insert(0, "t")
    return list(dict.fromkeys(want))


def _parse_time(text: str | None, loc: tuple) -> str | None:
    if text is None:
        return None
    try:
        dt = datetime.fromisoformat(text)
    except ValueError:
        raise FieldError(loc, f"must be an ISO 8601 date or time, got {text!r}") from None
    if dt.tzinfo is not None:

        dt = dt.astimezone(UTC).replace(tzinfo=None)
    return dt.isoformat(timespec="milliseconds")


def scenario_case(name: str, case: Any) -> dict[str, Any]:
    """A case of a paper scenario, with the session request that runs it (all parameters given)."""
    setpoint = dict(theta=case.setpoint[0], gamma=case.setpoint[1])
    session = dict(rig="sim", plant=case.plant, controller=case.controller, gains=dict(case.gains), setpoint=setpoint,
                   duration=case.duration, preset="paper-sim", params=jsonsafe(case.params.as_dict()),
                   scenario=f"{name}/{case.panel}/{case.label}", realtime=False)
    return dict(label=case.label, panel=case.panel, controller=case.controller, plant=case.plant,
                gains=dict(case.gains), setpoint=setpoint, duration=case.duration, plotted=case.plotted,
                session=session)


def run_check(body: CheckIn) -> dict[str, Any]:
    from softpneu.controllers import ControllerError, GainError
    from softpneu.stability import StabilityError, check

    if body.rig not in RIGS:
        raise FieldError(("body", "rig"), f"unknown rig {body.rig!r} (known: {', '.join(RIGS)})")
    preset = body.preset if body.preset is not None else rig_defaults(body.rig)[1]
    params = build_params(preset, body.params, body.disturbances)
    for name, v in body.gains.items():
        fits_float(("body", "gains", name), v)
    try:
        report = check(body.controller, body.plant, body.gains, params, sigma0=body.sigma0, c1=body.c1, c2=body.c2,
                       setpoint=(body.setpoint.theta, body.setpoint.gamma), local=body.local)
    except ControllerError as exc:
        raise FieldError(("body", exc.field), str(exc)) from None
    except GainError as exc:
        raise FieldError(("body", "gains", exc.gain), exc.message) from None
    except StabilityError as exc:
        raise FieldError(("body", exc.field), exc.message) from None
    except ArithmeticError as exc:  # extreme inputs the analysis cannot evaluate
        log.warning("stability check overflowed for %s: %s", body.model_dump(), exc)
        raise FieldError(("body",), f"the analysis cannot be evaluated for these values ({exc})") from None
    return report.as_dict()


def build_comparison(store: Store, runs: str, channels: str | None, align: str, dt: float | None) -> dict[str, Any]:
    """Runs on a common time base, metrics side by side and the settings that differ (GET /api/compare).

    Each run's series are read decimated in SQL: every ``floor(dt * rate)``-th sample, phased so
    that the sample at the run's offset (its setpoint change for ``align=setpoint``) is one of
    them, then linearly interpolated onto the common base. The answer is JSON-ready (series are
    lists with ``None`` for NaN) and built without any per-value Python work but the lists.
    """
    ids: list[int] = []
    for part in runs.split(","):
        part = part.strip()
        if not part:
            continue
        if not re.fullmatch(r"[0-9]{1,20}", part) or not 1 <= int(part) <= MAX_ID:
            raise FieldError(("query", "runs"), f"{part!r} is not a run id")
        ids.append(int(part))
    ids = list(dict.fromkeys(ids))
    if not ids:
        raise FieldError(("query", "runs"), "give at least one run id")
    if len(ids) > MAX_COMPARE:
        raise FieldError(("query", "runs"), f"at most {MAX_COMPARE} runs, got {len(ids)}")
    recs = []
    for rid in ids:
        run = store.get_run(rid)
        if run is None:
            raise NotFound(("query", "runs"), f"no run {rid}")
        recs.append(run)
    if channels:
        want = list(dict.fromkeys(c.strip() for c in channels.split(",") if c.strip() and c.strip() != "t"))
    else:
        want = ["theta", "theta_ref"]
        if any(r.get("plant") == "spatial" for r in recs):
            want += ["gamma", "gamma_ref"]
    for r in recs:
        missing = [c for c in want if c not in (r.get("channels") or [])]
        if missing:
            raise FieldError(("query", "channels"), f"run {r['id']} has no channel {missing[0]!r}")
    offsets = []
    for r in recs:
        t0 = 0.0
        if align == "setpoint":
            evs = [e for e in store.events(r["id"]) if e["kind"] == "setpoint" and e["t"] is not None]
            if not evs:
                raise FieldError(("query", "align"), f"run {r['id']} has no setpoint change")
            t0 = float(evs[0]["t"])
        offsets.append(t0)
    rates = [float(r.get("rate") or 1000.0) for r in recs]
    spans = [max(0.0, float(r.get("duration") or 0.0) - o) for r, o in zip(recs, offsets, strict=True)]
    span = max(spans) if spans else 0.0
    step = dt if dt is not None else max(max(1.0 / x for x in rates), span / 2000.0 if span > 0 else 0.01)
    npts = int(math.floor(span / step + 1e-9)) + 1
    if npts > 200_000:
        raise FieldError(("query", "dt"), f"{npts} points on the common base; use a larger dt")
    tb = np.arange(npts) * step
    series: dict[str, dict[str, list]] = {}
    for r, off, rate in zip(recs, offsets, rates, strict=True):
        every = max(1, int(step * rate + 1e-9))
        phase = int(round(off * rate)) % every
        data = store.samples(r["id"], ["t", *want], every, start=phase)
        s: dict[str, list] = {}
        t = data[:, 0] - off
        # outside the run: null; within half a control period of its ends (the rig's clock sums dt, so a
        # sample's t drifts by ~1e-13 s from k/rate): the end value
        outside = np.ones(npts, dtype=bool)
        if t.size:
            outside = (tb < t[0] - 0.5 / rate) | (tb > t[-1] + 0.5 / rate)
        for i, c in enumerate(want):
            y = data[:, i + 1]
            ok = np.isfinite(y) & np.isfinite(t)
            vals = np.interp(tb, t[ok], y[ok]) if ok.any() else np.full(npts, np.nan)
            vals[outside] = np.nan
            s[c] = float_list(vals)
        series[str(r["id"])] = s
    summary = [dict(id=r["id"], controller=r.get("controller"), plant=r.get("plant"), gains=r.get("gains"),
                    setpoint=r.get("setpoint"), status=r.get("status"), error=r.get("error"),
                    tags=r.get("tags"), rate=r.get("rate"), duration=r.get("duration"),
                    metrics=r.get("metrics"), t0=o) for r, o in zip(recs, offsets, strict=True)]
    out = jsonsafe(dict(runs=summary, align=align, dt=step, channels=want, metrics=metrics_side_by_side(recs),
                        differ=differing(recs)))
    out["t"] = float_list(tb)
    out["series"] = series
    return out


# -- the app ------------------------------------------------------------------------------------------
def _rt_priority(value: int | str | None) -> int | None:
    if value is None:
        value = os.environ.get(RT_PRIORITY_ENV) or None
    if value is None:
        return None
    try:
        prio = int(value)
    except ValueError:
        raise ValueError(f"{RT_PRIORITY_ENV}: must be an integer 1..99, got {value!r}") from None
    if not 0 <= prio <= 99:
        raise ValueError(f"{RT_PRIORITY_ENV}: must be an integer 1..99 (0: off), got {prio}")
    return prio or None


def _loop_kind(value: str | None) -> str:
    value = value or os.environ.get(LOOP_ENV) or "thread"
    if value not in LOOPS:
        raise ValueError(f"{LOOP_ENV}: must be one of {', '.join(LOOPS)}, got {value!r}")
    return value


def create_app(db_path: str = "experiments.db", *, token: str | None = None,
               rt_priority: int | None = None, loop: str | None = None) -> FastAPI:
    """The FastAPI app on the run store at ``db_path``.

    ``token``: when given, every request that starts, changes or stops anything (POST, PATCH,
    DELETE) and the live stream must carry it (``Authorization: Bearer TOKEN``, the header
    ``X-Softpneu-Token`` or, for the stream, ``?token=``).

    ``rt_priority`` (default: the environment variable ``SOFTPNEU_RT_PRIORITY``, unset: off):
    real-time sessions ask for ``SCHED_FIFO`` at this priority (1..99), see server.sessions.

    ``loop`` (default: the environment variable ``SOFTPNEU_LOOP``, unset: ``thread``): where a
    real-time session's loop runs, ``thread`` (a thread of the server process) or ``process``
    (its own process, out of reach of the server's GIL). Scripted runs always run in a thread.
    """
    rt_prio = _rt_priority(rt_priority)
    loop_kind = _loop_kind(loop)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        store = Store(db_path)
        store.start()
        app.state.store = store
        app.state.sessions = SessionManager(store, rt_priority=rt_prio, loop=loop_kind)
        try:
            yield
        finally:
            await anyio.to_thread.run_sync(app.state.sessions.shutdown)
            await anyio.to_thread.run_sync(store.stop)

    app = FastAPI(title="softpneu experiment server", version=API_VERSION, lifespan=lifespan,
                  description="Live sessions on a simulated (or real) soft pneumatic manipulator, scripted "
                              "runs, the run store and comparisons. See docs/api.md.")
    app.state.token = token or None

    # -- errors ------------------------------------------------------------------------------------
    @app.exception_handler(FieldError)
    async def _field_error(request: Request, exc: FieldError) -> JSONResponse:
        return JSONResponse(exc.body(), status_code=exc.status)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        # FastAPI's and Starlette's own errors (unparsable body, unknown path, wrong method) in the same shape
        if isinstance(exc.detail, list):
            body = {"detail": exc.detail}
        else:
            where = {400: ["body"], 404: ["path"], 405: ["method"]}.get(exc.status_code, [])
            body = detail(where, str(exc.detail), "http_error")
        return JSONResponse(jsonsafe(body), status_code=exc.status_code, headers=getattr(exc, "headers", None))

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [{"loc": list(e.get("loc", ())), "msg": str(e.get("msg", "")), "type": str(e.get("type", ""))}
                  for e in exc.errors()]
        return JSONResponse({"detail": jsonsafe(errors)}, status_code=422)

    # -- catalogue ---------------------------------------------------------------------------------
    @app.get("/api", tags=["meta"])
    def api_root() -> dict[str, Any]:
        return dict(name="softpneu", version=API_VERSION, docs="/docs", openapi="/openapi.json")

    @app.get("/api/controllers", tags=["catalogue"])
    def controllers() -> dict[str, Any]:
        """Every controller on every plant with its gain schema (defaults, bounds, descriptions)."""
        return jsonsafe(dict(plants=list(PLANTS), controllers=[spec.as_dict() for spec in CONTROLLERS.values()]))

    @app.get("/api/presets", tags=["catalogue"])
    def presets() -> dict[str, Any]:
        """Parameter presets, every parameter with its default and meaning, disturbances and rigs."""
        return jsonsafe(dict(
            presets=[dict(name=name, params=p.as_dict()) for name, p in PRESETS.items()],
            parameters=Params.describe(), disturbances=list(DISTURBANCES), rigs=list(RIGS),
            scenarios=list(SCENARIOS),
        ))

    @app.get("/api/scenarios", tags=["catalogue"])
    def scenarios() -> dict[str, Any]:
        """The paper's simulation scenarios (Figs. 2-5), each case with a ready ``POST /api/sessions`` body."""
        return jsonsafe(dict(scenarios={name: [scenario_case(name, c) for c in make()]
                                        for name, make in SCENARIOS.items()}))

    @app.post("/api/check", tags=["catalogue"])
    def stability_check(body: CheckIn) -> dict[str, Any]:
        """The paper's stability conditions for a controller and gains (changes nothing; no token needed)."""
        return jsonsafe(run_check(body))

    # -- sessions -----------------------------------------------------------------------------------
    @app.post("/api/sessions", status_code=201, dependencies=Auth, tags=["sessions"])
    def start_session(body: SessionIn, request: Request) -> dict[str, Any]:
        """Start a session (a run in the store from its first tick). ``wait``: answer when it has ended."""
        spec = build_spec(
            rig=body.rig, plant=body.plant, controller=body.controller, gains=body.gains,
            setpoint=body.setpoint.model_dump(), duration=body.duration, rate=body.rate, realtime=body.realtime,
            preset=body.preset, params=body.params, disturbances=body.disturbances,
            sensors=body.sensors.model_dump() if body.sensors else None, scenario=body.scenario, tags=body.tags,
            notes=body.notes)
        session = _sessions(request).start(spec)
        if body.wait:
            session.wait()
        return jsonsafe(session.snapshot())

    @app.get("/api/sessions", tags=["sessions"])
    def list_sessions(request: Request, active: bool = False) -> dict[str, Any]:
        """Sessions of this server process (newest first); ``active=true``: only the running ones."""
        sessions = sorted(_sessions(request).list(active_only=active), key=lambda s: -s.id)
        return jsonsafe(dict(sessions=[s.snapshot() for s in sessions]))

    @app.get("/api/sessions/{id}", tags=["sessions"])
    def get_session(id: RunId, request: Request) -> dict[str, Any]:
        """Status of a session; for a run of an earlier server process, its stored status."""
        s = _sessions(request).get(id)
        if s is not None:
            return jsonsafe(s.snapshot())
        return jsonsafe(_run_as_session(_run_or_404(_store(request), id)))

    @app.patch("/api/sessions/{id}", dependencies=Auth, tags=["sessions"])
    def patch_session(id: RunId, body: SessionPatch, request: Request) -> dict[str, Any]:
        """Change the setpoint of a running session (applied at the next tick, logged as an event)."""
        s = _session_or_404(request, id)
        theta, gamma = s.set_setpoint(body.setpoint.theta, body.setpoint.gamma)
        snap = s.snapshot()
        snap["setpoint_pending"] = dict(theta=theta, gamma=gamma)
        return jsonsafe(snap)

    @app.post("/api/sessions/{id}/stop", dependencies=Auth, tags=["sessions"])
    def stop_session(id: RunId, request: Request) -> dict[str, Any]:
        """Stop a session (status ``stopped``); answers once it has ended (or after 5 s)."""
        s = _session_or_404(request, id)
        s.stop("stop")
        s.wait(5.0)
        return jsonsafe(s.snapshot())

    @app.post("/api/stop", dependencies=Auth, tags=["sessions"])
    def stop_all(request: Request) -> dict[str, Any]:
        """Stop every running session at once (the emergency stop); answers once they have ended."""
        mgr = _sessions(request)
        ids = mgr.stop_all("stop-all")
        for sid in ids:
            s = mgr.get(sid)
            if s is not None:
                s.wait(5.0)
        return dict(stopped=ids)

    # -- runs ----------------------------------------------------------------------------------------
    @app.get("/api/runs", tags=["runs"])
    def list_runs(
        request: Request,
        controller: str | None = None,
        status: Literal[RUN_STATUSES] | None = None,  # type: ignore[valid-type]
        tag: str | None = None,
        plant: str | None = None,
        since: Annotated[str | None, Query(description="created at or after (ISO 8601, UTC)")] = None,
        until: Annotated[str | None, Query(description="created before (ISO 8601, UTC)")] = None,
        limit: Annotated[int, Query(ge=1, le=1000)] = 50,
        offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0,
    ) -> dict[str, Any]:
        """Runs, newest first, with filters and pagination."""
        total, runs = _store(request).list_runs(
            controller=controller, status=status, tag=tag, plant=plant,
            since=_parse_time(since, ("query", "since")), until=_parse_time(until, ("query", "until")),
            limit=limit, offset=offset)
        return jsonsafe(dict(total=total, limit=limit, offset=offset, runs=runs))

    @app.get("/api/runs/{id}", tags=["runs"])
    def get_run(id: RunId, request: Request) -> dict[str, Any]:
        """One run with its settings, status, metrics, tags, notes and events."""
        store = _store(request)
        run = _run_or_404(store, id)
        run["events"] = store.events(id)
        s = _sessions(request).get(id)
        run["live"] = s is not None and s.active
        return jsonsafe(run)

    @app.patch("/api/runs/{id}", dependencies=Auth, tags=["runs"])
    def patch_run(id: RunId, body: RunPatch, request: Request) -> dict[str, Any]:
        """Set a run's tags (the whole list) and/or notes."""
        store = _store(request)
        tags = list(dict.fromkeys(body.tags)) if body.tags is not None else None
        if not store.set_tags_notes(id, tags=tags, notes=body.notes):
            raise NotFound(("path", "id"), f"no run {id}")
        return jsonsafe(_run_or_404(store, id))

    @app.delete("/api/runs/{id}", dependencies=Auth, tags=["runs"])
    def delete_run(id: RunId, request: Request) -> dict[str, Any]:
        """Delete a run with its samples and events (not while its session runs)."""
        s = _sessions(request).get(id)
        if s is not None and s.active:
            raise Conflict(("path", "id"), f"run {id} is still running; stop its session first")
        if not _store(request).delete_run(id):
            raise NotFound(("path", "id"), f"no run {id}")
        return dict(deleted=id)

    @app.get("/api/runs/{id}/samples", tags=["runs"])
    def run_samples(
        id: RunId,
        request: Request,
        format: Literal["json", "csv"] = "json",
        channels: Annotated[str | None, Query(description="comma-separated channels; t is always included")] = None,
        every: Annotated[int, Query(ge=1, le=MAX_ID, description="keep every N-th sample")] = 1,
    ) -> Response:
        """A run's samples as JSON (one array per channel; NaN as null) or CSV (the core's format)."""
        store = _store(request)
        run = _run_or_404(store, id)
        chans = _parse_channels(run, channels, ("query", "channels"))
        data = store.samples(id, chans, min(every, 2**32))
        if format == "csv":
            return Response(samples_csv(data, chans), media_type="text/csv",
                            headers={"Content-Disposition": f'attachment; filename="run-{id}.csv"'})
        return JSONResponse(dict(run=id, channels=chans, every=every, count=int(data.shape[0]),
                                 samples={c: float_list(data[:, i]) for i, c in enumerate(chans)}))

    @app.get("/api/compare", tags=["runs"])
    def compare(
        request: Request,
        runs: Annotated[str, Query(description="comma-separated run ids, e.g. 1,2,3")],
        channels: Annotated[str | None, Query(description="default: theta, theta_ref (+ gamma, gamma_ref)")] = None,
        align: Literal["start", "setpoint"] = "start",
        dt: Annotated[float | None, Query(gt=0, le=3600, allow_inf_nan=False,
                                          description="time step of the common base (s)")] = None,
    ) -> dict[str, Any]:
        """Several runs on a common time base (since start or since the first setpoint change),
        their metrics side by side and the settings that differ between them."""
        return JSONResponse(build_comparison(_store(request), runs, channels, align, dt))

    # -- live stream ---------------------------------------------------------------------------------
    @app.websocket("/api/sessions/{id}/stream")
    async def stream(ws: WebSocket, id: str) -> None:
        """Text header with the channels, binary frames of little-endian float32 rows at ``?rate=`` Hz
        (default 30, the newest sample each time), then a text message with the end status."""
        await ws.accept()

        async def refuse(code: int, loc: tuple, msg: str) -> None:
            await ws.send_json({"type": "error", **detail(loc, msg)})
            await ws.close(code)

        if not _token_ok(ws.app.state.token, ws.headers, ws.query_params):
            return await refuse(4401, ("query", "token"), "a valid token is required")
        if not re.fullmatch(r"[0-9]{1,20}", id) or not 1 <= int(id) <= MAX_ID:
            return await refuse(4422, ("path", "id"), f"{id!r} is not a session id")
        sid = int(id)
        try:
            rate = float(ws.query_params.get("rate", "30"))
        except ValueError:
            rate = math.nan
        if not (math.isfinite(rate) and 0 < rate <= 1000):
            return await refuse(4422, ("query", "rate"), "must be a number of Hz in (0, 1000]")
        session = ws.app.state.sessions.get(sid)
        if session is None:
            run = await anyio.to_thread.run_sync(ws.app.state.store.get_run, sid)
            if run is None:
                return await refuse(4404, ("path", "id"), f"no session {sid}")
            await ws.send_json(dict(type="channels", session=sid, channels=run.get("channels") or [], rate=rate,
                                    dtype="<f4", status=run["status"]))
            await ws.send_json(jsonsafe(dict(type="end", session=sid, status=run["status"], error=run.get("error"),
                                             ticks=run.get("ticks"), metrics=run.get("metrics"))))
            await ws.close()
            return
        try:
            await ws.send_json(jsonsafe(dict(type="channels", session=sid, channels=list(session.channels),
                                             rate=rate, dtype="<f4", status=session.status,
                                             started_wall=session.t0_wall)))
            period = 1.0 / rate
            last_seq = -1
            loop = asyncio.get_running_loop()
            next_t = loop.time()
            while True:
                done = session.done  # read before the sample, so the last sample is not missed
                seq, row = session.latest()
                if row is not None and seq != last_seq:
                    await ws.send_bytes(row.astype("<f4").tobytes())
                    last_seq = seq
                if done:
                    snap = session.snapshot()
                    await ws.send_json(jsonsafe(dict(type="end", session=sid, status=snap["status"],
                                                     error=snap["error"], ticks=snap["ticks"],
                                                     metrics=snap["metrics"])))
                    await ws.close()
                    return
                next_t += period
                now = loop.time()
                if next_t < now:  # a slow viewer skips, it never catches up in a burst
                    next_t = now
                await asyncio.sleep(next_t - now)
        except Exception as exc:  # noqa: BLE001 - the viewer went away; nothing else is affected
            log.debug("stream of session %s ended: %s", sid, exc)

    mount_view3d(app, require_token, _token_ok)  # the 3D view and its proxy at /viser/ (server/view3d.py)
    app.include_router(sweeps_router(db_path))  # sweeps and identification (server/sweeps_api.py)
    mount_web(app)  # the panel (web/) at / (server/web.py)
    return app
