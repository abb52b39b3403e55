"""BatchStepper: the :class:`~softpneu.simulate.Stepper` over ``M`` independent runs at once.

Each :meth:`BatchStepper.advance` is one compiled call in which every run executes
:func:`softpneu.tick.run_chunk` (the closed loop's one tick) on its own state, with its own
parameters, gains, setpoint, command offset and hold; a numba ``prange`` gives the runs to
the threads. Run ``i`` is, bit for bit, the ``Stepper`` of the same settings fed the same
inputs (tested). Runs share the law and the plant's structure (``n``, planar or spatial):
the state of all runs is one ``(M, nx)`` array. A run whose state becomes non-finite stops
there (``status[i] == "failed"``, its later rows NaN) until :meth:`reset`; the others go on.
This is what vector environments (one run per sub-environment, reset individually) build on.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

import numpy as np
from numba import njit, prange

from . import layout as L
from .batch import parallel_backend
from .controllers import Controller
from .equilibrium import check_setpoint
from .params import Params
from .plant import INTEGRATORS, Plant, make_scratch, measure, plant_sizes, substeps_for
from .simulate import _NB, BASE_CHANNELS, EXTRA_CHANNELS, SimulationError, _check_settings, prepare
from .specialise import clone, shape_of
from .tick import run_chunk  # the templates call it; bound per law in the copies

__all__ = ["BatchStepper"]

#: The templates :mod:`softpneu.specialise` copies per law and shape (``run_chunk`` bound there).
__specialised__ = ("_one", "_advance_parallel", "_advance_serial")


@njit(cache=True)
def _one(r, TICKS, n, X, UIN, SERVO, CS, Y, SP, U, EST, UOFF, HOLD, native, G, PAR, dt, NSUB, method,
         THREF, GAREF, useref, out, xout, nest, ACTIVE, DONE, CODE):
    DONE[r] = 0
    CODE[r] = 0
    if not ACTIVE[r]:
        return
    K, _ = plant_sizes(PAR[r])
    sc = make_scratch(K, X.shape[1])
    done, code = run_chunk(TICKS[r], n, X[r], UIN[r], SERVO[r], CS[r], Y[r], SP[r], U[r], EST[r], UOFF[r],
                           HOLD[r], native, G[r], PAR[r], dt, NSUB[r], method, sc, THREF[r], GAREF[r],
                           useref, out[r], xout[r], nest, _NB, 0, 1)
    DONE[r] = done
    CODE[r] = code


@njit(cache=True, parallel=True)
def _advance_parallel(TICKS, n, X, UIN, SERVO, CS, Y, SP, U, EST, UOFF, HOLD, native, G, PAR, dt, NSUB,
                      method, THREF, GAREF, useref, out, xout, nest, ACTIVE, DONE, CODE):
    for r in prange(X.shape[0]):
        _one(r, TICKS, n, X, UIN, SERVO, CS, Y, SP, U, EST, UOFF, HOLD, native, G, PAR, dt, NSUB, method,
             THREF, GAREF, useref, out, xout, nest, ACTIVE, DONE, CODE)


@njit(cache=True)
def _advance_serial(TICKS, n, X, UIN, SERVO, CS, Y, SP, U, EST, UOFF, HOLD, native, G, PAR, dt, NSUB,
                    method, THREF, GAREF, useref, out, xout, nest, ACTIVE, DONE, CODE):
    for r in range(X.shape[0]):
        _one(r, TICKS, n, X, UIN, SERVO, CS, Y, SP, U, EST, UOFF, HOLD, native, G, PAR, dt, NSUB, method,
             THREF, GAREF, useref, out, xout, nest, ACTIVE, DONE, CODE)


def _per_run(value: Any, M: int, name: str) -> list[Any]:
    if isinstance(value, (list, tuple)):
        if len(value) != M:
            raise SimulationError(name, f"needs one entry per run ({M}), got {len(value)}")
        return list(value)
    return [value] * M


class BatchStepper:
    """``M`` closed loops advanced together in chunks; the :class:`~softpneu.simulate.Stepper` API per run.

    Parameters
    ----------
    params : Params or list of Params
        One for all runs or one per run (same ``n`` for all; disturbances, gains... may differ).
    controller : Controller or list of Controller
        The law (one for all, or one per run with its own gains; same law and plant).
    setpoints : array (M, 2)
        ``(theta*, gamma*)`` per run; its length sets ``M``.
    plant, rate, integrator, substeps, check
        As for :class:`~softpneu.simulate.Stepper`.
    parallel : bool or None
        None: numba's parallel backend when it starts, else serial (same results).
    """

    def __init__(self, params: Params | Sequence[Params], controller: Controller | Sequence[Controller],
                 setpoints: np.ndarray | Sequence[Sequence[float]], *, plant: str | None = None,
                 rate: float = 1000.0, integrator: str = "ros2", substeps: int | None = None, check: bool = True,
                 parallel: bool | None = None) -> None:
        sp = np.atleast_2d(np.asarray(setpoints, dtype=float))
        if sp.ndim != 2 or sp.shape[1] != 2 or sp.shape[0] < 1 or not np.all(np.isfinite(sp)):
            raise SimulationError("setpoints", f"must be finite with shape (M, 2), got {np.shape(setpoints)}")
        self.M = M = sp.shape[0]
        _check_settings(rate, integrator)
        self.controllers = _per_run(controller, M, "controller")
        first = self.controllers[0]
        for c in self.controllers:
            if c.spec is not first.spec:
                raise SimulationError("controller", f"every run needs the same law and plant ({first.name})")
        self.plant = plant or first.spec.plant
        if self.plant not in ("planar", "spatial"):
            raise SimulationError("plant", f"must be planar or spatial, got {self.plant!r}")
        self.spatial = self.plant == "spatial"
        self.rate = float(rate)
        self.dt = 1.0 / rate
        self.integrator = integrator
        self.check = check
        self._method = INTEGRATORS.index(integrator)
        self._native = first.spec.command == "native"
        self._nest = len(first.estimate_names)
        self.channels: tuple[str, ...] = BASE_CHANNELS + tuple(first.estimate_names)
        self._G = np.zeros((M, max(1, max(len(c.g) for c in self.controllers))))
        for i, c in enumerate(self.controllers):
            self._G[i, :len(c.g)] = c.g
        plist = _per_run(params, M, "params")
        self.params: list[Params] = [prepare(first, p, self.plant) for p in plist]
        if len({p.n for p in self.params}) != 1:
            raise SimulationError("n", "every run of a BatchStepper needs the same number of links n")
        self._PAR = np.stack([p.to_array(self.spatial) for p in self.params])
        #: The loop compiled for this law and shape (:mod:`softpneu.specialise`).
        self._k = clone(sys.modules[__name__], first.law, *shape_of(self._PAR[0]), self._method)
        if substeps is not None and (isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer))
                                     or substeps < 1):
            raise SimulationError("substeps", f"must be a positive integer, got {substeps!r}")
        self._substeps = substeps
        self._NSUB = np.array([self._nsub(i) for i in range(M)], dtype=np.int64)
        self._SP = np.zeros((M, 2))
        self._check_setpoints(sp, range(M))
        self._SP[:] = sp
        self._x0 = Plant(self.params[0], self.spatial).initial_state()
        nx = self._x0.shape[0]
        self._X = np.zeros((M, nx))
        self._UIN = np.zeros((M, 2))
        self._SERVO = np.zeros((M, 2))
        self._CS = np.zeros((M, L.NCS))
        self._Y = np.zeros((M, L.NY))
        self._U = np.zeros((M, 2))
        self._EST = np.zeros((M, L.NEST))
        self._TICKS = np.zeros(M, dtype=np.int64)
        self._ACTIVE = np.ones(M, dtype=np.bool_)
        self.status = ["running"] * M
        self.message = [""] * M
        #: ``EXTRA_CHANNELS`` rows of the last :meth:`advance`, ``(M, n, 4)``.
        self.extra = np.zeros((M, 0, len(EXTRA_CHANNELS)))
        #: ticks each run did in the last :meth:`advance`
        self.done = np.zeros(M, dtype=np.int64)
        for i in range(M):
            self._rest(i)
        self.parallel = parallel_backend() is not None if parallel is None else bool(parallel)

    def _nsub(self, i: int) -> int:
        if self._substeps is not None:
            return int(self._substeps)
        return 1 if self.integrator == "ros2" else substeps_for(self._PAR[i], self.dt)

    def _check_setpoints(self, sp: np.ndarray, rows: Any) -> None:
        if not (self.check and self.controllers[0].spec.uses_setpoint):
            return
        seen: set[tuple[Params, float, float]] = set()
        for i, (th, ga) in zip(rows, sp, strict=True):
            key = (self.params[i], float(th), float(ga))
            if key not in seen:
                check_setpoint(self.params[i], self.spatial, float(th), float(ga))
                seen.add(key)

    def _rest(self, i: int) -> None:
        self._X[i] = Plant(self.params[i], self.spatial).initial_state()
        self._UIN[i] = 0.0
        self._SERVO[i] = 0.0
        self._U[i] = 0.0
        self._EST[i] = 0.0
        self._TICKS[i] = 0
        y = np.empty(L.NY)
        measure(0.0, self._X[i], self._UIN[i], self._PAR[i], y)
        self._Y[i] = y
        cs = np.zeros(L.NCS)
        self._k.ctrl_init(y, self._G[i], self._PAR[i], cs)
        self._CS[i] = cs
        self._ACTIVE[i] = True
        self.status[i] = "running"
        self.message[i] = ""

    def _rows(self, indices: Any) -> list[int]:
        if indices is None:
            return list(range(self.M))
        rows = [int(i) for i in np.atleast_1d(np.asarray(indices, dtype=np.int64))]
        for i in rows:
            if not 0 <= i < self.M:
                raise SimulationError("indices", f"run {i} is outside 0..{self.M - 1}")
        return rows

    # --- the Stepper's attributes, per run ---------------------------------------------------

    @property
    def ticks(self) -> np.ndarray:
        """Ticks done by each run since its start or its last :meth:`reset`, ``(M,)``."""
        return self._TICKS.copy()

    @property
    def t(self) -> np.ndarray:
        return self._TICKS * self.dt

    @property
    def setpoints(self) -> np.ndarray:
        """``(M, 2)`` setpoints used by the next :meth:`advance` without references; settable."""
        return self._SP.copy()

    @setpoints.setter
    def setpoints(self, value: np.ndarray) -> None:
        self.set_setpoints(value)

    def set_setpoints(self, value: np.ndarray | Sequence[Sequence[float]], indices: Any = None) -> None:
        """Set the setpoints of runs ``indices`` (all by default): shape ``(len(indices), 2)`` or one pair."""
        rows = self._rows(indices)
        sp = np.asarray(value, dtype=float)
        sp = np.broadcast_to(sp, (len(rows), 2)) if sp.shape == (2,) else sp
        if sp.shape != (len(rows), 2) or not np.all(np.isfinite(sp)):
            raise SimulationError("setpoints", f"must be finite with shape ({len(rows)}, 2), got {np.shape(value)}")
        self._check_setpoints(sp, rows)
        self._SP[rows] = sp

    @property
    def measurement(self) -> np.ndarray:
        """``(M, NY)``: what each loop would measure now."""
        Y = np.empty((self.M, L.NY))
        for i in range(self.M):
            measure(float(self._TICKS[i] * self.dt), self._X[i], self._UIN[i], self._PAR[i], Y[i])
        return Y

    @property
    def state(self) -> np.ndarray:
        """``(M, nx)`` copy of the plant states."""
        return self._X.copy()

    @property
    def estimates(self) -> np.ndarray:
        """``(M, nest)``: each law's estimates after its last tick."""
        return self._EST[:, :self._nest].copy()

    def set_params(self, params: Params | Sequence[Params], indices: Any = None) -> None:
        """Switch the parameters of runs ``indices`` (all by default) between chunks; same ``n``."""
        rows = self._rows(indices)
        plist = _per_run(params, len(rows), "params")
        new = []
        for p in plist:
            if not isinstance(p, Params):
                raise SimulationError("params", f"must be Params, got {type(p).__name__}")
            if p.n != self.params[0].n:
                raise SimulationError("n", f"the plant's structure cannot change between chunks "
                                      f"({self.params[0].n} links, got {p.n})")
            new.append(prepare(self.controllers[0], p, self.plant))
        for i, p in zip(rows, new, strict=True):
            self.params[i] = p
            self._PAR[i] = p.to_array(self.spatial)

    def reset(self, indices: Any = None, *, params: Params | Sequence[Params] | None = None,
              setpoints: np.ndarray | Sequence[Sequence[float]] | None = None) -> None:
        """Restart runs ``indices`` (all by default) at rest, their laws re-initialised, ``ticks`` 0.

        Optionally with new parameters (same ``n``) and setpoints.
        """
        rows = self._rows(indices)
        if params is not None:
            self.set_params(params, rows)
            for i in rows:
                self._NSUB[i] = self._nsub(i)
        if setpoints is not None:
            self.set_setpoints(setpoints, rows)
        for i in rows:
            self._rest(i)

    def advance(self, n: int, *, theta_ref: np.ndarray | None = None, gamma_ref: np.ndarray | None = None,
                hold: bool | Sequence[bool] | np.ndarray = False,
                u_offset: np.ndarray | Sequence[Sequence[float]] | None = None) -> np.ndarray:
        """Run ``n`` ticks of every running run in one compiled call; rows ``(M, n, len(channels))``.

        Parameters
        ----------
        n : int
            Ticks per run. A run that fails in the chunk has NaN rows after its fault (``done[i]``
            says how many are valid); a failed run is skipped (all NaN) until :meth:`reset`.
        theta_ref, gamma_ref : array (M, n), optional
            Per-run, per-tick setpoints; a missing one holds each run's current value.
        hold : bool or array (M,)
            Pause (per run): the law is not stepped and the command is zero, as for the Stepper.
        u_offset : array (M, 2), optional
            Added to each run's command before the actuator; ignored for held runs.
        """
        M = self.M
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise SimulationError("n", f"must be a non-negative integer number of ticks, got {n!r}")
        n = int(n)
        refs = []
        for name, ref, col in (("theta_ref", theta_ref, 0), ("gamma_ref", gamma_ref, 1)):
            if ref is None:
                refs.append(None if (theta_ref is None and gamma_ref is None)
                            else np.repeat(self._SP[:, col:col + 1], n, axis=1))
                continue
            arr = np.ascontiguousarray(ref, dtype=float)
            if arr.shape != (M, n):
                raise SimulationError(name, f"must have shape ({M}, {n}) (runs, ticks), got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise SimulationError(name, "must be finite")
            refs.append(arr)
        useref = refs[0] is not None
        empty = np.zeros((M, 0))
        thref, garef = (refs[0], refs[1]) if useref else (empty, empty)
        hold_arr = np.asarray(hold)
        if hold_arr.dtype != np.bool_ or hold_arr.shape not in ((), (M,)):
            raise SimulationError("hold", f"must be a bool or {M} bools, got {hold!r}")
        HOLD = np.ascontiguousarray(np.broadcast_to(hold_arr, (M,)))
        if u_offset is None:
            UOFF = np.zeros((M, 2))
        else:
            UOFF = np.array(u_offset, dtype=float)
            if UOFF.shape != (M, 2) or not np.all(np.isfinite(UOFF)):
                raise SimulationError("u_offset", f"must be finite with shape ({M}, 2), got {np.shape(u_offset)}")
            UOFF[HOLD] = 0.0
        # the rows where they are returned (base and estimates; the extra channels apart): no copy
        out = np.full((M, n, _NB + self._nest), np.nan)
        xout = np.full((M, n, len(EXTRA_CHANNELS)), np.nan)
        CODE = np.zeros(M, dtype=np.int64)
        args = (self._TICKS, n, self._X, self._UIN, self._SERVO, self._CS, self._Y, self._SP, self._U, self._EST,
                UOFF, HOLD, self._native, self._G, self._PAR, self.dt, self._NSUB, self._method,
                thref, garef, useref, out, xout, self._nest, self._ACTIVE, self.done, CODE)
        if self.parallel:
            self._k._advance_parallel(*args)
        else:
            self._k._advance_serial(*args)
        self._TICKS += self.done
        for i in np.flatnonzero(CODE):
            self._ACTIVE[i] = False
            self.status[i] = "failed"
            self.message[i] = f"the state became non-finite at t = {(self._TICKS[i] - 1) * self.dt:.4g} s"
        self.extra = xout
        return out
