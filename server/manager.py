"""Every session of the server: admission, start, look-up, stop, stop all.

**Admission.** At most ``max_realtime`` real-time sessions run at once (default: the number of
cores: each real-time loop wants a core of its own); beyond it a start is refused with a 409
that names the cap and the running sessions. Scripted (not real-time) sessions are not capped
by it: they run on virtual time in a thread, in chunks that release the interpreter between
them, so they slow down under load but cannot make a real-time session late by more than a
chunk; ``max_active`` bounds all sessions together.

A rig kind's ``prepare`` (which may start the device emulator) runs only after admission, and a
start that fails after it calls the kind's ``release``: a refused start leaves no child process.
"""

from __future__ import annotations

import threading
import time

from .config import ServerConfig
from .errors import Conflict
from .provenance import provenance
from .session import Session
from .spec import SessionSpec
from .store import Store

__all__ = ["SessionManager"]


class SessionManager:
    """The sessions of one server process."""

    def __init__(self, store: Store, config: ServerConfig | None = None, max_active: int = 32,
                 keep: int = 200) -> None:
        self.store = store
        self.config = config or ServerConfig()
        self.max_active = max_active
        self.keep = keep
        self._sessions: dict[int, Session] = {}
        self._admitting = 0  # real-time starts between admission and their session object
        self._lock = threading.Lock()

    @property
    def max_realtime(self) -> int:
        return self.config.max_realtime

    def _loop_for(self, spec: SessionSpec) -> str:
        if not spec.realtime:
            return "thread"
        return "process" if spec.kind.own_process else self.config.loop

    def _admit(self, spec: SessionSpec) -> None:
        active = [s for s in self._sessions.values() if s.active]
        if len(active) + self._admitting >= self.max_active:
            raise Conflict(("body",), f"{len(active)} sessions are running, the most this server runs at once")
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

        ``row``: further columns of the run (``experiment_id``, ``trial``)."""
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
            session = Session(sid, spec, self.store, loop=self._loop_for(spec), rt_priority=self.config.rt_priority)
            with self._lock:
                self._sessions[sid] = session
                self._prune()
        finally:
            with self._lock:
                self._admitting -= 1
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
