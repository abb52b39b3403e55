"""What every softpneu environment shares: options, spaces, observations, episodes.

A :class:`Task` is the validated set of options of ``softpneu/Planar-v0``, ``softpneu/Spatial-v0``,
``softpneu/Rig-v0`` and the vector environment; the simulated and the rig environments differ only
in what advances the loop. ``docs/envs.md`` documents every option.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces

from .. import layout as L
from ..controllers import Controller
from ..equilibrium import check_setpoint
from ..jit import interpreted
from ..params import Params, preset
from ..plant import INTEGRATORS, Plant, plant_sizes, substeps_for
from ..simulate import prepare
from .randomize import draw, parse_uncertainty
from .reward import Reward

__all__ = ["Task", "OPTIONS", "DEFAULT_COMMAND_LIMIT"]

#: Every option an environment takes (anything else is refused, naming it).
OPTIONS = ("plant", "preset", "params", "setpoint", "setpoint_range", "ticks_per_step", "rate", "max_seconds",
           "residual", "gains", "privileged", "reward", "pressure_limit", "randomize", "command_limit",
           "integrator")
#: The action's upper bound where the model has no flow limit (``paper-sim``: u_max = inf): the valve
#: maximum of ``paper-sim-clipped`` (reading note 10), ten times the largest flow law (16) commands.
DEFAULT_COMMAND_LIMIT = 0.01
#: Bounds of the observation space; observations are clipped into them.
_BOUNDS = dict(theta=(-2 * math.pi, 2 * math.pi), gamma=(-2 * math.pi, 2 * math.pi),
               theta_dot=(-1e4, 1e4), gamma_dot=(-1e4, 1e4), P=(0.0, 1e3), est=(-1e9, 1e9))


def _number(name: str, v: Any, lo: float | None = None, hi: float | None = None, integer: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}: must be a number, got {v!r}")
    f = float(v)
    if not math.isfinite(f):
        raise ValueError(f"{name}: must be finite, got {v!r}")
    if integer and f != int(f):
        raise ValueError(f"{name}: must be an integer, got {v!r}")
    if (lo is not None and f < lo) or (hi is not None and f > hi):
        raise ValueError(f"{name}: must be in [{lo:g}, {hi:g}], got {v!r}")
    return f


@dataclass
class Task:
    """The validated options of an environment and what follows from them."""

    plant: str
    params: Params  # nominal, as the loop runs it (a pressure law gets the regulator)
    setpoint: tuple[float, float]
    setpoint_range: tuple[tuple[float, float], tuple[float, float]] | None
    ticks_per_step: int
    rate: float
    max_seconds: float
    residual: Controller | None
    privileged: bool
    reward: Reward
    pressure_limit: float
    ranges: dict[str, tuple[float, float]]
    command_limit: tuple[float, float]
    integrator: str
    preset: str = "paper-sim"
    obs_names: tuple[str, ...] = field(default=())
    action_space: spaces.Box = field(init=False)
    observation_space: spaces.Box = field(init=False)

    # -- construction -------------------------------------------------------------------------------
    @classmethod
    def from_options(cls, options: Mapping[str, Any], rig: bool = False) -> Task:
        """Validate ``options`` (gymnasium.make's keyword arguments); ValueError naming the bad one."""
        unknown = [k for k in options if k not in OPTIONS]
        if unknown:
            raise ValueError(f"{unknown[0]}: unknown option (known: {', '.join(OPTIONS)})")
        o = dict(options)
        plant = o.get("plant", "planar")
        if plant not in ("planar", "spatial"):
            raise ValueError(f"plant: must be planar or spatial, got {plant!r}")
        spatial = plant == "spatial"
        name = o.get("preset", "paper-sim")
        params = preset(name)
        given = o.get("params")
        if isinstance(given, Params):
            params = given
        elif isinstance(given, Mapping):
            params = params.replace(**given)  # ParamError (a ValueError) names the parameter
        elif given is not None:
            raise ValueError(f"params: must be a Params or a mapping of parameters, got {type(given).__name__}")
        residual = None
        if o.get("residual") is not None:
            residual = Controller(o["residual"], plant, o.get("gains"))  # ControllerError/GainError: ValueErrors
            params = prepare(residual, params, plant)
        elif o.get("gains") is not None:
            raise ValueError("gains: only with residual=<law> (the law whose output the action adds to)")
        tps = int(_number("ticks_per_step", o.get("ticks_per_step", 10), 1, 1e6, integer=True))
        rate = _number("rate", o.get("rate", 1000.0), 1.0, 1e5)
        max_seconds = _number("max_seconds", o.get("max_seconds", 10.0), 0.0, 1e6)
        if max_seconds * rate < tps:
            raise ValueError(f"max_seconds: {max_seconds:g} s is shorter than one step ({tps} ticks at {rate:g} Hz)")
        integrator = o.get("integrator", "ros2")
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator: must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
        privileged = o.get("privileged", False)
        if not isinstance(privileged, (bool, np.bool_)):
            raise ValueError(f"privileged: must be true or false, got {privileged!r}")
        if privileged and rig:
            raise ValueError("privileged: a rig measures no joint state; only the simulated envs have it")
        sp = _setpoint_option("setpoint", o.get("setpoint", 0.5), spatial)
        sp_range = _range_option(o.get("setpoint_range"), spatial)
        for th, ga in ([sp] if sp_range is None else
                       [(a, b) for a in sp_range[0] for b in sp_range[1]]):
            check_setpoint(params, spatial, th, ga)  # SetpointError names theta or gamma
        plim = o.get("pressure_limit")
        plim = math.inf if plim is None else _number("pressure_limit", plim)
        if plim <= params.Patm:
            raise ValueError(f"pressure_limit: must exceed atmospheric pressure {params.Patm:g} bar, got {plim:g}")
        ranges = parse_uncertainty(o.get("randomize"), params)
        climit = _command_limit(o.get("command_limit"), params, residual)
        task = cls(plant=plant, params=params, setpoint=sp, setpoint_range=sp_range, ticks_per_step=tps, rate=rate,
                   max_seconds=max_seconds, residual=residual, privileged=bool(privileged),
                   reward=Reward.from_option(o.get("reward")), pressure_limit=plim, ranges=ranges,
                   command_limit=climit, integrator=integrator, preset=name)
        task._build_spaces()
        return task

    def _build_spaces(self) -> None:
        nch = self.nch
        lo, hi = self.action_bounds()
        self.action_space = spaces.Box(np.full(nch, lo), np.full(nch, hi), dtype=np.float64)
        names: list[str] = ["theta", "theta_dot"]
        if self.spatial:
            names += ["gamma", "gamma_dot"]
        names += [f"P{c + 1}" for c in range(nch)] + ["theta_ref"] + (["gamma_ref"] if self.spatial else [])
        if self.residual is not None:
            names += list(self.residual.estimate_names)
        if self.privileged:
            names += [f"x:{s}" for s in self.state_names()]
        self.obs_names = tuple(names)
        bounds = [self._bound(n) for n in names]
        self.observation_space = spaces.Box(np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds]),
                                            dtype=np.float64)

    def _bound(self, name: str) -> tuple[float, float]:
        base = name[2:] if name.startswith("x:") else name
        if base.startswith("P"):
            return _BOUNDS["P"]
        if base in ("theta", "theta_ref", "gamma", "gamma_ref", "phi") or base.startswith("q") and "d" not in base:
            return _BOUNDS["theta"]
        if base in ("theta_dot", "gamma_dot") or base.startswith("qd"):
            return _BOUNDS["theta_dot"]
        return _BOUNDS["est"]

    # -- derived ------------------------------------------------------------------------------------
    @property
    def spatial(self) -> bool:
        return self.plant == "spatial"

    @property
    def nch(self) -> int:
        return 2 if self.spatial else 1

    @property
    def dt(self) -> float:
        return 1.0 / self.rate

    @property
    def max_ticks(self) -> int:
        return int(round(self.max_seconds * self.rate))

    @property
    def native(self) -> bool:
        """The action is the command in the actuator's own unit (the ``openloop`` law), not a residual."""
        return self.residual is None

    @property
    def law(self) -> Controller:
        """The law the loop runs: the residual's, or ``openloop`` holding the action."""
        return self.residual if self.residual is not None else Controller("openloop", self.plant)

    @property
    def par(self) -> np.ndarray:
        """The nominal model, packed (what a law knows)."""
        return self.params.to_array(self.spatial)

    def state_names(self) -> list[str]:
        K, nch = interpreted(plant_sizes)(self.par)
        names = [f"q{i + 1}" for i in range(K)] + [f"qd{i + 1}" for i in range(K)] + [f"P{c + 1}" for c in range(nch)]
        return names + (["phi"] if self.spatial else [])

    def action_bounds(self) -> tuple[float, float]:
        """The action's range: the command itself, or what is added to the residual law's."""
        lo, hi = self.command_limit
        if self.residual is not None:
            s = 0.1 * (hi - lo)
            return -s, s
        return lo, hi

    def command_scale(self) -> float:
        """The scale of the effort term: the command's span."""
        return self.command_limit[1] - self.command_limit[0]

    def substeps(self) -> int:
        return 1 if self.integrator == "ros2" else substeps_for(self.par, self.dt)

    def initial_state(self, params: Params) -> np.ndarray:
        return Plant(params, self.spatial).initial_state()

    # -- episodes -----------------------------------------------------------------------------------
    def draw(self, rng: np.random.Generator) -> tuple[Params, tuple[float, float], dict[str, float]]:
        """The episode's model (domain randomisation) and setpoint, from the reset's generator."""
        params, values = draw(self.ranges, self.params, rng)
        sp = self.setpoint
        if self.setpoint_range is not None:
            (a, b), (c, d) = self.setpoint_range
            sp = (float(rng.uniform(a, b)), float(rng.uniform(c, d)) if self.spatial else 0.0)
        return params, sp, values

    def check_action(self, action: Any) -> np.ndarray:
        """The action as a float array of the space's shape, clipped to the space; ValueError if it cannot be."""
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"action: must be an array of {self.nch} number(s), got {action!r}") from None
        if a.shape != self.action_space.shape:
            if a.size == self.nch and a.ndim <= 1:
                a = a.reshape(self.action_space.shape)
            else:
                raise ValueError(f"action: expected shape {self.action_space.shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action: must be finite, got {a.tolist()}")
        return np.clip(a, self.action_space.low, self.action_space.high)

    def observe(self, y: np.ndarray, sp: tuple[float, float] | np.ndarray, est: np.ndarray | None = None,
                x: np.ndarray | None = None) -> np.ndarray:
        """The observation from a measurement ``y`` (``softpneu.layout`` order), clipped into the space."""
        parts = [y[L.Y_THETA], y[L.Y_THETA_DOT]]
        if self.spatial:
            parts += [y[L.Y_GAMMA], y[L.Y_GAMMA_DOT], y[L.Y_P1], y[L.Y_P2], sp[0], sp[1]]
        else:
            parts += [y[L.Y_P1], sp[0]]
        obs = np.array(parts, dtype=np.float64)
        if self.residual is not None:
            obs = np.concatenate([obs, np.asarray(est, float)[:len(self.residual.estimate_names)]])
        if self.privileged:
            obs = np.concatenate([obs, np.asarray(x, float)])
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def options(self) -> dict[str, Any]:
        """The options as plain data (stored with a rig episode's run)."""
        return dict(plant=self.plant, preset=self.preset, setpoint=list(self.setpoint),
                    setpoint_range=None if self.setpoint_range is None else [list(r) for r in self.setpoint_range],
                    ticks_per_step=self.ticks_per_step, rate=self.rate, max_seconds=self.max_seconds,
                    residual=None if self.residual is None else self.residual.name,
                    gains=None if self.residual is None else dict(self.residual.gains),
                    reward=dict(error=self.reward.error, effort=self.reward.effort, pressure=self.reward.pressure),
                    pressure_limit=None if math.isinf(self.pressure_limit) else self.pressure_limit,
                    randomize={k: list(v) for k, v in self.ranges.items()}, command_limit=list(self.command_limit))


def _setpoint_option(name: str, v: Any, spatial: bool) -> tuple[float, float]:
    if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool):
        return _number(name, v), 0.0
    try:
        th, ga = v
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be theta* or (theta*, gamma*), got {v!r}") from None
    return _number(name, th), _number(name, ga)


def _range_option(v: Any, spatial: bool) -> tuple[tuple[float, float], tuple[float, float]] | None:
    if v is None:
        return None
    try:
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"setpoint_range: must be (lo, hi) or ((lo, hi), (lo, hi)), got {v!r}") from None
    if arr.shape == (2,):
        arr = np.array([arr, [0.0, 0.0]])
    if arr.shape != (2, 2):
        raise ValueError(f"setpoint_range: must be (lo, hi) or ((theta lo, hi), (gamma lo, hi)), got {v!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"setpoint_range: must be finite, got {v!r}")
    for i, axis in enumerate(("theta", "gamma")):
        if arr[i, 0] > arr[i, 1] or (i == 0 and arr[i, 0] == arr[i, 1]):
            raise ValueError(f"setpoint_range: the {axis} range [{arr[i, 0]:g}, {arr[i, 1]:g}] is empty")
    if not spatial and np.any(arr[1] != 0.0):
        raise ValueError("setpoint_range: the planar plant has no gamma")
    return (float(arr[0, 0]), float(arr[0, 1])), (float(arr[1, 0]), float(arr[1, 1]))


def _command_limit(v: Any, params: Params, residual: Controller | None) -> tuple[float, float]:
    """The command's range in its unit: the actuator's own (no residual), or the residual law's."""
    unit = residual.spec.command if residual is not None else {"regulator": "pressure", "servo": "position"}.get(
        params.actuator, "flow")
    if unit == "pressure":  # an absolute pressure: from the atmosphere to the supply
        lo, hi = params.Patm, params.P0
    elif unit == "position":  # the servo needle valve's opening, closed to fully open
        lo, hi = 0.0, 1.0
    else:
        lo, hi = params.u_min, params.u_max if math.isfinite(params.u_max) else DEFAULT_COMMAND_LIMIT
    if v is not None:
        top = hi if not (unit == "flow" and math.isinf(params.u_max)) else math.inf
        cap = _number("command_limit", v)
        if not lo < cap <= top:
            raise ValueError(f"command_limit: must be in ({lo:g}, {top:g}] (the {unit} command's range), got {v!r}")
        hi = cap
    return float(lo), float(hi)
