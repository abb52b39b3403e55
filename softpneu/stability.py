"""Stability of the closed loops: the paper's sufficient conditions and the linearised loop.

Two kinds of answer, reported side by side by :func:`check`:

1. **The paper's sufficient conditions.** The Lyapunov arguments of Propositions 1-3 end in
   "this symmetric matrix is positive definite": Theta of (25) (law (16)), its approximation
   (31) with the scalar conditions (32), Theta1 (37) and Theta2 (41) (backstepping law (40)),
   Theta' (64) (3D law (63)). The printed matrices are garbled in the conversion; they are
   rebuilt symmetric from the inequalities (27)-(29), (36), (42) and (65)-(66) (reading
   note 13, ``docs/stability.md``), each in the scalar per-joint reading (one entry per
   coordinate of ``x = [q', q'^2, zeta, z, z']``; the n-joint matrix is the Kronecker product
   with the identity and is positive definite exactly when the scalar one is). The bound
   constants ``c1``, ``c2`` default to values computed from the model's inertia matrix
   (:func:`bound_constants`).
2. **Local stability of the discrete loop** (:func:`linearise`), which none of the paper's tools
   gives: the closed loop as it runs (plant integrated over one control period with the command
   held, observers and law stepped at the control rate, the same compiled kernels as
   :func:`softpneu.simulate.simulate`) is a map ``X -> F(X)``; its Jacobian at the fixed point
   gives eigenvalues, time constants and damping ratios. The conditions are sufficient, not
   necessary: a law can be locally stable where they fail, and a law can vibrate where the
   conditions say nothing (the backstepping law (40) at low damping, Fig. 2).
"""

from __future__ import annotations

import cmath
import functools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares, minimize

from . import layout as L
from .controllers import Controller, controller_spec
from .entry import law_and_model
from .equilibrium import THETA_MAX, SetpointError, check_setpoint
from .errors import InputError
from .jit import interpreted
from .model import h_of_theta, mass_matrix, orientation
from .params import Params, preset
from .plant import INTEGRATORS, Plant, actuate, make_scratch, measure, plant_sizes, substeps_for
from .simulate import prepare
from .specialise import kernels, shape_of

__all__ = [
    "StabilityError",
    "Condition",
    "StabilityMatrix",
    "BoundConstants",
    "Mode",
    "LocalAnalysis",
    "VibrationThreshold",
    "StabilityReport",
    "bound_constants",
    "theta_approx",
    "approx_conditions",
    "theta_full",
    "theta1",
    "theta2",
    "theta_spatial",
    "sigma0_limit",
    "linearise",
    "vibration_threshold_D0",
    "check",
    "MATRICES",
    "VIBRATION_ZETA",
]

#: Damping ratio below which a mode counts as a vibration (``docs/stability.md`` argues the value).
VIBRATION_ZETA = 0.02


class StabilityError(InputError):
    """An analysis that cannot be done as asked; ``.field`` names the culprit."""


# --------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Condition:
    """One sufficient condition ``value > bound`` of the paper.

    ``margin = value - bound``; the condition holds when the margin is positive.
    """

    name: str
    equation: str
    value: float
    bound: float
    margin: float
    holds: bool

    @classmethod
    def greater(cls, name: str, equation: str, value: float, bound: float) -> Condition:
        value, bound = float(value), float(bound)
        margin = value - bound
        return cls(name, equation, value, bound, margin, bool(margin > 0.0))

    def as_dict(self) -> dict[str, Any]:
        return dict(name=self.name, equation=self.equation, value=self.value, bound=self.bound,
                    margin=self.margin, holds=self.holds)


@dataclass(frozen=True)
class StabilityMatrix:
    """A symmetric matrix of the paper whose positive definiteness is the stability condition.

    ``basis`` names the coordinates of ``x`` (``x^T Theta x`` bounds ``-dPsi/dt``);
    ``derived`` holds the intermediate quantities (``D0'``, ``Sigma0``, ``h``, ``c1``, ...).
    """

    name: str
    equation: str
    basis: tuple[str, ...]
    matrix: np.ndarray
    derived: dict[str, float] = field(default_factory=dict)

    @property
    def min_eigenvalue(self) -> float:
        return float(np.linalg.eigvalsh(self.matrix)[0])

    @property
    def positive_definite(self) -> bool:
        return self.min_eigenvalue > 0.0

    def condition(self) -> Condition:
        """``lambda_min(Theta) > 0`` as a :class:`Condition`."""
        return Condition.greater(f"lambda_min({self.name}) > 0", self.equation, self.min_eigenvalue, 0.0)

    def as_dict(self) -> dict[str, Any]:
        return dict(name=self.name, equation=self.equation, basis=list(self.basis),
                    matrix=[[float(v) for v in row] for row in self.matrix],
                    min_eigenvalue=self.min_eigenvalue, positive_definite=self.positive_definite,
                    derived={k: float(v) for k, v in self.derived.items()})


@dataclass(frozen=True)
class BoundConstants:
    """The constants of ``|p| <= c1 m_T l_T^2 |q'|`` and ``|grad_q(p^T M^-1 p)| <= c2 m_T l_T^2 |q'|^2``.

    Sampled suprema over the admissible configurations (Assumption 3: ``q_i q_j > 0``,
    ``theta`` in (0, pi/2]): a sampled supremum is a lower estimate of the true bound, so a
    condition that fails with these values fails for the true ones too.
    """

    c1: float
    c2: float
    mTlT2: float
    q_c1: tuple[float, ...]
    q_c2: tuple[float, ...]
    samples: int
    spatial: bool

    def as_dict(self) -> dict[str, Any]:
        return dict(c1=self.c1, c2=self.c2, mTlT2=self.mTlT2, q_c1=list(self.q_c1), q_c2=list(self.q_c2),
                    samples=self.samples, spatial=self.spatial)


@dataclass(frozen=True)
class Mode:
    """One mode of the linearised discrete loop (one per real eigenvalue or conjugate pair).

    ``s = log(lambda)/dt`` is the continuous-time equivalent. ``kind`` is ``real``,
    ``oscillatory`` (a complex pair), ``alternating`` (a negative real eigenvalue: the sign
    flips every tick, ``s`` sits at the Nyquist frequency) or ``deadbeat`` (``lambda = 0``).
    ``damping`` is ``-Re(s)/|s|`` for oscillating kinds, and +1/-1 for decaying/growing real modes.
    """

    eigenvalue: complex
    s: complex
    damping: float
    frequency_hz: float
    time_constant: float
    kind: str

    def as_dict(self) -> dict[str, Any]:
        return dict(kind=self.kind, abs=abs(self.eigenvalue), eigenvalue=[self.eigenvalue.real, self.eigenvalue.imag],
                    s=[_finite_or_none(self.s.real), self.s.imag], damping=self.damping,
                    frequency_hz=self.frequency_hz, time_constant=_finite_or_none(self.time_constant))


@dataclass
class LocalAnalysis:
    """The closed loop linearised at its equilibrium, as the discrete map it is.

    ``stable`` when every eigenvalue of the Jacobian lies inside the unit circle.
    ``excluded`` lists the state components that influence nothing else (controller slots the
    law does not use, a held command that no measurement sees) with their trivial eigenvalue.
    """

    controller: str
    plant: str
    equation: str
    rate: float
    setpoint: tuple[float, float]
    labels: tuple[str, ...]
    fixed_point: dict[str, float]
    command: tuple[float, float]
    residual: float
    start: str
    newton_iterations: int
    jacobian: np.ndarray
    eigenvalues: np.ndarray
    modes: list[Mode]
    excluded: dict[str, float]
    limits_active: bool
    notes: list[str] = field(default_factory=list)

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.eigenvalues)))

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0

    @property
    def slowest(self) -> Mode:
        """The mode with the largest ``Re(s)`` (the one that decays last, or grows fastest)."""
        return max(self.modes, key=lambda m: m.s.real)

    @property
    def slowest_time_constant(self) -> float:
        """``-1/max Re(s)`` in seconds (``inf`` when a mode does not decay)."""
        re = self.slowest.s.real
        return -1.0 / re if re < 0.0 else math.inf

    @property
    def least_damped(self) -> Mode | None:
        """The oscillating mode (complex pair or alternating) with the smallest damping ratio."""
        osc = [m for m in self.modes if m.kind in ("oscillatory", "alternating")]
        return min(osc, key=lambda m: m.damping) if osc else None

    @property
    def damping(self) -> float:
        """Smallest damping ratio over all modes (decaying real modes count 1, growing ones -1)."""
        return min(m.damping for m in self.modes)

    def as_dict(self) -> dict[str, Any]:
        ld = self.least_damped
        return dict(
            controller=self.controller, plant=self.plant, equation=self.equation, rate=self.rate,
            setpoint=list(self.setpoint), stable=self.stable, spectral_radius=self.spectral_radius,
            slowest_time_constant=_finite_or_none(self.slowest_time_constant), damping=self.damping,
            least_damped=ld.as_dict() if ld else None, modes=[m.as_dict() for m in self.modes],
            labels=list(self.labels), excluded=dict(self.excluded), fixed_point=dict(self.fixed_point),
            command=list(self.command), residual=self.residual, start=self.start,
            newton_iterations=self.newton_iterations, limits_active=self.limits_active, notes=list(self.notes))

    def summary(self) -> str:
        lines = [f"linearised discrete loop at {self.rate:g} Hz, setpoint theta* = {self.setpoint[0]:g}"
                 + (f", gamma* = {self.setpoint[1]:g}" if self.plant == "spatial" else "")
                 + f": {'stable' if self.stable else 'UNSTABLE'} (spectral radius {self.spectral_radius:.6f})"]
        tc = self.slowest_time_constant
        lines.append(f"  slowest mode: time constant {tc:.4g} s" if math.isfinite(tc)
                     else f"  slowest mode grows: Re(s) = {self.slowest.s.real:.4g} 1/s")
        ld = self.least_damped
        if ld is not None:
            lines.append(f"  least-damped oscillation: damping ratio {ld.damping:.4g} at {ld.frequency_hz:.4g} Hz"
                         + (" (alternating sign each tick)" if ld.kind == "alternating" else ""))
        lines.append(f"  {len(self.modes)} modes from {len(self.labels)} states; excluded: "
                     + (", ".join(self.excluded) if self.excluded else "none"))
        lines.extend(f"  note: {n}" for n in self.notes)
        return "\n".join(lines)


@dataclass(frozen=True)
class VibrationThreshold:
    """The damping ``D0`` below which a law's least-damped mode drops under ``zeta``.

    ``D0`` is ``None`` when the bracket ``[lo, hi]`` holds no crossing (``damping_lo`` and
    ``damping_hi`` then tell on which side the whole bracket lies).
    """

    controller: str
    zeta: float
    D0: float | None
    lo: float
    hi: float
    damping_lo: float
    damping_hi: float
    evaluations: tuple[tuple[float, float], ...]

    def as_dict(self) -> dict[str, Any]:
        return dict(controller=self.controller, zeta=self.zeta, D0=self.D0, lo=self.lo, hi=self.hi,
                    damping_lo=self.damping_lo, damping_hi=self.damping_hi,
                    evaluations=[list(e) for e in self.evaluations])


@dataclass
class StabilityReport:
    """What :func:`check` found: the paper's conditions, their matrices, the local analysis."""

    controller: str
    plant: str
    equation: str
    gains: dict[str, float]
    sigma0: float
    c1: float | None
    c2: float | None
    bounds_source: dict[str, str]
    setpoint: tuple[float, float]
    conditions: list[Condition]
    matrices: dict[str, float]
    thetas: dict[str, StabilityMatrix]
    sigma0_limits: dict[str, float | None]
    local: LocalAnalysis | None
    notes: list[str] = field(default_factory=list)

    @property
    def holds(self) -> bool:
        """All of the paper's sufficient conditions hold.

        Lemma 1 alone does not make a stability condition; for laws the paper gives no
        condition for (PID, SMC, regulator) the verdict is the local analysis's, when it ran.
        """
        paper = [c for c in self.conditions if not c.equation.startswith("Lemma")]
        if not paper and self.local is not None:
            return bool(self.local.stable) and all(c.holds for c in self.conditions)
        return all(c.holds for c in self.conditions)

    def as_dict(self) -> dict[str, Any]:
        return dict(
            controller=self.controller, plant=self.plant, equation=self.equation, gains=dict(self.gains),
            sigma0=self.sigma0, c1=self.c1, c2=self.c2, bounds_source=dict(self.bounds_source),
            setpoint=list(self.setpoint), holds=self.holds, conditions=[c.as_dict() for c in self.conditions],
            matrices=dict(self.matrices), thetas={k: v.as_dict() for k, v in self.thetas.items()},
            sigma0_limits=dict(self.sigma0_limits), local=self.local.as_dict() if self.local else None,
            notes=list(self.notes))

    def summary(self) -> str:
        g = ", ".join(f"{k}={v:g}" for k, v in self.gains.items())
        lines = [f"{self.controller} {self.equation} on the {self.plant} plant ({g})"]
        if self.conditions:
            src = self.bounds_source
            lines.append(f"sigma0 = {self.sigma0:g}; c1 = {self.c1:.4g} ({src.get('c1')}), "
                         f"c2 = {self.c2:.4g} ({src.get('c2')})")
            lines.append("paper's sufficient conditions:")
            for c in self.conditions:
                mark = "ok" if c.holds else "FAIL"
                lines.append(f"  [{mark:<4}] {c.equation:<8} {c.name}: {c.value:.6g} > "
                             f"{c.bound:.6g} (margin {c.margin:.3g})")
            for name, lim in self.sigma0_limits.items():
                lines.append(f"  {name}: positive definite for sigma0 < {lim:.6g}" if lim is not None
                             else f"  {name}: not positive definite even at sigma0 = 0")
            lines.append("conditions hold" if self.holds else "conditions VIOLATED (they are sufficient, not "
                         "necessary: see the local analysis)")
        if self.local is not None:
            lines.append(self.local.summary())
        lines.extend(f"note: {n}" for n in self.notes)
        return "\n".join(lines)


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


# --------------------------------------------------------------------------------------------
# The paper's matrices
# --------------------------------------------------------------------------------------------


def _gains(name: str, plant: str, gains: Mapping[str, float] | None) -> dict[str, float]:
    return Controller.check_gains(controller_spec(name, plant), gains or {})


def _sym(n: int, diag: Sequence[float], off: Mapping[tuple[int, int], float]) -> np.ndarray:
    m = np.diag(np.asarray(diag, dtype=float))
    for (i, j), v in off.items():
        m[i, j] = m[j, i] = v
    if not np.all(np.isfinite(m)):
        raise StabilityError("params", "the stability matrix is not finite for these values")
    return m


def _check_sigma0(sigma0: float) -> float:
    if not (isinstance(sigma0, (int, float)) and math.isfinite(sigma0) and sigma0 >= 0):
        raise StabilityError("sigma0", f"must be a finite non-negative number, got {sigma0!r}")
    return float(sigma0)


def _check_theta(theta_star: float) -> float:
    if not (isinstance(theta_star, (int, float)) and math.isfinite(theta_star) and 0 < theta_star <= THETA_MAX):
        raise StabilityError("setpoint", f"theta* must be in (0, {THETA_MAX:.4g}], got {theta_star!r}")
    return float(theta_star)


def theta_approx(params: Params, gains: Mapping[str, float] | None = None, sigma0: float = 0.0) -> StabilityMatrix:
    """Theta of (31): the approximation of (25) in Remark 1 (``m_T l_T^2 -> 0``, ``h -> 1``).

    In ``x = [q', q'^2, zeta, z, z']``::

        [[(D0 - s0)/km, 0,      0,        -(1 + alpha s0 km)/(2 km), 0      ],
         [0,            D1/km,  0,        0,                         0      ],
         [0,            0,      ki A r,   0,                         -A r/2 ],
         [sym,          0,      0,        alpha,                     0      ],
         [0,            0,      sym,      0,                         alpha' ]]

    Parameters
    ----------
    params : Params
        The model (``D0``, ``D1``, ``A``, ``r`` enter).
    gains : mapping, optional
        Gains of law (16) (``km``, ``ki``, ``alpha``, ``alpha_p``); missing ones take the
        Section 5.1 values.
    sigma0 : float
        Bound of the time-varying disturbance, ``|sigma| <= sigma0 |q'|`` (Assumption 4).

    Returns
    -------
    StabilityMatrix
        See :func:`approx_conditions` for the scalar conditions (32) it is equivalent to.
    """
    g = _gains("idapbc", "planar", gains)
    s0 = _check_sigma0(sigma0)
    km, ki, a, ap = g["km"], g["ki"], g["alpha"], g["alpha_p"]
    Ar = params.A * params.r
    m = _sym(5, [(params.D0 - s0) / km, params.D1 / km, ki * Ar, a, ap],
             {(0, 3): -(1.0 + a * s0 * km) / (2.0 * km), (2, 4): -Ar / 2.0})
    return StabilityMatrix("Theta(31)", "(31)", ("q'", "q'^2", "zeta", "z", "z'"), m,
                           dict(sigma0=s0, Ar=Ar))


def approx_conditions(params: Params, gains: Mapping[str, float] | None = None, sigma0: float = 0.0) -> list[Condition]:
    """The three conditions (32) of Remark 1.

    ``D0 > sigma0`` (32a), ``alpha (D0 - sigma0)/km > (1 + alpha sigma0 km)^2/(4 km^2)`` (32b),
    ``ki alpha' > A r/4`` (32c). Since (31) splits into the blocks ``{q', z}``, ``{q'^2}`` and
    ``{zeta, z'}``, they are together exactly ``Theta(31) > 0`` when ``D1 > 0``.

    Parameters
    ----------
    params : Params
        The model.
    gains : dict, optional
        Gains of law (16) (default: the paper's).
    sigma0 : float
        Bound of the time-varying disturbance, ``|sigma| <= sigma0 |q'|`` (Assumption 4).

    Returns
    -------
    list of Condition
        (32a), (32b), (32c), each with its margin.
    """
    g = _gains("idapbc", "planar", gains)
    s0 = _check_sigma0(sigma0)
    km, ki, a, ap = g["km"], g["ki"], g["alpha"], g["alpha_p"]
    v32 = (a * (params.D0 - s0) / km, (1.0 + a * s0 * km) ** 2 / (4.0 * km * km), ki * ap, params.A * params.r / 4.0)
    if not all(math.isfinite(v) for v in v32):
        raise StabilityError("params", "the conditions (32) are not finite for these values")
    return [
        Condition.greater("D0 > sigma0", "(32a)", params.D0, s0),
        Condition.greater("alpha (D0 - sigma0)/km > (1 + alpha sigma0 km)^2/(4 km^2)", "(32b)", v32[0], v32[1]),
        Condition.greater("ki alpha' > A r/4", "(32c)", v32[2], v32[3]),
    ]


def _bounds(params: Params, spatial: bool, c1: float | None, c2: float | None) -> tuple[float, float]:
    for name, v in (("c1", c1), ("c2", c2)):
        if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise StabilityError(name, f"must be a finite non-negative number, got {v!r}")
    if c1 is None or c2 is None:
        b = bound_constants(params, spatial)
        c1 = b.c1 if c1 is None else c1
        c2 = b.c2 if c2 is None else c2
    return float(c1), float(c2)


def _common(params: Params, g: Mapping[str, float], sigma0: float, c1: float, c2: float) -> dict[str, float]:
    mt = params.m_T * params.l_T ** 2
    a = g["alpha"]
    return dict(mTlT2=mt, D0p=params.D0 - a * c1 * mt - sigma0, Sigma0=a * a * c1 * mt + a * sigma0,
                c1=c1, c2=c2, sigma0=sigma0)


def theta_full(params: Params, gains: Mapping[str, float] | None = None, sigma0: float = 0.0, *,
               c1: float | None = None, c2: float | None = None, theta_star: float = 0.5) -> StabilityMatrix:
    """Theta of (25) for law (16), rebuilt symmetric from (27)-(29) (reading note 13).

    In ``x = [q', q'^2, zeta, z, z']``, with ``D0' = D0 - alpha c1 m_T l_T^2 - sigma0`` and
    ``Sigma0 = alpha^2 c1 m_T l_T^2 + alpha sigma0``::

        Theta11 = D0'/km            Theta14 = -(1/(2 km) + Sigma0/2)
        Theta22 = D1/km             Theta24 = -alpha c2 m_T l_T^2/4
        Theta33 = ki A r h          Theta35 = -A r h/2
        Theta44 = alpha             Theta55 = alpha'

    ``h = h(theta*)``, evaluated at the setpoint.

    Parameters
    ----------
    params : Params
        The model.
    gains : mapping, optional
        Gains of law (16); missing ones take the Section 5.1 values.
    sigma0 : float
        Bound of the time-varying disturbance.
    c1, c2 : float, optional
        Bound constants of (28); default: :func:`bound_constants` of the planar model.
    theta_star : float
        Setpoint at which ``h(theta)`` is evaluated.
    """
    g = _gains("idapbc", "planar", gains)
    s0 = _check_sigma0(sigma0)
    c1, c2 = _bounds(params, False, c1, c2)
    th = _check_theta(theta_star)
    d = _common(params, g, s0, c1, c2)
    km, ki, a, ap = g["km"], g["ki"], g["alpha"], g["alpha_p"]
    Ar = params.A * params.r
    h = h_of_theta(th, params.A, params.r, params.V0)
    m = _sym(5, [d["D0p"] / km, params.D1 / km, ki * Ar * h, a, ap],
             {(0, 3): -(1.0 / (2.0 * km) + d["Sigma0"] / 2.0), (1, 3): -a * c2 * d["mTlT2"] / 4.0,
              (2, 4): -Ar * h / 2.0})
    return StabilityMatrix("Theta(25)", "(25)", ("q'", "q'^2", "zeta", "z", "z'"), m, dict(d, h=h, theta_star=th))


def theta1(params: Params, gains: Mapping[str, float] | None = None, sigma0: float = 0.0, *,
           c1: float | None = None, c2: float | None = None) -> StabilityMatrix:
    """Theta1 of (37): the virtual control (34) of the backstepping design, in ``[q', q'^2, z]``.

    ``Theta11 = D0'/km``, ``Theta22 = D1/km``, ``Theta33 = alpha``,
    ``Theta13 = -(1/(2 km) + Sigma0/2)``, ``Theta23 = -alpha c2 m_T l_T^2/4``.

    Parameters
    ----------
    params : Params
        The model.
    gains : dict, optional
        Gains of law (40) (default: the paper's).
    sigma0 : float
        Bound of the time-varying disturbance, ``|sigma| <= sigma0 |q'|`` (Assumption 4).
    c1, c2 : float, optional
        The inertia bounds of (28) (default: :func:`bound_constants` of the model).

    Returns
    -------
    StabilityMatrix
        The matrix and its eigenvalues.
    """
    g = _gains("backstepping", "planar", gains)
    s0 = _check_sigma0(sigma0)
    c1, c2 = _bounds(params, False, c1, c2)
    d = _common(params, g, s0, c1, c2)
    km, a = g["km"], g["alpha"]
    m = _sym(3, [d["D0p"] / km, params.D1 / km, a],
             {(0, 2): -(1.0 / (2.0 * km) + d["Sigma0"] / 2.0), (1, 2): -a * c2 * d["mTlT2"] / 4.0})
    return StabilityMatrix("Theta1(37)", "(37)", ("q'", "q'^2", "z"), m, d)


def theta2(params: Params, gains: Mapping[str, float] | None = None, sigma0: float = 0.0, *,
           c1: float | None = None, c2: float | None = None, theta_star: float = 0.5) -> StabilityMatrix:
    """Theta2 of (41) for the backstepping law (40), in ``[q', q'^2, zeta, z, z']``, ``zeta = P - P*``.

    (37) extended by ``Theta33 = ki``, ``Theta55 = alpha'`` and the cross term of (42),
    ``Theta35 = -R_s T/(2 V)`` with ``V = V0 + A r theta*``. With the Section 5.1 numbers
    ``R_s T/V`` is about 8400 (bar per unit flow), so the ``{zeta, z'}`` block needs
    ``ki alpha' > (R_s T/V)^2/4`` (about 1.8e7): the paper's gains miss it by six orders of
    magnitude. ``docs/stability.md`` explains why this block is an artefact of the unit
    weights of the Lyapunov function.

    Parameters
    ----------
    params : Params
        The model.
    gains : dict, optional
        Gains of law (40) (default: the paper's).
    sigma0 : float
        Bound of the time-varying disturbance, ``|sigma| <= sigma0 |q'|`` (Assumption 4).
    c1, c2 : float, optional
        The inertia bounds of (28) (default: :func:`bound_constants` of the model).
    theta_star : float
        The setpoint theta* (rad) at which the state-dependent entries are evaluated.

    Returns
    -------
    StabilityMatrix
        The matrix and its eigenvalues.
    """
    g = _gains("backstepping", "planar", gains)
    s0 = _check_sigma0(sigma0)
    c1, c2 = _bounds(params, False, c1, c2)
    th = _check_theta(theta_star)
    d = _common(params, g, s0, c1, c2)
    km, ki, a, ap = g["km"], g["ki"], g["alpha"], g["alpha_p"]
    V = params.V0 + params.A * params.r * th
    m = _sym(5, [d["D0p"] / km, params.D1 / km, ki, a, ap],
             {(0, 3): -(1.0 / (2.0 * km) + d["Sigma0"] / 2.0), (1, 3): -a * c2 * d["mTlT2"] / 4.0,
              (2, 4): -params.RsT / (2.0 * V)})
    return StabilityMatrix("Theta2(41)", "(41)", ("q'", "q'^2", "zeta", "z", "z'"), m,
                           dict(d, V=V, RsT_over_V=params.RsT / V, theta_star=th))


def theta_spatial(params: Params, gains: Mapping[str, float] | None = None, sigma0: float = 0.0, *,
                  c1: float | None = None, c2: float | None = None, theta_star: float = 0.5) -> StabilityMatrix:
    """Theta' of (64) for the 3D law (63), in ``[q', q'^2, varsigma, z, z'1, z'2]``.

    ``Theta'11 = D0'/km``, ``22 = D1/km``, ``33 = 2 ki A r h``, ``44 = alpha``,
    ``55 = 66 = alpha'``, ``14 = -(1 + Sigma0 km)/(2 km)``, ``24 = -alpha c2 m_T l_T^2/4``,
    ``35 = 36 = -A r h/2`` (from (65)-(66) with ``ki = ki'``). ``c1``, ``c2`` default to the
    bounds of the spatial model's inertia matrix.

    Parameters
    ----------
    params : Params
        The model.
    gains : dict, optional
        Gains of law (63) (default: the paper's).
    sigma0 : float
        Bound of the time-varying disturbance, ``|sigma| <= sigma0 |q'|`` (Assumption 4).
    c1, c2 : float, optional
        The inertia bounds of (28) (default: :func:`bound_constants` of the model).
    theta_star : float
        The setpoint theta* (rad) at which the state-dependent entries are evaluated.

    Returns
    -------
    StabilityMatrix
        The matrix and its eigenvalues.
    """
    g = _gains("idapbc", "spatial", gains)
    s0 = _check_sigma0(sigma0)
    c1, c2 = _bounds(params, True, c1, c2)
    th = _check_theta(theta_star)
    d = _common(params, g, s0, c1, c2)
    km, ki, a, ap = g["km"], g["ki"], g["alpha"], g["alpha_p"]
    Ar = params.A * params.r
    h = h_of_theta(th, params.A, params.r, params.V0)
    m = _sym(6, [d["D0p"] / km, params.D1 / km, 2.0 * ki * Ar * h, a, ap, ap],
             {(0, 3): -(1.0 + d["Sigma0"] * km) / (2.0 * km), (1, 3): -a * c2 * d["mTlT2"] / 4.0,
              (2, 4): -Ar * h / 2.0, (2, 5): -Ar * h / 2.0})
    return StabilityMatrix("Theta'(64)", "(64)", ("q'", "q'^2", "varsigma", "z", "z'1", "z'2"), m,
                           dict(d, h=h, theta_star=th))


#: The paper's matrices by equation: ``fn(params, gains, sigma0, c1, c2, theta_star)``.
MATRICES: dict[str, Callable[..., StabilityMatrix]] = {
    "(31)": lambda p, g, s, c1, c2, th: theta_approx(p, g, s),
    "(25)": lambda p, g, s, c1, c2, th: theta_full(p, g, s, c1=c1, c2=c2, theta_star=th),
    "(37)": lambda p, g, s, c1, c2, th: theta1(p, g, s, c1=c1, c2=c2),
    "(41)": lambda p, g, s, c1, c2, th: theta2(p, g, s, c1=c1, c2=c2, theta_star=th),
    "(64)": lambda p, g, s, c1, c2, th: theta_spatial(p, g, s, c1=c1, c2=c2, theta_star=th),
}
_SPATIAL_EQ = {"(64)"}


def sigma0_limit(params: Params, gains: Mapping[str, float] | None = None, equation: str = "(31)", *,
                 c1: float | None = None, c2: float | None = None, theta_star: float = 0.5,
                 rtol: float = 1e-10) -> float | None:
    """The largest ``sigma0`` for which the matrix of ``equation`` is positive definite.

    Bisection on ``lambda_min(Theta(sigma0))``, which decreases with ``sigma0`` in every one of
    the paper's matrices (``Theta11`` falls, ``|Theta14|`` grows); ``Theta11 <= 0`` at
    ``sigma0 = D0`` bounds the search.

    Parameters
    ----------
    params : Params
        The model.
    gains : dict, optional
        The law's gains (default: the paper's).
    c1, c2 : float, optional
        The inertia bounds of (28) (default: :func:`bound_constants` of the model).
    theta_star : float
        The setpoint theta* (rad) at which the state-dependent entries are evaluated.
    rtol : float
        Relative width at which the bisection stops.
    equation : {"(31)", "(25)", "(37)", "(41)", "(64)"}
        Which matrix (see :data:`MATRICES`); the gains are those of its law.

    Returns
    -------
    float or None
        ``None`` when the matrix is not positive definite even at ``sigma0 = 0``.
    """
    if equation not in MATRICES:
        raise StabilityError("equation", f"unknown matrix {equation!r} (known: {', '.join(MATRICES)})")
    if equation != "(31)":
        c1, c2 = _bounds(params, equation in _SPATIAL_EQ, c1, c2)
    fn = MATRICES[equation]

    def pd(s: float) -> bool:
        return fn(params, gains, s, c1, c2, theta_star).positive_definite

    if not pd(0.0):
        return None
    lo, hi = 0.0, float(params.D0)
    while hi - lo > rtol * params.D0:
        mid = 0.5 * (lo + hi)
        if pd(mid):
            lo = mid
        else:
            hi = mid
    return lo


# --------------------------------------------------------------------------------------------
# Bound constants c1, c2 from the model
# --------------------------------------------------------------------------------------------


def bound_constants(params: Params, spatial: bool = False, samples: int = 24, seed: int = 0) -> BoundConstants:
    """``c1``, ``c2`` of (28) from the model's inertia matrix ``M(q)`` (``softpneu.model.mass_matrix``).

    ``c1 = sup lambda_max(M(q)) / (m_T l_T^2)`` (so that ``|p| = |M q'| <= c1 m_T l_T^2 |q'|``) and
    ``c2 = sup |grad_q(q'^T M(q) q')| / (m_T l_T^2 |q'|^2)`` (which equals the bound on
    ``|grad_q(p^T M^-1 p)|`` at fixed ``p``), over configurations with ``q_i q_j >= 0`` and
    ``theta`` in (0, pi/2] (Assumption 3; the closure, so that one joint may carry all the
    bending) and unit rates ``q'``. Spatial: the out-of-plane joints share one sign with their
    sum in [-pi/3, pi/3]. ``grad_q M`` by central differences.

    Parameters
    ----------
    params : Params
        The model.
    spatial : bool
        The spatial plant (two chambers, bending plane free) instead of the planar one.
    samples : int
        Number of values of ``theta`` (each with the uniform split, every one-joint split and
        random splits).
    seed : int
        Seed of the random splits and directions (the result is reproducible).
    """
    if samples < 2:
        raise StabilityError("samples", f"must be at least 2, got {samples}")
    try:
        with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
            b = _bound_constants(params.n, params.m_T, params.l_T, params.tip_mass, bool(spatial), int(samples),
                                 int(seed))
    except (ArithmeticError, ValueError) as e:  # FloatingPointError, OverflowError, ZeroDivisionError
        raise StabilityError("params", f"the inertia bounds c1, c2 cannot be evaluated here ({e})") from None
    if not (math.isfinite(b.c1) and math.isfinite(b.c2)):
        raise StabilityError("params", "the inertia bounds c1, c2 are not finite for these values")
    return b


@functools.lru_cache(maxsize=32)
def _bound_constants(n: int, m_T: float, l_T: float, tip_mass: float, spatial: bool, samples: int,
                     seed: int) -> BoundConstants:
    par = preset("paper-sim").replace(n=n, m_T=m_T, l_T=l_T, tip_mass=tip_mass).to_array(spatial)
    K = 2 * n if spatial else n
    mt = m_T * l_T ** 2
    rng = np.random.default_rng(seed)
    splits = [np.full(n, 1.0 / n)] + [np.eye(n)[i] for i in range(n)] + list(rng.dirichlet(np.ones(n), 6))
    configs = []
    for th in np.linspace(1e-6, THETA_MAX, samples):
        for w in splits:
            if spatial:
                for om in (0.0, -np.pi / 3, np.pi / 3, rng.uniform(-np.pi / 3, np.pi / 3)):
                    configs.append(np.concatenate([th * w, om * rng.dirichlet(np.ones(n))]))
            else:
                configs.append(th * w)
    dirs = rng.normal(size=(3000, K))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    hq = 1e-6

    def dM(q: np.ndarray) -> np.ndarray:
        out = np.empty((K, K, K))
        for k in range(K):
            e = np.zeros(K)
            e[k] = hq
            out[k] = (mass_matrix(par, q + e) - mass_matrix(par, q - e)) / (2 * hq)
        return out

    def grad_norm(Dm: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.linalg.norm(np.einsum("kij,ni,nj->nk", Dm, v, v), axis=1)

    best1 = (-1.0, configs[0])
    best2 = (-1.0, configs[0], dirs[0])
    for q in configs:
        lm = float(np.linalg.eigvalsh(mass_matrix(par, q))[-1])
        if lm > best1[0]:
            best1 = (lm, q)
        Dm = dM(q)
        g = grad_norm(Dm, dirs)
        i = int(np.argmax(g))
        if g[i] > best2[0]:
            best2 = (float(g[i]), q, dirs[i])
    # polish the best direction (a quartic form on the sphere): local search from the sampled best
    q2 = best2[1]
    Dm = dM(q2)
    res = minimize(lambda v: -float(grad_norm(Dm, (v / np.linalg.norm(v))[None, :])[0]), best2[2],
                   method="Nelder-Mead", options=dict(xatol=1e-10, fatol=1e-14, maxiter=4000))
    g2 = max(best2[0], -float(res.fun))
    return BoundConstants(c1=best1[0] / mt, c2=g2 / mt, mTlT2=mt, q_c1=tuple(float(v) for v in best1[1]),
                          q_c2=tuple(float(v) for v in q2), samples=len(configs), spatial=spatial)


# --------------------------------------------------------------------------------------------
# Local stability of the discrete closed loop
# --------------------------------------------------------------------------------------------

#: The paper's laws' state slots by (law, plant); any other law's are ``cs[i]``.
_CS_NAMES = {
    ("idapbc", "planar"): ("mean_delta0_hat", "delta_hat"),
    ("backstepping", "planar"): ("mean_delta0_hat", "delta_hat"),
    ("pid", "planar"): ("integral_theta", "integral_gamma"),
    ("pid", "spatial"): ("integral_theta", "integral_gamma"),
    ("smc", "planar"): ("integral_theta", "integral_gamma"),
    ("smc", "spatial"): ("integral_theta", "integral_gamma"),
    ("regulator", "planar"): ("mean_delta0_hat",),
    ("idapbc", "spatial"): ("mean_delta0_hat", "delta_hat1", "delta_hat2", "eta_hat"),
}


class _Loop:
    """The closed loop as a map ``X -> F(X)`` over one control period, with the compiled kernels.

    ``X = [plant x, controller cs (all NCS slots), held actuator input uin (2)]``; the order of
    the map is the closed loop's one tick, :func:`softpneu.tick.tick` (measure, law, actuator, plant).
    """

    def __init__(self, controller: Controller, params: Params, plant: str, setpoint: tuple[float, float],
                 rate: float, integrator: str, substeps: int | None) -> None:
        self.controller = controller
        self.params = params
        self.spatial = plant == "spatial"
        self.par = params.to_array(self.spatial)
        # The same loop without the command limits: identical wherever the limits are inactive
        # (they are at an interior equilibrium), and smooth, so that Newton and the finite
        # differences never see a clipped command.
        self.par_lin = self.par.copy()
        self.par_lin[L.UMIN] = -math.inf
        self.par_lin[L.UMAX] = math.inf
        self.par_lin[L.PSUP] = math.inf  # only the regulator law's clamp reads it (servo excluded)
        self.K, self.nch = interpreted(plant_sizes)(self.par)
        self.x0 = Plant(params, self.spatial).initial_state()
        self.nx = self.x0.shape[0]
        self.N = self.nx + L.NCS + 2
        self.dt = 1.0 / rate
        if substeps is None:
            substeps = 1 if integrator == "ros2" else substeps_for(self.par, self.dt)
        self.nsub = substeps
        self.method = INTEGRATORS.index(integrator)
        #: the tick compiled for this law and shape (:mod:`softpneu.specialise`)
        self.kern = kernels(controller.law, *shape_of(self.par), self.method)
        self.sc = interpreted(make_scratch)(self.K, self.nx)
        self.sp = np.array(setpoint, dtype=float)
        self.y = np.empty(L.NY)
        self.u = np.zeros(2)
        self.est = np.zeros(L.NEST)
        self.servo = np.zeros(2)
        self.uoff = np.zeros(2)
        self.native = controller.spec.command == "native"
        self.labels = self._labels()
        self.floors = self._floors()

    def _labels(self) -> tuple[str, ...]:
        K, nch = self.K, self.nch
        lab = [f"q{i + 1}" for i in range(K)] + [f"qd{i + 1}" for i in range(K)] + [f"P{c + 1}" for c in range(nch)]
        extra = self.nx - len(lab)
        lab += ["phi"] if (self.spatial and extra == 1) else [f"x[{2 * K + nch + i}]" for i in range(extra)]
        names = _CS_NAMES.get((self.controller.name, self.controller.spec.plant), ())
        lab += [names[i] if i < len(names) else f"cs[{i}]" for i in range(L.NCS)]
        lab += ["uin1", "uin2"]
        return tuple(lab)

    def _floors(self) -> np.ndarray:
        f = np.full(self.N, 1e-3)
        f[:2 * self.K] = 1e-2
        f[2 * self.K:2 * self.K + self.nch] = self.params.Patm
        f[2 * self.K + self.nch:self.nx] = 1e-2
        return f

    def F(self, X: np.ndarray, par: np.ndarray | None = None) -> np.ndarray:
        par = self.par_lin if par is None else par
        x = X[:self.nx].copy()
        cs = X[self.nx:self.nx + L.NCS].copy()
        uin = X[self.nx + L.NCS:].copy()
        # the closed loop's one tick (softpneu.tick), at t = 0: the map is autonomous
        self.kern.tick(0, self.dt, x, uin, self.servo, cs, self.y, self.sp, self.u, self.est, self.uoff, False,
                       self.native, self.controller.g, par, self.nsub, self.method, self.sc)
        return np.concatenate([x, cs, uin])

    def command(self, x: np.ndarray, cs: np.ndarray, uin: np.ndarray, par: np.ndarray) -> np.ndarray:
        """Measure and step the law (``cs`` in place); returns the command ``u``."""
        measure(0.0, x, uin, par, self.y)
        self.controller.law.step(self.y, self.sp, self.controller.g, par, cs, self.dt, self.u, self.est)
        return self.u

    def rest(self) -> np.ndarray:
        """The simulation's start: at rest, straight, atmospheric pressure, the law initialised."""
        x = self.x0.copy()
        cs = np.zeros(L.NCS)
        uin = np.zeros(2)
        measure(0.0, x, uin, self.par, self.y)
        self.kern.ctrl_init(self.y, self.controller.g, self.par, cs)
        return np.concatenate([x, cs, uin])

    def static_guess(self, q: np.ndarray, P: np.ndarray, ticks: int = 2000) -> np.ndarray:
        """The plant at its static equilibrium, the law stepped against it (observers settle)."""
        x = self.x0.copy()
        K, nch = self.K, self.nch
        x[:K] = q
        x[K:2 * K] = 0.0
        x[2 * K:2 * K + nch] = P
        if self.spatial and self.nx == 2 * K + nch + 1:
            x[2 * K + 2] = orientation(P[0], P[1], self.params.Patm, self.params.phi_reg)[0]
        cs = np.zeros(L.NCS)
        uin = np.zeros(2)
        measure(0.0, x, uin, self.par_lin, self.y)
        self.kern.ctrl_init(self.y, self.controller.g, self.par_lin, cs)
        for _ in range(ticks):
            self.command(x, cs, uin, self.par_lin)
            actuate(self.u, x, self.servo, self.par_lin, self.dt, uin)
        X = np.concatenate([x, cs, uin])
        # then the law's slots and the held input that make the whole map stationary with the plant
        # held there (integrators such as the PID's, and the SMC's tanh, need more than the settling)
        free = np.arange(self.nx, self.N)
        sc = self.floors[free]

        def resid(v: np.ndarray) -> np.ndarray:
            Xv = X.copy()
            Xv[free] = v * sc
            r = (self.F(Xv) - Xv) / self.scale(Xv)
            return np.where(np.isfinite(r), r, 1e10)

        sol = least_squares(resid, X[free] / sc, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=4000)
        if np.all(np.isfinite(sol.x)):
            X[free] = sol.x * sc
        return X

    def scale(self, X: np.ndarray) -> np.ndarray:
        return np.maximum(np.abs(X), self.floors)

    def jacobian(self, X: np.ndarray, rel_step: float) -> np.ndarray:
        """Central differences with per-component steps ``rel_step * max(|X_j|, floor_j)``."""
        steps = rel_step * self.scale(X)
        J = np.empty((self.N, self.N))
        for j in range(self.N):
            Xp = X.copy()
            Xm = X.copy()
            Xp[j] += steps[j]
            Xm[j] -= steps[j]
            J[:, j] = (self.F(Xp) - self.F(Xm)) / (Xp[j] - Xm[j])
        return J


def _isolated(J: np.ndarray) -> np.ndarray:
    """Components whose column has exact zeros off the diagonal: they influence nothing else.

    The Jacobian is then block triangular and the component's eigenvalue is its diagonal entry
    (1 for a slot the law never touches or only logs, 0 for a held input no measurement reads).
    """
    off = J.copy()
    np.fill_diagonal(off, 0.0)
    return np.all(off == 0.0, axis=0)


def _newton(loop: _Loop, X: np.ndarray, rel_step: float, tol: float, max_iter: int) -> tuple[np.ndarray, float, int]:
    """Solve ``F(X) = X`` on the components that matter; raises :class:`StabilityError`."""
    X = X.copy()
    if not np.all(np.isfinite(X)):
        raise StabilityError("equilibrium", "the start of Newton's iteration is not finite")
    for _attempt in range(3):
        keep = ~_isolated(loop.jacobian(X, rel_step))
        idx = np.flatnonzero(keep)
        it = 0
        for it in range(max_iter + 1):
            r = loop.F(X) - X
            err = float(np.max(np.abs(r[idx]) / loop.scale(X)[idx]))
            if not math.isfinite(err):
                raise StabilityError("equilibrium", "the loop map is not finite at the Newton iterate")
            if err < tol:
                break
            if it == max_iter:
                raise StabilityError("equilibrium", f"Newton did not converge (scaled residual {err:.3g})")
            J = loop.jacobian(X, rel_step)[np.ix_(idx, idx)] - np.eye(idx.size)
            if not np.all(np.isfinite(J)):
                raise StabilityError("equilibrium", "the loop's Jacobian is not finite at the Newton iterate")
            try:
                d = np.linalg.solve(J, -r[idx])
            except np.linalg.LinAlgError:
                d = np.linalg.lstsq(J, -r[idx], rcond=None)[0]
            lam = 1.0
            while True:  # backtracking on the scaled residual
                Xn = X.copy()
                Xn[idx] += lam * d
                rn = loop.F(Xn) - Xn
                errn = float(np.max(np.abs(rn[idx]) / loop.scale(Xn)[idx]))
                if (math.isfinite(errn) and errn < err) or lam < 1e-3:
                    break
                lam *= 0.5
            X = Xn
        # components left out: set those with a trivial non-unit eigenvalue (held inputs) to their image
        Fx = loop.F(X)
        J = loop.jacobian(X, rel_step)
        iso = _isolated(J)
        fix = ~keep & (np.abs(np.diag(J) - 1.0) > 1e-9)
        X[fix] = Fx[fix]
        if np.array_equal(~iso, keep):
            return X, err, it
    raise StabilityError("equilibrium", "the set of components that matter kept changing during Newton")


def _modes(lam: np.ndarray, dt: float) -> list[Mode]:
    out = []
    for v in lam:
        v = complex(v)
        if v.imag < 0.0:
            continue  # the conjugate of a pair already listed
        if v == 0:
            out.append(Mode(v, complex(-math.inf, 0.0), 1.0, 0.0, 0.0, "deadbeat"))
            continue
        s = cmath.log(v) / dt
        tc = -1.0 / s.real if s.real < 0 else math.inf
        if v.imag == 0.0 and v.real > 0.0:
            damp = 1.0 if s.real < 0 else (-1.0 if s.real > 0 else 0.0)
            out.append(Mode(v, s, damp, 0.0, tc, "real"))
        else:
            kind = "oscillatory" if v.imag > 0.0 else "alternating"
            out.append(Mode(v, s, -s.real / abs(s), abs(s.imag) / (2 * math.pi), tc, kind))
    return sorted(out, key=lambda m: -abs(m.eigenvalue))


def linearise(controller: Controller | str, params: Params | str, setpoint: tuple[float, float] = (0.5, 0.0), *,
              rate: float = 1000.0, integrator: str = "ros2", substeps: int | None = None,
              rel_step: float = 1e-5, tol: float = 1e-11, settle: float = 60.0, max_newton: int = 12) -> LocalAnalysis:
    """Linearise the discrete closed loop at the equilibrium of ``setpoint``.

    The loop over one control period (measure, law and observers, actuator, plant integrated
    with the command held) is a map ``X -> F(X)`` on ``X = [x, cs, uin]``: the plant state,
    the law's state slots and the held actuator input. Its fixed point is found by Newton's
    method from the static equilibrium of the plant (:func:`softpneu.equilibrium.equilibrium`)
    with the law's observers settled against it, or, should that fail, from the mean of the
    last seconds of a simulation of ``settle`` seconds from rest. The Jacobian comes from
    central differences; components that influence nothing else (unused controller slots,
    logged-only integrators, a held input no measurement reads) are excluded, with their
    trivial eigenvalue listed in ``excluded``.

    The command limits (``u_min``, ``u_max``, the regulator's supply clamp) are dropped from the
    map: at an interior equilibrium they are inactive and the Jacobian is the same;
    ``limits_active`` says when the equilibrium's command sits on a limit (then the analysis
    describes the loop without it).

    Parameters
    ----------
    controller : Controller or str
        The law with its gains (its plant decides planar or spatial), or a law's name (planar, its defaults).
    params : Params or str
        The model or a preset's name. The time-varying disturbance sigma is switched off (the map must be
        autonomous).
    setpoint : (theta*, gamma*)
        The equilibrium to linearise at.
    rate : float
        Control rate in Hz (the map's period is ``1/rate``).
    integrator, substeps
        As in :func:`softpneu.simulate.simulate`.
    rel_step : float
        Relative finite-difference step (per component, ``rel_step * max(|X_j|, floor_j)``).
        The eigenvalues agree to about 1e-7 for steps from 1e-5 to 1e-3; below about 1e-6 the
        rounding in the stiff, nearly massless modes of the short links takes over.
    tol : float
        Newton's tolerance on the scaled residual ``|F(X) - X| / max(|X|, floor)``.
    settle : float
        Seconds of simulation for the fallback start.
    max_newton : int
        Most Newton iterations for the fixed point.

    Returns
    -------
    LocalAnalysis
    """
    controller, params = law_and_model(controller, params)
    plant = controller.spec.plant
    spatial = plant == "spatial"
    if integrator not in INTEGRATORS:
        raise StabilityError("integrator", f"must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and 1.0 <= rate <= 1e5):
        raise StabilityError("rate", f"must be between 1 and 100000 Hz, got {rate!r}")
    params = prepare(controller, params, plant)
    notes = []
    if params.actuator == "servo":
        raise StabilityError("actuator", "the servo needle valve's dead band makes the loop non-smooth at its "
                             "equilibrium; linearise with the ideal flow actuator")
    if params.sigma_amp != 0.0:
        params = params.replace(sigma_amp=0.0)
        notes.append("the time-varying disturbance sigma is left out (the linearised map must be autonomous)")
    eq = check_setpoint(params, spatial, float(setpoint[0]), float(setpoint[1]))
    if not (np.all(np.isfinite(eq.q)) and np.all(np.isfinite(eq.P))):
        raise StabilityError("equilibrium", "the static equilibrium of the setpoint is not finite")
    loop = _Loop(controller, params, plant, (float(setpoint[0]), float(setpoint[1])), rate, integrator, substeps)
    with np.errstate(all="ignore"):  # every result below is checked for finiteness explicitly
        return _linearise(loop, controller, eq, setpoint, rate, rel_step, tol, settle, max_newton, notes)


def _linearise(loop: _Loop, controller: Controller, eq: Any, setpoint: tuple[float, float], rate: float,
               rel_step: float, tol: float, settle: float, max_newton: int, notes: list[str]) -> LocalAnalysis:
    plant = controller.spec.plant
    start = "static equilibrium"
    try:
        X, res, its = _newton(loop, loop.static_guess(eq.q, eq.P), rel_step, tol, max_newton)
    except (ValueError, np.linalg.LinAlgError):  # StabilityError is a ValueError; so are least_squares' complaints
        start = f"mean of a {settle:g} s simulation"
        X = loop.rest()
        n = max(1, int(round(settle * rate)))
        tail = min(n, int(round(2.0 * rate)))
        acc = np.zeros_like(X)
        for k in range(n):
            X = loop.F(X, loop.par)
            if k >= n - tail:
                acc += X
            if not np.all(np.isfinite(X)):
                raise StabilityError("equilibrium", "no fixed point found: Newton failed from the static "
                                     "equilibrium and the simulation diverged") from None
        X, res, its = _newton(loop, acc / tail, rel_step, tol, max_newton)

    J = loop.jacobian(X, rel_step)
    if not np.all(np.isfinite(J)):
        raise StabilityError("equilibrium", "the loop's Jacobian is not finite at the equilibrium")
    iso = _isolated(J)
    keep = np.flatnonzero(~iso)
    Jk = J[np.ix_(keep, keep)]
    lam = np.linalg.eigvals(Jk)
    # is a command limit active at the fixed point? compare the law's command with and without them
    x, cs, uin = X[:loop.nx], X[loop.nx:loop.nx + L.NCS], X[loop.nx + L.NCS:]
    u_lin = loop.command(x.copy(), cs.copy(), uin.copy(), loop.par_lin).copy()
    u_real = loop.command(x.copy(), cs.copy(), uin.copy(), loop.par).copy()
    uin_real = uin.copy()
    actuate(u_real, x.copy(), np.zeros(2), loop.par, loop.dt, uin_real)
    active = bool(np.any(np.abs(u_lin - u_real) > 0.0) or np.any(np.abs(uin_real[:loop.nch] - u_lin[:loop.nch]) > 0.0))
    if loop.params.actuator == "flow":  # a flow exactly on a limit: the clipped map is not smooth there
        for lim in (loop.params.u_min, loop.params.u_max):
            if math.isfinite(lim) and np.any(np.abs(u_lin[:loop.nch] - lim) <= 1e-12 * (1.0 + abs(lim))):
                active = True
    if active:
        notes.append("the equilibrium's command lies on or beyond a command limit: the analysis describes the "
                     "loop without the limit")
    lab = loop.labels
    return LocalAnalysis(
        controller=controller.name, plant=plant, equation=controller.spec.equation, rate=float(rate),
        setpoint=(float(setpoint[0]), float(setpoint[1])), labels=tuple(lab[i] for i in keep),
        fixed_point={lab[i]: float(X[i]) for i in keep}, command=(float(u_lin[0]), float(u_lin[1])),
        residual=res, start=start, newton_iterations=its, jacobian=Jk, eigenvalues=lam,
        modes=_modes(lam, loop.dt), excluded={lab[i]: float(J[i, i]) for i in np.flatnonzero(iso)},
        limits_active=active, notes=notes)


def vibration_threshold_D0(controller: Controller | str = "backstepping", params: Params | None = None,
                           setpoint: tuple[float, float] = (0.5, 0.0), *, zeta: float = VIBRATION_ZETA,
                           lo: float = 0.002, hi: float = 0.05, tol: float = 1e-5,
                           rate: float = 1000.0) -> VibrationThreshold:
    """The ``D0`` below which the least-damped mode of a law falls under the damping ratio ``zeta``.

    Bisection on ``D0`` of :attr:`LocalAnalysis.damping` (the smallest damping ratio of the
    linearised loop; a growing mode counts as negative, so instability is always below the
    threshold). ``zeta = 0`` gives the stability boundary itself.

    Parameters
    ----------
    controller : Controller or str
        The law (a name takes the paper's gains on the planar plant). Default: law (40).
    params : Params, optional
        Default: the Fig. 2 scenario, ``paper-sim`` with the tip force ``f0 = 2``.
    zeta : float
        Damping ratio that counts as a vibration (``VIBRATION_ZETA``; ``docs/stability.md``).
    lo, hi : float
        Bracket of ``D0``.
    tol : float
        Width of the final bracket.
    setpoint : (theta*, gamma*)
        The equilibrium whose linearisation is damped.
    rate : float
        Control rate (Hz).

    Returns
    -------
    VibrationThreshold
        ``D0`` is the upper end of the final bracket (the smallest ``D0`` found well damped).
    """
    ctrl = Controller(controller) if isinstance(controller, str) else controller
    params = preset("paper-sim").replace(f0=2.0) if params is None else params
    if not (0 < lo < hi):
        raise StabilityError("lo", f"need 0 < lo < hi, got lo={lo!r}, hi={hi!r}")
    evals: list[tuple[float, float]] = []

    def damping(d0: float) -> float:
        v = linearise(ctrl, params.replace(D0=d0), setpoint, rate=rate).damping
        evals.append((d0, v))
        return v

    dlo, dhi = damping(lo), damping(hi)
    if dlo >= zeta or dhi < zeta:
        return VibrationThreshold(ctrl.name, zeta, None, lo, hi, dlo, dhi, tuple(evals))
    a, b = lo, hi
    while b - a > tol:
        m = 0.5 * (a + b)
        if damping(m) >= zeta:
            b = m
        else:
            a = m
    return VibrationThreshold(ctrl.name, zeta, b, lo, hi, dlo, dhi, tuple(evals))


# --------------------------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------------------------

#: Which of the paper's matrices belong to which law.
_LAW_MATRICES = {
    ("idapbc", "planar"): ("(31)", "(25)"),
    ("backstepping", "planar"): ("(37)", "(41)"),
    ("idapbc", "spatial"): ("(64)",),
}


def check(controller_name: str | Controller, plant: str | None = None, gains: Mapping[str, float] | None = None,
          params: Params | str | None = None, sigma0: float = 0.0, c1: float | None = None, c2: float | None = None,
          setpoint: tuple[float, float] = (0.5, 0.0), local: bool = True) -> StabilityReport:
    """The paper's stability conditions for a law and its gains, and the local analysis.

    For law (16): Lemma 1 (``alpha > 1/4``), (32a)-(32c) of the approximate Theta (31), and
    ``Theta(25) > 0``. For law (40): Lemma 1, ``Theta1(37) > 0`` and ``Theta2(41) > 0``. For the
    3D law (63): Lemma 1 and ``Theta'(64) > 0``. The PID (44), the SMC of Fig. 5 and the
    regulator law of Fig. 9 have no condition in the paper: only the local analysis is reported.

    Parameters
    ----------
    controller_name : str or Controller
        ``idapbc``, ``backstepping``, ``pid``, ``smc`` or ``regulator``; or a
        :class:`~softpneu.controllers.Controller` (its plant and gains with it).
    plant : {"planar", "spatial"}, optional
        The plant of a law given by name (default planar).
    gains : mapping, optional
        Gains; missing ones take the paper's values (or a Controller's own).
    params : Params or str, optional
        The model or a preset's name (default ``paper-sim``).
    sigma0 : float
        Bound of the time-varying disturbance in ``|sigma| <= sigma0 |q'|``.
    c1, c2 : float, optional
        Bound constants of (28); default: :func:`bound_constants` of the model.
    setpoint : (theta*, gamma*)
        Where ``h(theta)`` and ``V`` are evaluated, and the equilibrium of the local analysis.
    local : bool
        Run :func:`linearise` (a failure there becomes a note, ``local`` is then ``None``).

    Returns
    -------
    StabilityReport
        ``.holds`` is true when all of the paper's conditions hold.
    """
    ctrl, params = law_and_model(controller_name, params, plant=plant, gains=gains)
    plant = ctrl.spec.plant
    s0 = _check_sigma0(sigma0)
    th = _check_theta(float(setpoint[0]))
    eqs = _LAW_MATRICES.get((ctrl.name, plant), ())
    conditions: list[Condition] = []
    matrices: dict[str, float] = {}
    thetas: dict[str, StabilityMatrix] = {}
    limits: dict[str, float | None] = {}
    notes: list[str] = []
    source: dict[str, str] = {}
    c1u = c2u = None
    if eqs:
        c1u, c2u = _bounds(params, plant == "spatial", c1, c2)
        source = {"c1": "model" if c1 is None else "given", "c2": "model" if c2 is None else "given"}
        conditions.append(Condition.greater("alpha > 1/4 (observer (17))", "Lemma 1", ctrl.gains["alpha"], 0.25))
        for eq in eqs:
            m = MATRICES[eq](params, ctrl.gains, s0, c1u, c2u, th)
            thetas[m.name] = m
            matrices[m.name] = m.min_eigenvalue
            limits[m.name] = sigma0_limit(params, ctrl.gains, eq, c1=c1u, c2=c2u, theta_star=th)
            if eq == "(31)":
                conditions.extend(approx_conditions(params, ctrl.gains, s0))
            else:
                conditions.append(m.condition())
        if plant == "spatial":
            notes.append("Proposition 3 also needs k_I > rho_1 (Assumption 6), a constant the paper leaves open")
    else:
        if str(ctrl.law.origin.get("module", "")).startswith("softpneu."):
            notes.append(f"the paper states no stability condition for {ctrl.name} {ctrl.spec.equation}")
        else:  # a law of a file or a package: only the numerical linearisation applies
            notes.append(f"{ctrl.name} is not a law of the paper: the paper's sufficient conditions (Propositions "
                         "1-3, for idapbc and backstepping) do not apply to it; the local analysis is the numerical "
                         "linearisation of its loop")
    loc = None
    if local:
        try:
            loc = linearise(ctrl, params, setpoint)
        except (StabilityError, SetpointError, ArithmeticError, np.linalg.LinAlgError, RuntimeWarning) as e:
            # RuntimeWarning: only when warnings are errors (fsolve's "not making good progress")
            notes.append(f"local analysis not done: {e}")
    return StabilityReport(
        controller=ctrl.name, plant=plant, equation=ctrl.spec.equation, gains=dict(ctrl.gains), sigma0=s0,
        c1=c1u, c2=c2u, bounds_source=source, setpoint=(th, float(setpoint[1])),
        conditions=conditions, matrices=matrices, thetas=thetas, sigma0_limits=limits, local=loc, notes=notes)
