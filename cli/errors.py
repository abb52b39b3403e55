"""The CLI's one error type, its parser and the translation of a bad input into the flag that gave it."""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import NoReturn

from softpneu.errors import InputError

__all__ = ["CliError", "Parser", "flag_error"]


class CliError(Exception):
    """A bad flag value: exit code 2 with one line naming the flag (or argument)."""

    def __init__(self, flag: str, message: str) -> None:
        super().__init__(f"{flag}: {message}")
        self.flag = flag
        self.message = message


class Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2 (argparse prints usage too)
        self.exit(2, f"{self.prog}: error: {message}\n")


#: The flag that carries each kind of bad input (by the error's class name, as softpneu.server.errors does for
#: the API): a gain comes from --gain, a parameter from --set, a setpoint from --setpoint...
_GROUP_FLAGS = {"GainError": "--gain", "ParamError": "--set", "SensorError": "--set"}


def flag_error(exc: InputError, flags: Mapping[str, str] | None = None, default: str = "--set") -> CliError:
    """The CliError for ``exc``: the flag of its field (``flags``), of its kind, or ``default``."""
    flags = flags or {}
    if exc.field in flags:
        return CliError(flags[exc.field], exc.message)
    for cls in type(exc).__mro__:
        if cls.__name__ == "SetpointError":
            return CliError("--setpoint-gamma" if exc.field == "gamma" else "--setpoint", exc.message)
        if cls.__name__ == "ControllerError":
            return CliError("--plant" if exc.field == "plant" else "--controller", str(exc))
        flag = _GROUP_FLAGS.get(cls.__name__)
        if flag is not None:
            return CliError(flag, str(exc) if flag != "--set" or cls.__name__ != "ParamError" else str(exc))
    return CliError(default, exc.message)
