"""An LQR with integral action on the measured theta, theta' and P (not a law of the paper).

``u = u_i + K_theta (theta* - theta) - K_d theta' - K_P (P - Patm)``, ``u_i = K_I int (theta* - theta) dt``:
the state feedback of an LQR designed on the planar plant linearised at a setpoint and reduced to
``(theta, theta', P)`` (design.py), the integrator absorbing the equilibrium's flow and pressure
(the exhaust outflow), so that no model term appears in the law. The integrator stops while the
command is clipped (conditional integration: no wind-up at the valve's limits).

Load it with ``--law-file examples/04_own_law/lqi.py`` (docs/laws.md).
"""

from numba import njit

from softpneu import layout as L
from softpneu.laws import Gain, Law

KTH, KD, KP, KI = range(4)


@njit
def init(y, g, par, cs):
    cs[0] = 0.0  # u_i, the integrator's part of the command


@njit
def step(y, sp, g, par, cs, dt, u, est):
    e = sp[L.SP_THETA] - y[L.Y_THETA]
    v = cs[0] + g[KTH] * e - g[KD] * y[L.Y_THETA_DOT] - g[KP] * (y[L.Y_P1] - par[L.PATM])
    lo, hi = par[L.UMIN], par[L.UMAX]
    uc = min(max(v, lo), hi)
    if uc == v or (uc == hi and e < 0.0) or (uc == lo and e > 0.0):
        cs[0] += g[KI] * e * dt
    u[0] = uc
    u[1] = 0.0
    est[0] = cs[0]


# the defaults: design.py's LQR gains for the twin (prototype) at theta* = 0.15 rad
LAW = Law(
    "lqi", plants=("planar",), state=1, command="flow", init=init, step=step, equation="-",
    doc="LQR with integral action on theta, theta', P (examples/04_own_law)",
    gains=(Gain("K_theta", 2.97e-5, lo=-1.0, hi=1.0, doc="feedback of the angle error (per rad)"),
           Gain("K_d", 9.54e-9, lo=-1.0, hi=1.0, doc="feedback of the angular rate (per rad/s)"),
           Gain("K_P", 1.40e-4, lo=-1.0, hi=1.0, doc="feedback of the gauge pressure (per bar)"),
           Gain("K_I", 2.0e-3, lo=0.0, hi=1.0, doc="integral gain (per rad s)")),
    estimates=("u_integral",))
