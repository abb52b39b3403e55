"""IDA-PBC law (16) for the planar plant, with the observers (17) and (22)."""

from __future__ import annotations

from .. import layout as L
from ..jit import kernel
from ..laws import Law
from ..model import h_of_theta
from ..observers import disturbance_target, disturbance_update, outflow_beta, outflow_update
from ..pneumatics import clip_flow
from . import gains as G

# gains: kp, km, ki, alpha, alpha_p
KP, KM, KI, ALPHA, ALPHA_P = range(5)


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
    cs[0] = 0.0  # G^dagger delta0_hat
    # delta_hat such that delta_tilde = delta_hat + beta' starts at zero
    cs[1] = -outflow_beta(y[L.Y_P1], y[L.Y_THETA], g[ALPHA_P], par)


@kernel
def step(y, sp, g, par, cs, dt, u, est):
    """Law (16).

    ``u = delta_tilde + P A r theta'/(R_s T) - k_i V/(R_s T) zeta
    - V/(R_s T) (1 + k_m lambda)/(k_m A r h) theta'`` with ``zeta`` of (7) and
    ``lambda = (P - Patm) A^2 r^2 / V - k/n + k_p`` (14).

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
    zeta = -k * th / n - kp * (sp[L.SP_THETA] - th) - mean_hat + (P - Patm) * A * r * h  # (7)
    lam = (P - Patm) * A * A * r * r / V - k / n + kp
    uc = (d_tilde + P * A * r * thd / RsT - ki * V / RsT * zeta
          - V / RsT * (1.0 + km * lam) / (km * A * r * h) * thd)
    ua = clip_flow(uc, par)
    u[0] = ua
    u[1] = 0.0
    est[0] = mean_hat
    est[1] = d_tilde
    est[2] = zeta
    cs[0] = disturbance_update(mean_hat, disturbance_target(th, thd, P - Patm, par), alpha, dt)
    cs[1] = outflow_update(cs[1], ua, d_tilde, alpha_p, dt)


LAW = Law(
    "idapbc", plants=("planar",), equation="(16)", init=init, step=step, state=2,
    doc="IDA-PBC law (16) with the adaptive observers (17) and (22)",
    gains=(G.KP, G.KM, G.g("ki", 30.0, "rate of the pressure error zeta (S33 = k_i/(A r h))"), G.ALPHA, G.ALPHA_P),
    estimates=("delta0_hat", "delta_e_hat", "zeta"))
