"""The controller interface: the paper's laws in the registry, and the stepped controller."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from .. import laws as _laws
from .. import layout as L
from ..laws import (
    CONTROLLERS,
    PLANTS,
    ControllerError,
    ControllerSpec,
    GainError,
    GainSpec,
    Law,
)

__all__ = ["GainSpec", "ControllerSpec", "Controller", "ControllerError", "GainError",
           "CONTROLLERS", "PLANTS", "controller_spec", "controller_names"]

_laws.law_names()  # registers the paper's seven laws (softpneu.laws.PAPER_MODULES)


def controller_names() -> list[str]:
    """The controllers' names, sorted (each runs on the plants its specs name)."""
    return _laws.law_names()


def controller_spec(name: str, plant: str = "planar") -> ControllerSpec:
    """The spec of controller ``name`` on ``plant``; :class:`ControllerError` if none.

    Parameters
    ----------
    name : str
        The controller (:func:`controller_names`).
    plant : {'planar', 'spatial'}
        The plant it runs on.

    Returns
    -------
    ControllerSpec
        Its gains (defaults, bounds), estimates and command kind.
    """
    _laws.get(name, plant)  # ControllerError naming the known laws if there is none
    return CONTROLLERS[(name, plant)]  # the registered view: one object per law and plant


class Controller:
    """A control law with its gains and internal state, stepped in discrete time.

    ``step(y, setpoint, dt)`` takes the measurement vector ``y`` (``t, theta, gamma,
    theta', gamma', P1, P2, P3``) and returns the chamber commands ``u`` (flows, or
    pressures for the regulator) and the law's internal estimates for logging. The
    same compiled law runs in offline simulation, on the simulated rig and on hardware.
    """

    def __init__(self, name: str, plant: str = "planar", gains: Mapping[str, Any] | None = None) -> None:
        self.spec = controller_spec(name, plant)
        self.law: Law = self.spec.law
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
        """Initialise the internal state from the first measurement (the slots zeroed first)."""
        self.par = par
        self.cs[:] = 0.0
        self.law.init(np.ascontiguousarray(y, float), self.g, par, self.cs)

    def step(self, y: np.ndarray, setpoint: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        assert self.par is not None, "reset() first"
        self.law.step(np.ascontiguousarray(y, float), np.ascontiguousarray(setpoint, float), self.g, self.par,
                      self.cs, float(dt), self.u, self.est)
        return self.u, self.est[: len(self.spec.estimates)]
