"""The closed loop: plant integrated between control ticks, controller stepped at the rate.

:func:`simulate` runs one loop on virtual time, compiled end to end (plant,
actuator and controller kernels in one numba loop). :class:`ClosedLoop` runs the
*same* kernels one tick at a time against any ``io`` with ``read()`` and
``write(u, dt)`` (a :class:`~softpneu.plant.Plant`, a simulated rig, a serial rig):
real time is a property of the clock that paces it, not of the loop.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from . import layout as L
from .channels import BASE_CHANNELS, EXTRA_CHANNELS
from .controllers import Controller
from .entry import law_and_model
from .equilibrium import check_setpoint
from .errors import InputError
from .jit import interpreted
from .params import Params
from .plant import INTEGRATORS, Plant, make_scratch, measure, plant_sizes, substeps_for
from .specialise import kernels, shape_of

if TYPE_CHECKING:
    from .plan import Plan
    from .plan_runner import PlanRunner

__all__ = ["BASE_CHANNELS", "EXTRA_CHANNELS", "SimResult", "simulate", "Stepper", "ClosedLoop", "SimulationError",
           "Schedule", "plan_runner"]

_NB = len(BASE_CHANNELS)
_NCOL = _NB + len(EXTRA_CHANNELS)


class SimulationError(InputError):
    """Bad simulation settings (duration, rate, integrator); ``.field`` names the setting."""


#: A setpoint schedule: ``[(t, theta*, gamma*), ...]`` with the first entry at t = 0.
Schedule = Sequence[tuple[float, float, float]]


@dataclass
class SimResult:
    """One run: every sample, how it ended, and what produced it."""

    channels: tuple[str, ...]
    data: np.ndarray  # (ticks, channels)
    extra: np.ndarray  # (ticks, EXTRA_CHANNELS)
    status: str  # "completed", "failed" or (a plan's suspender) "aborted"
    message: str
    controller: str
    plant: str
    gains: dict[str, float]
    params: Params
    rate: float
    integrator: str
    meta: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        if name in self.channels:
            return self.data[:, self.channels.index(name)]
        if name in EXTRA_CHANNELS:
            return self.extra[:, EXTRA_CHANNELS.index(name)]
        raise KeyError(name)

    @property
    def t(self) -> np.ndarray:
        return self.data[:, 0]

    def metrics(self) -> dict[str, float]:
        from .metrics import step_metrics

        return step_metrics(self)

    def to_csv(self, path: str) -> None:
        """Every sample with a header row: ``t, theta, gamma, theta_ref, ...`` then estimates."""
        np.savetxt(path, self.data, delimiter=",", header=",".join(self.channels), comments="", fmt="%.9g")


def _schedule(setpoint: tuple[float, float] | None, schedule: Schedule | None) -> tuple[np.ndarray, np.ndarray]:
    if schedule is None:
        if setpoint is None:
            raise SimulationError("setpoint", "give a setpoint or a schedule")
        schedule = [(0.0, float(setpoint[0]), float(setpoint[1]))]
    arr = np.asarray(schedule, dtype=float).reshape(-1, 3)
    if arr[0, 0] != 0.0 or np.any(np.diff(arr[:, 0]) <= 0):
        raise SimulationError("schedule", "times must start at 0 and increase")
    return arr[:, 0].copy(), arr[:, 1:].copy()


def prepare(controller: Controller, params: Params, plant: str) -> Params:
    """The parameters the loop really runs with: a pressure command needs the regulator."""
    if controller.spec.command == "pressure" and params.actuator != "regulator":
        return params.replace(actuator="regulator")
    if controller.spec.command == "flow" and params.actuator == "regulator":
        raise SimulationError("actuator", f"{controller.name} commands a flow; the regulator takes a pressure")
    return params


def simulate(
    params: Params | str,
    controller: Controller | str,
    setpoint: tuple[float, float] | None = None,
    duration: float = 10.0,
    *,
    plant: str | None = None,
    gains: Mapping[str, float] | None = None,
    rate: float = 1000.0,
    schedule: Schedule | None = None,
    integrator: str = "ros2",
    substeps: int | None = None,
    check: bool = True,
    plan: Plan | None = None,
) -> SimResult:
    """Run one closed loop on virtual time.

    Parameters
    ----------
    params : Params or str
        The model (and actuator and disturbances), or a preset's name.
    controller : Controller or str
        The law with its gains (its plant decides planar or spatial), or a law's name (on ``plant``,
        default planar, with ``gains``).
    setpoint : (theta*, gamma*)
        Constant setpoint (or give ``schedule`` for changes during the run).
    duration : float
        Simulated seconds.
    rate : float
        Control rate in Hz; the plant is integrated between ticks with the command held.
    integrator : {"ros2", "rk4"}
        ``ros2``: L-stable second-order W-method, one step per tick; ``rk4``: explicit,
        sub-stepped to the fastest mechanical mode (accurate, slower, see docs/model.md).
    plant : {'planar', 'spatial'}, optional
        Must agree with the controller's plant when given.
    gains : mapping, optional
        Gains by name (over the law's defaults, or a Controller's own).
    schedule : Schedule, optional
        Setpoint changes during the run (instead of ``setpoint``).
    substeps : int, optional
        Integrator steps per tick (default: :func:`softpneu.plant.substeps_for` for ``rk4``, 1 for ``ros2``).
    check : bool
        Check the setpoint's reachability first (:func:`softpneu.equilibrium.check_setpoint`).
    plan : Plan, optional
        An experiment plan (:mod:`softpneu.plan`) in place of ``setpoint``, ``schedule`` and
        ``duration``: checked, compiled to per-tick setpoints, and run chunk by chunk between
        its disturbance switches, its suspenders acting at the tick (:class:`~softpneu.plan_runner.PlanRunner`);
        ``status`` may then be ``"aborted"``; ``meta`` holds the ``plan``, its ``events`` (trips, pauses,
        resumes) and ``step_times`` (the run time each step began).
    """
    controller, params = law_and_model(controller, params, plant=plant, gains=gains)
    if plan is not None:
        return _simulate_plan(params, controller, plan, plant=plant, rate=rate, integrator=integrator,
                              substeps=substeps, check=check, setpoint=setpoint, schedule=schedule)
    plant = plant or controller.spec.plant
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise SimulationError("duration", f"must be a positive number of seconds, got {duration!r}")
    _check_settings(rate, integrator)
    sched_t, sched_v = _schedule(setpoint, schedule)
    if check and controller.spec.uses_setpoint:
        run_params = prepare(controller, params, plant)
        for th, ga in sched_v:
            check_setpoint(run_params, plant == "spatial", float(th), float(ga))
    nticks = int(round(duration * rate))
    dt = 1.0 / rate
    # the setpoint of tick k: the last schedule entry at or before t = k dt
    si = np.searchsorted(sched_t, np.arange(nticks) * dt + 1e-9, side="right") - 1
    st = Stepper(params, controller, (float(sched_v[0, 0]), float(sched_v[0, 1])), plant=plant, rate=rate,
                 integrator=integrator, substeps=substeps, check=False)
    data = st.advance(nticks, theta_ref=sched_v[si, 0], gamma_ref=sched_v[si, 1])
    status = "completed" if st.status == "running" else "failed"
    return SimResult(
        channels=st.channels, data=data, extra=st.extra, status=status, message=st.message,
        controller=controller.name, plant=plant, gains=dict(controller.gains), params=st.params, rate=rate,
        integrator=integrator, meta=dict(substeps=st.substeps, final_state=st.state))


def plan_runner(params: Params | str, controller: Controller | str, plan: Plan, *, plant: str | None = None,
                rate: float = 1000.0, integrator: str = "ros2", substeps: int | None = None,
                check: bool = True) -> PlanRunner:
    """A :class:`~softpneu.plan_runner.PlanRunner` of ``plan`` on a new :class:`Stepper`.

    Parameters
    ----------
    params, controller, plant, rate, integrator, substeps
        As for :func:`simulate`.
    plan : Plan
        Compiled (:func:`softpneu.plan.compile_plan`) for this loop's model, plant and rate.
    check : bool
        Check that every setpoint of the plan is reachable (never for a law that ignores its setpoint).

    Returns
    -------
    PlanRunner
        At tick 0; ``run()`` it to the end or ``advance(n)`` it in chunks.
    """
    from .plan import compile_plan
    from .plan_runner import PlanRunner

    controller, params = law_and_model(controller, params, plant=plant)
    plant = plant or controller.spec.plant
    _check_settings(rate, integrator)
    cp = compile_plan(plan, prepare(controller, params, plant), plant == "spatial", rate,
                      check=check and controller.spec.uses_setpoint)
    st = Stepper(cp.switches[0][1], controller, (float(cp.theta_ref[0]), float(cp.gamma_ref[0])), plant=plant,
                 rate=rate, integrator=integrator, substeps=substeps, check=False)
    return PlanRunner(st, cp)


def _simulate_plan(params: Params, controller: Controller, plan: Plan, *, plant: str | None, rate: float,
                   integrator: str, substeps: int | None, check: bool, setpoint: Any, schedule: Any) -> SimResult:
    """``simulate(plan=...)``: the plan's runner to its end (setpoints per tick, switches, suspenders)."""
    if setpoint is not None or schedule is not None:
        raise SimulationError("plan", "the plan gives the setpoints: leave setpoint and schedule out")
    runner = plan_runner(params, controller, plan, plant=plant, rate=rate, integrator=integrator,
                         substeps=substeps, check=check)
    out = runner.run()
    st = runner.stepper
    return SimResult(
        channels=st.channels, data=out.rows, extra=out.extra, status=runner.status, message=runner.message,
        controller=controller.name, plant=st.plant, gains=dict(controller.gains), params=runner.compiled.switches[0][1],
        rate=rate, integrator=integrator,
        meta=dict(substeps=st.substeps, final_state=st.state, plan=plan, events=out.events,
                  step_times=runner.step_times()))


def _check_settings(rate: float, integrator: str) -> None:
    if isinstance(rate, bool) or not (isinstance(rate, (int, float)) and math.isfinite(rate) and 1.0 <= rate <= 1e5):
        raise SimulationError("rate", f"must be between 1 and 100000 Hz, got {rate!r}")
    if integrator not in INTEGRATORS:
        raise SimulationError("integrator", f"must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")


def _finite_pair(value: Any, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise SimulationError(name, f"must be a pair of numbers, got {value!r}") from None
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise SimulationError(name, f"must be two finite numbers, got {value!r}")
    return arr


class Stepper:
    """The compiled closed loop of :func:`simulate`, resumable: advanced in chunks from Python.

    ``advance(n)`` runs ``n`` ticks in one compiled call (:func:`softpneu.tick.run_chunk`,
    the same tick as ``simulate``), so any chunking gives the rows of one ``simulate`` of the
    same settings bit for bit; between chunks the setpoint, the parameters (disturbances) or
    a command offset may change. For Gymnasium environments, live twins and experiment plans.

    Parameters
    ----------
    params : Params
        The model; a pressure-commanding law switches it to the regulator, as in ``simulate``.
    controller : Controller
        The law and its gains (its internal state is the Stepper's own, not ``controller.cs``).
    setpoint : (theta*, gamma*)
        Used by every ``advance`` that is not given per-tick references; settable.
    plant, rate, integrator, substeps, check
        As for :func:`simulate`; ``check`` validates each setpoint (laws that ignore the
        setpoint, ``openloop``, are never checked).
    """

    def __init__(self, params: Params, controller: Controller, setpoint: tuple[float, float], *,
                 plant: str | None = None, rate: float = 1000.0, integrator: str = "ros2",
                 substeps: int | None = None, check: bool = True) -> None:
        self.plant = plant or controller.spec.plant
        if self.plant not in ("planar", "spatial"):
            raise SimulationError("plant", f"must be planar or spatial, got {self.plant!r}")
        _check_settings(rate, integrator)
        self.controller = controller
        self.spatial = self.plant == "spatial"
        self.rate = float(rate)
        self.dt = 1.0 / rate
        self.integrator = integrator
        self.check = check
        self._method = INTEGRATORS.index(integrator)
        self._native = controller.spec.command == "native"
        self._g = controller.g.copy()
        self._nest = len(controller.estimate_names)
        self.channels: tuple[str, ...] = BASE_CHANNELS + tuple(controller.estimate_names)
        self._set_params(params)
        #: The tick compiled for this law and shape (:mod:`softpneu.specialise`).
        self._k = kernels(controller.law, *shape_of(self._par), self._method)
        if substeps is None:
            substeps = 1 if integrator == "ros2" else substeps_for(self._par, self.dt)
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise SimulationError("substeps", f"must be a positive integer, got {substeps!r}")
        self.substeps = int(substeps)
        self._sp = np.zeros(2)
        self.setpoint = setpoint
        self._x = Plant(self.params, self.spatial).initial_state()
        K, _ = interpreted(plant_sizes)(self._par)  # from Python: not worth compiling
        self._sc = interpreted(make_scratch)(K, self._x.shape[0])
        self._uin = np.zeros(2)
        self._servo = np.zeros(2)
        self._cs = np.zeros(L.NCS)
        self._y = np.empty(L.NY)
        self._u = np.zeros(2)
        self._est = np.zeros(L.NEST)
        self._zero = np.zeros(2)
        self._noref = np.zeros(0)
        measure(0.0, self._x, self._uin, self._par, self._y)
        self._k.ctrl_init(self._y, self._g, self._par, self._cs)
        self.ticks = 0
        self.status = "running"
        self.message = ""
        #: ``EXTRA_CHANNELS`` rows of the last :meth:`advance` (``theta_dot, gamma_dot, act1, act2``).
        self.extra = np.zeros((0, len(EXTRA_CHANNELS)))

    def _set_params(self, params: Params) -> None:
        self.params = prepare(self.controller, params, self.plant)
        self._par = self.params.to_array(self.spatial)

    @property
    def t(self) -> float:
        """Simulated time of the next tick (``ticks * dt``)."""
        return self.ticks * self.dt

    @property
    def setpoint(self) -> tuple[float, float]:
        return float(self._sp[0]), float(self._sp[1])

    @setpoint.setter
    def setpoint(self, value: tuple[float, float]) -> None:
        sp = _finite_pair(value, "setpoint")
        if self.check and self.controller.spec.uses_setpoint:
            check_setpoint(self.params, self.spatial, float(sp[0]), float(sp[1]))
        self._sp[:] = sp

    @property
    def measurement(self) -> np.ndarray:
        """What the loop would measure now (layout ``Y_*``: t, theta, gamma, theta', gamma', P1-P3)."""
        y = np.empty(L.NY)
        measure(self.t, self._x, self._uin, self._par, y)
        return y

    @property
    def state(self) -> np.ndarray:
        """A copy of the plant state ``x``."""
        return self._x.copy()

    @property
    def estimates(self) -> np.ndarray:
        """The law's estimates after the last tick (``controller.estimate_names``)."""
        return self._est[: self._nest].copy()

    def set_params(self, params: Params) -> None:
        """Switch parameters between chunks (disturbances: ``f0``, ``tip_mass``, ``sigma``...).

        The plant's structure (``n``, planar or spatial) must stay: :class:`ValueError` otherwise.
        """
        if not isinstance(params, Params):
            raise SimulationError("params", f"must be Params, got {type(params).__name__}")
        if params.n != self.params.n:
            raise SimulationError("n", f"the plant's structure cannot change between chunks ({self.params.n} links, "
                                  f"got {params.n})")
        self._set_params(params)

    def advance(self, n: int, *, theta_ref: np.ndarray | None = None, gamma_ref: np.ndarray | None = None,
                hold: bool = False, u_offset: Sequence[float] | None = None) -> np.ndarray:
        """Run ``n`` ticks in one compiled call; returns their rows ``(n_done, len(channels))``.

        Parameters
        ----------
        n : int
            Ticks to run (fewer are returned if the state becomes non-finite: ``status`` is then
            ``"failed"``, and a failed Stepper refuses to advance).
        theta_ref, gamma_ref : array (n,), optional
            Per-tick setpoints (ramps, sines); a missing one holds the current setpoint's value.
            Not checked against the equilibrium; ``setpoint`` is left at the last tick's.
        hold : bool
            A pause: the law is not stepped (integrators and observers frozen), the command is zero
            (valves closed, on the regulator atmospheric pressure); the plant keeps evolving.
        u_offset : (u1, u2), optional
            Added to the law's command before the actuator (residual policies); ignored with ``hold``.

        Returns
        -------
        ndarray
            Rows in ``channels`` order, as ``SimResult.data``; :attr:`extra` holds the other channels.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise SimulationError("n", f"must be a non-negative integer number of ticks, got {n!r}")
        if self.status == "failed":
            raise RuntimeError(f"the run failed ({self.message}); build a new Stepper")
        n = int(n)
        refs = []
        for name, ref, col in (("theta_ref", theta_ref, 0), ("gamma_ref", gamma_ref, 1)):
            if ref is None:
                refs.append(None if (theta_ref is None and gamma_ref is None) else np.full(n, self._sp[col]))
                continue
            arr = np.ascontiguousarray(ref, dtype=float)
            if arr.shape != (n,):
                raise SimulationError(name, f"must have one value per tick (shape ({n},)), got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise SimulationError(name, "must be finite")
            refs.append(arr)
        useref = refs[0] is not None
        thref, garef = (refs[0], refs[1]) if useref else (self._noref, self._noref)
        uoff = self._zero if (u_offset is None or hold) else _finite_pair(u_offset, "u_offset")
        # the rows are written where they are returned: no copy, and half the fresh memory to fault in
        data = np.empty((n, _NB + self._nest))
        extra = np.empty((n, len(EXTRA_CHANNELS)))
        done, code = self._k.run_chunk(self.ticks, n, self._x, self._uin, self._servo, self._cs, self._y, self._sp,
                                       self._u, self._est, uoff, bool(hold), self._native, self._g, self._par, self.dt,
                                       self.substeps, self._method, self._sc, thref, garef, useref, data, extra,
                                       self._nest, _NB, 0, 1)
        self.ticks += done
        if code == 1:
            self.status = "failed"
            self.message = f"the state became non-finite at t = {(self.ticks - 1) * self.dt:.4g} s"
        if done < n:
            data, extra = data[:done].copy(), extra[:done].copy()
        self.extra = extra
        return data


class Rig(Protocol):
    """What the closed loop needs from a plant or a rig."""

    def read(self) -> np.ndarray: ...

    def write(self, u: np.ndarray, dt: float) -> None: ...


class ClosedLoop:
    """One tick at a time: ``y = io.read(); u = controller.step(y); io.write(u)``.

    Used by live sessions (simulated or real rig); bit-for-bit the same laws as
    :func:`simulate`, which the tests check.
    """

    def __init__(self, controller: Controller, io: Rig, par: np.ndarray, setpoint: tuple[float, float],
                 rate: float = 1000.0) -> None:
        self.controller = controller
        self.io = io
        self.dt = 1.0 / rate
        self.setpoint = np.array(setpoint, dtype=float)
        self.ticks = 0
        if controller.spec.command == "native" and hasattr(io, "native"):
            io.native = True  # openloop: the command is already in the actuator's unit (Plant, SerialRig)
        self.y = io.read()
        self.controller.reset(par, self.y)
        # a pause commands zero flow, or atmospheric pressure to a regulator: the chambers vent
        self._held = np.full(2, par[L.PATM] if controller.spec.command == "pressure" else 0.0)
        self._est = np.zeros(len(controller.estimate_names))

    def tick(self, hold: bool = False) -> np.ndarray:
        """Run one control period; returns the sample row in ``BASE_CHANNELS`` + estimates order.

        Parameters
        ----------
        hold : bool
            A pause, as :meth:`Stepper.advance`'s: the law is not stepped (its integrators and
            observers frozen) and the command is zero (valves closed); the rig keeps running.
        """
        y = self.y = self.io.read()
        if hold:
            u, est = self._held, self._est
        else:
            u, est = self.controller.step(y, self.setpoint, self.dt)
            self._est = est
        row = np.concatenate([[y[L.Y_T], y[L.Y_THETA], y[L.Y_GAMMA], self.setpoint[0], self.setpoint[1],
                               y[L.Y_P1], y[L.Y_P2], u[0], u[1]], est])
        self.io.write(u.copy(), self.dt)
        self.ticks += 1
        return row
