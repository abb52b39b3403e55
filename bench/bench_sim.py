"""Simulation speed, side by side in one run: compiled loop, SciPy baseline, batch mode.

Measures, on this machine and in one process (the machine is noisy: read the ratios):

* simulated seconds per wall second of :func:`softpneu.simulate.simulate` for the planar
  law (16) with n = 3, the 3D law (63) and the planar law with n = 10, at 1 kHz over 20 s,
  with both integrators (``ros2``, ``rk4``); best and median of ``--repeats`` runs;
* the same closed loops in plain numpy + ``scipy.integrate.solve_ivp``
  (``bench/baseline_solve_ivp.py``) over ``--baseline-duration`` seconds, extrapolated
  as simulated seconds per wall second, and their agreement with ``simulate``
  (max |theta_fast(t) - theta_baseline(t)| and the final-state difference);
* the aggregate throughput of :func:`softpneu.batch.simulate_batch` for 64 and 256 runs,
  parallel and serial.

JIT compilation is excluded: every kernel is called once before it is timed (the
compile/cache-load time of that first call is printed separately).

First, the new tick kernel against the old one (commit 873eb56), side by side in this process
(``bench/bench_kernel.py``: interleaved repeats, ratios with their spread, cost per tick against
the operation count, batch scaling, Stepper overhead, memory per run).

    python bench/bench_sim.py                 # the kernel comparison (~10 min), then the rest (3-4 min)
    python bench/bench_sim.py --kernel-only   # only the kernel comparison
    python bench/bench_sim.py --quick         # shorter runs
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import baseline_solve_ivp as B  # noqa: E402

from softpneu.batch import parallel_backend, simulate_batch  # noqa: E402
from softpneu.controllers import Controller  # noqa: E402
from softpneu.params import preset  # noqa: E402
from softpneu.simulate import simulate  # noqa: E402

CASES = {
    # name: (label, params, plant, setpoint, target x real time for ros2)
    "planar": ("planar (16), n=3", preset("paper-sim").replace(f0=2.0), "planar", (0.5, 0.0), 500.0),
    "spatial": ("3D (63), n=3", preset("paper-sim").replace(f0=2.0), "spatial", (0.5, 0.3), 200.0),
    "planar-n10": ("planar (16), n=10", preset("paper-sim").replace(f0=2.0, n=10), "planar", (0.5, 0.0), None),
}
# solve_ivp settings of the baseline per case: the n = 3 chains are mildly stiff (fastest
# mode ~7.6e3 1/s) and an explicit DOP853 is fastest at these tolerances; n = 10 has
# modes at ~4.6e6 1/s (damping over tiny inertias) and needs an implicit method.
BASELINE_METHOD = {"planar": "DOP853", "spatial": "DOP853", "planar-n10": "Radau"}
RTOL, ATOL = 1e-8, 1e-10


def timed(fn: Callable[[], object], repeats: int) -> tuple[float, float, object]:
    """Best and median wall time of ``repeats`` calls, and the last result."""
    times = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times), out


def fmt_x(v: float | None) -> str:
    if v is None:
        return "-"
    if v >= 100:
        return f"{v:,.0f}"
    if v >= 1:
        return f"{v:.1f}"
    return f"{v:.3g}"


def machine() -> str:
    import numba

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{cpu}, {os.cpu_count()} logical CPUs; Python {platform.python_version()}, numpy {np.__version__}, "
            f"numba {numba.__version__} (threading layer: {parallel_backend()}, {numba.get_num_threads()} threads)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per compiled run")
    ap.add_argument("--rk4-n10-duration", type=float, default=0.02,
                    help="rk4 needs ~9000 sub-steps per tick at n = 10: time this much and extrapolate")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--baseline-duration", type=float, default=2.0)
    ap.add_argument("--full-baseline", action="store_true",
                    help="also run the planar baseline over the full duration (about a minute)")
    ap.add_argument("--batch", default="64,256", help="batch sizes")
    ap.add_argument("--batch-duration", type=float, default=20.0)
    ap.add_argument("--quick", action="store_true", help="2 s runs, 0.5 s baselines, batches of 64")
    ap.add_argument("--json", help="write the raw numbers here")
    ap.add_argument("--kernel-only", action="store_true", help="only the new-vs-old kernel comparison")
    ap.add_argument("--skip-kernel", action="store_true", help="skip the new-vs-old kernel comparison")
    ap.add_argument("--plot", help="PNG of the cost per tick against n (kernel comparison)")
    a = ap.parse_args(argv)
    if not a.skip_kernel:
        import bench_kernel

        kargs = ["--quick"] if a.quick else ["--duration", str(a.duration), "--repeats", str(a.repeats)]
        bench_kernel.main(kargs + (["--plot", a.plot] if a.plot else []))
        if a.kernel_only:
            return 0
    if a.quick:
        a.duration, a.baseline_duration, a.batch, a.batch_duration, a.repeats = 2.0, 0.5, "64", 2.0, 3
    raw: dict[str, object] = dict(machine=machine(), args=vars(a))
    print(f"# softpneu simulation benchmark\n\n{raw['machine']}\n")

    # -- warm-up: compile (or load from numba's cache) every kernel we time ------------------
    t0 = time.perf_counter()
    for _key, (_lbl, params, plant, sp, _t) in CASES.items():
        for integ in ("ros2", "rk4"):
            simulate(params, Controller("idapbc", plant), sp, 0.002, integrator=integ)
    for plant, sp in (("planar", (0.5, 0.0)), ("spatial", (0.5, 0.3))):
        for par in (True, False):
            simulate_batch(preset("paper-sim"), "idapbc", plant, {}, [sp, sp], 0.002, parallel=par)
    B.run(CASES["planar"][1], "planar", (0.5, 0.0), 0.002)
    warm = time.perf_counter() - t0
    print(f"Warm-up (JIT compile or cache load, excluded from every timing below): {warm:.1f} s\n")

    # -- compiled single runs ----------------------------------------------------------------
    single: dict[tuple[str, str], dict[str, float]] = {}
    for key, (_lbl, params, plant, sp, _t) in CASES.items():
        for integ in ("ros2", "rk4"):
            dur = a.rk4_n10_duration if (integ == "rk4" and params.n == 10) else a.duration
            reps = 3 if dur < a.duration else a.repeats
            ctrl = Controller("idapbc", plant)
            best, med, res = timed(lambda p=params, c=ctrl, s=sp, d=dur, i=integ: simulate(p, c, s, d, integrator=i),
                                   reps)
            single[(key, integ)] = dict(duration=dur, best=dur / best, median=dur / med,
                                        substeps=res.meta["substeps"], status=res.status)

    # -- the SciPy baseline and its agreement ------------------------------------------------
    base: dict[str, dict[str, object]] = {}
    base_runs: dict[str, B.BaselineResult] = {}
    for key, (_lbl, params, plant, sp, _t) in CASES.items():
        method = BASELINE_METHOD[key]
        r = base_runs[key] = B.run(params, plant, sp, a.baseline_duration, method=method, rtol=RTOL, atol=ATOL)
        entry: dict[str, object] = dict(method=method, duration=a.baseline_duration, wall=r.wall_time,
                                        xrt=a.baseline_duration / r.wall_time, nfev=r.nfev)
        K = 2 * params.n if plant == "spatial" else params.n
        for integ in ("ros2", "rk4"):
            dur = a.baseline_duration
            ref = r
            if integ == "rk4" and params.n == 10:  # compare on the short rk4 window
                dur = a.rk4_n10_duration
                ref = B.run(params, plant, sp, dur, method=method, rtol=RTOL, atol=ATOL)
            res = simulate(params, Controller("idapbc", plant), sp, dur, integrator=integ)
            xf = res.meta["final_state"]
            entry[integ] = dict(
                duration=dur,
                max_theta=float(np.max(np.abs(res["theta"] - ref.theta))),
                max_gamma=float(np.max(np.abs(res["gamma"] - ref.gamma))),
                final_q=float(np.max(np.abs(xf[:K] - ref.final_state[:K]))),
                final_theta=float(abs(xf[: params.n].sum() - ref.final_state[: params.n].sum())),
            )
        base[key] = entry
    full = None
    if a.full_baseline:
        params, plant, sp = CASES["planar"][1], "planar", (0.5, 0.0)
        r = B.run(params, plant, sp, a.duration, method="DOP853", rtol=RTOL, atol=ATOL)
        full = dict(duration=a.duration, wall=r.wall_time, xrt=a.duration / r.wall_time)
        for integ in ("ros2", "rk4"):
            res = simulate(params, Controller("idapbc", plant), sp, a.duration, integrator=integ)
            xf = res.meta["final_state"]
            full[integ] = dict(max_theta=float(np.max(np.abs(res["theta"] - r.theta))),
                               final_q=float(np.max(np.abs(xf[:3] - r.final_state[:3]))),
                               final_theta=float(abs(xf[:3].sum() - r.final_state[:3].sum())))

    # -- ros2 with sub-steps: what it takes to meet 1e-6 rad ---------------------------------
    sub: list[dict[str, float]] = []
    params, plant, sp = CASES["planar"][1], "planar", (0.5, 0.0)
    ref_theta, ref_final = base_runs["planar"].theta, base_runs["planar"].final_state
    for ns in (1, 2, 4, 16):
        ctrl = Controller("idapbc", plant)
        best, med, res = timed(lambda ns=ns, c=ctrl: simulate(params, c, sp, a.duration, substeps=ns), a.repeats)
        short = simulate(params, ctrl, sp, a.baseline_duration, substeps=ns)
        sub.append(dict(substeps=ns, best=a.duration / best, median=a.duration / med,
                        max_theta=float(np.max(np.abs(short["theta"] - ref_theta))),
                        final_theta=float(abs(short.meta["final_state"][:3].sum() - ref_final[:3].sum()))))

    # -- batch mode ---------------------------------------------------------------------------
    batch: list[dict[str, object]] = []
    sizes = [int(s) for s in a.batch.split(",") if s]
    rng = np.random.default_rng(0)
    for plant in ("planar", "spatial"):
        for R in sizes:
            if plant == "spatial" and R != sizes[0]:
                continue
            sps = np.column_stack([rng.uniform(0.2, 0.8, R), rng.uniform(-0.3, 0.3, R) if plant == "spatial"
                                   else np.zeros(R)])
            gains = [dict(kp=float(v)) for v in rng.uniform(0.3, 2.0, R)]
            params = preset("paper-sim").replace(f0=2.0)
            for par in (True, False):
                reps = 2 if R >= 256 else 3
                best, med, res = timed(lambda p=params, pl=plant, g=gains, s=sps, pr=par: simulate_batch(
                    p, "idapbc", pl, g, s, a.batch_duration, parallel=pr, check=False), reps)
                batch.append(dict(plant=plant, runs=R, parallel=res.parallel, threads=res.threads,
                                  best=res.sim_seconds / best, median=res.sim_seconds / med,
                                  kernel=res.throughput, failed=int(np.sum(~res.ok))))

    raw.update(single={f"{k[0]}/{k[1]}": v for k, v in single.items()}, baseline=base, full_baseline=full,
               ros2_substeps=sub, batch=batch)

    # -- report ---------------------------------------------------------------------------------
    print("## Single runs: simulated seconds per wall second (x real time), 1 kHz, idapbc, f0 = 2\n")
    print(f"Compiled: {a.duration:g} s runs, best / median of {a.repeats} (rk4 at n = 10: "
          f"{a.rk4_n10_duration:g} s, extrapolated). Baseline: numpy + solve_ivp (rtol {RTOL:g}, atol {ATOL:g}), "
          f"one {a.baseline_duration:g} s run, extrapolated.\n")
    print("| case | integrator | sub-steps/tick | x real time (best) | (median) | target | baseline method | "
          "baseline x real time | speed-up vs baseline |")
    print("|---|---|---|---|---|---|---|---|---|")
    for key, (lbl, _params, _plant, _sp, target) in CASES.items():
        b = base[key]
        for integ in ("ros2", "rk4"):
            s = single[(key, integ)]
            tgt = f">= {target:g}x: {'met' if s['median'] >= target else 'NOT met'}" \
                if (target and integ == "ros2") else "-"
            ext = " (extrap.)" if s["duration"] < a.duration else ""
            print(f"| {lbl} | {integ} | {s['substeps']} | {fmt_x(s['best'])}{ext} | {fmt_x(s['median'])} | {tgt} | "
                  f"{b['method']} | {fmt_x(b['xrt'])} | {fmt_x(s['median'] / b['xrt'])}x |")
    print("\n## Agreement with the baseline (theta, rad)\n")
    print("| case | integrator | window | max abs dtheta(t) | max abs dgamma(t) | final max abs dq | "
          "final abs dtheta | final state within 1e-6 rad |")
    print("|---|---|---|---|---|---|---|---|")
    for key, (lbl, *_rest) in CASES.items():
        for integ in ("ros2", "rk4"):
            d = base[key][integ]
            ok = "met" if max(d["final_q"], d["final_theta"]) <= 1e-6 else "NOT met"
            print(f"| {lbl} | {integ} | {d['duration']:g} s | {d['max_theta']:.2e} | {d['max_gamma']:.2e} | "
                  f"{d['final_q']:.2e} | {d['final_theta']:.2e} | {ok} |")
    if full:
        for integ in ("ros2", "rk4"):
            d = full[integ]
            ok = "met" if max(d["final_q"], d["final_theta"]) <= 1e-6 else "NOT met"
            print(f"| planar (16), n=3 | {integ} | {full['duration']:g} s (full baseline, {fmt_x(full['xrt'])}x "
                  f"real time) | {d['max_theta']:.2e} | - | {d['final_q']:.2e} | {d['final_theta']:.2e} | {ok} |")
    print("\n## ros2 sub-steps (planar, n=3): speed and error against the baseline\n")
    print(f"| sub-steps/tick | x real time (best) | (median) | max abs dtheta(t), {a.baseline_duration:g} s | "
          "final abs dtheta |")
    print("|---|---|---|---|---|")
    for s in sub:
        print(f"| {s['substeps']} | {fmt_x(s['best'])} | {fmt_x(s['median'])} | {s['max_theta']:.2e} | "
              f"{s['final_theta']:.2e} |")
    print(f"\n## Batch mode (simulate_batch, ros2, {a.batch_duration:g} s per run, different setpoints and kp)\n")
    single_planar = single[("planar", "ros2")]["median"]
    print("| plant | runs | kernel | threads | aggregate sim-s per wall-s (best) | (median) | vs one simulate() |")
    print("|---|---|---|---|---|---|---|")
    for b in batch:
        ref1 = single_planar if b["plant"] == "planar" else single[("spatial", "ros2")]["median"]
        kern = "parallel (prange)" if b["parallel"] else "serial"
        print(f"| {b['plant']} | {b['runs']} | {kern} | {b['threads']} | {fmt_x(b['best'])} | {fmt_x(b['median'])} | "
              f"{b['median'] / ref1:.2f}x |")
    print("\nTarget of the issue for batches: 1e5 aggregate sim-s per wall-s.")
    if a.json:
        Path(a.json).write_text(json.dumps(raw, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
