"""``NAME=VALUE`` items of a command line (``--set k=1.2``, ``--gain kp=2``), parsed in one place.

Used by ``softpneu simulate``/``check`` (``--set``, ``--gain``), ``softpneu sweep`` (``--set``,
``--gain``, ``--uncertainty``) and ``python -m softpneu.hardware.emulator`` (``--set``). It imports nothing
but :mod:`softpneu.errors`, so the server's CLI and the hardware package can both use it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, overload

from .errors import InputError

__all__ = ["parse_pairs"]


@overload
def parse_pairs(items: Sequence[str] | None, flag: str, numeric: Literal[False] = ...) -> dict[str, str]: ...
@overload
def parse_pairs(items: Sequence[str] | None, flag: str, numeric: Literal[True]) -> dict[str, float]: ...


def parse_pairs(items: Sequence[str] | None, flag: str, numeric: bool = False) -> dict[str, str] | dict[str, float]:
    """The ``NAME=VALUE`` items of a repeatable flag as a dict (a later NAME wins).

    Parameters
    ----------
    items : sequence of str or None
        The flag's values as given (``["k=1.2", "D0 = 0.3"]``); ``None`` when the flag was not given.
    flag : str
        The flag they came with (``"--set"``): an error names it.
    numeric : bool
        Convert each value with ``float`` (gains, uncertainties) instead of keeping the text.

    Returns
    -------
    dict
        NAME (stripped) to VALUE (stripped text, or a float when ``numeric``).

    Raises
    ------
    InputError
        ``field`` is ``flag``: an item without ``=``, with an empty name or value, or (``numeric``)
        a value that is not a number.
    """
    out: dict = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        name, value = name.strip(), value.strip()
        if not sep or not name or not value:
            raise InputError(flag, f"expected NAME=VALUE, got {item!r}")
        if numeric:
            try:
                out[name] = float(value)
            except ValueError:
                raise InputError(flag, f"{name}={value}: not a number") from None
        else:
            out[name] = value
    return out
