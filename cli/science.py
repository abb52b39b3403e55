"""``softpneu simulate | reproduce | check``: the science core (softpneu/) from the command line."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from .args import add_common, clean, controller_from, finite, json_default, params_from
from .errors import CliError

__all__ = ["add_science_parsers", "cmd_simulate", "cmd_reproduce", "cmd_check"]


def cmd_simulate(args: argparse.Namespace) -> int:
    from softpneu.equilibrium import SetpointError
    from softpneu.simulate import SimulationError, simulate

    finite("--setpoint", args.setpoint)
    finite("--setpoint-gamma", args.setpoint_gamma)
    finite("--duration", args.duration, positive=True)
    finite("--rate", args.rate, positive=True)
    params = params_from(args)
    ctrl = controller_from(args)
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
                               metrics=clean(metrics)), fh)
        elif args.out.endswith(".csv"):
            res.to_csv(args.out)
        else:
            raise CliError("--out", f"must end in .csv or .json, got {args.out!r}")
    summary = dict(controller=res.controller, plant=res.plant, status=res.status, message=res.message,
                   gains=res.gains, setpoint=dict(theta=args.setpoint, gamma=args.setpoint_gamma),
                   duration=args.duration, rate=args.rate, metrics=clean(metrics))
    if args.json:
        print(json.dumps(summary, indent=2, default=json_default))
    else:
        print(f"{res.controller} on the {res.plant} plant: {res.status} {res.message}".rstrip())
        for k, v in metrics.items():
            print(f"  {k:28s} {v:.6g}")
    return 0 if res.status == "completed" else 1


def cmd_reproduce(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from server.figures import FIGURES, reproduce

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
        finite(flag, v)
    if args.sigma0 < 0:
        raise CliError("--sigma0", f"must not be negative, got {args.sigma0:g}")
    params = params_from(args)
    ctrl = controller_from(args)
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
    if args.json:
        print(json.dumps(report.as_dict(), indent=2, default=json_default))
    else:
        print(report.summary())
    return 0 if report.holds else 1


def add_science_parsers(sub: Any) -> None:
    """``simulate``, ``reproduce`` and ``check``: the science core from the command line."""
    s = sub.add_parser("simulate", help="run one closed loop and print its metrics")
    add_common(s)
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
    add_common(c)
    c.add_argument("--sigma0", type=float, default=0.0, help="bound of the time-varying disturbance")
    c.add_argument("--c1", type=float, default=None, help="bound constant c1 (default: from the model)")
    c.add_argument("--c2", type=float, default=None, help="bound constant c2 (default: from the model)")
    c.add_argument("--no-local", action="store_true", help="skip the linearised closed-loop analysis")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_check)
