"""``softpneu experiment PLAN``: a plan for one or more controllers over N trials, stored as runs.

Runs in this process on the store file (``--db``, safe beside a running server) through the same
session machinery as the server (:mod:`softpneu.server.experiments`). A first Ctrl-C pauses the running
trial (commands to zero, the law frozen, the plan's clock stopped) and asks whether to resume or
abort; a second Ctrl-C aborts (bluesky's way).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from typing import Any

from .args import add_law_file, pairs
from .errors import CliError

__all__ = ["add_experiment_parser", "cmd_experiment"]


def _controllers(args: argparse.Namespace) -> list[dict[str, Any]]:
    names = [n.strip() for n in args.controller.split(",") if n.strip()]
    if not names:
        raise CliError("--controller", "give one or more controllers, e.g. idapbc,pid")
    gains: dict[str, dict[str, float]] = {n: {} for n in names}
    for key, value in pairs("--gain", args.gain).items():
        law, sep, name = key.rpartition(":")
        targets = [law] if sep else names
        if sep and law not in gains:
            raise CliError("--gain", f"{key}: {law} is not one of the controllers ({', '.join(names)})")
        try:
            v = float(value)
        except ValueError:
            raise CliError("--gain", f"{key}={value}: not a number") from None
        for t in targets:
            gains[t][name] = v
    return [dict(controller=n, gains=gains[n]) for n in names]


_FLAGS = {"plan": "PLAN", "controllers": "--controller", "trials": "--trials", "order": "--order", "seed": "--seed",
          "rig": "--rig", "plant": "--plant", "preset": "--preset", "params": "--set", "rate": "--rate",
          "realtime": "--realtime", "rest": "--rest", "name": "--name"}


def cmd_experiment(args: argparse.Namespace) -> int:
    from pydantic import ValidationError
    from tqdm import tqdm

    from softpneu.plan import PlanError, load_plan
    from softpneu.server.config import LabConfig
    from softpneu.server.errors import FieldError
    from softpneu.server.experiments import ExperimentIn, Experiments, build_experiment
    from softpneu.server.manager import SessionManager
    from softpneu.server.rigs import default_rig_kinds
    from softpneu.server.store import Store, StoreError

    try:
        plan = load_plan(args.plan)
    except PlanError as e:
        raise CliError("PLAN", str(e)) from None
    body = dict(plan=plan.as_dict(), controllers=_controllers(args), trials=args.trials, order=args.order,
                seed=args.seed, rig=args.rig, plant=args.plant, preset=args.preset,
                params=pairs("--set", args.set), rate=args.rate, realtime=args.realtime or None, rest=args.rest,
                name=args.name or os.path.basename(args.plan))
    try:
        req = ExperimentIn.model_validate(body)
    except ValidationError as e:
        err = e.errors()[0]
        loc = err.get("loc", ())
        raise CliError(_FLAGS.get(str(loc[0]) if loc else "", "PLAN"), str(err.get("msg"))) from None
    config = LabConfig.from_env(db=args.db, rig_config=os.path.abspath(args.rig_config) if args.rig_config else None,
                                max_realtime=max(1, os.cpu_count() or 1))
    rigs = default_rig_kinds(config)
    try:
        exp = build_experiment(req, rigs)
    except FieldError as e:
        where = e.loc[1] if len(e.loc) > 1 else "PLAN"
        raise CliError(_FLAGS.get(str(where), "PLAN"), f"{'.'.join(map(str, e.loc[1:]))}: {e.msg}") from None
    try:
        store = Store(args.db)
        store.start()
    except (StoreError, OSError) as e:
        raise CliError("--db", str(e)) from None
    sessions = SessionManager(store, config)
    experiments = Experiments(store, sessions, rigs)
    bar = tqdm(total=exp.total, desc=f"experiment ({len(req.controllers)} x {req.trials})", unit="trial",
               file=sys.stderr, disable=args.quiet)
    interrupts = {"n": 0}
    answers: list[str] = []

    def on_sigint(signum: int, frame: Any) -> None:
        interrupts["n"] += 1
        s = exp.current
        if interrupts["n"] >= 2 or s is None:
            exp.stop()
            return
        try:
            s.pause()
        except Exception:  # noqa: BLE001 - not running (between trials): the next one is asked about
            pass
        # ask at once (the answer is read in a thread: a second Ctrl-C must still end the wait)
        threading.Thread(target=lambda: answers.append(_ask()), daemon=True).start()

    old = signal.signal(signal.SIGINT, on_sigint)
    try:
        experiments.start(exp, on_trial=lambda e, s: bar.update(1))
        while not exp.wait(0.2):
            if answers:
                answer = answers.pop(0)
                if answer == "resume" and not exp._stop.is_set():
                    interrupts["n"] = 0
                    s = exp.current
                    if s is not None and s.paused:
                        try:
                            s.resume()
                        except Exception:  # noqa: BLE001 - it ended meanwhile
                            pass
                else:
                    exp.stop()
    finally:
        signal.signal(signal.SIGINT, old)
        bar.close()
        sessions.shutdown()
        result = store.experiment(exp.id)
        store.stop()
    if args.json:
        print(json.dumps(result, indent=2, default=str))
    else:
        _summary(result)
    return 0 if result and result["status"] == "completed" else 1


def _ask() -> str:
    print("\nsoftpneu experiment: paused (valves closed). [r]esume or [a]bort? ", end="", file=sys.stderr, flush=True)
    try:
        line = sys.stdin.readline()
    except (OSError, KeyboardInterrupt):
        return "abort"
    return "resume" if line.strip().lower() in ("r", "resume") else "abort"


def _summary(exp: dict[str, Any] | None) -> None:
    if exp is None:
        return
    print(f"experiment {exp['id']} ({exp.get('name') or ''}): {exp['status']}, {len(exp['runs'])} runs")
    for g in exp["per_controller"]:
        print(f"  {g['controller']} {json.dumps(g['gains'])}: {g['completed']}/{g['trials']} completed, "
              f"runs {','.join(map(str, g['runs']))}")
        for name, st in g["metrics"].items():
            if st.get("n"):
                sd = st["sd"] if st["sd"] is not None else float("nan")
                print(f"    {name:26s} mean {st['mean']:.6g}  sd {sd:.3g}  min {st['min']:.6g}  max {st['max']:.6g}")


def add_experiment_parser(sub: Any) -> None:
    e = sub.add_parser("experiment", help="a plan for one or more controllers over N trials, stored as runs")
    add_law_file(e)
    e.add_argument("plan", metavar="PLAN", help="the plan (.json or .toml; docs/plans.md)")
    e.add_argument("--controller", required=True, metavar="NAME[,NAME...]", help="the controllers to compare")
    e.add_argument("--gain", action="append", metavar="[CONTROLLER:]NAME=VALUE",
                   help="a gain (of every controller that has it, or of the one named; repeatable)")
    e.add_argument("--trials", type=int, default=1, metavar="N", help="trials per controller (default 1)")
    e.add_argument("--order", choices=("sequential", "random"), default="sequential",
                   help="each controller's trials in turn, or round by round in a seeded random order")
    e.add_argument("--seed", type=int, default=None, metavar="N", help="seed of the random order")
    e.add_argument("--rig", default="sim", help="sim (default), emulator or serial (with --rig-config)")
    e.add_argument("--rig-config", default=None, metavar="FILE", help="the serial rig's TOML")
    e.add_argument("--plant", choices=("planar", "spatial"), default="planar")
    e.add_argument("--preset", default=None, help="parameter preset (default: the rig's)")
    e.add_argument("--set", action="append", metavar="PARAM=VALUE", help="a model parameter override (repeatable)")
    e.add_argument("--rate", type=float, default=None, metavar="HZ", help="control rate (default: the rig's)")
    e.add_argument("--realtime", action="store_true", help="pace the sim rig by the wall clock (hardware always is)")
    e.add_argument("--rest", type=float, default=30.0, metavar="S",
                   help="longest rest between trials on a hardware rig (valves closed until at rest)")
    e.add_argument("--name", default=None, help="the experiment's name (default: the plan's file name)")
    e.add_argument("--db", default="experiments.db", metavar="PATH", help="SQLite file of the run store")
    e.add_argument("--json", action="store_true", help="print the experiment (trials, statistics) as JSON")
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=cmd_experiment)
