"""The pressure-regulator law of Fig. 9 (from [12]): its command is a pressure."""

from __future__ import annotations

from .. import layout as L
from ..jit import kernel
from ..laws import Law
from ..model import h_of_theta
from ..observers import disturbance_target, disturbance_update
from . import gains as G

KP, KM, KV, ALPHA = range(4)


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


@kernel
def step(y, sp, g, par, cs, dt, u, est):
    """``u = k/n theta + k_p (theta* - theta) - k_v/k_m theta' + G^dagger delta0_hat``.

    ``u`` is the torque per bending joint; the regulator is asked for the absolute
    pressure ``Patm + u / (A r h(theta))`` that produces it, within ``[Patm, P0]``.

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
    n = par[L.N]
    A = par[L.AREA]
    r = par[L.RAD]
    Patm = par[L.PATM]
    th = y[L.Y_THETA]
    thd = y[L.Y_THETA_DOT]
    tq = par[L.K] / n * th + g[KP] * (sp[L.SP_THETA] - th) - g[KV] / g[KM] * thd + cs[0]
    Pc = Patm + tq / (A * r * h_of_theta(th, A, r, par[L.V0]))
    Pc = min(max(Pc, Patm), par[L.PSUP])
    u[0] = Pc
    u[1] = Patm
    est[0] = cs[0]
    est[1] = Pc
    cs[0] = disturbance_update(cs[0], disturbance_target(th, thd, y[L.Y_P1] - Patm, par), g[ALPHA], dt)


LAW = Law(
    "regulator", plants=("planar",), equation="Fig. 9", init=init, step=step, state=1, command="pressure",
    doc="law of [12] for a digital pressure regulator (Fig. 9); its command is a pressure",
    gains=(G.g("kp", 0.3, "proportional gain", hi=100), G.g("km", 20.0, "inertia scaling", hi=1e3),
           G.g("kv", 1.0, "velocity gain (k_v/k_m theta')", hi=1e4, lo_open=False),
           G.g("alpha", 10.0, "rate of the disturbance observer (17)")),
    estimates=("delta0_hat", "P_cmd"))
