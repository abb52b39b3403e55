"""The browser control panel (``web/``) served by the experiment server's app.

``mount_web(app)`` adds ``GET /`` (the panel's ``index.html``) and the static files under ``/web/``
(``/web/api.js``, ``/web/app.js``, ``/web/style.css``, ``/web/vendor/...``), so one address serves the
page and the API. Nothing is mounted at ``/`` itself: the API's own 404/405 answers and the OpenAPI
schema are unchanged. The files are the package data of the ``web`` package, found with
``importlib.resources``: a wheel installed anywhere serves the same page as a checkout.
"""

from __future__ import annotations

import logging
from importlib.resources import files
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

__all__ = ["WEB_DIR", "mount_web"]

#: The panel's static files (no build step): index.html, api.js, app.js, sweeps.js, style.css, vendor/.
WEB_DIR = Path(str(files("softpneu.web")))

_NO_CACHE = {"Cache-Control": "no-cache"}
log = logging.getLogger(__name__)


def mount_web(app: FastAPI, directory: Path | str = WEB_DIR) -> FastAPI:
    """Serve the panel on ``app``: ``GET /`` and ``/web/*``. Returns ``app``.

    Without ``directory/index.html`` (an install that did not ship ``web/``) nothing is mounted and a
    warning is logged: the API works without the panel.
    """
    directory = Path(directory)
    index = directory / "index.html"
    if not index.is_file():
        log.warning("the panel's %s is missing: serving the API only", index)
        return app

    @app.get("/", include_in_schema=False)
    def panel() -> FileResponse:
        return FileResponse(index, media_type="text/html", headers=_NO_CACHE)

    app.mount("/web", StaticFiles(directory=directory), name="web")
    return app

