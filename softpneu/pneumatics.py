"""Pneumatics: pressure dynamics (3), exhaust outflow and the supply valve.

Flows are mass flows in the paper's units: a flow ``u`` changes a closed chamber's
pressure at ``u R_s T / V`` (3). The circuit of Fig. 1c can only add air, so every
flow command is clipped to ``[u_min, u_max]`` (reading note 10).
"""

from __future__ import annotations

import math

from . import layout as L
from .jit import kernel

__all__ = ["flow_ratio", "exhaust_flow", "valve_flow", "valve_scale", "clip_flow", "servo_target", "servo_move",
           "pressure_rate", "pressure_partials"]


@kernel(inline="always")
def flow_ratio(down: float, up: float, b: float) -> float:
    """Fraction of the choked flow through an orifice, ``psi`` (ISO 6358 form).

    1 while ``down / up <= b`` (choked, Assumption 1), falling elliptically to 0 as
    the pressure ratio approaches 1, and 0 when the downstream pressure is not lower.

    Parameters
    ----------
    down : float
        Downstream absolute pressure.
    up : float
        Upstream absolute pressure.
    b : float
        Critical pressure ratio.

    Returns
    -------
    float
        ``psi`` in [0, 1].
    """
    if up <= 0.0:
        return 0.0
    ratio = down / up
    if ratio <= b:
        return 1.0
    if ratio >= 1.0:
        return 0.0
    s = (ratio - b) / (1.0 - b)
    return math.sqrt(max(1.0 - s * s, 0.0))


@kernel(inline="always")
def exhaust_flow(P: float, par) -> float:
    """Outflow ``delta'`` through the fixed exhaust restrictor.

    ``constant``: the constant outflow of Assumption 4, faded linearly to zero over
    the last ``exhaust_band`` bar above atmospheric, since a vent cannot pull the
    chamber below the atmosphere (reading note 9). ``orifice``: ``C P psi(Patm/P)``,
    an outflow that grows with pressure (model mismatch for the observers).

    Parameters
    ----------
    P : float
        Absolute chamber pressure.
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).

    Returns
    -------
    float
        The outflow (model flow units).
    """
    Patm = par[L.PATM]
    if par[L.EXH_MODEL] < 0.5:
        fade = (P - Patm) / par[L.EXH_BAND]
        if fade >= 1.0:
            return par[L.EXH_FLOW]
        if fade <= 0.0:
            return 0.0
        return par[L.EXH_FLOW] * fade
    return par[L.EXH_C] * P * flow_ratio(Patm, P, par[L.CRIT])


@kernel
def valve_flow(s: float, P: float, par) -> float:
    """Inflow through the needle valve at servo position ``s`` in [0, 1] (Section 5.2).

    ``Q = C P0 rho0 psi(P / P0)`` with conductance ``C = C0 s``: choked while the
    chamber is below the critical ratio of the supply, less above it, none at or
    above the supply pressure.

    Parameters
    ----------
    s : float
        Servo position in [0, 1].
    P : float
        Absolute chamber pressure.
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).

    Returns
    -------
    float
        The inflow ``Q``.
    """
    return par[L.VALVE_C0] * s * par[L.PSUP] * par[L.RHO0] * flow_ratio(P, par[L.PSUP], par[L.CRIT])


@kernel(inline="always")
def valve_scale(ch: int, par) -> float:
    """Conductance of chamber ``ch``'s needle valve relative to the nominal ``C0``.

    Valve 1 is the nominal one; valve 2 has ``valve2_scale`` times its conductance. The
    flow-to-position map (:func:`servo_target`) knows only the nominal valve: Section 5.2
    ascribes the small overshoot on gamma of Fig. 8 to the two valves differing, which the
    laws do not model (docs/experiments.md).

    Parameters
    ----------
    ch : int
        The chamber (0: valve 1, 1: valve 2).
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).

    Returns
    -------
    float
        1 for valve 1, ``valve2_scale`` for valve 2.
    """
    return par[L.VALVE2_SCALE] if ch == 1 else 1.0


@kernel(inline="always")
def clip_flow(u: float, par) -> float:
    """Clip a flow command to the circuit's limits ``[u_min, u_max]``.

    Parameters
    ----------
    u : float
        Flow command.
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).

    Returns
    -------
    float
        The command within the limits.
    """
    if u < par[L.UMIN]:
        return par[L.UMIN]
    if u > par[L.UMAX]:
        return par[L.UMAX]
    return u


@kernel
def servo_target(u: float, P: float, par) -> float:
    """Servo position that makes the valve deliver flow ``u`` at chamber pressure ``P``.

    Parameters
    ----------
    u : float
        The flow wanted.
    P : float
        Absolute chamber pressure.
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).

    Returns
    -------
    float
        Servo position in [0, 1] (1 when even the open valve cannot deliver ``u``).
    """
    full = par[L.VALVE_C0] * par[L.PSUP] * par[L.RHO0] * flow_ratio(P, par[L.PSUP], par[L.CRIT])
    if full <= 0.0 or u <= 0.0:
        return 0.0
    s = u / full
    return 1.0 if s > 1.0 else s


@kernel
def servo_move(s: float, target: float, dt: float, par, ch: int = 0) -> float:
    """Advance RC servo ``ch`` by one period: dead band, then slew-rate limited motion.

    The dead band stands for the servo's own and its needle valve's friction: a target closer than
    the band does not move the servo, and a moving servo stops a band short of its target. Servo 2
    has its own (``servo2_deadband``), so that the two valves of the 3D experiments can differ in
    friction as Section 5.2 says.

    Parameters
    ----------
    s : float
        Servo position now, in [0, 1].
    target : float
        The position commanded.
    dt : float
        Control period (s).
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).
    ch : int
        The servo (0: chamber 1's, 1: chamber 2's).

    Returns
    -------
    float
        The position one period later.
    """
    err = target - s
    band = par[L.DEADBAND2] if ch == 1 else par[L.DEADBAND]
    if abs(err) <= band:
        return s
    # a moving servo stops where its error enters the dead band: the same end point at any step
    # size (a 1 ms emulator and a 20 ms replay of the same commands agree; docs/experiments.md)
    step = min(par[L.SLEW] * dt, abs(err) - band)
    s += step if err > 0.0 else -step
    return min(max(s, 0.0), 1.0)


@kernel(inline="always")
def pressure_rate(P: float, u: float, thetad: float, V: float, par, ch: int) -> float:
    """``dP/dt`` of one chamber, (3): the actuator's inflow, the exhaust and the volume change.

    Parameters
    ----------
    P : float
        Absolute chamber pressure.
    u : float
        The chamber's held actuator input: a flow (ideal actuator, clipped), a servo position
        (needle valve) or a commanded pressure (regulator: a first-order response to it).
    thetad : float
        Bending rate ``theta'``.
    V : float
        Chamber volume ``V0 + A r theta``.
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).
    ch : int
        The chamber (its valve's conductance, :func:`valve_scale`).

    Returns
    -------
    float
        ``P'``.
    """
    act = par[L.ACT]
    if act > 1.5:  # pressure regulator: first-order response to the commanded pressure
        return (u - P) / par[L.REG_TAU]
    if act > 0.5:
        inflow = valve_flow(u, P, par) * valve_scale(ch, par)
    else:
        inflow = u
    A = par[L.AREA]
    r = par[L.RAD]
    return (-P * A * r * thetad + (inflow - exhaust_flow(P, par)) * par[L.RST]) / V


@kernel(inline="always")
def pressure_partials(P: float, u: float, thetad: float, V: float, par, ch: int) -> tuple[float, float]:
    """``(d P' / d P, d P' / d theta')`` of :func:`pressure_rate`, for the W-method's Jacobian.

    The flows' slopes are central differences (the valve and the exhaust have kinks).

    Parameters
    ----------
    P, u, thetad, V, par, ch
        As for :func:`pressure_rate`.

    Returns
    -------
    tuple of float
        The two partial derivatives.
    """
    act = par[L.ACT]
    if act > 1.5:
        return -1.0 / par[L.REG_TAU], 0.0
    A = par[L.AREA]
    r = par[L.RAD]
    eps = 1e-6 * max(P, 1.0)
    dout = (exhaust_flow(P + eps, par) - exhaust_flow(P - eps, par)) / (2.0 * eps)
    din = 0.0
    if act > 0.5:
        din = (valve_flow(u, P + eps, par) - valve_flow(u, P - eps, par)) / (2.0 * eps)
        din *= valve_scale(ch, par)
    return (-A * r * thetad + (din - dout) * par[L.RST]) / V, -P * A * r / V
