"""Model parameters, their validation and the paper's presets.

Every quantity of the model of Section 2 (and of the actuators and disturbances
around it) lives in one frozen dataclass, :class:`Params`. Construction validates
every field, so a plant can never be built from a non-positive stiffness, a NaN
or a missing link; the error names the parameter.

Units follow the paper's illustrative set (pressures in bar, ``R_s T`` with
``R_s = 287`` and ``T = 293``); see ``docs/model.md``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from . import layout as L
from .errors import InputError

__all__ = ["Params", "ParamError", "PRESETS", "preset", "ACTUATORS", "EXHAUST_MODELS"]

ACTUATORS = ("flow", "servo", "regulator")
EXHAUST_MODELS = ("constant", "orifice")


class ParamError(InputError):
    """An invalid model parameter; ``.param`` (= ``.field``) names it."""

    def __init__(self, param: str, message: str) -> None:
        super().__init__(param, message)
        self.param = param


def _p(default: Any, doc: str, *, positive: bool = False, nonneg: bool = False,
       lo: float | None = None, hi: float | None = None, unit: str = "") -> Any:
    return field(default=default, metadata=dict(doc=doc, positive=positive, nonneg=nonneg,
                                                lo=lo, hi=hi, unit=unit))


@dataclass(frozen=True)
class Params:
    """Parameters of the rigid-link model (1)-(5), (48) and its surroundings.

    Defaults are the simulation set of Section 5.1 (``preset("paper-sim")``).
    """

    # Section 2: the rigid-link model
    n: int = _p(3, "number of virtual bending links", lo=1, hi=20)
    m_T: float = _p(1.5, "total mass of the links (point masses at link midpoints)", positive=True)
    l_T: float = _p(0.1, "total length of the links", positive=True)
    k: float = _p(2.0, "structural stiffness per joint", positive=True)
    D0: float = _p(0.03, "linear damping per joint (Assumption 2)", positive=True)
    D1: float = _p(0.01, "quadratic damping per joint, D = D0 + D1*q'^2", nonneg=True)
    A: float = _p(10.0, "chamber cross-section area", positive=True)
    r: float = _p(0.003, "distance of the chamber centroid from the section centre", positive=True)
    V0: float = _p(10.0, "dead volume (chamber and pipes), 10*A*l_T in Section 5.1", positive=True)
    Rs: float = _p(287.0, "specific gas constant of air", positive=True)
    T: float = _p(293.0, "temperature (K)", positive=True)
    Patm: float = _p(1.0, "atmospheric pressure (bar)", positive=True)
    P0: float = _p(6.0, "supply pressure (bar)", positive=True)
    # exhaust (Assumption 4 and reading note 9)
    exhaust: str = _p("constant", "exhaust model: constant outflow (Assumption 4) or orifice")
    delta_e: float = _p(2e-4, "constant exhaust outflow delta' (not given in the paper)", nonneg=True)
    exhaust_C: float = _p(1.7e-5, "orifice exhaust conductance: outflow = C*P*psi(Patm/P)", nonneg=True)
    exhaust_band: float = _p(0.02, "gauge pressure below which a vent's outflow fades to zero", positive=True)
    # command limits and valve physics (reading note 10)
    u_min: float = _p(0.0, "smallest flow command (0: the circuit only adds air)")
    u_max: float = _p(math.inf, "largest flow command (the valve's maximum flow)")
    actuator: str = _p("flow", "actuator: ideal flow, servo needle valve or pressure regulator")
    valve_C0: float = _p(1e-3, "needle valve conductance at full opening, C = C0*u", positive=True)
    rho0: float = _p(1.2, "gas density at supply conditions", positive=True)
    servo_slew: float = _p(1 / 0.7, "servo slew rate, full range (180 deg) per second", positive=True)
    servo_deadband: float = _p(0.005, "servo dead band, fraction of full range", nonneg=True, hi=0.5)
    valve2_scale: float = _p(1.0, "conductance of valve 2 (chamber 2) relative to valve_C0", positive=True)
    servo2_deadband: float = _p(0.005, "dead band of servo 2 (its valve's friction), fraction of full range",
                                nonneg=True, hi=0.5)
    regulator_tau: float = _p(0.01, "pressure regulator time constant (s)", positive=True)
    # disturbances (Sections 5.1 and 5.2)
    f0: float = _p(0.0, "tip force along the rest axis; bends against positive theta")
    tip_mass: float = _p(0.0, "tip mass under gravity", nonneg=True)
    self_weight: bool = _p(False, "include the links' own weight")
    g: float = _p(9.81, "gravitational acceleration, along -x (against positive bending)", nonneg=True)
    sigma_amp: float = _p(0.0, "amplitude of the bounded time-varying disturbance sigma", nonneg=True)
    sigma_freq: float = _p(1.0, "frequency of sigma (Hz)", nonneg=True)
    # spatial model details (reading note 11)
    phi_reg: float = _p(0.05, "gauge pressure regularising the orientation map (1) near zero bending",
                        positive=True)
    phi_tau: float = _p(0.05, "time constant with which the bending plane follows the orientation (1) (s)",
                        positive=True)
    crit_ratio: float = _p(0.528, "critical pressure ratio of air", positive=True, hi=0.99)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            meta = f.metadata
            if f.name == "exhaust":
                if value not in EXHAUST_MODELS:
                    raise ParamError(f.name, f"must be one of {', '.join(EXHAUST_MODELS)}, got {value!r}")
                continue
            if f.name == "actuator":
                if value not in ACTUATORS:
                    raise ParamError(f.name, f"must be one of {', '.join(ACTUATORS)}, got {value!r}")
                continue
            if f.name == "self_weight":
                if not isinstance(value, (bool, np.bool_)):
                    raise ParamError(f.name, f"must be true or false, got {value!r}")
                continue
            if f.name == "n":
                if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                    raise ParamError("n", f"must be an integer, got {value!r}")
                if not 1 <= value <= 20:
                    raise ParamError("n", f"must be between 1 and 20, got {value}")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise ParamError(f.name, f"must be a number, got {value!r}")
            value = float(value)
            if math.isnan(value):
                raise ParamError(f.name, "must be a number, got NaN")
            if math.isinf(value) and f.name != "u_max":
                raise ParamError(f.name, f"must be finite, got {value}")
            if meta["positive"] and not value > 0:
                raise ParamError(f.name, f"must be positive, got {value:g}")
            if meta["nonneg"] and value < 0:
                raise ParamError(f.name, f"must not be negative, got {value:g}")
            if meta["hi"] is not None and value > meta["hi"]:
                raise ParamError(f.name, f"must be at most {meta['hi']:g}, got {value:g}")
        if not self.u_max > self.u_min:
            raise ParamError("u_max", f"must exceed u_min ({self.u_min:g}), got {self.u_max:g}")
        if self.P0 <= self.Patm:
            raise ParamError("P0", f"supply must exceed atmospheric pressure ({self.Patm:g}), got {self.P0:g}")

    # -- derived quantities ------------------------------------------------------------
    @property
    def RsT(self) -> float:
        """``R_s * T``: the gas constant times temperature in (3)."""
        return self.Rs * self.T

    def replace(self, **changes: Any) -> Params:
        """A copy with ``changes`` applied (and validated)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            name = sorted(unknown)[0]
            raise ParamError(name, f"unknown parameter (known: {', '.join(self.names())})")
        return dataclasses.replace(self, **changes)

    def with_overrides(self, overrides: dict[str, str]) -> Params:
        """Apply ``NAME=VALUE`` strings (as given on the command line)."""
        typed: dict[str, Any] = {}
        kinds = {f.name: f.type for f in fields(self)}
        for name, text in overrides.items():
            if name not in kinds:
                raise ParamError(name, f"unknown parameter (known: {', '.join(self.names())})")
            typed[name] = parse_value(name, kinds[name], text)
        return self.replace(**typed)

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @classmethod
    def describe(cls) -> list[dict[str, Any]]:
        """One dict per parameter: name, default, description (for docs and the API)."""
        out = []
        for f in fields(cls):
            out.append(dict(name=f.name, default=f.default, doc=f.metadata["doc"]))
        return out

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def to_array(self, spatial: bool) -> np.ndarray:
        """Pack into the float64 layout of :mod:`softpneu.layout` for the kernels."""
        a = np.zeros(L.NPAR)
        a[L.N] = self.n
        a[L.MT] = self.m_T
        a[L.LT] = self.l_T
        a[L.K] = self.k
        a[L.D0] = self.D0
        a[L.D1] = self.D1
        a[L.AREA] = self.A
        a[L.RAD] = self.r
        a[L.V0] = self.V0
        a[L.RST] = self.RsT
        a[L.PATM] = self.Patm
        a[L.PSUP] = self.P0
        a[L.EXH_MODEL] = EXHAUST_MODELS.index(self.exhaust)
        a[L.EXH_FLOW] = self.delta_e
        a[L.EXH_C] = self.exhaust_C
        a[L.UMIN] = self.u_min
        a[L.UMAX] = self.u_max
        a[L.ACT] = ACTUATORS.index(self.actuator)
        a[L.VALVE_C0] = self.valve_C0
        a[L.RHO0] = self.rho0
        a[L.SLEW] = self.servo_slew
        a[L.DEADBAND] = self.servo_deadband
        a[L.REG_TAU] = self.regulator_tau
        a[L.F0] = self.f0
        a[L.TIP_MASS] = self.tip_mass
        a[L.SELF_WEIGHT] = 1.0 if self.self_weight else 0.0
        a[L.GRAV] = self.g
        a[L.SIG_AMP] = self.sigma_amp
        a[L.SIG_FREQ] = self.sigma_freq
        a[L.SPATIAL] = 1.0 if spatial else 0.0
        a[L.PHI_REG] = self.phi_reg
        a[L.CRIT] = self.crit_ratio
        a[L.EXH_BAND] = self.exhaust_band
        a[L.PHI_TAU] = self.phi_tau
        a[L.VALVE2_SCALE] = self.valve2_scale
        a[L.DEADBAND2] = self.servo2_deadband
        return a


def parse_value(name: str, kind: Any, text: str) -> Any:
    """Parse one ``VALUE`` for parameter ``name`` of dataclass type ``kind``."""
    kind = str(kind)
    text = text.strip()
    if kind == "bool":
        low = text.lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ParamError(name, f"must be true or false, got {text!r}")
    if kind == "str":
        return text
    if kind == "int":
        try:
            return int(text)
        except ValueError:
            raise ParamError(name, f"must be an integer, got {text!r}") from None
    try:
        return float(text)
    except ValueError:
        raise ParamError(name, f"must be a number, got {text!r}") from None


_SIM = Params()
#: The twin's needle-valve conductance at full opening (model units, C = C0*u of Section 5.2).
TWIN_C0 = 1.2e-5
PRESETS: dict[str, Params] = {
    # Section 5.1: k = 2, A = 10, r = 0.003, D0 = 0.03, D1 = 0.01, m_T = 1.5, l_T = 0.1,
    # V0 = 10*A*l_T, R_s = 287, T = 293, P0 = 6 bar. Ideal flow, no upper flow limit.
    "paper-sim": _SIM,
    # The same with the flow command clipped to what a real valve gives (reading note 10).
    "paper-sim-clipped": _SIM.replace(u_max=0.01),
    # Section 5.2, the twin of the paper's rig (docs/experiments.md gives each choice and its
    # evidence): m_T = 1.5, l_T = 0.03, k = 1, D0 = 0.03, D1 = 0.015, P0 = 4 bar, the rest as in
    # 5.1 (so V0 = 10*A*l_T = 3, dead volume and pipes). Servo needle valves (180 deg in 0.7 s),
    # orifice exhausts 1.5 times the valve's conductance: a fully open valve holds 2.9 bar
    # absolute (below 3). The conductance scale sets the exhaust's time constant
    # V0/(R_s T C_exh) = 2.0 s, which decides the settling of law (16) (6.5 s in Fig. 9).
    # Valve 2 passes 20 % less and its servo sticks more (Fig. 8's gamma overshoot).
    # regulator_tau: the chamber pressure's lag behind the digital regulator of [12] with its
    # pipe, fitted to Fig. 9's 5 s (the regulator alone, 10 ms, gives 0.6 s).
    "prototype": _SIM.replace(l_T=0.03, k=1.0, D1=0.015, V0=3.0, P0=4.0, actuator="servo",
                              exhaust="orifice", valve_C0=TWIN_C0, exhaust_C=1.5 * TWIN_C0,
                              u_max=TWIN_C0 * 4.0 * 1.2, servo_deadband=0.005,
                              valve2_scale=0.8, servo2_deadband=0.015, regulator_tau=1.3),
}


def preset(name: str) -> Params:
    """The named parameter preset (``paper-sim``, ``paper-sim-clipped``, ``prototype``).

    Parameters
    ----------
    name : str
        The preset's name.

    Returns
    -------
    Params
        A fresh copy (``ParamError`` for an unknown name).
    """
    try:
        return PRESETS[name]
    except KeyError:
        raise ParamError("preset", f"unknown preset {name!r} (known: {', '.join(PRESETS)})") from None
