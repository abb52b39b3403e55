"""Live sessions: one closed loop on one rig, stored as a run.

A session is built from a validated :class:`SessionSpec` (:func:`build_spec` turns every bad
input into a :class:`~server.errors.FieldError` naming the field), then runs
:class:`softpneu.simulate.ClosedLoop` on its rig (:func:`drive`, the one loop implementation):

- ``realtime=True``: tick ``k`` starts at the absolute deadline ``t0 + k*dt`` (``time.perf_counter``).
  A tick that starts a full period or more late skips the ticks it missed (the simulated rig
  integrates the skipped time with the command held, so its clock keeps matching the wall
  clock); skipped ticks and overruns are counted and logged as ``overrun`` events, never
  caught up in a burst.
- ``realtime=False``: as fast as the CPU allows (scripted runs).

Tick lateness (``Session.lateness()``) is how long after its deadline the loop got to the tick
that was due, before any skip: a stall of 3.4 ms at 1 kHz records 3.4 ms and skips 3 ticks.

Where a real-time loop runs (``SessionManager(loop=...)``, ``SOFTPNEU_LOOP`` for the app):

- ``thread``: a thread of the server process, sharing the interpreter and its GIL with the web
  server, the stream and the store's writer;
- ``process``: its own Python process (:func:`_loop_process_main`), out of reach of the server's
  GIL and garbage collector. It sends its samples every ``PUBLISH_INTERVAL`` through a
  non-blocking pipe and waits for each deadline on a command pipe (stop, setpoint); when the
  server dies, the command pipe closes and the loop stops and disarms the rig by itself.

With ``rt_priority`` (``SessionManager(rt_priority=N)``, or the environment variable
``SOFTPNEU_RT_PRIORITY`` read by :func:`server.app.create_app`), the loop asks the operating
system for the real-time policy ``SCHED_FIFO`` at priority N (Linux; needs the right to do so,
e.g. ``CAP_SYS_NICE`` or an ``rtprio`` limit); without the right it runs at normal priority and
says so in ``scheduling``.

The session ends ``completed`` (duration reached), ``stopped`` (stop, stop-all, server
shutdown), ``aborted`` (the rig reported a fault: :class:`hardware.rig.RigError`) or
``failed`` (any other error, or a non-finite measurement or command, with the message). Every
exception stays inside the session's thread: one session failing never affects another.
"""

from __future__ import annotations

import gc
import importlib
import importlib.util
import json
import logging
import math
import os
import pickle
import select
import struct
import subprocess
import sys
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
from .store import Store, jsonsafe, now_iso

__all__ = ["SessionSpec", "Session", "SessionManager", "build_spec", "RIGS", "RIG_PREPARE", "RIG_DEFAULTS",
           "PROCESS_RIGS", "DISTURBANCES", "LOOPS",
           "MAX_TICKS", "MAX_RATE", "drive"]

log = logging.getLogger("softpneu.sessions")

#: Parameters that the ``disturbances`` part of a request may set (Sections 5.1, 5.2).
DISTURBANCES = ("f0", "tip_mass", "self_weight", "g", "sigma_amp", "sigma_freq")
#: Longest run, in control ticks (about 5.5 h at 1 kHz).
MAX_TICKS = 20_000_000
MAX_RATE = 10_000.0
LATENESS_WINDOW = 65_536
#: A session keeps up to this many sample rows in memory for its end metrics (more: read back).
KEEP_ROWS = 300_000


def _make_sim_rig(spec: SessionSpec) -> Rig:
    return SimRig(spec.params, spec.plant == "spatial", spec.sensors)


#: Rig kinds a session may run on. The serial and emulator rigs register here (server/rigs.py).
RIGS: dict[str, Callable[[SessionSpec], Rig]] = {"sim": _make_sim_rig}
#: Per rig kind, run in the server when a session is requested: validates the request against the rig
#: (FieldError), prepares it (starts the emulator) and returns the rig options stored in the spec.
RIG_PREPARE: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] = {}
#: Default ``(control rate Hz, parameter preset)`` per rig kind; a request without ``rate`` or
#: ``preset`` takes the rig's (a real rig's configuration names its own).
RIG_DEFAULTS: dict[str, Callable[[], tuple[float, str]]] = {"sim": lambda: (1000.0, "paper-sim")}


def rig_defaults(rig: str) -> tuple[float, str]:
    return RIG_DEFAULTS.get(rig, RIG_DEFAULTS["sim"])()


#: The checkout (or install) root that holds softpneu/, hardware/ and server/.
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def child_env() -> dict[str, str]:
    """The environment of a child Python process of the server: :data:`ROOT` first on its path."""
    return dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH")])))
#: Rig kinds whose real-time loop always runs in its own process (hardware: a stalled server thread
#: must never stall the valves' commands).
PROCESS_RIGS: set[str] = set()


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
    rig_options: dict[str, Any] = field(default_factory=dict)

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
               duration: float = 10.0, rate: float | None = None, realtime: bool = True, preset: str | None = None,
               params: dict[str, Any] | None = None, disturbances: dict[str, Any] | None = None,
               sensors: dict[str, Any] | None = None, scenario: str | None = None,
               tags: list[str] | None = None, notes: str = "") -> SessionSpec:
    """Validate a session request. Every problem raises :class:`FieldError` with its location."""
    if rig not in RIGS:
        raise FieldError(("body", "rig"), f"unknown rig {rig!r} (known: {', '.join(RIGS)})")
    if rate is None or preset is None:
        default_rate, default_preset = rig_defaults(rig)
        rate = default_rate if rate is None else rate
        preset = default_preset if preset is None else preset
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
    rig_options: dict[str, Any] = {}
    if rig in RIG_PREPARE:
        rig_options = RIG_PREPARE[rig](dict(plant=plant, rate=rate, realtime=bool(realtime), params=par,
                                            setpoint=(theta, gamma)))
    return SessionSpec(rig=rig, plant=plant, controller=ctrl, params=par, preset=preset, setpoint=(theta, gamma),
                       duration=duration, rate=rate, realtime=bool(realtime), sensors=sens,
                       overrides={**(params or {}), **(disturbances or {})}, scenario=scenario,
                       tags=list(tags or []), notes=notes or "", rig_options=rig_options)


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


# -- the loop (one implementation for both the thread and the process) ------------------------------
@dataclass
class LoopCounters:
    ticks: int = 0  # ticks run (= samples)
    skipped: int = 0  # ticks skipped by overruns
    overruns: int = 0
    t: float = 0.0  # time of the newest sample


def drive(spec: SessionSpec, loop: Any, rig: Rig, io: Any, counters: LoopCounters) -> tuple[str, str | None]:
    """Run the ticks of one session on an open, armed rig; the same code in a thread or a process.

    ``io`` connects the loop to its session: ``started(t0_wall)``, ``stop_reason() -> str | None``,
    ``take_setpoint() -> (theta, gamma) | None``, ``wait(timeout) -> bool`` (True: woken early by a
    command), ``sample(row, late)`` (``late``: seconds, NaN when not real time) and
    ``event(t, kind, data)``. Returns ``(status, error)``: completed, stopped, or failed on a
    non-finite sample; a rig fault or any other exception propagates.
    """
    dt = 1.0 / spec.rate
    nticks = spec.ticks
    realtime = spec.realtime
    last_overrun_log = -math.inf
    unlogged_skips = 0
    status, error = "completed", None
    k = 0
    t0 = time.perf_counter()
    io.started(time.time())
    while k < nticks:
        late = math.nan
        if realtime:
            deadline = t0 + k * dt
            now = time.perf_counter()
            while now < deadline:
                if io.wait(deadline - now) and io.stop_reason() is not None:
                    break
                now = time.perf_counter()
            late = now - deadline
        reason = io.stop_reason()
        if reason is not None:
            status = "stopped"
            io.event(counters.t, "stop", dict(reason=reason))
            break
        new_sp = io.take_setpoint()
        if new_sp is not None:
            loop.setpoint[:] = new_sp
        if late >= dt:  # a stall: skip the ticks it missed, never catch up in a burst
            skip = min(int(late // dt), nticks - k)
            rig.hold(dt, skip)
            k += skip
            counters.skipped += skip
            counters.overruns += 1
            unlogged_skips += skip
            if now - last_overrun_log >= 1.0:
                io.event(k * dt, "overrun", dict(skipped=unlogged_skips))
                last_overrun_log, unlogged_skips = now, 0
            if k >= nticks:
                break
        row = loop.tick()
        k += 1
        counters.ticks += 1
        counters.t = float(row[0])
        io.sample(row, late)
        if new_sp is not None:  # logged at the time of the first sample that has it
            io.event(counters.t, "setpoint", dict(theta=new_sp[0], gamma=new_sp[1]))
        if not np.all(np.isfinite(row)):
            status = "failed"
            error = f"non-finite measurement or command at t = {counters.t:.6g} s"
            io.event(counters.t, "fault", dict(message=error))
            break
    if unlogged_skips:
        io.event(counters.t, "overrun", dict(skipped=unlogged_skips))
    return status, error


def open_loop(spec: SessionSpec, factory: Callable[[SessionSpec], Rig]) -> tuple[Rig, Any]:
    """Warm the kernels up, build, open and arm the rig, and the ClosedLoop on it."""
    from softpneu.simulate import ClosedLoop

    warm_up(spec)
    rig = factory(spec)
    rig.open()
    rig.arm()
    return rig, ClosedLoop(spec.controller, rig, spec.params.to_array(spec.spatial), spec.setpoint, spec.rate)


def rig_report(rig: Rig | None) -> dict[str, Any] | None:
    """A real rig's description at the end of its run (link counters, round-trip times, flags), stored
    as a ``rig`` event; None for a simulated rig (nothing happened on a line)."""
    if rig is None:
        return None
    try:
        info = rig.describe()
    except Exception:  # noqa: BLE001 - a report must never fail the end of a run
        return None
    return None if info.get("virtual_time", False) else jsonsafe(info)


def close_rig(rig: Rig | None, status: str, error: str | None, sid: Any) -> tuple[str, str | None]:
    """Disarm and close; a rig that fails to do so turns a clean end into ``aborted``."""
    if rig is not None:
        for step in (rig.disarm, rig.close):
            try:
                step()
            except Exception as exc:  # noqa: BLE001
                log.warning("session %s: %s failed: %s", sid, step.__name__, exc)
                if status in ("completed", "stopped"):
                    status, error = "aborted", f"rig fault on {step.__name__}: {exc}"
    return status, error


def set_fifo(priority: int | None) -> str:
    """SCHED_FIFO at ``priority`` for the calling thread (None: back to normal); best effort.

    Returns what the thread runs with: ``fifo:N``, ``normal`` or ``normal (SCHED_FIFO refused: ...)``.
    """
    try:
        if priority is None:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            return "normal"
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
        return f"fifo:{int(priority)}"
    except (AttributeError, OSError, ValueError) as exc:
        if priority is None:
            return "normal"
        log.warning("no real-time priority (%s); running at normal priority", exc)
        return f"normal (SCHED_FIFO refused: {exc})"


class Session:
    """One closed loop on one rig, stored as a run. Its id is its run id in the store.

    ``loop="thread"``: the loop runs in a thread of this process. ``loop="process"`` (real-time
    sessions only; scripted ones always run in a thread): the loop runs in its own Python
    process (``python -c``, its settings pickled on its stdin, two pipes) and a thread here
    receives its samples and events; see :func:`_loop_process_main`.
    """

    def __init__(self, sid: int, spec: SessionSpec, store: Store, chunk_seconds: float = 0.1,
                 rt_priority: int | None = None, loop: str = "thread") -> None:
        if loop not in LOOPS:
            raise ValueError(f"loop must be one of {LOOPS}, got {loop!r}")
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
        self.counters = LoopCounters()
        self.setpoint = tuple(spec.setpoint)
        self.rig: Rig | None = None
        self.rt_priority = rt_priority
        self.loop = ("process" if spec.rig in PROCESS_RIGS else loop) if spec.realtime else "thread"
        self.scheduling = "normal"
        self.pid: int | None = None  # the loop's process (loop="process")
        self._buf: list[np.ndarray] = []
        self._last_push = time.perf_counter()
        self._kept: list[np.ndarray] | None = []  # every chunk pushed, None once past KEEP_ROWS
        self._nkept = 0
        self._lock = threading.Lock()
        self._pending_sp: tuple[float, float] | None = None
        self._stop_reason: str | None = None
        self._latest: tuple[int, np.ndarray | None] = (0, None)
        self._lateness = np.zeros(LATENESS_WINDOW)
        self._nlate = 0
        self._done = threading.Event()
        self._wake = threading.Event()  # set by stop(): ends a real-time wait at once
        self._cmd: Any = None  # process loop: the command pipe's sending end
        target = self._run_process if self.loop == "process" else self._run
        self._thread = threading.Thread(target=target, name=f"softpneu-session-{sid}", daemon=True)

    # -- counters (the loop's, kept in one place) ----------------------------------------------------
    @property
    def ticks(self) -> int:
        return self.counters.ticks

    @property
    def skipped(self) -> int:
        return self.counters.skipped

    @property
    def overruns(self) -> int:
        return self.counters.overruns

    # -- control from other threads -------------------------------------------------------------
    def start(self) -> None:
        if self.loop == "process":
            # the pipes first: stop() and set_setpoint() may write to them before the process is up
            self._data_r, self._data_w = os.pipe()
            self._cmd_r, self._cmd = os.pipe()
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
            self._send(_CMD_STOP, reason.encode())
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
            self._send(_CMD_SETPOINT, struct.pack("<dd", theta, gamma))
        return theta, gamma

    def _send(self, kind: bytes, payload: bytes) -> None:
        """A command to the loop's process (called with ``_lock`` held); nothing for a thread loop."""
        if self._cmd is None:
            return
        try:
            os.write(self._cmd, _frame(kind, payload))
        except OSError:  # the process has ended; its end is reported by the data pipe
            pass

    def latest(self) -> tuple[int, np.ndarray | None]:
        """``(sequence number, newest sample row)``; the number grows by one per tick."""
        return self._latest

    def lateness(self) -> dict[str, float] | None:
        """Tick start lateness over the last ticks (ms): p50, p99, p999, max, n (real-time sessions).

        The lateness of a tick is measured before any skip (see the module's docstring)."""
        n = min(self._nlate, LATENESS_WINDOW)
        if n == 0:
            return None
        a = self._lateness[:n] * 1e3
        p50, p99, p999 = np.percentile(a, [50, 99, 99.9])
        return dict(p50=float(p50), p99=float(p99), p999=float(p999), max=float(a.max()), n=n)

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
            started_wall=self.t0_wall, loop=self.loop, scheduling=self.scheduling, loop_pid=self.pid)

    # -- what the loop reports (the thread loop calls these directly, the process loop through the pipe) --
    def _on_started(self, t0_wall: float, rig_info: dict[str, Any] | None) -> None:
        self.t0_wall = t0_wall
        self.status = "running"
        self.started = now_iso()
        self.store.update_run(self.id, wait=False, started=self.started, rig_info=rig_info)

    def _on_rows(self, rows: np.ndarray, late: np.ndarray | float | None) -> None:
        """New sample rows (and their ticks' lateness, seconds: one float per row) in tick order."""
        self._buf.append(rows)
        if isinstance(late, float):
            self._lateness[self._nlate % LATENESS_WINDOW] = late
            self._nlate += 1
        elif late is not None and late.size:
            idx = (self._nlate + np.arange(late.shape[0])) % LATENESS_WINDOW
            self._lateness[idx] = late
            self._nlate += late.shape[0]
        self._latest = (self._latest[0] + rows.shape[0], rows[-1])

    def _on_event(self, t: float | None, kind: str, data: Any) -> None:
        if kind == "setpoint":
            self.setpoint = (data["theta"], data["gamma"])
        self.store.add_event(self.id, t, kind, data)

    def _push(self) -> None:
        """Queue the buffered rows to the store (and keep them for the end metrics)."""
        if self._buf:
            chunk = self._buf[0] if len(self._buf) == 1 else np.vstack(self._buf)
            self._buf = []
            self.store.add_samples(self.id, self.channels, chunk)
            self._nkept += chunk.shape[0]
            if self._kept is not None:
                if self._nkept <= KEEP_ROWS:
                    self._kept.append(chunk)
                else:
                    self._kept = None
        self._last_push = time.perf_counter()

    # -- the thread loop ------------------------------------------------------------------------------
    def _run(self) -> None:
        spec = self.spec
        status, error = "failed", None
        rig = None
        try:
            rig, loop = open_loop(spec, RIGS[spec.rig])
            self.rig = rig
            if spec.realtime and self.rt_priority:
                self.scheduling = set_fifo(self.rt_priority)
            status, error = drive(spec, loop, rig, _ThreadIO(self, rig), self.counters)
        except RigError as exc:
            status, error = "aborted", f"rig fault: {exc}"
            self._log_fault(error)
        except Exception as exc:  # noqa: BLE001 - a session's error stays in the session
            status, error = "failed", f"{type(exc).__name__}: {exc}"
            log.warning("session %s failed:\n%s", self.id, traceback.format_exc())
            self._log_fault(error)
        finally:
            if self.scheduling.startswith("fifo"):
                set_fifo(None)  # ``scheduling`` keeps saying what the loop ran with
            info = rig_report(rig)
            if info is not None:
                self._on_event(self.counters.t, "rig", info)
            status, error = close_rig(rig, status, error, self.id)
            self._finish(status, error)

    # -- the process loop -----------------------------------------------------------------------------
    def _run_process(self) -> None:
        """Start the loop's process, then store what it sends until it ends."""
        status, error = "failed", None
        proc: subprocess.Popen | None = None
        end: dict[str, Any] | None = None
        try:
            warm_up(self.spec)  # compiles (and caches) the kernels here if needed: the process then loads them
            env = child_env()
            code = f"from server.sessions import _loop_process_entry as e; e({self._data_w}, {self._cmd_r})"
            factory = RIGS[self.spec.rig]
            settings = pickle.dumps((self.spec, getattr(factory, "__module__", None), self.rt_priority))
            proc = subprocess.Popen([sys.executable, "-c", code], pass_fds=(self._data_w, self._cmd_r), env=env,
                                    stdin=subprocess.PIPE, close_fds=True)
            self.pid = proc.pid
            os.close(self._data_w)
            os.close(self._cmd_r)
            assert proc.stdin is not None
            with proc.stdin:  # the loop's settings, then end of file
                proc.stdin.write(pickle.dumps((list(sys.path), settings)))
            fd = self._data_r
            frames = _FrameReader()
            ncol = len(self.channels)
            while end is None:
                ready, _, _ = select.select([fd], [], [], self.chunk_seconds / 2)
                if ready:
                    data = os.read(fd, 1 << 20)
                    if not data:
                        break  # the process is gone without its end message
                    for kind, payload in frames.feed(data):
                        if kind == _MSG_ROWS:
                            a = np.frombuffer(payload, dtype=np.float64).reshape(-1, ncol + 1)
                            late = a[:, ncol]
                            self._on_rows(a[:, :ncol].copy(), late[np.isfinite(late)].copy())
                            self.counters.ticks += a.shape[0]
                            self.counters.t = float(a[-1, 0])
                        elif kind == _MSG_EVENT:
                            ev = json.loads(payload)
                            self._on_event(ev["t"], ev["kind"], ev["data"])
                        elif kind == _MSG_STARTED:
                            info = json.loads(payload)
                            self.scheduling = info["scheduling"]
                            self._on_started(info["t0_wall"], info["rig_info"])
                        elif kind == _MSG_END:
                            end = json.loads(payload)
                if self._buf and time.perf_counter() - self._last_push >= self.chunk_seconds:
                    self._push()
            if end is None:
                try:
                    code_ = proc.wait(5.0)
                except subprocess.TimeoutExpired:
                    code_ = None
                status = "failed"
                error = f"the session's loop process ended without reporting (exit code {code_})"
                self._log_fault(error)
            else:
                status, error = end["status"], end["error"]
                self.counters.skipped, self.counters.overruns = end["skipped"], end["overruns"]
        except Exception as exc:  # noqa: BLE001 - a session's error stays in the session
            status, error = "failed", f"{type(exc).__name__}: {exc}"
            log.warning("session %s failed:\n%s", self.id, traceback.format_exc())
            self._log_fault(error)
        finally:
            with self._lock:
                cmd, self._cmd = self._cmd, None
            if proc is not None:
                if end is None and proc.poll() is None:
                    try:
                        os.write(cmd, _frame(_CMD_STOP, b"the session's supervisor failed"))
                    except OSError:
                        pass
                try:
                    proc.wait(5.0)
                except subprocess.TimeoutExpired:
                    log.error("session %s: the loop process %s does not end; killing it", self.id, proc.pid)
                    proc.kill()
                    proc.wait(5.0)
            for fd_ in (cmd, self._data_r) if proc is not None else (cmd, self._data_r, self._data_w, self._cmd_r):
                try:
                    os.close(fd_)
                except OSError:
                    pass
            self._finish(status, error)

    # -- the end ----------------------------------------------------------------------------------------
    def _all_samples(self) -> np.ndarray:
        """Every sample of the run, from memory if it kept them all (as stored: non-finite as NaN)."""
        kept, self._kept = self._kept, None
        if kept is not None:
            if not kept:
                return np.zeros((0, len(self.channels)))
            data = np.vstack(kept)
            data[~np.isfinite(data)] = np.nan
            return data
        self.store.barrier()
        return self.store.samples(self.id, self.channels)

    def _log_fault(self, message: str) -> None:
        try:
            self.store.add_event(self.id, self._t_latest(), "fault", dict(message=message))
        except Exception:  # noqa: BLE001
            log.exception("logging the fault of session %s failed", self.id)

    def _finish(self, status: str, error: str | None) -> None:
        try:
            self._push()
            metrics = None
            if metrics_available():
                data = self._all_samples()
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


class _ThreadIO:
    """The loop's io in a thread: straight into the session."""

    def __init__(self, session: Session, rig: Rig) -> None:
        self.s = session
        self.rig = rig

    def started(self, t0_wall: float) -> None:
        self.s._on_started(t0_wall, self.rig.describe())
        self.s.store.add_event(self.s.id, 0.0, "start", dict(setpoint=dict(theta=self.s.spec.setpoint[0],
                                                                           gamma=self.s.spec.setpoint[1])))

    def stop_reason(self) -> str | None:
        return self.s._stop_reason

    def take_setpoint(self) -> tuple[float, float] | None:
        s = self.s
        if s._pending_sp is None:
            return None
        with s._lock:
            sp, s._pending_sp = s._pending_sp, None
        return sp

    def wait(self, timeout: float) -> bool:
        woken = self.s._wake.wait(timeout)
        if woken:
            self.s._wake.clear()
        return woken

    def sample(self, row: np.ndarray, late: float) -> None:
        s = self.s
        s._on_rows(row[None, :], None if late != late else late)
        if (s.spec.realtime or len(s._buf) >= 4096) and time.perf_counter() - s._last_push >= s.chunk_seconds:
            s._push()

    def event(self, t: float | None, kind: str, data: Any) -> None:
        self.s._on_event(t, kind, data)


# -- the process loop: framing, the child's io, its main ---------------------------------------------------
#: Where a real-time session's loop runs: ``thread`` (this process) or ``process`` (its own).
LOOPS = ("thread", "process")
#: The loop's process sends its newest rows at least this often (s).
PUBLISH_INTERVAL = 0.002
_HDR = struct.Struct("<cI")
_MSG_STARTED, _MSG_ROWS, _MSG_EVENT, _MSG_END = b"S", b"R", b"E", b"D"
_CMD_STOP, _CMD_SETPOINT = b"X", b"P"


def _frame(kind: bytes, payload: bytes) -> bytes:
    return _HDR.pack(kind, len(payload)) + payload


class _FrameReader:
    """Reassembles ``kind, payload`` frames from a byte stream (pipe reads may split them)."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[tuple[bytes, bytes]]:
        self._buf += data
        out = []
        pos = 0
        while len(self._buf) - pos >= _HDR.size:
            kind, n = _HDR.unpack_from(self._buf, pos)
            if len(self._buf) - pos - _HDR.size < n:
                break
            start = pos + _HDR.size
            out.append((kind, bytes(self._buf[start:start + n])))
            pos = start + n
        del self._buf[:pos]
        return out


class _ChildIO:
    """The loop's io in its own process: never blocks the loop on the server.

    Samples go out in frames every PUBLISH_INTERVAL through a non-blocking pipe (what the pipe
    cannot take now waits in memory for the next try); commands come in on the other pipe,
    which the loop waits on (``select``) until each tick's deadline. End of file on it, or a
    failed write, means the server has gone: the loop stops and disarms the rig.
    """

    def __init__(self, out_fd: int, cmd_fd: int, ncol: int) -> None:
        self.out_fd, self.cmd_fd = out_fd, cmd_fd
        os.set_blocking(out_fd, False)
        os.set_blocking(cmd_fd, False)
        self.pending = bytearray()
        self.rows = np.empty((256, ncol + 1))
        self.nrows = 0
        self.last_publish = time.perf_counter()
        self.stop: str | None = None
        self.setpoint: tuple[float, float] | None = None
        self.cmds = _FrameReader()
        self.gone = False
        self.on_started: Callable[[float], None] | None = None

    # commands
    def _read_commands(self) -> None:
        while True:
            try:
                data = os.read(self.cmd_fd, 65536)
            except BlockingIOError:
                return
            except OSError:
                data = b""
            if not data:
                self.gone = True
                self.stop = self.stop or "the server went away"
                return
            self.apply(self.cmds.feed(data))

    def apply(self, commands: list[tuple[bytes, bytes]]) -> None:
        for kind, payload in commands:
            if kind == _CMD_STOP:
                self.stop = self.stop or payload.decode(errors="replace")
            elif kind == _CMD_SETPOINT:
                self.setpoint = struct.unpack("<dd", payload)

    def stop_reason(self) -> str | None:
        return self.stop

    def take_setpoint(self) -> tuple[float, float] | None:
        sp, self.setpoint = self.setpoint, None
        return sp

    def wait(self, timeout: float) -> bool:
        ready, _, _ = select.select([self.cmd_fd], [], [], max(0.0, timeout))
        if ready:
            self._read_commands()
            return True
        return False

    # output
    def _pack_rows(self) -> None:
        if self.nrows:
            self.pending += _frame(_MSG_ROWS, self.rows[:self.nrows].tobytes())
            self.nrows = 0

    def publish(self) -> None:
        self._pack_rows()
        self.last_publish = time.perf_counter()
        if self.pending and not self.gone:
            try:
                n = os.write(self.out_fd, self.pending)
                del self.pending[:n]
            except BlockingIOError:
                pass
            except OSError:  # broken pipe: the server has gone
                self.gone = True
                self.stop = self.stop or "the server went away"
        self._read_commands()  # also when the loop is too late to wait

    def send(self, kind: bytes, payload: bytes) -> None:
        self._pack_rows()
        self.pending += _frame(kind, payload)

    def started(self, t0_wall: float) -> None:
        if self.on_started is not None:
            self.on_started(t0_wall)

    def sample(self, row: np.ndarray, late: float) -> None:
        if self.nrows == self.rows.shape[0]:
            self._pack_rows()
        r = self.rows[self.nrows]
        r[:-1] = row
        r[-1] = late
        self.nrows += 1
        if time.perf_counter() - self.last_publish >= PUBLISH_INTERVAL:
            self.publish()

    def event(self, t: float | None, kind: str, data: Any) -> None:
        self.send(_MSG_EVENT, json.dumps(dict(t=t, kind=kind, data=data)).encode())

    def finish(self) -> None:
        """Everything left, blocking (the loop has ended)."""
        self._pack_rows()
        if self.gone:
            return
        try:
            os.set_blocking(self.out_fd, True)
            view = memoryview(self.pending)
            while view:
                n = os.write(self.out_fd, view)
                view = view[n:]
        except OSError:
            pass


def _loop_process_entry(out_fd: int, cmd_fd: int) -> None:
    """``python -c`` entry of a loop process: its settings come pickled on stdin, then it runs."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl+C reaches the whole process group: the server stops us
    blob = sys.stdin.buffer.read()
    if not blob:
        return  # the server went away before we started
    path, settings = pickle.loads(blob)
    sys.path[:] = list(dict.fromkeys([*path, *sys.path]))  # the server's: a rig's module imports as there
    spec, factory_module, rt_priority = pickle.loads(settings)
    _loop_process_main(spec, factory_module, rt_priority, out_fd, cmd_fd)


def _loop_process_main(spec: SessionSpec, factory_module: str | None, rt_priority: int | None,
                       out_fd: int, cmd_fd: int) -> None:
    """A real-time session's loop in its own process: ``drive`` with :class:`_ChildIO`."""
    import signal

    io = _ChildIO(out_fd, cmd_fd, len(spec.channels))
    io._read_commands()  # a stop or a setpoint sent while the process started

    def on_term(signum: int, frame: Any) -> None:
        io.stop = io.stop or "terminated"

    signal.signal(signal.SIGTERM, on_term)
    counters = LoopCounters()
    status, error, rig = "failed", None, None
    scheduling = "normal"
    try:
        if spec.rig not in RIGS and factory_module and factory_module != "__main__":
            importlib.import_module(factory_module)
        if spec.rig not in RIGS:
            raise RuntimeError(f"rig {spec.rig!r} is not registered in a fresh process: register it in "
                               f"server.sessions.RIGS when its module ({factory_module}) is imported")
        rig, loop = open_loop(spec, RIGS[spec.rig])
        gc.collect()
        gc.freeze()  # what is loaded now is never scanned again: no long collection pauses in the loop
        if rt_priority:
            scheduling = set_fifo(rt_priority)
        rig_info = rig.describe()

        def started(t0_wall: float) -> None:  # before the first tick
            io.send(_MSG_STARTED, json.dumps(dict(t0_wall=t0_wall, rig_info=jsonsafe(rig_info),
                                                  scheduling=scheduling)).encode())
            io.event(0.0, "start", dict(setpoint=dict(theta=spec.setpoint[0], gamma=spec.setpoint[1])))
            io.publish()

        io.on_started = started
        status, error = drive(spec, loop, rig, io, counters)
    except RigError as exc:
        status, error = "aborted", f"rig fault: {exc}"
        io.event(counters.t if counters.ticks else None, "fault", dict(message=error))
    except Exception as exc:  # noqa: BLE001 - reported to the server
        status, error = "failed", f"{type(exc).__name__}: {exc}"
        log.warning("session loop failed:\n%s", traceback.format_exc())
        io.event(counters.t if counters.ticks else None, "fault", dict(message=error))
    finally:
        if scheduling.startswith("fifo"):
            set_fifo(None)
        info = rig_report(rig)
        if info is not None:
            io.event(counters.t, "rig", info)
        status, error = close_rig(rig, status, error, f"process {os.getpid()}")
        io.send(_MSG_END, json.dumps(dict(status=status, error=error, skipped=counters.skipped,
                                          overruns=counters.overruns, ticks=counters.ticks)).encode())
        io.finish()


class SessionManager:
    """Every session of the server: start, look up, stop, stop all."""

    def __init__(self, store: Store, max_active: int = 32, keep: int = 200, rt_priority: int | None = None,
                 loop: str = "thread") -> None:
        if loop not in LOOPS:
            raise ValueError(f"loop must be one of {LOOPS}, got {loop!r}")
        self.store = store
        self.rt_priority = rt_priority
        self.loop = loop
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
            session = Session(sid, spec, self.store, rt_priority=self.rt_priority, loop=self.loop)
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


# the hardware rig kinds (serial, emulator) register themselves in RIGS; imported last, they use the above
from . import rigs as _rigs  # noqa: E402, F401
