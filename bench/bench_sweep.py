"""Sweep throughput: aggregate simulated seconds per wall second of a 1000-point sweep, side by side.

One run measures, on the same design (a Latin hypercube over kp, alpha, D0 and k; law (16) on the
planar plant, n = 3, 1 kHz, ``--duration`` simulated seconds per point), stored in a scratch
``experiments.db`` exactly as ``softpneu sweep`` stores it:

- one core: the batch kernel run serially (``threads=1``);
- all cores: the batch kernel's numba threads (``threads=None``);
- a local Dask cluster of 2 worker processes (one thread each) on loopback, tasks of ``--chunk`` points.

Every executor first runs a small warm-up sweep (JIT cache load, worker start-up), not timed.
The scheduling overhead per point is measured with the same 1000 points at 2 control ticks each
(almost no simulation): the wall time per point is then what creating, shipping, storing and
accounting a point costs.

    python bench/bench_sweep.py [--points 1000] [--duration 2] [--chunk 25] [--repeats 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from softpneu.server.sweeps import create_sweep, run_sweep  # noqa: E402


def spec(points: int, duration: float, seed: int = 0) -> dict:
    return dict(controller="idapbc", preset="paper-sim-clipped", params={"f0": 2.0}, duration=duration,
                method="lhs", n=points, seed=seed, metrics=["theta_vibration", "theta_settling_time", "theta_iae"],
                axes=[{"name": "kp", "lo": 0.3, "hi": 1.5}, {"name": "alpha", "lo": 1.0, "hi": 16.0, "log": True},
                      {"name": "D0", "lo": 0.01, "hi": 0.05}, {"name": "k", "lo": 1.6, "hi": 2.4}])


def timed(db: str, sp: dict, **kw) -> dict:
    sid = create_sweep(db, sp)
    t0 = time.perf_counter()
    row = run_sweep(db, sid, **kw)
    wall = time.perf_counter() - t0
    assert row["status"] == "completed" and row["done"] == sp["n"], row
    return dict(points=row["done"], failed=row["failed"], sim_seconds=row["sim_seconds"], wall=wall,
                rate=row["sim_seconds"] / wall, per_point_ms=1e3 * wall / row["done"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1000)
    ap.add_argument("--duration", type=float, default=2.0, help="simulated seconds per point")
    ap.add_argument("--chunk", type=int, default=25, help="points per Dask task")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    import numba

    from softpneu.batch import parallel_backend

    tmp = tempfile.mkdtemp(prefix="bench-sweep-")
    db = os.path.join(tmp, "experiments.db")
    executors = [("one core (threads=1)", dict(threads=1)),
                 (f"all cores (numba {parallel_backend()}, {numba.get_num_threads()} threads)", dict(threads=None))]
    for _, kw in executors:
        timed(db, spec(16, 0.5, seed=99), **kw)  # warm-up
    cluster = None
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        print("dask.distributed is not installed: pip install 'softpneu[dask]'; Dask row skipped", file=sys.stderr)
    else:
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, protocol="tcp", host="127.0.0.1",
                               dashboard_address=None)
        addr = cluster.scheduler_address
        with Client(addr) as c:
            c.wait_for_workers(2)
        kw = dict(scheduler=addr, chunk=args.chunk)
        timed(db, spec(16, 0.5, seed=99), scheduler=addr, chunk=2)  # warm-up: every worker loads the kernels
        executors.append((f"Dask LocalCluster, 2 workers x 1 thread, {args.chunk} points/task", kw))
    results: dict[str, list[tuple[dict, dict]]] = {name: [] for name, _ in executors}
    try:
        for _ in range(args.repeats):  # rounds interleave the executors: a load change hits them all
            for name, kw in executors:
                results[name].append((timed(db, spec(args.points, args.duration), **kw),
                                      timed(db, spec(args.points, 0.002), **kw)))
    finally:
        if cluster is not None:
            cluster.close()
    with open("/proc/loadavg") as fh:
        load = fh.read().split()[:3]
    print(f"\n{args.points} points x {args.duration:g} s (law (16), planar, n = 3, 1 kHz, ros2); overhead: the same "
          f"points at 2 ticks each. {os.cpu_count()} logical CPUs, load average {' '.join(load)}; best and median "
          f"of {args.repeats} interleaved rounds.\n")
    print("| executor | wall (s), best | aggregate sim-s per wall-s, best | (median) | overhead per point (ms), best "
          "| (median) |")
    print("|---|---|---|---|---|---|")
    rows = []
    for name, _ in executors:
        full = [f for f, _ in results[name]]
        tiny = [t for _, t in results[name]]
        best = min(full, key=lambda r: r["wall"])
        med_rate = statistics.median(r["rate"] for r in full)
        ov = sorted(t["per_point_ms"] for t in tiny)
        print(f"| {name} | {best['wall']:.2f} | {best['rate']:,.0f} | {med_rate:,.0f} | {ov[0]:.2f} | "
              f"{statistics.median(ov):.2f} |")
        rows.append((name, full, tiny))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump([dict(executor=n, sweeps=f, overhead=t) for n, f, t in rows], fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
