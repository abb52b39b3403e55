"""Designs of experiments over gains, model parameters, disturbances and setpoints, and their evaluation.

A :class:`Design` is a controller and plant, a base point (parameters, gains, setpoint) and a list
of :class:`Axis` to vary. :meth:`Design.points` expands it into points, each a ``{axis: value}``
dict:

- ``grid``: the Cartesian product of the axes (``num`` values each, or explicit ``values``);
- ``random``: ``n`` points uniform in the box of the numeric axes (log-uniform on ``log`` axes);
- ``lhs``: ``n`` points of a Latin hypercube (:class:`scipy.stats.qmc.LatinHypercube`) in the box;
- ``montecarlo``: robustness to parameter uncertainty, ``n`` points uniform in
  ``nominal * (1 +- x)`` for each ``{parameter: x}`` of ``uncertainty`` (e.g. +-20 % on ``k``,
  ``D0``, ``V0`` and the exhaust outflow ``delta_e``), plus any explicit axes.

Axes with explicit ``values`` (and the categorical ``controller`` axis) are crossed with the
sampled points in ``random``, ``lhs`` and ``montecarlo``: every controller sees the same sample,
so their distributions are compared on common random numbers.

Axis names are the short names of the model (``D0``, ``k``, ``V0``, ``delta_e`` = the exhaust
outflow delta', ``f0``, ``sigma_amp``, ... see :class:`~softpneu.params.Params`), the gains
(``kp``, ``alpha``, ...), the setpoint (``theta``, ``gamma``) and ``controller``; a prefix
``params.``, ``gains.`` or ``setpoint.`` is accepted. Every invalid input raises
:class:`DesignError` (an :class:`~softpneu.errors.InputError`) whose ``loc`` says where in the
specification the problem is, e.g. ``("axes", 0, "hi")``.

:func:`evaluate` runs points as closed loops with the batch mode
(:func:`softpneu.batch.simulate_batch`, every sample kept so that the metrics equal those of
:func:`softpneu.simulate.simulate`) and returns their metrics; a point that cannot run (an
unreachable setpoint, an invalid parameter) or that blows up (a non-finite state) comes back
``failed`` with its message, the others are unaffected.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from .controllers import Controller, controller_spec
from .errors import InputError
from .params import ParamError, Params, preset
from .plan import Plan, check_plan, parse_plan

__all__ = ["Axis", "Design", "DesignError", "METHODS", "MAX_POINTS", "design_from_spec", "evaluate",
           "canonical_name", "apply_point"]

METHODS = ("grid", "random", "lhs", "montecarlo")
#: The largest design (points) accepted.
MAX_POINTS = 200_000
_SETPOINT = ("theta", "gamma")
_ALIASES = {"delta'": "delta_e", "delta_prime": "delta_e", "theta*": "theta", "gamma*": "gamma"}
#: Bytes of samples one batch may hold (every sample is kept, for exact metrics).
BATCH_BYTES = 64e6


class DesignError(InputError):
    """An invalid design; ``.loc`` is the path in the specification (``("axes", 1, "lo")``), ``.field`` its head."""

    def __init__(self, loc: tuple | str, message: str) -> None:
        loc = (loc,) if isinstance(loc, str) else tuple(loc)
        where = ".".join(str(p) for p in loc)
        super().__init__(str(loc[0]), message, text=f"{where}: {message}")
        self.loc = loc


def _param_kinds() -> dict[str, str]:
    return {f.name: str(f.type) for f in fields(Params)}


def canonical_name(name: str) -> tuple[str, str]:
    """``(kind, short name)`` of an axis name: kind is ``param``, ``gain``, ``setpoint`` or ``controller``.

    Gains are not checked here (they depend on the controller); any name that is not a
    parameter, a setpoint or ``controller`` is taken as a gain.

    Parameters
    ----------
    name : str
        An axis name, short (``D0``, ``kp``, ``theta``) or qualified (``params.D0``).
    """
    raw = name.strip()
    for prefix, kind in (("params.", "param"), ("gains.", "gain"), ("setpoint.", "setpoint")):
        if raw.startswith(prefix):
            return kind, _ALIASES.get(raw[len(prefix):], raw[len(prefix):])
    raw = _ALIASES.get(raw, raw)
    if raw == "controller":
        return "controller", raw
    if raw in _SETPOINT:
        return "setpoint", raw
    if raw in _param_kinds():
        return "param", raw
    return "gain", raw


@dataclass(frozen=True)
class Axis:
    """One varied quantity: a range ``[lo, hi]`` (``num`` grid values, ``log`` spacing) or explicit ``values``."""

    name: str
    kind: str
    lo: float | None = None
    hi: float | None = None
    num: int | None = None
    values: tuple[Any, ...] | None = None
    log: bool = False

    @property
    def numeric(self) -> bool:
        return self.values is None

    def grid(self) -> list[Any]:
        if self.values is not None:
            return list(self.values)
        assert self.lo is not None and self.hi is not None and self.num is not None
        if self.num == 1:
            return [self.lo]
        if self.log:
            return [float(v) for v in np.geomspace(self.lo, self.hi, self.num)]
        return [float(v) for v in np.linspace(self.lo, self.hi, self.num)]

    def scale(self, u: np.ndarray) -> np.ndarray:
        """Map ``u`` in [0, 1) onto the axis (log-uniform on a ``log`` axis)."""
        assert self.lo is not None and self.hi is not None
        if self.log:
            return np.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo)))
        return self.lo + u * (self.hi - self.lo)

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = dict(name=self.name)
        if self.values is not None:
            d["values"] = list(self.values)
        else:
            d.update(lo=self.lo, hi=self.hi)
            if self.num is not None:
                d["num"] = self.num
            if self.log:
                d["log"] = True
        return d


@dataclass(frozen=True)
class Design:
    """A validated design: build it with :func:`design_from_spec`."""

    controllers: tuple[str, ...]
    plant: str
    params: Params
    gains: Mapping[str, float]
    setpoint: tuple[float, float]
    duration: float
    rate: float
    method: str
    axes: tuple[Axis, ...]
    n: int | None = None
    seed: int = 0
    uncertainty: Mapping[str, float] = field(default_factory=dict)
    metrics: tuple[str, ...] = ()
    #: One plan for every point (:mod:`softpneu.plan`), in place of the setpoint and duration.
    plan: Plan | None = None

    def points(self) -> list[dict[str, Any]]:
        """Every point of the design, in a fixed order (the same for the same design and seed)."""
        cat = [a for a in self.axes if not a.numeric]
        if self.method == "grid":
            grids = [a.grid() for a in self.axes]
            return [dict(zip([a.name for a in self.axes], combo, strict=True)) for combo in itertools.product(*grids)]
        num = [a for a in self.axes if a.numeric]
        assert self.n is not None
        if self.method == "lhs":
            from scipy.stats import qmc

            u = qmc.LatinHypercube(d=len(num), seed=np.random.default_rng(self.seed)).random(self.n)
        else:
            u = np.random.default_rng(self.seed).random((self.n, len(num)))
        cols = [a.scale(u[:, j]) for j, a in enumerate(num)]
        sampled = [{a.name: _typed(self.params, a, float(cols[j][i])) for j, a in enumerate(num)}
                   for i in range(self.n)]
        out = []
        for combo in itertools.product(*[a.grid() for a in cat]):
            fixed = dict(zip([a.name for a in cat], combo, strict=True))
            out += [{**fixed, **s} for s in sampled]
        return out

    def size(self) -> int:
        cat = math.prod(len(a.grid()) for a in self.axes if not a.numeric)
        if self.method == "grid":
            return math.prod(len(a.grid()) for a in self.axes)
        return cat * int(self.n or 0)


def _typed(base: Params, axis: Axis, v: float) -> Any:
    if axis.kind == "param" and _param_kinds()[axis.name] == "int":
        return int(round(v))
    return v


def _number(loc: tuple, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        if isinstance(v, str):
            try:
                v = float(v)
            except ValueError:
                raise DesignError(loc, f"must be a number, got {v!r}") from None
        else:
            raise DesignError(loc, f"must be a number, got {v!r}")
    try:
        f = float(v)
    except OverflowError:
        raise DesignError(loc, "number too large") from None
    if math.isnan(f):
        raise DesignError(loc, "must be a number, got NaN")
    if math.isinf(f):
        raise DesignError(loc, f"must be finite, got {f}")
    return f


def _int(loc: tuple, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) and not (isinstance(v, float) and v.is_integer()):
        raise DesignError(loc, f"must be an integer, got {v!r}")
    i = int(v)
    if not lo <= i <= hi:
        raise DesignError(loc, f"must be between {lo} and {hi}, got {i}")
    return i


def _check_value(loc: tuple, kind: str, name: str, v: Any, base: Params, ctrls: Sequence[str], plant: str) -> Any:
    """One value of an axis, validated where the value alone decides (parameter fields, gain bounds)."""
    if kind == "controller":
        if not isinstance(v, str):
            raise DesignError(loc, f"must be a controller name, got {v!r}")
        _controller(loc, v, plant)
        return v
    if kind == "param":
        ptype = _param_kinds()[name]
        if ptype in ("str", "bool"):
            if ptype == "bool" and isinstance(v, str):
                v = v.strip().lower() in ("1", "true", "yes", "on")
        elif ptype == "int":
            v = _int(loc, v, 1, 20) if name == "n" else _int(loc, v, -2**31, 2**31)
        else:
            v = _number(loc, v)
        try:
            base.replace(**{name: v})
        except ParamError as exc:
            raise DesignError(loc, f"{name}: {exc.message}") from None
        return v
    v = _number(loc, v)
    if kind == "gain":
        for c in ctrls:
            spec = controller_spec(c, plant)
            known = {g.name: g for g in spec.gains}
            if name not in known:
                raise DesignError(loc, f"{name} is not a parameter, a setpoint or a gain of {c} "
                                       f"(gains: {', '.join(known)})")
            try:
                known[name].check(v)
            except InputError as exc:
                raise DesignError(loc, f"gain {name} of {c}: {exc.message}") from None
    return v


def _controller(loc: tuple, name: Any, plant: str) -> str:
    try:
        controller_spec(name, plant)
    except InputError as exc:
        raise DesignError(loc, str(exc)) from None
    return name


def _axis(i: int, spec: Any, base: Params, ctrls: Sequence[str], plant: str) -> Axis:
    loc = ("axes", i)
    if not isinstance(spec, Mapping):
        raise DesignError(loc, f"must be an object with name and lo/hi or values, got {spec!r}")
    unknown = set(spec) - {"name", "lo", "hi", "num", "values", "log"}
    if unknown:
        raise DesignError((*loc, sorted(unknown)[0]), "unknown key (known: name, lo, hi, num, values, log)")
    name = spec.get("name")
    if not isinstance(name, str) or not name.strip():
        raise DesignError((*loc, "name"), f"must be a parameter, gain or setpoint name, got {name!r}")
    kind, short = canonical_name(name)
    if kind == "param" and short not in _param_kinds():
        raise DesignError((*loc, "name"), f"unknown parameter {short!r} (known: {', '.join(Params.names())})")
    if kind == "gain":  # an unknown name: say it is neither
        for c in ctrls:
            known = [g.name for g in controller_spec(c, plant).gains]
            if short not in known:
                raise DesignError((*loc, "name"), f"unknown parameter or gain {short!r}: not a model parameter, "
                                  f"not theta/gamma, not a gain of {c} (gains: {', '.join(known)})")
    log = spec.get("log", False)
    if not isinstance(log, bool):
        raise DesignError((*loc, "log"), f"must be true or false, got {log!r}")
    if spec.get("values") is not None:
        vals = spec["values"]
        if isinstance(vals, (str, bytes)) or not isinstance(vals, Sequence):
            raise DesignError((*loc, "values"), f"must be a list, got {vals!r}")
        if not vals:
            raise DesignError((*loc, "values"), "is empty: the design has no point")
        if "lo" in spec or "hi" in spec:
            raise DesignError((*loc, "values"), "give either values or lo/hi, not both")
        checked = tuple(_check_value((*loc, "values", j), kind, short, v, base, ctrls, plant)
                        for j, v in enumerate(vals))
        return Axis(short, kind, values=tuple(dict.fromkeys(checked)))
    if kind == "controller":
        raise DesignError((*loc, "values"), "the controller axis needs values (a list of controller names)")
    if kind == "param" and _param_kinds()[short] in ("str", "bool"):
        raise DesignError((*loc, "values"), f"{short} is not numeric: give values")
    for key in ("lo", "hi"):
        if spec.get(key) is None:
            raise DesignError((*loc, key), "is required (or give values)")
    lo = _number((*loc, "lo"), spec["lo"])
    hi = _number((*loc, "hi"), spec["hi"])
    if hi < lo:
        raise DesignError((*loc, "hi"), f"reversed bounds: hi ({hi:g}) is below lo ({lo:g})")
    if hi == lo:
        raise DesignError((*loc, "hi"), f"empty range: hi equals lo ({lo:g}); give values=[{lo:g}] for one value")
    if log and lo <= 0:
        raise DesignError((*loc, "lo"), f"a log axis needs lo > 0, got {lo:g}")
    _check_value((*loc, "lo"), kind, short, lo, base, ctrls, plant)
    _check_value((*loc, "hi"), kind, short, hi, base, ctrls, plant)
    num = spec.get("num")
    if num is not None:
        num = _int((*loc, "num"), num, 0, MAX_POINTS)
        if num == 0:
            raise DesignError((*loc, "num"), "is 0: the design has no point")
    return Axis(short, kind, lo=lo, hi=hi, num=num, log=log)


_SPEC_KEYS = {"controller", "controllers", "plant", "preset", "params", "gains", "setpoint", "duration", "rate",
              "method", "axes", "n", "seed", "uncertainty", "metrics", "plan"}


def design_from_spec(spec: Mapping[str, Any]) -> Design:
    """Validate a design specification (plain JSON data) and build the :class:`Design`.

    Keys: ``controller`` (a name, or a list: a ``controller`` axis), ``plant`` (``planar``),
    ``preset`` (``paper-sim``), ``params`` (overrides, disturbances included: ``f0``, ...),
    ``gains``, ``setpoint`` (``{"theta": 0.5, "gamma": 0}``), ``duration`` (s, 10), ``rate``
    (Hz, 1000), ``method`` (``grid``), ``axes`` (list of ``{"name", "lo", "hi", "num", "log"}``
    or ``{"name", "values"}``), ``n`` (points for random, lhs and montecarlo), ``seed`` (0),
    ``uncertainty`` (``{"k": 0.2, ...}``, relative half-widths, montecarlo), ``metrics`` (names
    of :func:`softpneu.metrics.step_metrics` to keep; empty: all).

    Parameters
    ----------
    spec : mapping
        The specification, keys as above.

    Returns
    -------
    Design
        The validated design.

    Raises
    ------
    DesignError
        With ``loc`` pointing at the offending entry.
    """
    if not isinstance(spec, Mapping):
        raise DesignError(("body",), "must be an object")
    unknown = set(spec) - _SPEC_KEYS
    if unknown:
        raise DesignError((sorted(unknown)[0],), f"unknown key (known: {', '.join(sorted(_SPEC_KEYS))})")
    plant = spec.get("plant", "planar")
    if plant not in ("planar", "spatial"):
        raise DesignError(("plant",), f"must be planar or spatial, got {plant!r}")
    ctrl = spec.get("controllers", spec.get("controller", "idapbc"))
    ctrl_key = "controllers" if "controllers" in spec else "controller"
    ctrls = [ctrl] if isinstance(ctrl, str) else list(ctrl) if isinstance(ctrl, Sequence) else None
    if not ctrls:
        raise DesignError((ctrl_key,), f"must be a controller name or a non-empty list, got {ctrl!r}")
    for j, c in enumerate(ctrls):
        if not isinstance(c, str):
            raise DesignError((ctrl_key, j) if len(ctrls) > 1 else (ctrl_key,), f"must be a name, got {c!r}")
        _controller((ctrl_key, j) if len(ctrls) > 1 else (ctrl_key,), c, plant)
    ctrls = list(dict.fromkeys(ctrls))
    try:
        base = preset(spec.get("preset", "paper-sim"))
    except ParamError as exc:
        raise DesignError(("preset",), exc.message) from None
    overrides = spec.get("params") or {}
    if not isinstance(overrides, Mapping):
        raise DesignError(("params",), "must be an object of parameter values")
    for name, v in overrides.items():
        if name not in _param_kinds():
            raise DesignError(("params", name), f"unknown parameter (known: {', '.join(Params.names())})")
        if isinstance(v, str):
            try:
                base = base.with_overrides({name: v})
            except ParamError as exc:
                raise DesignError(("params", name), exc.message) from None
            continue
        if isinstance(v, float) and math.isnan(v):
            raise DesignError(("params", name), "must be a number, got NaN")
        try:
            base = base.replace(**{name: v})
        except (ParamError, TypeError) as exc:
            raise DesignError(("params", name), getattr(exc, "message", str(exc))) from None
    gains = spec.get("gains") or {}
    if not isinstance(gains, Mapping):
        raise DesignError(("gains",), "must be an object of gain values")
    for c in ctrls:
        try:
            Controller(c, plant, {k: _number(("gains", k), v) for k, v in gains.items()})
        except InputError as exc:
            if isinstance(exc, DesignError):
                raise
            raise DesignError(("gains", exc.field), f"{c}: {exc.message}") from None
    sp = spec.get("setpoint", {"theta": 0.5, "gamma": 0.0})
    if isinstance(sp, Mapping):
        unknown = set(sp) - set(_SETPOINT)
        if unknown:
            raise DesignError(("setpoint", sorted(unknown)[0]), "unknown key (known: theta, gamma)")
        theta = _number(("setpoint", "theta"), sp.get("theta", 0.5))
        gamma = _number(("setpoint", "gamma"), sp.get("gamma", 0.0))
    else:
        raise DesignError(("setpoint",), "must be an object {theta, gamma}")
    plan = None
    if spec.get("plan") is not None:
        for key in ("setpoint", "duration"):
            if key in spec:
                raise DesignError((key,), "the plan gives the setpoints and the duration: leave it out")
        try:
            plan = parse_plan(spec["plan"])
        except InputError as exc:
            raise DesignError(tuple(getattr(exc, "loc", ("plan",))), exc.message) from None
        theta, gamma = plan.first_setpoint
    duration = plan.duration if plan is not None else _number(("duration",), spec.get("duration", 10.0))
    if not 0 < duration <= 3600:
        raise DesignError(("duration",), f"must be in (0, 3600] s, got {duration:g}")
    rate = _number(("rate",), spec.get("rate", 1000.0))
    if not 1 <= rate <= 1e5:
        raise DesignError(("rate",), f"must be between 1 and 100000 Hz, got {rate:g}")
    if duration * rate < 2:
        raise DesignError(("duration",), "needs at least 2 control ticks")
    method = spec.get("method", "grid")
    if method not in METHODS:
        raise DesignError(("method",), f"must be one of {', '.join(METHODS)}, got {method!r}")
    seed = _int(("seed",), spec.get("seed", 0), 0, 2**32 - 1)
    raw_axes = spec.get("axes") or []
    if isinstance(raw_axes, (str, bytes)) or not isinstance(raw_axes, Sequence):
        raise DesignError(("axes",), "must be a list of axes")
    axes = [_axis(i, a, base, ctrls, plant) for i, a in enumerate(raw_axes)]
    names = [a.name for a in axes]
    if plan is not None:
        for i, a in enumerate(axes):
            if a.kind == "setpoint":
                raise DesignError(("axes", i, "name"), "the plan gives the setpoints: a setpoint axis does not fit it")
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup:
        raise DesignError(("axes", names.index(dup, names.index(dup) + 1), "name"), f"{dup} appears twice")
    if "controller" in names:
        if len(ctrls) > 1:
            raise DesignError((ctrl_key,), "give the controllers either here or as a controller axis, not both")
        ctrls = list(next(a for a in axes if a.name == "controller").values or ())
        for a in axes:  # gain axes were checked against the single controller: check them against all
            if a.kind == "gain":
                for j, v in enumerate(a.grid() if a.values else [a.lo, a.hi]):
                    _check_value(("axes", names.index(a.name), "values", j), "gain", a.name, v, base, ctrls, plant)
    elif len(ctrls) > 1:
        axes.insert(0, Axis("controller", "controller", values=tuple(ctrls)))
    uncertainty: dict[str, float] = {}
    raw_u = spec.get("uncertainty") or {}
    if not isinstance(raw_u, Mapping):
        raise DesignError(("uncertainty",), "must be an object {parameter: relative half-width}")
    if raw_u and method != "montecarlo":
        raise DesignError(("uncertainty",), "is for method montecarlo")
    for name, x in raw_u.items():
        kind, short = canonical_name(name)
        if kind != "param" or _param_kinds().get(short) != "float":
            raise DesignError(("uncertainty", name), "must name a numeric model parameter (k, D0, V0, delta_e, ...)")
        if short in names:
            raise DesignError(("uncertainty", name), "is also an axis")
        x = _number(("uncertainty", name), x)
        if not 0 < x < 1:
            raise DesignError(("uncertainty", name), f"must be a fraction in (0, 1), e.g. 0.2 for +-20 %, got {x:g}")
        nominal = float(getattr(base, short))
        if nominal == 0:
            raise DesignError(("uncertainty", name), f"the nominal {short} is 0: a relative range is empty")
        lo, hi = sorted((nominal * (1 - x), nominal * (1 + x)))
        _check_value(("uncertainty", name), "param", short, lo, base, ctrls, plant)
        _check_value(("uncertainty", name), "param", short, hi, base, ctrls, plant)
        axes.append(Axis(short, "param", lo=lo, hi=hi))
        uncertainty[short] = x
    if method == "montecarlo" and not uncertainty:
        raise DesignError(("uncertainty",), "montecarlo needs at least one {parameter: fraction}")
    if not axes:
        raise DesignError(("axes",), "is empty: give at least one axis (or uncertainty for montecarlo)")
    n = spec.get("n")
    if method == "grid":
        for i, a in enumerate(axes):
            if a.numeric and a.num is None:
                raise DesignError(("axes", i, "num"), "a grid axis needs num (points) or values")
        if n is not None:
            raise DesignError(("n",), "is for random, lhs and montecarlo; a grid's size is set by its axes")
    else:
        if n is None:
            raise DesignError(("n",), f"{method} needs n, the number of sampled points")
        n = _int(("n",), n, 1, MAX_POINTS)
        if not any(a.numeric for a in axes):
            raise DesignError(("axes",), f"{method} samples numeric axes (lo/hi); every axis here has values")
    metrics = spec.get("metrics") or []
    if isinstance(metrics, str) or not isinstance(metrics, Sequence):
        raise DesignError(("metrics",), "must be a list of metric names")
    known_m = metric_names(plant)
    for j, m in enumerate(metrics):
        if m not in known_m:
            raise DesignError(("metrics", j), f"unknown metric {m!r} (known: {', '.join(known_m)})")
    design = Design(controllers=tuple(ctrls), plant=plant, params=base, gains=dict(gains), setpoint=(theta, gamma),
                    duration=duration, rate=rate, method=method, axes=tuple(axes), n=n, seed=seed,
                    uncertainty=uncertainty, metrics=tuple(dict.fromkeys(metrics)), plan=plan)
    size = design.size()
    if size == 0:
        raise DesignError(("axes",), "the design has no point")
    if size > MAX_POINTS:
        raise DesignError(("axes",), f"{size} points: at most {MAX_POINTS}")
    return design


def metric_names(plant: str) -> list[str]:
    """The metric names of :func:`softpneu.metrics.step_metrics` on ``plant``."""
    from .metrics import METRIC_NAMES

    axes = ["theta"] + (["gamma"] if plant == "spatial" else [])
    per_axis = [m for m in METRIC_NAMES if m not in ("u_peak", "u_variation", "P_peak")]
    return [f"{a}_{m}" for a in axes for m in per_axis] + ["u_peak", "u_variation", "P_peak"]


def apply_point(design: Design, point: Mapping[str, Any]) -> tuple[str, Params, dict[str, float], tuple[float, float]]:
    """``(controller, params, gains, setpoint)`` of one point.

    Parameters
    ----------
    design : Design
        The sweep's design (base model, gains, setpoint).
    point : mapping
        The point's axis values by axis name.

    Raises
    ------
    InputError
        A combination that is invalid although each value is valid alone (``u_max`` below ``u_min``).
    """
    params: dict[str, Any] = {}
    gains = dict(design.gains)
    sp = list(design.setpoint)
    ctrl = design.controllers[0]
    for name, v in point.items():
        kind, short = canonical_name(name)
        if kind == "controller":
            ctrl = v
        elif kind == "param":
            params[short] = v
        elif kind == "setpoint":
            sp[_SETPOINT.index(short)] = float(v)
        else:
            gains[short] = float(v)
    p = design.params.replace(**params) if params else design.params
    return ctrl, p, gains, (sp[0], sp[1])


def evaluate(design: Design, points: Sequence[tuple[int, Mapping[str, Any]]], *, parallel: bool | None = None,
             samples_every: int | None = None) -> list[dict[str, Any]]:
    """Run points of ``design`` as closed loops and return one result per point, in order.

    Parameters
    ----------
    design : Design
    points : list of (index, point)
        ``index`` is carried through to the result.
    parallel : bool or None
        Passed to :func:`softpneu.batch.simulate_batch`: None uses numba's threads (all cores),
        False runs one core.
    samples_every : int or None
        Also return every ``samples_every``-th sample of each run (``samples``: channels and a
        float32 array).

    Returns
    -------
    list of dict
        ``{"index", "status": "completed" | "failed", "error", "metrics", "sim_seconds",
        "samples"}``; ``metrics`` (the design's, or all) are floats, ``inf`` where a time was never
        reached and ``nan`` where undefined.
    """
    from .equilibrium import check_setpoint
    from .simulate import prepare

    results: dict[int, dict[str, Any]] = {}
    groups: dict[str, list[tuple[int, Params, dict[str, float], tuple[float, float]]]] = {}
    checked: dict[tuple[Params, tuple[float, float]], str | None] = {}  # a gain sweep solves one equilibrium
    for idx, point in points:
        try:
            ctrl, p, gains, sp = apply_point(design, point)
            c = Controller(ctrl, design.plant, gains)
            p = prepare(c, p, design.plant)
            key = (p, sp)
            if key not in checked:
                try:
                    if design.plan is not None:
                        if c.spec.uses_setpoint:
                            check_plan(design.plan, p, design.plant == "spatial")
                    else:
                        check_setpoint(p, design.plant == "spatial", sp[0], sp[1])
                    checked[key] = None
                except InputError as exc:
                    checked[key] = str(exc)
            if checked[key] is not None:
                results[idx] = _failed(idx, str(checked[key]))
                continue
        except InputError as exc:
            results[idx] = _failed(idx, str(exc))
            continue
        groups.setdefault(ctrl, []).append((idx, p, gains, sp))
    if design.plan is not None:  # one plan for every point: each on the plan's runner (no batch kernel)
        for ctrl, items in groups.items():
            for idx, p, gains, _sp in items:
                results[idx] = _plan_point(design, ctrl, idx, p, gains, samples_every)
        return [results[idx] for idx, _ in points]
    ticks = int(round(design.duration * design.rate))
    per_run = ticks * (13 + 5) * 8 * 2  # the batch's float64 arrays, and the metric's copies
    chunk = max(1, int(BATCH_BYTES // per_run))
    for ctrl, items in groups.items():
        for start in range(0, len(items), chunk):
            _run_part(design, ctrl, items[start:start + chunk], parallel, samples_every, results)
    return [results[idx] for idx, _ in points]


def _run_part(design: Design, ctrl: str, part: list, parallel: bool | None, samples_every: int | None,
              results: dict[int, dict[str, Any]]) -> None:
    from .batch import simulate_batch

    try:
        batch = simulate_batch([p for _, p, _, _ in part], ctrl, design.plant, [g for _, _, g, _ in part],
                               np.array([sp for _, _, _, sp in part], dtype=float), design.duration,
                               design.rate, decimate=1, check=False, parallel=parallel)
    except (InputError, ArithmeticError) as exc:
        if len(part) == 1:
            results[part[0][0]] = _failed(part[0][0], str(exc))
            return
        for item in part:  # one bad point must not take its batch with it
            _run_part(design, ctrl, [item], parallel, samples_every, results)
        return
    for i, (idx, *_rest) in enumerate(part):
        results[idx] = _result(design, batch, i, idx, samples_every)


def _plan_point(design: Design, ctrl: str, idx: int, p: Params, gains: dict[str, float],
                samples_every: int | None) -> dict[str, Any]:
    """One point of a design with a plan: ``simulate(..., plan=design.plan)``."""
    from .simulate import simulate

    try:
        res = simulate(p, Controller(ctrl, design.plant, gains), plan=design.plan, plant=design.plant,
                       rate=design.rate, check=False)
    except (InputError, ArithmeticError) as exc:
        return _failed(idx, str(exc))
    if res.status not in ("completed", "aborted"):
        out = _failed(idx, res.message)
        out["sim_seconds"] = res.data.shape[0] / design.rate
        return out
    m = res.metrics()
    keep = design.metrics or tuple(m)
    samples = None
    if samples_every:
        samples = dict(channels=list(res.channels), every=int(samples_every),
                       data=np.asarray(res.data[::samples_every], dtype=np.float32))
    return dict(index=idx, status="completed" if res.status == "completed" else "failed",
                error=res.message or None, metrics={k: float(m.get(k, math.nan)) for k in keep},
                sim_seconds=res.data.shape[0] / design.rate, samples=samples)


def _failed(idx: int, message: str) -> dict[str, Any]:
    return dict(index=idx, status="failed", error=message, metrics={}, sim_seconds=0.0, samples=None)


def _result(design: Design, batch: Any, i: int, idx: int, samples_every: int | None) -> dict[str, Any]:
    res = batch.result(i)
    sim_s = float(batch.ticks[i]) / batch.rate
    if res.status != "completed":
        out = _failed(idx, res.message)
        out["sim_seconds"] = sim_s
        return out
    m = res.metrics()
    keep = design.metrics or tuple(m)
    metrics = {k: float(m.get(k, math.nan)) for k in keep}
    status, error = "completed", None
    if not np.all(np.isfinite(res["theta"])):
        status, error = "failed", "theta became non-finite"
    samples = None
    if samples_every:
        samples = dict(channels=list(res.channels), every=int(samples_every),
                       data=np.asarray(res.data[::samples_every], dtype=np.float32))
    return dict(index=idx, status=status, error=error, metrics=metrics, sim_seconds=sim_s, samples=samples)
