"""The one error type of bad input: it names the field it is about."""

from __future__ import annotations

__all__ = ["InputError", "PlanError", "loc_text"]


class InputError(ValueError):
    """Bad input; ``.field`` names the field (parameter, gain, setpoint, setting), ``.message`` says why.

    The CLI turns it into exit code 2 with one line naming the flag, the server into a 422 whose
    ``loc`` ends with the field.
    """

    def __init__(self, field: str, message: str, text: str | None = None) -> None:
        super().__init__(text if text is not None else f"{field}: {message}")
        self.field = field
        self.message = message


def loc_text(loc: tuple) -> str:
    """A path into a document as a reader writes it.

    Parameters
    ----------
    loc : tuple
        Keys and indices, e.g. ``("steps", 2, "setpoint")``.

    Returns
    -------
    str
        ``steps[2].setpoint``.
    """
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


class PlanError(InputError):
    """An invalid experiment plan (or suspender); ``.loc`` is the path in the plan.

    ``loc`` starts with ``"plan"``, e.g. ``("plan", "steps", 2, "setpoint", "theta")`` (the API
    puts ``"body"`` in front); ``.field`` is ``"plan"`` (the CLI's ``--plan``), ``.where`` the
    rest as text (``steps[2].setpoint.theta``), and ``str()`` is ``"<where>: <message>"``.
    """

    def __init__(self, loc: tuple | str, message: str) -> None:
        loc = (loc,) if isinstance(loc, str) else tuple(loc)
        if not loc or loc[0] != "plan":
            loc = ("plan", *loc)
        self.loc = loc
        self.where = loc_text(loc[1:])
        super().__init__("plan", message, text=f"{self.where}: {message}" if self.where else message)
