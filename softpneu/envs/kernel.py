"""The environments' compiled tick: ``M`` closed loops advanced ``n`` control ticks per call.

Each tick is the tick of :func:`softpneu.simulate.run_loop`, in the same order and with the same
kernels (``measure``, ``ctrl_step``, ``actuate``, ``advance``): the agent's action replaces the
law's command (``residual = 0``) or is added to it (``residual = 1``, residual learning). The
command is held over the ``n`` ticks of one agent step. Per loop the call accumulates the reward
terms (:mod:`softpneu.envs.reward`) and stops that loop at a safety event: a measured chamber
pressure above its limit (the tick's command is then not applied) or a non-finite state.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .. import _layout as L
from ..controllers._dispatch import ctrl_init, ctrl_step
from ..plant import actuate, advance, make_scratch, measure, plant_sizes

__all__ = ["OK", "NONFINITE", "OVERPRESSURE", "ACC", "init_batch", "step_batch"]

#: Status of a loop after a call.
OK, NONFINITE, OVERPRESSURE = 0, 1, 2
#: Accumulated terms per loop: squared tracking error, squared normalised command, squared pressure
#: above the limit (sums over the ticks), the highest measured pressure, ticks run.
ACC = 5


@njit(cache=True, error_model="numpy")
def init_one(m, X, UIN, SERVO, CS, Y, PAR, LPAR, G, cid, residual):
    """Measure loop ``m`` at rest and initialise its law (as ``run_loop`` before its first tick)."""
    for i in range(2):
        UIN[m, i] = 0.0
        SERVO[m, i] = 0.0
    measure(0.0, X[m], UIN[m], PAR[m], Y[m])
    for i in range(L.NCS):
        CS[m, i] = 0.0
    if residual:
        ctrl_init(cid, Y[m], G[m], LPAR[m], CS[m])


@njit(cache=True, error_model="numpy")
def _step_one(m, X, UIN, SERVO, CS, EST, Y, U, PAR, LPAR, G, cid, residual, SP, A, USCALE, PLIM, dt, K0, NT,
              nsub, method, OUT, STATUS):
    par = PAR[m]
    n = NT[m]
    x = X[m]
    uin = UIN[m]
    servo = SERVO[m]
    y = Y[m]
    u = U[m]
    cs = CS[m]
    est = EST[m]
    sp = SP[m]
    K, nch = plant_sizes(par)
    sc = make_scratch(K, x.shape[0])
    e2 = 0.0
    w2 = 0.0
    o2 = 0.0
    pmax = 0.0
    ran = 0
    status = OK
    for k in range(n):
        t = (K0[m] + k) * dt
        measure(t, x, uin, par, y)
        over = False
        for ch in range(nch):
            P = y[L.Y_P1 + ch]
            if P > pmax:
                pmax = P
            if P > PLIM[m]:
                over = True
        if over:
            status = OVERPRESSURE
            break
        if residual:
            ctrl_step(cid, y, sp, G[m], LPAR[m], cs, dt, u, est)
            for ch in range(nch):
                u[ch] += A[m, ch]
        else:
            for ch in range(nch):
                u[ch] = A[m, ch]
        for ch in range(nch, 2):
            u[ch] = 0.0
        actuate(u, x, servo, par, dt, uin)
        eth = y[L.Y_THETA] - sp[0]
        ega = y[L.Y_GAMMA] - sp[1] if nch == 2 else 0.0
        e2 += eth * eth + ega * ega
        for ch in range(nch):
            v = u[ch] / USCALE[m]
            w2 += v * v
            d = y[L.Y_P1 + ch] - PLIM[m] if math.isfinite(PLIM[m]) else 0.0
            if d > 0.0:
                o2 += d * d
        advance(t, x, uin, par, dt / nsub, nsub, sc, method)
        ran += 1
        bad = False
        for i in range(x.shape[0]):
            if not math.isfinite(x[i]):
                bad = True
        if bad:
            status = NONFINITE
            break
    if status != NONFINITE:
        measure((K0[m] + ran) * dt, x, uin, par, y)
    OUT[m, 0] = e2
    OUT[m, 1] = w2
    OUT[m, 2] = o2
    OUT[m, 3] = pmax
    OUT[m, 4] = ran
    STATUS[m] = status


@njit(cache=True, error_model="numpy")
def init_batch(X, UIN, SERVO, CS, Y, PAR, LPAR, G, cid, residual, MASK):
    """Initialise every loop with ``MASK[m]`` (its state ``X[m]`` set by the caller)."""
    for m in range(X.shape[0]):
        if MASK[m]:
            init_one(m, X, UIN, SERVO, CS, Y, PAR, LPAR, G, cid, residual)


@njit(cache=True, error_model="numpy")
def step_batch(X, UIN, SERVO, CS, EST, Y, U, PAR, LPAR, G, cid, residual, SP, A, USCALE, PLIM, dt, K0, NT, nsub,
               method, OUT, STATUS):
    """Advance loop ``m`` by ``NT[m]`` ticks (serially); ``Y`` is left at each loop's newest measurement."""
    for m in range(X.shape[0]):
        _step_one(m, X, UIN, SERVO, CS, EST, Y, U, PAR, LPAR, G, cid, residual, SP, A, USCALE, PLIM, dt, K0, NT,
                  nsub, method, OUT, STATUS)


@njit(cache=True, error_model="numpy", parallel=True)
def step_batch_parallel(X, UIN, SERVO, CS, EST, Y, U, PAR, LPAR, G, cid, residual, SP, A, USCALE, PLIM, dt, K0, NT,
                        nsub, method, OUT, STATUS):
    """:func:`step_batch` with the loops spread over numba's threads."""
    for m in prange(X.shape[0]):
        _step_one(m, X, UIN, SERVO, CS, EST, Y, U, PAR, LPAR, G, cid, residual, SP, A, USCALE, PLIM, dt, K0, NT,
                  nsub, method, OUT, STATUS)


def new_arrays(M: int, nx: int) -> dict[str, np.ndarray]:
    """The per-loop state arrays of ``M`` loops with ``nx`` plant states."""
    return dict(X=np.zeros((M, nx)), UIN=np.zeros((M, 2)), SERVO=np.zeros((M, 2)), CS=np.zeros((M, L.NCS)),
                EST=np.zeros((M, L.NEST)), Y=np.zeros((M, L.NY)), U=np.zeros((M, 2)))
