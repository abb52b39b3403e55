"""Reverse proxy of the 3D view's viser server under ``/viser/``, so that the page needs one address.

The viser server (``server/api/view3d.py``) listens on 127.0.0.1 only, on its own port; the page reaches
it through the app, so the app's token rules apply to it too:

- ``GET /viser/{path}``: viser's static client (one ``index.html`` with everything inlined), passed
  through byte for byte (gzip included), except that its ``index.html`` gets one script tag,
  ``<script src="/web/view3d-quiet.js">`` (it removes viser's software-WebGL card from within the
  frame, whatever the frame's origin: the panel puts the frame on another site than the page, so that
  Chromium renders it in a process of its own). ``GET /viser`` redirects to ``/viser/``.
- ``WS /viser/ws``: viser's websocket, relayed message by message in both directions. The viser
  client connects to the URL in its ``?websocket=`` parameter (else to its own address with the
  query dropped, which would lose the token), so the page opens
  ``/viser/?token=T&websocket=ws://HOST/viser/ws?token=T``. The subprotocol the client asks for
  (``viser-v<version>``: viser refuses a client of another version) is passed on and the one
  viser selects is answered.

With a token (``SOFTPNEU_TOKEN``), both need it (``?token=``, ``Authorization: Bearer`` or
``X-Softpneu-Token``): HTTP answers 401 in the API's error shape, the websocket is refused at the
handshake (HTTP 403). Without a token both are open, like the rest of the app on loopback.
"""

from __future__ import annotations

import asyncio
import contextlib
import gzip
import logging
from collections.abc import Callable
from typing import Any

import anyio
import httpx
from fastapi import FastAPI, Request, WebSocket
from fastapi.responses import JSONResponse, RedirectResponse, Response
from websockets.asyncio.client import connect

from softpneu.server.errors import detail

__all__ = ["mount_viser_proxy"]

log = logging.getLogger("softpneu.proxy")

#: Response headers of viser's HTTP server passed on to the browser.
_PASS = ("content-type", "content-encoding", "content-length")

#: The one tag added to viser's index.html (web/view3d-quiet.js), before its ``</head>``.
QUIET_TAG = b'<script src="/web/view3d-quiet.js"></script>'
_quieted: dict[tuple[bytes, str], bytes] = {}  # (viser's body, its encoding) -> with the tag (one per viser version)


def quieted(raw: bytes, encoding: str) -> bytes:
    """Viser's ``index.html`` (as sent: gzip or identity) with :data:`QUIET_TAG` before ``</head>``, same encoding."""
    key = (raw, encoding)
    if key not in _quieted:
        html = gzip.decompress(raw) if encoding == "gzip" else raw
        at = html.find(b"</head>")
        html = html[:at] + QUIET_TAG + html[at:] if at >= 0 else QUIET_TAG + html
        _quieted.clear()  # one viser per process: keep the newest only
        _quieted[key] = gzip.compress(html, 6, mtime=0) if encoding == "gzip" else html
    return _quieted[key]


def mount_viser_proxy(app: FastAPI, view: Callable[[Any], Any], token_ok: Callable[..., bool]) -> FastAPI:
    """Add ``/viser``, ``/viser/{path}`` and ``WS /viser/ws`` to ``app`` (not in the OpenAPI schema).

    ``view(request_or_websocket)`` gives the :class:`softpneu.server.api.view3d.View3D` whose server to reach;
    ``token_ok(expected, headers, query)`` is the app's token check.
    """

    def allowed(conn: Request | WebSocket) -> bool:
        return token_ok(conn.app.state.config.token, conn.headers, conn.query_params)

    @app.get("/viser", include_in_schema=False)
    def viser_root(request: Request) -> Response:
        query = ("?" + request.url.query) if request.url.query else ""
        return RedirectResponse("/viser/" + query, status_code=307)

    @app.get("/viser/{path:path}", include_in_schema=False)
    async def viser_http(path: str, request: Request) -> Response:
        if not allowed(request):
            return JSONResponse(detail(["query", "token"], "a valid token is required", "unauthorized"),
                                status_code=401)
        port = await anyio.to_thread.run_sync(view(request).ensure_started)
        headers = {"accept-encoding": request.headers.get("accept-encoding", "identity")}
        async with httpx.AsyncClient(timeout=10.0) as client:
            async with client.stream("GET", f"http://127.0.0.1:{port}/{path}", headers=headers) as r:
                raw = b"".join([chunk async for chunk in r.aiter_raw()])  # still gzip-encoded, as sent
                out = {k: v for k, v in r.headers.items() if k.lower() in _PASS}
        encoding = r.headers.get("content-encoding", "identity")
        if r.status_code == 200 and path in ("", "index.html") and r.headers.get("content-type", "").startswith(
                "text/html") and encoding in ("gzip", "identity"):
            raw = await anyio.to_thread.run_sync(quieted, raw, encoding)
            out["content-length"] = str(len(raw))
        out["cache-control"] = "no-cache"
        return Response(raw, status_code=r.status_code, headers=out)

    @app.websocket("/viser/ws")
    async def viser_ws(ws: WebSocket) -> None:
        if not allowed(ws):
            await ws.close(code=4401)  # before accept: the handshake is refused (HTTP 403)
            return
        wanted = list(ws.scope.get("subprotocols") or [])
        try:
            port = await anyio.to_thread.run_sync(view(ws).ensure_started)
            upstream = await connect(f"ws://127.0.0.1:{port}", subprotocols=wanted or None, max_size=None,
                                     compression=None, open_timeout=5)
        except Exception as exc:  # noqa: BLE001 - viser is not reachable: refuse the viewer, keep the app
            log.warning("3D view proxy: cannot reach viser: %s", exc)
            await ws.close(code=1011)
            return
        await ws.accept(subprotocol=upstream.subprotocol)

        async def down() -> None:  # viser -> browser
            async for msg in upstream:
                if isinstance(msg, bytes):
                    await ws.send_bytes(msg)
                else:
                    await ws.send_text(msg)

        async def up() -> None:  # browser -> viser
            while True:
                msg = await ws.receive()
                if msg["type"] == "websocket.disconnect":
                    return
                if msg.get("bytes") is not None:
                    await upstream.send(msg["bytes"])
                elif msg.get("text") is not None:
                    await upstream.send(msg["text"])

        tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            await upstream.close()
            with contextlib.suppress(Exception):  # the browser may already be gone
                await ws.close()

    return app
