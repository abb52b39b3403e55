"""A session: one closed loop on one rig, stored as a run; the subscribers of its documents.

The loop (:func:`softpneu.server.loop.run_session`) runs in a thread of the server or in its own process
(:mod:`softpneu.server.loopproc`); either way the session receives the same run documents
(:meth:`Session.receive`) and hands each to its subscribers, in order:

- :class:`Live`: the newest sample (the websocket stream and the 3D view read it), the current
  setpoint, the lateness of the ticks;
- :class:`Keeper`: the samples, for the end-of-run metrics;
- :class:`Recorder`: the store (samples in batches, events, the run's start and end).

The session ends ``completed`` (duration reached), ``stopped`` (stop, stop-all, server
shutdown), ``aborted`` (the rig reported a fault) or ``failed`` (any other error, or a
non-finite measurement or command). Every exception stays inside the session.
"""

from __future__ import annotations

import logging
import os
import select
import struct
import threading
import time
import traceback
from typing import Any

import numpy as np

from .documents import Document, Event, FrameReader, Rows, Start, Stop
from .errors import Conflict
from .loop import run_session
from .loopproc import CMD_PAUSE, CMD_RESUME, CMD_SETPOINT, CMD_STOP, send_command, spawn
from .spec import SessionSpec, finite_setpoint
from .store import Store, now_iso

__all__ = ["Session", "Live", "Keeper", "Recorder", "LATENESS_WINDOW", "KEEP_ROWS"]

log = logging.getLogger("softpneu.sessions")

LATENESS_WINDOW = 65_536
#: A session keeps up to this many sample rows in memory for its end metrics (more: read back).
KEEP_ROWS = 300_000
#: The channels the end metrics read (softpneu.metrics.step_metrics and plan_step_metrics).
METRIC_CHANNELS = ("t", "theta", "gamma", "theta_ref", "gamma_ref", "u1", "u2", "P1", "P2")


def lateness_summary(values: np.ndarray) -> dict[str, float] | None:
    """Lateness behind the wall clock (ms): p50, p99, p999, max, n; None when nothing was measured."""
    if values.size == 0:
        return None
    a = values * 1e3
    p50, p99, p999 = np.percentile(a, [50, 99, 99.9])
    return dict(p50=float(p50), p99=float(p99), p999=float(p999), max=float(a.max()), n=int(a.size))


class Live:
    """The newest sample, the current setpoint and the ticks' lateness (a ring of the last ones)."""

    def __init__(self, spec: SessionSpec) -> None:
        self.latest: tuple[int, np.ndarray | None] = (0, None)
        self.setpoint = tuple(spec.setpoint)
        self.paused = False
        self.step: int | None = None  # the plan step in force
        self.step_times: list[float | None] = [None] * (len(spec.plan.steps) if spec.plan is not None else 0)
        self._late: np.ndarray | None = np.zeros(LATENESS_WINDOW)
        self._nlate = 0
        self._final_lateness: dict[str, float] | None = None

    def __call__(self, doc: Document) -> None:
        if isinstance(doc, Rows):
            if doc.rows.shape[0]:
                self.latest = (self.latest[0] + doc.rows.shape[0], doc.rows[-1])
            late = doc.late[np.isfinite(doc.late)]
            if late.size and self._late is not None:
                idx = (self._nlate + np.arange(late.size)) % LATENESS_WINDOW
                self._late[idx] = late
                self._nlate += late.size
        elif isinstance(doc, Event):
            if doc.kind == "setpoint":
                self.setpoint = (doc.data["theta"], doc.data["gamma"])
            elif doc.kind in ("pause", "resume"):
                self.paused = doc.kind == "pause"
            elif doc.kind == "step":
                self.step = doc.data["step"]
                self.step_times[doc.data["step"]] = doc.t

    def lateness(self) -> dict[str, float] | None:
        if self._late is None:
            return self._final_lateness
        return lateness_summary(self._late[:min(self._nlate, LATENESS_WINDOW)])

    def freeze(self) -> None:
        """The run has ended: keep the lateness summary, drop the ring (half a megabyte)."""
        self._final_lateness = self.lateness()
        self._late = None


class Keeper:
    """Every sample of the run in memory while it runs (up to KEEP_ROWS), for the end metrics; released
    when they are computed (:meth:`release`): a finished session holds no samples, the store has them."""

    def __init__(self) -> None:
        self.chunks: list[np.ndarray] | None = []
        self.n = 0

    def __call__(self, doc: Document) -> None:
        if isinstance(doc, Rows) and self.chunks is not None:
            self.n += doc.rows.shape[0]
            if self.n <= KEEP_ROWS:
                self.chunks.append(doc.rows)
            else:
                self.chunks = None

    def release(self) -> None:
        self.chunks = None

    def samples(self, ncol: int, columns: list[int] | None = None) -> np.ndarray | None:
        """The rows (non-finite as NaN), or None when there were too many to keep or they were released.

        ``columns``: only these columns, in this order (the end metrics read 9 of a run's 20 or so)."""
        if self.chunks is None:
            return None
        if not self.chunks:
            return np.zeros((0, ncol if columns is None else len(columns)))
        # one copy into the result, the columns picked on the way (np.take into a slice of it)
        width = self.chunks[0].shape[1] if columns is None else len(columns)
        data = np.empty((sum(c.shape[0] for c in self.chunks), width))
        at = 0
        for c in self.chunks:
            rows = data[at:at + c.shape[0]]
            if columns is None:
                rows[...] = c
            else:
                np.take(c, columns, axis=1, out=rows)
            at += c.shape[0]
        if not np.isfinite(data.sum()):  # a sum is finite only if every value is
            data[~np.isfinite(data)] = np.nan
        return data


class Recorder:
    """The store's subscriber: the run's start, its samples in batches, its events, its end."""

    def __init__(self, session: Session, chunk_seconds: float) -> None:
        self.s = session
        self.store = session.store
        self.chunk_seconds = chunk_seconds
        self.buf: list[np.ndarray] = []
        self.nbuf = 0
        self.last_push = time.perf_counter()

    def __call__(self, doc: Document) -> None:
        s = self.s
        if isinstance(doc, Rows):
            self.buf.append(doc.rows)
            self.nbuf += doc.rows.shape[0]
            if self.nbuf >= 65_536 or time.perf_counter() - self.last_push >= self.chunk_seconds:
                self.push()
        elif isinstance(doc, Event):
            self.store.add_event(s.id, doc.t, doc.kind, doc.data)
        elif isinstance(doc, Start):
            self.store.update_run(s.id, wait=False, started=s.started, rig_info=doc.rig_info)
        elif isinstance(doc, Stop):
            self.push()
            self.store.add_event(s.id, s.t_latest(), "end", dict(status=doc.status))
            self.store.finish_run(s.id, doc.status, doc.error, metrics=s.metrics, step_metrics=s.step_metrics,
                                  ticks=doc.ticks, skipped=doc.skipped, overruns=doc.overruns, ended=s.ended,
                                  timing=s.timing())

    def push(self) -> None:
        if self.buf:
            chunk = self.buf[0] if len(self.buf) == 1 else np.vstack(self.buf)
            self.buf, self.nbuf = [], 0
            # the loop's rows are fresh arrays that no subscriber writes to: queued without a copy
            self.store.add_samples(self.s.id, self.s.channels, chunk, copy=False)
        self.last_push = time.perf_counter()


class _ThreadControl:
    """The loop's commands when it runs in a thread of the server: straight from the session."""

    def __init__(self, session: Session) -> None:
        self.s = session

    def stop_reason(self) -> str | None:
        return self.s._stop_reason

    def take_setpoint(self) -> tuple[float, float] | None:
        s = self.s
        if s._pending_sp is None:
            return None
        with s._lock:
            sp, s._pending_sp = s._pending_sp, None
        return sp

    def take_commands(self) -> list[str]:
        s = self.s
        if not s._commands:
            return []
        with s._lock:
            out, s._commands = s._commands, []
        return out

    def wait(self, timeout: float) -> bool:
        woken = self.s._wake.wait(timeout)
        if woken:
            self.s._wake.clear()
        return woken


class Session:
    """One closed loop on one rig, stored as a run. Its id is its run id in the store.

    ``loop="thread"``: the loop runs in a thread of this process. ``loop="process"``: in its own
    Python process (:mod:`softpneu.server.loopproc`); a thread here receives its documents.
    """

    def __init__(self, sid: int, spec: SessionSpec, store: Store, loop: str = "thread",
                 rt_priority: int | None = None, chunk_seconds: float = 0.1) -> None:
        self.id = sid
        self.spec = spec
        self.store = store
        self.channels = spec.channels
        self.loop = loop
        self.rt_priority = rt_priority
        self.status = "starting"
        #: Waiting in the manager's queue (a scripted start beyond the running cap): not started yet.
        self.queued = False
        #: Called (with the session) once it has ended: the manager starts the next queued session.
        self.on_end: Any = None
        self.error: str | None = None
        self.metrics: dict[str, Any] | None = None
        #: Per plan step (runs with a plan of their own): settling, overshoot, steady error after a
        #: setpoint step; peak deviation and recovery after a disturbance step.
        self.step_metrics: list[dict[str, Any]] | None = None
        self.created = now_iso()
        self.started: str | None = None
        self.ended: str | None = None
        self.t0_wall: float | None = None
        self.scheduling = "normal"
        self.pid: int | None = None
        self.venting: dict[str, Any] | None = None  # a hardware rig's wait for its chambers (rigs.venting_wait)
        self.ticks = self.skipped = self.overruns = 0
        self.live = Live(spec)
        self.keeper = Keeper()
        self.recorder = Recorder(self, chunk_seconds)
        self._lock = threading.Lock()
        self._pending_sp: tuple[float, float] | None = None
        self._commands: list[str] = []
        self._stop_reason: str | None = None
        self._done = threading.Event()
        self._when_done: list[Any] = []
        self._wake = threading.Event()
        self._cmd: int | None = None
        self._thread = threading.Thread(target=self._run_process if loop == "process" else self._run_thread,
                                        name=f"softpneu-session-{sid}", daemon=True)

    # -- the documents ----------------------------------------------------------------------------
    def receive(self, doc: Document) -> None:
        """One document of the run, handed to the subscribers (live, keeper, store) in order."""
        if isinstance(doc, Start):
            self.t0_wall, self.scheduling = doc.t0_wall, doc.scheduling
            self.started = now_iso()
            self.status = "running"
        elif isinstance(doc, Rows):
            self.ticks += doc.rows.shape[0]
        elif isinstance(doc, Stop):
            self.skipped, self.overruns = doc.skipped, doc.overruns
            self.metrics = self._metrics(doc)
            self.ended = now_iso()
        self.live(doc)
        self.keeper(doc)
        try:
            self.recorder(doc)
        finally:
            if isinstance(doc, Stop):
                self.error, self.status = doc.error, doc.status
                self._release()
                self._done.set()
                self._call_when_done()
                self._ended()

    def _release(self) -> None:
        """A finished session keeps what its status needs; its samples are in the store."""
        self.keeper.release()
        self.live.freeze()
        self.recorder.buf = []

    def _ended(self) -> None:
        if self.on_end is not None:
            try:
                self.on_end(self)
            except Exception:  # noqa: BLE001 - the next start's failure is its own
                log.exception("session %s: starting the next queued session failed", self.id)

    def end_queued(self, reason: str) -> bool:
        """End a session still in the queue without running it (status ``stopped``); False if it has left it."""
        with self._lock:
            if not self.queued or self.done:
                return False
            self.queued = False
            self._stop_reason = reason
            self.status, self.error = "stopped", f"stopped while queued ({reason})"
            self.ended = now_iso()
        try:
            self.store.add_event(self.id, None, "stop", dict(reason=reason))
            self.store.add_event(self.id, None, "end", dict(status="stopped"))
            self.store.finish_run(self.id, "stopped", self.error, ended=self.ended)
        finally:
            self._release()
            self._done.set()
            self._call_when_done()
            self._ended()
        return True

    def _metrics(self, stop: Stop) -> dict[str, Any] | None:
        from softpneu.metrics import step_metrics
        from softpneu.simulate import SimResult

        try:
            # the channels the metrics read (step_metrics, plan_step_metrics), not the run's every one
            cols = [c for c in METRIC_CHANNELS if c in self.channels]
            data = self.keeper.samples(len(self.channels), [self.channels.index(c) for c in cols])
            if data is None:
                self.recorder.push()
                self.store.barrier()
                data = self.store.samples(self.id, cols)
            if data.shape[0] == 0:
                return None
            spec = self.spec
            res = SimResult(channels=tuple(cols), data=data, extra=np.empty((data.shape[0], 0)),
                            status="completed" if stop.status in ("completed", "stopped") else "failed",
                            message=stop.error or "", controller=spec.controller.name, plant=spec.plant,
                            gains=dict(spec.controller.gains), params=spec.params, rate=spec.rate,
                            integrator="ros2", meta={})
            if spec.plan_given and spec.plan is not None:
                from softpneu.metrics import plan_step_metrics

                self.step_metrics = plan_step_metrics(res, spec.plan, times=self.live.step_times)
            return dict(step_metrics(res))
        except Exception as exc:  # noqa: BLE001 - metrics never fail the end of a run
            log.warning("session %s: metrics failed: %s", self.id, exc)
            return {"error": f"{type(exc).__name__}: {exc}"}

    def timing(self) -> dict[str, Any]:
        """The run's real-time figures, stored with it: lateness behind the wall clock, skips, overruns."""
        return dict(lateness_ms=self.live.lateness(), skipped=self.skipped, overruns=self.overruns,
                    loop=self.loop, scheduling=self.scheduling,
                    clock="virtual" if self.spec.virtual_time else "wall")

    # -- control from other threads -----------------------------------------------------------------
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

    def when_done(self, fn: Any) -> None:
        """Call ``fn()`` once the session has ended (at once if it has), from the thread that ends it."""
        with self._lock:
            if not self.done:
                self._when_done.append(fn)
                return
        fn()

    def _call_when_done(self) -> None:
        with self._lock:
            fns, self._when_done = self._when_done, []
        for fn in fns:
            try:
                fn()
            except Exception:  # noqa: BLE001 - a waiter's failure is its own
                log.exception("session %s: a done callback failed", self.id)

    def stop(self, reason: str = "stop") -> bool:
        """Ask the loop to end (status ``stopped``); a queued session ends at once. False if it had ended."""
        if self.queued and self.end_queued(reason):
            return True
        with self._lock:
            if self.done or self._stop_reason is not None:
                return False
            self._stop_reason = reason
            send_command(self._cmd, CMD_STOP, reason.encode())
        self._wake.set()
        return True

    def set_setpoint(self, theta: Any, gamma: Any = 0.0) -> tuple[float, float]:
        """Validate and queue a new setpoint; the loop applies it at its next tick or chunk (and logs it)."""
        theta, gamma = finite_setpoint(theta, gamma, self.spec.params, self.spec.spatial)
        with self._lock:
            if self.done:
                raise Conflict(("path", "id"), f"session {self.id} has ended ({self.status})")
            self._pending_sp = (theta, gamma)
            send_command(self._cmd, CMD_SETPOINT, struct.pack("<dd", theta, gamma))
        return theta, gamma

    def pause(self) -> None:
        """Pause the run (commands zero, the law frozen, the plan's clock stopped); 409 unless running."""
        self._command("pause", CMD_PAUSE, lambda: self.status == "running" and not self.live.paused,
                      "is not running")

    def resume(self) -> None:
        """Resume a paused run (the current step re-applied, the plan goes on); 409 unless paused."""
        self._command("resume", CMD_RESUME, lambda: self.status == "running" and self.live.paused, "is not paused")

    def _command(self, name: str, kind: bytes, allowed: Any, why: str) -> None:
        with self._lock:
            if self.done or self._stop_reason is not None or not allowed():
                state = "paused" if self.live.paused and not self.done else self.status
                raise Conflict(("path", "id"), f"session {self.id} {why} (it is {state})")
            if self.loop == "thread":
                self._commands.append(name)
            send_command(self._cmd, kind)
        self._wake.set()

    @property
    def paused(self) -> bool:
        return self.live.paused

    @property
    def setpoint(self) -> tuple[float, float]:
        return self.live.setpoint

    def latest(self) -> tuple[int, np.ndarray | None]:
        """``(sequence number, newest sample row)``; the number grows by one per tick."""
        return self.live.latest

    def lateness(self) -> dict[str, float] | None:
        return self.live.lateness()

    def t_latest(self) -> float | None:
        _, row = self.live.latest
        return None if row is None else float(row[0])

    def snapshot(self) -> dict[str, Any]:
        seq, row = self.live.latest
        latest = None if row is None else dict(zip(self.channels, row.tolist(), strict=True))
        sp = self.live.setpoint
        return dict(
            id=self.id, run_id=self.id, status=self.status, error=self.error, **self.spec.describe(),
            setpoint=dict(theta=sp[0], gamma=sp[1]), t=None if row is None else float(row[0]), ticks=self.ticks,
            skipped=self.skipped, overruns=self.overruns, lateness_ms=self.lateness(), latest=latest,
            created=self.created, started=self.started, ended=self.ended, metrics=self.metrics,
            started_wall=self.t0_wall, loop=self.loop, scheduling=self.scheduling, loop_pid=self.pid,
            clock="virtual" if self.spec.virtual_time else "wall", paused=self.live.paused, step=self.live.step,
            step_metrics=self.step_metrics, venting=self.venting)

    # -- where the loop runs -------------------------------------------------------------------------
    def _run_thread(self) -> None:
        run_session(self.spec, _ThreadControl(self), self.receive, self.rt_priority)

    def _run_process(self) -> None:
        """Start the loop's process, then receive what it sends until it ends."""
        proc = None
        data_fd: int | None = None
        try:
            from .rigs import venting_wait

            waited = venting_wait(self)  # status "venting" while a chamber is above the tare tolerance
            if waited is not None:
                self.receive(Event(None, "venting", waited))
            with self._lock:
                proc, data_fd, self._cmd = spawn(self.spec, self.rt_priority)
                if self._stop_reason is not None:  # stopped while starting
                    send_command(self._cmd, CMD_STOP, self._stop_reason.encode())
            self.pid = proc.pid
            frames = FrameReader(len(self.channels))
            while not self.done:
                ready, _, _ = select.select([data_fd], [], [], 0.05)
                if ready:
                    data = os.read(data_fd, 1 << 20)
                    if not data:
                        break  # the process is gone without its end document
                    for doc in frames.feed(data):
                        self.receive(doc)
                elif self.recorder.buf and time.perf_counter() - self.recorder.last_push >= self.recorder.chunk_seconds:
                    self.recorder.push()
            if not self.done:
                try:
                    code = proc.wait(5.0)
                except Exception:  # noqa: BLE001
                    code = None
                self._fail(f"the session's loop process ended without reporting (exit code {code})")
        except Exception as exc:  # noqa: BLE001 - a session's error stays in the session
            log.warning("session %s failed:\n%s", self.id, traceback.format_exc())
            if not self.done:
                self._fail(f"{type(exc).__name__}: {exc}")
        finally:
            with self._lock:
                cmd, self._cmd = self._cmd, None
            if proc is not None:
                if proc.poll() is None and not self.done:
                    send_command(cmd, CMD_STOP, b"the session's supervisor failed")
                try:
                    proc.wait(5.0)
                except Exception:  # noqa: BLE001
                    log.error("session %s: the loop process %s does not end; killing it", self.id, proc.pid)
                    proc.kill()
                    proc.wait(5.0)
            for fd in (cmd, data_fd):
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass

    def _fail(self, message: str) -> None:
        self.receive(Event(self.t_latest(), "fault", dict(message=message)))
        self.receive(Stop("failed", message, self.ticks, self.skipped, self.overruns))
