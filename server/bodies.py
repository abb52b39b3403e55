"""What one chunk of a session's ticks is: the plan run on the sim rig's compiled loop, or on any rig.

Every session runs a plan (:mod:`softpneu.plan`): the one it was given, or a one-step plan of its
setpoint and duration. Both bodies offer the same interface to :func:`softpneu.server.loop.drive`:
``run(n) -> (rows, events)``, ``pause()`` / ``resume()`` (an event or None), ``set_setpoint(sp)``,
and ``done``, ``status``, ``message``, ``paused``, ``inputs`` (the suspenders' input channels the
loop sets: ``lateness_ms``, ``tracker_age_ms``).

- :class:`SimPlanBody`: the sim rig with ideal sensors: :class:`softpneu.plan_runner.PlanRunner`
  (built by :func:`softpneu.simulate.plan_runner`) on the simulator's own
  :class:`~softpneu.simulate.Stepper` (the samples of ``softpneu simulate``).
- :class:`RigPlanBody`: any rig, :class:`~softpneu.simulate.ClosedLoop` one tick at a time; the
  plan's per-tick setpoints, pause (``hold``: zero command, law frozen, the plan's clock stopped)
  and the suspenders (:class:`softpneu.suspenders.Watch`) evaluated at every tick; what a trip does
  is :class:`softpneu.plan_runner.PlanControl`'s, as in the compiled loop. A disturbance
  step on a hardware rig cannot change the physics: it is logged (``disturbance`` event,
  ``applied: false``) for the experimenter, who hangs the mass; the sim rig applies it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from softpneu import layout as L
from softpneu.controllers import Controller
from softpneu.hardware.rig import Rig
from softpneu.plan import compile_plan
from softpneu.plan_runner import PlanControl
from softpneu.simulate import ClosedLoop, plan_runner
from softpneu.suspenders import INPUT_CHANNELS

from .documents import Event
from .spec import SessionSpec

__all__ = ["SimPlanBody", "RigPlanBody"]


def _event(d: dict[str, Any]) -> Event:
    return Event(d.get("t"), d["kind"], d.get("data"))


def _step_events(plan: Any, before: list, after: list, dt: float) -> list[Event]:
    """A ``step`` event for each plan step that took effect between two looks at the run ticks."""
    out = []
    for i, (a, b) in enumerate(zip(before, after, strict=True)):
        if a is None and b is not None:
            step = plan.steps[i]
            out.append(Event(b * dt, "step", dict(step=i, at=step.at, kind=step.kind)))
    return out


class SimPlanBody:
    """The plan on the simulator's compiled loop (sim rig, ideal sensors)."""

    def __init__(self, spec: SessionSpec) -> None:
        assert spec.plan is not None
        # a scratch run first: the kernel is compiled or loaded from numba's cache before the clock starts
        scratch = Controller(spec.controller.name, spec.plant, spec.controller.gains)
        plan_runner(spec.params, scratch, spec.plan, plant=spec.plant, rate=spec.rate, check=False).advance(1)
        self.runner = plan_runner(spec.params, spec.controller, spec.plan, plant=spec.plant, rate=spec.rate,
                                       check=False)
        self.plan = spec.plan
        self.log_steps = spec.plan_given  # a session's own one-step plan logs no steps
        self.inputs = self.runner.inputs
        self.dt = 1.0 / spec.rate

    @property
    def done(self) -> bool:
        return self.runner.done

    @property
    def status(self) -> str:
        return self.runner.status

    @property
    def message(self) -> str:
        return self.runner.message

    @property
    def paused(self) -> bool:
        return self.runner.paused

    def pause(self) -> Event | None:
        e = self.runner.pause()
        return None if e is None else _event(e)

    def resume(self) -> Event | None:
        e = self.runner.resume()
        return None if e is None else _event(e)

    def set_setpoint(self, sp: tuple[float, float]) -> None:
        """From the next tick of the plan on, hold ``sp`` (a session without a plan of its own)."""
        cp, k = self.runner.compiled, self.runner.plan_tick
        cp.theta_ref[k:] = sp[0]
        cp.gamma_ref[k:] = sp[1]

    def run(self, n: int) -> tuple[np.ndarray, list[Event]]:
        before = list(self.runner.step_run_ticks)
        block = self.runner.advance(n)
        events = _step_events(self.plan, before, list(self.runner.step_run_ticks), self.dt) if self.log_steps else []
        return block.rows, events + [_event(e) for e in block.events]


class RigPlanBody(PlanControl):
    """The plan on any rig, one ``ClosedLoop`` tick at a time (its pause and suspenders: :class:`PlanControl`)."""

    def __init__(self, spec: SessionSpec, rig: Rig) -> None:
        assert spec.plan is not None
        super().__init__(spec.plan, spec.channels)
        self.rig = rig
        self.log_steps = spec.plan_given
        self.cp = compile_plan(spec.plan, spec.params, spec.spatial, spec.rate, check=False)
        self.loop = ClosedLoop(spec.controller, rig, spec.params.to_array(spec.spatial),
                               (float(self.cp.theta_ref[0]), float(self.cp.gamma_ref[0])), spec.rate)
        self.dt = 1.0 / spec.rate
        self.ncol = len(spec.channels)
        self.switch = dict(self.cp.switches)
        self.base = spec.params

    @property
    def t(self) -> float:
        return self.loop.ticks * self.dt

    def pause(self) -> Event | None:  # type: ignore[override]
        e = super().pause()
        return None if e is None else _event(e)

    def resume(self) -> Event | None:  # type: ignore[override]
        e = super().resume()
        return None if e is None else _event(e)

    def set_setpoint(self, sp: tuple[float, float]) -> None:
        self.cp.theta_ref[self.plan_tick:] = sp[0]
        self.cp.gamma_ref[self.plan_tick:] = sp[1]

    def hold(self, dt: float, n: int) -> None:
        """Ticks skipped by an overrun: physical time passed (a simulated rig integrates it), the plan's too."""
        self.rig.hold(dt, n)
        self.loop.ticks += n
        if not self.paused:
            self.plan_tick = min(self.plan_tick + n, self.cp.nticks)

    def _disturbance(self, k: int) -> Event:
        p = self.switch[k]
        changed = {name: getattr(p, name) for name in ("f0", "tip_mass", "self_weight", "g", "sigma_amp",
                                                        "sigma_freq") if getattr(p, name) != getattr(self.base, name)}
        applied = hasattr(self.rig, "set_params")
        if applied:
            self.rig.set_params(p)
        return Event(self.t, "disturbance", dict(params=changed, applied=applied))

    def run(self, n: int) -> tuple[np.ndarray, list[Event]]:
        out = np.empty((n, self.ncol))
        events: list[Event] = []
        loop, cp = self.loop, self.cp
        done = 0
        while done < n and not self.done:
            k = self.plan_tick
            if k >= cp.nticks:
                self.status = "completed"
                break
            paused = self.paused
            if not paused:
                if k and k in self.switch:
                    events.append(self._disturbance(k))
                loop.setpoint[0], loop.setpoint[1] = cp.theta_ref[k], cp.gamma_ref[k]
                for i, sk in enumerate(cp.step_ticks):
                    if sk == k and self.step_run_ticks[i] is None:
                        self.step_run_ticks[i] = loop.ticks
                        if self.log_steps:
                            events.append(Event(self.t, "step", dict(step=i, at=self.plan.steps[i].at,
                                                                     kind=self.plan.steps[i].kind)))
            age = getattr(self.rig, "tracker_age_ms", None)
            if age is not None:
                self.inputs["tracker_age_ms"] = float(age)
            row = loop.tick(hold=paused)
            out[done] = row
            done += 1
            if paused:
                self.held_ticks += 1
            else:
                self.plan_tick += 1
            if self.watch is not None:
                y, u = loop.y, row[7:9]
                extra = [y[L.Y_THETA_DOT], y[L.Y_GAMMA_DOT], u[0], u[1]]
                watched = np.concatenate([row, extra, [self.inputs[c] for c in INPUT_CHANNELS]])[None, :]
                trips = self.watch.feed(watched)
                if trips:
                    events += [_event(e) for e in self.on_trips(trips, paused)]
            if not np.isfinite(row).all():
                break
        if not self.done and self.plan_tick >= cp.nticks:
            self.status = "completed"
        return out[:done], events
