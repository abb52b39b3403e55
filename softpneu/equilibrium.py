"""Static equilibria of the plant: the pressures a setpoint needs, and whether it is reachable."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import fsolve

from . import model, pneumatics
from .errors import InputError
from .jit import interpreted, tiered
from .params import Params

__all__ = ["Equilibrium", "SetpointError", "equilibrium", "check_setpoint", "THETA_MAX"]

THETA_MAX = math.pi / 2
#: The chain's terms for the equilibrium solve (:func:`softpneu.jit.tiered`).
_CHAIN = tiered(model.chain_terms, budget=0.5)


class SetpointError(InputError):
    """A setpoint the plant cannot reach; ``.field`` is ``theta`` or ``gamma``."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(field, message, text=f"setpoint {field}: {message}")


@dataclass(frozen=True)
class Equilibrium:
    q: np.ndarray  # joint angles (K,)
    P: np.ndarray  # absolute chamber pressures (nch,)

    @property
    def peak_pressure(self) -> float:
        return float(np.max(self.P))


def _phi_split(total_gauge: float, gamma: float, reg: float) -> tuple[float, float]:
    """Gauge pressures ``(p1, p2)`` with sum ``total_gauge`` whose orientation (1) is ``gamma``."""
    d = math.tan(gamma) * (total_gauge + reg) / math.sqrt(3.0)
    return (total_gauge - d) / 2.0, (total_gauge + d) / 2.0


def equilibrium(params: Params, spatial: bool, theta: float, gamma: float = 0.0) -> Equilibrium:
    """The rest configuration with ``sum q_i = theta`` and the pressures that hold it.

    Solves ``k q_i - tau_ext,i(q) = (p_1 + p_2) A r h(theta)`` on the bending joints (and
    ``k q_j = tau_ext,j`` out of plane) with the tip force, tip mass and weight of
    ``params``; the time-varying part sigma is left out.

    Parameters
    ----------
    params : Params
        The model.
    spatial : bool
        The spatial plant (two chambers, bending plane free) instead of the planar one.
    theta : float
        The total bending ``sum q_i`` (rad).
    gamma : float
        The bending-plane angle (rad, spatial plant).

    Returns
    -------
    Equilibrium
        The joint angles and the chamber pressures that hold them.
    """
    par = params.to_array(spatial)
    n = params.n
    K = 2 * n if spatial else n
    M = np.zeros((K, K))
    c = np.zeros(K)
    tau = np.zeros(K)
    # a process that checks one setpoint need not compile the model's kernels (seconds; the tick has its
    # own flat copy of the model): interpreted at first, compiled once a process has spent _CHAIN.budget on it
    chain_terms, h_of_theta = _CHAIN, interpreted(model.h_of_theta)
    work = interpreted(model.make_work)(K)

    def torques(q: np.ndarray, phi: float) -> np.ndarray:
        grav = np.array([-params.g * math.cos(phi), params.g * math.sin(phi), 0.0])
        chain_terms(q, np.zeros(K), par, grav, np.array([0.0, 0.0, params.f0]), M, c, tau, work)
        return tau.copy()

    phi = gamma if spatial else 0.0

    def resid(z: np.ndarray) -> np.ndarray:
        q, pg = z[:K], z[K]
        th = float(np.sum(q[:n]))
        h = h_of_theta(th, params.A, params.r, params.V0)
        out = np.empty(K + 1)
        out[:K] = params.k * q - torques(q, phi)
        out[:n] -= pg * params.A * params.r * h
        out[K] = th - theta
        return out

    z0 = np.zeros(K + 1)
    z0[:n] = theta / n
    z0[K] = params.k * theta / n / (params.A * params.r)
    z, _info, ier, _msg = fsolve(resid, z0, full_output=True, xtol=1e-12)
    q = z[:K]
    pg = float(z[K])
    if spatial:
        p1, p2 = _phi_split(pg, gamma, params.phi_reg)
        # out-of-plane joints settle where gamma = phi + sum q_out; keep phi from the split
        P = np.array([p1, p2]) + params.Patm
    else:
        P = np.array([pg + params.Patm])
    return Equilibrium(q=q, P=P)


def check_setpoint(params: Params, spatial: bool, theta: float, gamma: float = 0.0) -> Equilibrium:
    """Validate a setpoint; :class:`SetpointError` names what makes it unreachable.

    The circuit only adds air, so theta* must be positive; the needle valve and the
    pressure regulator cannot exceed the supply P0 (reading note 8: the paper's ideal
    flow model has no such limit, so there only the geometry bounds theta*).

    Parameters
    ----------
    params : Params
        The model.
    spatial : bool
        The spatial plant (two chambers, bending plane free) instead of the planar one.
    theta : float
        theta* (rad).
    gamma : float
        gamma* (rad, spatial plant).

    Returns
    -------
    Equilibrium
        The setpoint's equilibrium, when it is reachable.
    """
    for name, v in (("theta", theta), ("gamma", gamma)):
        if not isinstance(v, (int, float)) or not math.isfinite(v):
            raise SetpointError(name, f"must be a finite number, got {v!r}")
    if not 0.0 < theta <= THETA_MAX:
        raise SetpointError("theta", f"{theta:g} rad is outside (0, {THETA_MAX:.4g}]: the chambers can only bend "
                            "the manipulator towards positive theta")
    if not spatial and gamma != 0.0:
        raise SetpointError("gamma", "the planar plant has no gamma; use the spatial plant")
    if spatial:
        lim = math.pi / 3
        if not -lim < gamma < lim:
            raise SetpointError("gamma", f"{gamma:g} rad is outside (-pi/3, pi/3): two chambers at 120 deg "
                                "cannot turn the bending plane further")
    eq = equilibrium(params, spatial, theta, gamma)
    if spatial and np.min(eq.P) < params.Patm - 1e-12:
        raise SetpointError("gamma", f"{gamma:g} rad needs a chamber below atmospheric pressure at theta={theta:g}")
    if params.actuator == "flow":
        par = params.to_array(spatial)
        for P in eq.P:
            need = interpreted(pneumatics.exhaust_flow)(float(P), par)
            if need > params.u_max:
                raise SetpointError("theta", f"{theta:g} rad needs an inflow of {need:.3g} to balance the exhaust "
                                    f"at {P:.3g} bar, above the valve's maximum u_max = {params.u_max:g}")
    if params.actuator != "flow" and eq.peak_pressure > params.P0:
        raise SetpointError("theta", f"{theta:g} rad needs {eq.peak_pressure:.3g} bar, above the supply "
                            f"P0 = {params.P0:g} bar")
    return eq
