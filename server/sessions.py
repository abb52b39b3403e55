"""Live sessions: one closed loop on one rig, in its own thread, stored as a run.

A session is built from a validated :class:`SessionSpec` (:func:`build_spec` turns every bad
input into a :class:`~server.errors.FieldError` naming the field), then runs
:class:`softpneu.simulate.ClosedLoop` on its rig:

- ``realtime=True``: tick ``k`` starts at the absolute deadline ``t0 + k*dt`` (``time.perf_counter``).
  A tick that starts a full period or more late skips the ticks it missed (the simulated rig
  integrates the skipped time with the command held, so its clock keeps matching the wall
  clock); skipped ticks and overruns are counted and logged as ``overrun`` events, never
  caught up in a burst.
- ``realtime=False``: as fast as the CPU allows (scripted runs).

The session ends ``completed`` (duration reached), ``stopped`` (stop, stop-all, server
shutdown), ``aborted`` (the rig reported a fault: :class:`hardware.rig.RigError`) or
``failed`` (any other error, or a non-finite measurement or command, with the message). Every
exception stays inside the session's thread: one session failing never affects another.
"""

from __future__ import annotations

import importlib.util
import logging
import math
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hardware.rig import Rig, RigError
from hardware.simrig import SensorError, SensorModel, SimRig
from softpneu.controllers import Controller, ControllerError, GainError
from softpneu.equilibrium import SetpointError, check_setpoint
from softpneu.params import ParamError, Params
from softpneu.params import preset as get_preset
from softpneu.simulate import BASE_CHANNELS, SimulationError, prepare

from .errors import Conflict, FieldError
from .store import Store, now_iso

__all__ = ["SessionSpec", "Session", "SessionManager", "build_spec", "RIGS", "DISTURBANCES",
           "MAX_TICKS", "MAX_RATE"]

log = logging.getLogger("softpneu.sessions")

#: Parameters that the ``disturbances`` part of a request may set (Sections 5.1, 5.2).
DISTURBANCES = ("f0", "tip_mass", "self_weight", "g", "sigma_amp", "sigma_freq")
#: Longest run, in control ticks (about 5.5 h at 1 kHz).
MAX_TICKS = 20_000_000
MAX_RATE = 10_000.0
LATENESS_WINDOW = 65_536


def _make_sim_rig(spec: SessionSpec) -> Rig:
    return SimRig(spec.params, spec.plant == "spatial", spec.sensors)


#: Rig kinds a session may run on. The serial rig registers itself here.
RIGS: dict[str, Callable[[SessionSpec], Rig]] = {"sim": _make_sim_rig}


@dataclass
class SessionSpec:
    """A validated session request."""

    rig: str
    plant: str
    controller: Controller
    params: Params  # as the loop runs (after softpneu.simulate.prepare)
    preset: str
    setpoint: tuple[float, float]
    duration: float
    rate: float
    realtime: bool
    sensors: SensorModel = field(default_factory=SensorModel)
    overrides: dict[str, Any] = field(default_factory=dict)
    scenario: str | None = None
    tags: list[str] = field(default_factory=list)
    notes: str = ""

    @property
    def spatial(self) -> bool:
        return self.plant == "spatial"

    @property
    def ticks(self) -> int:
        return int(round(self.duration * self.rate))

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(BASE_CHANNELS) + tuple(self.controller.estimate_names)


def fits_float(loc: tuple, value: Any) -> Any:
    """JSON integers have no size limit; one that no float can hold is refused here (not a 500)."""
    if isinstance(value, int) and not isinstance(value, bool):
        try:
            float(value)
        except OverflowError:
            raise FieldError(loc, "number too large") from None
    return value


def _finite(loc: tuple, value: Any, what: str = "a finite number") -> float:
    fits_float(loc, value)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise FieldError(loc, f"must be {what}, got {value!r}")
    return float(value)


def build_params(preset: str, params: dict[str, Any] | None, disturbances: dict[str, Any] | None) -> Params:
    """The preset with parameter overrides and disturbances applied; FieldError names the culprit."""
    try:
        base = get_preset(preset)
    except ParamError as exc:
        raise FieldError(("body", "preset"), exc.message) from None
    for part, values in (("params", params or {}), ("disturbances", disturbances or {})):
        if part == "disturbances":
            for name in values:
                if name not in DISTURBANCES:
                    raise FieldError(("body", part, name), f"not a disturbance (known: {', '.join(DISTURBANCES)})")
        typed: dict[str, Any] = {}
        text: dict[str, str] = {}
        for name, v in values.items():
            fits_float(("body", part, name), v)
            (text if isinstance(v, str) else typed)[name] = v
        try:
            if text:
                base = base.with_overrides(text)
            if typed:
                base = base.replace(**typed)
        except ParamError as exc:
            loc = ("body", part, exc.param)
            raise FieldError(loc, exc.message) from None
        except TypeError as exc:  # e.g. a value of a type dataclasses cannot even compare
            raise FieldError(("body", part), str(exc)) from None
    return base


def build_spec(*, rig: str = "sim", plant: str = "planar", controller: str = "idapbc",
               gains: dict[str, Any] | None = None, setpoint: dict[str, Any] | tuple | None = None,
               duration: float = 10.0, rate: float = 1000.0, realtime: bool = True, preset: str = "paper-sim",
               params: dict[str, Any] | None = None, disturbances: dict[str, Any] | None = None,
               sensors: dict[str, Any] | None = None, scenario: str | None = None,
               tags: list[str] | None = None, notes: str = "") -> SessionSpec:
    """Validate a session request. Every problem raises :class:`FieldError` with its location."""
    if rig not in RIGS:
        raise FieldError(("body", "rig"), f"unknown rig {rig!r} (known: {', '.join(RIGS)})")
    par = build_params(preset, params, disturbances)
    for name, v in (gains or {}).items():
        fits_float(("body", "gains", name), v)
    try:
        ctrl = Controller(controller, plant, gains or {})
    except ControllerError as exc:
        raise FieldError(("body", exc.field), str(exc)) from None
    except GainError as exc:
        raise FieldError(("body", "gains", exc.gain), exc.message) from None
    try:
        par = prepare(ctrl, par, plant)
    except SimulationError as exc:
        raise FieldError(("body", "params", exc.field), exc.message) from None
    except ParamError as exc:
        raise FieldError(("body", "params", exc.param), exc.message) from None
    sp = setpoint if setpoint is not None else {"theta": None}
    if isinstance(sp, dict):
        theta, gamma = sp.get("theta"), sp.get("gamma", 0.0)
    else:
        theta, gamma = sp
    theta = _finite(("body", "setpoint", "theta"), theta)
    gamma = _finite(("body", "setpoint", "gamma"), gamma)
    try:
        check_setpoint(par, plant == "spatial", theta, gamma)
    except SetpointError as exc:
        raise FieldError(("body", "setpoint", exc.field), exc.message) from None
    rate = _finite(("body", "rate"), rate)
    if not 1.0 <= rate <= MAX_RATE:
        raise FieldError(("body", "rate"), f"must be between 1 and {MAX_RATE:g} Hz, got {rate:g}")
    duration = _finite(("body", "duration"), duration)
    if not duration > 0:
        raise FieldError(("body", "duration"), f"must be a positive number of seconds, got {duration:g}")
    ticks = int(round(duration * rate))
    if ticks < 1:
        raise FieldError(("body", "duration"), f"{duration:g} s is shorter than one control period at {rate:g} Hz")
    if ticks > MAX_TICKS:
        raise FieldError(("body", "duration"), f"{duration:g} s at {rate:g} Hz is {ticks} ticks, more than {MAX_TICKS}")
    try:
        sens = SensorModel(**(sensors or {}))
    except SensorError as exc:
        raise FieldError(("body", "sensors", exc.field), exc.message) from None
    except TypeError as exc:
        raise FieldError(("body", "sensors"), str(exc)) from None
    return SessionSpec(rig=rig, plant=plant, controller=ctrl, params=par, preset=preset, setpoint=(theta, gamma),
                       duration=duration, rate=rate, realtime=bool(realtime), sensors=sens,
                       overrides={**(params or {}), **(disturbances or {})}, scenario=scenario,
                       tags=list(tags or []), notes=notes or "")


def metrics_available() -> bool:
    return importlib.util.find_spec("softpneu.metrics") is not None


def compute_metrics(spec: SessionSpec, data: np.ndarray, status: str, message: str) -> dict[str, Any] | None:
    """The core's step metrics of a finished run, or None while ``softpneu.metrics`` does not exist.

    TODO(metrics): the core's metrics module is not there yet; this hook calls
    ``softpneu.metrics.step_metrics`` on a SimResult built from the stored samples as soon as it is.
    The EXTRA_CHANNELS (rates, actuator input) are not stored and are passed as NaN.
    """
    if not metrics_available() or data.shape[0] == 0:
        return None
    from softpneu.metrics import step_metrics
    from softpneu.simulate import EXTRA_CHANNELS, SimResult

    res = SimResult(channels=spec.channels, data=data, extra=np.full((data.shape[0], len(EXTRA_CHANNELS)), np.nan),
                    status="completed" if status in ("completed", "stopped") else "failed", message=message,
                    controller=spec.controller.name, plant=spec.plant, gains=dict(spec.controller.gains),
                    params=spec.params, rate=spec.rate, integrator="ros2", meta={})
    return dict(step_metrics(res))


_warmed: set[tuple[str, str, str]] = set()
_warm_lock = threading.Lock()


def warm_up(spec: SessionSpec) -> None:
    """Run two ticks of the same law on a scratch plant, so that the compiled kernels are loaded
    before the session's clock starts (the first call of a numba kernel loads it from its cache,
    which would make the first real-time tick late)."""
    from softpneu.plant import Plant
    from softpneu.simulate import ClosedLoop

    key = (spec.controller.name, spec.plant, spec.params.actuator)
    with _warm_lock:
        if key in _warmed:
            return
        plant = Plant(spec.params, spec.spatial)
        ctrl = Controller(spec.controller.name, spec.plant, spec.controller.gains)
        loop = ClosedLoop(ctrl, plant, plant.par, spec.setpoint, spec.rate)
        loop.tick()
        loop.tick()
        _warmed.add(key)


class Session:
    """One closed loop on one rig, in its own thread. Its id is its run id in the store."""

    def __init__(self, sid: int, spec: SessionSpec, store: Store, chunk_seconds: float = 0.1) -> None:
        self.id = sid
        self.spec = spec
        self.store = store
        self.chunk_seconds = chunk_seconds
        self.channels = spec.channels
        self.status = "starting"
        self.error: str | None = None
        self.metrics: dict[str, Any] | None = None
        self.created = now_iso()
        self.started: str | None = None
        self.ended: str | None = None
        self.t0_wall: float | None = None  # time.time() at tick 0
        self.ticks = 0
        self.skipped = 0
        self.overruns = 0
        self.setpoint = tuple(spec.setpoint)
        self.rig: Rig | None = None
        self._lock = threading.Lock()
        self._pending_sp: tuple[float, float] | None = None
        self._stop_reason: str | None = None
        self._latest: tuple[int, np.ndarray | None] = (0, None)
        self._lateness = np.zeros(LATENESS_WINDOW)
        self._nlate = 0
        self._done = threading.Event()
        self._wake = threading.Event()  # set by stop(): ends a real-time wait at once
        self._thread = threading.Thread(target=self._run, name=f"softpneu-session-{sid}", daemon=True)

    # -- control from other threads -------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    @property
    def done(self) -> bool:
        return self._done.is_set()

    @property
    def active(self) -> bool:
        return not self._done.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self._done.wait(timeout)

    def stop(self, reason: str = "stop") -> bool:
        """Ask the loop to end (status ``stopped``). False if it had already ended."""
        with self._lock:
            if self.done or self._stop_reason is not None:
                return False
            self._stop_reason = reason
        self._wake.set()
        return True

    def set_setpoint(self, theta: Any, gamma: Any = 0.0) -> tuple[float, float]:
        """Validate and queue a new setpoint; the loop applies it at its next tick (and logs it)."""
        theta = _finite(("body", "setpoint", "theta"), theta)
        gamma = _finite(("body", "setpoint", "gamma"), gamma)
        try:
            check_setpoint(self.spec.params, self.spec.spatial, theta, gamma)
        except SetpointError as exc:
            raise FieldError(("body", "setpoint", exc.field), exc.message) from None
        with self._lock:
            if self.done:
                raise Conflict(("path", "id"), f"session {self.id} has ended ({self.status})")
            self._pending_sp = (theta, gamma)
        return theta, gamma

    def latest(self) -> tuple[int, np.ndarray | None]:
        """``(sequence number, newest sample row)``; the number grows by one per tick."""
        return self._latest

    def lateness(self) -> dict[str, float] | None:
        """Tick start lateness over the last ticks (ms): p50, p99, max (real-time sessions)."""
        n = min(self._nlate, LATENESS_WINDOW)
        if n == 0:
            return None
        a = self._lateness[:n] * 1e3
        return dict(p50=float(np.percentile(a, 50)), p99=float(np.percentile(a, 99)), max=float(a.max()), n=n)

    def snapshot(self) -> dict[str, Any]:
        seq, row = self._latest
        spec = self.spec
        latest = None if row is None else dict(zip(self.channels, row.tolist(), strict=True))
        return dict(
            id=self.id, run_id=self.id, status=self.status, error=self.error, rig=spec.rig, plant=spec.plant,
            controller=spec.controller.name, gains=dict(spec.controller.gains),
            setpoint=dict(theta=self.setpoint[0], gamma=self.setpoint[1]), duration=spec.duration,
            rate=spec.rate, realtime=spec.realtime, t=None if row is None else float(row[0]), ticks=self.ticks,
            skipped=self.skipped, overruns=self.overruns, lateness_ms=self.lateness(), channels=list(self.channels),
            latest=latest, created=self.created, started=self.started, ended=self.ended, metrics=self.metrics,
            started_wall=self.t0_wall)

    # -- the loop ---------------------------------------------------------------------------------
    def _run(self) -> None:
        spec, store = self.spec, self.store
        status, error = "failed", None
        buf: list[np.ndarray] = []
        last_push = time.perf_counter()
        t_now = 0.0

        def push() -> None:
            nonlocal buf, last_push
            if buf:
                store.add_samples(self.id, self.channels, np.vstack(buf))
                buf = []
            last_push = time.perf_counter()

        try:
            from softpneu.simulate import ClosedLoop

            warm_up(spec)
            self.rig = rig = RIGS[spec.rig](spec)
            rig.open()
            rig.arm()
            loop = ClosedLoop(spec.controller, rig, spec.params.to_array(spec.spatial), spec.setpoint, spec.rate)
            self.status = "running"
            self.started = now_iso()
            store.update_run(self.id, wait=False, started=self.started, rig_info=rig.describe())
            store.add_event(self.id, 0.0, "start", dict(setpoint=dict(theta=spec.setpoint[0], gamma=spec.setpoint[1])))
            dt = 1.0 / spec.rate
            nticks = spec.ticks
            realtime = spec.realtime
            last_overrun_log = -math.inf
            unlogged_skips = 0
            k = 0
            seq = 0
            t0 = time.perf_counter()
            self.t0_wall = time.time()
            while k < nticks:
                if self._stop_reason is not None:
                    status = "stopped"
                    store.add_event(self.id, t_now, "stop", dict(reason=self._stop_reason))
                    break
                new_sp = None
                if self._pending_sp is not None:
                    with self._lock:
                        new_sp, self._pending_sp = self._pending_sp, None
                    loop.setpoint[:] = new_sp
                    self.setpoint = new_sp
                if realtime:
                    deadline = t0 + k * dt
                    now = time.perf_counter()
                    if now < deadline:
                        if self._wake.wait(deadline - now):  # woken by stop()
                            continue
                        now = time.perf_counter()
                    late = now - deadline
                    if late >= dt:
                        skip = min(int(late // dt), nticks - k)
                        rig.hold(dt, skip)
                        k += skip
                        self.skipped += skip
                        self.overruns += 1
                        unlogged_skips += skip
                        if now - last_overrun_log >= 1.0:
                            store.add_event(self.id, k * dt, "overrun", dict(skipped=unlogged_skips))
                            last_overrun_log, unlogged_skips = now, 0
                        if k >= nticks:
                            status = "completed"
                            break
                        late -= skip * dt
                    self._lateness[self._nlate % LATENESS_WINDOW] = late
                    self._nlate += 1
                row = loop.tick()
                k += 1
                seq += 1
                self.ticks = seq
                t_now = float(row[0])
                buf.append(row)
                if new_sp is not None:  # logged at the time of the first sample that has it
                    store.add_event(self.id, t_now, "setpoint", dict(theta=new_sp[0], gamma=new_sp[1]))
                self._latest = (seq, row)
                if not np.all(np.isfinite(row)):
                    status = "failed"
                    error = f"non-finite measurement or command at t = {t_now:.6g} s"
                    store.add_event(self.id, t_now, "fault", dict(message=error))
                    break
                if (realtime or len(buf) >= 4096) and time.perf_counter() - last_push >= self.chunk_seconds:
                    push()
            else:
                status = "completed"
            if unlogged_skips:
                store.add_event(self.id, t_now, "overrun", dict(skipped=unlogged_skips))
        except RigError as exc:
            status, error = "aborted", f"rig fault: {exc}"
            self._log_fault(error)
        except Exception as exc:  # noqa: BLE001 - a session's error stays in the session
            status, error = "failed", f"{type(exc).__name__}: {exc}"
            log.warning("session %s failed:\n%s", self.id, traceback.format_exc())
            self._log_fault(error)
        finally:
            self._finish(status, error, push)

    def _log_fault(self, message: str) -> None:
        try:
            seq, row = self._latest
            self.store.add_event(self.id, None if row is None else float(row[0]), "fault", dict(message=message))
        except Exception:  # noqa: BLE001
            log.exception("logging the fault of session %s failed", self.id)

    def _finish(self, status: str, error: str | None, push: Callable[[], None]) -> None:
        rig = self.rig
        if rig is not None:
            for step in (rig.disarm, rig.close):
                try:
                    step()
                except Exception as exc:  # noqa: BLE001
                    log.warning("session %s: %s failed: %s", self.id, step.__name__, exc)
                    if status in ("completed", "stopped"):
                        status, error = "aborted", f"rig fault on {step.__name__}: {exc}"
        try:
            push()
            metrics = None
            if metrics_available():
                self.store.barrier()
                data = self.store.samples(self.id, self.channels)
                try:
                    metrics = compute_metrics(self.spec, data, status, error or "")
                except Exception as exc:  # noqa: BLE001
                    log.warning("session %s: metrics failed: %s", self.id, exc)
                    metrics = {"error": f"{type(exc).__name__}: {exc}"}
            self.metrics = metrics
            self.ended = now_iso()
            self.store.add_event(self.id, self._t_latest(), "end", dict(status=status))
            self.store.finish_run(self.id, status, error, metrics=metrics, ticks=self.ticks, skipped=self.skipped,
                                  overruns=self.overruns, ended=self.ended)
        except Exception:  # noqa: BLE001
            log.exception("session %s: storing its end failed", self.id)
        finally:
            self.error = error
            self.status = status
            self._done.set()

    def _t_latest(self) -> float | None:
        _, row = self._latest
        return None if row is None else float(row[0])


class SessionManager:
    """Every session of the server: start, look up, stop, stop all."""

    def __init__(self, store: Store, max_active: int = 32, keep: int = 200) -> None:
        self.store = store
        self.max_active = max_active
        self.keep = keep
        self._sessions: dict[int, Session] = {}
        self._lock = threading.Lock()

    def start(self, spec: SessionSpec) -> Session:
        with self._lock:
            active = sum(1 for s in self._sessions.values() if s.active)
            if active >= self.max_active:
                raise Conflict(("body",), f"{active} sessions are running, the most this server runs at once")
            sid = self.store.create_run(
                rig=spec.rig, plant=spec.plant, controller=spec.controller.name, gains=dict(spec.controller.gains),
                setpoint=dict(theta=spec.setpoint[0], gamma=spec.setpoint[1]), parameters=spec.params.as_dict(),
                preset=spec.preset, sensors=spec.sensors.as_dict(), scenario=spec.scenario, rate=spec.rate,
                duration=spec.duration, realtime=spec.realtime, status="running", tags=spec.tags, notes=spec.notes,
                channels=list(spec.channels))
            session = Session(sid, spec, self.store)
            self._sessions[sid] = session
            self._prune()
        session.start()
        return session

    def _prune(self) -> None:
        ended = [sid for sid, s in self._sessions.items() if s.done]
        for sid in ended[: max(0, len(self._sessions) - self.keep)]:
            del self._sessions[sid]

    def get(self, sid: int) -> Session | None:
        return self._sessions.get(sid)

    def list(self, active_only: bool = False) -> list[Session]:
        with self._lock:
            out = list(self._sessions.values())
        return [s for s in out if s.active] if active_only else out

    def stop_all(self, reason: str = "stop-all") -> list[int]:
        """Stop every running session at once (the panel's emergency stop); their ids."""
        return [s.id for s in self.list(active_only=True) if s.stop(reason)]

    def shutdown(self, timeout: float = 10.0) -> None:
        sessions = self.list(active_only=True)
        for s in sessions:
            s.stop("shutdown")
        deadline = time.monotonic() + timeout
        for s in sessions:
            s.wait(max(0.0, deadline - time.monotonic()))
