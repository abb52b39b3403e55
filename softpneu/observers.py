"""Adaptive observers: (17) for the constant disturbance, (22) for the exhaust outflow.

Both run in discrete time at the control rate, as they would on hardware. (49) is
not a separate state: law (63) imposes it on ``eta = P2 / (P1 + P2)`` directly.
"""

from __future__ import annotations

import math

from . import layout as L
from .jit import kernel
from .model import h_of_theta

__all__ = ["disturbance_target", "disturbance_update", "outflow_beta", "outflow_update"]


@kernel
def disturbance_target(theta: float, thetad: float, gauge: float, par) -> float:
    """The value (17) drives ``G^dagger delta0_hat`` towards.

    (17) reads ``d/dt delta0_hat = -alpha (grad Omega + D q' + delta0_hat - (P - Patm) A r h G)``.
    Only its mean over the n bending joints enters the control laws (``G^dagger delta0_hat``,
    reading note 2), and that mean needs ``theta, theta'`` and ``P`` only, with the joint
    rates taken equal, ``q_i' = theta'/n``, in the quadratic damping term.

    Parameters
    ----------
    theta : float
        Measured bending (rad).
    thetad : float
        Its rate theta' (rad/s).
    gauge : float
        Chamber gauge pressure ``P - Patm``.
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).

    Returns
    -------
    float
        The target of the mean estimate.
    """
    n = par[L.N]
    A = par[L.AREA]
    r = par[L.RAD]
    h = h_of_theta(theta, A, r, par[L.V0])
    qd = thetad / n
    return gauge * A * r * h - par[L.K] * theta / n - par[L.D0] * qd - par[L.D1] * qd * qd * qd


@kernel
def disturbance_update(mean_hat: float, target: float, alpha: float, dt: float) -> float:
    """One control period of (17) in mean form: the exact step of the first-order filter.

    Parameters
    ----------
    mean_hat : float
        The mean estimate ``G^dagger delta0_hat`` now.
    target : float
        Its target (:func:`disturbance_target`).
    alpha : float
        The observer's rate alpha (1/s).
    dt : float
        Control period (s).

    Returns
    -------
    float
        The estimate one period later.
    """
    return mean_hat + (1.0 - math.exp(-alpha * dt)) * (target - mean_hat)


@kernel
def outflow_beta(P: float, theta: float, alpha_p: float, par) -> float:
    """``beta'(P, theta) = -alpha'/(R_s T) (A r theta + V0) P`` of (22).

    Parameters
    ----------
    P : float
        Absolute chamber pressure.
    theta : float
        Bending (rad).
    alpha_p : float
        The outflow observer's rate alpha' (1/s).
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).

    Returns
    -------
    float
        ``beta'``.
    """
    V = par[L.V0] + par[L.AREA] * par[L.RAD] * theta
    return -alpha_p / par[L.RST] * V * P


@kernel
def outflow_update(d_hat: float, u_applied: float, d_tilde: float, alpha_p: float, dt: float) -> float:
    """One control period of ``d/dt delta_hat = alpha' (u - delta_tilde)`` (22, reading note 1).

    ``u_applied`` is the flow the valve delivers (the clipped command): with the
    command held over the period and a constant outflow, the error
    ``z' = delta_tilde - delta'`` then shrinks by exactly ``(1 - alpha' dt)`` per period,
    the discrete form of Lemma 2's ``exp(-alpha' t)``.

    Parameters
    ----------
    d_hat : float
        The estimate ``delta_hat`` now.
    u_applied : float
        The flow the valve delivered over the period.
    d_tilde : float
        The outflow estimate ``delta_tilde = delta_hat + beta'``.
    alpha_p : float
        The observer's rate alpha' (1/s).
    dt : float
        Control period (s).

    Returns
    -------
    float
        ``delta_hat`` one period later.
    """
    return d_hat + dt * alpha_p * (u_applied - d_tilde)
