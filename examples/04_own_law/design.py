"""The LQR of lqi.py, designed with python-control on the linearised plant.

The planar plant (4) of a preset, with the ideal flow actuator, is linearised at the equilibrium
of ``theta*`` by central differences of its right-hand side (``softpneu.plant.rhs``). Its joints
are reduced to one bending mode, ``q_i = theta / n`` (the measured ``theta = sum q_i``), which
leaves the states ``(theta, theta', P)`` the rig measures; an integrator of ``theta* - theta`` is
appended and ``control.lqr`` gives the state feedback. Run: ``python examples/04_own_law/design.py``.
"""

from __future__ import annotations

import numpy as np

from softpneu import layout as L
from softpneu.equilibrium import equilibrium
from softpneu.params import preset
from softpneu.plant import Plant, rhs


def reduced_model(preset_name: str = "prototype", theta: float = 0.15) -> tuple[np.ndarray, np.ndarray, float]:
    """``(A, B, u0)`` of ``(theta, theta', P)`` with the flow ``u`` at the equilibrium (``u0``: its flow)."""
    p = preset(preset_name).replace(actuator="flow")
    plant = Plant(p)
    par, n, K = plant.par, p.n, plant.K
    eq = equilibrium(p, False, theta)
    x0 = plant.initial_state()
    x0[:K], x0[2 * K] = eq.q, eq.P[0]
    N = x0.size

    def f(x: np.ndarray, u: float) -> np.ndarray:
        out = np.zeros(N)
        rhs(0.0, np.ascontiguousarray(x), 0, np.array([u, 0.0]), par, out, 0, plant.sc, False)
        return out

    # the flow that holds the equilibrium (the exhaust's outflow): dP/dt = 0
    u0, h = 0.0, 1e-9
    for _ in range(20):
        r = f(x0, u0)[2 * K]
        u0 -= r / ((f(x0, u0 + h)[2 * K] - f(x0, u0 - h)[2 * K]) / (2 * h))
    # lift (theta, theta', P) to the chain and project back: q_i = theta / n
    T = np.zeros((N, 3))
    T[:K, 0] = 1.0 / n
    T[K:2 * K, 1] = 1.0 / n
    T[2 * K, 2] = 1.0
    S = np.zeros((3, N))
    S[0, :K] = 1.0
    S[1, K:2 * K] = 1.0
    S[2, 2 * K] = 1.0
    A, B = np.zeros((3, 3)), np.zeros((3, 1))
    scale = np.array([1e-4, 1e-4, 1e-4])
    for j in range(3):
        dx = T[:, j] * scale[j]
        A[:, j] = S @ (f(x0 + dx, u0) - f(x0 - dx, u0)) / (2 * scale[j])
    du = 1e-3 * max(abs(u0), par[L.UMAX] * 1e-3, 1e-9)
    B[:, 0] = S @ (f(x0, u0 + du) - f(x0, u0 - du)) / (2 * du)
    return A, B, u0


def lqi_gains(preset_name: str = "prototype", theta: float = 0.15, q: tuple[float, ...] = (1.0, 0.01, 0.1, 40.0),
              r: float = 1e7) -> dict[str, float]:
    """The gains of lqi.py: ``control.lqr`` on ``(theta, theta', P, integral of the error)``."""
    import control

    A, B, _ = reduced_model(preset_name, theta)
    Aa = np.zeros((4, 4))
    Aa[:3, :3] = A
    Aa[3, 0] = -1.0  # d/dt int (theta* - theta) = -theta (deviations)
    Ba = np.vstack([B, [[0.0]]])
    Kx, _, _ = control.lqr(Aa, Ba, np.diag(q), np.array([[r]]))
    k = np.asarray(Kx).ravel()  # u = -k . (dtheta, theta', dP, z): K_theta = k0, K_d = k1, K_P = k2, K_I = -k3
    return {"K_theta": float(k[0]), "K_d": float(k[1]), "K_P": float(k[2]), "K_I": float(-k[3])}


if __name__ == "__main__":
    A, B, u0 = reduced_model()
    print("A =", np.array2string(A, precision=4), "\nB =", B.ravel(), f"\nequilibrium flow u0 = {u0:.4g}")
    print("LQR gains:", {k: f"{v:.4g}" for k, v in lqi_gains().items()})
