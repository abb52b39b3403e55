"""Errors the API turns into 4xx answers whose body names the field, and the one translation of a
science-side :class:`~softpneu.errors.InputError` into an API ``loc`` (:func:`field_error`)."""

from __future__ import annotations

from typing import Any

from softpneu.errors import InputError

__all__ = ["FieldError", "NotFound", "Conflict", "detail", "field_error", "input_loc"]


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


#: Where each kind of bad input sits in a request: the error's class name -> the part of the body
#: that holds its field. A class not listed names a top-level field (``controller``, ``rate``...).
_GROUPS = {
    "GainError": "gains",
    "ParamError": "params",
    "SetpointError": "setpoint",
    "SensorError": "sensors",
}


def input_loc(exc: InputError) -> tuple:
    """The path of a bad input inside a request, without the ``body`` prefix: ``("gains", "kp")``.

    An error that carries its own path (``.loc``, e.g. a plan's or a design's) keeps it.
    """
    own = getattr(exc, "loc", None)
    if own:
        return tuple(own)
    for cls in type(exc).__mro__:
        group = _GROUPS.get(cls.__name__)
        if group is not None:
            return (group, exc.field)
    return (exc.field,)


def field_error(exc: InputError, prefix: tuple = ("body",), group: str | None = None) -> FieldError:
    """The 422 for ``exc``: its ``loc`` is ``prefix`` + where its field sits (``group`` overrides the part)."""
    loc = (group, exc.field) if group is not None else input_loc(exc)
    return FieldError((*prefix, *loc), exc.message)
