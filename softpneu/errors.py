"""The one error type of bad input: it names the field it is about."""

from __future__ import annotations

__all__ = ["InputError"]


class InputError(ValueError):
    """Bad input; ``.field`` names the field (parameter, gain, setpoint, setting), ``.message`` says why.

    The CLI turns it into exit code 2 with one line naming the flag, the server into a 422 whose
    ``loc`` ends with the field.
    """

    def __init__(self, field: str, message: str, text: str | None = None) -> None:
        super().__init__(text if text is not None else f"{field}: {message}")
        self.field = field
        self.message = message
