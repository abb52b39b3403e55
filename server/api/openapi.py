"""The OpenAPI document tells the truth: the status codes a route answers beyond its own, and a 405's ``Allow``.

FastAPI documents a route's success and its 422. The routes also answer, in the same error shape
(``{"detail": [{"loc", "msg", "type"}]}``):

- **400** to a body that is not JSON (every operation with a request body);
- **404** to an id that names nothing (every operation with a path parameter);
- **409** where the request conflicts with a resource's state (:data:`CONFLICTS`: a session that has ended,
  a run still running, a sweep being run, the real-time cap);
- **401** to a mutating request (or the live stream) without the token of a server started with one.

:func:`install` adds them to the document, and makes a 405 name every method of its resource in ``Allow``
(Starlette's names those of the one route it matched: FastAPI has a route per method).
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from starlette.routing import Match

from softpneu.server.api.bodyschemas import body_schemas

__all__ = ["install", "allowed_methods", "allow_header", "CONFLICTS", "NOT_FOUND"]

#: The operations that answer 409 (the resource's state refuses the request).
CONFLICTS = {
    ("post", "/api/sessions"),  # the real-time cap, the number of sessions
    ("patch", "/api/sessions/{id}"), ("post", "/api/sessions/{id}/pause"), ("post", "/api/sessions/{id}/resume"),
    ("post", "/api/sessions/{id}/stop"),
    ("delete", "/api/runs/{id}"), ("post", "/api/runs/{id}/identify"),
    ("post", "/api/sweeps"), ("post", "/api/sweeps/{id}/resume"), ("post", "/api/sweeps/{id}/cancel"),  # and the cap
    ("put", "/api/view3d"),
}

#: Operations whose query or body names resources by id (a 404 when one names nothing).
NOT_FOUND = {("get", "/api/compare"), ("put", "/api/view3d")}

_ERROR = {"$ref": "#/components/schemas/ErrorDetail"}
_DESCRIPTIONS = {"400": "the body is not JSON", "401": "the server's token is missing or wrong",
                 "404": "no such resource", "409": "the resource's state refuses the request"}
_ERROR_SCHEMA = {
    "title": "ErrorDetail", "type": "object", "required": ["detail"],
    "properties": {"detail": {"type": "array", "items": {
        "type": "object", "required": ["loc", "msg"],
        "properties": {"loc": {"type": "array", "items": {"anyOf": [{"type": "string"}, {"type": "integer"}]}},
                       "msg": {"type": "string"}, "type": {"type": "string"}}}}},
}


def _add(responses: dict[str, Any], code: str) -> None:
    responses.setdefault(code, {"description": _DESCRIPTIONS[code],
                                "content": {"application/json": {"schema": _ERROR}}})


#: The request bodies whose ``rig``, ``plant`` and ``controller`` name one of the app's own (their enums).
_NAMED = ("SessionIn", "CheckIn", "ControllerIn", "ExperimentIn")


def _enums(schemas: dict[str, Any], names: dict[str, list[str]]) -> None:
    """``rig``, ``plant``, ``controller``: the names the app knows, as the schema's enums (an unknown one is
    refused with a 422 naming the known ones: the document says so beforehand)."""
    for model in _NAMED:
        props = schemas.get(model, {}).get("properties", {})
        for field, known in names.items():
            prop = props.get(field)
            if isinstance(prop, dict) and prop.get("type") == "string":
                prop["enum"] = known


def _complete(doc: dict[str, Any], token: bool, names: dict[str, list[str]],
              realtime_only: list[str]) -> dict[str, Any]:
    doc.setdefault("components", {}).setdefault("schemas", {})["ErrorDetail"] = _ERROR_SCHEMA
    _enums(doc["components"]["schemas"], names)
    body_schemas(doc["components"]["schemas"], names, realtime_only)  # the exact bodies (server/api/bodyschemas.py)
    for path, item in doc.get("paths", {}).items():
        for method, op in item.items():
            if not isinstance(op, dict) or "responses" not in op:
                continue
            responses = op["responses"]
            if "requestBody" in op:
                _add(responses, "400")
            if any(p.get("in") == "path" for p in op.get("parameters", [])) or (method, path) in NOT_FOUND:
                _add(responses, "404")
            if (method, path) in CONFLICTS:
                _add(responses, "409")
            if token and method != "get":
                _add(responses, "401")
    return doc


def allowed_methods(app: FastAPI, scope: dict[str, Any]) -> list[str]:
    """Every method of the resource at ``scope``'s path (the routes that match it but for the method)."""
    methods = set()
    for method in _METHODS:  # a method is allowed where some route matches the path with it in full
        probe = {**scope, "method": method}
        if any(route.matches(probe)[0] is Match.FULL for route in app.router.routes if not _catch_all(route)):
            methods.add(method)
    return sorted(methods)


_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE")


def _catch_all(route: Any) -> bool:
    """The panel's mount at ``/`` matches every path: it is not the resource."""
    return getattr(route, "path", None) == "" and not hasattr(route, "methods")


def registry_names(app: FastAPI) -> dict[str, list[str]]:
    """The names a request may use, from the registries this app has loaded: the rig kinds it can start
    (``serial`` only with a rig configuration), the plants, the laws (those of law files and packages
    included) and the presets (the store's included)."""
    from softpneu.controllers import PLANTS, controller_names
    from softpneu.params import PRESETS

    config = getattr(app.state, "config", None)
    rigs = [name for name in app.state.rigs.names()
            if name != "serial" or getattr(config, "rig_config", None)]
    return dict(rig=rigs, plant=list(PLANTS), controller=list(controller_names()), preset=list(PRESETS))


def install(app: FastAPI, token: bool) -> None:
    """Complete ``app``'s OpenAPI document (statuses above, the exact bodies): built at app creation from
    the registries loaded, and again whenever they have changed (a preset stored, a rig kind registered)."""
    plain = app.openapi
    built: dict[str, Any] = {}

    def openapi() -> dict[str, Any]:
        names = registry_names(app)
        if app.openapi_schema is None or built.get("names") != names:
            realtime_only = [k.name for k in map(app.state.rigs.get, names["rig"]) if k.realtime_only]
            app.openapi_schema = None
            app.openapi_schema = _complete(plain(), token, names, realtime_only)
            built["names"] = names
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    openapi()  # at creation: the registries as loaded


def allow_header(request: Request, headers: dict[str, str] | None) -> dict[str, str] | None:
    """A 405's headers with ``Allow`` naming every method of the resource."""
    methods = allowed_methods(request.app, request.scope)
    if not methods:
        return headers
    return {**(headers or {}), "Allow": ", ".join(methods)}
