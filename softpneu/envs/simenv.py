"""``softpneu/Planar-v0`` and ``softpneu/Spatial-v0``: the simulated manipulator as a Gymnasium env.

One agent step runs ``ticks_per_step`` ticks of the compiled closed loop (:mod:`softpneu.envs.kernel`,
the tick of :func:`softpneu.simulate.simulate`) with the action held. Without ``residual`` the action
is the chamber command itself; with ``residual=<law>`` it is added to that law's command, and the
law's estimates join the observation. ``terminated`` on a safety event (a chamber above
``pressure_limit``, a non-finite state; ``info["reason"]`` says which), ``truncated`` at
``max_seconds``. Options: ``docs/envs.md``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from .. import layout as L
from ..plant import INTEGRATORS
from ..specialise import clone, shape_of
from . import kernel as K
from .task import Task

__all__ = ["PneuEnv", "REASONS"]

#: ``info["reason"]`` of a terminated episode, by the kernel's status.
REASONS = {K.NONFINITE: "non-finite state", K.OVERPRESSURE: "pressure limit"}


class PneuEnv(gym.Env):
    """The simulated manipulator; ``gymnasium.make("softpneu/Planar-v0", setpoint=0.5, ...)``.

    Attributes
    ----------
    task : Task
        The validated options (spaces, observation names ``task.obs_names``, reward weights).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, **options: Any) -> None:
        self.task = task = Task.from_options(options)
        self.action_space = task.action_space
        self.observation_space = task.observation_space
        self.plant = task.plant
        nx = task.initial_state(task.params).shape[0]
        self._a = K.new_arrays(1, nx)
        self._par = task.par[None, :].copy()
        law = task.law
        self._g = law.g[None, :].copy()  # openloop: the action is its gain (the constant command)
        self._uoff = np.zeros((1, 2))  # residual: the action is added to the law's command
        self._nsub = task.substeps()
        self._method = INTEGRATORS.index(task.integrator)
        #: the loop compiled for this law and shape (:mod:`softpneu.specialise`)
        self._K = clone(K, law.law, *shape_of(self._par[0]), self._method)
        self._sp = np.zeros((1, 2))
        self._uscale = np.array([task.command_scale()])
        self._plim = np.array([task.pressure_limit])
        self._k0 = np.zeros(1, dtype=np.int64)
        self._nt = np.zeros(1, dtype=np.int64)
        self._out = np.zeros((1, K.ACC))
        self._status = np.zeros(1, dtype=np.int64)
        self.ticks = 0
        self.episode = 0
        self._done = True
        self._last_obs: np.ndarray | None = None

    # -- properties scripts use ---------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Time in the episode (s)."""
        return self.ticks * self.task.dt

    @property
    def setpoint(self) -> tuple[float, float]:
        return float(self._sp[0, 0]), float(self._sp[0, 1])

    @property
    def measurement(self) -> np.ndarray:
        """The newest measurement vector (``t, theta, gamma, theta', gamma', P1, P2, P3``)."""
        return self._a["Y"][0].copy()

    @property
    def state(self) -> np.ndarray:
        """The plant's full state (``task.state_names()``)."""
        return self._a["X"][0].copy()

    # -- gymnasium API --------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if options:
            raise ValueError(f"options: reset takes none, got {sorted(options)}")
        task = self.task
        params, sp, drawn = task.draw(self.np_random)
        a = self._a
        a["X"][0] = task.initial_state(params)
        self._par[0] = params.to_array(task.spatial)
        self._sp[0] = sp
        self.ticks = 0
        self.episode += 1
        self._done = False
        self._K.init_batch(a["X"], a["UIN"], a["SERVO"], a["CS"], a["Y"], self._par, self._g,
                           np.ones(1, dtype=np.bool_))
        a["EST"][:] = 0.0
        obs = self._obs()
        info = self._info()
        info["params"] = drawn
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._done:
            raise RuntimeError("step: the episode has ended (or never started); call reset()")
        task = self.task
        act = task.check_action(action)
        if task.native:
            self._g[0, :task.nch] = act
        else:
            self._uoff[0, :task.nch] = act
        n = min(task.ticks_per_step, task.max_ticks - self.ticks)
        a = self._a
        self._k0[0] = self.ticks
        self._nt[0] = n
        self._K.step_batch(a["X"], a["UIN"], a["SERVO"], a["CS"], a["EST"], a["Y"], a["U"], self._par, self._g,
                           self._uoff, task.native, self._sp, self._uscale, self._plim, task.dt, self._k0, self._nt,
                           self._nsub, self._method, self._out, self._status)
        self.ticks += int(self._out[0, 4])
        status = int(self._status[0])
        reward = float(task.reward.of(self._out[0]))
        terminated = status != K.OK
        truncated = not terminated and self.ticks >= task.max_ticks
        info = self._info()
        if terminated:
            info["reason"] = REASONS[status]
        # a blown-up state has no observation: the last finite one stands in (a copy, as gymnasium asks)
        obs = self._last_obs.copy() if status == K.NONFINITE else self._obs()
        self._done = terminated or truncated
        return obs, reward, terminated, truncated, info

    # -- helpers ---------------------------------------------------------------------------------------
    def _obs(self) -> np.ndarray:
        a = self._a
        obs = self.task.observe(a["Y"][0], self._sp[0], a["EST"][0], a["X"][0])
        self._last_obs = obs
        return obs

    def _info(self) -> dict[str, Any]:
        y = self._a["Y"][0]
        info: dict[str, Any] = dict(t=self.t, theta=float(y[L.Y_THETA]), setpoint=self.setpoint,
                                    P=self._a["Y"][0, L.Y_P1:L.Y_P1 + self.task.nch].copy(),
                                    u=self._a["U"][0, :self.task.nch].copy(), ticks=self.ticks)
        if self.task.spatial:
            info["gamma"] = float(y[L.Y_GAMMA])
        return info
