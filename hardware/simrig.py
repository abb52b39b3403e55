"""The simulated rig: softpneu's plant behind the rig interface, on virtual time.

The actuator model (ideal flow, servo needle valve with slew and dead band, pressure
regulator) is the plant's own (``Params.actuator``, applied in ``Plant.write``). This module
adds what a real rig's sensors do to the measurement, all off by default:

- the motion tracker delivers ``theta, gamma`` (and their rates) at ``tracker_rate`` Hz,
  held between its samples, with Gaussian noise ``tracker_noise`` (rad) and ``rate_noise`` (rad/s);
- the pressure sensors add Gaussian noise ``pressure_noise`` (bar) to each chamber's pressure.

With the default :class:`SensorModel` a SimRig session is sample for sample the offline
simulation of :func:`softpneu.simulate.simulate` for the same inputs.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from softpneu import layout as L
from softpneu import specialise  # noqa: F401  (registers each shape's own step for Plant.write)
from softpneu.errors import InputError
from softpneu.params import Params
from softpneu.plant import Plant

from .rig import Rig, RigError

__all__ = ["SimRig", "SensorModel", "SensorError"]


class SensorError(InputError):
    """An invalid sensor-model setting; ``.field`` names it."""


@dataclass(frozen=True)
class SensorModel:
    """Sensor imperfections of the simulated rig (all off by default)."""

    tracker_rate: float | None = None  # Hz; None: a fresh pose every control tick
    tracker_noise: float = 0.0  # rad, standard deviation on theta and gamma
    rate_noise: float = 0.0  # rad/s, standard deviation on theta' and gamma'
    pressure_noise: float = 0.0  # bar, standard deviation on each chamber pressure
    seed: int = 0  # random generator seed (runs are reproducible)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "tracker_rate" and v is None:
                continue
            if f.name == "seed":
                if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                    raise SensorError("seed", f"must be a non-negative integer, got {v!r}")
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise SensorError(f.name, f"must be a number, got {v!r}")
            if not math.isfinite(float(v)):
                raise SensorError(f.name, f"must be finite, got {v!r}")
            if f.name == "tracker_rate":
                if not 0.0 < v <= 1e5:
                    raise SensorError(f.name, f"must be in (0, 100000] Hz, got {v:g}")
            elif v < 0:
                raise SensorError(f.name, f"must not be negative, got {v:g}")

    @property
    def ideal(self) -> bool:
        return (self.tracker_rate is None and self.tracker_noise == 0 and self.rate_noise == 0
                and self.pressure_noise == 0)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class SimRig(Rig):
    """A :class:`~softpneu.plant.Plant` with sensor models; time advances by ``dt`` per write.

    ``params`` are used as given: pass the parameters the closed loop runs with (see
    :func:`softpneu.simulate.prepare`, which switches to the regulator for a pressure command).
    """

    kind = "sim"

    def __init__(self, params: Params, spatial: bool = False, sensors: SensorModel | None = None,
                 integrator: str = "ros2") -> None:
        super().__init__()
        self.params = params
        self.spatial = bool(spatial)
        self.sensors = sensors or SensorModel()
        self.integrator = integrator
        self.plant: Plant | None = None
        self._u = np.zeros(2)
        self._fault: str | None = None
        self._native = False

    @property
    def native(self) -> bool:
        """The command written is in the actuator's own unit (``openloop``); set by ClosedLoop.

        Forwarded to the plant: without it an ``openloop`` servo position was taken for a flow and
        turned into a servo position again (0.6 became a fully open valve), so every sim-rig session
        with a sensor model (the ones not run on the compiled loop) disagreed with the replay."""
        return self._native

    @native.setter
    def native(self, value: bool) -> None:
        self._native = bool(value)
        if self.plant is not None:
            self.plant.native = self._native

    # -- life cycle ---------------------------------------------------------------------------
    def _do_open(self) -> None:
        self.plant = Plant(self.params, self.spatial, integrator=self.integrator, native=self._native)
        self._rng = np.random.default_rng(self.sensors.seed)
        self._pose = np.zeros(4)  # held tracker sample: theta, gamma, theta', gamma'
        self._next_pose_t = -math.inf

    def _do_disarm(self) -> None:
        self._u = np.zeros(2)  # valves closed: no inflow

    @property
    def par(self) -> np.ndarray:
        """The packed parameter array of the plant (what a model-based controller is reset with)."""
        return self.params.to_array(self.spatial)

    @property
    def t(self) -> float:
        return 0.0 if self.plant is None else self.plant.t

    def inject_fault(self, message: str = "injected fault") -> None:
        """Make the next read or write fail with :class:`RigError` (tests and demos)."""
        self._fault = message

    def _check_fault(self) -> None:
        if self._fault is not None:
            raise RigError(self._fault)

    # -- io ------------------------------------------------------------------------------------
    def read(self) -> np.ndarray:
        self._check_readable()
        self._check_fault()
        assert self.plant is not None
        y = self.plant.read()
        s = self.sensors
        if s.ideal:
            return y
        if s.tracker_rate is not None:
            if y[L.Y_T] >= self._next_pose_t - 1e-12:
                self._pose[:] = (y[L.Y_THETA], y[L.Y_GAMMA], y[L.Y_THETA_DOT], y[L.Y_GAMMA_DOT])
                self._add_tracker_noise(self._pose)
                self._next_pose_t = (math.floor(y[L.Y_T] * s.tracker_rate + 1e-9) + 1) / s.tracker_rate
            y[L.Y_THETA], y[L.Y_GAMMA], y[L.Y_THETA_DOT], y[L.Y_GAMMA_DOT] = self._pose
        else:
            pose = np.array([y[L.Y_THETA], y[L.Y_GAMMA], y[L.Y_THETA_DOT], y[L.Y_GAMMA_DOT]])
            self._add_tracker_noise(pose)
            y[L.Y_THETA], y[L.Y_GAMMA], y[L.Y_THETA_DOT], y[L.Y_GAMMA_DOT] = pose
        if s.pressure_noise > 0:
            nch = 2 if self.spatial else 1
            y[L.Y_P1:L.Y_P1 + nch] += self._rng.normal(0.0, s.pressure_noise, nch)
        return y

    def _add_tracker_noise(self, pose: np.ndarray) -> None:
        s = self.sensors
        if s.tracker_noise > 0:
            pose[0] += self._rng.normal(0.0, s.tracker_noise)
            if self.spatial:
                pose[1] += self._rng.normal(0.0, s.tracker_noise)
        if s.rate_noise > 0:
            pose[2] += self._rng.normal(0.0, s.rate_noise)
            if self.spatial:
                pose[3] += self._rng.normal(0.0, s.rate_noise)

    def write(self, u: np.ndarray, dt: float) -> None:
        self._check_armed()
        self._check_fault()
        assert self.plant is not None
        self._u = np.array(u, dtype=float)
        self.plant.write(self._u, dt)

    def hold(self, dt: float, n: int) -> None:
        """Integrate ``n`` periods of ``dt`` with the last command (the actuator keeps moving)."""
        if self.plant is None or self.state != "armed":
            return
        for _ in range(int(n)):
            self.plant.write(self._u, dt)

    def describe(self) -> dict[str, Any]:
        return dict(kind=self.kind, state=self.state, plant="spatial" if self.spatial else "planar",
                    actuator=self.params.actuator, integrator=self.integrator, sensors=self.sensors.as_dict(),
                    virtual_time=True)
