"""IDA-PBC law (63) for the spatial plant (48), with (17), (22) per chamber and (49)."""

from __future__ import annotations

from .. import layout as L
from ..jit import kernel
from ..laws import Law
from ..model import h_of_theta
from ..observers import disturbance_target, disturbance_update, outflow_beta, outflow_update
from ..pneumatics import clip_flow
from . import gains as G

KP, KM, KI, KII, ALPHA, ALPHA_P = range(6)  # KII is k_I of (49)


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
    cs[1] = -outflow_beta(y[L.Y_P1], y[L.Y_THETA], g[ALPHA_P], par)
    cs[2] = -outflow_beta(y[L.Y_P2], y[L.Y_THETA], g[ALPHA_P], par)
    cs[3] = y[L.Y_P2] / (y[L.Y_P1] + y[L.Y_P2])  # eta_hat of (49), logged


@kernel
def step(y, sp, g, par, cs, dt, u, est):
    """Law (63), re-derived from (57)-(61) (reading note 5).

    The commands make the closed-loop pressure rates those of (59),
    ``P1' = -Gamma theta' + X - k_i varsigma`` and ``P2' = -X - k_i varsigma``, where
    ``X = Delta theta'/k_m`` solves (61) so that ``eta = P2/(P1 + P2)`` evolves as the
    observer (49), ``eta' = k_I (gamma* - gamma)``::

        X = (-k_I (gamma* - gamma)(P1 + P2)^2 - k_i varsigma (P1 - P2) + Gamma theta' P2) / (P1 + P2)

    The printed (62) and ``u1`` of (63) carry the opposite sign on the ``Gamma theta'``
    term; the printed ``u2`` agrees with this form. Each ``u_j`` then inverts (3):
    ``u_j = delta_tilde_j + (V P_j' + P_j A r theta') / (R_s T)``.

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
    kp, km, ki, kI, alpha, alpha_p = g[KP], g[KM], g[KI], g[KII], g[ALPHA], g[ALPHA_P]
    n = par[L.N]
    k = par[L.K]
    A = par[L.AREA]
    r = par[L.RAD]
    RsT = par[L.RST]
    Patm = par[L.PATM]
    th = y[L.Y_THETA]
    thd = y[L.Y_THETA_DOT]
    ga = y[L.Y_GAMMA]
    P1 = y[L.Y_P1]
    P2 = y[L.Y_P2]
    V = par[L.V0] + A * r * th
    h = h_of_theta(th, A, r, par[L.V0])
    mean_hat = cs[0]
    dt1 = cs[1] + outflow_beta(P1, th, alpha_p, par)
    dt2 = cs[2] + outflow_beta(P2, th, alpha_p, par)
    gauge = P1 + P2 - 2.0 * Patm
    vs = -k * th / n - kp * (sp[L.SP_THETA] - th) - mean_hat + gauge * A * r * h  # (52)
    lam = gauge * A * A * r * r / V - k / n + kp
    Gam = (1.0 + km * lam) / (km * A * r * h)
    S = P1 + P2
    X = (-kI * (sp[L.SP_GAMMA] - ga) * S * S - ki * vs * (P1 - P2) + Gam * thd * P2) / S
    P1_rate = -Gam * thd + X - ki * vs
    P2_rate = -X - ki * vs
    u1 = clip_flow(dt1 + (V * P1_rate + P1 * A * r * thd) / RsT, par)
    u2 = clip_flow(dt2 + (V * P2_rate + P2 * A * r * thd) / RsT, par)
    u[0] = u1
    u[1] = u2
    est[0] = mean_hat
    est[1] = dt1
    est[2] = dt2
    est[3] = vs
    est[4] = cs[3]
    cs[0] = disturbance_update(mean_hat, disturbance_target(th, thd, gauge, par), alpha, dt)
    cs[1] = outflow_update(cs[1], u1, dt1, alpha_p, dt)
    cs[2] = outflow_update(cs[2], u2, dt2, alpha_p, dt)
    cs[3] += kI * (sp[L.SP_GAMMA] - ga) * dt


LAW = Law(
    "idapbc", plants=("spatial",), equation="(63)", init=init, step=step, state=4,
    doc="3D IDA-PBC law (63) with the observers (17), (22) per chamber and (49)",
    gains=(G.KP, G.KM, G.g("ki", 20.0, "rate of the pressure error varsigma (k_i = k_i')"),
           G.g("kI", 20.0, "rate of the bending-plane observer (49), k_I"), G.ALPHA, G.ALPHA_P),
    estimates=("delta0_hat", "delta_e1_hat", "delta_e2_hat", "varsigma", "eta_hat"))
