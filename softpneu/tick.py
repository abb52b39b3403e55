"""The closed-loop tick, once: measure, step the law, limit and actuate, integrate the plant.

The functions of ``__specialised__`` are templates: ``law_init``, ``law_step`` and ``advance``
are bound per law and plant shape by :func:`softpneu.specialise.kernels`, which compiles a copy
of them for each law and shape a process runs (there is no dispatch over the laws here).

Every closed loop of the package runs this compiled tick: :func:`softpneu.simulate.simulate`
and :class:`~softpneu.simulate.Stepper` (through :func:`run_chunk`), the batch kernels of
:mod:`softpneu.batch` (one :func:`run_chunk` per run) and the linearisation of
:mod:`softpneu.stability` (one tick as the map ``X -> F(X)``). What differs between them is
the recording, the batching and the differentiating around it.
"""

from __future__ import annotations

import math

from . import layout as L
from .jit import kernel
from .plant import actuate, advance, measure

__all__ = ["ctrl_init", "tick", "run_chunk", "record"]

#: The templates :mod:`softpneu.specialise` copies per law and shape.
__specialised__ = ("ctrl_init", "tick", "run_chunk")

#: Bound in each specialised copy to the law's kernels (:class:`softpneu.laws.Law` ``init``, ``step``).
law_init = law_step = None


@kernel
def ctrl_init(y, g, par, cs):
    """The law's state slots from the first measurement: all zeroed, then the law's ``init``.

    Parameters
    ----------
    y : ndarray
        The first measurement (``softpneu.layout`` ``Y_*`` slots).
    g : ndarray
        The law's gains.
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).
    cs : ndarray
        Out: the law's state slots.
    """
    for i in range(cs.shape[0]):
        cs[i] = 0.0
    law_init(y, g, par, cs)


@kernel
def tick(k, dt, x, uin, servo, cs, y, sp, u, est, uoff, hold, native, g, par, nsub, method, sc):
    """Control tick ``k`` (at ``t = k dt``): the plant state ``x`` is advanced in place by ``dt``.

    ``y``, ``u``, ``uin`` and ``est`` are left holding this tick's measurement, command,
    actuator input and the law's estimates (what a recording of the tick keeps).
    ``hold``: a pause; the law is not stepped (its state ``cs`` frozen) and the command is
    zero flow (valves closed; on the regulator, atmospheric pressure: the chambers vent).
    ``uoff`` (2) is added to the law's command before the actuator (a residual policy).

    Parameters
    ----------
    k : int
        The tick's index (its time is ``k dt``).
    dt : float
        Control period (s).
    x : ndarray
        Plant state, advanced in place.
    uin : ndarray (2,)
        The actuator input held over the period (in/out).
    servo : ndarray (2,)
        The servos' positions (state of the servo needle valve actuator, in/out).
    cs : ndarray
        The law's state slots (observer estimates, integrators), kept between ticks.
    y : ndarray
        Out: this tick's measurement (``softpneu.layout`` ``Y_*`` slots).
    sp : ndarray (2,)
        The setpoint ``theta*, gamma*`` (rad).
    u : ndarray (2,)
        Out: this tick's command.
    est : ndarray
        Out: the law's estimates.
    uoff : ndarray (2,)
        Added to the law's command before the actuator (a residual policy).
    hold : bool
        A pause: the law is not stepped and the valves are closed.
    native : bool
        The command is in the actuator's own unit (the ``openloop`` law; :func:`softpneu.plant.actuate`).
    g : ndarray
        The law's gains, in its spec's order (its ``Law``'s ``gains``).
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).
    nsub : int
        Integrator steps per period.
    method : int
        Integrator: 0 ROS2, 1 RK4 (:func:`softpneu.plant.advance`).
    sc : tuple
        Scratch arrays of :func:`softpneu.plant.make_scratch`.
    """
    t = k * dt
    measure(t, x, uin, par, y)
    if hold:
        off = par[L.PATM] if par[L.ACT] > 1.5 else 0.0
        u[0] = off
        u[1] = off
    else:
        law_step(y, sp, g, par, cs, dt, u, est)
        # skipped when zero so that a plain run stays bit for bit the same (-0.0 + 0.0 is +0.0)
        if uoff[0] != 0.0:
            u[0] += uoff[0]
        if uoff[1] != 0.0:
            u[1] += uoff[1]
    actuate(u, x, servo, par, dt, uin, native)
    advance(t, x, uin, par, dt / nsub, nsub, sc, method)


@kernel(inline="always")  # inlined: a compiled function of its own costs its compile (about half a second)
def record(out, xout, row, y, sp, u, uin, est, nest, eo, xo):
    """One sample row: ``BASE_CHANNELS`` and the estimates in ``out``, ``EXTRA_CHANNELS`` in ``xout``.

    The caller chooses the columns, so that the rows land where they are returned, with no
    copy afterwards (``out`` and ``xout`` may be the same array).

    Parameters
    ----------
    out : ndarray
        Rows with ``BASE_CHANNELS`` at columns ``0 ..`` and the estimates at ``eo ..`` (written).
    xout : ndarray
        Rows with ``EXTRA_CHANNELS`` at columns ``xo ..`` (written).
    row : int
        The row to write.
    y : ndarray
        The tick's measurement.
    sp : ndarray (2,)
        The tick's setpoint.
    u : ndarray (2,)
        The tick's command.
    uin : ndarray (2,)
        The tick's actuator input.
    est : ndarray
        The law's estimates.
    nest : int
        How many.
    eo, xo : int
        First column of the estimates in ``out`` and of the extra channels in ``xout``.
    """
    out[row, 0] = y[L.Y_T]
    out[row, 1] = y[L.Y_THETA]
    out[row, 2] = y[L.Y_GAMMA]
    out[row, 3] = sp[0]
    out[row, 4] = sp[1]
    out[row, 5] = y[L.Y_P1]
    out[row, 6] = y[L.Y_P2]
    out[row, 7] = u[0]
    out[row, 8] = u[1]
    for i in range(nest):
        out[row, eo + i] = est[i]
    xout[row, xo] = y[L.Y_THETA_DOT]
    xout[row, xo + 1] = y[L.Y_GAMMA_DOT]
    xout[row, xo + 2] = uin[0]
    xout[row, xo + 3] = uin[1]


# nogil: a session's loop runs in a thread of the server; without it two scripted sessions (and the store's
# writer, the HTTP loop) take turns on one core however many the server has
@kernel(nogil=True)
def run_chunk(k0, n, x, uin, servo, cs, y, sp, u, est, uoff, hold, native, g, par, dt, nsub, method, sc,
              thref, garef, useref, out, xout, nest, eo, xo, dec):
    """Ticks ``k0 .. k0 + n - 1``, recording every ``dec``-th (row ``i // dec`` of ``out``, ``xout``: :func:`record`).

    With ``useref`` the setpoint of tick ``k0 + i`` is ``(thref[i], garef[i])`` (left in ``sp``),
    else ``sp`` is held. Returns ``(ticks done, 0 ok | 1 non-finite state)``; a tick that leaves
    the state non-finite ends the chunk (it is recorded if it falls on the decimation).

    Parameters
    ----------
    k0 : int
        Index of the first tick.
    n : int
        Number of ticks.
    x : ndarray
        Plant state, advanced in place.
    uin : ndarray (2,)
        The actuator input held over the period (in/out).
    servo : ndarray (2,)
        The servos' positions (state of the servo needle valve actuator, in/out).
    cs : ndarray
        The law's state slots (observer estimates, integrators), kept between ticks.
    y : ndarray
        Out: this tick's measurement (``softpneu.layout`` ``Y_*`` slots).
    sp : ndarray (2,)
        The setpoint (held, or left at the last reference).
    u : ndarray (2,)
        Out: this tick's command.
    est : ndarray
        Out: the law's estimates.
    uoff : ndarray (2,)
        Added to the law's command before the actuator (a residual policy).
    hold : bool
        A pause: the law is not stepped and the valves are closed.
    native : bool
        The command is in the actuator's own unit (the ``openloop`` law; :func:`softpneu.plant.actuate`).
    g : ndarray
        The law's gains, in its spec's order (its ``Law``'s ``gains``).
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).
    dt : float
        Control period (s).
    nsub : int
        Integrator steps per period.
    method : int
        Integrator: 0 ROS2, 1 RK4 (:func:`softpneu.plant.advance`).
    sc : tuple
        Scratch arrays of :func:`softpneu.plant.make_scratch`.
    thref, garef : ndarray (n,)
        The setpoint of each tick, with ``useref``.
    useref : bool
        Take the setpoint from ``thref``, ``garef``.
    out : ndarray
        Out: recorded rows, ``BASE_CHANNELS`` at columns ``0 ..`` and the estimates at ``eo ..``.
    xout : ndarray
        Out: recorded rows, ``EXTRA_CHANNELS`` at columns ``xo ..`` (may be ``out``).
    nest : int
        Number of estimates.
    eo, xo : int
        First column of the estimates in ``out`` and of the extra channels in ``xout``.
    dec : int
        Record every ``dec``-th tick.
    """
    nx = x.shape[0]
    for i in range(n):
        if useref:
            sp[0] = thref[i]
            sp[1] = garef[i]
        tick(k0 + i, dt, x, uin, servo, cs, y, sp, u, est, uoff, hold, native, g, par, nsub, method, sc)
        if i % dec == 0:
            record(out, xout, i // dec, y, sp, u, uin, est, nest, eo, xo)
        for j in range(nx):
            if not math.isfinite(x[j]):
                return i + 1, 1
    return n, 0
