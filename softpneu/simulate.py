"""The closed loop: plant integrated between control ticks, controller stepped at the rate.

:func:`simulate` runs one loop on virtual time, compiled end to end (plant,
actuator and controller kernels in one numba loop). :class:`ClosedLoop` runs the
*same* kernels one tick at a time against any ``io`` with ``read()`` and
``write(u, dt)`` (a :class:`~softpneu.plant.Plant`, a simulated rig, a serial rig):
real time is a property of the clock that paces it, not of the loop.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numba import njit

from . import layout as L
from .channels import BASE_CHANNELS, EXTRA_CHANNELS
from .controllers import Controller
from .controllers._dispatch import ctrl_init, ctrl_step
from .equilibrium import check_setpoint
from .errors import InputError
from .params import Params
from .plant import INTEGRATORS, Plant, actuate, advance, make_scratch, measure, plant_sizes, substeps_for

__all__ = ["BASE_CHANNELS", "SimResult", "simulate", "ClosedLoop", "SimulationError", "Schedule"]

_NB = len(BASE_CHANNELS)
_NCOL = _NB + len(EXTRA_CHANNELS)


class SimulationError(InputError):
    """Bad simulation settings (duration, rate, integrator); ``.field`` names the setting."""


#: A setpoint schedule: ``[(t, theta*, gamma*), ...]`` with the first entry at t = 0.
Schedule = Sequence[tuple[float, float, float]]


@njit(cache=True)
def _record(out, k, y, sp, u, uin, est, nest, eout):
    out[k, 0] = y[L.Y_T]
    out[k, 1] = y[L.Y_THETA]
    out[k, 2] = y[L.Y_GAMMA]
    out[k, 3] = sp[0]
    out[k, 4] = sp[1]
    out[k, 5] = y[L.Y_P1]
    out[k, 6] = y[L.Y_P2]
    out[k, 7] = u[0]
    out[k, 8] = u[1]
    out[k, 9] = y[L.Y_THETA_DOT]
    out[k, 10] = y[L.Y_GAMMA_DOT]
    out[k, 11] = uin[0]
    out[k, 12] = uin[1]
    for i in range(nest):
        eout[k, i] = est[i]


@njit(cache=True)
def run_loop(x, cid, g, par, sched_t, sched_v, dt, nticks, nsub, method, out, eout, nest):
    """The compiled closed loop. Returns ``(ticks recorded, 0 ok | 1 non-finite state)``."""
    y = np.empty(L.NY)
    u = np.zeros(2)
    uin = np.zeros(2)
    servo = np.zeros(2)
    est = np.zeros(L.NEST)
    cs = np.zeros(L.NCS)
    sp = np.empty(2)
    K, _ = plant_sizes(par)
    sc = make_scratch(K, x.shape[0])
    measure(0.0, x, uin, par, y)
    ctrl_init(cid, y, g, par, cs)
    si = 0
    nsched = sched_t.shape[0]
    for k in range(nticks):
        t = k * dt
        while si + 1 < nsched and sched_t[si + 1] <= t + 1e-9:
            si += 1
        sp[0] = sched_v[si, 0]
        sp[1] = sched_v[si, 1]
        measure(t, x, uin, par, y)
        ctrl_step(cid, y, sp, g, par, cs, dt, u, est)
        actuate(u, x, servo, par, dt, uin)
        _record(out, k, y, sp, u, uin, est, nest, eout)
        advance(t, x, uin, par, dt / nsub, nsub, sc, method)
        for i in range(x.shape[0]):
            if not math.isfinite(x[i]):
                return k + 1, 1
    return nticks, 0


@dataclass
class SimResult:
    """One run: every sample, how it ended, and what produced it."""

    channels: tuple[str, ...]
    data: np.ndarray  # (ticks, channels)
    extra: np.ndarray  # (ticks, EXTRA_CHANNELS)
    status: str  # "completed" or "failed"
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
    params: Params,
    controller: Controller,
    setpoint: tuple[float, float] | None = None,
    duration: float = 10.0,
    *,
    plant: str | None = None,
    rate: float = 1000.0,
    schedule: Schedule | None = None,
    integrator: str = "ros2",
    substeps: int | None = None,
    check: bool = True,
) -> SimResult:
    """Run one closed loop on virtual time.

    Parameters
    ----------
    params : Params
        The model (and actuator and disturbances).
    controller : Controller
        The law with its gains; its plant decides planar or spatial.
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
    schedule : Schedule, optional
        Setpoint changes during the run (instead of ``setpoint``).
    substeps : int, optional
        Integrator steps per tick (default: :func:`softpneu.plant.substeps_for` for ``rk4``, 1 for ``ros2``).
    check : bool
        Check the setpoint's reachability first (:func:`softpneu.equilibrium.check_setpoint`).
    """
    plant = plant or controller.spec.plant
    spatial = plant == "spatial"
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise SimulationError("duration", f"must be a positive number of seconds, got {duration!r}")
    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and 1.0 <= rate <= 1e5):
        raise SimulationError("rate", f"must be between 1 and 100000 Hz, got {rate!r}")
    if integrator not in INTEGRATORS:
        raise SimulationError("integrator", f"must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
    params = prepare(controller, params, plant)
    sched_t, sched_v = _schedule(setpoint, schedule)
    if check:
        for th, ga in sched_v:
            check_setpoint(params, spatial, float(th), float(ga))
    par = params.to_array(spatial)
    dt = 1.0 / rate
    nticks = int(round(duration * rate))
    if substeps is None:
        substeps = 1 if integrator == "ros2" else substeps_for(par, dt)
    x = Plant(params, spatial).initial_state()
    nest = len(controller.estimate_names)
    out = np.zeros((nticks, _NCOL))
    eout = np.zeros((nticks, L.NEST))
    nrec, code = run_loop(x, controller.spec.cid, controller.g, par, sched_t, sched_v, dt, nticks,
                          substeps, INTEGRATORS.index(integrator), out, eout, nest)
    data = np.concatenate([out[:nrec, :_NB], eout[:nrec, :nest]], axis=1)
    status, message = "completed", ""
    if code == 1:
        status = "failed"
        message = f"the state became non-finite at t = {(nrec - 1) * dt:.4g} s"
    return SimResult(
        channels=BASE_CHANNELS + tuple(controller.estimate_names), data=data, extra=out[:nrec, _NB:],
        status=status, message=message, controller=controller.name, plant=plant, gains=dict(controller.gains),
        params=params, rate=rate, integrator=integrator, meta=dict(substeps=substeps, final_state=x.copy()))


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
        self.controller.reset(par, io.read())

    def tick(self) -> np.ndarray:
        """Run one control period; returns the sample row in ``BASE_CHANNELS`` + estimates order."""
        y = self.io.read()
        u, est = self.controller.step(y, self.setpoint, self.dt)
        row = np.concatenate([[y[L.Y_T], y[L.Y_THETA], y[L.Y_GAMMA], self.setpoint[0], self.setpoint[1],
                               y[L.Y_P1], y[L.Y_P2], u[0], u[1]], est])
        self.io.write(u.copy(), self.dt)
        self.ticks += 1
        return row
