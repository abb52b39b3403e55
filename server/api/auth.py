"""Who may talk to the server: the API token, the ``Host`` header and the ``Origin`` of a request.

- **Token** (:func:`require_token`, :func:`token_ok`): when the server has one, every request that
  starts, changes or stops anything and the live stream must carry it (``Authorization: Bearer
  TOKEN``, the header ``X-Softpneu-Token`` or, for websockets, ``?token=``).
- **Host** (:class:`HostOriginGuard`): every request must name the server by the address it is
  bound to, ``localhost``, a loopback address or one of ``ServerConfig.allowed_hosts``; anything
  else is a 400. A web page whose DNS name was rebound to 127.0.0.1 sends its own name and is
  refused (DNS rebinding).
- **Origin**: a websocket upgrade or a mutating request (POST, PUT, PATCH, DELETE) that carries an
  ``Origin`` must come from the same allowed hosts (403): another site open in the user's
  browser cannot drive the rig. Scripts send no ``Origin`` and are not affected.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
from typing import Any
from urllib.parse import urlsplit

from fastapi import Request
from starlette.types import ASGIApp, Receive, Scope, Send

from softpneu.server.config import ServerConfig
from softpneu.server.errors import FieldError, detail

__all__ = ["token_ok", "require_token", "AuthError", "HostOriginGuard", "allowed_host"]

_MUTATING = {"POST", "PUT", "PATCH", "DELETE"}
_WILDCARDS = {"0.0.0.0", "::", ""}


class AuthError(FieldError):
    status = 401
    kind = "unauthorized"


def token_ok(expected: str | None, headers: Any, query: Any) -> bool:
    """Does a request with these headers and query parameters carry the token (or is there none)?"""
    if not expected:
        return True
    given = None
    auth = headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        given = auth[7:].strip()
    given = given or headers.get("x-softpneu-token") or query.get("token")
    return given is not None and hmac.compare_digest(given.encode(), expected.encode())


def require_token(request: Request) -> None:
    """Mutating routes: when the server has a token, the request must carry it."""
    if not token_ok(request.app.state.config.token, request.headers, request.query_params):
        raise AuthError(("header", "authorization"), "a valid token is required (Authorization: Bearer TOKEN)")


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host.strip("[]"))
    except ValueError:
        return False
    return True


def allowed_host(config: ServerConfig, host: str) -> bool:
    """May a request name the server ``host`` (a Host header's or an Origin's host, without port)?"""
    host = host.strip().lower().strip("[]").rstrip(".")
    if host == "localhost" or host in (h.lower() for h in config.allowed_hosts):
        return True
    if _is_ip(host):
        ip = ipaddress.ip_address(host)
        if ip.is_loopback:
            return True
        bound = config.host.strip("[]")
        # bound to every address (with a token: main.py refuses it without): any literal address of ours
        return bound in _WILDCARDS or (_is_ip(bound) and ip == ipaddress.ip_address(bound))
    return host == config.host.lower()


def _host_of(value: str) -> str:
    """``name`` of ``name:port`` / ``[::1]:port``."""
    value = value.strip()
    if value.startswith("["):
        return value[1:value.find("]")] if "]" in value else value
    return value.rsplit(":", 1)[0] if value.count(":") == 1 else value


class HostOriginGuard:
    """ASGI middleware: a 400 for a foreign ``Host``, a 403 for a foreign ``Origin`` (see the module)."""

    def __init__(self, app: ASGIApp, config: ServerConfig) -> None:
        self.app = app
        self.config = config

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        host = headers.get("host")
        if host is None or not allowed_host(self.config, _host_of(host)):
            return await self._refuse(scope, receive, send, 400, ["header", "host"],
                                      f"this server does not answer to the host {host!r} (allowed: the address it "
                                      f"is bound to, localhost, or --allowed-host names)")
        origin = headers.get("origin")
        checked = scope["type"] == "websocket" or scope.get("method", "GET") in _MUTATING
        if checked and origin is not None:
            parts = urlsplit(origin)
            if origin == "null" or not parts.hostname or not allowed_host(self.config, parts.hostname):
                return await self._refuse(scope, receive, send, 403, ["header", "origin"],
                                          f"requests from the page at {origin!r} are not allowed")
        return await self.app(scope, receive, send)

    @staticmethod
    async def _refuse(scope: Scope, receive: Receive, send: Send, status: int, loc: list, msg: str) -> None:
        if scope["type"] == "websocket":
            await receive()  # the connect message; closing before accept refuses the upgrade (HTTP 403)
            await send({"type": "websocket.close", "code": 1008, "reason": msg[:120]})
            return
        body = json.dumps(detail(loc, msg, "forbidden" if status == 403 else "bad_request")).encode()
        await send({"type": "http.response.start", "status": status,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})
