"""Errors the API turns into 4xx answers whose body names the field."""

from __future__ import annotations

from typing import Any

__all__ = ["FieldError", "NotFound", "Conflict", "detail"]


def detail(loc: tuple | list, msg: str, kind: str = "value_error") -> dict[str, Any]:
    """The FastAPI-style error body: ``{"detail": [{"loc": [...], "msg": ..., "type": ...}]}``."""
    return {"detail": [{"loc": list(loc), "msg": msg, "type": kind}]}


class FieldError(ValueError):
    """Invalid input (422). ``loc`` is where it is, e.g. ``("body", "gains", "kp")``."""

    status = 422
    kind = "value_error"

    def __init__(self, loc: tuple | list, msg: str) -> None:
        super().__init__(f"{'.'.join(map(str, loc))}: {msg}")
        self.loc = tuple(loc)
        self.msg = msg

    def body(self) -> dict[str, Any]:
        return detail(self.loc, self.msg, self.kind)


class NotFound(FieldError):
    """An unknown run or session (404)."""

    status = 404
    kind = "not_found"


class Conflict(FieldError):
    """A request that does not fit the resource's state (409), e.g. deleting a running run."""

    status = 409
    kind = "conflict"
