"""The plant: state, right-hand side of (4)/(48), integration between control ticks.

State vector ``x = [q (K), q' (K), P (nch)]`` with ``K = n`` and one chamber (planar,
Assumption 5: ``P2 = P3 = Patm``), or ``x = [q (K), q' (K), P1, P2, phi]`` with
``K = 2n`` and two chambers (spatial, (48), ``P3 = Patm``); ``phi`` is the bending-plane
orientation, which follows the orientation (1) of the pressures with the time
constant ``phi_tau`` (reading note 11, docs/model.md). The actuator input ``uin`` per chamber is a flow (ideal actuator,
already clipped), a servo position (needle valve) or a pressure command (regulator).
The command is held constant over a control period (zero-order hold).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from . import layout as L
from .fixed_kernels import advance_fixed
from .jit import interpreted, kernel
from .model import (
    chain_flat,
    chain_terms,
    gas_storage,
    h_of_theta,
    joint_disturbance,
    make_work,
    orientation,
    planar_flat,
)
from .params import Params
from .pneumatics import clip_flow, pressure_partials, pressure_rate, servo_move, servo_target

__all__ = ["Plant", "plant_sizes", "rhs", "rk4_advance", "measure", "stored_energy", "substeps_for", "state_len"]


@kernel(inline="always")
def plant_sizes(par) -> tuple[int, int]:
    """``(K, nch)``: number of dynamic joints and of pressurised chambers.

    Parameters
    ----------
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).
    """
    n = int(par[L.N])
    if par[L.SPATIAL] > 0.5:
        return 2 * n, 2
    return n, 1


@kernel(inline="always")
def state_len(par) -> int:
    """Length of the plant state vector.

    Parameters
    ----------
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).

    Returns
    -------
    int
        Length of the plant state: angles and rates of the K joints, the pressures, and ``phi`` (spatial).
    """
    K, nch = plant_sizes(par)
    return 2 * K + nch + (1 if nch == 2 else 0)


@kernel(inline="always")
def phi_rate(src, osrc, par, K):
    """``phi' = (phi_s(P1, P2) - phi) / phi_tau`` with ``phi_s`` the orientation (1); state at ``src[osrc:]``."""
    phis, _, _ = orientation(src[osrc + 2 * K], src[osrc + 2 * K + 1], par[L.PATM], par[L.PHI_REG])
    return (phis - src[osrc + 2 * K + 2]) / par[L.PHI_TAU]


# --- the flat scratch ---------------------------------------------------------------------------
# One float array per run holds every work area of the right-hand side and the steppers, at
# fixed offsets (no views, no tuples, no 2-D arrays in the hot path; bench/README.md says why).


@kernel(inline="always")
def _offsets(K, N):
    """Offsets into the scratch: M, kept M, W factor, c (and tau), b, tmp, chain work, stages, wv, size."""
    oM = 0
    oMk = K * K
    oW = 2 * K * K
    oc = 3 * K * K  # c, then tau at oc + K
    ob = oc + 2 * K
    otmp = ob + K
    ow = otmp + K  # chain work: 9 per joint and the tip position
    ok1 = ow + 9 * K + 3
    ok2 = ok1 + N
    of = ok2 + N
    oxt = of + N
    ok3 = oxt + N
    ok4 = ok3 + N
    owv = ok4 + N
    return oM, oMk, oW, oc, ob, otmp, ow, ok1, ok2, of, oxt, ok3, ok4, owv, owv + 8


@njit(cache=True, error_model="numpy")
def make_scratch(K: int, N: int):
    """The flat work array of :func:`rhs` and the steppers for ``K`` joints and state length ``N``."""
    return np.zeros(_offsets(K, N)[-1])


@kernel(inline="always")
def _ldl(ws, o, K):
    """``L D L^T`` factor of the SPD ``K x K`` matrix at ``ws[o:]`` (row-major), in place.

    Unit lower ``L`` below the diagonal, ``1 / D`` on it, and ``L D`` (the products the
    elimination reuses) above it. Square-root free and one division per row: the divisions
    and square roots of a Cholesky factor and its solves were the longest chain of the step
    (docs/architecture.md, "What made the tick fast, and what it changed").
    """
    for j in range(K):
        d = ws[o + j * K + j]
        for k in range(j):
            d -= ws[o + j * K + k] * ws[o + k * K + j]
        rd = 1.0 / max(d, 1e-300)  # a guard against round-off (M is SPD); a branch-free max for the tracer
        ws[o + j * K + j] = rd
        for i in range(j + 1, K):
            s = ws[o + i * K + j]
            for k in range(j):
                s -= ws[o + i * K + k] * ws[o + k * K + j]
            ws[o + j * K + i] = s  # (L D)_ij
            ws[o + i * K + j] = s * rd


@kernel(inline="always")
def _ldl_solve(ws, o, K, b, ob, out, oout):
    """Solve ``L D L^T out = b`` with the factor of :func:`_ldl` at ``ws[o:]``; ``b[ob:]``, ``out[oout:]``: K long."""
    for i in range(K):
        s = b[ob + i]
        for k in range(i):
            s -= ws[o + i * K + k] * out[oout + k]
        out[oout + i] = s
    for i in range(K - 1, -1, -1):
        s = out[oout + i] * ws[o + i * K + i]
        for k in range(i + 1, K):
            s -= ws[o + k * K + i] * out[oout + k]
        out[oout + i] = s


@kernel(inline="always")
def _pressure_rates(src, osrc, uin, par, K, nch, dst, odst):
    """``dP/dt`` of each chamber: (3) with the actuator's inflow and the exhaust."""
    n = int(par[L.N])
    theta = 0.0
    thetad = 0.0
    for i in range(n):
        theta += src[osrc + i]
        thetad += src[osrc + K + i]
    V = par[L.V0] + par[L.AREA] * par[L.RAD] * theta
    for ch in range(nch):
        dst[odst + 2 * K + ch] = pressure_rate(src[osrc + 2 * K + ch], uin[ch], thetad, V, par, ch)


@kernel(inline="always")
def _rhs(t, src, osrc, uin, par, dst, odst, ws, keep_m, K, nch, n):
    """:func:`rhs` for ``K`` joints, ``nch`` chambers and ``n`` links."""
    N = 2 * K + nch + (1 if nch == 2 else 0)
    oM, oMk, _, oc, ob, _, ow, _, _, _, _, _, _, _, _ = _offsets(K, N)
    A = par[L.AREA]
    r = par[L.RAD]
    kst = par[L.K]
    theta = 0.0
    for i in range(n):
        theta += src[osrc + i]
    h = h_of_theta(theta, A, r, par[L.V0])
    gauge = 0.0
    for ch in range(nch):
        gauge += src[osrc + 2 * K + ch] - par[L.PATM]
    torque_p = gauge * A * r * h  # (5): (P - Patm) A r h(theta) G; (55) sums both chambers
    # gravity along -x of the base frame, seen from the bending plane turned by phi
    g = par[L.GRAV]
    if nch == 2:
        phi = src[osrc + 2 * K + 2]
        chain_flat(src, osrc, n, par, -g * math.cos(phi), g * math.sin(phi), 0.0, 0.0, 0.0, par[L.F0],
                   ws, oM, oc, ow)
    else:
        planar_flat(src, osrc, n, par, -g, 0.0, par[L.F0], ws, oM, oc, ow)
    for i in range(K):
        qdi = src[osrc + K + i]
        d = par[L.D0] + par[L.D1] * qdi * qdi
        bi = -ws[oc + i] - kst * src[osrc + i] - d * qdi + ws[oc + K + i]
        if i < n:
            bi += torque_p
        bi += joint_disturbance(t, i, par)
        ws[ob + i] = bi
        dst[odst + i] = qdi
    if keep_m:
        for i in range(K * K):
            ws[oMk + i] = ws[oM + i]
    _ldl(ws, oM, K)
    _ldl_solve(ws, oM, K, ws, ob, dst, odst + K)
    _pressure_rates(src, osrc, uin, par, K, nch, dst, odst)
    if nch == 2:
        dst[odst + 2 * K + 2] = phi_rate(src, osrc, par, K)


# One compiled copy: its callers pass the offset 0 and the flags as run-time values (``of - of``,
# ``K < 0``), not literals, for which numba would compile a copy each. It was an explicit signature,
# which compiled it at import in every process, also in those that run only the generated steps.
@kernel
def rhs(t, src, osrc, uin, par, dst, odst, ws, keep_m):
    """Time derivative of the plant state: (4) planar, (48) spatial.

    The state is ``src[osrc:osrc+N]``, its derivative goes to ``dst[odst:odst+N]`` (either may
    be the scratch ``ws`` itself). With ``keep_m`` the inertia matrix is also left at the kept-M
    offset for the implicit stepper.

    Parameters
    ----------
    t : float
        Time (s).
    src : ndarray
        Holds the plant state (joint angles, their rates, pressures, and ``phi`` spatial) at ``osrc``.
    osrc : int
        Offset of the state in ``src``.
    uin : ndarray
        The held actuator input (flows, or servo positions / regulator pressures per the actuator).
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).
    dst : ndarray
        Out: receives the derivative at ``odst``.
    odst : int
        Offset of the derivative in ``dst``.
    ws : ndarray
        The run's flat scratch array (:func:`make_scratch`).
    keep_m : bool
        Also leave the inertia matrix in ``ws`` for the implicit stepper.
    """
    K, nch = plant_sizes(par)
    n = int(par[L.N])
    # One copy of the body, sizes at run time. The paper's shapes get straight-line steps generated
    # from these loops instead (softpneu.kernelgen): copies of rhs specialised by numba on the sizes
    # made the cold compile several minutes long (every copy inlined into every stepper).
    _rhs(t, src, osrc, uin, par, dst, odst, ws, keep_m, K, nch, n)


@kernel
def rk4_advance(t, x, uin, par, h, nsub, ws):
    """Advance ``x`` in place by ``nsub`` classical Runge-Kutta steps of size ``h``.

    Parameters
    ----------
    t : float
        Time at the start (s).
    x : ndarray
        Plant state, advanced in place.
    uin : ndarray
        The held actuator input.
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).
    h : float
        Step size (s).
    nsub : int
        Number of steps.
    ws : ndarray
        The run's flat scratch array (:func:`make_scratch`).
    """
    N = x.shape[0]
    K, _ = plant_sizes(par)
    _, _, _, _, _, _, _, ok1, ok2, _, oxt, ok3, ok4, _, _ = _offsets(K, N)
    zero, no = ok1 - ok1, K < 0  # run-time values: one compiled rhs (see rhs)
    for s in range(nsub):
        ts = t + s * h
        rhs(ts, x, zero, uin, par, ws, ok1, ws, no)
        for i in range(N):
            ws[oxt + i] = x[i] + 0.5 * h * ws[ok1 + i]
        rhs(ts + 0.5 * h, ws, oxt, uin, par, ws, ok2, ws, no)
        for i in range(N):
            ws[oxt + i] = x[i] + 0.5 * h * ws[ok2 + i]
        rhs(ts + 0.5 * h, ws, oxt, uin, par, ws, ok3, ws, no)
        for i in range(N):
            ws[oxt + i] = x[i] + h * ws[ok3 + i]
        rhs(ts + h, ws, oxt, uin, par, ws, ok4, ws, no)
        for i in range(N):
            x[i] += h / 6.0 * (ws[ok1 + i] + 2.0 * ws[ok2 + i] + 2.0 * ws[ok3 + i] + ws[ok4 + i])


ROS2_GAMMA = 1.0 + 1.0 / math.sqrt(2.0)


@kernel(inline="always")
def _w_factor(x, uin, par, h, ws, K, nch, oMk, oW, owv):
    """Factor the W-matrix of :func:`_w_solve` at ``oW``; per-chamber terms at ``owv``."""
    n = int(par[L.N])
    g = ROS2_GAMMA * h
    A = par[L.AREA]
    r = par[L.RAD]
    theta = 0.0
    thetad = 0.0
    for i in range(n):
        theta += x[i]
        thetad += x[K + i]
    V = par[L.V0] + A * r * theta
    arh = A * r * h_of_theta(theta, A, r, par[L.V0])
    s_e = 0.0
    for ch in range(nch):
        d, e = pressure_partials(x[2 * K + ch], uin[ch], thetad, V, par, ch)
        ws[owv + ch] = 1.0 / (1.0 - g * d)
        ws[owv + 2 + ch] = e
        s_e += e * ws[owv + ch]
    ws[owv + 4] = arh
    beta = -g * g * arh * s_e  # >= 0: the pressure feedback adds a rank-one block on the bending joints
    for i in range(K):
        for j in range(K):
            wij = ws[oMk + i * K + j]
            if i < n and j < n:
                wij += beta
            ws[oW + i * K + j] = wij
        qd = x[K + i]
        ws[oW + i * K + i] += g * (par[L.D0] + 3.0 * par[L.D1] * qd * qd) + g * g * par[L.K]
    _ldl(ws, oW, K)


@kernel(inline="always")
def _w_solve(N, par, h, ws, K, nch, oMk, oW, owv, otmp, orv, oout):
    """Solve ``(I - gamma h J) out = rvec`` for the ROS2 stages (``rvec``, ``out`` in the scratch).

    ``J`` keeps the parts of the Jacobian that matter at 1 kHz: the mechanical
    stiffness and damping over the inertia (``-M^-1 k``, ``-M^-1 D_lin`` with
    ``D_lin = D0 + 3 D1 q'^2``), the pressure torque ``M^-1 G A r h`` per chamber, and
    in (3) the terms ``d P'/d P`` (exhaust, valve, ``-A r theta'/V``) and
    ``d P'/d theta' = -P A r / V``. Eliminating positions and pressures leaves the SPD
    system ``(M + gamma h D_lin + gamma^2 h^2 (k + beta G G^T)) b = ...`` for the
    velocity stage, factored once per step by :func:`_w_factor`.
    """
    n = int(par[L.N])
    g = ROS2_GAMMA * h
    kst = par[L.K]
    arh = ws[owv + 4]
    s_r = 0.0
    for ch in range(nch):
        s_r += ws[orv + 2 * K + ch] * ws[owv + ch]
    for i in range(K):
        s = 0.0
        for j in range(K):
            s += ws[oMk + i * K + j] * ws[orv + K + j]
        ti = s - g * kst * ws[orv + i]
        if i < n:
            ti += g * arh * s_r
        ws[otmp + i] = ti
    _ldl_solve(ws, oW, K, ws, otmp, ws, oout + K)
    gb = 0.0
    for i in range(n):
        gb += ws[oout + K + i]
    for i in range(K):
        ws[oout + i] = ws[orv + i] + g * ws[oout + K + i]
    for ch in range(nch):
        ws[oout + 2 * K + ch] = (ws[orv + 2 * K + ch] + g * ws[owv + 2 + ch] * gb) * ws[owv + ch]
    for i in range(2 * K + nch, N):
        ws[oout + i] = ws[orv + i]


@kernel
def ros2_advance(t, x, uin, par, h, nsub, ws):
    """Advance ``x`` in place by ``nsub`` steps of the L-stable ROS2 W-method.

    Verwer et al. (1999): second order for any approximation of the Jacobian; the one of
    :func:`_w_solve` (mechanical stiffness and damping, the pressure torque and the
    pressure feedback of (3)) makes the stiff, over-damped modes of short links harmless
    at 1 kHz and keeps the pressure coupling accurate.
    """
    K, nch = plant_sizes(par)
    _ros2(t, x, uin, par, h, nsub, ws, K, nch)  # one copy, as in rhs


@kernel(inline="always")
def _ros2(t, x, uin, par, h, nsub, ws, K, nch):
    N = 2 * K + nch + (1 if nch == 2 else 0)
    _, oMk, oW, _, _, otmp, _, ok1, ok2, of, oxt, _, _, owv, _ = _offsets(K, N)
    zero, yes, no = of - of, K >= 0, K < 0  # run-time values: one compiled rhs (see rhs)
    for s in range(nsub):
        ts = t + s * h
        rhs(ts, x, zero, uin, par, ws, of, ws, yes)
        _w_factor(x, uin, par, h, ws, K, nch, oMk, oW, owv)
        _w_solve(N, par, h, ws, K, nch, oMk, oW, owv, otmp, of, ok1)
        for i in range(N):
            ws[oxt + i] = x[i] + h * ws[ok1 + i]
        rhs(ts + h, ws, oxt, uin, par, ws, of, ws, no)
        for i in range(N):
            ws[of + i] -= 2.0 * ws[ok1 + i]
        _w_solve(N, par, h, ws, K, nch, oMk, oW, owv, otmp, of, ok2)
        for i in range(N):
            x[i] += h * (1.5 * ws[ok1 + i] + 0.5 * ws[ok2 + i])


@kernel
def advance(t, x, uin, par, h, nsub, sc, method):
    """One control period: ``method`` 0 = ROS2 (default), 1 = RK4.

    The shapes of :data:`softpneu.kernelgen.SHAPES` run their straight-line step
    (:mod:`softpneu.fixed_kernels`, the same arithmetic as the loops below).
    """
    if advance_fixed(t, x, uin, par, h, nsub, method):
        return
    if method == 0:
        ros2_advance(t, x, uin, par, h, nsub, sc)
    else:
        rk4_advance(t, x, uin, par, h, nsub, sc)


@kernel
def measure(t, x, uin, par, y):
    """What a rig measures: ``t, theta, gamma, theta', gamma', P1, P2, P3`` (absolute).

    ``theta = sum q_1..q_n``; ``gamma = phi + sum q_{n+1}..q_{2n}`` (Section 2), with
    ``phi`` from the pressures through (1) (spatial model only).

    Parameters
    ----------
    t : float
        Time (s).
    x : ndarray
        Plant state.
    uin : ndarray
        The held actuator input.
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).
    y : ndarray
        Out: the measurement, ``softpneu.layout`` ``Y_*`` slots.
    """
    K, nch = plant_sizes(par)
    n = int(par[L.N])
    Patm = par[L.PATM]
    y[L.Y_T] = t
    th = 0.0
    thd = 0.0
    om = 0.0
    omd = 0.0
    for i in range(n):
        th += x[i]
        thd += x[K + i]
    if nch == 2:
        for i in range(n):
            om += x[n + i]
            omd += x[K + n + i]
    y[L.Y_THETA] = th
    y[L.Y_THETA_DOT] = thd
    y[L.Y_P1] = x[2 * K]
    y[L.Y_P2] = x[2 * K + 1] if nch == 2 else Patm
    y[L.Y_P3] = Patm
    if nch == 2:
        y[L.Y_GAMMA] = x[2 * K + 2] + om
        y[L.Y_GAMMA_DOT] = phi_rate(x, 0, par, K) + omd
    else:
        y[L.Y_GAMMA] = 0.0
        y[L.Y_GAMMA_DOT] = 0.0


@njit(cache=True, error_model="numpy")
def energy(x, par):
    """Stored energy ``1/2 q'^T M q' + k/2 sum q^2 + sum_chambers W(theta, P)``.

    Conserved by the model when damping, flows and disturbances are off (the test
    of ``tests/test_model.py``), non-increasing with damping alone.
    """
    K, nch = plant_sizes(par)
    n = int(par[L.N])
    q = x[0:K]
    qd = x[K:2 * K]
    M = np.empty((K, K))
    c = np.empty(K)
    tau = np.empty(K)
    chain_terms(q, np.zeros(K), par, np.zeros(3), np.zeros(3), M, c, tau, make_work(K))
    E = 0.0
    for i in range(K):
        for j in range(K):
            E += 0.5 * qd[i] * M[i, j] * qd[j]
        E += 0.5 * par[L.K] * q[i] * q[i]
    theta = 0.0
    for i in range(n):
        theta += q[i]
    for ch in range(nch):
        E += gas_storage(theta, x[2 * K + ch], par)
    return E


def stored_energy(par: np.ndarray, x: np.ndarray) -> float:
    """Python entry to :func:`energy`.

    Parameters
    ----------
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).
    x : ndarray
        Plant state.

    Returns
    -------
    float
        The stored energy.
    """
    return float(energy(np.asarray(x, float), par))


def substeps_for(par: np.ndarray, dt: float, courant: float = 0.5) -> int:
    """RK4 sub-steps per control period so that ``|lambda_max| h <= courant``.

    ``lambda_max`` is the spectral radius of the mechanical part linearised at rest
    (stiffness and linear damping over the inertia); RK4 is stable to about 2.8.

    Parameters
    ----------
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).
    dt : float
        Control period (s).
    courant : float
        Bound on ``|lambda_max| h``.

    Returns
    -------
    int
        Sub-steps, at least 1.
    """
    K, _ = interpreted(plant_sizes)(par)
    M = np.zeros((K, K))
    c = np.zeros(K)
    tau = np.zeros(K)
    # a slightly bent configuration: M at q = 0 is representative and always SPD (interpreted: a one-off)
    interpreted(chain_terms)(np.full(K, 1e-3), np.zeros(K), par, np.zeros(3), np.zeros(3), M, c, tau,
                             interpreted(make_work)(K))
    Minv = np.linalg.inv(M)
    Asys = np.block([[np.zeros((K, K)), np.eye(K)],
                     [-par[L.K] * Minv, -par[L.D0] * Minv]])
    lam = float(np.max(np.abs(np.linalg.eigvals(Asys))))
    return max(1, int(math.ceil(lam * dt / courant)))


@kernel(inline="always")  # into the tick: one compiled function less to build (called from Python, it compiles)
def actuate(u, x, servo, par, dt, uin, native=False):
    """Turn the controller's command into the plant input held over the next period.

    Ideal flow: the command clipped to ``[u_min, u_max]``. Servo needle valve: the
    servo position that would deliver the demanded flow at the present pressure,
    reached through the servo's dead band and slew limit (``servo`` is its state).
    Pressure regulator: the pressure command itself.

    With ``native`` the command is already in the actuator's own unit (the ``openloop``
    law): a servo position, clipped to [0, 1] and still moved through the dead band and
    the slew limit; a flow, clipped to ``[u_min, u_max]``; a pressure, clipped to
    ``[Patm, P0]``. Only the flow-to-position map of the servo is bypassed.
    """
    K, nch = plant_sizes(par)
    act = par[L.ACT]
    for ch in range(nch):
        if act > 1.5:
            if native:
                uin[ch] = min(max(u[ch], par[L.PATM]), par[L.PSUP])
            else:
                uin[ch] = u[ch]
        elif act > 0.5:
            if native:
                target = min(max(u[ch], 0.0), 1.0)
            else:
                target = servo_target(u[ch], x[2 * K + ch], par)
            servo[ch] = servo_move(servo[ch], target, dt, par, ch)
            uin[ch] = servo[ch]
        else:
            uin[ch] = clip_flow(u[ch], par)
    for ch in range(nch, 2):
        uin[ch] = 0.0


INTEGRATORS = ("ros2", "rk4")


#: ``advance_for(spatial, n, method)``: one shape's compiled step (:func:`softpneu.specialise.advance_for`, which
#: registers itself here when it is imported: it imports this module, so this module cannot import it). Unset,
#: :meth:`Plant.write` uses :func:`advance`, which compiles every generated shape.
_advance_for: Callable[[bool, int, int], Callable[..., None]] | None = None


def use_advance_for(fn: Callable[[bool, int, int], Callable[..., None]]) -> None:
    """Have :meth:`Plant.write` step by ``fn(spatial, n, method)``: the shape's own compiled step."""
    global _advance_for
    _advance_for = fn


@dataclass
class Plant:
    """A plant stepper on virtual time: the ``io`` of the closed loop for offline runs.

    ``integrator`` is ``ros2`` (L-stable, second order, one step per control period
    by default) or ``rk4`` (explicit, sub-stepped to the fastest mechanical mode).
    """

    params: Params
    spatial: bool = False
    integrator: str = "ros2"
    substeps: int | None = None
    #: The command written is in the actuator's own unit (``openloop``); set by ClosedLoop.
    native: bool = False

    def __post_init__(self) -> None:
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator: must be one of {', '.join(INTEGRATORS)}, got {self.integrator!r}")
        self.par = self.params.to_array(self.spatial)
        # from Python, interpreted: compiling these for one call costs about a second
        self.K, self.nch = interpreted(plant_sizes)(self.par)
        self.x = self.initial_state()
        self.t = 0.0
        self.uin = np.zeros(2)
        self.servo = np.zeros(2)
        self.sc = interpreted(make_scratch)(self.K, self.x.shape[0])
        self.method = INTEGRATORS.index(self.integrator)
        self._advance: Any = None  # this shape's step only (not every generated one), set on the first write

    def initial_state(self) -> np.ndarray:
        """At rest, straight, chambers at atmospheric pressure (Section 5.1)."""
        x = np.zeros(interpreted(state_len)(self.par))
        x[2 * self.K:2 * self.K + self.nch] = self.params.Patm
        return x

    def nsub(self, dt: float) -> int:
        if self.substeps is not None:
            return self.substeps
        return 1 if self.integrator == "ros2" else substeps_for(self.par, dt)

    def read(self) -> np.ndarray:
        y = np.empty(L.NY)
        measure(self.t, self.x, self.uin, self.par, y)
        return y

    def write(self, u: np.ndarray, dt: float) -> None:
        """Apply command ``u`` through the actuator and integrate one period ``dt``."""
        actuate(np.asarray(u, float), self.x, self.servo, self.par, dt, self.uin, self.native)
        nsub = self.nsub(dt)
        if self._advance is None:  # this shape's step only, the copy the process's tick uses too
            self._advance = advance if _advance_for is None else _advance_for(self.spatial, self.params.n, self.method)
        self._advance(self.t, self.x, self.uin, self.par, dt / nsub, nsub, self.sc, self.method)
        self.t += dt
