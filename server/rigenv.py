"""``softpneu/Rig-v0``: the environment of ``softpneu/Planar-v0`` on a rig, in real time, stored as runs.

The same task (:class:`softpneu.envs.task.Task`: options, observation and action spaces, reward)
driven through the rig path of a hardware session: :class:`softpneu.hardware.serialrig.SerialRig` over the
device's serial line (``rig="serial"``, the TOML of ``rig_config``) or over a pty to the device
emulator (``rig="emulator"``, started here in its own process, with its tracker, as the server's
emulator rig starts it: :class:`softpneu.server.rigs.EmulatorProcess`). Every safety mechanism stays in
force: the host's soft pressure limit (the rig's ``soft_limit``, or a lower ``pressure_limit``),
the firmware's hard limit and its communication watchdog (an agent that stops calling ``step``
for longer than the watchdog period lets the device close the valves; that ends the episode), and
a disarm at every episode's end, at ``close`` and on any error. A rig fault ends the episode with
``terminated = True`` and its message in ``info["reason"]``.

Each episode is a run in the run store (``db``, the server's ``experiments.db`` by default):
``rig`` emulator/serial, ``scenario`` ``gym``, every tick's sample, a ``start``, ``fault`` and ``end``
event; ``completed`` at the time limit, ``aborted`` after a rig fault, ``stopped`` when the episode
is cut short by ``reset`` or ``close``.

The loop runs in the environment's process, paced by the lab's wall clock
(:class:`softpneu.server.loop.WallClock`) at the rig's rate: the agent is in the loop at every step,
so a separate loop process would only add a hop.
"""

from __future__ import annotations

import logging
import math
import os
import time
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np

from softpneu import layout as L
from softpneu.envs.task import OPTIONS, Task
from softpneu.hardware.rig import RigError
from softpneu.hardware.rigconfig import RigConfig
from softpneu.hardware.rigconfig import load as load_rig_config
from softpneu.hardware.serialrig import SerialRig
from softpneu.simulate import BASE_CHANNELS

from .loop import WallClock
from .rigs import EmulatorProcess, emulator_flags
from .store import Store, now_iso

__all__ = ["RigEnv", "NativeSerialRig", "RIG_OPTIONS"]

log = logging.getLogger("softpneu.rigenv")

#: Options of the rig env on top of the simulated env's.
RIG_OPTIONS = ("rig", "rig_config", "db", "emulator", "settle_seconds")
#: The emulator rig's watchdog (ms): the firmware's 100 ms is kept for the device; an emulator thread
#: sharing a busy 2-core machine with the agent gets more slack (as the server's emulator rig does).
EMULATOR_WATCHDOG_MS = 250


class NativeSerialRig(SerialRig):
    """The serial rig with commands in the actuator's own unit: the servo's opening, 0 (closed) to 1."""

    def servo_command(self, u: np.ndarray) -> tuple[int, ...]:
        cfg = self.config
        span = cfg.servo_max_us - cfg.servo_min_us
        out = [cfg.servo_min_us] * len(self._cmd)
        for ch in range(self.nch):
            s = min(max(float(u[ch]), 0.0), 1.0) if np.isfinite(u[ch]) else 0.0
            out[ch] = int(round(cfg.servo_min_us + s * span))
        return tuple(out)


class RigEnv(gym.Env):
    """``gymnasium.make("softpneu/Rig-v0", rig="emulator", db="experiments.db", ...)``.

    Options: those of :class:`softpneu.envs.simenv.PneuEnv` (not ``privileged``: a rig measures no
    joint state; ``preset`` defaults to ``prototype``, the rig of Section 5.2, ``setpoint`` to 0.06 rad,
    ``rate`` to the rig's),
    and ``rig`` (``emulator`` or ``serial``), ``rig_config`` (the serial rig's TOML path or a
    ``RigConfig``), ``db`` (the run store's SQLite file), ``emulator`` (keyword arguments of
    :class:`softpneu.hardware.emulator.Emulator` that its command line takes: ``watchdog_ms``, ``seed``,
    ``hard_limit_bar``, ``corrupt``, ``tracker_rate``, ``params_overrides``),
    ``settle_seconds`` (how long ``reset`` waits for the vented,
    straight manipulator).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, **options: Any) -> None:
        rig_opts = {k: options.pop(k) for k in list(options) if k in RIG_OPTIONS}
        unknown = [k for k in options if k not in OPTIONS]
        if unknown:
            raise ValueError(f"{unknown[0]}: unknown option (known: {', '.join(OPTIONS + RIG_OPTIONS)})")
        self.kind = rig_opts.get("rig", "emulator")
        if self.kind not in ("emulator", "serial"):
            raise ValueError(f"rig: must be emulator or serial, got {self.kind!r}")
        options.setdefault("preset", "prototype")
        options.setdefault("max_seconds", 10.0)
        options.setdefault("setpoint", 0.06)  # the prototype's 0.06 rad needs 1.66 bar, below the 2.2 bar soft limit
        self.config = self._config(rig_opts)
        options.setdefault("rate", self.config.rate)
        if options.get("pressure_limit") is None:
            options["pressure_limit"] = self.config.soft_limit
        self.task = task = Task.from_options(options, rig=True)
        if task.rate > self.config.max_rate:
            raise ValueError(f"rate: {task.rate:g} Hz is above the rig's max_rate {self.config.max_rate:g} Hz")
        if task.pressure_limit > self.config.soft_limit:
            raise ValueError(f"pressure_limit: {task.pressure_limit:g} bar is above the rig's soft limit "
                             f"{self.config.soft_limit:g} bar")
        if task.ranges:
            raise ValueError("randomize: a rig's parameters are what they are (domain randomisation is for the "
                             "simulated envs)")
        if task.params.actuator != "servo":
            raise ValueError(f"preset: the rig's valve is the servo needle valve, {task.preset!r} has "
                             f"{task.params.actuator!r}")
        settle = rig_opts.get("settle_seconds", 10.0)
        if isinstance(settle, bool) or not isinstance(settle, (int, float)) or not 0 <= settle < math.inf:
            raise ValueError(f"settle_seconds: must be a number of seconds >= 0, got {settle!r}")
        self.settle_seconds = float(settle)
        self.action_space = task.action_space
        self.observation_space = task.observation_space
        self.plant = task.plant
        self.db = str(rig_opts.get("db") or os.environ.get("SOFTPNEU_DB", "experiments.db"))
        self._emu_kwargs = dict(rig_opts.get("emulator") or {})
        emulator_flags({k: v for k, v in self._emu_kwargs.items() if k != "watchdog_ms"})  # a bad key: refused now
        self._emu: EmulatorProcess | None = None
        self.rig: SerialRig | None = None
        self.store: Store | None = None
        self.law = task.residual
        self.channels = BASE_CHANNELS + (tuple(task.residual.estimate_names) if task.residual else ())
        self.run_id: int | None = None
        self.episode = 0
        self.ticks = 0
        self._sp = np.zeros(2)
        self._act = np.zeros(2)
        self._y = np.zeros(L.NY)
        self._est = np.zeros(0)
        self._u = np.zeros(2)
        self._done = True
        self._clock = WallClock(self.task.rate)

    # -- set-up ----------------------------------------------------------------------------------------
    def _config(self, rig_opts: dict[str, Any]) -> RigConfig:
        given = rig_opts.get("rig_config")
        if self.kind == "emulator":
            if given is not None:
                raise ValueError("rig_config: the emulator rig configures itself (give emulator={...} instead)")
            return replace(RigConfig(), tracker="stream", tracker_address="tcp://127.0.0.1:1", source="emulator")
        if given is None:
            raise ValueError("rig_config: the serial rig needs its TOML file (softpneu rig check reads the same)")
        if isinstance(given, RigConfig):
            return given
        return load_rig_config(str(given))  # RigConfigError (a ValueError) names the key

    def _open(self) -> None:
        if self.rig is not None:
            return
        cfg = self.config
        if self.kind == "emulator":  # the lab's one way to start it: its own process (as the server's rig)
            kw = dict(self._emu_kwargs)
            watchdog = int(kw.pop("watchdog_ms", EMULATOR_WATCHDOG_MS))
            flags = emulator_flags(dict(preset=self.task.preset, hard_limit_bar=cfg.hard_limit, **kw))
            self._emu = EmulatorProcess(self.task.spatial, flags, watchdog_ms=watchdog, control=True)
            self._emu.start()
            cfg = self.config = replace(cfg, port=self._emu.device, tracker_address=self._emu.tracker)
        rig_cls = NativeSerialRig if self.task.native else SerialRig
        self.rig = rig_cls(cfg, self.task.params, self.task.spatial, rate=self.task.rate)
        self.rig.open()
        self.store = Store(self.db)
        self.store.start()

    # -- gymnasium API ----------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.ticks / self.task.rate

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if options:
            raise ValueError(f"options: reset takes none, got {sorted(options)}")
        self._end_episode("stopped", "reset before the episode ended")
        self._open()
        assert self.rig is not None and self.store is not None
        task = self.task
        _, sp, _ = task.draw(self.np_random)
        self._sp[:] = sp
        settled = self._settle()
        self._y = self.rig.read()
        if self.law is not None:
            self.law.reset(task.par, self._y)
            self._est = np.zeros(len(self.law.estimate_names))
        # who made the run: the residual's law, the law of a ControllerPolicy driving the env (``agent``), or
        # an agent of the env's action mode (the command itself)
        agent = getattr(self, "agent", None) or {}
        name = self.law.name if self.law else agent.get("controller", "agent")
        gains = dict(self.law.gains) if self.law else dict(agent.get("gains", {}))
        mode = "action:residual" if self.law else ("action:native" if not agent else "policy:ControllerPolicy")
        self.run_id = self.store.create_run(
            rig=self.kind, plant=task.plant, controller=name,
            gains=gains, setpoint=dict(theta=sp[0], gamma=sp[1]),
            parameters=task.params.as_dict(), preset=task.preset, scenario="gym", rate=task.rate,
            duration=task.max_seconds, realtime=True, status="running", tags=["gym", "softpneu/Rig-v0", mode],
            notes="", channels=list(self.channels), rig_info=self.rig.describe(), started=now_iso())
        self.store.add_event(self.run_id, 0.0, "start", dict(options=task.options(), settled=settled))
        self.rig.arm()
        self.episode += 1
        self.ticks = 0
        self._done = False
        self._clock = WallClock(task.rate)  # tick 0 is due now
        return self._obs(), dict(t=0.0, theta=float(self._y[L.Y_THETA]), setpoint=tuple(sp), run_id=self.run_id,
                                 settled=settled)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._done:
            raise RuntimeError("step: the episode has ended (or never started); call reset()")
        task = self.task
        assert self.rig is not None and self.store is not None and self.run_id is not None
        a = task.check_action(action)
        n = min(task.ticks_per_step, task.max_ticks - self.ticks)
        dt = task.dt
        acc = np.zeros(5)
        reason = None
        rows = []
        for _ in range(n):
            try:
                y = self.rig.read()
                u = self._command(y, a, dt)
                self.rig.write(u, dt)
            except RigError as exc:  # the rig's own safety: soft limit, trip, watchdog, device or tracker lost
                reason = str(exc)
                break
            self._y = y
            self._u = u
            self.ticks += 1
            rows.append(self._row(y, u))
            P = y[L.Y_P1:L.Y_P1 + task.nch]
            e = y[L.Y_THETA] - self._sp[0]
            eg = (y[L.Y_GAMMA] - self._sp[1]) if task.spatial else 0.0
            acc += [e * e + eg * eg, float(np.sum((u[:task.nch] / task.command_scale()) ** 2)),
                    float(np.sum(np.maximum(P - task.pressure_limit, 0.0) ** 2)), 0.0, 1.0]
            if np.any(P > task.pressure_limit):  # the env's own limit (at or below the rig's soft limit)
                reason = f"pressure limit {task.pressure_limit:g} bar passed (P = {float(np.max(P)):.3f} bar)"
                break
            if self._clock.missed(self._clock.wait(self.ticks)):
                # an overrun (or the agent's own time between steps): the next tick comes one period from now
                self._clock.restart(self.ticks)
        if rows:
            self.store.add_samples(self.run_id, self.channels, np.array(rows))
        try:
            if reason is None:
                self._y = self.rig.read()
        except RigError as exc:
            reason = str(exc)
        terminated = reason is not None
        truncated = not terminated and self.ticks >= task.max_ticks
        info: dict[str, Any] = dict(t=self.t, theta=float(self._y[L.Y_THETA]), setpoint=tuple(self._sp),
                                    P=self._y[L.Y_P1:L.Y_P1 + task.nch].copy(), u=self._u[:task.nch].copy(),
                                    ticks=self.ticks, run_id=self.run_id)
        if task.spatial:
            info["gamma"] = float(self._y[L.Y_GAMMA])
        if terminated:
            info["reason"] = reason
            self.store.add_event(self.run_id, self.t, "fault", dict(message=reason))
            self._end_episode("aborted", reason)
        elif truncated:
            self._end_episode("completed", None)
        return self._obs(), float(task.reward.of(acc)), terminated, truncated, info

    def close(self) -> None:
        try:
            self._end_episode("stopped", "the environment was closed")
        finally:
            try:
                if self.rig is not None:
                    self.rig.close()  # disarms first
            finally:
                self.rig = None
                if self.store is not None:
                    self.store.stop()
                    self.store = None
                if self._emu is not None:
                    self._emu.stop()
                    self._emu = None

    # -- helpers ---------------------------------------------------------------------------------------
    def _command(self, y: np.ndarray, a: np.ndarray, dt: float) -> np.ndarray:
        u = np.zeros(2)
        if self.law is None:
            u[:self.task.nch] = a
        else:
            lu, est = self.law.step(y, self._sp, dt)
            self._est = est.copy()
            u[:] = lu
            u[:self.task.nch] += a
        return u

    def _row(self, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        base = [self.t - 1.0 / self.task.rate, y[L.Y_THETA], y[L.Y_GAMMA], self._sp[0], self._sp[1], y[L.Y_P1],
                y[L.Y_P2], u[0], u[1]]
        return np.concatenate([base, self._est]) if self.law is not None else np.array(base)

    def _obs(self) -> np.ndarray:
        return self.task.observe(self._y, self._sp, self._est)

    def _settle(self) -> bool:
        """Disarmed, wait (up to ``settle_seconds``) for the vented, nearly straight manipulator."""
        assert self.rig is not None
        deadline = time.monotonic() + self.settle_seconds
        patm = self.task.params.Patm
        while True:
            if self.rig.link is not None:
                self.rig._keepalive(self.rig.link)  # a DISARM: the device answers with fresh pressures
            y = self.rig.read()
            if np.all(y[L.Y_P1:L.Y_P1 + self.task.nch] < patm + 0.05) and abs(y[L.Y_THETA]) < 0.05:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.05)

    def _end_episode(self, status: str, error: str | None) -> None:
        """Disarm and store the episode's end (nothing if none is running)."""
        if self._done and self.run_id is None:
            return
        try:
            if self.rig is not None:
                self.rig.disarm()
        except RigError as exc:  # the device's own watchdog closes the valves
            log.error("disarm at the episode's end failed: %s", exc)
        if self.store is not None and self.run_id is not None:
            self.store.add_event(self.run_id, self.t, "end", dict(status=status))
            self.store.finish_run(self.run_id, status, error, ticks=self.ticks)
        self.run_id = None
        self._done = True
