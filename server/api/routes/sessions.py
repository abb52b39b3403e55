"""Sessions: start one on a rig, read it, change its setpoint, stop it, stop them all."""

from __future__ import annotations

import asyncio
import time
from typing import Any

import anyio
from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict

from softpneu.server.api.bodyschemas import setpoint_schema
from softpneu.server.api.routes.deps import Auth, RigsDep, RunId, SessionsDep, StoreDep, run_or_404, session_or_404
from softpneu.server.errors import Conflict
from softpneu.server.spec import SessionIn, SetpointIn, build_spec
from softpneu.server.store import jsonsafe

__all__ = ["router", "run_as_session"]

router = APIRouter(tags=["sessions"])


class SessionPatch(BaseModel):
    model_config = ConfigDict(extra="forbid")
    setpoint: SetpointIn


def run_as_session(run: dict[str, Any]) -> dict[str, Any]:
    """A stored run in the shape of a session snapshot (sessions no longer in memory)."""
    keys = ("status", "error", "rig", "plant", "controller", "gains", "setpoint", "duration", "rate", "realtime",
            "ticks", "skipped", "overruns", "channels", "created", "started", "ended", "metrics")
    out = {k: run.get(k) for k in keys}
    timing = run.get("timing") or {}
    out.update(id=run["id"], run_id=run["id"], t=None, latest=None, lateness_ms=timing.get("lateness_ms"))
    return out


@router.post("/api/sessions", status_code=201, dependencies=Auth)
async def start_session(body: SessionIn, rigs: RigsDep, sessions: SessionsDep) -> dict[str, Any]:
    """Start a session (a run in the store from its first tick). ``wait``: answer when it has ended.

    A scripted start (``realtime: false``) beyond the running cap is queued (status ``queued``; it
    starts when a scripted session ends); a 409 only when the queue is full."""

    session = await anyio.to_thread.run_sync(lambda: sessions.start(build_spec(body, rigs)))
    if body.wait:
        await _ended(session)
    return jsonsafe(session.snapshot())


async def _ended(session: Any) -> None:
    """Until ``session`` has ended: on the event loop, woken by the session's end (no polling, no worker
    thread: a batch of queued starts with wait: true must not take every thread of the pool the synchronous
    routes run in)."""
    loop = asyncio.get_running_loop()
    ended = asyncio.Event()
    session.when_done(lambda: loop.call_soon_threadsafe(ended.set))
    await ended.wait()


@router.get("/api/sessions")
def list_sessions(sessions: SessionsDep, active: bool = False) -> dict[str, Any]:
    """Sessions of this server process (newest first); ``active=true``: only the running and queued ones.

    ``queued``: the ids of the scripted sessions waiting to start, first to start first (status
    ``queued``); ``queue_size`` and ``max_scripted``: the queue's size and the most scripted sessions
    running at once."""
    found = sorted(sessions.list(active_only=active), key=lambda s: -s.id)
    return jsonsafe(dict(sessions=[s.snapshot() for s in found], max_realtime=sessions.max_realtime,
                         max_scripted=sessions.max_scripted, queue_size=sessions.queue_size,
                         queued=sessions.queued()))


@router.get("/api/sessions/{id}")
def get_session(id: RunId, sessions: SessionsDep, store: StoreDep) -> dict[str, Any]:
    """Status of a session; for a run of an earlier server process, its stored status."""
    s = sessions.get(id)
    if s is not None:
        return jsonsafe(s.snapshot())
    return jsonsafe(run_as_session(run_or_404(store, id)))


#: PATCH's body as the session checks it: theta* in (0, pi/2], gamma* in (-pi/3, pi/3) (0 on a planar session, a rule
#: of the session's plant beyond the schema, as the other setpoint rules are: BEYOND_SCHEMA)
_PATCH_BODY = {"required": True, "content": {"application/json": {"schema": {
    "type": "object", "additionalProperties": False, "required": ["setpoint"],
    "properties": {"setpoint": setpoint_schema("spatial")}}}}}


@router.patch("/api/sessions/{id}", dependencies=Auth, openapi_extra={"requestBody": _PATCH_BODY})
def patch_session(id: RunId, body: SessionPatch, sessions: SessionsDep) -> dict[str, Any]:
    """Change the setpoint of a running session (applied at the next tick, logged as an event)."""
    s = session_or_404(sessions, id)
    if s.spec.plan_given:
        raise Conflict(("body", "setpoint"), f"session {id} runs a plan: its setpoints are the plan's")
    theta, gamma = s.set_setpoint(body.setpoint.theta, body.setpoint.gamma)
    snap = s.snapshot()
    snap["setpoint_pending"] = dict(theta=theta, gamma=gamma)
    return jsonsafe(snap)


@router.post("/api/sessions/{id}/stop", dependencies=Auth)
def stop_session(id: RunId, sessions: SessionsDep) -> dict[str, Any]:
    """Stop a session (status ``stopped``); answers once it has ended (or after 5 s; 30 s for one still
    starting, whose loop process may take that long to come up on a busy machine and then ends at once)."""
    s = session_or_404(sessions, id)
    s.stop("stop")
    _wait_ended(s)
    return jsonsafe(s.snapshot())


def _wait_ended(s: Any) -> None:
    deadline = time.monotonic() + 30.0
    while not s.wait(5.0 if s.status != "starting" else 0.5) and s.status == "starting":
        if time.monotonic() > deadline:
            return


@router.post("/api/sessions/{id}/pause", dependencies=Auth)
def pause_session(id: RunId, sessions: SessionsDep) -> dict[str, Any]:
    """Pause a running session: commands to zero (the valves close, the chambers vent), the law's
    integrators and observers frozen, the plan's clock stopped; logged as a ``pause`` event. 409 unless
    it is running and not paused."""
    s = session_or_404(sessions, id)
    s.pause()
    _wait_for(lambda: s.paused or s.done)
    return jsonsafe(s.snapshot())


@router.post("/api/sessions/{id}/resume", dependencies=Auth)
def resume_session(id: RunId, sessions: SessionsDep) -> dict[str, Any]:
    """Resume a paused session: the current step re-applied, the plan continues where it stopped
    (a ``resume`` event). 409 unless it is paused."""
    s = session_or_404(sessions, id)
    s.resume()
    _wait_for(lambda: not s.paused or s.done)
    return jsonsafe(s.snapshot())


def _wait_for(cond: Any, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.002)


@router.post("/api/stop", dependencies=Auth)
def stop_all(sessions: SessionsDep) -> dict[str, Any]:
    """Stop every running session at once (the emergency stop); answers once they have ended."""
    ids = sessions.stop_all("stop-all")
    for sid in ids:
        s = sessions.get(sid)
        if s is not None:
            _wait_ended(s)
    return dict(stopped=ids)
