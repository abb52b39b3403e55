"""Every session of the server: admission, start, look-up, stop, stop all.

**Admission.** At most ``max_realtime`` real-time sessions run at once (default: the number of
cores: each real-time loop wants a core of its own); beyond it a start is refused with a 409
that names the cap and the running sessions. Scripted (not real-time) sessions are not capped
by it: they run on virtual time in a thread, in chunks that release the interpreter between
them, so they slow down under load but cannot make a real-time session late by more than a
chunk; ``max_active`` bounds all sessions together.

**The queue.** At most ``max_scripted`` scripted sessions run at once (default: the number of
cores; more would only share them). A scripted start beyond it, or beyond ``max_active``, waits in
a FIFO queue of at most ``queue_size`` sessions (:class:`~softpneu.server.config.ServerConfig`): it
has its id and run (status ``queued``) at once, ``GET /api/sessions`` lists it, and it starts when
a scripted session ends. Only a start that finds the queue full gets a 409, whose message counts
the running, admitting and queued sessions and names the caps. A real-time session is never
queued (a rig does not wait behind another session unless the user asks): it is admitted or
refused as before.

A rig kind's ``prepare`` (which may start the device emulator) runs only after admission, and a
start that fails after it calls the kind's ``release``: a refused start leaves no child process.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque

from .config import LabConfig
from .errors import Conflict
from .provenance import provenance
from .session import Session
from .spec import SessionSpec
from .store import Store

__all__ = ["SessionManager"]

log = logging.getLogger("softpneu.sessions")


class SessionManager:
    """The sessions of one server process."""

    def __init__(self, store: Store, config: LabConfig | None = None, max_active: int = 32,
                 keep: int = 200) -> None:
        self.store = store
        self.config = config or LabConfig()
        self.max_active = max_active
        self.keep = keep
        self._sessions: dict[int, Session] = {}
        self._admitting = 0  # real-time starts between admission and their session object
        self._admitting_scripted = 0  # scripted starts between admission (or the queue) and their loop
        self._queue: deque[Session] = deque()
        self._lock = threading.Lock()

    @property
    def max_realtime(self) -> int:
        return self.config.max_realtime

    @property
    def max_scripted(self) -> int:
        return self.config.max_scripted

    @property
    def queue_size(self) -> int:
        return self.config.queue_size

    def queued(self) -> list[int]:
        """The ids of the queued sessions, first to start first."""
        with self._lock:
            return [s.id for s in self._queue]

    def _running(self) -> list[Session]:
        return [s for s in self._sessions.values() if s.active and not s.queued]

    def _scripted_room(self) -> bool:
        """May one more scripted session start now (lock held)?"""
        running = self._running()
        scripted = sum(1 for s in running if not s.spec.realtime) + self._admitting_scripted
        return (scripted < self.max_scripted
                and len(running) + self._admitting + self._admitting_scripted < self.max_active)

    def _loop_for(self, spec: SessionSpec) -> str:
        if not spec.realtime:
            return "thread"
        return "process" if spec.kind.own_process else self.config.loop

    def _admit_scripted(self) -> bool:
        """Admit a scripted start (True: it starts now) or queue it (False); 409 when the queue is full."""
        if not self._queue and self._scripted_room():
            self._admitting_scripted += 1
            return True
        if len(self._queue) >= self.queue_size:
            running = self._running()
            scripted = sum(1 for s in running if not s.spec.realtime)
            raise Conflict(("body",), f"the queue of scripted sessions is full: {len(running)} sessions are running "
                                      f"({scripted} scripted, at most {self.max_scripted} at once: max_scripted), "
                                      f"{self._admitting + self._admitting_scripted} being admitted and "
                                      f"{len(self._queue)} queued (queue_size {self.queue_size}). Start it when "
                                      f"one has ended")
        return False

    def _admit(self, spec: SessionSpec) -> None:
        active = self._running()
        if len(active) + self._admitting + self._admitting_scripted >= self.max_active:
            raise Conflict(("body",), f"{len(active)} sessions are running and "
                                      f"{self._admitting + self._admitting_scripted} being admitted: at most "
                                      f"{self.max_active} run at once")
        if spec.realtime:
            rt = [s for s in active if s.spec.realtime]
            if len(rt) + self._admitting >= self.max_realtime:
                ids = ", ".join(str(s.id) for s in sorted(rt, key=lambda s: s.id)) or "none yet"
                raise Conflict(("body", "realtime"),
                               f"the server runs at most {self.max_realtime} real-time sessions at once "
                               f"(max_realtime, default: the number of cores); running: {ids}. Stop one, or "
                               f"start this one with realtime: false")
        self._admitting += 1

    def start(self, spec: SessionSpec, **row: object) -> Session:
        """Admit, prepare the rig, create the run and start its loop (FieldError/Conflict if refused).

        A scripted start beyond the running cap is queued instead: its run is created (status
        ``queued``) and the session returned with status ``queued``; it starts when there is room.
        ``row``: further columns of the run (``experiment_id``, ``trial``)."""
        if not spec.realtime:
            return self._start_scripted(spec, row)
        with self._lock:
            self._admit(spec)
        try:
            if spec.kind.prepare is not None:
                spec.rig_options = spec.kind.prepare(spec)
            try:
                prov = provenance(law=(spec.controller.name, spec.plant))  # the law's file and sha256, or package
                sid = self.store.create_run(status="running", provenance=prov, **spec.run_row(), **row)
            except BaseException:
                if spec.kind.release is not None:
                    spec.kind.release(spec)
                raise
            session = self._register(sid, spec)
        finally:
            with self._lock:
                self._admitting -= 1
        session.start()
        return session

    def _start_scripted(self, spec: SessionSpec, row: dict[str, object]) -> Session:
        with self._lock:
            now = self._admit_scripted()
        try:
            sid = self.store.create_run(status="running" if now else "queued", provenance=provenance(),
                                        **spec.run_row(), **row)
        except BaseException:
            if now:
                with self._lock:
                    self._admitting_scripted -= 1
            raise
        session = self._register(sid, spec, queued=not now)
        if now:
            self._launch(session)
        else:
            self._drain()  # room may have come while the run was created
        return session

    def _register(self, sid: int, spec: SessionSpec, queued: bool = False) -> Session:
        """The session of run ``sid``, in this manager's table (and at the queue's end when ``queued``)."""
        session = Session(sid, spec, self.store, loop=self._loop_for(spec), rt_priority=self.config.rt_priority)
        session.on_end = self._ended
        with self._lock:
            self._sessions[sid] = session
            self._prune()
            if queued:
                session.queued, session.status = True, "queued"
                self._queue.append(session)
        return session

    def _launch(self, session: Session) -> None:
        """Start an admitted scripted session (its admission counted in ``_admitting_scripted``)."""
        spec = session.spec
        try:
            if spec.kind.prepare is not None:
                spec.rig_options = spec.kind.prepare(spec)
        except Exception as exc:  # noqa: BLE001 - a queued start that cannot start ends failed
            log.warning("session %s could not start: %s", session.id, exc)
            with self._lock:
                self._admitting_scripted -= 1
            session._fail(f"{type(exc).__name__}: {exc}")
            return
        with self._lock:
            self._admitting_scripted -= 1
            session.start()

    def _ended(self, session: Session) -> None:
        with self._lock:
            try:
                self._queue.remove(session)
            except ValueError:
                pass
        self._drain()

    def _drain(self) -> None:
        """Start queued sessions, first in first, while there is room."""
        while True:
            with self._lock:
                if not self._queue or not self._scripted_room():
                    return
                session = self._queue.popleft()
                with session._lock:
                    if session.done or not session.queued:
                        continue
                    session.queued, session.status = False, "starting"
                self._admitting_scripted += 1
            self.store.update_run(session.id, wait=False, status="running")
            self._launch(session)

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
