"""System identification: fit model parameters to a measured run by output-error least squares.

The run's recorded commands ``u1, u2`` (the flows, servo or pressure commands the controller
sent, tick by tick) are replayed **open loop** through the plant model (2)-(5) with the actuator
of the run (:func:`replay`), from rest, and the simulated ``theta`` (and ``gamma``) and chamber
pressures are compared with the measured ones. Open loop, not closed loop: the commands are what
the rig really received, so the fit does not depend on the controller model or its estimates, and
a closed-loop re-simulation would feed the model's own errors back into its inputs. (A replay of
the true parameters reproduces the closed-loop run to rounding: the loop measures, then applies
the command of that tick, exactly as :func:`softpneu.simulate.run_loop`.)

:func:`fit` minimises the weighted residuals with :func:`scipy.optimize.least_squares` (``trf``,
bounded, parameters scaled by their starting values). Each channel is weighted by its noise level,
estimated from the measurement itself (the RMS of its second difference, which removes the smooth
signal), so that theta in rad and pressures in bar count alike. The uncertainty of each estimate is a
95 % confidence interval, estimate +- 1.96 sigma, with sigma from a HAC sandwich over the Jacobian at
the solution (:func:`sandwich_covariance`: Newey-West, Bartlett kernel, Andrews bandwidth; the
residuals of a rig are correlated in time, and ``s^2 (J^T J)^-1`` would claim a precision the data do
not have), plus the known constant error of a pressure tare (``offset_std``). Its coverage is measured
(:data:`COVERAGE`; docs/experiments.md, "Intervals that cover").

For a run of the hardware path the replay follows the device (``device_step``: the servo moves and
the plant integrates within the tick in 1 ms steps, as the emulator's plant does; ``t``: the recorded
tick times) and the sim rig's tracker (``hold``: its sample-and-hold); ``server/identify_run.py``
chooses these from the run.

Identifiability is checked on the singular values of ``J``: a direction whose singular value is below
``rank_tol`` times the largest one (the outputs do not depend on it: too little excitation, or a
parameter the run's actuator never uses), or an estimate whose relative uncertainty exceeds
``max_rel_std``, makes the parameters involved *unidentifiable*. They are then held at their starting
values and the rest is fitted again (and checked again); the result's ``status`` is
``unidentifiable``, they have no estimate and no interval, and it has no fitted parameter set. A
weighted residual RMS in any channel above :data:`MISFIT_RMS` (about 1 is the noise) makes the status
``did_not_fit``: the model, with the parameters held fixed, does not explain the run, and the message
names the likely cause from the residuals' shape.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit

from . import layout as L
from .errors import InputError
from .params import ParamError, Params
from .plant import INTEGRATORS, Plant, actuate, advance, make_scratch, measure, plant_sizes
from .pneumatics import servo_move, servo_target
from .specialise import for_shape

__all__ = ["FIT_PARAMS", "IdentifyError", "FitResult", "replay", "fit", "noise_level", "tracker_hold", "tick_periods",
           "sandwich_covariance", "coverage_check", "COVERAGE", "MISFIT_RMS"]

#: Parameters that can be fitted, with the scale used when their starting value is 0.
FIT_PARAMS = ("k", "D0", "D1", "V0", "delta_e", "exhaust_C", "valve_C0")
_ZERO_SCALE = {"k": 1.0, "D0": 0.01, "D1": 0.01, "V0": 1.0, "delta_e": 1e-4, "exhaust_C": 1e-5, "valve_C0": 1e-3}
#: Parameters that must stay strictly positive (the others may reach 0).
_POSITIVE = {"k", "D0", "V0", "valve_C0"}
#: The template :mod:`softpneu.specialise` copies per plant shape (``advance`` bound there).
__specialised__ = ("_replay_kernel",)
CHANNELS = ("theta", "gamma", "P1", "P2")
_COL = {"theta": 0, "gamma": 1, "P1": 2, "P2": 3}


class IdentifyError(InputError):
    """Bad identification input; ``.field`` is ``fit``, ``channels``, ``every``, ``data`` or ``initial``."""


@njit(cache=True)
def _replay_kernel(x, par, ucmd, ts, dts, method, out, native, device_step):
    """Measure, record, apply the recorded command, advance: the tick of ``run_loop`` without the law.

    The plant is the paper's model (2)-(5) with the run's actuator; for the servo needle valve the
    valve's conductance is ``C = C0 u`` with ``u`` the servo position (Section 5.2, ``Q = C P0 rho0``),
    which is what ``valve_C0`` scales.

    Command ``k`` is applied at ``ts[k]`` and held for ``dts[k]`` seconds. ``device_step > 0`` (a device's plant,
    :func:`replay`'s ``device_step``): the servo's target is set once per tick, as the device sets it
    from the COMMAND's pulse, and the servo and the plant then move together in equal steps of at
    most ``device_step``, as the emulator's plant does (``Emulator._advance_to``); ``device_step == 0``
    is the simulator's own tick (:meth:`softpneu.plant.Plant.write`: the servo moves once, one step).
    """
    y = np.empty(L.NY)
    uin = np.zeros(2)
    servo = np.zeros(2)
    target = np.zeros(2)
    u = np.zeros(2)
    K, nch = plant_sizes(par)
    sc = make_scratch(K, x.shape[0])
    servo_act = par[L.ACT] > 0.5 and par[L.ACT] < 1.5
    for k in range(ucmd.shape[0]):
        t = ts[k]
        dt = dts[k]
        measure(t, x, uin, par, y)
        out[k, 0] = y[L.Y_THETA]
        out[k, 1] = y[L.Y_GAMMA]
        out[k, 2] = y[L.Y_P1]
        out[k, 3] = y[L.Y_P2]
        u[0] = ucmd[k, 0]
        u[1] = ucmd[k, 1]
        if device_step > 0 and servo_act:
            fine = max(1, int(math.ceil(dt / device_step - 1e-9)))
            h = dt / fine
            for ch in range(nch):
                if native:
                    target[ch] = min(max(u[ch], 0.0), 1.0)
                else:  # the host's flow-to-position map, at the pressure of this tick
                    target[ch] = servo_target(u[ch], x[2 * K + ch], par)
            for j in range(fine):
                for ch in range(nch):
                    servo[ch] = servo_move(servo[ch], target[ch], h, par, ch)
                    uin[ch] = servo[ch]
                advance(t + j * h, x, uin, par, h, 1, sc, method)
        else:
            actuate(u, x, servo, par, dt, uin, native)
            advance(t, x, uin, par, dt, 1, sc, method)
        for i in range(x.shape[0]):
            if not math.isfinite(x[i]):
                return k + 1
    return ucmd.shape[0]


def replay(params: Params, plant: str, u: np.ndarray, rate: float, integrator: str = "ros2",
           native: bool = False, device_step: float | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """The plant's response to recorded commands, open loop, from rest.

    Parameters
    ----------
    params : Params
        The model (and its actuator: the commands are flows, servo commands or pressures accordingly).
    plant : {"planar", "spatial"}
    u : array (T, 2)
        The command of each control tick (``u1, u2``; ``u2`` is ignored on the planar plant).
    rate : float
        Control rate (Hz); the command is held over each period.
    integrator : {'ros2', 'rk4'}
        As in :func:`softpneu.simulate.simulate`.
    native : bool
        The commands are in the actuator's own unit (a run of the ``openloop`` law: servo
        positions), not flows to be turned into servo positions.
    device_step : float, optional
        The run's plant is a device whose servo moves continuously within a tick (the emulator or
        a real rig): the replay moves the servo and integrates in steps of at most ``device_step``
        seconds (the emulator's 1 ms). ``None``: the simulator's tick (the servo moves once per
        tick, one integrator step), which a sim-rig run follows exactly.
    t : array (T,), optional
        The time of each tick (s; a rig run's recorded ``t``): command ``k`` is held from ``t[k]`` to
        ``t[k + 1]`` (the last one ``1 / rate``). Default: ``k / rate``.

    Returns
    -------
    array (T, 4)
        ``theta, gamma, P1, P2`` at each tick, before that tick's command (as recorded); NaN after a
        non-finite state.
    """
    spatial = plant == "spatial"
    par = params.to_array(spatial)
    x = Plant(params, spatial).initial_state()
    ucmd = np.ascontiguousarray(np.nan_to_num(np.asarray(u, dtype=float)[:, :2]))
    out = np.full((ucmd.shape[0], 4), np.nan)
    dts = tick_periods(t, ucmd.shape[0], rate)
    ts = np.arange(ucmd.shape[0]) * (1.0 / rate) if t is None else np.concatenate([[0.0], np.cumsum(dts)[:-1]])
    # (with t: the recorded times themselves where they are finite, as cumsum of their differences)
    step = 0.0 if device_step is None else float(device_step)
    method = INTEGRATORS.index(integrator)
    # the replay compiled with this shape's integrator only (softpneu.specialise)
    kern = for_shape(sys.modules[__name__], spatial, params.n, method)._replay_kernel
    kern(x, par, ucmd, ts, dts, method, out, bool(native), step)
    return out


def tick_periods(t: np.ndarray | None, n: int, rate: float) -> np.ndarray:
    """How long each of ``n`` commands was held: the differences of the tick times ``t``.

    A difference of zero (or below) is a command the device applied at the same instant as the next
    (its answer was lost and both frames were handled together: a device clock repeats): it was held
    for no time. A non-finite one, and the last command, take the nominal ``1 / rate``; so does every
    command without ``t``.

    Parameters
    ----------
    t : array (n,) or None
        Tick times (s).
    n : int
        Commands.
    rate : float
        Control rate (Hz).

    Returns
    -------
    array (n,)
        Seconds each command was held.
    """
    dts = np.full(n, 1.0 / rate)
    if t is not None:
        t = np.asarray(t, dtype=float)[:n]
        d = np.diff(t)
        ok = np.isfinite(d)
        dts[:d.size][ok] = np.maximum(d[ok], 0.0)
    return dts


def tracker_hold(n: int, rate: float, tracker_rate: float) -> np.ndarray:
    """Which tick's pose a tracker at ``tracker_rate`` Hz holds at each of ``n`` control ticks.

    The sim rig's tracker (:class:`softpneu.hardware.simrig.SimRig`) takes a fresh pose at the first
    tick at or after each multiple of ``1 / tracker_rate`` and holds it until the next.

    Parameters
    ----------
    n : int
        Control ticks.
    rate, tracker_rate : float
        Control and tracker rates (Hz).

    Returns
    -------
    int array (n,)
        ``hold[k]``: the tick whose pose tick ``k`` reports.
    """
    hold = np.empty(n, dtype=np.int64)
    nxt, last, t = -math.inf, 0, 0.0
    dt = 1.0 / rate
    for k in range(n):  # the same float arithmetic as SimRig.read on the plant's time (t += dt)
        if t >= nxt - 1e-12:
            last = k
            nxt = (math.floor(t * tracker_rate + 1e-9) + 1) / tracker_rate
        hold[k] = last
        t += dt
    return hold


def noise_level(y: np.ndarray) -> float:
    """Measurement noise of a sampled signal: the RMS of its second difference over sqrt(6).

    For white noise of standard deviation s the second difference has variance 6 s^2; a smooth
    signal contributes almost nothing at the control rate.

    Parameters
    ----------
    y : ndarray
        The samples (NaN ignored).

    Returns
    -------
    float
        The estimated noise standard deviation.
    """
    y = np.asarray(y, dtype=float)
    y = y[np.isfinite(y)]
    if y.size < 4:
        return 0.0
    d2 = np.diff(y, 2)
    return float(np.sqrt(np.mean(d2 ** 2) / 6.0))


@dataclass
class FitResult:
    """The outcome of :func:`fit`: per-parameter estimates with 1-sigma uncertainties and the diagnosis."""

    names: list[str]
    initial: dict[str, float]
    estimate: dict[str, float | None]
    std: dict[str, float | None]
    identifiable: dict[str, bool]
    status: str  # "identified" | "unidentifiable" | "did_not_fit" | "failed"
    message: str
    residual_rms: float  # weighted (noise units: about 1 for a fit down to the noise)
    initial_rms: float
    channel_rms: dict[str, float]  # unweighted RMS error per channel at the estimate (rad, bar)
    channels: list[str]
    weights: dict[str, float]
    singular_values: list[float]
    correlation: list[list[float]] | None
    nfev: int
    samples: int
    params: Params | None = None  # the fitted model (None unless identified)
    interval: dict[str, list[float] | None] = field(default_factory=dict)  # 95 % confidence interval
    interval_method: str = ""
    coverage: dict[str, Any] = field(default_factory=dict)  # measured coverage, and whether it applies here
    meta: dict[str, Any] = field(default_factory=dict)

    def rel_std(self, name: str) -> float | None:
        e, s = self.estimate.get(name), self.std.get(name)
        if e is None or s is None or e == 0:
            return None
        return abs(s / e)

    def as_dict(self) -> dict[str, Any]:
        rows = [dict(name=n, initial=self.initial[n], estimate=self.estimate[n], std=self.std[n],
                     rel_std=self.rel_std(n), identifiable=self.identifiable[n],
                     interval=self.interval.get(n), interval_method=self.interval_method)
                for n in self.names]
        return dict(status=self.status, message=self.message, estimates=rows, interval_level=0.95,
                    interval_method=self.interval_method, coverage=self.coverage, residual_rms=self.residual_rms,
                    initial_rms=self.initial_rms, channel_rms=self.channel_rms, channels=self.channels,
                    weights=self.weights, singular_values=self.singular_values, correlation=self.correlation,
                    nfev=self.nfev, samples=self.samples)


def _check_names(names: Sequence[str]) -> list[str]:
    names = list(dict.fromkeys(n.strip() for n in names))
    if not names:
        raise IdentifyError("fit", f"name at least one parameter to fit ({', '.join(FIT_PARAMS)})")
    for n in names:
        if n not in FIT_PARAMS:
            raise IdentifyError("fit", f"{n!r} cannot be fitted (choose from {', '.join(FIT_PARAMS)})")
    return names


def fit(params: Params, plant: str, rate: float, u: np.ndarray, measured: Mapping[str, np.ndarray],
        names: Sequence[str], *, every: int = 1, initial: Mapping[str, float] | None = None,
        max_rel_std: float = 0.5, rank_tol: float = 1e-6, integrator: str = "ros2",
        max_nfev: int = 200, native: bool = False, device_step: float | None = None,
        t: np.ndarray | None = None, hold: np.ndarray | None = None,
        offset_std: Mapping[str, float] | None = None) -> FitResult:
    """Fit ``names`` of ``params`` to ``measured`` channels of a run whose commands were ``u``.

    Parameters
    ----------
    params : Params
        The model of the run (its actuator, exhaust model, geometry); the fitted parameters start
        from it unless ``initial`` says otherwise.
    plant : {"planar", "spatial"}
    rate : float
        The run's control rate (Hz): sample ``k`` is at ``k / rate``, from rest.
    u : array (T, 2)
        Recorded commands, one row per tick.
    measured : dict of arrays (T,)
        ``theta``, ``gamma``, ``P1``, ``P2`` (any subset; NaN samples are ignored).
    names : list of str
        Parameters to fit, from :data:`FIT_PARAMS` (``delta_e`` is the exhaust outflow delta').
    every : int
        Compare every ``every``-th sample (the replay always runs every tick).
    initial : dict
        Starting values (default: those of ``params``).
    max_rel_std, rank_tol : float
        Identifiability thresholds (see the module's docstring).
    integrator : {'ros2', 'rk4'}
        As in :func:`softpneu.simulate.simulate`.
    max_nfev : int
        Most evaluations of the residual the least-squares solver may make.
    native : bool
        ``u`` is in the actuator's own unit (an ``openloop`` step test), see :func:`replay`.
    device_step, t : optional
        The run's plant is a device (servo moving within the tick), and its tick times: see :func:`replay`.
    hold : int array (T,), optional
        The tracker's sample-and-hold (:func:`tracker_hold`): ``theta``, ``gamma`` of tick ``k`` are
        those of tick ``hold[k]``, in the replay as on the rig; their noise is estimated on the samples.
    offset_std : dict, optional
        Standard deviation of a constant offset of a channel (a pressure tare: its noise over the
        square root of the readings averaged), added to the covariance (:func:`sandwich_covariance`).

    Returns
    -------
    FitResult
    """
    from scipy.optimize import least_squares

    names = _check_names(names)
    u = np.asarray(u, dtype=float)
    T = u.shape[0]
    if u.ndim != 2 or u.shape[1] < 2 or T < 10:
        raise IdentifyError("data", f"needs commands of shape (T >= 10, 2), got {u.shape}")
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise IdentifyError("every", f"must be a positive integer, got {every!r}")
    chans = [c for c in CHANNELS if c in measured and (plant == "spatial" or c in ("theta", "P1"))]
    if not chans:
        raise IdentifyError("channels", f"needs at least one of {', '.join(CHANNELS)}")
    idx = np.arange(0, T, int(every))
    meas = {c: np.asarray(measured[c], dtype=float)[:T][idx] for c in chans}
    weights: dict[str, float] = {}
    for c in chans:
        m = meas[c]
        ok = np.isfinite(m)
        if ok.sum() < 3:
            raise IdentifyError("channels", f"{c} has fewer than 3 finite samples")
        raw = np.asarray(measured[c], dtype=float)[:T]
        if hold is not None and c in ("theta", "gamma"):
            raw = raw[np.unique(np.asarray(hold)[:T])]  # the tracker's own samples, not their repeats
        noise = noise_level(raw)
        spread = float(np.std(m[ok]))
        # floor: a noise-free channel would get an infinite weight; a constant one (an unused chamber) none
        floor = max(1e-4 * spread, 1e-9)
        weights[c] = 1.0 / max(noise, floor)
    start = dict(initial or {})
    p0 = {}
    for n in names:
        v = float(start.get(n, getattr(params, n)))
        if not math.isfinite(v):
            raise IdentifyError("initial", f"{n}: must be finite, got {v}")
        p0[n] = v
    try:
        params.replace(**p0)
    except ParamError as exc:
        raise IdentifyError("initial", str(exc)) from None
    scale = {n: abs(p0[n]) if p0[n] != 0 else _ZERO_SCALE[n] for n in names}

    def model(active: list[str], z: np.ndarray, held: Mapping[str, float]) -> Params:
        vals = dict(held)
        vals.update({n: float(zi * scale[n]) for n, zi in zip(active, z, strict=True)})
        return params.replace(**vals)

    def residuals_of(p: Params) -> tuple[np.ndarray, dict[str, float]]:
        sim = replay(p, plant, u, rate, integrator, native, device_step, t)
        if hold is not None:
            sim[:, :2] = sim[np.asarray(hold)[:T], :2]
        sim = sim[idx]
        parts, rms = [], {}
        for c in chans:
            d = sim[:, _COL[c]] - meas[c]
            d = np.where(np.isfinite(meas[c]), d, 0.0)
            d = np.where(np.isfinite(d), d, 1e3 / weights[c])  # a diverged replay: a large, finite penalty
            rms[c] = float(np.sqrt(np.mean(d ** 2)))
            parts.append(weights[c] * d)
        return np.concatenate(parts), rms

    def solve(active: list[str], held: Mapping[str, float]) -> tuple[Any, np.ndarray]:
        z0 = np.array([p0[n] / scale[n] for n in active])
        lo = np.array([1e-6 if n in _POSITIVE else 0.0 for n in active])
        hi = np.full(len(active), 100.0)
        z0 = np.clip(z0, lo + 1e-12, hi)
        sol = least_squares(lambda z: residuals_of(model(active, z, held))[0], z0, bounds=(lo, hi), method="trf",
                            x_scale=1.0, diff_step=1e-4, max_nfev=max_nfev, xtol=_XTOL)
        return sol, sol.jac

    r0, _ = residuals_of(params.replace(**p0))
    m = r0.size
    n_per = idx.size  # residuals per channel (the blocks of the stacked residual vector)
    unident: dict[str, str] = {}
    active = list(names)
    nfev = 0
    S_first: np.ndarray | None = None
    corr = None
    est: dict[str, float | None] = {n: None for n in names}
    std: dict[str, float | None] = {n: None for n in names}
    hac: dict[str, Any] = {}
    fitted = params.replace(**p0)
    s2 = 0.0
    while active:  # fit, diagnose, hold what the run cannot tell, fit the rest again
        held = {n: p0[n] for n in unident}
        sol, J = solve(active, held)
        nfev += int(sol.nfev)
        s2 = float(np.sum(sol.fun ** 2) / max(1, m - len(active)))
        _, S, Vt = np.linalg.svd(J, full_matrices=False)
        if S_first is None:
            S_first = S
        smax = float(S.max()) if S.size else 0.0
        weak = S <= rank_tol * smax if smax > 0 else np.ones_like(S, dtype=bool)
        new: dict[str, str] = {}
        for k in np.flatnonzero(weak):
            for j, n in enumerate(active):
                if abs(Vt[k, j]) > 0.3:
                    new[n] = "the outputs do not depend on it (too little excitation, or unused by this run)"
        std_z = np.full(len(active), np.inf)
        if not weak.any():
            offs = np.array([(offset_std or {}).get(c, 0.0) * weights[c] for c in chans])
            cov, hac = sandwich_covariance(J, sol.fun, len(chans), n_per, offs)
            # the solver stops at a relative step of xtol: an interval narrower than that is not resolved
            std_z = np.maximum(np.sqrt(np.maximum(np.diag(cov), 0.0)), _XTOL * np.abs(sol.x))
            d = np.where(std_z > 0, std_z, 1.0)
            corr = (cov / np.outer(d, d)).tolist() if len(active) == len(names) else corr
            for j, n in enumerate(active):
                rel = std_z[j] / abs(sol.x[j]) if sol.x[j] != 0 else math.inf
                if rel > max_rel_std:
                    new[n] = (f"relative uncertainty {100 * rel:.3g} % (above {100 * max_rel_std:g} %): "
                              "too little excitation")
        elif not new:  # a weak direction spread over many parameters: all of them
            new = {n: "the outputs do not depend on a combination of them (confounded)" for n in active}
        if new:
            unident.update(new)
            active = [n for n in active if n not in new]
            continue
        for j, n in enumerate(active):
            est[n] = float(sol.x[j] * scale[n])
            std[n] = float(std_z[j] * scale[n])
        fitted = model(active, sol.x, held)
        break
    status = "identified" if not unident else "unidentifiable"
    message = f"fitted {', '.join(names)} to {', '.join(chans)} ({m} residuals, {nfev} replays)"
    if unident:
        message = "unidentifiable: " + "; ".join(f"{n}: {why}" for n, why in unident.items())
        if active:
            message += f". Fitted {', '.join(active)} with {', '.join(unident)} held at the starting values"
    S = S_first if S_first is not None else np.zeros(0)
    r_fit, rms = residuals_of(fitted)
    res_rms = float(np.sqrt(np.mean(r_fit ** 2)))
    chan_w = {c: float(np.sqrt(np.mean(q ** 2))) for c, q in zip(chans, np.split(r_fit, len(chans)), strict=True)}
    worst = max(chan_w, key=chan_w.get)
    if chan_w[worst] > MISFIT_RMS and status == "identified":
        # residuals in noise units: about 1 where the model explains all but the noise. Several times
        # that is not noise: the estimates are those of a wrong model and no interval makes them right
        status = "did_not_fit"
        message = (f"did not fit: the weighted residual RMS of {worst} is {chan_w[worst]:.3g} (about 1 expected, "
                   f"{MISFIT_RMS:g} at most): " + _misfit_cause(r_fit, chans, chan_w) + ". " + message)
    z975 = 1.959963984540054
    interval = {n: (None if est[n] is None or std[n] is None else [est[n] - z975 * std[n], est[n] + z975 * std[n]])
                for n in names}
    return FitResult(
        names=names, initial=p0, estimate=est, std=std, identifiable={n: n not in unident for n in names},
        status=status, message=message, residual_rms=res_rms,
        initial_rms=float(np.sqrt(np.mean(r0 ** 2))), channel_rms=rms, channels=chans, weights=weights,
        singular_values=[float(s) for s in S], correlation=corr, nfev=nfev, samples=int(idx.size),
        params=fitted if status == "identified" else None, interval=interval,
        interval_method=_method_text(hac, offset_std), coverage=coverage_check(status, chan_w),
        meta=dict(s2=s2, channel_weighted_rms=chan_w, **hac))


def sandwich_covariance(J: np.ndarray, r: np.ndarray, nchan: int, n_per: int,
                        offsets: np.ndarray | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """Covariance of least-squares estimates whose residuals are correlated in time (HAC sandwich).

    ``(J^T J)^-1 M (J^T J)^-1`` with the meat ``M`` the Newey-West estimate of the long-run
    covariance of the score ``g_t = J_t^T r_t``: per channel, ``sum_l w_l (G_l + G_l^T)`` over lags
    ``|l| <= L`` with Bartlett weights ``w_l = 1 - l / (L + 1)`` (positive semi-definite), and the
    bandwidth ``L`` chosen from the data by Andrews' AR(1) plug-in rule (Andrews 1991, eq. 6.2 and
    the Bartlett constant 1.1447). For white residuals ``L`` is about 0-2 and the result is
    ``s^2 (J^T J)^-1``; a rig's held tracker samples and slow timing errors make the residuals of
    neighbouring samples alike, and the formula for white residuals would then claim a precision
    the data do not have. The meat is scaled by ``m / (m - p)`` (the small-sample correction of
    ``s^2``).

    A constant error of known size adds its own term: ``offsets[c]`` (in weighted units) is the
    standard deviation of an offset common to every sample of channel ``c`` (a pressure sensor's
    tare, measured once at the start of the run), which no estimate from the residuals can see:
    ``offsets[c]^2 (J^T J)^-1 (J_c^T 1)(1^T J_c) (J^T J)^-1``.

    Parameters
    ----------
    J : array (m, p)
        Jacobian of the weighted residuals at the estimate; rows stacked channel after channel.
    r : array (m,)
        The weighted residuals.
    nchan, n_per : int
        Channels, and residuals per channel (``m = nchan * n_per``).
    offsets : array (nchan,), optional
        Standard deviation of each channel's constant offset, weighted units.

    Returns
    -------
    cov : array (p, p)
        Covariance of the estimate (the parameters' units of ``J``).
    info : dict
        ``bandwidth`` (lags per channel), ``hac_factor`` (the largest ratio of the sandwich variance
        to the white-noise one ``s^2 (J^T J)^-1``), ``rho`` (the residuals' lag-1 autocorrelation).
    """
    m, p = J.shape
    U, S, Vt = np.linalg.svd(J, full_matrices=False)
    bread = (Vt.T / S ** 2) @ Vt
    meat = np.zeros((p, p))
    lags, rhos = [], []
    for c in range(nchan):
        Jc = J[c * n_per:(c + 1) * n_per]
        rc = r[c * n_per:(c + 1) * n_per]
        G = Jc * rc[:, None]
        L = _andrews_bandwidth(G)
        lags.append(L)
        rhos.append(_lag1(rc))
        M = G.T @ G
        for lag in range(1, L + 1):
            w = 1.0 - lag / (L + 1.0)
            Gl = G[lag:].T @ G[:-lag]
            M += w * (Gl + Gl.T)
        meat += M
        if offsets is not None and offsets[c] > 0:
            a = Jc.sum(axis=0)
            meat += offsets[c] ** 2 * np.outer(a, a)
    meat *= m / max(1, m - p)
    cov = bread @ meat @ bread
    s2 = float(r @ r) / max(1, m - p)
    white = s2 * np.diag(bread)
    factor = float(np.max(np.diag(cov) / np.where(white > 0, white, np.inf))) if white.size else 1.0
    return cov, dict(bandwidth=lags, hac_factor=factor, rho=float(np.mean(rhos)) if rhos else 0.0)


def _lag1(q: np.ndarray) -> float:
    den = float(q @ q)
    return float(q[:-1] @ q[1:]) / den if den > 0 and q.size > 1 else 0.0


def _andrews_bandwidth(G: np.ndarray) -> int:
    """Bartlett bandwidth by Andrews' AR(1) plug-in: ``1.1447 (alpha n)^(1/3)`` over the score columns."""
    n = G.shape[0]
    num = den = 0.0
    for j in range(G.shape[1]):
        g = G[:, j] - G[:, j].mean()
        var = float(g @ g) / max(1, n)
        if var <= 0:
            continue
        rho = min(max(_lag1(g), -0.99), 0.99)
        s2 = var * (1 - rho ** 2)  # the AR(1) innovation variance
        num += 4 * rho ** 2 * s2 ** 2 / ((1 - rho) ** 6 * (1 + rho) ** 2)
        den += s2 ** 2 / (1 - rho) ** 4
    if den <= 0:
        return 0
    return int(min(n // 2, math.ceil(1.1447 * (num / den * n) ** (1.0 / 3.0))))


def _method_text(hac: Mapping[str, Any], offset_std: Mapping[str, float] | None) -> str:
    lags = hac.get("bandwidth") or []
    text = ("95 % Wald interval, estimate +- 1.96 sigma, sigma from the HAC sandwich (Newey-West, Bartlett "
            f"kernel, Andrews bandwidth {', '.join(str(x) for x in lags) or '-'} lags)")
    offs = {c: v for c, v in (offset_std or {}).items() if v > 0}
    if offs:
        text += " plus the tare's constant offset (" + ", ".join(f"{c} {v:.2g} bar" for c, v in offs.items()) + ")"
    return text


#: A channel whose weighted residual RMS exceeds this did not fit (about 1 is a fit down to the noise).
MISFIT_RMS = 3.0
#: The relative step at which the least-squares solver stops (``xtol``), the floor of a reported sigma.
_XTOL = 1e-8

#: Measured coverage of the reported 95 % interval: truth inside it in k of 20 seeded step tests per
#: parameter (tests/test_identify_coverage.py on the sim rig on virtual time; bench/bench_identify_coverage.py
#: on the emulator in real time). Filled from those runs; docs/experiments.md has the tables.
COVERAGE = dict(
    sim_rig=dict(valve_C0="19/20", exhaust_C="19/20", where="tests/test_identify_coverage.py"),
    emulator=dict(valve_C0="21/21", exhaust_C="21/21", where="bench/bench_identify_coverage.py (real time)"),
)


def coverage_check(status: str, channel_weighted_rms: Mapping[str, float]) -> dict[str, Any]:
    """The measured coverage of the interval and whether this fit is one it was measured for.

    The coverage was measured on step tests whose model fits down to the noise (weighted residual RMS
    about 1 per channel). A fit far from that, or an unidentifiable one, is outside that regime.

    Parameters
    ----------
    status : str
        The fit's status.
    channel_weighted_rms : dict
        Weighted residual RMS per channel.

    Returns
    -------
    dict
        ``level`` (0.95), ``measured`` (:data:`COVERAGE`), ``applies`` (bool) and ``note``.
    """
    worst = max(channel_weighted_rms.values()) if channel_weighted_rms else math.inf
    applies = status == "identified" and worst <= 1.5
    why = ("the residuals are at the noise level (weighted RMS <= 1.5), as in the runs the coverage was measured on"
           if applies else
           f"not this fit: {status}, weighted residual RMS {worst:.3g} (the coverage holds for fits down to the noise)")
    return dict(level=0.95, measured=COVERAGE, applies=applies, note=why)


def _misfit_cause(r: np.ndarray, chans: Sequence[str], chan_w: Mapping[str, float]) -> str:
    """A likely cause of a misfit, from the residuals' shape."""
    worst = max(chan_w, key=chan_w.get)
    rho = _lag1(np.split(r, len(chans))[list(chans).index(worst)])
    if rho > 0.9:
        return (f"the residuals are slow ({worst}, lag-1 autocorrelation {rho:.2f}), a systematic mismatch "
                "between the replay and the rig: a parameter held fixed is off, the actuator or sensor model "
                "differs from the rig's (servo, tracker timing, tare), or the model misses something")
    return (f"the residuals are fast (lag-1 autocorrelation {rho:.2f}): the noise of {worst} is larger than its "
            "estimate from the signal (a held or filtered channel, or outliers)")
