"""Experiment plans: a protocol of setpoint, ramp, sine and disturbance steps, with suspenders.

A plan is plain JSON (or TOML); clients script against these names::

    {"duration": 30,
     "steps": [
       {"at": 0,  "setpoint": {"theta": 0.3}},
       {"at": 10, "setpoint": {"theta": 0.5}, "ramp": 2.0},
       {"at": 16, "sine": {"axis": "theta", "amplitude": 0.05, "frequency": 0.5, "until": 22}},
       {"at": 20, "disturbances": {"f0": 2.0}},
       {"at": 25, "disturbances": {"f0": 0.0, "tip_mass": 0.0035}}],
     "suspenders": [{"channel": "P1", "above": 8.0, "for": 0.05, "action": "abort"}]}

Three kinds of step, each at a time ``at`` (seconds from the start; times do not decrease and lie
in ``[0, duration)``):

- ``setpoint``: ``{"theta": .., "gamma": ..}`` (an axis left out keeps its value; gamma starts at
  0), reached at once or, with ``"ramp": s``, linearly over ``s`` seconds from the setpoint before;
- ``sine``: ``{"axis", "amplitude", "frequency" (Hz), "until"}``, the setpoint of ``axis`` plus
  ``amplitude * sin(2 pi frequency (t - at))`` about the setpoint current at ``at``, until ``until``
  (then back to that setpoint);
- ``disturbances``: model parameters switched from ``at`` on (:data:`DISTURBANCES`: the tip force
  ``f0`` and tip mass of Sections 5.1 and 5.2, gravity, and the bounded time-varying sigma of
  Section 3.3); a name left out keeps its value.

The first setpoint-or-sine step must be a setpoint at 0 s (without a ramp: there is nothing to
ramp from). A setpoint or sine step does not start before the ramp or sine before it has ended.

Reading: the laws of the paper are regulators, derived for a constant theta* (the closed loop
(6) is written about a fixed equilibrium). A ramp or a sine is fed to them as a setpoint that
changes every tick, with no feed-forward of its rate: the tracking error of a ramp or sine is the
regulator's lag, not a tracking law's. See docs/plans.md.

:func:`parse_plan` checks the structure, :func:`check_plan` that every setpoint the plan reaches
(a setpoint, a ramp's end, a sine's two extremes) is reachable under the disturbances in force
while it holds (:func:`softpneu.equilibrium.check_setpoint`) and every disturbance is a valid
parameter value (:meth:`Params.replace`); :func:`compile_plan` does both and gives the loop its
per-tick ``theta_ref``/``gamma_ref`` and the ticks where the parameters switch. Every error is a
:class:`~softpneu.errors.PlanError` whose ``loc`` is the path in the plan,
e.g. ``("plan", "steps", 2, "setpoint", "theta")``.
"""

from __future__ import annotations

import bisect
import json
import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .equilibrium import SetpointError, check_setpoint
from .errors import PlanError
from .params import ParamError, Params
from .suspenders import Suspender, parse_suspender

__all__ = ["Plan", "Step", "Sine", "CompiledPlan", "PlanError", "DISTURBANCES", "AXES", "MAX_STEPS", "MAX_TICKS",
           "parse_plan", "load_plan", "check_plan", "compile_plan", "tick_of"]

#: Parameters a ``disturbances`` step may set (the same names as a session's ``disturbances``).
DISTURBANCES = ("f0", "tip_mass", "self_weight", "g", "sigma_amp", "sigma_freq")
AXES = ("theta", "gamma")
#: The most steps a plan may have (each is checked against the model before the run: about 1-2 ms apiece).
MAX_STEPS = 1000
#: Longest compiled plan, in control ticks (the server's limit: about 5.5 h at 1 kHz).
MAX_TICKS = 20_000_000
_PLAN_FIELDS = ("duration", "steps", "suspenders")
_STEP_FIELDS = ("at", "setpoint", "ramp", "sine", "disturbances")
_SINE_FIELDS = ("axis", "amplitude", "frequency", "until")
_KINDS = ("setpoint", "sine", "disturbances")


@dataclass(frozen=True)
class Sine:
    """A sine about the setpoint current at the step's start, until ``until`` (s)."""

    axis: str
    amplitude: float
    frequency: float
    until: float


@dataclass(frozen=True)
class Step:
    """One step of a plan: exactly one of ``setpoint`` (with ``ramp``), ``sine`` or ``disturbances``."""

    at: float
    setpoint: Mapping[str, float] | None = None
    ramp: float = 0.0
    sine: Sine | None = None
    disturbances: Mapping[str, Any] | None = None

    @property
    def kind(self) -> str:
        return "setpoint" if self.setpoint is not None else "sine" if self.sine is not None else "disturbances"

    @property
    def end(self) -> float:
        """When the step's motion is over (its ramp's or sine's end; ``at`` otherwise)."""
        if self.sine is not None:
            return self.sine.until
        return self.at + self.ramp

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = dict(at=self.at)
        if self.setpoint is not None:
            d["setpoint"] = dict(self.setpoint)
            if self.ramp:
                d["ramp"] = self.ramp
        elif self.sine is not None:
            d["sine"] = dict(axis=self.sine.axis, amplitude=self.sine.amplitude, frequency=self.sine.frequency,
                             until=self.sine.until)
        else:
            d["disturbances"] = dict(self.disturbances or {})
        return d


@dataclass(frozen=True)
class Plan:
    """A parsed plan (build it with :func:`parse_plan` or :func:`load_plan`)."""

    duration: float
    steps: tuple[Step, ...]
    suspenders: tuple[Suspender, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        """The plan's JSON form (``parse_plan(p.as_dict()) == p``)."""
        d: dict[str, Any] = dict(duration=self.duration, steps=[s.as_dict() for s in self.steps])
        if self.suspenders:
            d["suspenders"] = [s.as_dict() for s in self.suspenders]
        return d

    @property
    def first_setpoint(self) -> tuple[float, float]:
        """``(theta*, gamma*)`` of the step at 0 s."""
        sp = next(s.setpoint for s in self.steps if s.setpoint is not None)
        assert sp is not None
        return float(sp["theta"]), float(sp.get("gamma", 0.0))


def _number(v: Any, loc: tuple, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise PlanError(loc, f"must be a number, got {v!r}")
    if not math.isfinite(v):
        raise PlanError(loc, f"must be finite, got {v!r}")
    if positive and not v > 0:
        raise PlanError(loc, f"must be positive, got {v:g}")
    if nonneg and v < 0:
        raise PlanError(loc, f"must not be negative, got {v:g}")
    return float(v)


def _object(v: Any, loc: tuple, fields: tuple[str, ...], example: str) -> Mapping[str, Any]:
    if not isinstance(v, Mapping):
        raise PlanError(loc, f"must be an object like {example}, got {v!r}")
    for key in v:
        if key not in fields:
            raise PlanError((*loc, str(key)), f"unknown field (known: {', '.join(fields)})")
    return v


def _parse_step(d: Any, loc: tuple, duration: float) -> Step:
    d = _object(d, loc, _STEP_FIELDS, '{"at": 0, "setpoint": {"theta": 0.3}}')
    if "at" not in d:
        raise PlanError((*loc, "at"), "missing: the step's time in seconds")
    at = _number(d["at"], (*loc, "at"), nonneg=True)
    if at >= duration:
        raise PlanError((*loc, "at"), f"{at:g} s is not inside the plan's duration ({duration:g} s)")
    kinds = [k for k in _KINDS if k in d]
    if len(kinds) != 1:
        raise PlanError(loc, "give exactly one of setpoint, sine or disturbances"
                        + (f", got {', '.join(kinds)}" if kinds else ""))
    kind = kinds[0]
    if "ramp" in d and kind != "setpoint":
        raise PlanError((*loc, "ramp"), "only a setpoint step ramps")
    if kind == "setpoint":
        sp = _object(d["setpoint"], (*loc, "setpoint"), AXES, '{"theta": 0.3}')
        if not sp:
            raise PlanError((*loc, "setpoint"), "give theta, gamma or both")
        values = {ax: _number(sp[ax], (*loc, "setpoint", ax)) for ax in AXES if ax in sp}
        ramp = 0.0
        if "ramp" in d:
            ramp = _number(d["ramp"], (*loc, "ramp"), positive=True)
            if at + ramp > duration + 1e-9:
                raise PlanError((*loc, "ramp"), f"the ramp ends at {at + ramp:g} s, after the plan's duration "
                                f"({duration:g} s)")
        return Step(at=at, setpoint=values, ramp=ramp)
    if kind == "sine":
        sl = (*loc, "sine")
        s = _object(d["sine"], sl, _SINE_FIELDS, '{"axis": "theta", "amplitude": 0.05, "frequency": 0.5, "until": 22}')
        for name in _SINE_FIELDS:
            if name not in s:
                raise PlanError((*sl, name), "missing")
        if s["axis"] not in AXES:
            raise PlanError((*sl, "axis"), f"must be one of {', '.join(AXES)}, got {s['axis']!r}")
        until = _number(s["until"], (*sl, "until"))
        if not at < until <= duration + 1e-9:
            raise PlanError((*sl, "until"), f"must lie after the step's start ({at:g} s) and within the plan's "
                            f"duration ({duration:g} s), got {until:g}")
        return Step(at=at, sine=Sine(axis=s["axis"], amplitude=_number(s["amplitude"], (*sl, "amplitude"),
                                                                       positive=True),
                                     frequency=_number(s["frequency"], (*sl, "frequency"), positive=True),
                                     until=until))
    dl = (*loc, "disturbances")
    dist = _object(d["disturbances"], dl, DISTURBANCES, '{"f0": 2.0}')
    if not dist:
        raise PlanError(dl, f"give at least one of {', '.join(DISTURBANCES)}")
    values: dict[str, Any] = {}
    for name, v in dist.items():
        if name == "self_weight":
            if not isinstance(v, bool):
                raise PlanError((*dl, name), f"must be true or false, got {v!r}")
            values[name] = v
        else:
            values[name] = _number(v, (*dl, name))
    return Step(at=at, disturbances=values)


def parse_plan(data: Any) -> Plan:
    """A :class:`Plan` from its JSON form, its structure checked (times, kinds, names, numbers).

    Parameters
    ----------
    data : mapping
        ``{"duration": s, "steps": [...], "suspenders": [...]}`` (see the module docstring).

    Returns
    -------
    Plan
        Reachability and parameter values are checked by :func:`check_plan` (they need the model).

    Raises
    ------
    PlanError
        ``loc`` starts with ``"plan"``: ``("plan", "steps", 2, "at")``.
    """
    loc = ("plan",)
    d = _object(data, loc, _PLAN_FIELDS, '{"duration": 30, "steps": [{"at": 0, "setpoint": {"theta": 0.3}}]}')
    if "duration" not in d:
        raise PlanError((*loc, "duration"), "missing: the plan's length in seconds")
    duration = _number(d["duration"], (*loc, "duration"), positive=True)
    raw = d.get("steps")
    if not isinstance(raw, list) or not raw:
        raise PlanError((*loc, "steps"), f"must be a non-empty list of steps, got {raw!r}")
    if len(raw) > MAX_STEPS:
        raise PlanError((*loc, "steps"), f"at most {MAX_STEPS} steps, got {len(raw)}")
    steps = [_parse_step(s, (*loc, "steps", i), duration) for i, s in enumerate(raw)]
    first_motion = None
    last_motion: tuple[int, Step] | None = None
    seen: dict[tuple[str, float], int] = {}
    for i, s in enumerate(steps):
        sl = (*loc, "steps", i)
        if i and s.at < steps[i - 1].at:
            raise PlanError((*sl, "at"), f"{s.at:g} s is before steps[{i - 1}] ({steps[i - 1].at:g} s): times must "
                            "not decrease")
        family = "disturbances" if s.kind == "disturbances" else "motion"
        if (family, s.at) in seen:
            raise PlanError((*sl, "at"), f"steps[{seen[(family, s.at)]}] already "
                            f"{'switches disturbances' if family == 'disturbances' else 'moves the setpoint'} "
                            f"at {s.at:g} s")
        seen[(family, s.at)] = i
        if family == "motion":
            if first_motion is None:
                first_motion = i
                if s.kind != "setpoint" or s.at != 0.0:
                    raise PlanError((*loc, "steps"), "the plan must start with a setpoint step at 0 s (the first "
                                    f"setpoint or sine step is steps[{i}], a {s.kind} at {s.at:g} s)")
                if s.ramp:
                    raise PlanError((*sl, "ramp"), "the first setpoint cannot ramp: there is no setpoint before it")
                if "theta" not in (s.setpoint or {}):
                    raise PlanError((*sl, "setpoint", "theta"), "missing: the first setpoint needs theta")
            elif last_motion is not None and s.at < last_motion[1].end - 1e-9:
                j, prev = last_motion
                what = "sine" if prev.sine is not None else "ramp"
                raise PlanError((*sl, "at"), f"{s.at:g} s is before the {what} of steps[{j}] ends ({prev.end:g} s)")
            last_motion = (i, s)
    if first_motion is None:
        raise PlanError((*loc, "steps"), "the plan must start with a setpoint step at 0 s (it has none)")
    susp = d.get("suspenders", [])
    if not isinstance(susp, list):
        raise PlanError((*loc, "suspenders"), f"must be a list, got {susp!r}")
    suspenders = tuple(parse_suspender(s, (*loc, "suspenders", i)) for i, s in enumerate(susp))
    return Plan(duration=duration, steps=tuple(steps), suspenders=suspenders)


def load_plan(path: str | os.PathLike) -> Plan:
    """Read and parse a plan file.

    Parameters
    ----------
    path : str or path
        A ``.json`` or ``.toml`` file holding the plan's JSON form.

    Returns
    -------
    Plan
        As :func:`parse_plan`; a missing, unreadable or malformed file is a :class:`PlanError`
        with ``loc == ("plan",)``.
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".json", ".toml"):
        raise PlanError(("plan",), f"{path}: a plan file ends in .json or .toml")
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as exc:
        raise PlanError(("plan",), f"cannot read {path}: {exc.strerror or exc}") from None
    try:
        data = json.loads(raw) if ext == ".json" else tomllib.loads(raw.decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError and TOMLDecodeError are ValueErrors
        raise PlanError(("plan",), f"{path} is not valid {ext[1:].upper()}: {exc}") from None
    return parse_plan(data)


# -- the plan against the model -------------------------------------------------------------------------


@dataclass(frozen=True)
class _Regime:
    start: float
    params: Params
    step: int | None  # the disturbance step that set it (None: the base parameters)


@dataclass(frozen=True)
class _Hold:
    """Setpoint values the plan holds over ``[start, stop)``."""

    start: float
    stop: float
    values: tuple[tuple[float, float, tuple], ...]  # (theta, gamma, loc of the field that sets them)


def _regimes(plan: Plan, params: Params) -> list[_Regime]:
    out = [_Regime(0.0, params, None)]
    current: dict[str, Any] = {}
    for i, s in enumerate(plan.steps):
        if s.disturbances is None:
            continue
        current.update(s.disturbances)
        try:
            p = params.replace(**current)
        except ParamError as exc:
            name = exc.param if exc.param in s.disturbances else next(iter(s.disturbances))
            raise PlanError(("plan", "steps", i, "disturbances", name), exc.message) from None
        if s.at == out[-1].start:
            out[-1] = _Regime(s.at, p, i)
        else:
            out.append(_Regime(s.at, p, i))
    return out


def _holds(plan: Plan, spatial: bool) -> list[_Hold]:
    motion = [(i, s) for i, s in enumerate(plan.steps) if s.kind != "disturbances"]
    theta, gamma = math.nan, 0.0
    set_by = motion[0][0]  # the setpoint step that set (theta, gamma)
    out: list[_Hold] = []

    def sp_loc(i: int) -> tuple:
        sp = plan.steps[i].setpoint or {}
        return ("plan", "steps", i, "setpoint", "gamma" if "gamma" in sp and "theta" not in sp else "theta")

    for n, (i, s) in enumerate(motion):
        stop = motion[n + 1][1].at if n + 1 < len(motion) else plan.duration
        if s.setpoint is not None:
            before = (theta, gamma, sp_loc(set_by))
            theta = s.setpoint.get("theta", theta)
            gamma = s.setpoint.get("gamma", gamma)
            set_by = i
            if s.ramp:  # both ends while it ramps (the values between lie between them)
                out.append(_Hold(s.at, s.at + s.ramp, (before, (theta, gamma, sp_loc(i)))))
            out.append(_Hold(s.at + s.ramp, stop, ((theta, gamma, sp_loc(i)),)))
            continue
        sine = s.sine
        assert sine is not None
        if sine.axis == "gamma" and not spatial:
            raise PlanError(("plan", "steps", i, "sine", "axis"),
                            "the planar plant has no gamma; use the spatial plant")
        loc = ("plan", "steps", i, "sine", "amplitude")
        if sine.axis == "theta":
            vals = ((theta + sine.amplitude, gamma, loc), (theta - sine.amplitude, gamma, loc))
        else:
            vals = ((theta, gamma + sine.amplitude, loc), (theta, gamma - sine.amplitude, loc))
        out.append(_Hold(s.at, sine.until, vals))
        if sine.until < stop:  # back to the setpoint it was about
            out.append(_Hold(sine.until, stop, ((theta, gamma, sp_loc(set_by)),)))
    return out


def check_plan(plan: Plan, params: Params, spatial: bool) -> None:
    """Check a plan against the model before anything starts.

    Every disturbance step must give valid parameters, and every setpoint the plan reaches (each
    setpoint, so each ramp's end; a sine's two extremes) must be reachable
    (:func:`softpneu.equilibrium.check_setpoint`) with the disturbances in force while it holds.
    A ramp passes through the values between its ends, which are reachable when its ends are
    (the pressure an equilibrium needs grows with theta*, docs/plans.md).

    Parameters
    ----------
    plan : Plan
    params : Params
        The model the loop runs with (the base the disturbances apply to).
    spatial : bool
        The spatial plant (gamma allowed) or the planar one.

    Raises
    ------
    PlanError
        ``loc`` names the field, e.g. ``("plan", "steps", 2, "setpoint", "theta")``.
    """
    regimes = _regimes(plan, params)
    starts = [r.start for r in regimes]  # increasing
    seen: dict[tuple[Params, float, float], SetpointError | None] = {}
    for hold in _holds(plan, spatial):
        if hold.stop <= hold.start:
            continue
        # the regimes overlapping [hold.start, hold.stop): from the one in force at its start on
        first = max(0, bisect.bisect_right(starts, hold.start) - 1)
        last = bisect.bisect_left(starts, hold.stop)
        for r in range(first, last):
            regime = regimes[r]
            for theta, gamma, loc in hold.values:
                key = (regime.params, theta, gamma)
                if key not in seen:
                    try:
                        check_setpoint(regime.params, spatial, theta, gamma)
                        seen[key] = None
                    except SetpointError as exc:
                        seen[key] = exc
                exc = seen[key]
                if exc is None:
                    continue
                if loc[-2] == "setpoint":
                    step = plan.steps[loc[2]]
                    assert step.setpoint is not None
                    loc = (*loc[:-1], exc.field) if exc.field in step.setpoint else loc[:-1]
                where = "" if regime.step is None else (f" (with the disturbances of steps[{regime.step}] from "
                                                        f"{regime.start:g} s)")
                value = f"theta* = {theta:g}, gamma* = {gamma:g}: " if loc[-1] == "amplitude" else ""
                raise PlanError(loc, value + exc.message + where)


def tick_of(t: float, rate: float) -> int:
    """The first control tick at or after time ``t``.

    Parameters
    ----------
    t : float
        Time (s).
    rate : float
        Control rate (Hz); the kernel's tick ``k`` is at ``k / rate``.

    Returns
    -------
    int
        ``ceil(t * rate)``, with a millionth of a tick of slack for rounding (12 s at 1 kHz is
        tick 12000, not 12001).
    """
    return max(0, math.ceil(t * rate - 1e-6))


@dataclass(frozen=True)
class CompiledPlan:
    """What the loop needs: the setpoint of every tick and the parameters in force from each switch on."""

    plan: Plan
    rate: float
    nticks: int
    theta_ref: np.ndarray
    gamma_ref: np.ndarray
    #: ``(tick, params)``: from tick on, the plant runs with params; the first is at tick 0.
    switches: tuple[tuple[int, Params], ...]
    #: The tick at which each of the plan's steps takes effect.
    step_ticks: tuple[int, ...] = field(default=())

    def chunks(self) -> list[tuple[int, int, Params]]:
        """``(start, stop, params)`` tick ranges between parameter switches, covering the whole plan."""
        out = []
        for n, (k, p) in enumerate(self.switches):
            stop = self.switches[n + 1][0] if n + 1 < len(self.switches) else self.nticks
            if stop > k:
                out.append((k, stop, p))
        return out

    def params_at(self, tick: int) -> Params:
        """The parameters in force at ``tick``."""
        p = self.switches[0][1]
        for k, q in self.switches:
            if k > tick:
                break
            p = q
        return p


def compile_plan(plan: Plan, params: Params, spatial: bool, rate: float, check: bool = True) -> CompiledPlan:
    """Check the plan (:func:`check_plan`) and compile it to per-tick setpoints and parameter switches.

    Parameters
    ----------
    plan : Plan
    params : Params
        The loop's model (already prepared for its controller: see :func:`softpneu.simulate.prepare`).
    spatial : bool
    rate : float
        Control rate (Hz); tick ``k`` is at ``k / rate`` s and a step at ``at`` takes effect at
        :func:`tick_of` ``(at)``, the first tick at or after it.
    check : bool
        Check reachability (:func:`check_plan`); off for a law that ignores its setpoint
        (``openloop``). Disturbance values are validated either way.

    Returns
    -------
    CompiledPlan
        ``theta_ref``/``gamma_ref`` of ``round(duration * rate)`` ticks: constant after a setpoint,
        linear over a ramp's ``ramp`` seconds, the sine's values from ``at`` to ``until``.
    """
    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise PlanError(("plan",), f"the control rate must be a positive number of Hz, got {rate!r}")
    nticks = int(round(plan.duration * rate))
    if nticks < 1:
        raise PlanError(("plan", "duration"), f"{plan.duration:g} s is shorter than one tick at {rate:g} Hz")
    if nticks > MAX_TICKS:
        raise PlanError(("plan", "duration"), f"{plan.duration:g} s is {nticks} ticks at {rate:g} Hz, above the "
                        f"limit of {MAX_TICKS}")
    for i, s in enumerate(plan.steps):
        if s.sine is not None and s.sine.frequency > rate / 2:
            raise PlanError(("plan", "steps", i, "sine", "frequency"), f"{s.sine.frequency:g} Hz is above half the "
                            f"control rate ({rate / 2:g} Hz)")
    if check:
        check_plan(plan, params, spatial)
    else:
        _regimes(plan, params)  # the disturbance values still have to be parameters
    t = np.arange(nticks) * (1.0 / rate)  # the kernel's tick times, k * dt
    theta_ref = np.empty(nticks)
    gamma_ref = np.empty(nticks)
    theta, gamma = math.nan, 0.0
    step_ticks = tuple(min(tick_of(s.at, rate), nticks) for s in plan.steps)
    motion = [i for i, s in enumerate(plan.steps) if s.kind != "disturbances"]
    for n, i in enumerate(motion):
        s = plan.steps[i]
        a = step_ticks[i]
        b = step_ticks[motion[n + 1]] if n + 1 < len(motion) else nticks
        tt = t[a:b]
        if s.setpoint is not None:
            th0, ga0 = theta, gamma
            theta = s.setpoint.get("theta", theta)
            gamma = s.setpoint.get("gamma", gamma)
            if s.ramp:
                frac = np.clip((tt - s.at) / s.ramp, 0.0, 1.0)
                theta_ref[a:b] = th0 + (theta - th0) * frac
                gamma_ref[a:b] = ga0 + (gamma - ga0) * frac
            else:
                theta_ref[a:b] = theta
                gamma_ref[a:b] = gamma
        else:
            sine = s.sine
            assert sine is not None
            theta_ref[a:b] = theta
            gamma_ref[a:b] = gamma
            u = min(max(tick_of(sine.until, rate), a), b)
            wave = sine.amplitude * np.sin(2.0 * math.pi * sine.frequency * (t[a:u] - s.at))
            (theta_ref if sine.axis == "theta" else gamma_ref)[a:u] += wave
    switches: list[tuple[int, Params]] = [(0, params)]
    current: dict[str, Any] = {}
    for i, s in enumerate(plan.steps):
        if s.disturbances is None:
            continue
        current.update(s.disturbances)
        k = step_ticks[i]
        p = params.replace(**current)
        if k >= nticks:
            continue
        if switches[-1][0] == k:
            switches[-1] = (k, p)
        else:
            switches.append((k, p))
    return CompiledPlan(plan=plan, rate=float(rate), nticks=nticks, theta_ref=theta_ref, gamma_ref=gamma_ref,
                        switches=tuple(switches), step_ticks=step_ticks)
