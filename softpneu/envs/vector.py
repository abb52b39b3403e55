"""The vector environment: ``M`` simulated manipulators advanced by one compiled call per step.

``gymnasium.make_vec("softpneu/Planar-v0", num_envs=M, **options)`` (or :func:`make_vector`) gives a
:class:`PneuVectorEnv`: the same task, spaces and reward as :class:`~softpneu.envs.simenv.PneuEnv`,
every copy stepped by one call of :func:`softpneu.envs.kernel.step_batch` (``parallel=True``: threads
over the copies, where numba's parallel backend starts). Autoreset follows gymnasium's default
(``NEXT_STEP``): the step after an episode ends resets that copy and ignores its action. Copy ``i``
of ``reset(seed=s)`` draws from seed ``s + i``, as ``SyncVectorEnv`` seeds its copies, so copy ``i``
runs the episode a single env reset with ``seed=s + i`` runs.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .. import layout as L
from ..batch import parallel_backend
from ..plant import INTEGRATORS
from ..specialise import clone, shape_of
from . import kernel as K
from .simenv import REASONS
from .task import Task

__all__ = ["PneuVectorEnv", "make_vector"]



class PneuVectorEnv(VectorEnv):
    """``num_envs`` copies of the simulated env in one batch; options as :class:`PneuEnv`."""

    metadata: dict[str, Any] = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, *, parallel: bool = False, **options: Any) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs: must be a positive integer, got {num_envs!r}")
        options.pop("max_episode_steps", None)  # gymnasium passes the spec's (None: time limit in seconds)
        self.task = task = Task.from_options(options)
        M = self.num_envs = int(num_envs)
        self.single_action_space = task.action_space
        self.single_observation_space = task.observation_space
        self.action_space = batch_space(task.action_space, M)
        self.observation_space = batch_space(task.observation_space, M)
        nx = task.initial_state(task.params).shape[0]
        self._a = K.new_arrays(M, nx)
        self._par = np.tile(task.par, (M, 1))
        law = task.law
        self._g = np.tile(law.g, (M, 1))  # openloop: the action is its gain (the constant command)
        self._uoff = np.zeros((M, 2))  # residual: the action is added to the law's command
        self._nsub = task.substeps()
        self._method = INTEGRATORS.index(task.integrator)
        #: the loop compiled for this law and shape (:mod:`softpneu.specialise`)
        self._K = clone(K, law.law, *shape_of(self._par[0]), self._method)
        self._sp = np.zeros((M, 2))
        self._uscale = np.full(M, task.command_scale())
        self._plim = np.full(M, task.pressure_limit)
        self._k0 = np.zeros(M, dtype=np.int64)
        self._nt = np.zeros(M, dtype=np.int64)
        self._out = np.zeros((M, K.ACC))
        self._status = np.zeros(M, dtype=np.int64)
        self._rngs: list[np.random.Generator] = [seeding.np_random(None)[0] for _ in range(M)]
        self._needs_reset = np.ones(M, dtype=bool)
        self._obs_buf = np.zeros((M, task.observation_space.shape[0]))
        # threads over the copies only when asked: on the shared 2-core machine one thread was faster at
        # every size measured (bench/bench_envs.py)
        self.parallel = bool(parallel) and parallel_backend() is not None
        self._step = self._K.step_batch_parallel if self.parallel else self._K.step_batch

    # -- gymnasium API --------------------------------------------------------------------------------
    def reset(self, *, seed: int | list[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        if options:
            raise ValueError(f"options: reset takes none, got {sorted(options)}")
        M = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * M
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(M)]
        else:
            seeds = list(seed)
            if len(seeds) != M:
                raise ValueError(f"seed: {len(seeds)} seeds for {M} environments")
        for i, s in enumerate(seeds):
            if s is not None or self._rngs[i] is None:
                self._rngs[i] = seeding.np_random(s)[0]
        mask = np.ones(M, dtype=bool)
        self._reset_where(mask)
        self._needs_reset[:] = False
        return self._observe(), self._infos(mask)

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        task, M = self.task, self.num_envs
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (M, task.nch):
            raise ValueError(f"actions: expected shape {(M, task.nch)}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(a), axis=1))[0])
            raise ValueError(f"actions[{bad}]: must be finite, got {a[bad].tolist()}")
        resetting = self._needs_reset.copy()
        act = np.clip(a, task.action_space.low, task.action_space.high)
        if task.native:
            self._g[:, :task.nch] = act
        else:
            self._uoff[:, :task.nch] = act
        if resetting.any():  # NEXT_STEP autoreset: these copies reset now and run no ticks
            self._reset_where(resetting)
        run = ~resetting
        self._nt[:] = np.where(run, np.minimum(task.ticks_per_step, task.max_ticks - self._k0), 0)
        A = self._a
        self._step(A["X"], A["UIN"], A["SERVO"], A["CS"], A["EST"], A["Y"], A["U"], self._par, self._g, self._uoff,
                   task.native, self._sp, self._uscale, self._plim, task.dt, self._k0, self._nt,
                   self._nsub, self._method, self._out, self._status)
        self._k0 += self._out[:, 4].astype(np.int64)
        rewards = np.where(run, task.reward.of(self._out), 0.0)
        terminated = run & (self._status != K.OK)
        truncated = run & ~terminated & (self._k0 >= task.max_ticks)
        self._needs_reset = terminated | truncated
        obs = self._observe()
        infos = self._infos(resetting)
        if terminated.any():
            reasons = [REASONS.get(int(s), "") if t else "" for s, t in zip(self._status, terminated, strict=True)]
            infos["reason"] = np.array(reasons, dtype=object)
            infos["_reason"] = terminated.copy()
        return obs, rewards, terminated, truncated, infos

    # -- helpers ---------------------------------------------------------------------------------------
    def _reset_where(self, mask: np.ndarray) -> None:
        task = self.task
        A = self._a
        for i in np.flatnonzero(mask):
            params, sp, _ = task.draw(self._rngs[i])
            A["X"][i] = task.initial_state(params)
            self._par[i] = params.to_array(task.spatial) if task.ranges else task.par
            self._sp[i] = sp
        self._k0[mask] = 0
        A["EST"][mask] = 0.0
        A["U"][mask] = 0.0
        self._K.init_batch(A["X"], A["UIN"], A["SERVO"], A["CS"], A["Y"], self._par, self._g, mask)

    def _observe(self) -> np.ndarray:
        A, task = self._a, self.task
        Y = A["Y"]
        cols = [Y[:, L.Y_THETA], Y[:, L.Y_THETA_DOT]]
        if task.spatial:
            cols += [Y[:, L.Y_GAMMA], Y[:, L.Y_GAMMA_DOT], Y[:, L.Y_P1], Y[:, L.Y_P2], self._sp[:, 0], self._sp[:, 1]]
        else:
            cols += [Y[:, L.Y_P1], self._sp[:, 0]]
        obs = np.stack(cols, axis=1)
        if task.residual is not None:
            obs = np.concatenate([obs, A["EST"][:, :len(task.residual.estimate_names)]], axis=1)
        if task.privileged:
            obs = np.concatenate([obs, A["X"]], axis=1)
        obs = np.where(np.isfinite(obs), obs, self._obs_buf)  # a copy whose state blew up keeps its last obs
        np.clip(obs, task.observation_space.low, task.observation_space.high, out=obs)
        self._obs_buf = obs.copy()
        return obs

    def _infos(self, reset: np.ndarray) -> dict[str, Any]:
        Y = self._a["Y"]
        info: dict[str, Any] = dict(t=self._k0 * self.task.dt, theta=Y[:, L.Y_THETA].copy())
        if self.task.spatial:
            info["gamma"] = Y[:, L.Y_GAMMA].copy()
        return info


def make_vector(num_envs: int, parallel: bool = False, **options: Any) -> PneuVectorEnv:
    """``num_envs`` simulated envs in one batch (the same as ``gymnasium.make_vec(..., num_envs)``).

    Parameters
    ----------
    num_envs : int
        Number of copies, at least 1.
    parallel : bool
        Spread the copies over numba's threads (:func:`softpneu.envs.kernel.step_batch_parallel`)
        where numba's parallel backend starts; else one thread.
    **options
        The task's options, as for :class:`~softpneu.envs.simenv.PneuEnv`.

    Returns
    -------
    PneuVectorEnv
    """
    return PneuVectorEnv(num_envs, parallel=parallel, **options)
