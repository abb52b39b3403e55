"""A control law of the paper as a policy: ``ControllerPolicy(env.unwrapped, "idapbc")(obs) -> action``.

The law is stepped once per agent step, on the measurement the observation carries (``theta,
theta', gamma, gamma', P1, P2`` and the setpoint), with the period of one agent step and the
environment's nominal model. With ``ticks_per_step=1`` this is exactly the loop of
:func:`softpneu.simulate.simulate` (the equivalence test holds it to 1e-9).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from .. import layout as L
from ..controllers import Controller
from ..entry import law_and_model
from ..pneumatics import servo_target

__all__ = ["ControllerPolicy"]


class ControllerPolicy:
    """Law ``name`` (with ``gains``) driving an environment whose action is the chamber command.

    Parameters
    ----------
    env : PneuEnv or RigEnv
        The unwrapped environment (``env.unwrapped``): its options give the plant, the period and
        the observation's layout; its episode counter tells the policy when to start its law afresh.
    name : str or Controller
        ``idapbc``, ``backstepping``, ``pid``, ``smc`` (and ``regulator`` on a regulator plant), or a
        :class:`~softpneu.controllers.Controller` for the env's plant (the policy steps a copy of it).
    gains : mapping, optional
        The law's gains (missing ones: the paper's, or a Controller's own).
    """

    def __init__(self, env: Any, name: str | Controller, gains: Mapping[str, float] | None = None) -> None:
        task = getattr(env, "task", None)
        if task is None:
            raise ValueError("env: give a softpneu environment (env.unwrapped)")
        if task.residual is not None:
            raise ValueError("env: its action is a residual on top of a law; a ControllerPolicy gives the "
                             "whole command")
        self.env = env
        self.task = task
        law, _ = law_and_model(name, task.params, plant=task.plant, gains=gains)
        self.controller = Controller(law.name, law.spec.plant, law.gains)  # its own state: the env's episodes
        if (self.controller.spec.command == "pressure") != (task.params.actuator == "regulator"):
            raise ValueError(f"name: {law.name} commands a {self.controller.spec.command}; the env's actuator is "
                             f"{task.params.actuator}")
        self.dt = task.ticks_per_step / task.rate
        # who drives the env's episodes: a rig env stores the law's name and gains with its runs
        env.agent = dict(controller=self.controller.name, gains=dict(self.controller.gains))
        self._par = task.par
        self._episode: int | None = None
        self._index = {n: i for i, n in enumerate(task.obs_names)}
        self._y = np.zeros(L.NY)

    def measurement(self, obs: np.ndarray) -> np.ndarray:
        """The measurement vector an observation carries (``softpneu.layout`` order)."""
        o = np.asarray(obs, dtype=np.float64)
        ix, y, patm = self._index, self._y, self.task.params.Patm
        y[:] = 0.0
        y[L.Y_T] = getattr(self.env, "t", 0.0)
        y[L.Y_THETA] = o[ix["theta"]]
        y[L.Y_THETA_DOT] = o[ix["theta_dot"]]
        y[L.Y_P1] = o[ix["P1"]]
        y[L.Y_P2] = o[ix["P2"]] if "P2" in ix else patm
        y[L.Y_P3] = patm
        if "gamma" in ix:
            y[L.Y_GAMMA] = o[ix["gamma"]]
            y[L.Y_GAMMA_DOT] = o[ix["gamma_dot"]]
        return y

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        y = self.measurement(obs)
        ix = self._index
        if self._episode != self.env.episode:  # a new episode: the law starts from this measurement
            self._episode = self.env.episode
            self.controller.reset(self._par, y)
        sp = np.array([obs[ix["theta_ref"]], obs[ix["gamma_ref"]] if "gamma_ref" in ix else 0.0])
        u, _ = self.controller.step(y, sp, self.dt)
        u = u[: self.task.nch].copy()
        if self.task.params.actuator == "servo":  # the env's action is the valve's opening: the law's flow
            for ch in range(self.task.nch):      # through the flow-to-position map at the measured pressure
                u[ch] = servo_target(float(u[ch]), float(y[L.Y_P1 + ch]), self._par)
        return u
