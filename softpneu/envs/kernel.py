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
from ..plant import make_scratch, measure, plant_sizes
from ..tick import ctrl_init, tick

__all__ = ["OK", "NONFINITE", "OVERPRESSURE", "ACC", "init_one", "init_batch", "step_batch", "step_batch_parallel",
           "new_arrays"]

#: The templates :mod:`softpneu.specialise` copies per law and shape (``ctrl_init`` and ``tick`` bound there).
__specialised__ = ("init_one", "_step_one", "init_batch", "step_batch", "step_batch_parallel")

#: Status of a loop after a call.
OK, NONFINITE, OVERPRESSURE = 0, 1, 2
#: Accumulated terms per loop: squared tracking error, squared normalised command, squared pressure
#: above the limit (sums over the ticks), the highest measured pressure, ticks run.
ACC = 5


@njit(cache=True, error_model="numpy")
def init_one(m, X, UIN, SERVO, CS, Y, PAR, G):
    """Measure loop ``m`` at rest and initialise its law (as the Stepper before its first tick).

    Parameters
    ----------
    m : int
        The loop's row in the arrays.
    X : ndarray (M, nx)
        Plant states (row ``m`` set by the caller).
    UIN, SERVO : ndarray (M, 2)
        Held actuator inputs and servo positions; row ``m`` is zeroed.
    CS : ndarray (M, NCS)
        The laws' state slots; row ``m`` is initialised (:func:`softpneu.tick.ctrl_init`).
    Y : ndarray (M, NY)
        Out: row ``m`` gets the loop's measurement at rest (``softpneu.layout`` ``Y_*`` slots).
    PAR : ndarray (M, npar)
        Packed parameters per loop (:meth:`softpneu.params.Params.to_array`).
    G : ndarray (M, ngains)
        The law's gains per loop, in its spec's order.
    """
    for i in range(2):
        UIN[m, i] = 0.0
        SERVO[m, i] = 0.0
    measure(0.0, X[m], UIN[m], PAR[m], Y[m])
    ctrl_init(Y[m], G[m], PAR[m], CS[m])


@njit(cache=True, error_model="numpy")
def _step_one(m, X, UIN, SERVO, CS, EST, Y, U, PAR, G, UOFF, native, SP, USCALE, PLIM, dt, K0, NT, nsub, method,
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
        tick(K0[m] + k, dt, x, uin, servo, CS[m], y, sp, u, EST[m], UOFF[m], False, native, G[m], par, nsub,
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
def init_batch(X, UIN, SERVO, CS, Y, PAR, G, MASK):
    """Initialise every loop with ``MASK[m]`` (its state ``X[m]`` set by the caller).

    Parameters
    ----------
    X, UIN, SERVO, CS, Y, PAR, G
        As for :func:`init_one`, for every loop.
    MASK : ndarray (M,) of bool
        The loops to initialise; the others are left alone.
    """
    for m in range(X.shape[0]):
        if MASK[m]:
            init_one(m, X, UIN, SERVO, CS, Y, PAR, G)


@njit(cache=True, error_model="numpy")
def step_batch(X, UIN, SERVO, CS, EST, Y, U, PAR, G, UOFF, native, SP, USCALE, PLIM, dt, K0, NT, nsub, method,
               OUT, STATUS):
    """Advance loop ``m`` by ``NT[m]`` ticks (serially); ``Y`` is left at each loop's newest measurement.

    Each tick is :func:`softpneu.tick.tick`; a loop's chunk ends early at a non-finite state or a
    measured chamber pressure above ``PLIM[m]``. Every array has one row per loop ``m``.

    Parameters
    ----------
    X : ndarray (M, nx)
        Plant states, advanced in place.
    UIN, SERVO : ndarray (M, 2)
        Held actuator inputs and servo positions (in/out).
    CS : ndarray (M, NCS)
        The laws' state slots, kept between calls.
    EST : ndarray (M, NEST)
        Out: the laws' estimates of the last tick.
    Y : ndarray (M, NY)
        Out: each loop's newest measurement (``softpneu.layout`` ``Y_*`` slots).
    U : ndarray (M, 2)
        Out: the last tick's command.
    PAR : ndarray (M, npar)
        Packed parameters per loop (:meth:`softpneu.params.Params.to_array`).
    G : ndarray (M, ngains)
        The law's gains per loop; for the ``openloop`` law the agent's action (the constant command).
    UOFF : ndarray (M, 2)
        Added to the law's command before the actuator (the residual agent's action).
    native : bool
        The command is in the actuator's own unit (the ``openloop`` law; :func:`softpneu.plant.actuate`).
    SP : ndarray (M, 2)
        Setpoints ``theta*, gamma*`` (rad).
    USCALE : ndarray (M,)
        The command's span, which normalises the effort term.
    PLIM : ndarray (M,)
        Chamber pressure limit (bar): a measurement above it ends the loop's chunk (``OVERPRESSURE``).
    dt : float
        Control period (s).
    K0 : ndarray (M,) of int
        Index of each loop's first tick of this call (its time ``K0[m] dt``).
    NT : ndarray (M,) of int
        Ticks to run per loop (0: the loop is left alone).
    nsub : int
        Integrator steps per control period.
    method : int
        Integrator: 0 ROS2, 1 RK4 (:func:`softpneu.plant.advance`).
    OUT : ndarray (M, ACC)
        Out: per loop the sums of the squared tracking error, of the squared normalised command and of
        the squared pressure above the limit, the highest measured pressure, and the ticks run.
    STATUS : ndarray (M,) of int
        Out: ``OK``, ``NONFINITE`` or ``OVERPRESSURE`` per loop.
    """
    for m in range(X.shape[0]):
        _step_one(m, X, UIN, SERVO, CS, EST, Y, U, PAR, G, UOFF, native, SP, USCALE, PLIM, dt, K0, NT, nsub,
                  method, OUT, STATUS)


@njit(cache=True, error_model="numpy", parallel=True)
def step_batch_parallel(X, UIN, SERVO, CS, EST, Y, U, PAR, G, UOFF, native, SP, USCALE, PLIM, dt, K0, NT, nsub,
                        method, OUT, STATUS):
    """:func:`step_batch` with the loops spread over numba's threads.

    Parameters
    ----------
    X, UIN, SERVO, CS, EST, Y, U, PAR, G, UOFF, native, SP, USCALE, PLIM, dt, K0, NT, nsub, method, OUT, STATUS
        As for :func:`step_batch`.
    """
    for m in prange(X.shape[0]):
        _step_one(m, X, UIN, SERVO, CS, EST, Y, U, PAR, G, UOFF, native, SP, USCALE, PLIM, dt, K0, NT, nsub,
                  method, OUT, STATUS)


def new_arrays(M: int, nx: int) -> dict[str, np.ndarray]:
    """The per-loop state arrays of ``M`` loops with ``nx`` plant states.

    Parameters
    ----------
    M : int
        Number of loops.
    nx : int
        Length of the plant state (:func:`softpneu.plant.state_len`).

    Returns
    -------
    dict
        Zeroed ``X``, ``UIN``, ``SERVO``, ``CS``, ``EST``, ``Y``, ``U``, one row per loop
        (the arrays of :func:`step_batch`).
    """
    return dict(X=np.zeros((M, nx)), UIN=np.zeros((M, 2)), SERVO=np.zeros((M, 2)), CS=np.zeros((M, L.NCS)),
                EST=np.zeros((M, L.NEST)), Y=np.zeros((M, L.NY)), U=np.zeros((M, 2)))
