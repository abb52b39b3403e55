"""Batch mode: many closed loops advanced at once, for parameter and gain sweeps.

:func:`simulate_batch` runs ``R`` closed loops that share the plant type (planar or
spatial) and the control law; their parameters, gains and setpoints may differ (even
the number of links ``n``). A numba ``prange`` kernel gives each run to a thread; each
run executes exactly the tick of :func:`softpneu.simulate.run_loop` (the same
``measure``, the law's ``step``, ``actuate`` and ``advance`` kernels, in the same order), so a
run of the batch reproduces :func:`~softpneu.simulate.simulate` bit for bit. Only every
``decimate``-th sample is kept, which keeps memory at ``R * ticks / decimate`` rows.

A run whose state becomes non-finite stops there and is marked ``failed``; the other
runs are unaffected. Where numba's parallel backend cannot start (no threading layer),
the same kernel runs serially; :attr:`BatchResult.parallel` says which happened.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit, prange

from . import layout as L
from .controllers import Controller
from .entry import law_and_model
from .equilibrium import check_setpoint
from .params import Params
from .plant import INTEGRATORS, Plant, make_scratch, measure, plant_sizes, substeps_for
from .simulate import _NB, _NCOL, BASE_CHANNELS, EXTRA_CHANNELS, SimResult, SimulationError, prepare
from .specialise import clone, shape_of
from .tick import ctrl_init, run_chunk  # the templates call them; bound per law in the copies

__all__ = ["BatchResult", "simulate_batch", "parallel_backend"]

#: The templates :mod:`softpneu.specialise` copies per law and shape (``ctrl_init`` and ``run_chunk`` bound there).
__specialised__ = ("_run_one", "_batch_parallel", "_batch_serial")

log = logging.getLogger(__name__)

#: Status codes of the kernel, per run.
_OK, _NONFINITE = 0, 1


@njit(cache=True)
def _run_one(r, X, NX, native, G, PAR, SP, dt, nticks, NSUB, method, dec, out, nest, NREC, CODE):
    """Run ``r`` of the batch: :func:`~softpneu.tick.run_chunk` over all ticks, every ``dec``-th recorded."""
    par = PAR[r]
    nx = NX[r]
    x = np.empty(nx)
    for i in range(nx):
        x[i] = X[r, i]
    y = np.empty(L.NY)
    u = np.zeros(2)
    uin = np.zeros(2)
    servo = np.zeros(2)
    est = np.zeros(L.NEST)
    cs = np.zeros(L.NCS)
    sp = np.empty(2)
    sp[0] = SP[r, 0]
    sp[1] = SP[r, 1]
    uoff = np.zeros(2)
    noref = np.zeros(0)
    K, _ = plant_sizes(par)
    sc = make_scratch(K, nx)
    measure(0.0, x, uin, par, y)
    ctrl_init(y, G[r], par, cs)
    ticks, code = run_chunk(0, nticks, x, uin, servo, cs, y, sp, u, est, uoff, False, native, G[r], par, dt,
                            NSUB[r], method, sc, noref, noref, False, out[r], out[r], nest, _NCOL, _NB, dec)
    for i in range(nx):
        X[r, i] = x[i]
    NREC[r] = ticks
    CODE[r] = code


@njit(cache=True, parallel=True)
def _batch_parallel(X, NX, native, G, PAR, SP, dt, nticks, NSUB, method, dec, out, nest, NREC, CODE):
    for r in prange(X.shape[0]):
        _run_one(r, X, NX, native, G, PAR, SP, dt, nticks, NSUB, method, dec, out, nest, NREC, CODE)


@njit(cache=True)
def _batch_serial(X, NX, native, G, PAR, SP, dt, nticks, NSUB, method, dec, out, nest, NREC, CODE):
    for r in range(X.shape[0]):
        _run_one(r, X, NX, native, G, PAR, SP, dt, nticks, NSUB, method, dec, out, nest, NREC, CODE)


@njit(cache=True, parallel=True)
def _probe(n):
    s = np.zeros(n)
    for i in prange(n):
        s[i] = i
    return s.sum()


_BACKEND: list[str | None] = []


def parallel_backend() -> str | None:
    """Numba's threading layer (``omp``, ``tbb`` or ``workqueue``), or None if none can start.

    Probed once by running a tiny ``prange`` kernel.
    """
    if not _BACKEND:
        try:
            import numba

            _probe(4)
            _BACKEND.append(numba.threading_layer())
        except Exception as exc:  # noqa: BLE001 - any failure means: run serially
            log.warning("numba's parallel backend is unavailable (%s); batches run serially", exc)
            _BACKEND.append(None)
    return _BACKEND[0]


@dataclass
class BatchResult:
    """``R`` runs, decimated: ``data[r, s, c]`` is channel ``c`` of run ``r`` at sample ``s``.

    Samples are taken every ``decimate`` control ticks, at ``t[s] = s * decimate / rate``;
    a failed run's samples after its fault are NaN (``nrec[r]`` are valid). Channels are
    :data:`~softpneu.simulate.BASE_CHANNELS`, then ``theta_dot, gamma_dot, act1, act2``,
    then the controller's estimates.
    """

    channels: tuple[str, ...]
    data: np.ndarray  # (R, S, C)
    final_state: list[np.ndarray]  # state x at t = duration (or at the fault), per run
    status: list[str]  # "completed" | "failed", per run
    message: list[str]
    nrec: np.ndarray  # (R,) valid samples per run
    ticks: np.ndarray  # (R,) control ticks each run completed
    controller: str
    plant: str
    gains: list[dict[str, float]]
    params: list[Params]
    setpoints: np.ndarray  # (R, 2)
    rate: float
    decimate: int
    duration: float
    integrator: str
    substeps: np.ndarray  # (R,)
    wall_time: float  # seconds spent in the compiled kernel
    parallel: bool  # the prange kernel ran (False: serial fallback)
    threads: int
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return self.data.shape[0]

    def __getitem__(self, name: str) -> np.ndarray:
        """Channel ``name`` of every run, shape ``(R, S)``."""
        return self.data[:, :, self.channels.index(name)]

    @property
    def t(self) -> np.ndarray:
        """Sample times, shape ``(S,)``."""
        return np.arange(self.data.shape[1]) * (self.decimate / self.rate)

    @property
    def theta(self) -> np.ndarray:
        return self["theta"]

    @property
    def gamma(self) -> np.ndarray:
        return self["gamma"]

    @property
    def u(self) -> np.ndarray:
        """Chamber commands ``(R, S, 2)``."""
        return self.data[:, :, 7:9]

    @property
    def P(self) -> np.ndarray:
        """Absolute chamber pressures ``(R, S, 2)``."""
        return self.data[:, :, 5:7]

    @property
    def ok(self) -> np.ndarray:
        """Boolean mask of the runs that completed."""
        return np.array([s == "completed" for s in self.status])

    @property
    def sim_seconds(self) -> float:
        """Simulated seconds summed over the runs (failed runs count up to their fault)."""
        return float(np.sum(self.ticks)) / self.rate

    @property
    def throughput(self) -> float:
        """Aggregate simulated seconds per wall second of the kernel."""
        return self.sim_seconds / self.wall_time if self.wall_time > 0 else math.inf

    def result(self, i: int) -> SimResult:
        """Run ``i`` as a :class:`~softpneu.simulate.SimResult` of its decimated samples.

        ``rate`` stays the control rate; ``meta["sample_rate"]`` is ``rate / decimate``.
        Metrics from :mod:`softpneu.metrics` see the decimated samples: times and errors
        resolve to ``decimate / rate``, and sums over samples (``u_variation``) shrink with
        decimation; use ``decimate=1`` where they must equal those of ``simulate``.
        """
        n = int(self.nrec[i])
        nb = _NB
        extra_n = len(EXTRA_CHANNELS)
        base = self.data[i, :n, :nb]
        extra = self.data[i, :n, nb:nb + extra_n]
        est = self.data[i, :n, nb + extra_n:]
        return SimResult(
            channels=self.channels[:nb] + self.channels[nb + extra_n:],
            data=np.concatenate([base, est], axis=1), extra=extra.copy(), status=self.status[i],
            message=self.message[i], controller=self.controller, plant=self.plant, gains=dict(self.gains[i]),
            params=self.params[i], rate=self.rate, integrator=self.integrator,
            meta=dict(substeps=int(self.substeps[i]), final_state=self.final_state[i].copy(),
                      decimate=self.decimate, sample_rate=self.rate / self.decimate, batch_index=i))

    def summary(self, band: float = 0.02) -> dict[str, np.ndarray]:
        """Per-run step metrics on theta from the decimated samples, as arrays of shape ``(R,)``.

        ``final_error``: ``theta(T) - theta*`` from the final state; ``overshoot``: peak above
        ``theta*`` relative to ``theta*``; ``settling_time``: last sample outside
        ``theta* (1 +- band)`` (resolution ``decimate / rate``); ``iae``: integral of
        ``|theta* - theta|``. NaN for failed runs.
        """
        th = self.theta
        ref = self.setpoints[:, 0][:, None]
        dts = self.decimate / self.rate
        ok = self.ok
        nan = np.full(len(self), np.nan)
        final, overshoot, settling, iae = nan.copy(), nan.copy(), nan.copy(), nan.copy()
        if ok.any():
            tho, refo = th[ok], ref[ok]
            final[ok] = [float(np.sum(self.final_state[i][: self.params[i].n])) - self.setpoints[i, 0]
                         for i in np.flatnonzero(ok)]
            overshoot[ok] = np.maximum(tho.max(axis=1) - refo[:, 0], 0.0) / np.abs(refo[:, 0])
            outside = np.abs(tho - refo) > band * np.abs(refo)
            last_out = np.where(outside.any(axis=1), tho.shape[1] - 1 - np.argmax(outside[:, ::-1], axis=1), -1)
            settling[ok] = (last_out + 1) * dts
            iae[ok] = np.sum(np.abs(tho - refo), axis=1) * dts
        return dict(final_error=final, overshoot=overshoot, settling_time=settling, iae=iae)


def _as_list(value: Any, R: int, name: str) -> list[Any]:
    if isinstance(value, (list, tuple)):
        if len(value) != R:
            raise SimulationError(name, f"needs one entry per run ({R}), got {len(value)}")
        return list(value)
    return [value] * R


def simulate_batch(
    params_list: Sequence[Params | str] | Params | str,
    controller: Controller | str,
    plant: str | None,
    gains: Sequence[Mapping[str, float]] | Mapping[str, float] | None,
    setpoints: np.ndarray | Sequence[Sequence[float]],
    duration: float,
    rate: float = 1000.0,
    decimate: int = 10,
    *,
    integrator: str = "ros2",
    substeps: int | None = None,
    check: bool = True,
    parallel: bool | None = None,
) -> BatchResult:
    """Run many closed loops at once; each run equals :func:`~softpneu.simulate.simulate`.

    Parameters
    ----------
    params_list : Params, str or list of them
        The model (Params or a preset's name), one for all runs or one per run (any field may differ,
        including ``n``).
    controller : Controller or str
        The law, shared by every run: a Controller (its plant and gains with it) or a law's name
        (:func:`softpneu.entry.law_and_model`, as :func:`~softpneu.simulate.simulate` takes it).
    plant : {'planar', 'spatial'} or None
        The plant, shared; None: the Controller's (planar for a law given by name). Given with a
        Controller, it must be the Controller's.
    gains : dict or list of dict
        Gains over the law's defaults (or over a Controller's own), one dict for all runs or one per run.
    setpoints : array (R, 2)
        ``(theta*, gamma*)`` per run; its length sets ``R`` (a single pair is one run).
    duration, rate : float
        Simulated seconds and control rate (Hz), shared.
    decimate : int
        Keep every ``decimate``-th tick's sample (the final state is always kept).
    integrator, substeps, check
        As for :func:`~softpneu.simulate.simulate`; with ``substeps=None`` each run gets its own.
    parallel : bool or None
        None: use numba's parallel backend when it starts, else run serially.

    Returns
    -------
    BatchResult
    """
    sp = np.atleast_2d(np.asarray(setpoints, dtype=float))
    if sp.ndim != 2 or sp.shape[1] != 2 or sp.shape[0] < 1:
        raise SimulationError("setpoints", f"must have shape (R, 2), got {np.shape(setpoints)}")
    R = sp.shape[0]
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise SimulationError("duration", f"must be a positive number of seconds, got {duration!r}")
    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and 1.0 <= rate <= 1e5):
        raise SimulationError("rate", f"must be between 1 and 100000 Hz, got {rate!r}")
    if integrator not in INTEGRATORS:
        raise SimulationError("integrator", f"must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
    if isinstance(decimate, bool) or not isinstance(decimate, (int, np.integer)) or decimate < 1:
        raise SimulationError("decimate", f"must be a positive integer, got {decimate!r}")
    decimate = int(decimate)
    plist = _as_list(params_list, R, "params_list")
    glist = _as_list(gains if gains is not None else {}, R, "gains")
    # one calling convention (softpneu.entry): a law by name or as a Controller, a model by name or as Params
    runs = [law_and_model(controller, p, plant=plant, gains=gl) for p, gl in zip(plist, glist, strict=True)]
    ctrls = [c for c, _ in runs]
    plant = ctrls[0].spec.plant
    spatial = plant == "spatial"
    plist = [prepare(c, p, plant) for c, (_, p) in zip(ctrls, runs, strict=True)]
    if check and ctrls[0].spec.uses_setpoint:
        checked: set[tuple[Params, float, float]] = set()
        for p, (th, ga) in zip(plist, sp, strict=True):
            key = (p, float(th), float(ga))
            if key not in checked:
                check_setpoint(p, spatial, float(th), float(ga))
                checked.add(key)
    dt = 1.0 / rate
    nticks = int(round(duration * rate))
    PAR = np.stack([p.to_array(spatial) for p in plist])
    G = np.zeros((R, max(len(c.g) for c in ctrls)))
    for i, c in enumerate(ctrls):
        G[i, : len(c.g)] = c.g
    x0 = [Plant(p, spatial).initial_state() for p in plist]
    NX = np.array([len(x) for x in x0], dtype=np.int64)
    X = np.zeros((R, int(NX.max())))
    for i, x in enumerate(x0):
        X[i, : len(x)] = x
    if substeps is not None:
        NSUB = np.full(R, int(substeps), dtype=np.int64)
    elif integrator == "ros2":
        NSUB = np.ones(R, dtype=np.int64)
    else:
        cache: dict[bytes, int] = {}
        NSUB = np.empty(R, dtype=np.int64)
        for i in range(R):
            key = PAR[i].tobytes()
            if key not in cache:
                cache[key] = substeps_for(PAR[i], dt)
            NSUB[i] = cache[key]
    nest = len(ctrls[0].estimate_names)
    S = (nticks + decimate - 1) // decimate
    # the rows in BatchResult.data's order (base, extra, estimates), written in place by the kernel
    out = np.full((R, S, _NCOL + nest), np.nan)
    NREC = np.zeros(R, dtype=np.int64)
    CODE = np.zeros(R, dtype=np.int64)
    method = INTEGRATORS.index(integrator)
    use_par = parallel_backend() is not None if parallel is None else bool(parallel)
    native = ctrls[0].spec.command == "native"
    # the loop compiled for the law and each plant shape of the batch (:mod:`softpneu.specialise`)
    groups: dict[tuple[bool, int], list[int]] = {}
    for i in range(R):
        groups.setdefault(shape_of(PAR[i]), []).append(i)
    here = sys.modules[__name__]

    def run(serial: bool) -> None:
        for shape, idx in groups.items():
            kb = clone(here, ctrls[0].law, *shape, method)
            fn = kb._batch_serial if serial else kb._batch_parallel
            if len(groups) == 1:
                fn(X, NX, native, G, PAR, sp, dt, nticks, NSUB, method, decimate, out, nest, NREC, CODE)
                continue
            ix = np.array(idx)
            Xg, outg, NRg, COg = X[ix], out[ix], NREC[ix], CODE[ix]
            fn(Xg, NX[ix], native, G[ix], PAR[ix], sp[ix], dt, nticks, NSUB[ix], method, decimate, outg, nest,
               NRg, COg)
            X[ix], out[ix], NREC[ix], CODE[ix] = Xg, outg, NRg, COg

    t0 = time.perf_counter()
    if use_par:
        try:
            run(False)
        except Exception as exc:  # noqa: BLE001 - a threading layer that fails at run time
            if parallel:
                raise
            log.warning("parallel batch kernel failed (%s); running serially", exc)
            use_par = False
            X[:] = 0.0
            for i, x in enumerate(x0):
                X[i, : len(x)] = x
            out[:] = np.nan
            t0 = time.perf_counter()
            run(True)
    else:
        run(True)
    wall = time.perf_counter() - t0
    import numba

    threads = numba.get_num_threads() if use_par else 1
    status = ["completed" if c == _OK else "failed" for c in CODE]
    message = ["" if c == _OK else f"the state became non-finite at t = {(NREC[i] - 1) * dt:.4g} s"
               for i, c in enumerate(CODE)]
    nrec = (NREC + decimate - 1) // decimate
    return BatchResult(
        channels=BASE_CHANNELS + EXTRA_CHANNELS + tuple(ctrls[0].estimate_names), data=out,
        final_state=[X[i, : NX[i]].copy() for i in range(R)], status=status, message=message, nrec=nrec,
        ticks=NREC.copy(), controller=ctrls[0].name, plant=plant, gains=[dict(c.gains) for c in ctrls],
        params=plist, setpoints=sp, rate=float(rate), decimate=decimate, duration=float(duration),
        integrator=integrator, substeps=NSUB, wall_time=wall, parallel=use_par, threads=threads)
