"""The closed loop as a SciPy user would write it: numpy plant, Python law, ``solve_ivp``.

An independent re-implementation of what :func:`softpneu.simulate.simulate` runs for the
IDA-PBC laws (16) (planar) and (63) (spatial), used for two things:

* a **speed baseline** for ``bench/bench_sim.py``;
* a **correctness cross-check** of the compiled model: it shares no code with
  ``softpneu`` except :class:`~softpneu.params.Params` (for the numbers; the gain defaults
  are copied from ``softpneu/controllers/base.py``). The planar link chain is written in
  closed form (cumulative angles), the spatial one with rotation matrices and the velocity
  terms ``J'(q, q') q'`` by complex-step differentiation of the Jacobian, not by the
  compiled code's recursive accelerations.

Plant (Section 2, as ``softpneu`` models it): ``n`` equal links with point masses at their
midpoints (plus an optional tip mass), ``M(q) q'' + c(q, q') = -k q - (D0 + D1 q'^2) q'
+ (sum_ch P_ch - Patm) A r h(theta) G + J_tip^T f_tip + gravity + sigma``, with
``h(theta) = 1 + log(1 + A r theta / V0)`` on the bending joints, the tip force ``f0``
along the rest axis (+z) at the tip, and per chamber (3):
``P' = (-P A r theta' + (u - delta'(P)) R_s T) / V``, ``V = V0 + A r theta``, where the
constant exhaust ``delta'`` fades linearly to zero over ``exhaust_band`` above ``Patm``.
Spatial: two chambers, both in-plane and out-of-plane joints get stiffness and damping, the
pressure torque is ``(P1 + P2 - 2 Patm) A r h`` on the in-plane joints, and the bending plane
``phi`` (a state) follows the orientation (1) of the pressures, ``phi' = (phi_s - phi)/phi_tau``
(docs/model.md); gravity, if any, acts in the plane turned by ``phi``.

Loop: at each tick ``t_k = k dt`` measure, step the discrete-time law and observers, clip
the command to ``[u_min, u_max]``, then ``solve_ivp`` over ``[t_k, t_k + dt]`` with the
command held (zero-order hold).

Run ``python bench/baseline_solve_ivp.py --help``; with no options it runs the planar
scenario (theta* = 0.5, f0 = 2, 2 s) and compares it with ``simulate``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from softpneu.params import Params, preset

S3 = math.sqrt(3.0)
EPS_CS = 1e-30  # complex-step increment


# --------------------------------------------------------------------------------------------
# plant
# --------------------------------------------------------------------------------------------


def h_theta(theta: float, p: Params) -> float:
    return 1.0 + math.log(max(1.0 + p.A * p.r * theta / p.V0, 1e-9))


def exhaust(P: float, p: Params) -> float:
    """Constant outflow delta' of Assumption 4, faded to zero over ``exhaust_band`` above Patm."""
    if p.exhaust != "constant":
        raise NotImplementedError("the baseline models the constant exhaust only")
    fade = (P - p.Patm) / p.exhaust_band
    return p.delta_e * min(max(fade, 0.0), 1.0)


def orientation(P1: float, P2: float, p: Params) -> tuple[float, float, float]:
    """``phi_s = atan2(sqrt3 (p2 - p1), p1 + p2 + reg)`` (gauge, clipped at 0) and its gradient."""
    g1 = max(P1 - p.Patm, 0.0)
    g2 = max(P2 - p.Patm, 0.0)
    yy = S3 * (g2 - g1)
    xx = g1 + g2 + p.phi_reg
    den = xx * xx + yy * yy
    d1 = (-S3 * xx - yy) / den if P1 > p.Patm else 0.0
    d2 = (S3 * xx - yy) / den if P2 > p.Patm else 0.0
    return math.atan2(yy, xx), d1, d2


class PlanarChain:
    """Closed-form planar chain: joint angles cumulate, ``phi_k = q_1 + ... + q_k``."""

    def __init__(self, p: Params) -> None:
        n = p.n
        self.n = n
        self.l = p.l_T / n
        self.m = p.m_T / n
        A = np.tril(np.full((n, n), self.l), -1) + np.eye(n) * (self.l / 2)  # midpoints
        self.A = np.vstack([A, np.full((1, n), self.l)])  # last row: the tip
        self.T = np.tril(np.ones((n, n)))  # d phi / d q
        self.mass = np.append(np.full(n, self.m), p.tip_mass)

    def terms(self, q: np.ndarray, qd: np.ndarray, grav: np.ndarray, ftip: np.ndarray, self_w: bool):
        phi = self.T @ q
        phid = self.T @ qd
        s, c = np.sin(phi), np.cos(phi)
        Jx = (self.A * c) @ self.T  # rows: points (midpoints, tip), columns: joints
        Jz = (-self.A * s) @ self.T
        ax = -self.A @ (s * phid**2)  # accelerations at q'' = 0
        az = -self.A @ (c * phid**2)
        mw = self.mass[:, None]
        M = (Jx * mw).T @ Jx + (Jz * mw).T @ Jz
        cvec = Jx.T @ (self.mass * ax) + Jz.T @ (self.mass * az)
        fx = np.zeros(self.n + 1)
        fz = np.zeros(self.n + 1)
        if self_w:
            fx[: self.n] = self.m * grav[0]
            fz[: self.n] = self.m * grav[2]
        fx[-1] = ftip[0] + self.mass[-1] * grav[0]
        fz[-1] = ftip[2] + self.mass[-1] * grav[2]
        tau = Jx.T @ fx + Jz.T @ fz
        return M, cvec, tau


def _kin3d(q: np.ndarray, n: int, l: float, moves: np.ndarray):
    """Jacobians ``J[p, j, :]`` of the n midpoints and the tip (``p = n``); works for complex ``q``.

    Link ``i`` turns about its own y by ``q_i`` (bending towards +x), then about its own -x
    by ``q_{n+i}`` (towards +y); the column of joint ``j`` for point ``p`` is
    ``axis_j x (x_p - origin_j)`` where the joint moves the point.
    """
    K = 2 * n
    dt = q.dtype
    R = np.eye(3, dtype=dt)
    o = np.zeros(3, dtype=dt)
    axes = np.empty((K, 3), dtype=dt)
    origins = np.empty((K, 3), dtype=dt)
    pts = np.empty((n + 1, 3), dtype=dt)
    for i in range(n):
        axes[i] = R[:, 1]
        origins[i] = o
        c, s = np.cos(q[i]), np.sin(q[i])
        R = R @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=dt)
        axes[n + i] = -R[:, 0]
        origins[n + i] = o
        c, s = np.cos(q[n + i]), np.sin(q[n + i])
        R = R @ np.array([[1, 0, 0], [0, c, s], [0, -s, c]], dtype=dt)
        pts[i] = o + R[:, 2] * (l / 2)
        o = o + R[:, 2] * l
    pts[n] = o
    J = np.cross(axes[None, :, :], pts[:, None, :] - origins[None, :, :])
    return J * moves[:, :, None]


class SpatialChain:
    """Spatial chain, two joints per link; ``c = sum m J^T (J' q')`` with ``J'`` by complex step."""

    def __init__(self, p: Params) -> None:
        n = self.n = p.n
        self.l = p.l_T / n
        self.m = p.m_T / n
        self.mass = np.append(np.full(n, self.m), p.tip_mass)
        last = np.append(np.arange(n), n - 1)  # the last link that moves point p
        self.moves = (np.arange(2 * n)[None, :] % n <= last[:, None]).astype(float)

    def terms(self, q: np.ndarray, qd: np.ndarray, grav: np.ndarray, ftip: np.ndarray, self_w: bool):
        Jc = _kin3d(q + 1j * EPS_CS * qd, self.n, self.l, self.moves)  # J(q + i eps q'): Im/eps = J'
        J = Jc.real
        acc = np.einsum("pkd,k->pd", Jc.imag / EPS_CS, qd)  # accelerations at q'' = 0
        M = np.einsum("p,pjd,pkd->jk", self.mass, J, J)
        cvec = np.einsum("p,pjd,pd->j", self.mass, J, acc)
        f = np.outer(self.mass, grav) if self_w else np.zeros((self.n + 1, 3))
        f[-1] = ftip + self.mass[-1] * grav
        tau = np.einsum("pjd,pd->j", J, f)
        return M, cvec, tau


@dataclass
class Plant:
    """The plant's right-hand side in plain numpy."""

    p: Params
    spatial: bool
    chain: object = field(init=False)

    def __post_init__(self) -> None:
        if self.p.actuator != "flow":
            raise NotImplementedError("the baseline models the ideal flow actuator only")
        self.n = self.p.n
        self.K = 2 * self.n if self.spatial else self.n
        self.nch = 2 if self.spatial else 1
        self.chain = SpatialChain(self.p) if self.spatial else PlanarChain(self.p)
        self.nfev = 0

    def x0(self) -> np.ndarray:
        """``[q, q', P1]`` planar, ``[q, q', P1, P2, phi]`` spatial; straight, at rest, at Patm."""
        x = np.zeros(2 * self.K + (3 if self.spatial else 1))
        x[2 * self.K:2 * self.K + self.nch] = self.p.Patm
        return x

    def phi_rate(self, x: np.ndarray) -> float:
        """The bending plane ``phi`` follows the orientation (1) of the pressures with lag ``phi_tau``."""
        K = self.K
        phis = orientation(x[2 * K], x[2 * K + 1], self.p)[0]
        return (phis - x[2 * K + 2]) / self.p.phi_tau

    def pressure_rates(self, x: np.ndarray, uin: np.ndarray) -> np.ndarray:
        p, K, n = self.p, self.K, self.n
        theta = x[:n].sum()
        thetad = x[K:K + n].sum()
        V = p.V0 + p.A * p.r * theta
        P = x[2 * K:2 * K + self.nch]
        return np.array([(-P[ch] * p.A * p.r * thetad + (uin[ch] - exhaust(P[ch], p)) * p.RsT) / V
                         for ch in range(self.nch)])

    def rhs(self, t: float, x: np.ndarray, uin: np.ndarray) -> np.ndarray:
        self.nfev += 1
        p, K, n = self.p, self.K, self.n
        q, qd, P = x[:K], x[K:2 * K], x[2 * K:2 * K + self.nch]
        theta = q[:n].sum()
        phi = x[2 * K + 2] if self.spatial else 0.0
        grav = np.array([-p.g * math.cos(phi), p.g * math.sin(phi), 0.0])
        ftip = np.array([0.0, 0.0, p.f0])
        M, cvec, tau = self.chain.terms(q, qd, grav, ftip, p.self_weight)
        b = -cvec - p.k * q - (p.D0 + p.D1 * qd**2) * qd + tau
        b[:n] += (P - p.Patm).sum() * p.A * p.r * h_theta(theta, p)
        if p.sigma_amp != 0.0:
            b += p.sigma_amp * np.sin(2 * math.pi * p.sigma_freq * t + np.arange(K))
        qdd = np.linalg.solve(M, b)
        dphi = [self.phi_rate(x)] if self.spatial else []
        return np.concatenate([qd, qdd, self.pressure_rates(x, uin), dphi])

    def measure(self, t: float, x: np.ndarray, uin: np.ndarray) -> dict[str, float]:
        K, n = self.K, self.n
        y = dict(t=t, theta=x[:n].sum(), theta_dot=x[K:K + n].sum(), P1=x[2 * K], P2=self.p.Patm,
                 gamma=0.0, gamma_dot=0.0)
        if self.spatial:
            y["P2"] = x[2 * K + 1]
            y["gamma"] = x[2 * K + 2] + x[n:K].sum()
            y["gamma_dot"] = self.phi_rate(x) + x[K + n:2 * K].sum()
        return y


# --------------------------------------------------------------------------------------------
# control laws (16) and (63) with the discrete-time observers (17), (22), (49)
# --------------------------------------------------------------------------------------------


def clip(u: float, p: Params) -> float:
    return min(max(u, p.u_min), p.u_max)


def dist_target(th: float, thd: float, gauge: float, p: Params) -> float:
    """Mean over the bending joints of what (17) drives G^dagger delta0_hat towards (q_i' = theta'/n)."""
    qd = thd / p.n
    return gauge * p.A * p.r * h_theta(th, p) - p.k * th / p.n - p.D0 * qd - p.D1 * qd**3


def beta(P: float, th: float, alpha_p: float, p: Params) -> float:
    """beta'(P, theta) = -alpha'/(R_s T) V P of (22)."""
    return -alpha_p / p.RsT * (p.V0 + p.A * p.r * th) * P


class IdaPbc:
    """Law (16), planar."""

    defaults = dict(kp=0.5, km=2.5, ki=30.0, alpha=4.0, alpha_p=2.5)

    def __init__(self, p: Params, gains: dict[str, float]) -> None:
        self.p = p
        self.g = {**self.defaults, **gains}

    def init(self, y: dict[str, float]) -> None:
        self.mean_hat = 0.0
        self.d_hat = -beta(y["P1"], y["theta"], self.g["alpha_p"], self.p)

    def step(self, y: dict[str, float], sp: tuple[float, float], dt: float) -> np.ndarray:
        p, g = self.p, self.g
        th, thd, P = y["theta"], y["theta_dot"], y["P1"]
        V = p.V0 + p.A * p.r * th
        h = h_theta(th, p)
        d_tilde = self.d_hat + beta(P, th, g["alpha_p"], p)
        zeta = -p.k * th / p.n - g["kp"] * (sp[0] - th) - self.mean_hat + (P - p.Patm) * p.A * p.r * h
        lam = (P - p.Patm) * p.A**2 * p.r**2 / V - p.k / p.n + g["kp"]
        u = (d_tilde + P * p.A * p.r * thd / p.RsT - g["ki"] * V / p.RsT * zeta
             - V / p.RsT * (1 + g["km"] * lam) / (g["km"] * p.A * p.r * h) * thd)
        u = clip(u, p)
        target = dist_target(th, thd, P - p.Patm, p)
        self.mean_hat += (1 - math.exp(-g["alpha"] * dt)) * (target - self.mean_hat)
        self.d_hat += dt * g["alpha_p"] * (u - d_tilde)
        return np.array([u, 0.0])


class IdaPbc3d:
    """Law (63), spatial, with ``u1`` re-derived from (57)-(61) (reading note 5)."""

    defaults = dict(kp=0.5, km=2.5, ki=20.0, kI=20.0, alpha=4.0, alpha_p=2.5)

    def __init__(self, p: Params, gains: dict[str, float]) -> None:
        self.p = p
        self.g = {**self.defaults, **gains}

    def init(self, y: dict[str, float]) -> None:
        self.mean_hat = 0.0
        self.d1 = -beta(y["P1"], y["theta"], self.g["alpha_p"], self.p)
        self.d2 = -beta(y["P2"], y["theta"], self.g["alpha_p"], self.p)

    def step(self, y: dict[str, float], sp: tuple[float, float], dt: float) -> np.ndarray:
        p, g = self.p, self.g
        th, thd, ga, P1, P2 = y["theta"], y["theta_dot"], y["gamma"], y["P1"], y["P2"]
        V = p.V0 + p.A * p.r * th
        h = h_theta(th, p)
        dt1 = self.d1 + beta(P1, th, g["alpha_p"], p)
        dt2 = self.d2 + beta(P2, th, g["alpha_p"], p)
        gauge = P1 + P2 - 2 * p.Patm
        vs = -p.k * th / p.n - g["kp"] * (sp[0] - th) - self.mean_hat + gauge * p.A * p.r * h  # (52)
        lam = gauge * p.A**2 * p.r**2 / V - p.k / p.n + g["kp"]
        Gam = (1 + g["km"] * lam) / (g["km"] * p.A * p.r * h)
        S = P1 + P2
        X = (-g["kI"] * (sp[1] - ga) * S * S - g["ki"] * vs * (P1 - P2) + Gam * thd * P2) / S
        P1_rate = -Gam * thd + X - g["ki"] * vs  # (59)
        P2_rate = -X - g["ki"] * vs
        u1 = clip(dt1 + (V * P1_rate + P1 * p.A * p.r * thd) / p.RsT, p)
        u2 = clip(dt2 + (V * P2_rate + P2 * p.A * p.r * thd) / p.RsT, p)
        target = dist_target(th, thd, gauge, p)
        self.mean_hat += (1 - math.exp(-g["alpha"] * dt)) * (target - self.mean_hat)
        self.d1 += dt * g["alpha_p"] * (u1 - dt1)
        self.d2 += dt * g["alpha_p"] * (u2 - dt2)
        return np.array([u1, u2])


# --------------------------------------------------------------------------------------------
# the loop
# --------------------------------------------------------------------------------------------


@dataclass
class BaselineResult:
    t: np.ndarray
    theta: np.ndarray
    gamma: np.ndarray
    u: np.ndarray  # (ticks, 2)
    P: np.ndarray  # (ticks, 2)
    final_state: np.ndarray
    wall_time: float
    nfev: int
    method: str


def run(params: Params, plant: str, setpoint: tuple[float, float], duration: float, *, gains: dict | None = None,
        rate: float = 1000.0, method: str = "DOP853", rtol: float = 1e-8, atol: float = 1e-10,
        reuse_step: bool = True) -> BaselineResult:
    """The closed loop of ``simulate(params, Controller("idapbc", plant, gains), setpoint, duration)``.

    ``reuse_step`` passes the last accepted step size of one tick as ``first_step`` of the
    next (what a careful user does to spare ``solve_ivp`` its initial step search).
    """
    spatial = plant == "spatial"
    pl = Plant(params, spatial)
    law = (IdaPbc3d if spatial else IdaPbc)(params, gains or {})
    dt = 1.0 / rate
    nticks = int(round(duration * rate))
    x = pl.x0()
    uin = np.zeros(2)
    law.init(pl.measure(0.0, x, uin))
    T = np.empty(nticks)
    TH = np.empty(nticks)
    GA = np.empty(nticks)
    U = np.empty((nticks, 2))
    PP = np.empty((nticks, 2))
    first = None
    t0 = time.perf_counter()
    for k in range(nticks):
        t = k * dt
        y = pl.measure(t, x, uin)
        u = law.step(y, setpoint, dt)
        uin = np.array([clip(u[0], params), clip(u[1], params) if spatial else 0.0])
        T[k], TH[k], GA[k], U[k], PP[k] = t, y["theta"], y["gamma"], u, (y["P1"], y["P2"])
        kw = dict(first_step=first) if (reuse_step and first) else {}
        sol = solve_ivp(pl.rhs, (t, t + dt), x, method=method, rtol=rtol, atol=atol, args=(uin,), **kw)
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed at t = {t:.4g}: {sol.message}")
        x = sol.y[:, -1].copy()
        if reuse_step and len(sol.t) >= 3:
            first = float(sol.t[-2] - sol.t[-3])  # the last untruncated step
    wall = time.perf_counter() - t0
    return BaselineResult(T, TH, GA, U, PP, x, wall, pl.nfev, method)


# --------------------------------------------------------------------------------------------
# command line: compare with simulate
# --------------------------------------------------------------------------------------------

SCENARIOS = {
    "planar": (lambda: preset("paper-sim").replace(f0=2.0), "planar", (0.5, 0.0)),
    "spatial": (lambda: preset("paper-sim").replace(f0=2.0), "spatial", (0.5, 0.3)),
    "planar-n10": (lambda: preset("paper-sim").replace(f0=2.0, n=10), "planar", (0.5, 0.0)),
}


def compare(case: str, duration: float, method: str, rtol: float, atol: float,
            integrators: tuple[str, ...] = ("ros2", "rk4")) -> dict[str, object]:
    """Run the baseline and ``simulate`` on one scenario; max |theta| and final-state differences."""
    from softpneu.controllers import Controller
    from softpneu.simulate import simulate

    make, plant, sp = SCENARIOS[case]
    params = make()
    base = run(params, plant, sp, duration, method=method, rtol=rtol, atol=atol)
    out: dict[str, object] = dict(case=case, duration=duration, method=method, wall=base.wall_time, nfev=base.nfev,
                                  final_theta=float(base.theta[-1]))
    K = 2 * params.n if plant == "spatial" else params.n
    nch = 2 if plant == "spatial" else 1
    for integ in integrators:
        res = simulate(params, Controller("idapbc", plant), sp, duration, integrator=integ)
        xf = res.meta["final_state"]
        out[integ] = dict(
            max_theta=float(np.max(np.abs(res["theta"] - base.theta))),
            max_gamma=float(np.max(np.abs(res["gamma"] - base.gamma))),
            final_q=float(np.max(np.abs(xf[:K] - base.final_state[:K]))),
            final_theta=float(abs(xf[:params.n].sum() - base.final_state[:params.n].sum())),
            final_P=float(np.max(np.abs(xf[2 * K:2 * K + nch] - base.final_state[2 * K:2 * K + nch]))),
            final_phi=float(abs(xf[-1] - base.final_state[-1])) if plant == "spatial" else 0.0,
        )
    return out


def survey(case: str, duration: float, methods: list[str], tols: list[tuple[float, float]]) -> None:
    """Markdown table: each solve_ivp method and tolerance, its speed and its error against simulate(rk4)."""
    from softpneu.controllers import Controller
    from softpneu.simulate import simulate

    make, plant, sp = SCENARIOS[case]
    params = make()
    ref = simulate(params, Controller("idapbc", plant), sp, duration, integrator="rk4")
    K = 2 * params.n if plant == "spatial" else params.n
    print(f"{case}, {duration:g} s, against simulate(rk4, {ref.meta['substeps']} sub-steps per tick)\n")
    print("| method | rtol | atol | x real time | rhs calls per tick | max abs dtheta(t) | final max abs dq |")
    print("|---|---|---|---|---|---|---|")
    for m in methods:
        for rtol, atol in tols:
            r = run(params, plant, sp, duration, method=m, rtol=rtol, atol=atol)
            print(f"| {m} | {rtol:g} | {atol:g} | {duration / r.wall_time:.3g} | {r.nfev / len(r.t):.1f} | "
                  f"{np.max(np.abs(r.theta - ref['theta'])):.2e} | "
                  f"{np.max(np.abs(r.final_state[:K] - ref.meta['final_state'][:K])):.2e} |", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--case", choices=sorted(SCENARIOS), default="planar")
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--method", default="DOP853", help="solve_ivp method: DOP853, RK45, Radau, BDF, LSODA")
    ap.add_argument("--rtol", type=float, default=1e-8)
    ap.add_argument("--atol", type=float, default=1e-10)
    ap.add_argument("--survey", action="store_true",
                    help="try DOP853, RK45, Radau, BDF, LSODA at two tolerances (RK45/DOP853 skipped for n=10)")
    a = ap.parse_args(argv)
    if a.survey:
        stiff = SCENARIOS[a.case][0]().n > 5
        methods = ["Radau", "BDF", "LSODA"] if stiff else ["DOP853", "RK45", "Radau", "BDF", "LSODA"]
        survey(a.case, a.duration, methods, [(1e-8, 1e-10), (1e-6, 1e-8)])
        return 0
    r = compare(a.case, a.duration, a.method, a.rtol, a.atol)
    print(f"{a.case}: {a.duration:g} s with {a.method} (rtol {a.rtol:g}, atol {a.atol:g}) in {r['wall']:.2f} s "
          f"wall, {r['nfev']} rhs calls, {a.duration / r['wall']:.3g}x real time")
    for integ in ("ros2", "rk4"):
        d = r[integ]
        print(f"  vs simulate({integ}): max|dtheta(t)| {d['max_theta']:.2e} rad, max|dgamma(t)| {d['max_gamma']:.2e}"
              f" rad, final |dq| {d['final_q']:.2e} rad, |dtheta| {d['final_theta']:.2e} rad,"
              f" |dP| {d['final_P']:.2e} bar, |dphi| {d['final_phi']:.2e} rad")
    return 0


if __name__ == "__main__":
    sys.exit(main())
