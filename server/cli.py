"""The ``softpneu`` command line: simulate, reproduce, check, serve, runs, sweep, identify."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from .errors import FieldError

__all__ = ["main", "build_parser"]


class CliError(Exception):
    """A bad flag value: exit code 2 with one line naming the flag."""

    def __init__(self, flag: str, message: str) -> None:
        super().__init__(f"{flag}: {message}")
        self.flag = flag


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2 (argparse prints usage too)
        self.exit(2, f"{self.prog}: error: {message}\n")


def _pairs(flag: str, items: Sequence[str] | None) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or not name.strip() or not value.strip():
            raise CliError(flag, f"expected NAME=VALUE, got {item!r}")
        out[name.strip()] = value.strip()
    return out


def _gains(flag: str, items: Sequence[str] | None) -> dict[str, float]:
    out = {}
    for name, value in _pairs(flag, items).items():
        try:
            out[name] = float(value)
        except ValueError:
            raise CliError(flag, f"{name}={value}: not a number") from None
    return out


def _finite(flag: str, v: float | None, positive: bool = False) -> None:
    if v is None:
        return
    if not math.isfinite(v):
        raise CliError(flag, f"must be finite, got {v}")
    if positive and v <= 0:
        raise CliError(flag, f"must be positive, got {v:g}")


def _params(args: argparse.Namespace) -> Any:
    from softpneu.params import ParamError, preset

    try:
        p = preset(args.preset)
    except ParamError as e:
        raise CliError("--preset", e.message) from None
    try:
        p = p.with_overrides(_pairs("--set", args.set))
    except ParamError as e:
        raise CliError("--set", str(e)) from None
    if getattr(args, "tip_force", None) is not None:
        _finite("--tip-force", args.tip_force)
        p = p.replace(f0=args.tip_force)
    return p


def _controller(args: argparse.Namespace) -> Any:
    from softpneu.controllers import Controller, ControllerError, GainError

    gains = _gains("--gain", args.gain)
    try:
        return Controller(args.controller, args.plant, gains)
    except ControllerError as e:
        raise CliError("--plant" if e.field == "plant" else "--controller", str(e)) from None
    except GainError as e:
        raise CliError("--gain", str(e)) from None


def _json_default(o: Any) -> Any:
    if isinstance(o, float) and not math.isfinite(o):
        return str(o)
    raise TypeError(type(o))


def _clean(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (v if not (isinstance(v, float) and not math.isfinite(v)) else str(v)) for k, v in d.items()}


def cmd_simulate(args: argparse.Namespace) -> int:
    from softpneu.equilibrium import SetpointError
    from softpneu.simulate import SimulationError, simulate

    _finite("--setpoint", args.setpoint)
    _finite("--setpoint-gamma", args.setpoint_gamma)
    _finite("--duration", args.duration, positive=True)
    _finite("--rate", args.rate, positive=True)
    params = _params(args)
    ctrl = _controller(args)
    try:
        res = simulate(params, ctrl, (args.setpoint, args.setpoint_gamma), args.duration, plant=args.plant,
                       rate=args.rate, integrator=args.integrator)
    except SetpointError as e:
        raise CliError("--setpoint-gamma" if e.field == "gamma" else "--setpoint", e.message) from None
    except SimulationError as e:
        flag = {"duration": "--duration", "rate": "--rate", "integrator": "--integrator"}.get(e.field, "--set")
        raise CliError(flag, e.message) from None
    metrics = res.metrics()
    if args.out:
        if args.out.endswith(".json"):
            with open(args.out, "w") as fh:
                json.dump(dict(channels=list(res.channels), samples=res.data.tolist(), status=res.status,
                               metrics=_clean(metrics)), fh)
        elif args.out.endswith(".csv"):
            res.to_csv(args.out)
        else:
            raise CliError("--out", f"must end in .csv or .json, got {args.out!r}")
    summary = dict(controller=res.controller, plant=res.plant, status=res.status, message=res.message,
                   gains=res.gains, setpoint=dict(theta=args.setpoint, gamma=args.setpoint_gamma),
                   duration=args.duration, rate=args.rate, metrics=_clean(metrics))
    if args.json:
        print(json.dumps(summary, indent=2, default=_json_default))
    else:
        print(f"{res.controller} on the {res.plant} plant: {res.status} {res.message}".rstrip())
        for k, v in metrics.items():
            print(f"  {k:28s} {v:.6g}")
    return 0 if res.status == "completed" else 1


def cmd_reproduce(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from .figures import FIGURES, reproduce

    figs = list(FIGURES) if not args.figures or "all" in args.figures else args.figures
    for f in figs:
        if f not in FIGURES:
            raise CliError("figures", f"unknown figure {f!r} (known: {', '.join(FIGURES)}, all)")
    bar = tqdm(desc="reproduce", unit="run", file=sys.stderr, disable=args.quiet)
    written = reproduce(figs, args.out, progress=bar.update, total=lambda n: setattr(bar, "total", n))
    bar.close()
    for name, path in written.items():
        print(f"{name}: {path}")
    return 0


_CHECK_FLAGS = {"sigma0": "--sigma0", "c1": "--c1", "c2": "--c2", "setpoint": "--setpoint",
                "params": "--set", "actuator": "--set", "rate": "--set", "integrator": "--set"}


def cmd_check(args: argparse.Namespace) -> int:
    from softpneu.equilibrium import SetpointError
    from softpneu.stability import StabilityError, check

    for flag, v in (("--sigma0", args.sigma0), ("--c1", args.c1), ("--c2", args.c2)):
        _finite(flag, v)
    if args.sigma0 < 0:
        raise CliError("--sigma0", f"must not be negative, got {args.sigma0:g}")
    params = _params(args)
    ctrl = _controller(args)
    try:
        report = check(ctrl.name, args.plant, ctrl.gains, params, sigma0=args.sigma0, c1=args.c1, c2=args.c2,
                       setpoint=(args.setpoint, args.setpoint_gamma), local=not args.no_local)
    except SetpointError as e:
        raise CliError("--setpoint-gamma" if e.field == "gamma" else "--setpoint", e.message) from None
    except StabilityError as e:
        if e.field == "equilibrium":  # the local analysis found no fixed point: say so, exit 1
            print(f"softpneu check: no equilibrium for the local analysis: {e.message}", file=sys.stderr)
            return 1
        raise CliError(_CHECK_FLAGS.get(e.field, "--controller"), e.message) from None
    from .linear_cli import format_margins, linear_extras

    extra = linear_extras(args, ctrl, params)  # --bode, --margins (python-control)
    if args.json:
        print(json.dumps({**report.as_dict(), **extra}, indent=2, default=_json_default))
    else:
        print(report.summary() + ("\n" + format_margins(extra) if extra else ""))
    return 0 if report.holds else 1


def cmd_serve(args: argparse.Namespace) -> int:
    from .main import InsecureBindError, serve

    if not 0 < args.port < 65536:
        raise CliError("--port", f"must be between 1 and 65535, got {args.port}")
    if args.rt_priority is not None:
        if not 0 <= args.rt_priority <= 99:
            raise CliError("--rt-priority", f"must be between 0 and 99, got {args.rt_priority}")
        os.environ["SOFTPNEU_RT_PRIORITY"] = str(args.rt_priority)
    if args.loop is not None:
        os.environ["SOFTPNEU_LOOP"] = args.loop
    if args.rig_config is not None:
        from hardware.rigconfig import RigConfigError
        from hardware.rigconfig import load as load_rig_config

        try:
            load_rig_config(args.rig_config)  # refuse a bad file now, not at the first session
        except RigConfigError as e:
            raise CliError("--rig-config", f"{e.field}: {e.message}" if e.field != "config" else e.message) from None
        os.environ["SOFTPNEU_RIG_CONFIG"] = os.path.abspath(args.rig_config)
    try:
        serve(args.host, args.port, args.db, log_level=args.log_level)
    except InsecureBindError as e:
        raise CliError("--host", str(e)) from None
    return 0


def _common(p: argparse.ArgumentParser, setpoint_default: float = 0.5) -> None:
    p.add_argument("--plant", choices=("planar", "spatial"), default="planar")
    p.add_argument("--controller", required=True,
                   help="idapbc (16)/(63), backstepping (40), pid (44), smc (Fig. 5), regulator (Fig. 9)")
    p.add_argument("--gain", action="append", metavar="NAME=VALUE", help="a gain (repeatable)")
    p.add_argument("--preset", default="paper-sim", help="parameter preset (paper-sim, paper-sim-clipped, prototype)")
    p.add_argument("--set", action="append", metavar="PARAM=VALUE", help="a model parameter override (repeatable)")
    p.add_argument("--setpoint", type=float, default=setpoint_default, metavar="THETA", help="theta* (rad)")
    p.add_argument("--setpoint-gamma", type=float, default=0.0, metavar="GAMMA", help="gamma* (rad, spatial)")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="softpneu", description="Soft continuum pneumatic manipulators: simulate, control, compare.")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("simulate", help="run one closed loop and print its metrics")
    _common(s)
    s.add_argument("--duration", type=float, default=10.0, metavar="S")
    s.add_argument("--tip-force", type=float, default=None, metavar="F", help="tip force f0 (Section 5.1)")
    s.add_argument("--rate", type=float, default=1000.0, metavar="HZ", help="control rate")
    s.add_argument("--integrator", choices=("ros2", "rk4"), default="ros2")
    s.add_argument("--out", metavar="FILE", help="write every sample to FILE.csv or FILE.json")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    s.set_defaults(func=cmd_simulate)

    r = sub.add_parser("reproduce", help="the paper's simulation figures as PNG and a metrics table")
    r.add_argument("figures", nargs="*", metavar="FIG", help="fig2 fig3 fig4 fig5 or all (default)")
    r.add_argument("--out", default="figures", metavar="DIR")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_reproduce)

    c = sub.add_parser("check", help="stability conditions for a controller and gains (exit 1 if violated)")
    _common(c)
    c.add_argument("--sigma0", type=float, default=0.0, help="bound of the time-varying disturbance")
    c.add_argument("--c1", type=float, default=None, help="bound constant c1 (default: from the model)")
    c.add_argument("--c2", type=float, default=None, help="bound constant c2 (default: from the model)")
    c.add_argument("--no-local", action="store_true", help="skip the linearised closed-loop analysis")
    c.add_argument("--json", action="store_true")
    from .linear_cli import add_check_flags

    add_check_flags(c)  # --bode FILE.png, --margins (server/linear_cli.py)
    c.set_defaults(func=cmd_check)

    v = sub.add_parser("serve", help="the experiment server: REST API, live stream, run store")
    v.add_argument("--host", default="127.0.0.1", help="address to bind (loopback unless SOFTPNEU_TOKEN is set)")
    v.add_argument("--port", type=int, default=8000)
    v.add_argument("--db", default="experiments.db", metavar="PATH", help="SQLite file of the run store")
    v.add_argument("--log-level", default="info", choices=("critical", "error", "warning", "info", "debug"))
    v.add_argument("--loop", choices=("thread", "process"), default=None,
                   help="where real-time control loops run (default thread; SOFTPNEU_LOOP)")
    v.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="SCHED_FIFO priority 1..99 for real-time loops, best effort (SOFTPNEU_RT_PRIORITY)")
    v.add_argument("--rig-config", default=None, metavar="FILE",
                   help="TOML of the real rig for sessions with rig=serial (SOFTPNEU_RIG_CONFIG)")
    v.set_defaults(func=cmd_serve)

    from .rig_cli import add_rig_parser
    from .runs import add_runs_parser
    from .sweep_cli import add_identify_parser, add_sweep_parser

    add_sweep_parser(sub)  # softpneu sweep (server/sweep_cli.py)
    add_identify_parser(sub)  # softpneu identify RUN
    add_rig_parser(sub)  # softpneu rig check|clear (server/rig_cli.py)

    rs = sub.add_parser("runs", help="list, show, export, compare, delete, tag and annotate stored runs")
    add_runs_parser(rs.add_subparsers(dest="runs_command", required=True, metavar="SUBCOMMAND",
                                      parser_class=_Parser))
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return int(args.func(args))
    except CliError as e:
        print(f"softpneu {args.command}: error: {e}", file=sys.stderr)
        return 2
    except FieldError as e:  # softpneu runs: the message starts with the flag or argument
        print(f"softpneu {args.command} {getattr(args, 'runs_command', '')}".rstrip() + f": error: {e}",
              file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
