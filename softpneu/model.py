"""The rigid-link (pseudo-rigid-body) model of Section 2, equations (1)-(5) and (48).

Geometry (base frame): the manipulator rests straight along +z; positive in-plane
joints ``q_1..q_n`` bend the tip towards +x (rotation about y); in the spatial model
each link also has an out-of-plane joint ``q_{n+i}`` (rotation about the link's -x
axis, bending towards +y), and the whole bending plane is turned about z by the
orientation ``phi = q_{2n+1}``. Links are equal, with point masses at their midpoints.

The equations of motion are those of the port-Hamiltonian form (4)/(48), written in
``(q, q')`` instead of ``(q, p = M q')``::

    M(q) q'' + c(q, q') = -k q - (D0 + D1 q'^2) q' + (P - Patm) A r h(theta) G + tau_ext(q, t)

with ``c = sum_i m_i J_i^T (J_i' q')`` the velocity-dependent terms, i.e.
``dp/dt = -grad_q(1/2 p^T M^-1 p) - ...`` of (5). ``tau_ext = -delta`` collects the
tip force, gravity and the bounded part sigma. See ``docs/model.md`` for the choices.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import layout as L
from .jit import kernel

__all__ = [
    "chain_terms",
    "orientation",
    "h_of_theta",
    "joint_disturbance",
    "gas_storage",
    "mass_matrix",
]


@kernel(inline="always", error_model="python")
def h_of_theta(theta: float, A: float, r: float, V0: float) -> float:
    """``h(theta) = 1 + log(1 + A r theta / V0)``, the factor of the pressure torque in (5).

    Parameters
    ----------
    theta : float
        Bending (rad).
    A : float
        Chamber cross-section.
    r : float
        Chamber centroid distance.
    V0 : float
        Dead volume.

    Returns
    -------
    float
        ``h(theta)``.
    """
    return 1.0 + math.log(max(1.0 + A * r * theta / V0, 1e-9))


@kernel(inline="always")
def joint_disturbance(t: float, i: int, par) -> float:
    """The bounded time-varying disturbance ``sigma`` on joint ``i``: ``amp sin(2 pi f t + i)``.

    Parameters
    ----------
    t : float
        Time (s).
    i : int
        The joint (its phase).
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).

    Returns
    -------
    float
        The torque (0 when the amplitude is 0).
    """
    amp = par[L.SIG_AMP]
    if amp == 0.0:
        return 0.0
    return amp * math.sin(2.0 * math.pi * par[L.SIG_FREQ] * t + i)


@kernel(inline="always")
def orientation(P1: float, P2: float, Patm: float, reg: float) -> tuple[float, float, float]:
    """Bending-plane orientation ``phi`` from (1) with ``P3 = Patm``, and its pressure gradient.

    ``tan(phi) = sqrt(3) (P1 - P2) / (P1 + P2 - 2 P3)`` is used with the sign reversed
    (``phi = atan2(sqrt(3) (p2 - p1), p1 + p2)``, gauge pressures) so that ``phi``
    increases with ``eta = P2 / (P1 + P2)``, as Assumption 6 needs (reading note 11).
    A small gauge pressure ``reg`` added to the denominator keeps ``phi`` and its
    gradient finite at zero bending, where (1) leaves the orientation undefined.

    Parameters
    ----------
    P1, P2 : float
        Absolute pressures of chambers 1 and 2.
    Patm : float
        Atmospheric pressure (chamber 3).
    reg : float
        Regularising gauge pressure added to the denominator.

    Returns
    -------
    phi, dphi/dP1, dphi/dP2
    """
    p1 = max(P1 - Patm, 0.0)
    p2 = max(P2 - Patm, 0.0)
    s3 = math.sqrt(3.0)
    y = s3 * (p2 - p1)
    x = p1 + p2 + reg
    den = x * x + y * y
    phi = math.atan2(y, x)
    # d atan2(y, x) = (x dy - y dx) / (x^2 + y^2)
    d1 = (x * (-s3) - y) / den if P1 > Patm else 0.0
    d2 = (x * s3 - y) / den if P2 > Patm else 0.0
    return phi, d1, d2


@njit(cache=True, error_model="numpy", inline="always")
def _cross(a, b, out):
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@njit(cache=True, error_model="numpy")
def _rot_local(R, axis, angle, out):
    """``out = R @ Rot(axis_local, angle)`` for axis 1 (y) or -0 (minus x, coded as 3)."""
    c = math.cos(angle)
    s = math.sin(angle)
    for i in range(3):
        r0 = R[i, 0]
        r1 = R[i, 1]
        r2 = R[i, 2]
        if axis == 1:  # about local y: x' = c x - s z, z' = s x + c z (columns)
            out[i, 0] = c * r0 - s * r2
            out[i, 1] = r1
            out[i, 2] = s * r0 + c * r2
        else:  # about local -x: y' = c y - s z ... rotation by -angle about x
            out[i, 0] = r0
            out[i, 1] = c * r1 - s * r2
            out[i, 2] = s * r1 + c * r2


@njit(cache=True, error_model="numpy")
def chain_terms(q, qd, par, grav, ftip, M, c, tau, work):
    """Inertia matrix, velocity terms and external generalised forces of the link chain.

    Parameters
    ----------
    q, qd : ndarray (K,)
        Joint angles and rates; ``K = n`` (planar) or ``2n`` (spatial, in-plane first).
    par : ndarray
        Packed parameters (:meth:`Params.to_array`).
    grav : ndarray (3,)
        Gravity in the bending frame (zero to neglect it).
    ftip : ndarray (3,)
        Force on the tip in the bending frame.
    M : ndarray (K, K)
        Out: ``M(q) = sum_i m_i J_i^T J_i`` (with the tip mass), symmetric positive definite.
    c : ndarray (K,)
        Out: ``sum_i m_i J_i^T a_i`` with ``a_i`` the acceleration of mass ``i`` at ``q'' = 0``.
    tau : ndarray (K,)
        Out: ``J^T`` of gravity on the masses plus ``J_tip^T`` of the tip force and tip weight.
    work : ndarray (K + 24, 9)
        Scratch space from :func:`make_work`; row ``K + 17`` columns 0-2 receive the tip position.
    """
    n = int(par[L.N])
    spatial = par[L.SPATIAL] > 0.5
    K = q.shape[0]
    lk = par[L.LT] / n
    mk = par[L.MT] / n
    m_tip = par[L.TIP_MASS]
    self_w = par[L.SELF_WEIGHT] > 0.5
    axes = work[0:K, 0:3]
    orig = work[0:K, 3:6]
    jacT = work[0:K, 6:9]  # row j: column j of the point's Jacobian
    S = work[K:K + 24, 0:3]
    R = S[0:3]
    R2 = S[3:6]
    o = S[6]
    w = S[7]
    al = S[8]
    ao = S[9]
    tmp = S[10]
    tmp2 = S[11]
    r = S[12]
    x = S[13]
    acc = S[14]
    col = S[15]
    a = S[16]
    tip = S[17]
    for i in range(3):
        for j in range(3):
            R[i, j] = 1.0 if i == j else 0.0
        o[i] = 0.0
        w[i] = 0.0
        al[i] = 0.0
        ao[i] = 0.0
    for i in range(K):
        c[i] = 0.0
        tau[i] = 0.0
        for j in range(K):
            M[i, j] = 0.0
    for i in range(n):
        for kind in range(2 if spatial else 1):
            j = i if kind == 0 else n + i
            for d in range(3):
                a[d] = R[d, 1] if kind == 0 else -R[d, 0]
                axes[j, d] = a[d]
                orig[j, d] = o[d]
            _cross(w, a, tmp)
            for d in range(3):
                al[d] += tmp[d] * qd[j]
                w[d] += a[d] * qd[j]
            _rot_local(R, 1 if kind == 0 else 3, q[j], R2)
            for d in range(3):
                for e in range(3):
                    R[d, e] = R2[d, e]
        for last in range(2):
            # last = 0: the link's midpoint mass; last = 1: the link's end (next joint / tip)
            frac = 0.5 if last == 0 else 1.0
            for d in range(3):
                r[d] = R[d, 2] * lk * frac
                x[d] = o[d] + r[d]
            _cross(al, r, tmp)
            _cross(w, r, tmp2)
            _cross(w, tmp2, col)
            for d in range(3):
                acc[d] = ao[d] + tmp[d] + col[d]
            if last == 1 and i < n - 1:
                for d in range(3):
                    ao[d] = acc[d]
                    o[d] = x[d]
                continue
            if last == 1:
                mass = m_tip
                f0_ = ftip[0] + m_tip * grav[0]
                f1_ = ftip[1] + m_tip * grav[1]
                f2_ = ftip[2] + m_tip * grav[2]
                for d in range(3):
                    tip[d] = x[d]
            else:
                mass = mk
                sw = mk if self_w else 0.0
                f0_ = sw * grav[0]
                f1_ = sw * grav[1]
                f2_ = sw * grav[2]
            # Jacobian columns a_j x (x - o_j) of the joints that move this point
            for j in range(K):
                moves = (j < n and j <= i) or (j >= n and (j - n) <= i)
                if moves:
                    d0 = x[0] - orig[j, 0]
                    d1 = x[1] - orig[j, 1]
                    d2 = x[2] - orig[j, 2]
                    jacT[j, 0] = axes[j, 1] * d2 - axes[j, 2] * d1
                    jacT[j, 1] = axes[j, 2] * d0 - axes[j, 0] * d2
                    jacT[j, 2] = axes[j, 0] * d1 - axes[j, 1] * d0
                else:
                    jacT[j, 0] = 0.0
                    jacT[j, 1] = 0.0
                    jacT[j, 2] = 0.0
            for a_ in range(K):
                ja0 = jacT[a_, 0]
                ja1 = jacT[a_, 1]
                ja2 = jacT[a_, 2]
                c[a_] += mass * (ja0 * acc[0] + ja1 * acc[1] + ja2 * acc[2])
                tau[a_] += ja0 * f0_ + ja1 * f1_ + ja2 * f2_
                for b_ in range(a_, K):
                    M[a_, b_] += mass * (ja0 * jacT[b_, 0] + ja1 * jacT[b_, 1] + ja2 * jacT[b_, 2])
    for a_ in range(K):
        for b_ in range(a_):
            M[a_, b_] = M[b_, a_]


@njit(cache=True, error_model="numpy")
def planar_terms(q, qd, par, grav, ftip, M, c, tau, work):
    """:func:`chain_terms` for the planar chain, in the x-z plane with scalar arithmetic.

    With absolute angles ``phi_k = sum_{j<=k} q_j`` and ``e(phi) = (sin phi, cos phi)``, a
    point at distance ``s`` along link ``i`` has ``d r / d q_j = sum_{k=j..i} w_k e'(phi_k)``
    (``w_k = l`` before link ``i``, ``s`` on it) and, at ``q'' = 0``, the acceleration
    ``-sum_{k<=i} w_k phi_k'^2 e(phi_k)``. Same results as the general recursion (tested),
    about four times faster.
    """
    n = q.shape[0]
    lk = par[L.LT] / n
    mk = par[L.MT] / n
    m_tip = par[L.TIP_MASS]
    sw = mk if par[L.SELF_WEIGHT] > 0.5 else 0.0
    # columns of work: 0 cos(phi_k), 1 sin(phi_k), 2-3 the Jacobian column of the point
    phi = 0.0
    for i in range(n):
        phi += q[i]
        work[i, 0] = math.cos(phi)
        work[i, 1] = math.sin(phi)
        c[i] = 0.0
        tau[i] = 0.0
        for j in range(n):
            M[i, j] = 0.0
    acc_x = 0.0  # velocity-product acceleration of the current link's base joint
    acc_z = 0.0
    phid = 0.0
    for i in range(n):
        phid += qd[i]
        w2 = phid * phid
        for last in range(2):
            s = 0.5 * lk if last == 0 else lk
            ax = acc_x - s * w2 * work[i, 1]
            az = acc_z - s * w2 * work[i, 0]
            if last == 1 and i < n - 1:
                acc_x = ax
                acc_z = az
                continue
            if last == 1:
                mass = m_tip
                fx = ftip[0] + m_tip * grav[0]
                fz = ftip[2] + m_tip * grav[2]
            else:
                mass = mk
                fx = sw * grav[0]
                fz = sw * grav[2]
            work[i, 2] = s * work[i, 0]
            work[i, 3] = -s * work[i, 1]
            for j in range(i - 1, -1, -1):
                work[j, 2] = work[j + 1, 2] + lk * work[j, 0]
                work[j, 3] = work[j + 1, 3] - lk * work[j, 1]
            for j in range(i + 1):
                c[j] += mass * (work[j, 2] * ax + work[j, 3] * az)
                tau[j] += work[j, 2] * fx + work[j, 3] * fz
                for k in range(j + 1):
                    M[j, k] += mass * (work[j, 2] * work[k, 2] + work[j, 3] * work[k, 3])
    for j in range(n):
        for k in range(j + 1, n):
            M[j, k] = M[k, j]


@njit(cache=True, error_model="numpy")
def make_work(K: int) -> np.ndarray:
    """Scratch array for :func:`chain_terms`."""
    return np.zeros((K + 24, 9))


@njit(cache=True, error_model="numpy")
def gas_storage(theta: float, P: float, par) -> float:
    """Energy stored in one closed chamber, relative to the atmosphere.

    With no inflow or outflow, (3) conserves ``P V`` and (5) applies the torque
    ``(P - Patm) A r h(theta)`` per bending joint; the storage whose decrease equals
    that torque's work is ``W = -P V (L + L^2 / 2) + Patm V L`` with ``L = log(V / V0)``.
    To first order in ``L`` this is the paper's ``Phi`` of (2); the second-order term
    makes the model's energy balance exact (``docs/model.md``).

    Parameters
    ----------
    theta : float
        Bending (rad), which sets the chamber volume ``V = V0 + A r theta``.
    P : float
        Absolute chamber pressure.
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).

    Returns
    -------
    float
        ``W`` (model energy units).
    """
    A = par[L.AREA]
    r = par[L.RAD]
    V0 = par[L.V0]
    V = V0 + A * r * theta
    Lg = math.log(V / V0)
    return -P * V * (Lg + 0.5 * Lg * Lg) + par[L.PATM] * V * Lg


# --- Python conveniences ------------------------------------------------------------------


def mass_matrix(par: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``M(q)`` of the link chain (planar or spatial per ``par``), for tests and analysis.

    Parameters
    ----------
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).
    q : ndarray
        Joint angles (``n`` planar, ``2n`` spatial).

    Returns
    -------
    ndarray (K, K)
        ``M(q)``, symmetric positive definite.
    """
    q = np.asarray(q, dtype=float)
    K = q.shape[0]
    M = np.zeros((K, K))
    c = np.zeros(K)
    tau = np.zeros(K)
    chain_terms(q, np.zeros(K), par, np.zeros(3), np.zeros(3), M, c, tau, make_work(K))
    return M


# --- flat forms for the hot path ---------------------------------------------------------------
# The same arithmetic as planar_terms / chain_terms, in the fixed layout of one flat scratch
# array: no array views, no 2-D arrays, no scratch tuples, so that numba's reference counting
# stays out of the tick (three quarters of the loop's time before, bench/README.md). The forms
# above stay the reference (equilibrium, energy, the 3D view) and the tests hold the two equal.
# Layout (offsets into ``ws``): M at oM (K*K, row-major), c at oc, tau at oc + K, and a work
# area at ow (planar: 4 per link; spatial: joint axes, origins and Jacobian columns, 9 per joint).


@kernel(inline="always")
def planar_flat(src, osrc, n, par, gx, fx, fz, ws, oM, oc, ow):
    """:func:`planar_terms` with ``q = src[osrc:osrc+n]``, ``q' = src[osrc+n:osrc+2n]``, gravity ``(gx, 0, 0)``.

    ``M``, ``c`` and ``tau`` (``= ws[oc + n + i]``) of the planar chain into the flat scratch.
    """
    lk = par[L.LT] / n
    mk = par[L.MT] / n
    m_tip = par[L.TIP_MASS]
    sw = mk * par[L.SELF_WEIGHT]  # the flag is 1.0 or 0.0: branch-free for the tracer (kernelgen)
    ot = oc + n
    phi = 0.0
    for i in range(n):
        phi += src[osrc + i]
        ws[ow + 4 * i] = math.cos(phi)
        ws[ow + 4 * i + 1] = math.sin(phi)
        ws[oc + i] = 0.0
        ws[ot + i] = 0.0
        for j in range(n):
            ws[oM + i * n + j] = 0.0
    acc_x = 0.0
    acc_z = 0.0
    phid = 0.0
    for i in range(n):
        phid += src[osrc + n + i]
        w2 = phid * phid
        for last in range(2):
            s = 0.5 * lk if last == 0 else lk
            ax = acc_x - s * w2 * ws[ow + 4 * i + 1]
            az = acc_z - s * w2 * ws[ow + 4 * i]
            if last == 1 and i < n - 1:
                acc_x = ax
                acc_z = az
                continue
            if last == 1:
                mass = m_tip
                fxx = fx + m_tip * gx
                fzz = fz
            else:
                mass = mk
                fxx = sw * gx
                fzz = 0.0
            ws[ow + 4 * i + 2] = s * ws[ow + 4 * i]
            ws[ow + 4 * i + 3] = -s * ws[ow + 4 * i + 1]
            for j in range(i - 1, -1, -1):
                ws[ow + 4 * j + 2] = ws[ow + 4 * (j + 1) + 2] + lk * ws[ow + 4 * j]
                ws[ow + 4 * j + 3] = ws[ow + 4 * (j + 1) + 3] - lk * ws[ow + 4 * j + 1]
            for j in range(i + 1):
                jx = ws[ow + 4 * j + 2]
                jz = ws[ow + 4 * j + 3]
                ws[oc + j] += mass * (jx * ax + jz * az)
                ws[ot + j] += jx * fxx + jz * fzz
                for k in range(j + 1):
                    ws[oM + j * n + k] += mass * (jx * ws[ow + 4 * k + 2] + jz * ws[ow + 4 * k + 3])
    for j in range(n):
        for k in range(j + 1, n):
            ws[oM + j * n + k] = ws[oM + k * n + j]


@kernel(inline="always")
def chain_flat(src, osrc, n, par, gx, gy, gz, fx, fy, fz, ws, oM, oc, ow):
    """:func:`chain_terms` of the spatial chain (``K = 2n``) in the flat layout, rotations in scalars.

    ``q = src[osrc:osrc+K]``, ``q' = src[osrc+K:osrc+2K]``; gravity ``(gx, gy, gz)`` and the tip
    force ``(fx, fy, fz)`` in the bending frame. Work per joint ``j``: axis at ``ow + 3j``,
    origin at ``ow + 3K + 3j``, Jacobian column at ``ow + 6K + 3j``.
    """
    K = 2 * n
    lk = par[L.LT] / n
    mk = par[L.MT] / n
    m_tip = par[L.TIP_MASS]
    sw = mk * par[L.SELF_WEIGHT]  # 1.0 or 0.0 (branch-free for the tracer)
    oax = ow
    oor = ow + 3 * K
    oj = ow + 6 * K
    ot = oc + K
    r00, r01, r02 = 1.0, 0.0, 0.0
    r10, r11, r12 = 0.0, 1.0, 0.0
    r20, r21, r22 = 0.0, 0.0, 1.0
    o0 = o1 = o2 = 0.0
    w0 = w1 = w2 = 0.0
    al0 = al1 = al2 = 0.0
    ao0 = ao1 = ao2 = 0.0
    for i in range(K):
        ws[oc + i] = 0.0
        ws[ot + i] = 0.0
        for j in range(K):
            ws[oM + i * K + j] = 0.0
    for i in range(n):
        for kind in range(2):
            j = i if kind == 0 else n + i
            if kind == 0:
                a0, a1, a2 = r01, r11, r21
            else:
                a0, a1, a2 = -r00, -r10, -r20
            ws[oax + 3 * j] = a0
            ws[oax + 3 * j + 1] = a1
            ws[oax + 3 * j + 2] = a2
            ws[oor + 3 * j] = o0
            ws[oor + 3 * j + 1] = o1
            ws[oor + 3 * j + 2] = o2
            qdj = src[osrc + K + j]
            # al += (w x a) q'_j ; w += a q'_j
            al0 += (w1 * a2 - w2 * a1) * qdj
            al1 += (w2 * a0 - w0 * a2) * qdj
            al2 += (w0 * a1 - w1 * a0) * qdj
            w0 += a0 * qdj
            w1 += a1 * qdj
            w2 += a2 * qdj
            c = math.cos(src[osrc + j])
            s = math.sin(src[osrc + j])
            if kind == 0:  # R @ Rot_y(q): columns x' = c x - s z, z' = s x + c z
                r00, r02 = c * r00 - s * r02, s * r00 + c * r02
                r10, r12 = c * r10 - s * r12, s * r10 + c * r12
                r20, r22 = c * r20 - s * r22, s * r20 + c * r22
            else:  # R @ Rot_x(-q): y' = c y - s z, z' = s y + c z
                r01, r02 = c * r01 - s * r02, s * r01 + c * r02
                r11, r12 = c * r11 - s * r12, s * r11 + c * r12
                r21, r22 = c * r21 - s * r22, s * r21 + c * r22
        for last in range(2):
            frac = 0.5 if last == 0 else 1.0
            rr0 = r02 * lk * frac
            rr1 = r12 * lk * frac
            rr2 = r22 * lk * frac
            x0 = o0 + rr0
            x1 = o1 + rr1
            x2 = o2 + rr2
            # acc = ao + al x r + w x (w x r)
            t0 = w1 * rr2 - w2 * rr1
            t1 = w2 * rr0 - w0 * rr2
            t2 = w0 * rr1 - w1 * rr0
            acc0 = ao0 + (al1 * rr2 - al2 * rr1) + (w1 * t2 - w2 * t1)
            acc1 = ao1 + (al2 * rr0 - al0 * rr2) + (w2 * t0 - w0 * t2)
            acc2 = ao2 + (al0 * rr1 - al1 * rr0) + (w0 * t1 - w1 * t0)
            if last == 1 and i < n - 1:
                ao0, ao1, ao2 = acc0, acc1, acc2
                o0, o1, o2 = x0, x1, x2
                continue
            if last == 1:
                mass = m_tip
                f0_ = fx + m_tip * gx
                f1_ = fy + m_tip * gy
                f2_ = fz + m_tip * gz
                ws[ow + 9 * K] = x0  # the tip position
                ws[ow + 9 * K + 1] = x1
                ws[ow + 9 * K + 2] = x2
            else:
                mass = mk
                f0_ = sw * gx
                f1_ = sw * gy
                f2_ = sw * gz
            for j in range(K):
                moves = (j < n and j <= i) or (j >= n and (j - n) <= i)
                if moves:
                    d0 = x0 - ws[oor + 3 * j]
                    d1 = x1 - ws[oor + 3 * j + 1]
                    d2 = x2 - ws[oor + 3 * j + 2]
                    b0 = ws[oax + 3 * j]
                    b1 = ws[oax + 3 * j + 1]
                    b2 = ws[oax + 3 * j + 2]
                    ws[oj + 3 * j] = b1 * d2 - b2 * d1
                    ws[oj + 3 * j + 1] = b2 * d0 - b0 * d2
                    ws[oj + 3 * j + 2] = b0 * d1 - b1 * d0
                else:
                    ws[oj + 3 * j] = 0.0
                    ws[oj + 3 * j + 1] = 0.0
                    ws[oj + 3 * j + 2] = 0.0
            for a_ in range(K):
                ja0 = ws[oj + 3 * a_]
                ja1 = ws[oj + 3 * a_ + 1]
                ja2 = ws[oj + 3 * a_ + 2]
                ws[oc + a_] += mass * (ja0 * acc0 + ja1 * acc1 + ja2 * acc2)
                ws[ot + a_] += ja0 * f0_ + ja1 * f1_ + ja2 * f2_
                for b_ in range(a_, K):
                    ws[oM + a_ * K + b_] += mass * (ja0 * ws[oj + 3 * b_] + ja1 * ws[oj + 3 * b_ + 1]
                                                    + ja2 * ws[oj + 3 * b_ + 2])
    for a_ in range(K):
        for b_ in range(a_):
            ws[oM + a_ * K + b_] = ws[oM + b_ * K + a_]
