"""The closed-loop tick, once: measure, step the law, limit and actuate, integrate the plant.

Every closed loop of the package runs this compiled tick: :func:`softpneu.simulate.simulate`
and :class:`~softpneu.simulate.Stepper` (through :func:`run_chunk`), the batch kernels of
:mod:`softpneu.batch` (one :func:`run_chunk` per run) and the linearisation of
:mod:`softpneu.stability` (one tick as the map ``X -> F(X)``). What differs between them is
the recording, the batching and the differentiating around it.
"""

from __future__ import annotations

import math

from numba import njit

from . import _layout as L
from .controllers._dispatch import ctrl_step
from .plant import actuate, advance, measure

__all__ = ["tick", "run_chunk", "record"]


@njit(cache=True, error_model="numpy")
def tick(k, dt, x, uin, servo, cs, y, sp, u, est, uoff, hold, cid, native, g, par, nsub, method, sc):
    """Control tick ``k`` (at ``t = k dt``): the plant state ``x`` is advanced in place by ``dt``.

    ``y``, ``u``, ``uin`` and ``est`` are left holding this tick's measurement, command,
    actuator input and the law's estimates (what a recording of the tick keeps).
    ``hold``: a pause; the law is not stepped (its state ``cs`` frozen) and the command is
    zero flow (valves closed; on the regulator, atmospheric pressure: the chambers vent).
    ``uoff`` (2) is added to the law's command before the actuator (a residual policy).
    """
    t = k * dt
    measure(t, x, uin, par, y)
    if hold:
        off = par[L.PATM] if par[L.ACT] > 1.5 else 0.0
        u[0] = off
        u[1] = off
    else:
        ctrl_step(cid, y, sp, g, par, cs, dt, u, est)
        # skipped when zero so that a plain run stays bit for bit the same (-0.0 + 0.0 is +0.0)
        if uoff[0] != 0.0:
            u[0] += uoff[0]
        if uoff[1] != 0.0:
            u[1] += uoff[1]
    actuate(u, x, servo, par, dt, uin, native)
    advance(t, x, uin, par, dt / nsub, nsub, sc, method)


@njit(cache=True, error_model="numpy")
def record(out, row, y, sp, u, uin, est, nest, eout):
    """One sample row: ``BASE_CHANNELS`` then ``EXTRA_CHANNELS`` in ``out``, estimates in ``eout``."""
    out[row, 0] = y[L.Y_T]
    out[row, 1] = y[L.Y_THETA]
    out[row, 2] = y[L.Y_GAMMA]
    out[row, 3] = sp[0]
    out[row, 4] = sp[1]
    out[row, 5] = y[L.Y_P1]
    out[row, 6] = y[L.Y_P2]
    out[row, 7] = u[0]
    out[row, 8] = u[1]
    out[row, 9] = y[L.Y_THETA_DOT]
    out[row, 10] = y[L.Y_GAMMA_DOT]
    out[row, 11] = uin[0]
    out[row, 12] = uin[1]
    for i in range(nest):
        eout[row, i] = est[i]


@njit(cache=True, error_model="numpy")
def run_chunk(k0, n, x, uin, servo, cs, y, sp, u, est, uoff, hold, cid, native, g, par, dt, nsub, method, sc,
              thref, garef, useref, out, eout, nest, dec):
    """Ticks ``k0 .. k0 + n - 1``, recording every ``dec``-th (row ``i // dec`` of ``out``, ``eout``).

    With ``useref`` the setpoint of tick ``k0 + i`` is ``(thref[i], garef[i])`` (left in ``sp``),
    else ``sp`` is held. Returns ``(ticks done, 0 ok | 1 non-finite state)``; a tick that leaves
    the state non-finite ends the chunk (it is recorded if it falls on the decimation).
    """
    nx = x.shape[0]
    for i in range(n):
        if useref:
            sp[0] = thref[i]
            sp[1] = garef[i]
        tick(k0 + i, dt, x, uin, servo, cs, y, sp, u, est, uoff, hold, cid, native, g, par, nsub, method, sc)
        if i % dec == 0:
            record(out, i // dec, y, sp, u, uin, est, nest, eout)
        for j in range(nx):
            if not math.isfinite(x[j]):
                return i + 1, 1
    return n, 0
