"""Arguments shared by the commands: NAME=VALUE pairs, gains, the model, the controller, the setpoint."""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from typing import Any

from softpneu.errors import InputError
from softpneu.pairs import parse_pairs

from .errors import CliError

__all__ = ["pairs", "gains", "finite", "params_from", "controller_from", "json_default", "clean", "add_common",
           "add_law_file", "load_laws"]


def pairs(flag: str, items: Sequence[str] | None, numeric: bool = False) -> dict[str, Any]:
    """The ``NAME=VALUE`` items of ``flag`` (:func:`softpneu.pairs.parse_pairs`); a bad one is its CliError."""
    try:
        return parse_pairs(items, flag, numeric)
    except InputError as e:
        raise CliError(flag, e.message) from None


def gains(flag: str, items: Sequence[str] | None) -> dict[str, float]:
    return pairs(flag, items, numeric=True)


def finite(flag: str, v: float | None, positive: bool = False) -> None:
    if v is None:
        return
    if not math.isfinite(v):
        raise CliError(flag, f"must be finite, got {v}")
    if positive and v <= 0:
        raise CliError(flag, f"must be positive, got {v:g}")


def params_from(args: argparse.Namespace) -> Any:
    from softpneu.params import ParamError, preset

    try:
        p = preset(args.preset)
    except ParamError as e:
        raise CliError("--preset", e.message) from None
    try:
        p = p.with_overrides(pairs("--set", args.set))
    except ParamError as e:
        raise CliError("--set", str(e)) from None
    if getattr(args, "tip_force", None) is not None:
        finite("--tip-force", args.tip_force)
        p = p.replace(f0=args.tip_force)
    return p


def controller_from(args: argparse.Namespace) -> Any:
    from softpneu.controllers import Controller, ControllerError, GainError

    values = gains("--gain", args.gain)
    try:
        return Controller(args.controller, args.plant, values)
    except ControllerError as e:
        raise CliError("--plant" if e.field == "plant" else "--controller", str(e)) from None
    except GainError as e:
        raise CliError("--gain", str(e)) from None


def json_default(o: Any) -> Any:
    if isinstance(o, float) and not math.isfinite(o):
        return str(o)
    raise TypeError(type(o))


def clean(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (v if not (isinstance(v, float) and not math.isfinite(v)) else str(v)) for k, v in d.items()}


def add_common(p: argparse.ArgumentParser, setpoint_default: float | None = 0.5,
               gamma_default: float | None = 0.0) -> None:
    p.add_argument("--plant", choices=("planar", "spatial"), default="planar")
    p.add_argument("--controller", required=True,
                   help="idapbc (16)/(63), backstepping (40), pid (44), smc (Fig. 5), regulator (Fig. 9)")
    p.add_argument("--gain", action="append", metavar="NAME=VALUE", help="a gain (repeatable)")
    p.add_argument("--preset", default="paper-sim", help="parameter preset (paper-sim, paper-sim-clipped, prototype)")
    p.add_argument("--set", action="append", metavar="PARAM=VALUE", help="a model parameter override (repeatable)")
    p.add_argument("--setpoint", type=float, default=setpoint_default, metavar="THETA", help="theta* (rad)")
    p.add_argument("--setpoint-gamma", type=float, default=gamma_default, metavar="GAMMA", help="gamma* (rad, spatial)")


def add_law_file(p: argparse.ArgumentParser) -> None:
    """``--law-file PATH`` (repeatable): a Python file whose module-level ``softpneu.laws.Law`` are registered."""
    p.add_argument("--law-file", action="append", default=[], metavar="PATH",
                   help="a file defining control laws (softpneu.laws.Law; repeatable; docs/laws.md)")


def load_laws(args: argparse.Namespace) -> None:
    """Register the laws of installed packages and of ``--law-file`` (exit 2 naming the file and field)."""
    from softpneu import laws

    try:
        laws.load_entry_points()
        laws.load_files(getattr(args, "law_file", None) or [])
    except laws.LawError as e:
        raise CliError("--law-file", str(e)) from None
