"""``softpneu rig check|clear``: the real rig's start-up check and clearing a latched trip."""

from __future__ import annotations

import argparse
import json

from .errors import CliError

__all__ = ["add_rig_parser"]


def _config(args: argparse.Namespace):
    from softpneu.hardware.rigconfig import RigConfigError
    from softpneu.hardware.rigconfig import load as load_config

    try:
        cfg = load_config(args.config)
    except RigConfigError as exc:
        raise CliError("--config", f"{exc.field}: {exc.message}" if exc.field != "config" else exc.message) from None
    if args.port:
        from dataclasses import replace

        cfg = replace(cfg, port=args.port)
    return cfg


def cmd_rig_check(args: argparse.Namespace) -> int:
    from softpneu.hardware.rigcheck import check_rig

    items = check_rig(_config(args))
    if args.json:
        print(json.dumps([dict(name=i.name, ok=i.ok, detail=i.detail) for i in items], indent=2))
    else:
        for i in items:
            print(f"{'ok ' if i.ok else 'FAIL'}  {i.name:<16} {i.detail}")
    return 0 if all(i.ok for i in items) else 1


def cmd_rig_clear(args: argparse.Namespace) -> int:
    from softpneu.hardware.rig import RigError
    from softpneu.hardware.rigcheck import clear_fault

    try:
        print(clear_fault(_config(args)))
    except RigError as exc:
        print(f"softpneu rig clear: {exc}")
        return 1
    return 0


def add_rig_parser(sub) -> None:
    rig = sub.add_parser("rig", help="the real rig: start-up check, clear a latched over-pressure trip")
    rs = rig.add_subparsers(dest="rig_command", required=True, metavar="SUBCOMMAND", parser_class=type(rig))
    for name, func, text in (("check", cmd_rig_check, "firmware version, limits, pressure tare, tracker (exit 1 "
                                                       "if any fails)"),
                             ("clear", cmd_rig_clear, "clear the device's latched over-pressure trip")):
        p = rs.add_parser(name, help=text)
        p.add_argument("--config", required=True, metavar="FILE", help="rig configuration (hardware/rig.example.toml)")
        p.add_argument("--port", default=None, metavar="URL", help="override [device] port (a pyserial URL)")
        if name == "check":
            p.add_argument("--json", action="store_true")
        p.set_defaults(func=func)
