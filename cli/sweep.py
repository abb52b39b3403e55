"""``softpneu sweep`` and ``softpneu identify``: the command-line side of sweeps and system identification.

Bad input raises :class:`softpneu.cli.errors.CliError` naming the flag
(``--axis: axes.0.hi: reversed bounds ...``); the command line prints it and exits with 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from typing import Any

from softpneu.server.errors import FieldError

from .args import add_law_file, pairs
from .errors import CliError

__all__ = ["add_sweep_parser", "add_identify_parser", "parse_axis", "cmd_sweep", "cmd_identify"]

_FLAGS = {"axes": "--axis", "controller": "--controller", "controllers": "--controller", "plant": "--plant",
          "preset": "--preset", "params": "--set", "gains": "--gain", "setpoint": "--setpoint",
          "duration": "--duration", "plan": "--plan",
          "rate": "--rate", "method": "--design", "n": "--samples", "seed": "--seed",
          "uncertainty": "--uncertainty", "metrics": "--metric"}


def _bad(flag: str, message: str) -> CliError:
    return CliError(flag, message)


def parse_axis(text: str) -> dict[str, Any]:
    """``NAME=LO:HI[:NUM][:log]`` or ``NAME=V1,V2,...`` as an axis of a design specification."""
    name, sep, rest = text.partition("=")
    if not sep or not name.strip() or not rest.strip():
        raise _bad("--axis", f"expected NAME=LO:HI[:NUM][:log] or NAME=V1,V2,..., got {text!r}")
    name, rest = name.strip(), rest.strip()
    if ":" in rest:
        parts = rest.split(":")
        log = parts[-1].strip().lower() == "log"
        if log:
            parts = parts[:-1]
        if len(parts) not in (2, 3):
            raise _bad("--axis", f"{name}: expected LO:HI[:NUM][:log], got {rest!r}")
        try:
            lo, hi = float(parts[0]), float(parts[1])
            num = int(parts[2]) if len(parts) == 3 else None
        except ValueError:
            raise _bad("--axis", f"{name}: LO and HI must be numbers and NUM an integer, got {rest!r}") from None
        out: dict[str, Any] = dict(name=name, lo=lo, hi=hi)
        if num is not None:
            out["num"] = num
        if log:
            out["log"] = True
        return out
    values: list[Any] = []
    for v in rest.split(","):
        v = v.strip()
        if not v:
            raise _bad("--axis", f"{name}: an empty value in {rest!r}")
        try:
            values.append(float(v))
        except ValueError:
            values.append(v)
    return dict(name=name, values=values)


def _pairs(flag: str, items: Sequence[str] | None, numeric: bool) -> dict[str, Any]:
    return pairs(flag, items, numeric)


def build_spec(args: argparse.Namespace) -> dict[str, Any]:
    """The design specification of the command line's flags (validated later by the core)."""
    ctrls = [c.strip() for c in (args.controller or "idapbc").split(",") if c.strip()]
    spec: dict[str, Any] = dict(
        controller=ctrls[0] if len(ctrls) == 1 else ctrls, plant=args.plant, preset=args.preset,
        params=_pairs("--set", args.set, numeric=False), gains=_pairs("--gain", args.gain, numeric=True),
        setpoint=dict(theta=args.setpoint, gamma=args.setpoint_gamma), duration=args.duration, rate=args.rate,
        method=args.design, seed=args.seed, axes=[parse_axis(a) for a in args.axis or []],
        metrics=list(args.metric or []))
    if args.samples is not None:
        spec["n"] = args.samples
    if args.uncertainty:
        spec["uncertainty"] = _pairs("--uncertainty", args.uncertainty, numeric=True)
    if args.tip_force is not None:
        spec["params"]["f0"] = str(args.tip_force)
    if args.plan is not None:  # one plan for every point, in place of the setpoint and the duration
        from softpneu.plan import PlanError, load_plan

        try:
            spec["plan"] = load_plan(args.plan).as_dict()
        except PlanError as exc:
            raise _bad("--plan", str(exc)) from None
        for key, flag, default in (("setpoint", "--setpoint", 0.5), ("duration", "--duration", 10.0)):
            given = args.setpoint if key == "setpoint" else args.duration
            if given != default or (key == "setpoint" and args.setpoint_gamma != 0.0):
                raise _bad(flag, "the plan gives the setpoints and the duration: leave it out with --plan")
            del spec[key]
    return spec


def _design_error(exc: Any) -> CliError:
    flag = _FLAGS.get(str(exc.loc[0]), "--axis")
    if exc.loc[:2] == ("setpoint", "gamma"):
        flag = "--setpoint-gamma"
    return _bad(flag, str(exc))


def _stats(points: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
    """Per controller and metric: median, 5th and 95th percentile (nearest rank), over completed points."""
    import numpy as np

    out: dict[str, dict[str, dict[str, float]]] = {}
    for c in dict.fromkeys(p["controller"] for p in points):
        pts = [p for p in points if p["controller"] == c and p["status"] == "completed"]
        names = list(dict.fromkeys(k for p in pts for k in p["metrics"]))
        out[c] = {}
        for m in names:
            v = np.array([p["metrics"].get(m, math.nan) for p in pts], dtype=float)
            v = v[~np.isnan(v)]
            if v.size:  # +inf (a time never reached) sorts last: percentiles of the ordered values
                q = [float(np.sort(v)[min(v.size - 1, int(round(f * (v.size - 1))))]) for f in (0.05, 0.5, 0.95)]
                out[c][m] = dict(p5=q[0], median=q[1], p95=q[2], n=int(v.size))
    return out


def cmd_sweep(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from softpneu.design import DesignError, design_from_spec
    from softpneu.server.presets import load_presets
    from softpneu.server.sweeps import SweepBusy, SweepDB, run_sweep

    if args.threads is not None and args.threads < 1:
        raise _bad("--threads", f"must be at least 1, got {args.threads}")
    if args.chunk is not None and args.chunk < 1:
        raise _bad("--chunk", f"must be at least 1, got {args.chunk}")
    if args.keep_samples is not None and args.keep_samples < 1:
        raise _bad("--keep-samples", f"must be at least 1 (every N-th sample), got {args.keep_samples}")
    if args.scheduler is not None and "://" not in args.scheduler:
        raise _bad("--scheduler", f"must be an address like tcp://127.0.0.1:8786, got {args.scheduler!r}")
    if args.heatmap and not (args.x and args.y):
        raise _bad("--heatmap", "needs --x AXIS and --y AXIS")
    import os

    if args.resume is None and os.path.isfile(args.db):
        load_presets(args.db)
    if args.resume is not None:
        if not os.path.isfile(args.db):
            raise _bad("--db", f"no such file: {args.db}")
        load_presets(args.db)
        with SweepDB(args.db) as sdb:
            if sdb.get(args.resume) is None:
                raise _bad("--resume", f"no sweep {args.resume} in {args.db}")
        sid = args.resume
    else:
        spec = build_spec(args)
        try:
            design = design_from_spec(spec)
        except DesignError as exc:
            raise _design_error(exc) from None
        with SweepDB(args.db) as sdb:
            sid = sdb.create(spec, design, name=args.name or "", scheduler=args.scheduler, threads=args.threads,
                             samples_every=args.keep_samples)
    bar = tqdm(desc=f"sweep {sid}", unit="pt", file=sys.stderr, disable=args.quiet)

    def progress(row: dict[str, Any]) -> None:
        bar.total = row.get("total")
        bar.n = row.get("done") or 0
        bar.set_postfix(failed=row.get("failed") or 0, refresh=False)
        bar.refresh()

    try:
        row = run_sweep(args.db, sid, scheduler=args.scheduler, threads=args.threads, chunk=args.chunk,
                        retry_failed=args.retry_failed, progress=progress)
    except SweepBusy as exc:
        raise _bad("--resume", str(exc)) from None
    except KeyboardInterrupt:
        bar.close()
        print(f"sweep {sid} interrupted; resume it with: softpneu sweep --resume {sid} --db {args.db}",
              file=sys.stderr)
        return 130
    finally:
        bar.close()
    with SweepDB(args.db) as sdb:
        points = sdb.points(sid)
    stats = _stats(points)
    plot_metric = args.plot_metric or _default_metric(row, points)
    written = []
    if args.heatmap or args.distribution:
        from softpneu.server.sweep_plots import PlotError, distribution_png, heatmap_png

        try:
            if args.heatmap:
                with open(args.heatmap, "wb") as fh:
                    fh.write(heatmap_png(row, points, args.x, args.y, plot_metric))
                written.append(args.heatmap)
            if args.distribution:
                with open(args.distribution, "wb") as fh:
                    fh.write(distribution_png(row, points, plot_metric))
                written.append(args.distribution)
        except PlotError as exc:
            raise _bad({"x": "--x", "y": "--y", "metric": "--plot-metric"}[exc.field], exc.message) from None
    if args.json:
        from softpneu.server.store import jsonsafe

        print(json.dumps(jsonsafe(dict(sweep=row, stats=stats, plots=written)), indent=2))
    else:
        rate = row.get("sim_per_wall")
        print(f"sweep {sid}: {row['status']}, {row['done']}/{row['total']} points, {row['failed']} failed"
              + (f", {rate:.4g} simulated s per wall s" if rate else ""))
        for c, ms in stats.items():
            print(f"  {c}")
            for m, s in ms.items():
                print(f"    {m:28s} median {s['median']:.4g}  [p5 {s['p5']:.4g}, p95 {s['p95']:.4g}]  n={s['n']}")
        fails = [p for p in points if p["status"] == "failed"]
        for p in fails[:5]:
            print(f"  failed point {p['index']} {json.dumps(p['inputs'])}: {p['error']}")
        if len(fails) > 5:
            print(f"  ... and {len(fails) - 5} more failed points")
        for w in written:
            print(f"wrote {w}")
    return 0 if row["status"] == "completed" else 1


def _default_metric(row: dict[str, Any], points: list[dict[str, Any]]) -> str:
    kept = (row.get("design") or {}).get("metrics") or []
    if kept:
        return kept[0]
    return "theta_vibration"


def add_sweep_parser(sub: Any) -> None:
    s = sub.add_parser("sweep", help="a design of closed-loop runs (grid, random, Latin hypercube, Monte Carlo)")
    add_law_file(s)
    s.add_argument("--controller", default="idapbc", metavar="NAME[,NAME...]",
                   help="one law, or several separated by commas (a controller axis)")
    s.add_argument("--plant", choices=("planar", "spatial"), default="planar")
    s.add_argument("--preset", default="paper-sim", help="parameter preset (also one stored in --db)")
    s.add_argument("--set", action="append", metavar="PARAM=VALUE", help="a fixed parameter override (repeatable)")
    s.add_argument("--gain", action="append", metavar="NAME=VALUE", help="a fixed gain (repeatable)")
    s.add_argument("--tip-force", type=float, default=None, metavar="F", help="tip force f0")
    s.add_argument("--setpoint", type=float, default=0.5, metavar="THETA")
    s.add_argument("--setpoint-gamma", type=float, default=0.0, metavar="GAMMA")
    s.add_argument("--duration", type=float, default=10.0, metavar="S", help="simulated seconds per point")
    s.add_argument("--rate", type=float, default=1000.0, metavar="HZ")
    s.add_argument("--plan", default=None, metavar="FILE",
                   help="one plan (.json or .toml) for every point, in place of --setpoint and --duration")
    s.add_argument("--design", choices=("grid", "random", "lhs", "montecarlo"), default="grid")
    s.add_argument("--axis", action="append", metavar="NAME=LO:HI[:NUM][:log]|NAME=V1,V2",
                   help="a varied parameter, gain, setpoint (theta, gamma) or controller (repeatable)")
    s.add_argument("--samples", type=int, default=None, metavar="N",
                   help="points of a random, lhs or montecarlo design")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--uncertainty", action="append", metavar="PARAM=FRACTION",
                   help="montecarlo: PARAM uniform in nominal*(1 +- FRACTION) (repeatable)")
    s.add_argument("--metric", action="append", metavar="NAME", help="a metric to keep (repeatable; default all)")
    s.add_argument("--keep-samples", type=int, default=None, metavar="EVERY",
                   help="also store every EVERY-th sample of each point")
    s.add_argument("--db", default="experiments.db", metavar="PATH")
    s.add_argument("--name", default=None, help="a label stored with the sweep")
    s.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="run on this Dask scheduler")
    s.add_argument("--threads", type=int, default=None, metavar="N", help="local threads (default all cores)")
    s.add_argument("--chunk", type=int, default=None, metavar="N", help="points per batch or Dask task")
    s.add_argument("--resume", type=int, default=None, metavar="ID", help="run the unfinished points of sweep ID")
    s.add_argument("--retry-failed", action="store_true", help="with --resume: run the failed points again")
    s.add_argument("--heatmap", metavar="FILE.png", help="heat map of --plot-metric over --x and --y")
    s.add_argument("--x", metavar="AXIS")
    s.add_argument("--y", metavar="AXIS")
    s.add_argument("--distribution", metavar="FILE.png", help="distribution of --plot-metric per controller")
    s.add_argument("--plot-metric", metavar="NAME", help="metric of the plots (default: the first kept)")
    s.add_argument("--json", action="store_true")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_sweep)


# -- identify -------------------------------------------------------------------------------------------
def cmd_identify(args: argparse.Namespace) -> int:
    import os

    from softpneu.identify import IdentifyError
    from softpneu.server.identify_run import identify_stored_run
    from softpneu.server.presets import save_preset

    if not os.path.isfile(args.db):
        raise _bad("--db", f"no such file: {args.db}")
    fit = [f.strip() for f in (args.fit or "k,D0,V0,delta_e").split(",") if f.strip()]
    try:
        report = identify_stored_run(args.db, args.run, fit, channels=args.channels, every=args.every,
                                     max_seconds=args.max_seconds)
    except IdentifyError as exc:
        flags = {"fit": "--fit", "channels": "--channels", "every": "--every", "max_seconds": "--max-seconds"}
        raise _bad(flags.get(exc.field, "RUN"),
                   exc.message) from None
    except FieldError as exc:
        raise _bad("RUN", exc.msg) from None
    from softpneu.server.identify_run import store_identify_result
    from softpneu.server.store import Store

    store = Store(args.db)  # the result is kept with the run: an "identify" event (estimates, intervals, method)
    store.start()
    try:
        store_identify_result(store, args.run, report)
    finally:
        store.stop()
    saved = None
    if args.save_preset:
        if report["status"] != "identified":
            print(f"softpneu identify: not saving preset {args.save_preset}: {report['status']}", file=sys.stderr)
        else:
            try:
                save_preset(args.db, args.save_preset, report["params_fitted"], source=f"identify run {args.run}")
            except FieldError as exc:
                raise _bad("--save-preset", exc.msg) from None
            saved = args.save_preset
    out = {k: v for k, v in report.items() if k != "params_fitted"}
    out["saved_preset"] = saved
    if args.json:
        from softpneu.server.store import jsonsafe

        print(json.dumps(jsonsafe(out), indent=2))
    else:
        print(f"run {args.run}: {report['status']} ({report['message']})")
        print(f"  {'param':10s} {'initial':>12s} {'estimate':>12s} {'+- (1 sigma)':>14s} {'rel':>8s} "
              f"{'95 % interval':>27s}")
        for e in report["estimates"]:
            est = "-" if e["estimate"] is None else f"{e['estimate']:.6g}"
            sd = "-" if e["std"] is None else f"{e['std']:.3g}"
            rel = "-" if e["rel_std"] is None else f"{100 * e['rel_std']:.2g}%"
            ci = e.get("interval")
            ci_s = "-" if not ci else _interval_text(ci)
            flag = "" if e["identifiable"] else "  unidentifiable"
            print(f"  {e['name']:10s} {e['initial']:12.6g} {est:>12s} {sd:>14s} {rel:>8s} {ci_s:>27s}{flag}")
        if report.get("interval_method"):
            print(f"  interval: {report['interval_method']}")
        cov = report.get("coverage") or {}
        if cov:
            measured = "; ".join(f"{where}: " + ", ".join(f"{k} {v}" for k, v in row.items() if k != "where")
                                 for where, row in (cov.get("measured") or {}).items())
            print(f"  coverage check (truth inside the 95 % interval, in seeded step tests): {measured}; "
                  f"{'applies to this fit' if cov.get('applies') else 'does NOT apply'}: {cov.get('note', '')}")
        print(f"  residual RMS (weighted) {report['residual_rms']:.4g} (initial {report['initial_rms']:.4g}); "
              f"per channel: " + ", ".join(f"{k} {v:.3g}" for k, v in report["channel_rms"].items()))
        cmp_ = report.get("comparison")
        if cmp_:
            print("  re-simulated closed loop, measured vs run params vs fitted params:")
            for m, row in cmp_["metrics"].items():
                print(f"    {m:28s} {_fmt(row['measured'])} {_fmt(row['run_params'])} {_fmt(row['fitted'])}")
            print(f"    theta RMS error vs measured: run params {cmp_['theta_rms']['run_params']:.3g}, "
                  f"fitted {cmp_['theta_rms']['fitted']:.3g} rad")
        if saved:
            print(f"saved preset {saved} in {args.db}")
    return 0 if report["status"] == "identified" else 1


def _interval_text(ci: list[float]) -> str:
    """``[lo, hi]`` with enough digits that the two ends differ (a narrow interval needs more than 6)."""
    import math

    lo, hi = ci
    mid, half = (abs(lo) + abs(hi)) / 2, abs(hi - lo) / 2
    digits = 6 if half <= 0 or mid <= 0 else min(12, max(6, math.ceil(math.log10(mid / half)) + 2))
    return f"[{lo:.{digits}g}, {hi:.{digits}g}]"


def _fmt(v: Any) -> str:
    return f"{v:12.5g}" if isinstance(v, (int, float)) and v is not None else f"{str(v):>12s}"


def add_identify_parser(sub: Any) -> None:
    s = sub.add_parser("identify", help="fit model parameters to a stored run (least squares)")
    add_law_file(s)
    s.add_argument("run", type=int, metavar="RUN", help="run id in --db")
    s.add_argument("--fit", default=None, metavar="P,P,...",
                   help="parameters to fit: k, D0, D1, V0, delta_e (exhaust outflow), exhaust_C, valve_C0")
    s.add_argument("--channels", default=None, metavar="a,b", help="measured channels fitted (default theta, P1, ...)")
    s.add_argument("--every", type=int, default=None, metavar="N", help="fit every N-th sample (default: ~2000 points)")
    s.add_argument("--max-seconds", type=float, default=None, metavar="S", help="fit only the first S seconds")
    s.add_argument("--save-preset", default=None, metavar="NAME", help="store the fitted parameters as preset NAME")
    s.add_argument("--db", default="experiments.db", metavar="PATH")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_identify)
