"""The rig between sessions (docs/panel.md, "Rig"): its state, read without arming it, and clearing a
latched over-pressure trip. The panel's rig page and header poll the state (at most 5 Hz)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path, Query
from starlette.concurrency import run_in_threadpool

from softpneu.hardware.rig import RigError
from softpneu.server.api.routes.deps import Auth, ConfigDep, RigsDep, SessionsDep
from softpneu.server.errors import Conflict, NotFound
from softpneu.server.rigs import clear_rig_fault, read_state, rig_config
from softpneu.server.store import jsonsafe

__all__ = ["router"]

router = APIRouter(tags=["rig"])
Kind = Annotated[str, Path(min_length=1, max_length=64, description="rig kind (GET /api/presets: rigs)")]
Plant = Annotated[Literal["planar", "spatial"], Query(description="the emulator runs one device per plant kind")]


def _kind(rigs: Any, kind: str) -> Any:
    """The rig kind named in the path; 404 when there is none (a path that names nothing, as for ids)."""
    if kind not in rigs:
        raise NotFound(("path", "kind"), f"unknown rig {kind!r} (known: {', '.join(rigs.names())})")
    return rigs.get(kind, ("path", "kind"))


def _busy(sessions: Any, kind: str, spatial: bool) -> Any:
    """The active session on this rig's device, if any: while it runs, only its loop talks to the device."""
    for s in sessions.list(active_only=True):
        if s.spec.rig == kind and (kind != "emulator" or s.spec.spatial == spatial):
            return s
    return None


@router.get("/api/rigs/{kind}/state")
async def rig_state(kind: Kind, rigs: RigsDep, sessions: SessionsDep, config: ConfigDep,
                    plant: Plant = "planar") -> dict[str, Any]:
    """The rig's state: connected, pressures (bar absolute; ``gauge``: against the tare offsets), servo
    positions, the soft and hard limits, a latched trip, the watchdog. While a session runs on it,
    ``busy`` and that session's newest sample instead (the device is its loop's alone)."""
    rk = _kind(rigs, kind)
    spatial = plant == "spatial"
    out: dict[str, Any] = dict(kind=rk.name, description=rk.description, hardware=not rk.virtual_time, busy=None)
    s = _busy(sessions, rk.name, spatial)
    if s is not None:
        snap = s.snapshot()
        latest = snap.get("latest") or {}
        out.update(busy=s.id, status=snap["status"], venting=snap.get("venting"),
                   pressures=[latest[c] for c in ("P1", "P2") if c in latest][: 2 if spatial else 1] or None)
        return jsonsafe(out)
    if rk.virtual_time:
        return jsonsafe(dict(out, connected=True, simulated=True))
    cfg = await run_in_threadpool(rig_config, rk.name, config, spatial)
    # asked again with the device's lock held: a session may have started meanwhile
    state = await run_in_threadpool(read_state, cfg, 1.0, 3, lambda: _busy(sessions, rk.name, spatial) is not None)
    if state is None:
        return await rig_state(kind, rigs, sessions, config, plant)
    return jsonsafe(dict(out, **state))


@router.post("/api/rigs/{kind}/clear-fault", dependencies=Auth)
async def rig_clear_fault(kind: Kind, rigs: RigsDep, sessions: SessionsDep, config: ConfigDep,
                          plant: Plant = "planar") -> dict[str, Any]:
    """CLEAR_FAULT (``softpneu rig clear``): clears a latched over-pressure trip once the pressure is back
    below the hard limit. 409 with the device's refusal while it is still high, or while a session runs."""
    rk = _kind(rigs, kind)
    if rk.virtual_time:
        raise Conflict(("path", "kind"), f"the {rk.name} rig has no device to clear")
    spatial = plant == "spatial"
    s = _busy(sessions, rk.name, spatial)
    if s is not None:
        raise Conflict(("path", "kind"), f"session {s.id} runs on the {rk.name} rig: stop it first")
    cfg = await run_in_threadpool(rig_config, rk.name, config, spatial)
    try:
        message = await run_in_threadpool(clear_rig_fault, cfg, lambda: _busy(sessions, rk.name, spatial) is not None)
    except RigError as exc:
        raise Conflict(("path", "kind"), str(exc)) from None
    state = await run_in_threadpool(read_state, cfg, 1.0, 3, lambda: _busy(sessions, rk.name, spatial) is not None)
    return jsonsafe(dict(kind=rk.name, message=message, state=state))
