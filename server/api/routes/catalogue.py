"""What the server offers: controllers, presets, scenarios, rigs, and the stability check."""

from __future__ import annotations

import logging
from typing import Annotated, Any

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field

from softpneu.controllers import CONTROLLERS, PLANTS
from softpneu.equilibrium import THETA_MAX
from softpneu.errors import InputError
from softpneu.params import PRESETS, Params
from softpneu.scenarios import SCENARIOS
from softpneu.server.api.routes.deps import RigsDep
from softpneu.server.errors import FieldError, field_error
from softpneu.server.spec import DISTURBANCES, SetpointIn, build_params, fits_float
from softpneu.server.store import jsonsafe

__all__ = ["router", "CheckIn", "API_VERSION"]

log = logging.getLogger("softpneu.server")
API_VERSION = "0.1"
router = APIRouter()


class CheckSetpointIn(SetpointIn):
    """The check's equilibrium: theta* in (0, pi/2] (the bound :func:`softpneu.stability.check` holds it to)."""

    model_config = ConfigDict(extra="forbid", strict=True)  # a number is a number (no true for 1)
    theta: Annotated[float, Field(gt=0, le=THETA_MAX, allow_inf_nan=False)]


class CheckIn(BaseModel):
    """The core's stability check for a law, its gains and the model (the panel's live badge)."""

    model_config = ConfigDict(extra="forbid", strict=True)  # what the schema says: no true for 1
    plant: str = "planar"
    controller: str = "idapbc"
    gains: dict[str, Any] = Field(default_factory=dict)
    setpoint: CheckSetpointIn = Field(default_factory=lambda: CheckSetpointIn(theta=0.5))
    rig: str = Field("sim", description="the rig whose default preset applies when preset is not given")
    preset: str | None = Field(None, description="parameter preset (default: the rig's)")
    params: dict[str, Any] = Field(default_factory=dict)
    disturbances: dict[str, Any] = Field(default_factory=dict)
    sigma0: Annotated[float, Field(ge=0, le=1e3, allow_inf_nan=False,
                                   description="bound of |sigma| <= sigma0 |q'|")] = 0.0
    c1: Annotated[float, Field(ge=0, le=1e6, allow_inf_nan=False)] | None = None
    c2: Annotated[float, Field(ge=0, le=1e6, allow_inf_nan=False)] | None = None
    local: bool = Field(False, strict=True, description="also the local (linearised) analysis: slower")


def scenario_case(name: str, case: Any) -> dict[str, Any]:
    """A case of a paper scenario, with the session request that runs it (all parameters given)."""
    setpoint = dict(theta=case.setpoint[0], gamma=case.setpoint[1])
    session = dict(rig="sim", plant=case.plant, controller=case.controller, gains=dict(case.gains), setpoint=setpoint,
                   duration=case.duration, preset="paper-sim", params=jsonsafe(case.params.as_dict()),
                   scenario=f"{name}/{case.panel}/{case.label}", realtime=False)
    return dict(label=case.label, panel=case.panel, controller=case.controller, plant=case.plant,
                gains=dict(case.gains), setpoint=setpoint, duration=case.duration, plotted=case.plotted,
                session=session)


@router.get("/api", tags=["meta"])
def api_root() -> dict[str, Any]:
    """The API's name and version, and where its documentation is."""
    return dict(name="softpneu", version=API_VERSION, docs="/docs", openapi="/openapi.json")


@router.get("/api/controllers", tags=["catalogue"])
def controllers() -> dict[str, Any]:
    """Every controller on every plant with its gain schema (defaults, bounds, descriptions)."""
    return jsonsafe(dict(plants=list(PLANTS), controllers=[spec.as_dict() for spec in CONTROLLERS.values()]))


@router.get("/api/presets", tags=["catalogue"])
def presets(rigs: RigsDep) -> dict[str, Any]:
    """Parameter presets, every parameter with its default and meaning, disturbances and rigs."""
    return jsonsafe(dict(
        presets=[dict(name=name, params=p.as_dict()) for name, p in PRESETS.items()],
        parameters=Params.describe(), disturbances=list(DISTURBANCES), rigs=rigs.names(),
        scenarios=list(SCENARIOS),
    ))


@router.get("/api/scenarios", tags=["catalogue"])
def scenarios() -> dict[str, Any]:
    """The paper's simulation scenarios (Figs. 2-5), each case with a ready ``POST /api/sessions`` body."""
    return jsonsafe(dict(scenarios={name: [scenario_case(name, c) for c in make()]
                                    for name, make in SCENARIOS.items()}))


@router.post("/api/check", tags=["catalogue"])
def stability_check(body: CheckIn, rigs: RigsDep) -> dict[str, Any]:
    """The paper's stability conditions for a controller and gains (changes nothing; no token needed)."""
    from softpneu.stability import check

    preset = body.preset if body.preset is not None else rigs.get(body.rig).defaults()[1]
    params = build_params(preset, body.params, body.disturbances)
    for name, v in body.gains.items():
        fits_float(("body", "gains", name), v)
    try:
        report = check(body.controller, body.plant, body.gains, params, sigma0=body.sigma0, c1=body.c1, c2=body.c2,
                       setpoint=(body.setpoint.theta, body.setpoint.gamma), local=body.local)
    except InputError as exc:
        raise field_error(exc) from None
    except ArithmeticError as exc:  # extreme inputs the analysis cannot evaluate
        log.warning("stability check overflowed for %s: %s", body.model_dump(), exc)
        raise FieldError(("body",), f"the analysis cannot be evaluated for these values ({exc})") from None
    return jsonsafe(report.as_dict())
