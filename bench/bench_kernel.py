"""The tick kernel, new against old, side by side in one process (issue 14).

    python bench/bench_kernel.py                  # about 10 minutes on the 2-core VM (plus JIT warm-up)
    python bench/bench_kernel.py --quick          # 2 s runs, 3 repeats
    python bench/bench_kernel.py --old 20a4250 --single-only --cpu   # another commit; single runs; CPU time
    python bench/bench_kernel.py --plot bench/kernel_cost.png --json out.json

Measures, after a warm-up that compiles (or loads) every kernel of both packages:

* single runs (law (16) planar n = 3 and n = 10, law (63) 3D n = 3; 1 kHz; ``--duration`` s):
  the new kernel and the old one (commit 873eb56, ``bench/old_kernel.py``) alternately,
  ``--repeats`` times; best of each, the ratio of the bests and the spread (min-max) of the
  per-repeat ratios, and the final states' largest difference;
* ns per tick for n = 1, 3, 10, 20, planar and 3D, next to the analytic operation count of
  ``bench/kernel_cost.py`` (GFLOP/s achieved), new and old;
* batches: 64 runs of ``--batch-duration`` s through ``simulate_batch`` and ``BatchStepper``
  with one thread against one long ``simulate`` of the same law (per-thread efficiency), and
  two threads against one, interleaved ``--repeats`` times, with the spread;
* the Python overhead of ``Stepper.advance(1)``, and the memory per run in a batch.

Wall times are ``time.perf_counter``; on this shared machine read the ratios measured in the
same repeat, not the absolute figures.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import kernel_cost as KC  # noqa: E402
import old_kernel  # noqa: E402

# --old COMMIT: read before the imports below (the old package is imported at module level)
OLD = sys.argv[sys.argv.index("--old") + 1] if "--old" in sys.argv[:-1] else old_kernel.OLD_COMMIT
old_kernel.load(OLD)

import softpneu_old.batch as OB  # noqa: E402
import softpneu_old.controllers as OC  # noqa: E402
import softpneu_old.params as OP  # noqa: E402
import softpneu_old.simulate as OS  # noqa: E402

from softpneu.batch import simulate_batch  # noqa: E402
from softpneu.batch_stepper import BatchStepper  # noqa: E402
from softpneu.controllers import Controller  # noqa: E402
from softpneu.kernelgen import SHAPES, op_counts  # noqa: E402
from softpneu.params import preset  # noqa: E402
from softpneu.plant import make_scratch, plant_sizes  # noqa: E402
from softpneu.simulate import Stepper, simulate  # noqa: E402

CASES = {"planar n=3": ("planar", 3, (0.5, 0.0)), "3D n=3": ("spatial", 3, (0.5, 0.3)),
         "planar n=10": ("planar", 10, (0.5, 0.0))}


#: The clock of the single runs: wall time, or with ``--cpu`` this process's CPU time (on a machine so
#: shared that being descheduled dominates the wall time of a run).
CLOCK = [time.perf_counter]


def run_new(plant: str, n: int, sp, dur: float):
    p = preset("paper-sim").replace(f0=2.0, n=n)
    t0 = CLOCK[0]()
    r = simulate(p, Controller("idapbc", plant), sp, dur)
    return CLOCK[0]() - t0, r.meta["final_state"]


def run_old(plant: str, n: int, sp, dur: float):
    p = OP.preset("paper-sim").replace(f0=2.0, n=n)
    t0 = CLOCK[0]()
    r = OS.simulate(p, OC.Controller("idapbc", plant), sp, dur)
    return CLOCK[0]() - t0, r.meta["final_state"]


def cpu_times() -> tuple[float, float]:
    """(all, steal) jiffies of the machine from /proc/stat (steal: time the hypervisor gave others)."""
    try:
        f = [float(v) for v in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
    except OSError:
        return 0.0, 0.0
    return sum(f), f[7] if len(f) > 7 else 0.0


def spread(v: list[float]) -> str:
    return f"{min(v):.2f}-{max(v):.2f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batch-duration", type=float, default=2.0)
    ap.add_argument("--runs", type=int, default=64)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--plot", help="PNG of ns per tick against n")
    ap.add_argument("--json")
    ap.add_argument("--old", default=old_kernel.OLD_COMMIT, help="the commit to compare with (default %(default)s)")
    ap.add_argument("--single-only", action="store_true", help="only the single runs (planar and 3D n = 3, n = 10)")
    ap.add_argument("--cpu", action="store_true", help="time the single runs by this process's CPU time")
    a = ap.parse_args(argv)
    if a.cpu:
        CLOCK[0] = time.process_time
    if a.quick:
        a.duration, a.repeats, a.batch_duration = 2.0, 3, 0.5
    raw: dict[str, object] = {}
    t0 = time.perf_counter()
    for plant, n, sp in CASES.values():
        run_new(plant, n, sp, 0.01)
        run_old(plant, n, sp, 0.01)
    for plant in (() if a.single_only else ("planar", "spatial")):
        for n in (1, 20):
            run_new(plant, n, (0.5, 0.3 if plant == "spatial" else 0.0), 0.002)
            run_old(plant, n, (0.5, 0.3 if plant == "spatial" else 0.0), 0.002)
    sps = [[0.5, 0.0], [0.4, 0.0]]
    for par in (() if a.single_only else (True, False)):
        simulate_batch(preset("paper-sim"), "idapbc", "planar", {}, sps, 0.002, parallel=par)
        OB.simulate_batch(OP.preset("paper-sim"), "idapbc", "planar", {}, sps, 0.002, parallel=par)
        BatchStepper(preset("paper-sim"), Controller("idapbc"), sps, parallel=par).advance(2)
    warm = time.perf_counter() - t0
    print(f"# tick kernel, new vs old ({OLD})\n\nwarm-up (JIT compile or cache load): {warm:.0f} s\n")

    # -- single runs, interleaved ----------------------------------------------------------
    print(f"## Single runs, {a.duration:g} s at 1 kHz, law (16)/(63), f0 = 2: x real time, best of {a.repeats}\n")
    print("| case | new (best) | old (best) | ratio of bests | per-repeat ratios (min-max) | final state max diff |")
    print("|---|---|---|---|---|---|")
    single = {}
    for name, (plant, n, sp) in CASES.items():
        tn, to, ratios = [], [], []
        diff = 0.0
        for _ in range(a.repeats):
            w_new, xn = run_new(plant, n, sp, a.duration)
            w_old, xo = run_old(plant, n, sp, a.duration)
            tn.append(w_new)
            to.append(w_old)
            ratios.append(w_old / w_new)
            diff = float(np.max(np.abs(xn - xo)))
        single[name] = dict(new=a.duration / min(tn), old=a.duration / min(to), ratio=min(to) / min(tn),
                            ratios=ratios, diff=diff)
        s = single[name]
        print(f"| {name} | {s['new']:,.0f} | {s['old']:,.0f} | {s['ratio']:.2f} | {spread(ratios)} | {diff:.1e} |")
    raw["single"] = single
    if a.single_only:
        if a.json:
            Path(a.json).write_text(json.dumps(raw, indent=1))
        return 0

    # -- cost per tick against the operation count -----------------------------------------
    print("\n## Cost per tick against the operation count (ROS2, 1 kHz; best of 3)\n")
    print("Traced ops: the operations of one ROS2 step as `softpneu.kernelgen` writes it (arithmetic + "
          "sin/cos/sqrt/log; the straight-line code of the generated shapes, marked *, is exactly this).\n")
    print("| plant | n | flops/tick | transcendentals/tick | traced ops/step | new ns/tick | GFLOP/s | old ns/tick "
          "| new/old speed |")
    print("|---|---|---|---|---|---|---|---|---|")
    cost = []
    for plant in ("planar", "spatial"):
        for n in (1, 3, 10, 20):
            sp = (0.5, 0.3 if plant == "spatial" else 0.0)
            dur = min(a.duration, 2.0 if n <= 3 else 0.5)
            bn = min(run_new(plant, n, sp, dur)[0] for _ in range(3))
            bo = min(run_old(plant, n, sp, dur)[0] for _ in range(3))
            ticks = dur * 1000
            fl = KC.tick_flops(n, plant == "spatial")
            oc = op_counts("ros2", plant == "spatial", n)
            star = "*" if (plant == "spatial", n) in SHAPES else ""
            row = dict(plant=plant, n=n, flops=fl, trans=KC.tick_transcendentals(n, plant == "spatial"),
                       traced=oc, new_ns=bn / ticks * 1e9, old_ns=bo / ticks * 1e9)
            cost.append(row)
            print(f"| {plant} | {n}{star} | {fl:,} | {row['trans']} | {oc['arith']:,} + {oc['math']} | "
                  f"{row['new_ns']:,.0f} | {fl / row['new_ns']:.2f} | {row['old_ns']:,.0f} | {bo / bn:.2f}x |")
    raw["cost"] = cost

    # -- batches ------------------------------------------------------------------------------
    R = a.runs
    rng = np.random.default_rng(0)
    sps = np.column_stack([rng.uniform(0.3, 0.7, R), np.zeros(R)])
    gains = [dict(kp=float(v)) for v in rng.uniform(0.3, 2.0, R)]
    base = preset("paper-sim").replace(f0=2.0)
    ctrls = [Controller("idapbc", "planar", g) for g in gains]
    per_thread, two_vs_one, bs_thread, bs_two, steal = [], [], [], [], []
    for _ in range(a.repeats):
        c0 = cpu_times()
        w1, _x = run_new("planar", 3, (0.5, 0.0), a.duration)
        one = a.duration / w1
        t = time.perf_counter()
        simulate_batch(base, "idapbc", "planar", gains, sps, a.batch_duration, parallel=False, check=False)
        ser = R * a.batch_duration / (time.perf_counter() - t)
        t = time.perf_counter()
        simulate_batch(base, "idapbc", "planar", gains, sps, a.batch_duration, parallel=True, check=False)
        par = R * a.batch_duration / (time.perf_counter() - t)
        ticks = int(a.batch_duration * 1000)
        bsr = BatchStepper(base, ctrls, sps, check=False, parallel=False)
        t = time.perf_counter()
        for _c in range(10):
            bsr.advance(ticks // 10)
        bser = R * a.batch_duration / (time.perf_counter() - t)
        bsp = BatchStepper(base, ctrls, sps, check=False, parallel=True)
        t = time.perf_counter()
        for _c in range(10):
            bsp.advance(ticks // 10)
        bpar = R * a.batch_duration / (time.perf_counter() - t)
        c1 = cpu_times()
        steal.append(100.0 * (c1[1] - c0[1]) / max(c1[0] - c0[0], 1.0))
        per_thread.append(ser / one)
        two_vs_one.append(par / ser)
        bs_thread.append(bser / one)
        bs_two.append(bpar / bser)
    print(f"\n## Batches: {R} runs x {a.batch_duration:g} s, planar n=3, different setpoints and kp; "
          f"{a.repeats} interleaved repeats\n")
    print("| figure | median | min-max |")
    print("|---|---|---|")
    for label, v in (("simulate_batch, 1 thread, per thread vs one long simulate()", per_thread),
                     ("simulate_batch, 2 threads vs 1", two_vs_one),
                     ("BatchStepper (10 chunks), 1 thread vs one long simulate()", bs_thread),
                     ("BatchStepper (10 chunks), 2 threads vs 1", bs_two)):
        print(f"| {label} | {statistics.median(v):.2f}x | {spread(v)} |")
    print(f"\nCPU steal during the repeats (the hypervisor running others on these cores): "
          f"{statistics.median(steal):.1f} % median, {spread(steal)} %")
    raw["batch"] = dict(per_thread=per_thread, two_vs_one=two_vs_one, bs_thread=bs_thread, bs_two=bs_two,
                        steal_percent=steal)

    # -- Stepper overhead and memory per run ------------------------------------------------
    st = Stepper(base, Controller("idapbc"), (0.5, 0.0))
    st.advance(10)
    over = []
    for _ in range(5):
        t = time.perf_counter()
        for _i in range(2000):
            st.advance(1)
        one_call = (time.perf_counter() - t) / 2000
        t = time.perf_counter()
        st.advance(2000)
        per_tick = (time.perf_counter() - t) / 2000
        over.append((one_call - per_tick) * 1e6)
    print(f"\nStepper.advance(1): {min(over):.1f} us of overhead per call above the tick "
          f"(best of 5; median {statistics.median(over):.1f} us)\n")
    print("| plant | n | state + law + inputs (bytes) | scratch during a chunk (bytes) | per recorded sample (bytes) |")
    print("|---|---|---|---|---|")
    mem = []
    for plant in ("planar", "spatial"):
        for n in (3, 10):
            p = base.replace(n=n)
            b = BatchStepper(p, Controller("idapbc", plant), [[0.5, 0.3 if plant == "spatial" else 0.0]])
            state = sum(arr.nbytes for arr in (b._X, b._UIN, b._SERVO, b._CS, b._Y, b._SP, b._U, b._EST, b._G,
                                               b._PAR, b._NSUB, b._TICKS, b._ACTIVE)) + 2 * 8 + 8
            K, _ = plant_sizes(b._PAR[0])
            scratch = make_scratch(K, b._X.shape[1]).nbytes
            sample = 8 * (13 + len(b.channels) - 9)
            mem.append(dict(plant=plant, n=n, state=state, scratch=scratch, sample=sample))
            print(f"| {plant} | {n} | {state} | {scratch} | {sample} |")
    raw.update(stepper_overhead_us=over, memory=mem)

    if a.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        for plant, mk in (("planar", "o"), ("spatial", "s")):
            rows = [r for r in cost if r["plant"] == plant]
            ns = [r["n"] for r in rows]
            ax.loglog(ns, [r["new_ns"] for r in rows], mk + "-", label=f"{plant}: new kernel")
            ax.loglog(ns, [r["old_ns"] for r in rows], mk + ":", label=f"{plant}: old kernel")
            ax.loglog(ns, [r["flops"] / 4.0 for r in rows], mk + "--", alpha=0.5,
                      label=f"{plant}: flops / (4 per ns)")
        ax.set_xlabel("links n")
        ax.set_ylabel("ns per tick (ROS2, law (16)/(63))")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(a.plot, dpi=110)
        print(f"\nplot: {a.plot}")
    if a.json:
        Path(a.json).write_text(json.dumps(raw, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
