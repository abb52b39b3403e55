"""Experiments: a plan run for one or more controllers over N trials, each trial a run.

:func:`build_experiment` validates the whole experiment before anything starts (every trial's
session spec: the plan against the model, every controller's gains; a 422 names the field, e.g.
``["body", "controllers", 1, "gains", "Kp"]``). :class:`Experiment` then runs the trials one after
the other in a thread (sequentially per controller, or round by round in a seeded random order:
:func:`softpneu.trials.trial_schedule`) through the server's :class:`~softpneu.server.manager.SessionManager`;
the ``experiments`` table groups the runs, and each run knows its ``experiment_id`` and ``trial``.

Between trials on a hardware rig the valves stay closed until the chambers are back near
atmospheric and the manipulator at rest: a ``rest`` run (openloop, zero command, tagged ``rest``,
no trial number). It is the sessions' own venting wait (:func:`softpneu.server.rigs.venting_wait`,
at most ``rest`` seconds) followed by the zero command until :func:`softpneu.trials.rested`; it
never tares (its rig configuration has ``tare_samples = 0``), so it cannot fail on the tare it exists
to reach. The next trial then waits, if it must, and tares within the tolerance. On the sim rig every
trial starts from a fresh plant at rest, so there is nothing to wait for.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from dataclasses import dataclass, field, replace
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, model_validator

from softpneu.controllers import Controller
from softpneu.entry import law_and_model
from softpneu.errors import InputError
from softpneu.params import Params
from softpneu.trials import rested, trial_schedule

from .errors import FieldError
from .manager import SessionManager
from .rigkinds import RigKinds
from .session import Session
from .spec import SensorsIn, SessionSpec, build_spec
from .store import Store

__all__ = ["ExperimentIn", "ControllerIn", "Experiment", "build_experiment", "Experiments"]

log = logging.getLogger("softpneu.experiments")


class ControllerIn(BaseModel):
    """One arm of an experiment: a controller with its gains (missing ones take the defaults), named as a
    session's (``controller``, ``gains``); ``name`` is the older spelling of ``controller``, still accepted."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=lambda schema: _one_of_the_names(schema))
    controller: str | None = Field(None, description="controller name, as a session's (see GET /api/controllers)")
    name: str | None = Field(None, description="the older spelling of controller (give one of the two)")
    gains: dict[str, Any] = Field(default_factory=dict, description="gains by name; missing ones take the defaults")

    @model_validator(mode="after")
    def _one_name(self) -> ControllerIn:
        given = self.model_fields_set & {"controller", "name"}
        if len(given) != 1 or (self.controller is None and self.name is None):
            raise ValueError("give the arm's controller (or its older spelling, name), once")
        return self

    @property
    def law(self) -> str:
        """The arm's controller, whichever spelling the request used."""
        return self.controller if self.controller is not None else str(self.name)

    @property
    def field(self) -> str:
        """The request's own name for it (an error's ``loc`` ends with it)."""
        return "controller" if self.controller is not None else "name"

    def stored(self) -> dict[str, Any]:
        """As the ``experiments`` table keeps it: both spellings, for readers of either."""
        return dict(controller=self.law, name=self.law, gains=dict(self.gains))


def _one_of_the_names(schema: dict[str, Any]) -> None:
    """The schema says what the validator holds: a string ``controller`` or a string ``name``, not both."""
    props = schema.get("properties", {})
    for key in ("controller", "name"):
        if key in props:
            props[key] = {"type": "string", "title": props[key].get("title", key.title()),
                          "description": props[key].get("description", "")}
    schema["oneOf"] = [{"required": ["controller"]}, {"required": ["name"]}]


def _arm(item: Any, plant: Any) -> Any:
    """An arm given as a law's name or as a :class:`~softpneu.controllers.Controller` (the Python API's
    convention, :func:`softpneu.entry.law_and_model`), as the body's ``{"controller", "gains"}``."""
    if isinstance(item, str) or isinstance(item, Controller):
        law, _ = law_and_model(item, None, plant=plant if isinstance(plant, str) else None)
        return dict(controller=law.name, gains=dict(law.gains) if isinstance(item, Controller) else {})
    return item


class ExperimentIn(BaseModel):
    """An experiment: a plan, the controllers to compare, a rig, N trials each."""

    model_config = ConfigDict(extra="forbid")
    plan: dict[str, Any] = Field(description="the plan every trial runs (docs/plans.md)")
    controllers: list[ControllerIn] = Field(min_length=1, max_length=20)
    trials: Annotated[int, Field(ge=1, le=1000)] = 1
    order: Literal["sequential", "random"] = "sequential"
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] | None = None
    rig: str = "sim"
    plant: str = "planar"
    preset: str | None = None
    params: dict[str, Any] = Field(default_factory=dict)
    rate: Annotated[float, Field(ge=1, le=10_000, allow_inf_nan=False)] | None = None
    realtime: bool | None = Field(None, description="default: false on the sim rig, true on hardware")
    rest: Annotated[float, Field(ge=0, le=3600, allow_inf_nan=False)] = Field(
        30.0, description="longest rest between trials on a hardware rig (s)")
    sensors: SensorsIn | None = Field(
        None, description="the sim rig's sensor models; with noise, trial k (from 0) runs with seed "
        "sensors.seed + k, the same for every controller (each run stores its own)")
    name: Annotated[str, StringConstraints(max_length=200)] = ""
    notes: Annotated[str, StringConstraints(max_length=20_000)] = ""

    @model_validator(mode="before")
    @classmethod
    def _python_objects(cls, data: Any) -> Any:
        """From Python: arms as names or Controllers, the model as Params (its values as the overrides)."""
        if isinstance(data, dict):
            data = dict(data)
            if isinstance(data.get("controllers"), list):
                laws = [c for c in data["controllers"] if isinstance(c, Controller)]
                if laws and "plant" not in data:  # Controllers carry their plant
                    data["plant"] = laws[0].spec.plant
                data["controllers"] = [_arm(c, data.get("plant")) for c in data["controllers"]]
            if isinstance(data.get("params"), Params):
                data["params"] = data["params"].as_dict()
        return data


@dataclass
class Experiment:
    """A validated experiment: one spec per arm, and the order of its trials."""

    request: ExperimentIn
    specs: list[SessionSpec]
    schedule: list[tuple[int, int]]
    id: int = 0
    status: str = "running"
    error: str | None = None
    current: Session | None = None
    done_trials: int = 0
    _stop: threading.Event = field(default_factory=threading.Event)
    _done: threading.Event = field(default_factory=threading.Event)

    @property
    def total(self) -> int:
        return len(self.schedule)

    def stop(self) -> None:
        """No further trial; the running one is stopped."""
        self._stop.set()
        s = self.current
        if s is not None:
            s.stop("experiment stopped")

    def wait(self, timeout: float | None = None) -> bool:
        return self._done.wait(timeout)

    def snapshot(self) -> dict[str, Any]:
        s = self.current
        return dict(id=self.id, status=self.status, error=self.error, trials_done=self.done_trials,
                    trials_total=self.total, current_run=None if s is None else s.id,
                    current_paused=bool(s is not None and s.paused))


def _arm_loc(exc: FieldError, arm: int, field: str = "controller") -> FieldError:
    """A trial spec's error, moved to where it sits in the experiment's body."""
    loc = list(exc.loc)
    if loc[:2] == ["body", "gains"] or loc[:2] == ["body", "controller"]:
        rest = loc[2:] if loc[1] == "gains" else []
        loc = ["body", "controllers", arm, "gains" if loc[1] == "gains" else field, *rest]
    return type(exc)(tuple(loc), exc.msg)


def build_experiment(body: ExperimentIn, rigs: RigKinds) -> Experiment:
    """Validate every trial of the experiment (FieldError with the field's ``loc``); starts nothing."""
    kind = rigs.get(body.rig)
    realtime = body.realtime if body.realtime is not None else not kind.virtual_time
    if body.realtime is False and not kind.virtual_time:
        raise FieldError(("body", "realtime"), f"the {kind.name} rig runs in real time only")
    specs = []
    for i in range(len(body.controllers)):
        try:
            specs.append(build_spec(spec_request(body, i, realtime), rigs))
        except FieldError as exc:
            raise _arm_loc(exc, i, body.controllers[i].field) from None
    try:
        schedule = trial_schedule(len(specs), body.trials, body.order, body.seed)
    except InputError as exc:
        raise FieldError(("body", exc.field), exc.message) from None
    return Experiment(body, specs, schedule)


class Experiments:
    """The experiments of one server (or one ``softpneu experiment`` command): run, look up, stop."""

    def __init__(self, store: Store, sessions: SessionManager, rigs: RigKinds) -> None:
        self.store = store
        self.sessions = sessions
        self.rigs = rigs
        self._running: dict[int, Experiment] = {}
        self._lock = threading.Lock()

    def start(self, exp: Experiment, on_trial: Any = None) -> Experiment:
        """Create the experiment's row and run its trials in a thread; returns at once."""
        b = exp.request
        exp.id = self.store.create_experiment(
            name=b.name, plan=b.plan, controllers=[c.stored() for c in b.controllers], rig=b.rig,
            trials=b.trials, order=b.order, seed=b.seed, rest=b.rest, notes=b.notes)
        with self._lock:
            self._running[exp.id] = exp
        threading.Thread(target=self._run, args=(exp, on_trial), name=f"softpneu-experiment-{exp.id}",
                         daemon=True).start()
        return exp

    def get(self, eid: int) -> Experiment | None:
        return self._running.get(eid)

    def stop_all(self) -> None:
        for exp in list(self._running.values()):
            exp.stop()

    def _run(self, exp: Experiment, on_trial: Any) -> None:
        status, error = "completed", None
        try:
            for n, (arm, trial) in enumerate(exp.schedule):
                if exp._stop.is_set():
                    status = "stopped"
                    break
                spec = exp.specs[arm]
                if n and not spec.virtual_time:
                    self._rest(exp, spec)
                    if exp._stop.is_set():
                        status = "stopped"
                        break
                # a new spec per trial: a controller object holds the law's state
                run_spec = build_spec(spec_request(exp.request, arm, spec.realtime, trial), self.rigs)
                session = self.sessions.start(run_spec, experiment_id=exp.id, trial=trial)
                exp.current = session
                session.wait()
                exp.done_trials += 1
                if on_trial is not None:
                    on_trial(exp, session)
                if session.status == "stopped" and exp._stop.is_set():
                    status = "stopped"
                    break
        except Exception as exc:  # noqa: BLE001 - an experiment's error ends it, not the server
            log.exception("experiment %s failed", exp.id)
            status, error = "failed", f"{type(exc).__name__}: {exc}"
        finally:
            exp.current = None
            exp.status, exp.error = status, error
            try:
                self.store.finish_experiment(exp.id, status, error)
            finally:
                with self._lock:
                    self._running.pop(exp.id, None)
                exp._done.set()

    def _rest(self, exp: Experiment, spec: SessionSpec) -> None:
        """Valves closed until the chambers are near atmospheric and the manipulator at rest (a ``rest`` run)."""
        b = exp.request
        req = dict(rig=b.rig, plant=b.plant, controller="openloop", setpoint={"theta": 0.0},
                   duration=max(b.rest, 0.5), preset=b.preset, params=b.params, rate=b.rate, realtime=True,
                   tags=["rest"], notes=f"rest before a trial of experiment {exp.id}")
        rest_spec = build_spec(req, self.rigs)
        if rest_spec.kind.prepare is not None:
            rest_spec.kind = replace(rest_spec.kind, prepare=_resting(rest_spec.kind.prepare, b.rest))
        s = self.sessions.start(rest_spec, experiment_id=exp.id)
        exp.current = s
        patm = spec.params.Patm
        deadline = time.monotonic() + b.rest + 30.0
        while not s.wait(0.25) and time.monotonic() < deadline and not exp._stop.is_set():
            rows = s.keeper.samples(len(s.channels))
            if rows is None or rows.shape[0] == 0:
                continue
            recent = rows[rows[:, 0] >= rows[-1, 0] - 1.5]
            c = list(s.channels)
            pressures = [recent[:, c.index("P1")]] + ([recent[:, c.index("P2")]] if spec.spatial else [])
            # a rig's tracker is noisy (the paper's: 0.2 deg RMS): theta at rest is judged by its drift over
            # the last second, not its range, so the rest ends once vented instead of at its time
            if rested(recent[:, 0], recent[:, c.index("theta")], pressures, patm, window=1.0, theta_tol=5e-3,
                      drift=True):
                s.stop("rested")
        s.stop("rest over")
        s.wait()


def _prepare_rest(prepare: Any, rest: float, spec: SessionSpec) -> dict[str, Any]:
    """A rest run's rig options: its venting wait lasts up to ``rest`` s, and it never tares."""
    opts = prepare(spec)
    if "config" in opts:
        opts = dict(opts, config=dict(opts["config"], tare_samples=0, rest_timeout_s=float(rest)))
    return opts


def _resting(prepare: Any, rest: float) -> Any:
    """A rig kind's ``prepare`` for a rest run (module-level and partial: the kind goes to the loop process)."""
    return functools.partial(_prepare_rest, prepare, rest)


def spec_request(body: ExperimentIn, arm: int, realtime: bool, trial: int = 0) -> dict[str, Any]:
    """The session request of trial ``trial`` (from 0) of ``arm``.

    With noisy sensor models each trial draws its own noise: seed ``sensors.seed + trial``, the same
    for every controller's k-th trial (the laws meet the same noise), stored with the run. Without
    noise the trials on the sim rig are identical (a fresh deterministic plant each), so is the seed.
    """
    a = body.controllers[arm]
    out = dict(rig=body.rig, plant=body.plant, controller=a.law, gains=a.gains, plan=body.plan,
               preset=body.preset, params=body.params, rate=body.rate, realtime=realtime,
               tags=["experiment"], notes=body.notes)
    if body.sensors is not None:
        sensors = body.sensors.model_dump()
        if any(sensors[k] > 0 for k in ("tracker_noise", "rate_noise", "pressure_noise")):
            sensors["seed"] = (sensors["seed"] + trial) % 2**32
        out["sensors"] = sensors
    return out
