"""``softpneu reproduce --rig emulator``: the experiments of Section 5.2 through the hardware path.

Each case of Figs. 6-9 runs in real time on the device emulator (its firmware logic on the twin's
plant, the wire protocol over a pty, the 40 Hz tracker with 0.2 deg RMS noise), driven by
:class:`softpneu.hardware.serialrig.SerialRig` and :class:`softpneu.simulate.ClosedLoop` at the emulator
rig's rate, paced by the lab's wall clock (:class:`softpneu.server.loop.WallClock`: absolute deadlines).
The rig's safety stays in force: the
host's soft limit, the device's hard limit and watchdog, a disarm in every exit path. Every case is
stored as a run (``rig = "emulator"``, ``scenario = "<fig>/<panel>/<case>"``) with its samples and
its events, through :class:`softpneu.server.store.Store`'s public methods.

The regulator law of Fig. 9 needs the digital pressure regulator of [12], which the emulated rig
(needle valves) does not have: that case is run on the simulator and marked ``rig = "sim"``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from softpneu.hardware.rig import RigError
from softpneu.hardware.rigconfig import RigConfig
from softpneu.hardware.serialrig import SerialRig
from softpneu.scenarios import Case, run_case
from softpneu.simulate import BASE_CHANNELS, SimResult

from .loop import WallClock
from .rigs import EmulatorProcess, emulator_flags
from .store import Store

__all__ = ["EmulatorRunner", "step_test", "smoothed", "SMOOTH_S", "STEP_LEVELS"]

#: The emulator rig's control rate (Hz), as :data:`softpneu.server.rigs.EMULATOR_CONFIG`.
RATE = RigConfig().rate
#: A tick later than this (s) fails the run: its commands were not held as recorded.
MAX_LATE_S = 0.2
#: Window (s) of the centred moving average the metrics of a noisy tracker trace are read from.
SMOOTH_S = 0.5


def smoothed(x: np.ndarray, rate: float, window_s: float = SMOOTH_S) -> np.ndarray:
    """Centred moving average of ``x`` over ``window_s`` (edges: the window shrinks).

    Parameters
    ----------
    x : ndarray
        A sampled signal (the tracker's theta or gamma).
    rate : float
        Sample rate (Hz).
    window_s : float
        Window length (s); 0.5 s averages the 40 Hz tracker's 20 frames.

    Returns
    -------
    ndarray
        The smoothed signal, same length as ``x``.
    """
    w = max(1, int(round(window_s * rate)))
    if x.size == 0 or w == 1:
        return x.copy()
    c = np.concatenate([[0.0], np.cumsum(x)])
    idx = np.arange(x.size)
    lo = np.clip(idx - w // 2, 0, x.size)
    hi = np.clip(idx + w - w // 2, 0, x.size)
    return (c[hi] - c[lo]) / (hi - lo)


class EmulatorRunner:
    """Runs cases of the experiments on a fresh emulator each, storing each as a run."""

    def __init__(self, store_path: str | None, rate: float = RATE, seed: int = 12,
                 config: RigConfig | None = None, attempts: int = 2) -> None:
        if not store_path:
            raise ValueError("store: the emulator's runs need a run store (--db FILE)")
        self.store = Store(store_path)
        self.store.start()
        self.rate = float(rate)
        self.seed = int(seed)
        self.run_ids: list[int] = []
        self.config = config or RigConfig()
        self.attempts = int(attempts)

    def close(self) -> None:
        self.store.stop()

    def run(self, fig_name: str, case: Case) -> SimResult:
        """One case in real time; the returned result holds the smoothed tracker angles."""
        if case.params.actuator != "servo":
            res = run_case(case, rate=self.rate)
            res.meta["rig"] = "sim"
            return res
        spatial = case.plant == "spatial"
        for attempt in range(self.attempts):  # a run a stalled machine failed is kept, and the case run again
            emu = self._emulator(spatial, _overrides(case))
            try:
                res = self._loop(fig_name, case, self._config(emu))
            finally:
                emu.stop()
            if res.status == "completed" or attempt == self.attempts - 1:
                return res
        raise AssertionError("unreachable")

    def _emulator(self, spatial: bool, overrides: dict[str, Any]) -> EmulatorProcess:
        """The device emulator in its own process (as the server's emulator rig runs it): its
        plant and its threads do not compete with this loop for the interpreter."""
        emu = EmulatorProcess(spatial, emulator_flags(dict(seed=self.seed + len(self.run_ids),
                                                           params_overrides=overrides)))
        emu.start()
        return emu

    def _config(self, emu: EmulatorProcess) -> RigConfig:
        return replace(self.config, port=emu.device, tracker="stream", tracker_address=emu.tracker,
                       source="emulator")

    def _loop(self, fig_name: str, case: Case, cfg: RigConfig, ctrl: Any = None,
              commands: np.ndarray | None = None) -> SimResult:
        """The case on the rig; ``commands`` (openloop only): the servo position of each tick."""
        spatial = case.plant == "spatial"
        ctrl = ctrl or case.make_controller()
        channels = BASE_CHANNELS + tuple(ctrl.estimate_names) + ("servo1", "servo2")
        if commands is not None:  # a step test: when the device applied each command, by its own clock
            channels += ("t_device",)
        rid = self.store.create_run(
            rig="emulator", plant=case.plant, controller=ctrl.name, gains=dict(ctrl.gains),
            setpoint=dict(theta=case.setpoint[0], gamma=case.setpoint[1]), parameters=case.params.as_dict(),
            preset="prototype", scenario=f"{fig_name}/{case.panel}/{case.label}", rate=self.rate,
            duration=case.duration, realtime=True, status="running", channels=list(channels))
        self.run_ids.append(rid)
        rig = SerialRig(cfg, case.params, spatial, self.rate)
        rows: list[np.ndarray] = []
        status, error = "completed", None
        skipped = 0
        span = cfg.servo_max_us - cfg.servo_min_us
        n = int(round(case.duration * self.rate)) if commands is None else commands.size
        try:
            try:
                rig.open()
            except RigError as exc:  # a tracker process slow to start on a loaded machine: once more
                self.store.add_event(rid, None, "retry", dict(message=str(exc)))
                rig.close()
                rig = SerialRig(cfg, case.params, spatial, self.rate)
                rig.open()
            rig.arm()
            loop = _Loop(ctrl, rig, case, self.rate)
            self.store.add_event(rid, 0.0, "start", dict(figure=fig_name, setpoint=list(case.setpoint)))
            clock = WallClock(self.rate)
            k, last = 0, None
            while k < n:
                late = clock.wait(k)  # the lab's one wall-clock pacing (absolute deadlines)
                if commands is not None and late > MAX_LATE_S:
                    # a step test's replay needs every command held as recorded: a stalled machine fails it
                    raise RigError(f"tick {k} ran {1e3 * late:.0f} ms late (more than {1e3 * MAX_LATE_S:.0f} ms)")
                behind = min(clock.missed(late), n - k) if commands is None else 0
                if behind:  # missed deadlines are skipped, not caught up: on to the tick due now
                    skipped += behind
                    k += behind
                    continue
                if commands is not None:  # a step test: the openloop level of this tick
                    ctrl.g[0] = commands[k]
                # the law steps over the time since its last tick: skipped deadlines included
                row, cmd = loop.tick((k - last) / self.rate if last is not None else 1.0 / self.rate)
                last = k
                servo = [(c - cfg.servo_min_us) / span for c in cmd[:2]] + [0.0] * (2 - len(cmd[:2]))
                if commands is not None:
                    # the STATE that answered this command: its t_us is the device time at which the device
                    # took the pressure and applied the command (the replay's tick time, identify_run)
                    st = rig.state_msg
                    servo.append(st.t_us * 1e-6 if st is not None else math.nan)
                rows.append(np.concatenate([row, servo]))
                if len(rows) % 200 == 0:
                    self.store.add_samples(rid, channels, np.array(rows[-200:]))
                k += 1
        except RigError as exc:
            status, error = "failed", str(exc)
            self.store.add_event(rid, None, "fault", dict(message=str(exc)))
        except BaseException as exc:  # an interrupt or a bug: the run is not left 'running'
            self.store.finish_run(rid, "aborted", f"{type(exc).__name__}: {exc}", ticks=len(rows))
            raise
        finally:
            try:
                rig.close()  # disarms first
            except RigError as exc:  # the device's watchdog closes the valves
                self.store.add_event(rid, None, "fault", dict(message=f"close: {exc}"))
        tail = len(rows) % 200
        if tail:
            self.store.add_samples(rid, channels, np.array(rows[-tail:]))
        data = np.array(rows, float).reshape(-1, len(channels))
        res = _result(case, ctrl, data, channels, self.rate, status, error or "")
        from softpneu.metrics import step_metrics

        m = step_metrics(res, band=case.band)
        self.store.add_event(rid, None, "end", dict(status=status))
        self.store.finish_run(rid, status, error, metrics=_finite(m), ticks=len(rows), skipped=skipped)
        res.meta.update(rig="emulator", run_id=rid)
        return res


#: Servo positions of the identification step test, each held :data:`STEP_HOLD_S`.
STEP_LEVELS = (0.3, 1.0, 0.6, 0.15)
STEP_HOLD_S = 6.0


def step_test(store_path: str, levels: tuple[float, ...] = STEP_LEVELS, hold_s: float = STEP_HOLD_S,
              rate: float = 50.0, seed: int = 5, attempts: int = 3) -> int:
    """An ``openloop`` step test of the twin on the emulator: servo positions ``levels``, each held ``hold_s``.

    Stored as a run (controller ``openloop``, the servo position in ``u1``) for ``softpneu identify``:
    the pressure's steps and approaches carry the valve's conductance and the exhaust orifice. The run
    also records ``t_device``: the device's own time (s, mod 2^32 us) of the STATE that answered each
    command, when the device read the pressure and applied the command; the replay holds each command
    for the device's period, not the host's (a loaded host's read-to-arrival delay varies by milliseconds).

    Parameters
    ----------
    store_path : str
        The run store (created if missing).
    levels : tuple of float
        Servo positions in [0, 1].
    hold_s : float
        Seconds at each level (a few exhaust time constants, 2 s on the twin).
    rate : float
        Command rate (Hz).
    seed : int
        The emulator's noise seed.
    attempts : int
        Runs to try: one that a stalled machine made late (:data:`MAX_LATE_S`) is repeated.

    Returns
    -------
    int
        The run's id.
    """
    from softpneu.controllers import Controller
    from softpneu.params import preset

    if not levels or any(not (0.0 <= v <= 1.0) for v in levels):
        raise ValueError(f"levels: servo positions in [0, 1], got {levels!r}")
    params = preset("prototype")
    runner = EmulatorRunner(store_path, rate=rate, seed=seed)
    try:
        case = Case("step test", "identification", "openloop", "planar", params, {"u1": levels[0]},
                    (0.0, 0.0), hold_s * len(levels))
        schedule = np.repeat(np.asarray(levels, float), int(round(hold_s * rate)))
        for _ in range(attempts):  # a run the machine stalled is kept (failed) and the test repeated
            emu = runner._emulator(False, {})
            try:
                ctrl = Controller("openloop", "planar", {"u1": levels[0]})
                res = runner._loop("identify", case, runner._config(emu), ctrl=ctrl, commands=schedule)
            finally:
                emu.stop()
            if res.status == "completed":
                break
        return runner.run_ids[-1]
    finally:
        runner.close()


class _Loop:
    """ClosedLoop on the rig, keeping the servo pulses the command became (for the plots)."""

    def __init__(self, ctrl: Any, rig: SerialRig, case: Case, rate: float) -> None:
        from softpneu.simulate import ClosedLoop

        self.rig = rig
        self.loop = ClosedLoop(ctrl, rig, case.params.to_array(case.plant == "spatial"), case.setpoint, rate)

    def tick(self, dt: float) -> tuple[np.ndarray, tuple[int, ...]]:
        self.loop.dt = dt
        row = self.loop.tick()
        nb = len(BASE_CHANNELS)
        return row, self.rig.servo_command(row[nb - 2:nb])


def _overrides(case: Case) -> dict[str, Any]:
    """The case's parameters where they differ from the emulator's preset (tip mass, valves)."""
    from softpneu.params import preset

    base = preset("prototype").as_dict()
    return {k: v for k, v in case.params.as_dict().items() if v != base[k]}


def _finite(m: dict[str, float]) -> dict[str, float | None]:
    return {k: (v if isinstance(v, float) and math.isfinite(v) else None) for k, v in m.items()}


def _result(case: Case, ctrl: Any, data: np.ndarray, channels: tuple[str, ...], rate: float, status: str,
            message: str) -> SimResult:
    """A :class:`SimResult` of a rig run: angles smoothed over :data:`SMOOTH_S` for the metrics."""
    nb = len(BASE_CHANNELS)
    ne = len(ctrl.estimate_names)
    base = data[:, :nb + ne].copy()
    for name in ("theta", "gamma"):
        i = BASE_CHANNELS.index(name)
        base[:, i] = smoothed(base[:, i], rate)
    if base.shape[0]:
        base[:, 0] -= base[0, 0]
    extra = np.full((data.shape[0], 4), np.nan)
    extra[:, 2:] = data[:, nb + ne:nb + ne + 2]
    return SimResult(channels=BASE_CHANNELS + tuple(ctrl.estimate_names), data=base, extra=extra,
                     status=status, message=message, controller=ctrl.name, plant=case.plant,
                     gains=dict(ctrl.gains), params=case.params, rate=rate, integrator="rig",
                     meta=dict(raw=data, channels=channels))
