"""The request bodies of the four POSTs that run the science, as exact JSON Schemas built from the registries.

Pydantic documents ``gains``, ``params``, ``disturbances`` and ``plan`` as free-form objects and ``controller``,
``plant``, ``rig`` and ``preset`` as strings; the server then refuses most of what a client could send by that
description. :func:`body_schemas` states what the server holds, from the registries the app has loaded (the laws
of installed packages and of ``SOFTPNEU_LAW_FILES`` included, the store's presets included):

- ``controller`` x ``plant``: one branch per law and plant it runs on (:data:`softpneu.controllers.CONTROLLERS`),
  each with the law's gains (their bounds) and the plant's setpoint (theta* in (0, pi/2]; gamma* 0 on the planar
  plant, in (-pi/3, pi/3) on the spatial one);
- ``rig``: the kinds this server can start (``serial`` only with a rig configuration); a real-time-only kind
  with ``realtime: true``;
- ``preset``: the presets known; ``params`` and ``disturbances``: each parameter with its type and bounds
  (:class:`softpneu.params.Params`' metadata); ``plan``: its fields, the three kinds of step, the suspenders.

What JSON Schema cannot say (a rule between fields, or one that needs the model) is listed in
:data:`BEYOND_SCHEMA` and in each operation's description: these requests get a 422 naming the field.
"""

from __future__ import annotations

import math
import re
from dataclasses import fields
from typing import Any

from softpneu.controllers import CONTROLLERS, PLANTS
from softpneu.design import MAX_POINTS, METHODS, metric_names
from softpneu.equilibrium import THETA_MAX
from softpneu.params import ACTUATORS, EXHAUST_MODELS, Params
from softpneu.plan import AXES, DISTURBANCES, MAX_STEPS
from softpneu.suspenders import ACTIONS, known_channels

__all__ = ["body_schemas", "BEYOND_SCHEMA", "beyond_schema"]

GAMMA_MAX = math.pi / 3

#: The rules JSON Schema cannot state, per operation body: ``(loc prefix, message pattern, what it says)``. A
#: schema-valid body that breaks one is refused with a 422 whose ``loc`` starts with the prefix.
BEYOND_SCHEMA: list[tuple[tuple[str, ...], str, str]] = [
    (("body", "setpoint"), r"needs|above the supply|below atmospheric|outside|leave it out|has no gamma",
     "the setpoint is an equilibrium the model can reach (the supply pressure, the chambers' pressures: "
     "softpneu.equilibrium.check_setpoint), under the preset with the overrides; not given next to a sweep's plan "
     "(expressible, but a schema of absent properties is one schemathesis cannot generate from)"),
    (("body", "duration"), r"shorter than one control period|ticks, more than|at least 2 control ticks|leave it out",
     "duration x rate is at least one tick (a sweep's point: two) and at most 20,000,000 ticks"),
    (("body", "axes"), r"", "a sweep's axes: values within the parameter's or gain's bounds, lo below hi, a log axis "
     "above 0, no name twice, at most 200,000 points and 2e6 simulated seconds in all (softpneu.design)"),
    (("body", "uncertainty"), r"", "montecarlo's uncertainty: a parameter not also an axis, with a nominal value "
     "other than 0 and a range within its bounds"),
    (("body", "plan"), r"", "a plan's times: steps in order, inside the duration, the first setpoint at 0 s, a ramp "
     "or sine ended before the next; its setpoints reachable under the disturbances in force; duration x rate "
     "within one and 20,000,000 ticks; a suspender's channel one the law logs (softpneu.plan, docs/plans.md)"),
    (("body", "params"), r"", "parameters together: u_max > u_min, P0 > Patm, a model the integrator can run"),
    (("body", "disturbances"), r"", "the disturbances with the parameters (as params)"),
    (("body", "gains"), r"", "gains together (a law's own rule between its gains, e.g. a ratio)"),
    (("body",), r"cannot be evaluated", "the stability analysis of extreme values (an overflow)"),
]


def beyond_schema(loc: list[Any], msg: str) -> bool:
    """Is a 422 at ``loc`` with ``msg`` one of the rules :data:`BEYOND_SCHEMA` lists?

    Parameters
    ----------
    loc : list
        The error's ``loc`` (``["body", "plan", "steps", 1, "at"]``).
    msg : str
        Its message.

    Returns
    -------
    bool
    """
    for prefix, pattern, _ in BEYOND_SCHEMA:
        if tuple(loc[: len(prefix)]) == prefix and re.search(pattern, msg):
            return True
    return False


def _number(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "number"}
    if lo is not None:
        out["exclusiveMinimum" if lo_open else "minimum"] = lo
    if hi is not None:
        out["maximum"] = hi
    return out


def param_schema(name: str) -> dict[str, Any]:
    """One parameter's value as :class:`~softpneu.params.Params` checks it (``__post_init__``)."""
    f = {f.name: f for f in fields(Params)}[name]
    if name == "exhaust":
        return {"enum": list(EXHAUST_MODELS)}
    if name == "actuator":
        return {"enum": list(ACTUATORS)}
    if name == "self_weight":
        return {"type": "boolean"}
    if name == "n":
        return {"type": "integer", "minimum": 1, "maximum": 20}
    meta = f.metadata
    lo = 0.0 if (meta["positive"] or meta["nonneg"]) else None
    return _number(lo, meta["hi"], lo_open=bool(meta["positive"])) | {"description": meta["doc"]}


def params_schema(names: list[str] | tuple[str, ...] | None = None) -> dict[str, Any]:
    names = list(names) if names is not None else Params.names()
    return {"type": "object", "additionalProperties": False,
            "properties": {n: param_schema(n) for n in names}}


def gains_schema(law: str, plant: str) -> dict[str, Any]:
    spec = CONTROLLERS[(law, plant)]
    props = {g.name: _number(g.lo, g.hi, lo_open=bool(g.lo_open)) | {"description": g.doc} for g in spec.gains}
    return {"type": "object", "additionalProperties": False, "properties": props}


def setpoint_schema(plant: str, *, required: bool = True) -> dict[str, Any]:
    gamma = ({"type": "number", "exclusiveMinimum": -GAMMA_MAX, "exclusiveMaximum": GAMMA_MAX}
             if plant == "spatial" else {"const": 0})
    out = {"type": "object", "additionalProperties": False,
           "properties": {"theta": {"type": "number", "exclusiveMinimum": 0, "maximum": THETA_MAX}, "gamma": gamma}}
    if required:
        out["required"] = ["theta"]
    return out


def plan_schema(plant: str) -> dict[str, Any]:
    """A plan's structure (:func:`softpneu.plan.parse_plan`); its times' rules are :data:`BEYOND_SCHEMA`'s."""
    sp = setpoint_schema(plant, required=False) | {"minProperties": 1}
    at = {"type": "number", "minimum": 0}
    setpoint_step = {"type": "object", "additionalProperties": False, "required": ["at", "setpoint"],
                     "properties": {"at": at, "setpoint": sp, "ramp": {"type": "number", "exclusiveMinimum": 0}}}
    sine_step = {"type": "object", "additionalProperties": False, "required": ["at", "sine"], "properties": {
        "at": at, "sine": {"type": "object", "additionalProperties": False,
                           "required": ["axis", "amplitude", "frequency", "until"],
                           "properties": {"axis": {"enum": list(AXES) if plant == "spatial" else ["theta"]},
                                          "amplitude": {"type": "number", "exclusiveMinimum": 0},
                                          "frequency": {"type": "number", "exclusiveMinimum": 0},
                                          "until": {"type": "number", "exclusiveMinimum": 0}}}}}
    dist_step = {"type": "object", "additionalProperties": False, "required": ["at", "disturbances"],
                 "properties": {"at": at, "disturbances": params_schema(DISTURBANCES) | {"minProperties": 1}}}
    bound = {"type": "number"}
    suspender = {"type": "object", "additionalProperties": False, "required": ["channel"],
                 "oneOf": [{"required": ["above"]}, {"required": ["below"]}, {"required": ["outside"]}],
                 "properties": {"channel": {"enum": list(known_channels())}, "above": bound, "below": bound,
                                "outside": {"type": "array", "items": bound, "minItems": 2, "maxItems": 2},
                                "for": {"type": "number", "minimum": 0}, "action": {"enum": list(ACTIONS)},
                                "resume_after": {"type": "number", "minimum": 0}}}
    return {"type": "object", "additionalProperties": False, "required": ["duration", "steps"], "properties": {
        "duration": {"type": "number", "exclusiveMinimum": 0},
        "steps": {"type": "array", "minItems": 1, "maxItems": MAX_STEPS,
                  "items": {"anyOf": [setpoint_step, sine_step, dist_step]},
                  # a setpoint at 0 s with theta, not ramped (that it comes first: BEYOND_SCHEMA)
                  "contains": {"type": "object", "additionalProperties": False, "required": ["at", "setpoint"],
                               "properties": {"at": {"const": 0}, "setpoint": setpoint_schema(plant)}}},
        "suspenders": {"type": "array", "items": suspender}}}


def _ref(name: str) -> dict[str, Any]:
    return {"$ref": f"#/components/schemas/{name}"}


def shared_schemas() -> dict[str, dict[str, Any]]:
    """The parts the bodies share, as components (each body refers to them)."""
    out = {"ParamsIn": params_schema(), "DisturbancesIn": params_schema(DISTURBANCES)}
    for law, plant in _laws():
        out[f"Gains_{law}_{plant}"] = gains_schema(law, plant)
    for plant in PLANTS:
        out[f"Setpoint_{plant}"] = setpoint_schema(plant)
        out[f"Plan_{plant}"] = plan_schema(plant)
    return out


def _laws() -> list[tuple[str, str]]:
    return sorted(CONTROLLERS)


def _branch(base: dict[str, Any], law: str, plant: str, *, defaults: dict[str, str],
            extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """``base`` (an object schema) for one law on one plant: its names as constants, its gains."""
    props = dict(base.get("properties", {}))
    props["controller"] = {"const": law}
    props["plant"] = {"const": plant}
    if "gains" in props:
        props["gains"] = _ref(f"Gains_{law}_{plant}")
    props.update(extra or {})
    required = list(base.get("required", []))
    required += [k for k, v in (("controller", law), ("plant", plant)) if defaults.get(k) != v]
    out = {k: v for k, v in base.items() if k not in ("properties", "required", "anyOf", "title", "description")}
    out.update(type="object", properties=props, additionalProperties=False)
    if required:
        out["required"] = sorted(set(required))
    return out


def _session(base: dict[str, Any], names: dict[str, list[str]], realtime_only: list[str]) -> dict[str, Any]:
    branches = []
    for law, plant in _laws():
        common = dict(params=_ref("ParamsIn"), disturbances=_ref("DisturbancesIn"))
        with_setpoint = _branch(base, law, plant, defaults=dict(controller="idapbc", plant="planar"),
                                extra=dict(common, setpoint=_ref(f"Setpoint_{plant}"), plan={"type": "null"}))
        with_setpoint["required"] = sorted(set(with_setpoint.get("required", [])) | {"setpoint"})
        with_plan = _branch(base, law, plant, defaults=dict(controller="idapbc", plant="planar"),
                            extra=dict(common, plan=_ref(f"Plan_{plant}"), setpoint={"type": "null"},
                                       duration={"type": "null"}))
        with_plan["required"] = sorted(set(with_plan.get("required", [])) | {"plan"})
        branches += [with_setpoint, with_plan]
    return _wrap(base, branches, names, realtime_only)


def _wrap(base: dict[str, Any], branches: list[dict[str, Any]], names: dict[str, list[str]],
          realtime_only: list[str]) -> dict[str, Any]:
    for b in branches:
        props = b["properties"]
        if "rig" in props:
            props["rig"] = {"enum": names["rig"], "default": base["properties"]["rig"].get("default", "sim")}
        if "preset" in props:
            nullable = "anyOf" in base["properties"]["preset"] or base["properties"]["preset"].get("type") == "null"
            enum = {"enum": names["preset"]}
            props["preset"] = {"anyOf": [enum, {"type": "null"}]} if nullable else enum
    out: dict[str, Any] = {"title": base.get("title"), "description": base.get("description", ""),
                           "anyOf": branches}
    if realtime_only and "realtime" in base.get("properties", {}):
        out["if"] = {"required": ["rig"], "properties": {"rig": {"enum": realtime_only}}}
        out["then"] = {"properties": {"realtime": {"const": True}}}
    return out


def _check(base: dict[str, Any], names: dict[str, list[str]], realtime_only: list[str]) -> dict[str, Any]:
    branches = []
    for law, plant in _laws():
        sp = base["properties"].get("setpoint", {})
        b = _branch(base, law, plant, defaults=dict(controller="idapbc", plant="planar"),
                    extra=dict(params=_ref("ParamsIn"), disturbances=_ref("DisturbancesIn"),
                               setpoint=setpoint_schema(plant) | {k: v for k, v in sp.items() if k == "default"}))
        branches.append(b)
    return _wrap(base, branches, names, [])


def _experiment(base: dict[str, Any], names: dict[str, list[str]], realtime_only: list[str]) -> dict[str, Any]:
    branches = []
    for plant in PLANTS:
        laws = [law for law, p in _laws() if p == plant]
        if not laws:
            continue
        arms = []
        for law in laws:
            for key in ("controller", "name"):
                arms.append({"type": "object", "additionalProperties": False, "required": [key],
                             "properties": {key: {"const": law}, "gains": _ref(f"Gains_{law}_{plant}")}})
        props = dict(base["properties"])
        controllers = dict(props["controllers"])
        controllers["items"] = {"anyOf": arms}
        props.update(plant={"const": plant}, controllers=controllers, plan=_ref(f"Plan_{plant}"),
                     params=_ref("ParamsIn"))
        b = {"type": "object", "additionalProperties": False, "properties": props,
             "required": sorted(set(base.get("required", [])) | ({"plant"} if plant != "planar" else set()))}
        branches.append(b)
    out = _wrap(base, branches, names, realtime_only)
    if realtime_only:
        out["then"] = {"properties": {"realtime": {"enum": [True, None]}}}
    return out


def _sweep(base: dict[str, Any], names: dict[str, list[str]], realtime_only: list[str]) -> dict[str, Any]:
    """A sweep (:func:`softpneu.design.design_from_spec`): one branch per law and plant and per kind of method."""
    numeric = [f.name for f in fields(Params) if f.name not in ("exhaust", "actuator", "self_weight")]
    branches = []
    for law, plant in _laws():
        gains = [g.name for g in CONTROLLERS[(law, plant)].gains]
        sp_names = ["theta", "gamma"] if plant == "spatial" else ["theta"]
        ranged = {"type": "object", "additionalProperties": False, "required": ["name", "lo", "hi"],
                  "properties": {"name": {"enum": numeric + gains + sp_names}, "lo": {"type": "number"},
                                 "hi": {"type": "number"}, "num": {"type": "integer", "minimum": 1,
                                                                   "maximum": MAX_POINTS},
                                 "log": {"type": "boolean"}}}
        listed = {"type": "object", "additionalProperties": False, "required": ["name", "values"],
                  "properties": {"name": {"enum": Params.names() + gains + sp_names + ["controller"]},
                                 "values": {"type": "array", "minItems": 1}, "log": {"type": "boolean"}}}
        props = dict(base["properties"])
        props.update(
            controller={"anyOf": [{"const": law}, {"type": "array", "minItems": 1, "items": {"const": law}}]},
            plant={"const": plant}, preset={"enum": names["preset"]}, params=_ref("ParamsIn"),
            gains=_ref(f"Gains_{law}_{plant}"), setpoint=setpoint_schema(plant, required=False),
            duration={"type": "number", "exclusiveMinimum": 0, "maximum": 3600},
            rate={"type": "number", "minimum": 1, "maximum": 1e5},
            seed={"type": "integer", "minimum": 0, "maximum": 2**32 - 1},
            plan={"anyOf": [_ref(f"Plan_{plant}"), {"type": "null"}]},
            metrics={"type": "array", "items": {"enum": metric_names(plant)}},
            scheduler={"anyOf": [{"type": "string", "maxLength": 300, "pattern": "^(tcp|tls|inproc)://"},
                                 {"type": "null"}]})
        n = {"type": "integer", "minimum": 1, "maximum": MAX_POINTS}
        no_uncertainty = {"type": "object", "maxProperties": 0}
        uncertainty = {"type": "object", "minProperties": 1, "additionalProperties": False, "properties": {
            k: {"type": "number", "exclusiveMinimum": 0, "exclusiveMaximum": 1} for k in numeric if k != "n"}}
        grid_axis = dict(ranged, required=["name", "lo", "hi", "num"])
        kinds = [
            (dict(method={"const": "grid"}, n={"type": "null"}, uncertainty=no_uncertainty,
                  axes={"type": "array", "minItems": 1, "items": {"anyOf": [grid_axis, listed]}}), []),
            (dict(method={"enum": [m for m in METHODS if m not in ("grid", "montecarlo")]}, n=n,
                  uncertainty=no_uncertainty, axes={"type": "array", "minItems": 1,
                                                    "contains": ranged, "items": {"anyOf": [ranged, listed]}}),
             ["method", "n"]),
            (dict(method={"const": "montecarlo"}, n=n, uncertainty=uncertainty,
                  axes={"type": "array", "items": {"anyOf": [ranged, listed]}}), ["method", "n", "uncertainty"]),
        ]
        for extra, required in kinds:
            req = set(required) | ({"controller"} if law != "idapbc" else set()) | (
                {"plant"} if plant != "planar" else set())
            branches.append({"type": "object", "additionalProperties": False, "properties": {**props, **extra},
                             **({"required": sorted(req)} if req else {})})
    return {"title": base.get("title"), "description": base.get("description", ""), "anyOf": branches}


def body_schemas(schemas: dict[str, Any], names: dict[str, list[str]], realtime_only: list[str]) -> None:
    """Replace the pydantic schemas of the bodies in ``schemas`` (the document's components) by exact ones.

    Parameters
    ----------
    schemas : dict
        The document's ``components.schemas``, changed in place (the shared parts added).
    names : dict
        The registries' names: ``rig``, ``plant``, ``controller``, ``preset`` (lists of str).
    realtime_only : list of str
        The rig kinds that run in real time only.
    """
    schemas.update(shared_schemas())
    for title, make in (("SessionIn", _session), ("CheckIn", _check), ("ExperimentIn", _experiment),
                        ("SweepIn", _sweep)):
        if title in schemas and "properties" in schemas[title]:
            schemas[title] = make(schemas[title], names, realtime_only)
