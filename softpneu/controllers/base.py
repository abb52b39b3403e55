"""The controller interface: gain schemas, the registry, and the stepped controller."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _layout as L
from ..errors import InputError
from . import _dispatch as D

__all__ = ["GainSpec", "ControllerSpec", "Controller", "ControllerError", "GainError",
           "CONTROLLERS", "PLANTS", "controller_spec", "controller_names"]

PLANTS = ("planar", "spatial")


class ControllerError(InputError):
    """Unknown controller or one that does not fit the plant (``.field``: controller or plant)."""

    def __init__(self, message: str, field: str = "controller") -> None:
        super().__init__(field, message, text=message)


class GainError(InputError):
    """A gain that is unknown, malformed or out of its bounds; ``.gain`` (= ``.field``) names it."""

    def __init__(self, gain: str, message: str) -> None:
        super().__init__(gain, message, text=f"gain {gain}: {message}")
        self.gain = gain


@dataclass(frozen=True)
class GainSpec:
    """One tuning parameter: its paper default, admissible range and meaning."""

    name: str
    default: float
    lo: float
    hi: float
    description: str
    lo_open: bool = True  # the lower bound itself is excluded (gains that must be > 0)

    def check(self, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            raise GainError(self.name, f"must be a number, got {value!r}")
        v = float(value)
        if math.isnan(v) or math.isinf(v):
            raise GainError(self.name, f"must be finite, got {v}")
        low_ok = v > self.lo if self.lo_open else v >= self.lo
        if not low_ok or v > self.hi:
            left = "(" if self.lo_open else "["
            raise GainError(self.name, f"{v:g} is outside {left}{self.lo:g}, {self.hi:g}]")
        return v

    def as_dict(self) -> dict[str, Any]:
        return dict(name=self.name, default=self.default, min=self.lo, max=self.hi,
                    exclusive_min=self.lo_open, description=self.description)


@dataclass(frozen=True)
class ControllerSpec:
    """A control law on one plant: what it is, its gains and what it logs."""

    name: str
    plant: str
    cid: int
    equation: str
    description: str
    gains: tuple[GainSpec, ...]
    estimates: tuple[str, ...]
    command: str = "flow"  # or "pressure" (the regulator), "native" (the actuator's own unit: openloop)
    uses_setpoint: bool = True  # False: the law ignores the setpoint (openloop), nothing to check

    def defaults(self) -> dict[str, float]:
        return {g.name: g.default for g in self.gains}

    def as_dict(self) -> dict[str, Any]:
        return dict(name=self.name, plant=self.plant, equation=self.equation,
                    description=self.description, command=self.command, uses_setpoint=self.uses_setpoint,
                    gains=[g.as_dict() for g in self.gains], estimates=list(self.estimates))


def _g(name: str, default: float, desc: str, hi: float = 1e4, lo: float = 0.0, lo_open: bool = True) -> GainSpec:
    return GainSpec(name, default, lo, hi, desc, lo_open)


_KP = _g("kp", 0.5, "proportional gain shaping the closed-loop potential energy (12)", hi=100)
_KM = _g("km", 2.5, "scales the closed-loop inertia M_d = k_m M; acts as a derivative gain", hi=1e3)
_ALPHA = _g("alpha", 4.0, "rate of the disturbance observer (17)")
_ALPHA_P = _g("alpha_p", 2.5, "rate of the exhaust-outflow observer (22), alpha'")
_PID = (
    _g("Kp", 50.0, "proportional gain of (44)", hi=1e6, lo_open=False),
    _g("Kd", 10.0, "derivative gain of (44)", hi=1e6, lo_open=False),
    _g("Ki", 10.0, "integral gain of (44)", hi=1e6, lo_open=False),
)
_SMC = (
    _g("Ke", 5.0, "error gain of the sliding variable", hi=1e6, lo_open=False),
    _g("Ki", 30.0, "integral gain of the sliding variable", hi=1e6, lo_open=False),
    _g("mu", 10.0, "boundary-layer width of tanh(S/mu)", hi=1e6),
    _g("beta0", 5.0, "constant switching gain", hi=1e6, lo_open=False),
)

CONTROLLERS: dict[tuple[str, str], ControllerSpec] = {}


def _register(spec: ControllerSpec) -> None:
    CONTROLLERS[(spec.name, spec.plant)] = spec


_register(ControllerSpec(
    "idapbc", "planar", D.IDAPBC, "(16)",
    "IDA-PBC law (16) with the adaptive observers (17) and (22)",
    (_KP, _KM, _g("ki", 30.0, "rate of the pressure error zeta (S33 = k_i/(A r h))"), _ALPHA, _ALPHA_P),
    ("delta0_hat", "delta_e_hat", "zeta")))
_register(ControllerSpec(
    "idapbc", "spatial", D.IDAPBC3D, "(63)",
    "3D IDA-PBC law (63) with the observers (17), (22) per chamber and (49)",
    (_KP, _KM, _g("ki", 20.0, "rate of the pressure error varsigma (k_i = k_i')"),
     _g("kI", 20.0, "rate of the bending-plane observer (49), k_I"), _ALPHA, _ALPHA_P),
    ("delta0_hat", "delta_e1_hat", "delta_e2_hat", "varsigma", "eta_hat")))
_register(ControllerSpec(
    "backstepping", "planar", D.BACKSTEPPING, "(40)",
    "backstepping law (40) with the virtual pressure (34) and the observers (17), (22)",
    (_KP, _KM, _g("ki", 5.0, "rate of the pressure error P - P*"), _ALPHA, _ALPHA_P),
    ("delta0_hat", "delta_e_hat", "P_star")))
for _plant in PLANTS:
    _register(ControllerSpec(
        "pid", _plant, D.PID, "(44)",
        "PID (44) on theta" + (" and, for u2, on gamma" if _plant == "spatial" else ""),
        _PID, ("integral_theta", "integral_gamma") if _plant == "spatial" else ("integral_theta",)))
    _register(ControllerSpec(
        "smc", _plant, D.SMC, "Fig. 5",
        "sliding-mode law of Fig. 5 with tanh switching" + (", per axis" if _plant == "spatial" else ""),
        _SMC, ("S_theta", "S_gamma") if _plant == "spatial" else ("S_theta",)))
_register(ControllerSpec(
    "regulator", "planar", D.REGULATOR, "Fig. 9",
    "law of [12] for a digital pressure regulator (Fig. 9); its command is a pressure",
    (_g("kp", 0.3, "proportional gain", hi=100), _g("km", 20.0, "inertia scaling", hi=1e3),
     _g("kv", 1.0, "velocity gain (k_v/k_m theta')", hi=1e4, lo_open=False),
     _g("alpha", 10.0, "rate of the disturbance observer (17)")),
    ("delta0_hat", "P_cmd"), command="pressure"))
_OPEN = ("constant command of chamber {i} in the actuator's own unit: servo position 0..1 (servo needle valve), "
         "flow (ideal actuator, clipped to [u_min, u_max]) or absolute pressure (regulator, within [Patm, P0])")
for _plant in PLANTS:
    _register(ControllerSpec(
        "openloop", _plant, D.OPENLOOP, "-",
        "open loop: a constant command per chamber in the actuator's own unit; ignores the setpoint",
        tuple(_g(f"u{i}", 0.0, _OPEN.format(i=i), hi=1e6, lo_open=False)
              for i in range(1, 3 if _plant == "spatial" else 2)),
        (), command="native", uses_setpoint=False))


def controller_names() -> list[str]:
    return sorted({name for name, _ in CONTROLLERS})


def controller_spec(name: str, plant: str = "planar") -> ControllerSpec:
    """The spec of controller ``name`` on ``plant``; :class:`ControllerError` if none."""
    if plant not in PLANTS:
        raise ControllerError(f"unknown plant {plant!r} (known: {', '.join(PLANTS)})", field="plant")
    if name not in controller_names():
        raise ControllerError(f"unknown controller {name!r} (known: {', '.join(controller_names())})")
    try:
        return CONTROLLERS[(name, plant)]
    except KeyError:
        plants = [p for (n, p) in CONTROLLERS if n == name]
        raise ControllerError(f"controller {name!r} runs on the {', '.join(plants)} plant only, not {plant}") from None


class Controller:
    """A control law with its gains and internal state, stepped in discrete time.

    ``step(y, setpoint, dt)`` takes the measurement vector ``y`` (``t, theta, gamma,
    theta', gamma', P1, P2, P3``) and returns the chamber commands ``u`` (flows, or
    pressures for the regulator) and the law's internal estimates for logging. The
    same compiled law runs in offline simulation, on the simulated rig and on hardware.
    """

    def __init__(self, name: str, plant: str = "planar", gains: Mapping[str, Any] | None = None) -> None:
        self.spec = controller_spec(name, plant)
        self.gains = self.check_gains(self.spec, gains or {})
        self.g = np.array([self.gains[s.name] for s in self.spec.gains], dtype=float)
        self.cs = np.zeros(L.NCS)
        self.u = np.zeros(2)
        self.est = np.zeros(L.NEST)
        self.par: np.ndarray | None = None

    @staticmethod
    def check_gains(spec: ControllerSpec, gains: Mapping[str, Any]) -> dict[str, float]:
        known = {s.name: s for s in spec.gains}
        for name in gains:
            if name not in known:
                raise GainError(name, f"unknown for {spec.name} (known: {', '.join(known)})")
        out = spec.defaults()
        for name, value in gains.items():
            out[name] = known[name].check(value)
        return out

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def estimate_names(self) -> tuple[str, ...]:
        return self.spec.estimates

    def reset(self, par: np.ndarray, y: np.ndarray) -> None:
        """Initialise the internal state from the first measurement."""
        self.par = par
        D.ctrl_init(self.spec.cid, np.asarray(y, float), self.g, par, self.cs)

    def step(self, y: np.ndarray, setpoint: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        assert self.par is not None, "reset() first"
        D.ctrl_step(self.spec.cid, np.asarray(y, float), np.asarray(setpoint, float), self.g, self.par,
                    self.cs, dt, self.u, self.est)
        return self.u, self.est[: len(self.spec.estimates)]
