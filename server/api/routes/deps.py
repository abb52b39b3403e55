"""The routes' dependencies as ``Annotated`` aliases (FastAPI's full-stack template's way)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Path, Request

from softpneu.server.api.auth import require_token
from softpneu.server.compare import MAX_ID
from softpneu.server.config import ServerConfig
from softpneu.server.errors import NotFound
from softpneu.server.manager import SessionManager
from softpneu.server.rigkinds import RigKinds
from softpneu.server.session import Session
from softpneu.server.store import Store

__all__ = ["StoreDep", "SessionsDep", "RigsDep", "ConfigDep", "RunId", "Auth", "run_or_404", "session_or_404"]


def get_store(request: Request) -> Store:
    return request.app.state.store


def get_sessions(request: Request) -> SessionManager:
    return request.app.state.sessions


def get_rigs(request: Request) -> RigKinds:
    return request.app.state.rigs


def get_config(request: Request) -> ServerConfig:
    return request.app.state.config


StoreDep = Annotated[Store, Depends(get_store)]
SessionsDep = Annotated[SessionManager, Depends(get_sessions)]
RigsDep = Annotated[RigKinds, Depends(get_rigs)]
ConfigDep = Annotated[ServerConfig, Depends(get_config)]
RunId = Annotated[int, Path(ge=1, le=MAX_ID, description="run (= session) id")]
#: Routes that start, change or stop anything: the token, when the server has one.
Auth = [Depends(require_token)]


def run_or_404(store: Store, run_id: int) -> dict:
    run = store.get_run(run_id)
    if run is None:
        raise NotFound(("path", "id"), f"no run {run_id}")
    return run


def session_or_404(sessions: SessionManager, sid: int) -> Session:
    s = sessions.get(sid)
    if s is None:
        raise NotFound(("path", "id"), f"no live session {sid}")
    return s
