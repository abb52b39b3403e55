"""The experiment server: REST API under ``/api``, the live stream, the 3D view and the panel.

``create_app(config)`` assembles the app from :class:`~softpneu.server.config.ServerConfig`: its lifespan
starts the run store's writer (marking runs left ``running`` by a dead server as
``interrupted``) and, at shutdown, stops every session and flushes the store. The routes live in
``server/api/routes/<resource>.py``. Every invalid input gets a 4xx whose body names the field:
``{"detail": [{"loc": ["body", "gains", "kp"], "msg": "...", "type": "..."}]}``.
"""

from __future__ import annotations

import logging
from contextlib import asynccontextmanager

import anyio
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from softpneu import laws
from softpneu.server.api.auth import HostOriginGuard, require_token, token_ok
from softpneu.server.api.openapi import allow_header
from softpneu.server.api.openapi import install as install_openapi
from softpneu.server.api.routes import catalogue, experiments, meta, rig, runs, sessions, stream
from softpneu.server.api.routes.sweeps import sweeps_router
from softpneu.server.api.view3d import mount_view3d
from softpneu.server.api.web import mount_web
from softpneu.server.config import ServerConfig
from softpneu.server.errors import FieldError, detail
from softpneu.server.experiments import Experiments
from softpneu.server.manager import SessionManager
from softpneu.server.rigkinds import RigKinds
from softpneu.server.rigs import default_rig_kinds
from softpneu.server.store import Store, jsonsafe

__all__ = ["create_app"]

log = logging.getLogger("softpneu.server")


def create_app(config: ServerConfig | None = None, *, rigs: RigKinds | None = None) -> FastAPI:
    """The FastAPI app of a server started with ``config`` (default: ``ServerConfig()``).

    ``rigs``: the rig kinds it offers (default: :func:`softpneu.server.rigs.default_rig_kinds`); tests and
    plug-ins register their own kinds on ``app.state.rigs``.
    """
    config = config or ServerConfig()
    # the laws of installed packages and of SOFTPNEU_LAW_FILES: a bad one refuses the start (LawError)
    laws.load_entry_points()
    laws.load_env()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        store = Store(config.db)
        store.start()
        app.state.store = store
        app.state.sessions = SessionManager(store, config)
        app.state.experiments = Experiments(store, app.state.sessions, app.state.rigs)
        try:
            yield
        finally:
            app.state.experiments.stop_all()
            await anyio.to_thread.run_sync(app.state.sessions.shutdown)
            await anyio.to_thread.run_sync(store.stop)

    app = FastAPI(title="softpneu experiment server", version=catalogue.API_VERSION, lifespan=lifespan,
                  description="Live sessions on a simulated (or real) soft pneumatic manipulator, scripted "
                              "runs, the run store and comparisons. See docs/api.md.")
    app.state.config = config
    app.state.rigs = rigs if rigs is not None else default_rig_kinds(config)
    app.add_middleware(HostOriginGuard, config=config)

    @app.exception_handler(FieldError)
    async def _field_error(request: Request, exc: FieldError) -> JSONResponse:
        return JSONResponse(exc.body(), status_code=exc.status)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        # FastAPI's and Starlette's own errors (unparsable body, unknown path, wrong method) in the same shape
        if isinstance(exc.detail, list):
            body = {"detail": exc.detail}
        else:
            where = {400: ["body"], 404: ["path"], 405: ["method"]}.get(exc.status_code, [])
            body = detail(where, str(exc.detail), "http_error")
        headers = getattr(exc, "headers", None)
        if exc.status_code == 405:  # every method of the resource, not the one route's
            headers = allow_header(request, headers)
        return JSONResponse(jsonsafe(body), status_code=exc.status_code, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [{"loc": list(e.get("loc", ())), "msg": str(e.get("msg", "")), "type": str(e.get("type", ""))}
                  for e in exc.errors()]
        return JSONResponse({"detail": jsonsafe(errors)}, status_code=422)

    for module in (catalogue, meta, sessions, runs, experiments, stream, rig):
        app.include_router(module.router)
    mount_view3d(app, require_token, token_ok)  # the 3D view and its proxy at /viser/ (server/api/view3d.py)
    app.include_router(sweeps_router(config.db))  # sweeps and identification (server/api/routes/sweeps.py)
    mount_web(app)  # the panel (web/) at / (server/api/web.py)
    install_openapi(app, token=bool(config.token))  # 400/404/409/401 documented (server/api/openapi.py)
    return app
