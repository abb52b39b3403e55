"""A plan run on the compiled loop: the plan's clock, pause and resume, suspenders that act at the tick.

:class:`PlanRunner` drives one :class:`~softpneu.simulate.Stepper` through a compiled plan
(:func:`softpneu.plan.compile_plan`): per-tick setpoints, the disturbance switches at their ticks,
and the plan's suspenders (:class:`~softpneu.suspenders.Watch`). Build one with
:func:`softpneu.simulate.plan_runner` (this module imports nothing of the simulator: the Stepper
is handed in, typed by the :class:`Steps` Protocol); ``simulate(..., plan=...)`` is
``plan_runner(...).run()``. A server's virtual-time
sim session can call :meth:`advance` in its own chunks (any chunking gives the same rows) and
:meth:`pause` / :meth:`resume` between them.

- **Pause** (by the user, or by a ``pause`` suspender): the Stepper runs with ``hold``: commands
  zero (valves closed, chambers venting through the exhaust), the law's integrators and observers
  frozen; the plant keeps evolving and every tick is still a row. The plan's clock stops: on
  resume the plan continues from the tick where it stopped, so a run paused for ``p`` seconds has
  ``duration + p`` seconds of samples.
- **Suspenders act at the very tick**: a block is run, the watch looks at its rows, and if
  something tripped at row ``j`` the block is run again from a snapshot up to ``j`` only (the loop
  is deterministic, so the rows are the same); the next tick is already held, or the run ends
  (``abort``). So a ceiling is overshot by at most one tick's rise.

Events (the run's, for the store): ``{"kind": "suspender", "t", "data": trip}`` for each trip,
``{"kind": "pause" | "resume", "t", "data": {"by": "user" | "suspender", ...}}`` when the run
pauses or resumes; ``t`` is the run time of the first held (or first resumed) tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .channels import EXTRA_CHANNELS
from .params import Params
from .plan import CompiledPlan, Plan
from .suspenders import INPUT_CHANNELS, Trip, Watch

__all__ = ["PlanRunner", "PlanControl", "Steps", "Block", "CHUNK"]

#: Ticks per compiled call at most (the rows do not depend on it).
CHUNK = 1000


class Steps(Protocol):
    """What a :class:`PlanRunner` drives: :class:`softpneu.simulate.Stepper` (a Protocol, so that this module
    imports nothing of the simulator, not even for its annotations)."""

    channels: tuple[str, ...]
    dt: float
    ticks: int
    status: str
    message: str
    extra: np.ndarray

    @property
    def t(self) -> float: ...

    def set_params(self, params: Params) -> None: ...

    def advance(self, n: int, *, theta_ref: np.ndarray | None = None, gamma_ref: np.ndarray | None = None,
                hold: bool = False) -> np.ndarray: ...


@dataclass
class Block:
    """Rows of an :meth:`PlanRunner.advance` (``channels`` order), their extra channels, and events."""

    rows: np.ndarray
    extra: np.ndarray
    events: list[dict[str, Any]] = field(default_factory=list)


def _snapshot(obj: Any) -> dict[str, Any]:
    return {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in vars(obj).items()}


def _restore(obj: Any, snap: dict[str, Any]) -> None:
    for k, v in snap.items():
        cur = getattr(obj, k, None)
        if isinstance(v, np.ndarray) and isinstance(cur, np.ndarray) and cur.shape == v.shape:
            cur[...] = v  # in place: views of it stay valid
        else:
            setattr(obj, k, v)


class PlanControl:
    """A plan run's own state on any loop: the user's pause and resume, the suspenders and what their trips do.

    The one place where a suspender's trip becomes an abort, a pause or a resume: :class:`PlanRunner` (the
    compiled loop) and the server's rig body (:class:`softpneu.server.bodies.RigPlanBody`, one tick at a time
    on a rig) both are one. A subclass says what its run time is (:attr:`t`: the run time of the next tick).

    Parameters
    ----------
    plan : Plan
        The plan (its steps and suspenders).
    channels : tuple of str
        The columns of the loop's rows (the watch also sees the extra and the input channels after them).
    """

    def __init__(self, plan: Plan, channels: tuple[str, ...]) -> None:
        self.plan = plan
        #: Values the caller may set between blocks for the input channels (``lateness_ms``, ...).
        self.inputs = {name: 0.0 for name in INPUT_CHANNELS}
        self.watch = (Watch(plan.suspenders, tuple(channels) + EXTRA_CHANNELS + INPUT_CHANNELS)
                      if plan.suspenders else None)
        self.plan_tick = 0
        self.status = "running"
        self.message = ""
        self.user_paused = False
        #: Consecutive ticks held so far (0 when running).
        self.held_ticks = 0
        #: The run tick at which each plan step took effect (None: not yet).
        self.step_run_ticks: list[int | None] = [None] * len(plan.steps)

    @property
    def t(self) -> float:
        """Run time of the next tick (pauses included)."""
        raise NotImplementedError

    @property
    def paused(self) -> bool:
        return self.user_paused or (self.watch is not None and self.watch.paused)

    @property
    def done(self) -> bool:
        return self.status != "running"

    def pause(self) -> dict[str, Any] | None:
        """Pause from the next tick on; the ``pause`` event, or None if it already was paused or is over."""
        if self.done or self.user_paused:
            return None
        was = self.paused
        self.user_paused = True
        return None if was else dict(kind="pause", t=self.t, data=dict(by="user"))

    def resume(self) -> dict[str, Any] | None:
        """Lift a user's pause; the ``resume`` event (None if not paused by the user, or a suspender still holds)."""
        if self.done or not self.user_paused:
            return None
        self.user_paused = False
        if self.paused:
            return None
        self.held_ticks = 0
        return dict(kind="resume", t=self.t, data=dict(by="user"))

    def on_trips(self, trips: list[Trip], paused_before: bool) -> list[dict[str, Any]]:
        """What the watch's trips and clears do: a ``suspender`` event for each trip, then an ``abort``
        (the run ends: :attr:`status` ``aborted``) or a ``pause`` / ``resume`` event where the run's pause
        changed; ``paused_before``: whether the ticks the trips fell in were held."""
        out = []
        for trip in trips:
            if trip.kind != "trip":
                continue
            s = self.plan.suspenders[trip.suspender]
            out.append(dict(kind="suspender", t=trip.t, data=trip.as_event(s)))
            if trip.action == "abort":
                self.status = "aborted"
                self.message = (f"suspenders[{trip.suspender}] ({s.describe()}) tripped at t = {trip.t:.4g} s with "
                                f"{trip.channel} = {trip.value:.6g}")
                return out
        now = self.paused
        if now != paused_before:
            why = next(tr for tr in trips if tr.kind == ("trip" if now else "clear"))
            data = dict(by="suspender", suspender=why.suspender, channel=why.channel, value=why.value)
            out.append(dict(kind="pause" if now else "resume", t=self.t, data=data))
            if not now:
                self.held_ticks = 0
        return out


class PlanRunner(PlanControl):
    """One plan run on one Stepper (build it with :func:`softpneu.simulate.plan_runner`).

    Parameters
    ----------
    stepper : Steps
        At tick 0, with the plan's first parameters (``compiled.switches[0]``): a
        :class:`softpneu.simulate.Stepper`.
    compiled : CompiledPlan
        The plan compiled for the stepper's model, plant and rate.
    """

    def __init__(self, stepper: Steps, compiled: CompiledPlan) -> None:
        super().__init__(compiled.plan, stepper.channels)
        self.stepper = stepper
        self.compiled = compiled
        self.channels = stepper.channels
        self._switch = dict(compiled.switches)
        self._next_switch = sorted(self._switch)

    # -- state -------------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Run time of the next tick (pauses included)."""
        return self.stepper.t

    @property
    def plan_t(self) -> float:
        """Plan time of the next tick (pauses excluded)."""
        return self.plan_tick / self.compiled.rate

    def step_times(self) -> list[float | None]:
        """The run time at which each plan step took effect (for per-step metrics and alignment)."""
        dt = self.stepper.dt
        return [None if k is None else k * dt for k in self.step_run_ticks]

    # -- running -----------------------------------------------------------------------------------
    def _mark_steps(self, k0: int, n: int, run0: int) -> None:
        """The plan ran its ticks ``k0 .. k0 + n - 1`` from run tick ``run0``: note the steps that began there."""
        for i, k in enumerate(self.compiled.step_ticks):
            if k0 <= k < k0 + n and self.step_run_ticks[i] is None:
                self.step_run_ticks[i] = run0 + k - k0

    def _watched(self, rows: np.ndarray) -> np.ndarray:
        """The columns the watch sees: the rows, the Stepper's extra channels, the inputs."""
        inputs = np.broadcast_to(np.array([self.inputs[n] for n in INPUT_CHANNELS], dtype=float),
                                 (rows.shape[0], len(INPUT_CHANNELS)))
        return np.concatenate([rows, self.stepper.extra, inputs], axis=1)

    def advance(self, n: int) -> Block:
        """Run up to ``n`` ticks (fewer when the run ends); their rows and the events in them."""
        st, cp = self.stepper, self.compiled
        rows: list[np.ndarray] = []
        extra: list[np.ndarray] = []
        events: list[dict[str, Any]] = []
        left = int(n)
        while left > 0 and not self.done:
            k = self.plan_tick
            if k >= cp.nticks:
                self.status = "completed"
                break
            paused = self.paused
            if paused:
                m = min(left, CHUNK)
                last = max(k - 1, 0)
                thr, gar = np.full(m, cp.theta_ref[last]), np.full(m, cp.gamma_ref[last])
            else:
                if k in self._switch and k:
                    st.set_params(self._switch[k])
                nxt = next((s for s in self._next_switch if s > k), cp.nticks)
                m = min(left, nxt - k, CHUNK)
                thr, gar = cp.theta_ref[k:k + m], cp.gamma_ref[k:k + m]
            snap = _snapshot(st) if self.watch is not None else None
            run0 = st.ticks
            r = st.advance(m, theta_ref=thr, gamma_ref=gar, hold=paused)
            trips: list[Trip] = []
            if self.watch is not None and r.shape[0]:
                wstate = self.watch.snapshot()
                trips = self.watch.feed(self._watched(r))
                if trips:
                    cut = trips[0].tick - wstate[0] + 1  # the rows up to and including the tripping tick
                    if cut < r.shape[0]:
                        assert snap is not None
                        _restore(st, snap)
                        self.watch.restore(wstate)
                        r = st.advance(cut, theta_ref=thr[:cut], gamma_ref=gar[:cut], hold=paused)
                        trips = self.watch.feed(self._watched(r))
            got = r.shape[0]
            rows.append(r)
            extra.append(st.extra)
            left -= got
            if paused:
                self.held_ticks += got
            else:
                self._mark_steps(k, got, run0)
                self.plan_tick += got
            if st.status == "failed":
                self.status, self.message = "failed", st.message
                break
            if trips:
                events += self.on_trips(trips, paused)
        if not self.done and self.plan_tick >= cp.nticks:
            self.status = "completed"
        width = len(self.channels)
        return Block(rows=np.concatenate(rows) if rows else np.zeros((0, width)),
                     extra=np.concatenate(extra) if extra else np.zeros((0, st.extra.shape[1])), events=events)

    def run(self, max_pause: float | None = None) -> Block:
        """Advance to the end of the plan (no user: virtual time).

        Parameters
        ----------
        max_pause : float, optional
            A suspender's pause that has not cleared after this many seconds ends the run as
            ``aborted`` (nobody is there to decide); default the plan's duration.

        Returns
        -------
        Block
            Every row and event of the run.
        """
        limit = self.plan.duration if max_pause is None else float(max_pause)
        if not (math.isfinite(limit) and limit >= 0):
            raise ValueError(f"max_pause must be a non-negative number of seconds, got {max_pause!r}")
        limit_ticks = int(round(limit * self.compiled.rate))
        blocks = []
        while not self.done:
            n = CHUNK
            if self.paused:  # no further than one tick past the limit
                n = max(1, min(CHUNK, limit_ticks + 1 - self.held_ticks))
            blocks.append(self.advance(n))
            if self.paused and self.held_ticks > limit_ticks:
                held = self.watch.holding() if self.watch is not None else []
                self.status = "aborted"
                self.message = (f"paused by suspenders{held} and not clear after {limit:g} s: the run ends "
                                "(simulate has nobody to resume it)")
        rows = [b.rows for b in blocks]
        return Block(rows=np.concatenate(rows) if rows else np.zeros((0, len(self.channels))),
                     extra=np.concatenate([b.extra for b in blocks]) if blocks else np.zeros((0, len(EXTRA_CHANNELS))),
                     events=[e for b in blocks for e in b.events])
