"""``softpneu simulate | reproduce | check``: the science core (softpneu/) from the command line."""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

from .args import add_common, add_law_file, clean, controller_from, finite, json_default, params_from
from .errors import CliError

__all__ = ["add_science_parsers", "cmd_simulate", "cmd_reproduce", "cmd_check"]


def _plan_arg(args: argparse.Namespace) -> Any:
    """The ``--plan`` file, which replaces ``--setpoint``, ``--setpoint-gamma`` and ``--duration``."""
    from softpneu.plan import PlanError, load_plan

    if args.plan is None:
        return None
    for flag, value in (("--setpoint", args.setpoint), ("--setpoint-gamma", args.setpoint_gamma),
                        ("--duration", args.duration)):
        if value is not None:
            raise CliError(flag, "the plan gives the setpoints and the duration: leave it out with --plan")
    try:
        return load_plan(args.plan)
    except PlanError as e:
        raise CliError("--plan", str(e)) from None


def cmd_simulate(args: argparse.Namespace) -> int:
    from softpneu.equilibrium import SetpointError
    from softpneu.metrics import plan_step_metrics
    from softpneu.plan import PlanError
    from softpneu.simulate import SimulationError, simulate

    plan = _plan_arg(args)
    setpoint = (0.5 if args.setpoint is None else args.setpoint, args.setpoint_gamma or 0.0)
    duration = 10.0 if args.duration is None else args.duration
    finite("--setpoint", setpoint[0])
    finite("--setpoint-gamma", setpoint[1])
    finite("--duration", duration, positive=True)
    finite("--rate", args.rate, positive=True)
    params = params_from(args)
    ctrl = controller_from(args)
    try:
        if plan is not None:
            res = simulate(params, ctrl, plan=plan, plant=args.plant, rate=args.rate, integrator=args.integrator)
        else:
            res = simulate(params, ctrl, setpoint, duration, plant=args.plant, rate=args.rate,
                           integrator=args.integrator)
    except PlanError as e:
        raise CliError("--plan", str(e)) from None
    except SetpointError as e:
        raise CliError("--setpoint-gamma" if e.field == "gamma" else "--setpoint", e.message) from None
    except SimulationError as e:
        flag = {"duration": "--duration", "rate": "--rate", "integrator": "--integrator"}.get(e.field, "--set")
        raise CliError(flag, e.message) from None
    metrics = res.metrics()
    steps = plan_step_metrics(res, plan, times=res.meta["step_times"]) if plan is not None else None
    if args.out:
        if args.out.endswith(".json"):
            with open(args.out, "w") as fh:
                json.dump(dict(channels=list(res.channels), samples=res.data.tolist(), status=res.status,
                               metrics=clean(metrics), steps=[clean(m) for m in steps or []]), fh)
        elif args.out.endswith(".csv"):
            res.to_csv(args.out)
        else:
            raise CliError("--out", f"must end in .csv or .json, got {args.out!r}")
    summary = dict(controller=res.controller, plant=res.plant, status=res.status, message=res.message,
                   gains=res.gains, setpoint=dict(theta=setpoint[0], gamma=setpoint[1]),
                   duration=duration, rate=args.rate, metrics=clean(metrics))
    if plan is not None:
        summary.update(setpoint=dict(zip(("theta", "gamma"), plan.first_setpoint, strict=True)),
                       duration=plan.duration, plan=plan.as_dict(), steps=[clean(m) for m in steps or []])
    if args.json:
        print(json.dumps(summary, indent=2, default=json_default))
    else:
        print(f"{res.controller} on the {res.plant} plant: {res.status} {res.message}".rstrip())
        for k, v in metrics.items():
            print(f"  {k:28s} {v:.6g}")
        for m in steps or []:
            print(f"  step {m['step']} at {m['at']:g} s ({m['kind']})")
            for k, v in m.items():
                if k not in ("step", "at", "kind"):
                    print(f"    {k:26s} {v:.6g}")
    return 0 if res.status == "completed" else 1


def cmd_reproduce(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from softpneu.server.figures import FIGURES, reproduce

    figs = list(FIGURES) if not args.figures or "all" in args.figures else args.figures
    for f in figs:
        if f not in FIGURES:
            raise CliError("figures", f"unknown figure {f!r} (known: {', '.join(FIGURES)}, all)")
    figs, store = check_rig_args(args.rig, None if figs == list(FIGURES) else figs, args.db, args.out)
    bar = tqdm(desc="reproduce", unit="run", file=sys.stderr, disable=args.quiet)
    written = reproduce(figs, args.out, progress=bar.update, total=lambda n: setattr(bar, "total", n),
                        rig=args.rig, store_path=store)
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
    from .linear import format_margins, linear_extras

    extra = linear_extras(args, ctrl, params)  # --bode, --margins (python-control)
    if args.json:
        print(json.dumps({**report.as_dict(), **extra}, indent=2, default=json_default))
    else:
        print(report.summary() + ("\n" + format_margins(extra) if extra else ""))
    return 0 if report.holds else 1


def add_science_parsers(sub: Any) -> None:
    """``simulate``, ``reproduce`` and ``check``: the science core from the command line."""
    s = sub.add_parser("simulate", help="run one closed loop and print its metrics")
    add_common(s, setpoint_default=None, gamma_default=None)  # None: not given (0.5, 0); --plan replaces them
    add_law_file(s)
    s.add_argument("--duration", type=float, default=None, metavar="S", help="simulated seconds (default 10)")
    s.add_argument("--plan", default=None, metavar="FILE",
                   help="an experiment plan (.json or .toml: steps, ramps, sines, disturbances) instead of "
                        "--setpoint and --duration")
    s.add_argument("--tip-force", type=float, default=None, metavar="F", help="tip force f0 (Section 5.1)")
    s.add_argument("--rate", type=float, default=1000.0, metavar="HZ", help="control rate")
    s.add_argument("--integrator", choices=("ros2", "rk4"), default="ros2")
    s.add_argument("--out", metavar="FILE", help="write every sample to FILE.csv or FILE.json")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    s.set_defaults(func=cmd_simulate)

    r = sub.add_parser("reproduce", help="the paper's simulation figures as PNG and a metrics table")
    r.add_argument("figures", nargs="*", metavar="FIG", help="fig2 .. fig9 or all (default)")
    r.add_argument("--out", default="figures", metavar="DIR")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--rig", default="sim", help="sim (default) or emulator: the experiments fig6-fig9 "
                   "through the hardware path in real time, each stored as a run")
    r.add_argument("--db", default=None, metavar="FILE", help="run store of --rig emulator (default DIR/runs.sqlite)")
    r.set_defaults(func=cmd_reproduce)

    c = sub.add_parser("check", help="stability conditions for a controller and gains (exit 1 if violated)")
    add_common(c)
    add_law_file(c)
    c.add_argument("--sigma0", type=float, default=0.0, help="bound of the time-varying disturbance")
    c.add_argument("--c1", type=float, default=None, help="bound constant c1 (default: from the model)")
    c.add_argument("--c2", type=float, default=None, help="bound constant c2 (default: from the model)")
    c.add_argument("--no-local", action="store_true", help="skip the linearised closed-loop analysis")
    c.add_argument("--json", action="store_true")
    from .linear import add_check_flags

    add_check_flags(c)  # --bode FILE.png, --margins (cli/linear.py)
    c.set_defaults(func=cmd_check)


def check_rig_args(rig: str, figures: list[str] | None, db: str | None, out_dir: str) -> tuple[list[str], str | None]:
    """The figures and the run store of ``softpneu reproduce --rig``; :class:`CliError` names the flag.

    Without figures the simulator reproduces every figure and the emulator the experiments.
    """
    from softpneu.scenarios import EXPERIMENTS
    from softpneu.server.figures import FIGURES, RIGS

    if rig not in RIGS:
        raise CliError("--rig", f"must be one of {', '.join(RIGS)}, got {rig!r}")
    if rig == "sim":
        if db is not None:
            raise CliError("--db", "only --rig emulator stores runs")
        return list(figures or FIGURES), None
    figs = list(figures or EXPERIMENTS)
    off = [f for f in figs if f not in EXPERIMENTS]
    if off:
        raise CliError("figures", f"{off[0]} is a simulation of Section 5.1; --rig emulator runs the "
                                  f"experiments ({', '.join(EXPERIMENTS)})")
    return figs, db or os.path.join(out_dir, "runs.sqlite")
