"""PID (44), on theta (planar) or per axis (spatial: u1 from theta, u2 from gamma)."""

from __future__ import annotations

from .. import layout as L
from ..jit import kernel
from ..laws import Law
from ..pneumatics import clip_flow
from . import gains as G

KP, KD, KI = range(3)


@kernel
def init(y, g, par, cs):
    """Set the law's state slots from the first measurement, before its first step.

    Parameters
    ----------
    y : ndarray
        The measurement of this tick (``softpneu.layout`` ``Y_*`` slots: ``t, theta, gamma, theta', gamma', P1,
        P2, P3``, pressures absolute).
    g : ndarray
        The law's gains, in its spec's order (its ``Law``'s ``gains``).
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).
    cs : ndarray
        Out: the law's state slots, set from the first measurement (zeroed before).
    """
    cs[0] = 0.0
    cs[1] = 0.0


@kernel
def _axis(e, xd, integ, g, par, dt):
    # as printed: no anti-windup (conditional integration was tried and left a
    # steady-state offset with the flow clipped at zero; docs/model.md)
    return clip_flow(g[KP] * e - g[KD] * xd + g[KI] * integ, par), integ + e * dt


@kernel
def step(y, sp, g, par, cs, dt, u, est):
    """``u'' = K_p (theta* - theta) - K_d theta' + K_i int (theta* - theta)`` (44), clipped.

    Parameters
    ----------
    y : ndarray
        The measurement of this tick (``softpneu.layout`` ``Y_*`` slots: ``t, theta, gamma, theta', gamma', P1,
        P2, P3``, pressures absolute).
    sp : ndarray (2,)
        The setpoint ``theta*, gamma*`` (rad).
    g : ndarray
        The law's gains, in its spec's order (its ``Law``'s ``gains``).
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).
    cs : ndarray
        The law's state slots (observer estimates, integrators), kept between ticks.
    dt : float
        Control period (s).
    u : ndarray (2,)
        Out: the command (flows, or the regulator's pressure; ``u[1]`` unused on the planar plant).
    est : ndarray
        Out: the law's estimate channels (its spec's ``estimates``), logged each tick.
    """
    est[0] = cs[0]
    u[0], cs[0] = _axis(sp[L.SP_THETA] - y[L.Y_THETA], y[L.Y_THETA_DOT], cs[0], g, par, dt)
    if par[L.SPATIAL] > 0.5:
        est[1] = cs[1]
        u[1], cs[1] = _axis(sp[L.SP_GAMMA] - y[L.Y_GAMMA], y[L.Y_GAMMA_DOT], cs[1], g, par, dt)
    else:
        u[1] = 0.0


_GAINS = (
    G.g("Kp", 50.0, "proportional gain of (44)", hi=1e6, lo_open=False),
    G.g("Kd", 10.0, "derivative gain of (44)", hi=1e6, lo_open=False),
    G.g("Ki", 10.0, "integral gain of (44)", hi=1e6, lo_open=False),
)
LAW = Law("pid", plants=("planar",), equation="(44)", init=init, step=step, state=1, doc="PID (44) on theta",
          gains=_GAINS, estimates=("integral_theta",))
LAW_SPATIAL = Law("pid", plants=("spatial",), equation="(44)", init=init, step=step, state=2,
                  doc="PID (44) on theta and, for u2, on gamma", gains=_GAINS,
                  estimates=("integral_theta", "integral_gamma"))
