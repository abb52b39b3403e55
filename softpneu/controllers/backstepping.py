"""Backstepping law (40) with the virtual pressure (34) and the observers (17), (22)."""

from __future__ import annotations

from .. import layout as L
from ..jit import kernel
from ..laws import Law
from ..model import h_of_theta
from ..observers import disturbance_target, disturbance_update, outflow_beta, outflow_update
from ..pneumatics import clip_flow
from . import gains as G
from . import idapbc

KP, KM, KI, ALPHA, ALPHA_P = range(5)
init = idapbc.init


@kernel
def step(y, sp, g, par, cs, dt, u, est):
    """Law (40), read as ``u' = delta_tilde + P A r theta'/(R_s T)
    + V/(R_s T) (dP*/dt - k_i (P - P*) - theta' A r h / k_m)``.

    ``P* = Patm + (k theta/n + k_p (theta* - theta) + G^dagger delta0_hat)/(A r h)`` is (34)
    with the mean ``G^dagger`` (reading note 2); ``dP*/dt`` uses the time derivative of
    the estimate from (17) (reading note 1), as the third line of (40) does.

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
    kp, km, ki, alpha, alpha_p = g[KP], g[KM], g[KI], g[ALPHA], g[ALPHA_P]
    n = par[L.N]
    k = par[L.K]
    A = par[L.AREA]
    r = par[L.RAD]
    RsT = par[L.RST]
    Patm = par[L.PATM]
    th = y[L.Y_THETA]
    thd = y[L.Y_THETA_DOT]
    P = y[L.Y_P1]
    V = par[L.V0] + A * r * th
    h = h_of_theta(th, A, r, par[L.V0])
    mean_hat = cs[0]
    d_tilde = cs[1] + outflow_beta(P, th, alpha_p, par)
    target = disturbance_target(th, thd, P - Patm, par)
    mean_rate = alpha * (target - mean_hat)  # d/dt G^dagger delta0_hat from (17)
    N = k * th / n + kp * (sp[L.SP_THETA] - th) + mean_hat
    Pstar = Patm + N / (A * r * h)  # (34)
    Pstar_rate = ((k / n - kp) * thd + mean_rate) / (A * r * h) - N * thd / (h * h * V)
    uc = d_tilde + P * A * r * thd / RsT + V / RsT * (Pstar_rate - ki * (P - Pstar) - thd * A * r * h / km)
    ua = clip_flow(uc, par)
    u[0] = ua
    u[1] = 0.0
    est[0] = mean_hat
    est[1] = d_tilde
    est[2] = Pstar
    cs[0] = disturbance_update(mean_hat, target, alpha, dt)
    cs[1] = outflow_update(cs[1], ua, d_tilde, alpha_p, dt)


LAW = Law(
    "backstepping", plants=("planar",), equation="(40)", init=init, step=step, state=2,
    doc="backstepping law (40) with the virtual pressure (34) and the observers (17), (22)",
    gains=(G.KP, G.KM, G.g("ki", 5.0, "rate of the pressure error P - P*"), G.ALPHA, G.ALPHA_P),
    estimates=("delta0_hat", "delta_e_hat", "P_star"))
