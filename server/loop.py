"""A session's loop: one implementation for the thread and the process, emitting run documents.

:func:`run_session` opens and arms the rig, runs :func:`drive`, disarms and closes it, and emits
the run's documents (:mod:`softpneu.server.documents`) to ``emit``: ``Start``, ``Rows``, ``Event``,
``Stop``. Commands come in through a :class:`Control` (stop, new setpoint).

Pacing is the session's strategy (its :class:`Clock`), not the loop's:

- **Wall clock** (hardware rigs): tick ``k`` starts at the absolute deadline ``t0 + k*dt``. A tick
  that starts a full period or more late skips the ticks it missed (physical time passed by
  itself); skipped ticks and overruns are counted and logged as ``overrun`` events, never caught
  up in a burst.
- **Virtual time** (the sim rig): no tick is ever skipped. In real time the loop runs chunks of
  :data:`CHUNK_SECONDS` of simulated time, each when the wall clock reaches its start, so a live
  sim run stores exactly what ``softpneu simulate`` computes whatever the load; its lateness
  behind the wall clock is still measured (per chunk) and reported. Scripted runs
  (``realtime: false``) run chunks of :data:`FAST_CHUNK_SECONDS` as fast as the CPU allows.
  A setpoint change or a stop takes effect at the next chunk boundary.

Every session runs a plan (the one it was given, or a one-step plan of its setpoint and
duration) on a body (:mod:`softpneu.server.bodies`): the sim rig with ideal sensors runs the simulator's
own compiled loop (:class:`~softpneu.server.bodies.SimPlanBody`); every other rig runs
:class:`softpneu.simulate.ClosedLoop` one tick at a time on the rig
(:class:`~softpneu.server.bodies.RigPlanBody`). Pause and resume (the user's, or a suspender's) take
effect at the next chunk; a suspender acts at the very tick that trips it.
"""

from __future__ import annotations

import gc
import logging
import math
import os
import time
import traceback
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from softpneu.controllers import Controller
from softpneu.hardware.priority import raise_nice, restore_nice
from softpneu.hardware.rig import Rig, RigError
from softpneu.hardware.simrig import SimRig
from softpneu.simulate import ClosedLoop

from .bodies import RigPlanBody, SimPlanBody
from .documents import Document, Event, Rows, Start, Stop
from .spec import SessionSpec
from .store import jsonsafe

__all__ = ["Control", "WallClock", "run_session", "drive", "make_sim_rig", "set_fifo", "CHUNK_SECONDS",
           "FAST_CHUNK_SECONDS"]

log = logging.getLogger("softpneu.loop")

#: Simulated seconds per chunk of a real-time virtual-time session (a setpoint change or a stop
#: takes effect at most this much later).
CHUNK_SECONDS = 0.005
#: Simulated seconds per chunk of a scripted (not real-time) virtual-time session.
FAST_CHUNK_SECONDS = 0.5


class Control(Protocol):
    """The loop's commands: what the session (or, in a loop process, its pipe) asks of it."""

    def stop_reason(self) -> str | None: ...

    def take_setpoint(self) -> tuple[float, float] | None: ...

    def take_commands(self) -> list[str]:
        """``pause`` / ``resume`` asked for since the last call, in order."""
        ...

    def wait(self, timeout: float) -> bool:
        """Sleep up to ``timeout`` s; True when woken early by a command."""
        ...


class WallClock:
    """The one wall-clock pacing of the lab: tick ``k`` is due at the absolute deadline ``t0 + k*dt``.

    A session's loop (:func:`drive`), ``softpneu reproduce --rig emulator``
    (:mod:`softpneu.server.reproduce_rig`) and ``softpneu/Rig-v0`` (:mod:`softpneu.server.rigenv`) all wait
    on it. A tick that starts a full period or more late has missed :meth:`missed` ticks: they are skipped
    (physical time passed by itself; the device holds the last command and its watchdog guards the line),
    never caught up in a burst. Deadlines are absolute, so a late tick does not shift the ones after it,
    until :meth:`restart` says where the schedule starts again.

    Parameters
    ----------
    rate : float
        Ticks per second.
    """

    def __init__(self, rate: float) -> None:
        self.dt = 1.0 / float(rate)
        self.t0 = time.perf_counter()

    def restart(self, k: int = 0) -> None:
        """Tick ``k`` is due now (the schedule starts again from here)."""
        self.t0 = time.perf_counter() - k * self.dt

    def wait(self, k: int, sleep: Callable[[float], bool | None] = time.sleep,
             woken: Callable[[], bool] = lambda: False) -> float:
        """Wait for tick ``k``'s deadline; how late (s) it is now (negative: woken early).

        ``sleep(seconds)`` sleeps (it may return early: True when something woke it); the wait ends early
        when ``woken()`` is true after such a wake-up."""
        deadline = self.t0 + k * self.dt
        now = time.perf_counter()
        while now < deadline:
            if sleep(deadline - now) and woken():
                break
            now = time.perf_counter()
        return now - deadline

    def missed(self, late: float) -> int:
        """The ticks a tick ``late`` seconds behind its deadline has missed (0 under one period)."""
        return int(late // self.dt) if late >= self.dt else 0


def make_sim_rig(spec: SessionSpec) -> Rig:
    """The simulated rig of a session (``rig: sim``): the plant with the spec's sensor models."""
    return SimRig(spec.params, spec.spatial, spec.sensors)


# -- the loop ------------------------------------------------------------------------------------------
def drive(spec: SessionSpec, body: Any, control: Control, emit: Callable[[Document], None],
          counters: dict[str, Any]) -> tuple[str, str | None]:
    """Run one session's plan on ``body`` (:mod:`softpneu.server.bodies`) until it ends; ``(status, error)``.

    ``completed`` (the plan's end), ``stopped``, ``aborted`` (a suspender), or ``failed`` on a
    non-finite sample. A rig fault or any other exception propagates. ``counters`` (ticks,
    skipped, overruns, t) is updated as it goes.
    """
    dt = 1.0 / spec.rate
    virtual, realtime = spec.virtual_time, spec.realtime
    chunk = 1
    if virtual:
        chunk = max(1, int(round((CHUNK_SECONDS if realtime else FAST_CHUNK_SECONDS) * spec.rate)))
    last_overrun_log, unlogged_skips = -math.inf, 0
    status, error = "completed", None
    k = 0  # run ticks so far (pauses included), skipped ones too
    clock = WallClock(spec.rate)
    pending_sp: tuple[float, float] | None = None
    while not body.done:
        late = math.nan
        now = 0.0
        if realtime:
            late = clock.wait(k, control.wait, lambda: control.stop_reason() is not None)
            now = time.perf_counter()
            body.inputs["lateness_ms"] = late * 1e3
        reason = control.stop_reason()
        if reason is not None:
            status = "stopped"
            emit(Event(counters["t"], "stop", dict(reason=reason)))
            break
        for cmd in control.take_commands():
            ev = body.pause() if cmd == "pause" else body.resume()
            if ev is not None:
                emit(ev)
        new_sp = control.take_setpoint()
        if new_sp is not None:
            body.set_setpoint(new_sp)
            pending_sp = new_sp
        skip = 0 if virtual or not realtime else clock.missed(late)
        if skip:  # a stall on the wall clock: skip what it missed, no burst
            body.hold(dt, skip)
            k += skip
            counters["skipped"] += skip
            counters["overruns"] += 1
            unlogged_skips += skip
            if now - last_overrun_log >= 1.0:
                emit(Event(k * dt, "overrun", dict(skipped=unlogged_skips)))
                last_overrun_log, unlogged_skips = now, 0
            if body.done:
                break
        rows, events = body.run(chunk)
        # a sum is finite only if every value is: one pass, no mask, on the usual chunk
        nonfinite = not np.isfinite(rows.sum())
        if nonfinite:  # (or finite values whose sum overflowed)
            bad = ~np.isfinite(rows).all(axis=1)
            nonfinite = bool(bad.any())
            if nonfinite:
                rows = rows[: int(np.argmax(bad)) + 1]
        lates = np.full(rows.shape[0], np.nan)
        if rows.shape[0]:
            lates[0] = late
            k += rows.shape[0]
            counters["ticks"] += rows.shape[0]
            counters["t"] = float(rows[-1, 0])
        emit(Rows(rows, lates))
        for ev in events:
            emit(ev)
        if pending_sp is not None and rows.shape[0]:  # at the time of the first sample that has it
            emit(Event(float(rows[0, 0]), "setpoint", dict(theta=pending_sp[0], gamma=pending_sp[1])))
            pending_sp = None
        if nonfinite:
            status = "failed"
            error = f"non-finite measurement or command at t = {counters['t']:.6g} s"
            emit(Event(counters["t"], "fault", dict(message=error)))
            break
    else:
        if body.status == "aborted":
            status, error = "aborted", body.message
        elif body.status == "failed":
            status, error = "failed", body.message or "the state became non-finite"
    if unlogged_skips:
        emit(Event(counters["t"], "overrun", dict(skipped=unlogged_skips)))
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


def _warm_up(spec: SessionSpec) -> None:
    """Two ticks of the same law on a scratch plant, so that the compiled kernels are loaded before
    the clock starts (the first call of a numba kernel loads it from its cache: a late first tick)."""
    from softpneu.plant import Plant

    plant = Plant(spec.params, spec.spatial)
    loop = ClosedLoop(Controller(spec.controller.name, spec.plant, spec.controller.gains), plant, plant.par,
                      spec.setpoint, spec.rate)
    loop.tick()
    loop.tick()


def _rig_report(rig: Rig | None) -> dict[str, Any] | None:
    """A real rig's description at the end of its run (link counters, round trips, flags); None for a
    simulated one (nothing happened on a line)."""
    if rig is None:
        return None
    try:
        info = rig.describe()
    except Exception:  # noqa: BLE001 - a report must never fail the end of a run
        return None
    return None if info.get("virtual_time", False) else jsonsafe(info)


def _close(rig: Rig | None, status: str, error: str | None) -> tuple[str, str | None]:
    """Disarm and close; a rig that fails to do so turns a clean end into ``aborted``."""
    if rig is not None:
        for step in (rig.disarm, rig.close):
            try:
                step()
            except Exception as exc:  # noqa: BLE001
                log.warning("%s failed: %s", step.__name__, exc)
                if status in ("completed", "stopped"):
                    status, error = "aborted", f"rig fault on {step.__name__}: {exc}"
    return status, error


def run_session(spec: SessionSpec, control: Control, emit: Callable[[Document], None],
                rt_priority: int | None = None, own_process: bool = False) -> None:
    """The whole life of a session's loop: rig up, ``Start``, the ticks, rig down, ``Stop``.

    Never raises: every error ends the run (``aborted`` for a rig fault, ``failed`` otherwise) with
    a ``fault`` event and the ``Stop`` document.
    """
    counters: dict[str, Any] = dict(ticks=0, skipped=0, overruns=0, t=0.0)
    status, error, rig = "failed", None, None
    scheduling = "normal"
    try:
        if spec.virtual_time and spec.sensors.ideal and spec.rig == "sim":
            body: Any = SimPlanBody(spec)  # warms its own compiled loop (_warm_up's Python tick would compile others)
            rig_info: dict[str, Any] = dict(kind="sim", plant=spec.plant, actuator=spec.params.actuator,
                                            integrator="ros2", sensors=spec.sensors.as_dict(), virtual_time=True)
        else:
            _warm_up(spec)
            rig = spec.kind.make(spec)
            rig.open()
            rig.arm()
            body = RigPlanBody(spec, rig)
            rig_info = rig.describe()
        if own_process:
            gc.collect()
            gc.freeze()  # what is loaded now is never scanned again: no long collection pauses in the loop
        if spec.realtime and rt_priority:
            scheduling = set_fifo(rt_priority)
        elif spec.realtime:
            scheduling = raise_nice()
        emit(Start(time.time(), jsonsafe(rig_info), scheduling))
        emit(Event(0.0, "start", dict(setpoint=spec.setpoint_dict())))
        status, error = drive(spec, body, control, emit, counters)
    except RigError as exc:
        status, error = "aborted", f"rig fault: {exc}"
        emit(Event(counters["t"] if counters["ticks"] else None, "fault", dict(message=error)))
    except Exception as exc:  # noqa: BLE001 - a session's error stays in the session
        status, error = "failed", f"{type(exc).__name__}: {exc}"
        log.warning("session loop failed:\n%s", traceback.format_exc())
        emit(Event(counters["t"] if counters["ticks"] else None, "fault", dict(message=error)))
    finally:
        if scheduling.startswith("fifo"):
            set_fifo(None)
        restore_nice(scheduling)
        info = _rig_report(rig)
        if info is not None:
            emit(Event(counters["t"], "rig", info))
        status, error = _close(rig, status, error)
        emit(Stop(status, error, counters["ticks"], counters["skipped"], counters["overruns"]))
