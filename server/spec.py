"""One session spec: the request body, validated once, in one function (:func:`build_spec`).

The API gives it the request body (:class:`SessionIn`), scripts and the CLI a plain dict; both
end as one :class:`SessionSpec`, which renders its own run row (:meth:`SessionSpec.run_row`)
and the settings part of a session snapshot (:meth:`SessionSpec.describe`). Pydantic checks
types and ranges; :func:`build_spec` checks what needs the science (the preset, the gains, the
setpoint's equilibrium) and the rig kind's own limits. Every problem is a
:class:`~softpneu.server.errors.FieldError` whose ``loc`` names the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, ValidationError

from softpneu.controllers import Controller
from softpneu.equilibrium import check_setpoint
from softpneu.errors import InputError
from softpneu.hardware.simrig import SensorModel
from softpneu.params import Params
from softpneu.params import preset as get_preset
from softpneu.plan import DISTURBANCES, Plan, check_plan, parse_plan
from softpneu.simulate import BASE_CHANNELS, prepare

from .errors import FieldError, field_error
from .rigkinds import RigKind, RigKinds

__all__ = ["SessionSpec", "SessionIn", "SetpointIn", "SensorsIn", "build_spec", "build_params", "fits_float",
           "DISTURBANCES", "MAX_TICKS", "MAX_RATE"]

#: Longest run, in control ticks (about 5.5 h at 1 kHz).
MAX_TICKS = 20_000_000
MAX_RATE = 10_000.0

Finite = Annotated[float, Field(allow_inf_nan=False)]
Tag = Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=64)]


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


def _setpoint_or_plan(schema: dict[str, Any]) -> None:
    """The schema says what :func:`build_spec` holds: a setpoint, or a plan (then no setpoint, no duration)."""
    schema["anyOf"] = [
        {"required": ["setpoint"], "properties": {"setpoint": {"type": "object"}, "plan": {"type": "null"}}},
        {"required": ["plan"], "properties": {"plan": {"type": "object"}, "setpoint": {"type": "null"},
                                              "duration": {"type": "null"}}},
    ]


class SessionIn(BaseModel):
    """Start a session: one closed loop on one rig, stored as a run."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=_setpoint_or_plan)
    rig: str = Field("sim", description="rig kind: see GET /api/presets (rigs)")
    plant: str = Field("planar", description="planar or spatial")
    controller: str = Field("idapbc", description="controller name, see GET /api/controllers")
    gains: dict[str, Any] = Field(default_factory=dict, description="gains by name; missing ones take the defaults")
    setpoint: SetpointIn | None = Field(None, description="constant setpoint (or give a plan)")
    duration: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = Field(
        None, description="seconds (default 10; a plan gives its own)")
    plan: dict[str, Any] | None = Field(None, description="an experiment plan in place of setpoint and duration: "
                                        "duration, steps (setpoint, ramp, sine, disturbances), suspenders "
                                        "(docs/plans.md)")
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


@dataclass
class SessionSpec:
    """A validated session request: everything a loop needs, picklable for a loop process."""

    rig: str
    kind: RigKind
    plant: str
    controller: Controller
    params: Params  # as the loop runs (after softpneu.simulate.prepare)
    preset: str
    setpoint: tuple[float, float]
    duration: float
    rate: float
    realtime: bool
    plan: Plan | None = None  # the session's plan: given, or a one-step plan of its setpoint and duration
    plan_given: bool = False
    sensors: SensorModel = field(default_factory=SensorModel)
    overrides: dict[str, Any] = field(default_factory=dict)
    scenario: str | None = None
    tags: list[str] = field(default_factory=list)
    notes: str = ""
    rig_options: dict[str, Any] = field(default_factory=dict)

    @property
    def spatial(self) -> bool:
        return self.plant == "spatial"

    @property
    def ticks(self) -> int:
        return int(round(self.duration * self.rate))

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(BASE_CHANNELS) + tuple(self.controller.estimate_names)

    @property
    def virtual_time(self) -> bool:
        """Runs on virtual time: a simulated rig never skips a tick, whatever the machine's load."""
        return self.kind.virtual_time

    def setpoint_dict(self) -> dict[str, float]:
        return dict(theta=self.setpoint[0], gamma=self.setpoint[1])

    def run_row(self) -> dict[str, Any]:
        """The run's row in the store (its settings; the store adds id and timestamps)."""
        return dict(rig=self.rig, plant=self.plant, controller=self.controller.name,
                    gains=dict(self.controller.gains), setpoint=self.setpoint_dict(),
                    parameters=self.params.as_dict(), preset=self.preset, sensors=self.sensors.as_dict(),
                    scenario=self.scenario, rate=self.rate, duration=self.duration, realtime=self.realtime,
                    tags=list(self.tags), notes=self.notes, channels=list(self.channels),
                    plan=self.plan.as_dict() if self.plan_given and self.plan is not None else None)

    def describe(self) -> dict[str, Any]:
        """The settings part of a session snapshot (same names as the stored run's)."""
        return dict(rig=self.rig, plant=self.plant, controller=self.controller.name,
                    gains=dict(self.controller.gains), duration=self.duration, rate=self.rate,
                    realtime=self.realtime, channels=list(self.channels),
                    plan=self.plan.as_dict() if self.plan_given and self.plan is not None else None)


def fits_float(loc: tuple, value: Any) -> Any:
    """JSON integers have no size limit; one that no float can hold is refused here (not a 500)."""
    if isinstance(value, int) and not isinstance(value, bool):
        try:
            float(value)
        except OverflowError:
            raise FieldError(loc, "number too large") from None
    return value


def build_params(preset: str, params: dict[str, Any] | None, disturbances: dict[str, Any] | None) -> Params:
    """The preset with parameter overrides and disturbances applied; FieldError names the culprit."""
    try:
        base = get_preset(preset)
    except InputError as exc:
        raise FieldError(("body", "preset"), exc.message) from None
    for part, values in (("params", params or {}), ("disturbances", disturbances or {})):
        if part == "disturbances":
            for name in values:
                if name not in DISTURBANCES:
                    raise FieldError(("body", part, name), f"not a disturbance (known: {', '.join(DISTURBANCES)})")
        typed: dict[str, Any] = {}
        text: dict[str, str] = {}
        for name, v in values.items():
            fits_float(("body", part, name), v)
            (text if isinstance(v, str) else typed)[name] = v
        try:
            if text:
                base = base.with_overrides(text)
            if typed:
                base = base.replace(**typed)
        except InputError as exc:
            raise field_error(exc, group=part) from None
        except TypeError as exc:  # e.g. a value of a type dataclasses cannot even compare
            raise FieldError(("body", part), str(exc)) from None
    return base


def _request(body: SessionIn | dict[str, Any]) -> SessionIn:
    if isinstance(body, SessionIn):
        return body
    try:
        return SessionIn.model_validate(body)
    except ValidationError as exc:  # a script's dict: the same 422 the API gives
        err = exc.errors()[0]
        raise FieldError(("body", *err.get("loc", ())), str(err.get("msg", ""))) from None


def build_spec(body: SessionIn | dict[str, Any], rigs: RigKinds) -> SessionSpec:
    """The one validation of a session request (API body or a script's dict) into a SessionSpec.

    Nothing is started here: a rig kind's ``prepare`` (which may start the emulator) runs only
    after the session has been admitted (:meth:`softpneu.server.manager.SessionManager.start`).
    """
    req = _request(body)
    try:
        return _build(req, rigs)
    except ArithmeticError as exc:  # extreme values the model cannot be evaluated for (e.g. A * r underflows)
        raise FieldError(("body", "params"), f"the model cannot be evaluated for these values ({exc})") from None


def _build(req: SessionIn, rigs: RigKinds) -> SessionSpec:
    kind = rigs.get(req.rig)
    if kind.realtime_only and not req.realtime:
        raise FieldError(("body", "realtime"), f"the {kind.name} rig runs in real time only")
    rate, preset = req.rate, req.preset
    if rate is None or preset is None:
        default_rate, default_preset = kind.defaults()
        rate = default_rate if rate is None else rate
        preset = default_preset if preset is None else preset
    par = build_params(preset, req.params, req.disturbances)
    for name, v in req.gains.items():
        fits_float(("body", "gains", name), v)
    try:
        ctrl = Controller(req.controller, req.plant, req.gains)
        par = prepare(ctrl, par, req.plant)
    except InputError as exc:
        group = "params" if type(exc).__name__ == "SimulationError" else None
        raise field_error(exc, group=group) from None
    spatial = req.plant == "spatial"
    if req.plan is not None:
        for name in ("setpoint", "duration"):
            if getattr(req, name) is not None:
                raise FieldError(("body", name), "the plan gives the setpoints and the duration: leave it out")
        try:
            plan = parse_plan(req.plan)
            if ctrl.spec.uses_setpoint:
                check_plan(plan, par, spatial)
        except InputError as exc:
            raise field_error(exc) from None
        theta, gamma = plan.first_setpoint
        duration = plan.duration
    else:
        if req.setpoint is None:
            raise FieldError(("body", "setpoint"), "give a setpoint (or a plan)")
        theta, gamma = req.setpoint.theta, req.setpoint.gamma
        duration = 10.0 if req.duration is None else req.duration
        if ctrl.spec.uses_setpoint:
            try:
                check_setpoint(par, spatial, theta, gamma)
            except InputError as exc:
                raise field_error(exc) from None
        plan = parse_plan(dict(duration=duration, steps=[dict(at=0.0, setpoint=dict(theta=theta, gamma=gamma))]))
    ticks = int(round(duration * rate))
    where = ("body", "plan", "duration") if req.plan is not None else ("body", "duration")
    if ticks < 1:
        raise FieldError(where, f"{duration:g} s is shorter than one control period at {rate:g} Hz")
    if ticks > MAX_TICKS:
        raise FieldError(where, f"{duration:g} s at {rate:g} Hz is {ticks} ticks, more than {MAX_TICKS}")
    try:
        sens = SensorModel(**(req.sensors.model_dump() if req.sensors else {}))
    except InputError as exc:
        raise field_error(exc) from None
    spec = SessionSpec(rig=req.rig, kind=kind, plant=req.plant, controller=ctrl, params=par, preset=preset,
                       setpoint=(float(theta), float(gamma)), duration=float(duration), rate=float(rate),
                       realtime=bool(req.realtime), plan=plan, plan_given=req.plan is not None, sensors=sens,
                       overrides={**req.params, **req.disturbances},
                       scenario=req.scenario, tags=list(req.tags), notes=req.notes or "")
    if kind.check is not None:
        kind.check(spec)
    return spec


def finite_setpoint(theta: Any, gamma: Any, params: Params, spatial: bool) -> tuple[float, float]:
    """A new setpoint for a running session, checked like the first one."""
    for name, v in (("theta", theta), ("gamma", gamma)):
        fits_float(("body", "setpoint", name), v)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise FieldError(("body", "setpoint", name), f"must be a finite number, got {v!r}")
    try:
        check_setpoint(params, spatial, float(theta), float(gamma))
    except InputError as exc:
        raise field_error(exc) from None
    return float(theta), float(gamma)
