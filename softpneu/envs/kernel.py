"""The environments' compiled batch: ``M`` closed loops advanced ``NT[m]`` control ticks per call.

Each tick is the closed loop's one tick, :func:`softpneu.tick.tick` (that of ``simulate`` and the
:class:`~softpneu.simulate.Stepper`): the agent's action is the ``openloop`` law's constant command
in the actuator's own unit (``G[m]`` holds it, ``native``), or the ``u_offset`` added to a law's
command (``UOFF[m]``, residual learning); it is held over the ticks of one agent step. Per loop the
call accumulates the reward terms (:mod:`softpneu.envs.reward`) and ends the loop's chunk at a safety
event: a measured chamber pressure above its limit, or a non-finite state.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .. import layout as L
from ..controllers._dispatch import ctrl_init
from ..plant import make_scratch, measure, plant_sizes
from ..tick import tick

__all__ = ["OK", "NONFINITE", "OVERPRESSURE", "ACC", "init_one", "init_batch", "step_batch", "step_batch_parallel",
           "new_arrays"]

#: Status of a loop after a call.
OK, NONFINITE, OVERPRESSURE = 0, 1, 2
#: Accumulated terms per loop: squared tracking error, squared normalised command, squared pressure
#: above the limit (sums over the ticks), the highest measured pressure, ticks run.
ACC = 5


@njit(cache=True, error_model="numpy")
def init_one(m, X, UIN, SERVO, CS, Y, PAR, G, cid):
    """Measure loop ``m`` at rest and initialise its law (as the Stepper before its first tick)."""
    for i in range(2):
        UIN[m, i] = 0.0
        SERVO[m, i] = 0.0
    measure(0.0, X[m], UIN[m], PAR[m], Y[m])
    ctrl_init(cid, Y[m], G[m], PAR[m], CS[m])


@njit(cache=True, error_model="numpy")
def _step_one(m, X, UIN, SERVO, CS, EST, Y, U, PAR, G, UOFF, cid, native, SP, USCALE, PLIM, dt, K0, NT, nsub, method,
              OUT, STATUS):
    par = PAR[m]
    x = X[m]
    uin = UIN[m]
    servo = SERVO[m]
    y = Y[m]
    u = U[m]
    sp = SP[m]
    K, nch = plant_sizes(par)
    sc = make_scratch(K, x.shape[0])
    n = NT[m]
    e2 = 0.0
    w2 = 0.0
    o2 = 0.0
    pmax = 0.0
    ran = 0
    status = OK
    for k in range(n):
        # the closed loop's tick (measure, law or open loop, actuator, plant): y is its measurement
        tick(K0[m] + k, dt, x, uin, servo, CS[m], y, sp, u, EST[m], UOFF[m], False, cid, native, G[m], par, nsub,
             method, sc)
        ran += 1
        eth = y[L.Y_THETA] - sp[0]
        ega = y[L.Y_GAMMA] - sp[1] if nch == 2 else 0.0
        e2 += eth * eth + ega * ega
        over = False
        for ch in range(nch):
            v = u[ch] / USCALE[m]
            w2 += v * v
            P = y[L.Y_P1 + ch]
            pmax = max(pmax, P)
            if P > PLIM[m]:
                over = True
                o2 += (P - PLIM[m]) * (P - PLIM[m])
        bad = False
        for i in range(x.shape[0]):
            if not math.isfinite(x[i]):
                bad = True
        if bad:
            status = NONFINITE
            break
        if over:  # the tick's measurement passed the limit: like a rig's soft trip, the episode ends
            status = OVERPRESSURE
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
def init_batch(X, UIN, SERVO, CS, Y, PAR, G, cid, MASK):
    """Initialise every loop with ``MASK[m]`` (its state ``X[m]`` set by the caller)."""
    for m in range(X.shape[0]):
        if MASK[m]:
            init_one(m, X, UIN, SERVO, CS, Y, PAR, G, cid)


@njit(cache=True, error_model="numpy")
def step_batch(X, UIN, SERVO, CS, EST, Y, U, PAR, G, UOFF, cid, native, SP, USCALE, PLIM, dt, K0, NT, nsub, method,
               OUT, STATUS):
    """Advance loop ``m`` by ``NT[m]`` ticks (serially); ``Y`` is left at each loop's newest measurement."""
    for m in range(X.shape[0]):
        _step_one(m, X, UIN, SERVO, CS, EST, Y, U, PAR, G, UOFF, cid, native, SP, USCALE, PLIM, dt, K0, NT, nsub,
                  method, OUT, STATUS)


@njit(cache=True, error_model="numpy", parallel=True)
def step_batch_parallel(X, UIN, SERVO, CS, EST, Y, U, PAR, G, UOFF, cid, native, SP, USCALE, PLIM, dt, K0, NT, nsub,
                        method, OUT, STATUS):
    """:func:`step_batch` with the loops spread over numba's threads."""
    for m in prange(X.shape[0]):
        _step_one(m, X, UIN, SERVO, CS, EST, Y, U, PAR, G, UOFF, cid, native, SP, USCALE, PLIM, dt, K0, NT, nsub,
                  method, OUT, STATUS)


def new_arrays(M: int, nx: int) -> dict[str, np.ndarray]:
    """The per-loop state arrays of ``M`` loops with ``nx`` plant states."""
    return dict(X=np.zeros((M, nx)), UIN=np.zeros((M, 2)), SERVO=np.zeros((M, 2)), CS=np.zeros((M, L.NCS)),
                EST=np.zeros((M, L.NEST)), Y=np.zeros((M, L.NY)), U=np.zeros((M, 2)))
