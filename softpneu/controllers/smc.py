"""The sliding-mode law of Fig. 5 (after [2]), per axis."""

from __future__ import annotations

import math

from .. import layout as L
from ..jit import kernel
from ..laws import Law
from ..pneumatics import clip_flow
from . import gains as G

KE, KI, MU, BETA0 = range(4)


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
def _axis(x, xd, xs, integ, g, par):
    e = xs - x
    # Reading note 6: the printed S = x' - K_e e - K_i int e gives the switching term
    # the wrong sign; S = K_e e + K_i int e - x' makes it oppose the error.
    S = g[KE] * e + g[KI] * integ - xd
    k = par[L.K]
    uc = (-k * xs - g[KE] * xd + g[KI] * e
          + math.tanh(S / g[MU]) * (par[L.D0] * abs(xd) + k * abs(e) + g[BETA0]))
    return clip_flow(uc, par), S


@kernel
def step(y, sp, g, par, cs, dt, u, est):
    """``u = -k x* - K_e x' + K_i (x* - x) + tanh(S/mu) (D0 |x'| + k |x* - x| + beta0)``.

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
    u[0], est[0] = _axis(y[L.Y_THETA], y[L.Y_THETA_DOT], sp[L.SP_THETA], cs[0], g, par)
    cs[0] += (sp[L.SP_THETA] - y[L.Y_THETA]) * dt
    if par[L.SPATIAL] > 0.5:
        u[1], est[1] = _axis(y[L.Y_GAMMA], y[L.Y_GAMMA_DOT], sp[L.SP_GAMMA], cs[1], g, par)
        cs[1] += (sp[L.SP_GAMMA] - y[L.Y_GAMMA]) * dt
    else:
        u[1] = 0.0


_GAINS = (
    G.g("Ke", 5.0, "error gain of the sliding variable", hi=1e6, lo_open=False),
    G.g("Ki", 30.0, "integral gain of the sliding variable", hi=1e6, lo_open=False),
    G.g("mu", 10.0, "boundary-layer width of tanh(S/mu)", hi=1e6),
    G.g("beta0", 5.0, "constant switching gain", hi=1e6, lo_open=False),
)
LAW = Law("smc", plants=("planar",), equation="Fig. 5", init=init, step=step, state=1,
          doc="sliding-mode law of Fig. 5 with tanh switching", gains=_GAINS, estimates=("S_theta",))
LAW_SPATIAL = Law("smc", plants=("spatial",), equation="Fig. 5", init=init, step=step, state=2,
                  doc="sliding-mode law of Fig. 5 with tanh switching, per axis", gains=_GAINS,
                  estimates=("S_theta", "S_gamma"))
