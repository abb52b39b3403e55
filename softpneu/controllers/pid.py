"""PID (44), on theta (planar) or per axis (spatial: u1 from theta, u2 from gamma)."""

from __future__ import annotations

from numba import njit

from .. import layout as L
from ..pneumatics import clip_flow

KP, KD, KI = range(3)


@njit(cache=True, error_model="numpy")
def init(y, g, par, cs):
    cs[0] = 0.0
    cs[1] = 0.0


@njit(cache=True, error_model="numpy")
def _axis(e, xd, integ, g, par, dt):
    # as printed: no anti-windup (conditional integration was tried and left a
    # steady-state offset with the flow clipped at zero; docs/model.md)
    return clip_flow(g[KP] * e - g[KD] * xd + g[KI] * integ, par), integ + e * dt


@njit(cache=True, error_model="numpy")
def step(y, sp, g, par, cs, dt, u, est):
    """``u'' = K_p (theta* - theta) - K_d theta' + K_i int (theta* - theta)`` (44), clipped."""
    est[0] = cs[0]
    u[0], cs[0] = _axis(sp[L.SP_THETA] - y[L.Y_THETA], y[L.Y_THETA_DOT], cs[0], g, par, dt)
    if par[L.SPATIAL] > 0.5:
        est[1] = cs[1]
        u[1], cs[1] = _axis(sp[L.SP_GAMMA] - y[L.Y_GAMMA], y[L.Y_GAMMA_DOT], cs[1], g, par, dt)
    else:
        u[1] = 0.0
