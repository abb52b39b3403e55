"""The linearised discrete closed loop as a python-control ``StateSpace`` (optional extra ``control``).

:func:`linearize` hands the loop that ``softpneu check`` linearises (:func:`softpneu.stability.linearise`:
plant integrated over one control period with the command held, observers and law stepped at the
rate, the same compiled kernels as :func:`softpneu.simulate.simulate`) to python-control::

    X[k+1] = A X[k] + B r[k],   Y[k] = C X[k] + D r[k]

in deviations from the equilibrium of the setpoint. ``A`` is ``check``'s Jacobian itself (same
states, same eigenvalues); ``B``, ``C`` and ``D`` come from central differences of the same map.
Inputs ``r = (theta_ref, gamma_ref, f0)``: the setpoint and the tip force of Section 5.1 (a
disturbance the law does not know: no law reads ``f0`` from the parameters). Outputs ``theta,
gamma, P1, P2, u1, u2``, the channels of a run's CSV, at the tick they are recorded: the
measurement before the plant advances, the command the law computes from it (so ``u`` has a
direct feedthrough from the setpoint).

:func:`loop_at_command` breaks the loop at the command of one chamber (the classical place for
gain and phase margins): the plant and the law's own states run on, the chamber's valve gets an
external command ``v``, and the output is the law's command. With the negative-feedback
convention of python-control the loop transfer is ``L = -(law command)/v``; closing it gives back
the poles of :func:`linearize`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import layout as L
from .controllers import Controller
from .entry import law_and_model
from .errors import InputError
from .params import Params
from .plant import actuate
from .simulate import prepare
from .stability import LocalAnalysis, StabilityError, _Loop, linearise

__all__ = ["INPUTS", "OUTPUTS", "LinearLoop", "linear_loop", "linearize", "loop_at_command", "margins",
           "bode_figure"]

#: Inputs of the closed loop (the setpoint and the tip force).
INPUTS = ("theta_ref", "gamma_ref", "f0")
#: Outputs of the closed loop: the channel names of a run's CSV.
OUTPUTS = ("theta", "gamma", "P1", "P2", "u1", "u2")

#: Finite-difference steps of the inputs (rad, rad, force units) relative to ``max(1, |value|)``.
_REL_STEP = 1e-6


def _control() -> Any:
    try:
        import control
    except ImportError:  # the optional extra
        raise ImportError("softpneu.linear needs python-control: pip install 'softpneu[control]'") from None
    return control


@dataclass
class LinearLoop:
    """The discrete closed loop at an equilibrium, as plain matrices (``dt = 1/rate``).

    ``states`` are the components ``softpneu check`` keeps (``analysis.labels``); ``x0``, ``r0``, ``y0``
    the equilibrium's state, inputs and outputs; ``analysis`` the :class:`~softpneu.stability.LocalAnalysis`.
    ``loop``/``X`` keep the nonlinear map and its full fixed point for :func:`loop_at_command`.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    states: tuple[str, ...]
    x0: np.ndarray
    r0: np.ndarray
    y0: np.ndarray
    analysis: LocalAnalysis
    loop: _Loop
    X: np.ndarray
    keep: np.ndarray


def _setpoint(setpoint: Any) -> tuple[float, float]:
    if isinstance(setpoint, (int, float, np.floating, np.integer)) and not isinstance(setpoint, bool):
        sp = (float(setpoint), 0.0)
    else:
        try:
            th, ga = setpoint
            sp = (float(th), float(ga))
        except (TypeError, ValueError):
            raise InputError("setpoint", f"must be theta* or (theta*, gamma*), got {setpoint!r}") from None
    if not all(math.isfinite(v) for v in sp):
        raise InputError("setpoint", f"must be finite, got {setpoint!r}")
    return sp


def linear_loop(controller: str | Controller = "idapbc", plant: str | None = None, setpoint: Any = 0.5,
                rate: float = 1000.0, gains: Mapping[str, float] | None = None, params: Params | str | None = None, *,
                integrator: str = "ros2") -> LinearLoop:
    """The matrices of :func:`linearize` (no python-control needed).

    Parameters
    ----------
    controller, plant, gains
        The law: its name (on ``plant``, default planar, with ``gains``; missing ones take the paper's
        values) or a :class:`~softpneu.controllers.Controller` (:func:`softpneu.entry.law_and_model`).
    setpoint : float or (theta*, gamma*)
        The equilibrium to linearise at (a number is ``theta*`` with ``gamma* = 0``).
    rate : float
        Control rate in Hz; the model's period is ``1/rate``.
    params : Params or str, optional
        The model or a preset's name (default ``paper-sim``, as ``softpneu check``).
    integrator : {"ros2", "rk4"}
        The plant's integrator over one control period (as for :func:`softpneu.simulate.simulate`).

    Returns
    -------
    LinearLoop
    """
    ctrl, params = law_and_model(controller, params, plant=plant, gains=gains)
    plant = ctrl.spec.plant
    sp = _setpoint(setpoint)
    la = linearise(ctrl, params, sp, rate=rate, integrator=integrator)
    # the same map as linearise's (its parameters prepared the same way), to differentiate in r
    p = prepare(ctrl, params, plant)
    if p.sigma_amp != 0.0:
        p = p.replace(sigma_amp=0.0)
    loop = _Loop(ctrl, p, plant, sp, rate, integrator, None)
    X = loop.rest()
    index = {name: i for i, name in enumerate(loop.labels)}
    keep = np.array([index[name] for name in la.labels])
    for name, v in la.fixed_point.items():
        X[index[name]] = v
    Fx = loop.F(X)  # components check leaves out: their image (a held input), or as they rest
    for name in la.excluded:
        X[index[name]] = Fx[index[name]]
    r0 = np.array([sp[0], sp[1], p.f0])
    steps = _REL_STEP * np.maximum(1.0, np.abs(r0))

    def step(X: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        par = loop.par_lin.copy()
        par[L.F0] = r[2]
        loop.sp = np.array(r[:2])
        x, cs, uin = X[:loop.nx].copy(), X[loop.nx:loop.nx + L.NCS].copy(), X[loop.nx + L.NCS:].copy()
        loop.command(x.copy(), cs.copy(), uin.copy(), par)
        y = loop.y
        out = np.array([y[L.Y_THETA], y[L.Y_GAMMA], y[L.Y_P1], y[L.Y_P2], loop.u[0], loop.u[1]])
        Xn = loop.F(X, par)
        return Xn, out

    with np.errstate(all="ignore"):
        Xn0, y0 = step(X, r0)
        B = np.empty((keep.size, len(INPUTS)))
        D = np.empty((len(OUTPUTS), len(INPUTS)))
        for j in range(len(INPUTS)):
            rp, rm = r0.copy(), r0.copy()
            rp[j] += steps[j]
            rm[j] -= steps[j]
            (Fp, yp), (Fm, ym) = step(X, rp), step(X, rm)
            B[:, j] = (Fp[keep] - Fm[keep]) / (rp[j] - rm[j])
            D[:, j] = (yp - ym) / (rp[j] - rm[j])
        C = np.empty((len(OUTPUTS), keep.size))
        hs = 1e-5 * loop.scale(X)  # linearise's steps (rel_step 1e-5, per-component floors)
        for c, i in enumerate(keep):
            Xp, Xm = X.copy(), X.copy()
            Xp[i] += hs[i]
            Xm[i] -= hs[i]
            C[:, c] = (step(Xp, r0)[1] - step(Xm, r0)[1]) / (Xp[i] - Xm[i])
    loop.sp = np.array(sp)
    if not (np.all(np.isfinite(B)) and np.all(np.isfinite(C)) and np.all(np.isfinite(D))):
        raise StabilityError("equilibrium", "the loop's input or output derivatives are not finite")
    return LinearLoop(A=la.jacobian.copy(), B=B, C=C, D=D, dt=1.0 / float(rate), states=tuple(la.labels),
                      x0=X[keep].copy(), r0=r0, y0=y0, analysis=la, loop=loop, X=X, keep=keep)


def linearize(controller: str | Controller = "idapbc", plant: str | None = None, setpoint: Any = 0.5,
              rate: float = 1000.0, gains: Mapping[str, float] | None = None, params: Params | str | None = None, *,
              integrator: str = "ros2") -> Any:
    """The discrete closed loop of ``softpneu check`` as a ``control.StateSpace``.

    Parameters
    ----------
    controller : str or Controller
        ``idapbc`` (law (16), or (63) on the spatial plant), ``backstepping``, ``pid``, ``smc``, ``regulator``;
        or a :class:`~softpneu.controllers.Controller` (its plant and gains with it).
    plant : {"planar", "spatial"}, optional
        The plant of a law given by name: one chamber (4) or two (48); default planar.
    setpoint : float or (theta*, gamma*)
        The equilibrium (a number is ``theta*``).
    rate : float
        Control rate in Hz; the system's ``dt`` is ``1/rate``.
    gains : mapping, optional
        Gains; missing ones take the paper's values (or a Controller's own).
    params : Params or str, optional
        The model or a preset's name (default ``paper-sim``).
    integrator : {"ros2", "rk4"}
        The plant's integrator over one control period (as for :func:`softpneu.simulate.simulate`).

    Returns
    -------
    control.StateSpace
        Inputs ``theta_ref, gamma_ref, f0``; outputs ``theta, gamma, P1, P2, u1, u2``; states the
        components ``check`` keeps; all in deviations from the equilibrium. Its poles are
        ``check``'s eigenvalues.
    """
    ctrl, params = law_and_model(controller, params, plant=plant, gains=gains)
    control = _control()
    lin = linear_loop(ctrl, None, setpoint, rate, None, params, integrator=integrator)
    return control.ss(lin.A, lin.B, lin.C, lin.D, lin.dt, inputs=list(INPUTS), outputs=list(OUTPUTS),
                      states=[_state_name(s) for s in lin.states], name=f"{ctrl.name}-{ctrl.spec.plant}")


def _state_name(label: str) -> str:
    return label.replace("[", "_").replace("]", "")  # python-control wants identifiers-ish names


def loop_at_command(controller: str | Controller = "idapbc", plant: str | None = None, setpoint: Any = 0.5,
                    rate: float = 1000.0, gains: Mapping[str, float] | None = None,
                    params: Params | str | None = None, *,
                    channel: str = "u1", integrator: str = "ros2") -> Any:
    """The loop broken at the command of one chamber: the loop transfer ``L`` for margins.

    The valve of ``channel`` gets an external command ``v`` (the other chamber, on the spatial
    plant, stays in its loop); the output is what the law commands. ``L = -(law's u)/v`` so that
    ``control.feedback(L, 1)`` (negative feedback) is the closed loop again, and
    ``control.stability_margins(L)`` the gain and phase margins at the command.

    Parameters
    ----------
    controller, plant, setpoint, rate, gains, params, integrator
        As for :func:`linearize`.
    channel : {"u1", "u2"}
        The chamber whose command is broken (``u2`` on the spatial plant only).

    Returns
    -------
    control.StateSpace
        SISO, input ``v_<channel>``, output ``L_<channel>``, ``dt = 1/rate``.
    """
    ctrl, params = law_and_model(controller, params, plant=plant, gains=gains)
    plant = ctrl.spec.plant
    control = _control()
    lin = linear_loop(ctrl, None, setpoint, rate, None, params, integrator=integrator)
    loop, X, keep = lin.loop, lin.X, lin.keep
    chans = ("u1", "u2")[: loop.nch]
    if channel not in chans:
        raise InputError("channel", f"must be one of {', '.join(chans)} on the {plant} plant, got {channel!r}")
    ch = chans.index(channel)
    par = loop.par_lin

    def broken(X: np.ndarray, v: float) -> tuple[np.ndarray, float]:
        x, cs, uin = X[:loop.nx].copy(), X[loop.nx:loop.nx + L.NCS].copy(), X[loop.nx + L.NCS:].copy()
        u = loop.command(x, cs, uin, par).copy()
        law = float(u[ch])
        u[ch] = v
        actuate(u, x, np.zeros(2), par, loop.dt, uin)
        loop.kern.advance(0.0, x, uin, par, loop.dt / loop.nsub, loop.nsub, loop.sc, loop.method)
        return np.concatenate([x, cs, uin]), law

    with np.errstate(all="ignore"):
        v0 = broken(X, 0.0)[1]
        hs = 1e-5 * loop.scale(X)
        A = np.empty((keep.size, keep.size))
        C = np.empty((1, keep.size))
        for c, i in enumerate(keep):
            Xp, Xm = X.copy(), X.copy()
            Xp[i] += hs[i]
            Xm[i] -= hs[i]
            (Fp, lp), (Fm, lm) = broken(Xp, v0), broken(Xm, v0)
            A[:, c] = (Fp[keep] - Fm[keep]) / (Xp[i] - Xm[i])
            C[0, c] = (lp - lm) / (Xp[i] - Xm[i])
        hv = 1e-5 * max(abs(v0), 1e-6)
        B = ((broken(X, v0 + hv)[0][keep] - broken(X, v0 - hv)[0][keep]) / (2 * hv)).reshape(-1, 1)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B)) and np.all(np.isfinite(C))):
        raise StabilityError("equilibrium", "the broken loop's derivatives are not finite")
    return control.ss(A, B, -C, np.zeros((1, 1)), lin.dt, inputs=[f"v_{channel}"], outputs=[f"L_{channel}"],
                      states=[_state_name(s) for s in lin.states], name=f"L_{channel}")


def margins(controller: str = "idapbc", plant: str = "planar", setpoint: Any = 0.5, rate: float = 1000.0,
            gains: Mapping[str, float] | None = None, params: Params | None = None,
            points: int = 20000) -> dict[str, dict[str, float]]:
    """Gain and phase margins at the command of each chamber (``control.stability_margins``).

    The loop transfer has the poles of the pressure's and the observers' integrators at ``z = 1``
    and the nearly massless fast modes of the short links far out: python-control's polynomial
    method is ill-conditioned on it and its default frequency grid misses crossings, so the
    margins are taken on the frequency response (``control.frd``) over ``points`` frequencies,
    log-spaced from 1 mHz to just below the Nyquist frequency.

    Parameters
    ----------
    controller, plant, setpoint, rate, gains, params
        As for :func:`linearize` (integrator ``ros2``).
    points : int
        Number of frequencies of the response the margins are read from.

    Returns
    -------
    dict
        ``{"u1": {gain_margin, gain_margin_db, phase_margin_deg, gain_crossover_hz,
        phase_crossover_hz}, ...}``; a margin without its crossover is ``inf`` (crossover ``nan``).
    """
    control = _control()
    out: dict[str, dict[str, float]] = {}
    nch = 2 if plant == "spatial" else 1
    w = 2 * math.pi * np.logspace(-3, math.log10(0.499 * rate), int(points))
    for channel in ("u1", "u2")[:nch]:
        Lc = loop_at_command(controller, plant, setpoint, rate, gains, params, channel=channel)
        gm, pm, _sm, wpc, wgc, _wms = control.stability_margins(control.frd(Lc, w))
        gm, pm = float(gm), float(pm)
        out[channel] = dict(
            gain_margin=gm, gain_margin_db=20 * math.log10(gm) if 0 < gm < math.inf else math.inf,
            phase_margin_deg=pm, gain_crossover_hz=float(wgc) / (2 * math.pi),
            phase_crossover_hz=float(wpc) / (2 * math.pi))
    return out


def bode_figure(controller: str = "idapbc", plant: str = "planar", setpoint: Any = 0.5, rate: float = 1000.0,
                gains: Mapping[str, float] | None = None, params: Params | None = None) -> Any:
    """Bode plot of ``theta* -> theta`` and ``f0 -> theta`` (``control.bode_plot``); a matplotlib Figure.

    Frequencies from 0.01 Hz to the Nyquist frequency ``rate/2``.

    Parameters
    ----------
    controller, plant, setpoint, rate, gains, params
        As for :func:`linearize` (integrator ``ros2``).

    Returns
    -------
    matplotlib.figure.Figure
        Magnitude (dB) and phase (deg) over frequency (Hz) of both transfers.
    """
    control = _control()
    sys = linearize(controller, plant, setpoint, rate, gains, params)
    w = 2 * math.pi * np.logspace(-2, math.log10(0.5 * rate), 400)
    ref = sys[OUTPUTS.index("theta"), INPUTS.index("theta_ref")]
    dist = sys[OUTPUTS.index("theta"), INPUTS.index("f0")]
    ref.name, dist.name = "theta*->theta", "f0->theta"
    cplt = control.bode_plot([ref, dist], w, Hz=True, dB=True, deg=True,
                             title=f"{controller} ({plant}), theta* = {_setpoint(setpoint)[0]:g} rad, "
                                   f"{rate:g} Hz")
    return cplt.figure
