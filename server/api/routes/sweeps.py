"""REST routes of sweeps and system identification (included by ``softpneu.server.api.app.create_app``).

``sweeps_router(db_path)`` builds the router with its own lifespan: at start-up, sweeps left
``running`` by a process that died become ``interrupted`` and stored presets are registered; at
shutdown, sweeps still running are stopped (``interrupted``: resume them later). Each sweep runs in
a process of its own (``python -m softpneu.server.sweeps``, at a lower CPU priority) so that its compiled
loops never hold the server's GIL; its progress is read from the database.
"""

from __future__ import annotations

import json
import logging
import math
import os
import subprocess
import sys
import threading
import time
from contextlib import asynccontextmanager
from typing import Annotated, Any

import anyio
from fastapi import APIRouter, Depends, FastAPI, Path, Query, Request
from fastapi.responses import Response
from pydantic import BaseModel, ConfigDict, Field, StringConstraints, WithJsonSchema

from softpneu.design import DesignError, design_from_spec
from softpneu.identify import CHANNELS as MEASURED
from softpneu.identify import FIT_PARAMS
from softpneu.server.api.auth import require_token
from softpneu.server.errors import Conflict, FieldError, NotFound
from softpneu.server.loopproc import ROOT, child_env
from softpneu.server.spec import build_spec
from softpneu.server.store import jsonsafe

__all__ = ["sweeps_router", "SweepIn", "IdentifyIn", "SweepProcesses", "MAX_API_SIM_SECONDS"]

log = logging.getLogger("softpneu.server.sweeps")

MAX_ID = 2**62
#: The most simulated seconds (points x duration) one sweep of the API may ask for.
MAX_API_SIM_SECONDS = 2e6
#: Niceness of a sweep's process: real-time sessions come first.
SWEEP_NICE = 10

SweepId = Annotated[int, Path(ge=1, le=MAX_ID, description="sweep id")]
RunId = Annotated[int, Path(ge=1, le=MAX_ID, description="run id")]
Name = Annotated[str, StringConstraints(max_length=200)]


Auth = [Depends(require_token)]


class SweepIn(BaseModel):
    """A sweep: a design (``softpneu.design.design_from_spec``) and how to run it."""

    model_config = ConfigDict(extra="forbid")
    name: Name = ""
    controller: str | list[str] = Field("idapbc", description="a controller, or a list (a controller axis)")
    plant: str = "planar"
    preset: str = "paper-sim"
    params: dict[str, Any] = Field(default_factory=dict, description="fixed parameter overrides (f0, ...)")
    gains: dict[str, Any] = Field(default_factory=dict, description="fixed gains")
    setpoint: dict[str, Any] = Field(default_factory=lambda: {"theta": 0.5, "gamma": 0.0})
    duration: Any = Field(10.0, description="simulated seconds per point")
    rate: Any = Field(1000.0, description="control rate (Hz)")
    method: str = Field("grid", description="grid, random, lhs or montecarlo")
    axes: list[Any] = Field(default_factory=list, description='[{"name": "D0", "lo": 0.005, "hi": 0.05, "num": 10, '
                                                               '"log": false} or {"name": "kp", "values": [...]}]')
    n: Any = Field(None, description="points of random, lhs and montecarlo designs")
    seed: Any = 0
    uncertainty: dict[str, Any] = Field(default_factory=dict, description='montecarlo: {"k": 0.2, ...}')
    metrics: list[Any] = Field(default_factory=list, description="metrics to keep (default: all)")
    plan: dict[str, Any] | None = Field(None, description="one plan for every point, in place of setpoint and "
                                                         "duration (docs/plans.md)")
    samples_every: Annotated[int, Field(ge=1, le=10**6)] | None = Field(None, description="store every N-th sample")
    scheduler: Annotated[str, StringConstraints(max_length=300)] | None = Field(
        None, description="a Dask scheduler address (tcp://host:port); default: this machine")
    threads: Annotated[int, Field(ge=1, le=256)] | None = Field(None, description="local threads (default all)")
    chunk: Annotated[int, Field(ge=1, le=10_000)] | None = Field(None, description="points per batch or Dask task")
    wait: bool = Field(False, description="answer when the sweep has ended (at most 10 minutes)")

    def spec(self) -> dict[str, Any]:
        keys = ("controller", "plant", "preset", "params", "gains", "setpoint", "duration", "rate", "method", "axes",
                "n", "seed", "uncertainty", "metrics")
        d = {k: getattr(self, k) for k in keys}
        if d["n"] is None:
            del d["n"]
        if self.plan is not None:  # the plan gives the setpoints and the duration
            d["plan"] = self.plan
            for k in ("setpoint", "duration"):
                if k not in self.model_fields_set:
                    del d[k]
        return d


class ResumeIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    retry_failed: bool = False
    scheduler: Annotated[str, StringConstraints(max_length=300)] | None = None
    threads: Annotated[int, Field(ge=1, le=256)] | None = None


_FitName = Annotated[str, WithJsonSchema({"type": "string", "enum": list(FIT_PARAMS)})]
_Measured = Annotated[str, WithJsonSchema({"type": "string", "enum": list(MEASURED)})]


class IdentifyIn(BaseModel):
    """Fit model parameters to a stored run (``softpneu.identify.fit``: open-loop replay of its commands)."""

    model_config = ConfigDict(extra="forbid")
    # the names are checked by the route (a 422 at the list, naming the choices); the schema lists them
    fit: list[_FitName] = Field(default_factory=lambda: ["k", "D0", "V0", "delta_e"], min_length=1, max_length=7,
                                description="k, D0, D1, V0, delta_e (exhaust outflow), exhaust_C, valve_C0")
    channels: list[_Measured] | None = Field(None, max_length=4, description="theta, gamma, P1, P2 (default: all "
                                                                            "there)")
    every: Annotated[int, Field(ge=1, le=10**6)] | None = None
    max_seconds: Annotated[float, Field(gt=0, le=1e6, allow_inf_nan=False)] | None = None
    initial: dict[_FitName, Annotated[float, Field(allow_inf_nan=False)]] = Field(
        default_factory=dict, description="start values of fitted parameters (the model's own otherwise)")
    save_preset: Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")] | None = Field(
        None, description="store the fitted parameters as this preset (only when identified)")
    resimulate: bool = Field(True, description="run the closed loop again with the fitted parameters, as a new run")


#: The most sweep processes a server runs at once. Each is a process of its own with the compiled kernels
#: (about 400 MB); a script (or schemathesis' fuzzing) that posted sweeps in a loop started 60 of them.
MAX_SWEEP_PROCESSES = 4


class SweepProcesses:
    """The processes running sweeps of this server (at most ``limit`` at once)."""

    def __init__(self, db_path: str, limit: int = MAX_SWEEP_PROCESSES) -> None:
        self.db_path = db_path
        self.limit = int(limit)
        self.procs: dict[int, subprocess.Popen] = {}
        self.lock = threading.RLock()

    def live(self) -> int:
        """How many sweep processes are running."""
        with self.lock:
            return sum(1 for p in self.procs.values() if p.poll() is None)

    def check_room(self, loc: tuple) -> None:
        """A Conflict (409) at ``loc`` when ``limit`` sweeps are running."""
        n = self.live()
        if n >= self.limit:
            raise Conflict(loc, f"{n} sweeps are running, the most this server runs at once ({self.limit}); "
                                "wait for one to end or cancel one")

    def start(self, sid: int, *, scheduler: str | None = None, threads: int | None = None,
              chunk: int | None = None, retry_failed: bool = False) -> None:
        with self.lock:
            p = self.procs.get(sid)
            if p is not None and p.poll() is None:
                raise Conflict(("path", "id"), f"sweep {sid} is running")
            self.check_room(("path", "id"))
            cmd = [sys.executable, "-m", "softpneu.server.sweeps", "--db", self.db_path, "--id", str(sid)]
            if scheduler:
                cmd += ["--scheduler", scheduler]
            if threads:
                cmd += ["--threads", str(threads)]
            if chunk:
                cmd += ["--chunk", str(chunk)]
            if retry_failed:
                cmd.append("--retry-failed")
            self.procs[sid] = subprocess.Popen(cmd, env=child_env(), cwd=ROOT, stdin=subprocess.DEVNULL,
                                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                               preexec_fn=lambda: os.nice(SWEEP_NICE))  # noqa: PLW1509

    def running(self, sid: int) -> bool:
        p = self.procs.get(sid)
        return p is not None and p.poll() is None

    def stop(self, sid: int, timeout: float = 5.0) -> bool:
        p = self.procs.get(sid)
        if p is None or p.poll() is not None:
            return False
        p.terminate()  # the sweep records itself interrupted
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
        return True

    def stop_all(self) -> list[int]:
        stopped = [sid for sid in list(self.procs) if self.stop(sid)]
        from softpneu.server.sweeps import SweepDB

        if stopped and os.path.isfile(self.db_path):
            with SweepDB(self.db_path) as sdb:
                for sid in stopped:
                    sdb.set_status(sid, "interrupted", "the server stopped during the sweep", only_if="running")
        return stopped


def _sdb(request: Request) -> Any:
    from softpneu.server.sweeps import SweepDB

    return SweepDB(request.app.state.sweep_db_path)


def _sweep_or_404(sdb: Any, sid: int) -> dict[str, Any]:
    row = sdb.get(sid)
    if row is None:
        raise NotFound(("path", "id"), f"no sweep {sid}")
    return row


def _with_live(request: Request, row: dict[str, Any]) -> dict[str, Any]:
    row["live"] = request.app.state.sweep_procs.running(row["id"])
    row.pop("pid", None)
    return row


def sweeps_router(db_path: str) -> APIRouter:
    """The routes under ``/api/sweeps`` and ``/api/runs/{id}/identify`` for the store at ``db_path``."""

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        from softpneu.server.presets import load_presets
        from softpneu.server.sweeps import SweepDB

        app.state.sweep_db_path = db_path
        app.state.sweep_procs = SweepProcesses(db_path)
        with SweepDB(db_path) as sdb:
            dead = sdb.mark_dead_running()
        if dead:
            log.warning("marked %d sweep(s) interrupted: %s", len(dead), dead)
        load_presets(db_path)
        try:
            yield
        finally:
            await anyio.to_thread.run_sync(app.state.sweep_procs.stop_all)

    router = APIRouter(prefix="/api", lifespan=lifespan)

    @router.post("/sweeps", status_code=202, dependencies=Auth, tags=["sweeps"])
    def create(body: SweepIn, request: Request) -> dict[str, Any]:
        """Validate and store a sweep with all its points, and start running it in its own process.

        Answers 202 with the sweep (``status`` ``pending`` until its process starts; with ``wait``,
        once it has ended). Progress: ``GET /api/sweeps/{id}``."""
        from softpneu.server.sweeps import SweepDB

        spec = body.spec()
        try:
            design = design_from_spec(jsonsafe_in(spec))
        except DesignError as exc:
            raise FieldError(("body", *exc.loc), exc.message) from None
        size = design.size()
        if size * design.duration > MAX_API_SIM_SECONDS:
            raise FieldError(("body", "axes"), f"{size} points x {design.duration:g} s is more than "
                                               f"{MAX_API_SIM_SECONDS:g} simulated seconds; use the CLI")
        if body.scheduler is not None and not body.scheduler.startswith(("tcp://", "tls://", "inproc://")):
            raise FieldError(("body", "scheduler"),
                             f"must be a Dask address like tcp://host:8786, got {body.scheduler!r}")
        procs = request.app.state.sweep_procs
        with procs.lock:  # room checked, the sweep stored and its process started as one: nothing stored on a 409
            procs.check_room(("body",))
            with SweepDB(db_path) as sdb:
                sid = sdb.create(spec, design, name=body.name, scheduler=body.scheduler, threads=body.threads,
                                 samples_every=body.samples_every)
            procs.start(sid, scheduler=body.scheduler, threads=body.threads, chunk=body.chunk)
        if body.wait:
            _wait(request, sid, 600.0)
        with _sdb(request) as sdb:
            return jsonsafe(_with_live(request, _sweep_or_404(sdb, sid)))

    @router.get("/sweeps", tags=["sweeps"])
    def list_sweeps(request: Request, limit: Annotated[int, Query(ge=1, le=1000)] = 50,
                    offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0) -> dict[str, Any]:
        """Sweeps, newest first, with their progress."""
        with _sdb(request) as sdb:
            total, rows = sdb.list(limit, offset)
        return jsonsafe(dict(total=total, limit=limit, offset=offset, sweeps=[_with_live(request, r) for r in rows]))

    @router.get("/sweeps/{id}", tags=["sweeps"])
    def get_sweep(id: SweepId, request: Request, points: bool = True,
                  status: Annotated[str | None, Query(pattern="^(pending|completed|failed)$")] = None,
                  limit: Annotated[int, Query(ge=1, le=200_000)] = 10_000,
                  offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0) -> dict[str, Any]:
        """A sweep: its design, status, progress (``total, done, failed, pending, progress``, simulated
        seconds per wall second) and, with ``points``, its points (inputs, status, error, metrics)."""
        with _sdb(request) as sdb:
            row = _with_live(request, _sweep_or_404(sdb, id))
            if points:
                row["points"] = sdb.points(id, status=status, limit=limit, offset=offset)
        return jsonsafe(row)

    @router.post("/sweeps/{id}/resume", status_code=202, dependencies=Auth, tags=["sweeps"])
    def resume(id: SweepId, request: Request, body: ResumeIn | None = None) -> dict[str, Any]:
        """Run the points of a sweep not yet completed (``retry_failed``: the failed ones too)."""
        body = body or ResumeIn()
        with _sdb(request) as sdb:
            row = _sweep_or_404(sdb, id)
        if row["status"] == "running" and request.app.state.sweep_procs.running(id):
            raise Conflict(("path", "id"), f"sweep {id} is running")
        if row["status"] == "running":
            raise Conflict(("path", "id"), f"sweep {id} is being run by another process")
        sched = body.scheduler if body.scheduler is not None else (row.get("scheduler") if row.get("scheduler")
                                                                   not in (None, "local") else None)
        request.app.state.sweep_procs.start(id, scheduler=sched, threads=body.threads, retry_failed=body.retry_failed)
        with _sdb(request) as sdb:
            return jsonsafe(_with_live(request, _sweep_or_404(sdb, id)))

    @router.post("/sweeps/{id}/cancel", dependencies=Auth, tags=["sweeps"])
    def cancel(id: SweepId, request: Request) -> dict[str, Any]:
        """Stop a running sweep (status ``cancelled``; finished points are kept, resume runs the rest)."""
        with _sdb(request) as sdb:
            _sweep_or_404(sdb, id)
        stopped = request.app.state.sweep_procs.stop(id)
        with _sdb(request) as sdb:
            row = _sweep_or_404(sdb, id)
            if stopped and row["pending"] > 0:
                sdb.set_status(id, "cancelled", "cancelled; resume runs the remaining points")
            elif stopped:  # it had just finished its last point
                sdb.set_status(id, "completed")
            return jsonsafe(_with_live(request, _sweep_or_404(sdb, id)))

    @router.get("/sweeps/{id}/heatmap.png", tags=["sweeps"], response_class=Response,
                responses={200: {"content": {"image/png": {}}}})
    def heatmap(id: SweepId, request: Request, x: Annotated[str, Query(max_length=100)],
                y: Annotated[str, Query(max_length=100)],
                metric: Annotated[str, Query(max_length=100)] = "theta_vibration") -> Response:
        """Heat map (PNG) of ``metric`` over axes ``x`` and ``y``, one panel per controller."""
        from softpneu.server.sweep_plots import PlotError, check_axes, heatmap_png

        try:
            with _sdb(request) as sdb:
                row = _sweep_or_404(sdb, id)
                check_axes(row, x, y)  # before the points: a sweep may have 10^5 of them
                pts = sdb.points(id)
            png = heatmap_png(row, pts, x, y, metric)
        except PlotError as exc:
            raise FieldError(("query", exc.field), exc.message) from None
        return Response(png, media_type="image/png")

    @router.get("/sweeps/{id}/distribution.png", tags=["sweeps"], response_class=Response,
                responses={200: {"content": {"image/png": {}}}})
    def distribution(id: SweepId, request: Request,
                     metric: Annotated[str, Query(max_length=100)] = "theta_settling_time") -> Response:
        """Distribution (PNG: histogram and box plot) of ``metric`` per controller."""
        from softpneu.server.sweep_plots import PlotError, distribution_png

        with _sdb(request) as sdb:
            row = _sweep_or_404(sdb, id)
            pts = sdb.points(id)
        try:
            png = distribution_png(row, pts, metric)
        except PlotError as exc:
            raise FieldError(("query", exc.field), exc.message) from None
        return Response(png, media_type="image/png")

    @router.get("/sweeps/{id}/points/{index}/samples", tags=["sweeps"])
    def point_samples(id: SweepId, index: Annotated[int, Path(ge=0, le=MAX_ID)], request: Request) -> dict[str, Any]:
        """The samples kept for one point (a sweep created with ``samples_every``)."""
        from softpneu.server.store import float_list

        with _sdb(request) as sdb:
            _sweep_or_404(sdb, id)
            got = sdb.samples(id, index)
        if got is None:
            raise NotFound(("path", "index"), f"sweep {id} kept no samples of point {index}")
        chans, every, data = got
        return dict(sweep=id, index=index, every=every, channels=chans,
                    samples={c: float_list(data[:, i]) for i, c in enumerate(chans)})

    @router.post("/runs/{id}/identify", dependencies=Auth, tags=["runs"])
    def identify(id: RunId, body: IdentifyIn, request: Request) -> dict[str, Any]:
        """Fit model parameters to a stored run by open-loop replay of its recorded commands; each
        estimate with its 1-sigma uncertainty and 95 % interval (``interval``, ``interval_method``,
        ``coverage``: the measured coverage check), the residual, identifiability (status ``identified``,
        ``unidentifiable`` or ``did_not_fit``); the result is kept with the run as an ``identify`` event.
        Optionally store the result as a preset and re-run the closed loop with it (a new run, for
        ``GET /api/compare``)."""
        from softpneu.identify import IdentifyError
        from softpneu.server.identify_run import identify_stored_run
        from softpneu.server.presets import BUILTIN_PRESETS, NAME, save_preset

        if body.save_preset is not None and (not NAME.match(body.save_preset) or body.save_preset in BUILTIN_PRESETS):
            raise FieldError(("body", "save_preset"), f"must be a new preset name (letters, digits, _ . -; not "
                                                      f"{', '.join(BUILTIN_PRESETS)}), got {body.save_preset!r}")
        for name in [*body.fit, *body.initial]:  # exactly the names (the fit itself also takes " k")
            if name not in FIT_PARAMS:
                where = "fit" if name in body.fit else "initial"
                raise FieldError(("body", where), f"{name!r} cannot be fitted (choose from {', '.join(FIT_PARAMS)})")
        request.app.state.store.barrier()  # every sample of the run is on disk
        try:
            report = identify_stored_run(db_path, id, body.fit, channels=body.channels, every=body.every,
                                         max_seconds=body.max_seconds, initial=body.initial)
        except IdentifyError as exc:
            if exc.field == "data":  # the run's own samples (too few), not the body
                raise FieldError(("path", "id"), f"run {id}: {exc.message}") from None
            field = exc.field if exc.field in ("fit", "channels", "every", "max_seconds", "initial") else "fit"
            raise FieldError(("body", field), exc.message) from None
        except ArithmeticError as exc:
            raise FieldError(("body", "initial"), f"the model cannot be evaluated from this start ({exc})") from None
        fitted = report.pop("params_fitted")
        from softpneu.server.identify_run import store_identify_result

        store_identify_result(request.app.state.store, id, report)  # kept with the run: an "identify" event
        report["saved_preset"] = None
        report["resimulated_run"] = None
        if fitted is not None and body.save_preset:
            save_preset(db_path, body.save_preset, fitted, source=f"identify run {id}")
            report["saved_preset"] = body.save_preset
        if fitted is not None and body.resimulate:
            report["resimulated_run"] = _resimulate(request, id, fitted)
        return jsonsafe(report)

    return router


def jsonsafe_in(spec: dict[str, Any]) -> dict[str, Any]:
    """The request's spec as the core reads it (pydantic already parsed the JSON)."""
    return json.loads(json.dumps(spec, default=str, allow_nan=True))


def _wait(request: Request, sid: int, timeout: float) -> None:
    procs = request.app.state.sweep_procs
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        p = procs.procs.get(sid)
        if p is None or p.poll() is not None:
            return
        time.sleep(0.1)


def _resimulate(request: Request, run_id: int, fitted: Any) -> int | None:
    """A scripted session like run ``run_id`` (controller, gains, first setpoint, duration) on ``fitted``."""
    run = request.app.state.store.get_run(run_id)
    if run is None:
        return None
    params = {k: (str(v) if isinstance(v, float) and not math.isfinite(v) else v) for k, v in fitted.as_dict().items()}
    sp = run.get("setpoint") or {"theta": 0.5, "gamma": 0.0}
    spec = build_spec(dict(rig="sim", plant=run["plant"], controller=run["controller"], gains=run.get("gains") or {},
                           setpoint=sp, duration=float(run.get("duration") or 10.0),
                           rate=float(run.get("rate") or 1000.0), realtime=False, preset="paper-sim", params=params,
                           scenario=f"identify run {run_id}", tags=["identified", f"from-run-{run_id}"],
                           notes=f"re-simulated with the parameters fitted to run {run_id}"), request.app.state.rigs)
    session = request.app.state.sessions.start(spec)
    session.wait()
    return int(session.id)
