"""Benchmark of the run store: sample ingest and loading a comparison.

1. **Ingest**: sample rows (12 channels, IDA-PBC planar's) queued with ``Store.add_samples`` in
   chunks as a session queues them (100 rows: a real-time session at 1 kHz every 0.1 s; 4096
   rows: a scripted run), written by the store's real writer thread; rate = rows / (time from
   the first chunk queued to ``barrier()`` returning). Also the producer's cost per chunk (what
   the control loop pays). Target >= 100k samples/s.
2. **Comparison of 10 runs of 60 s at 1 kHz** (600k samples x 12 channels, the runs written
   two at a time, interleaved, as concurrent sessions write them):
   ``GET /api/compare?runs=...`` (default: theta and theta_ref on a 2001-point common base)
   through a real uvicorn server in its own process and ``httpx``; the same through the store
   API (``build_comparison``); and the raw reads behind it: every sample of every channel
   (``Store.samples``) and the decimated read. Side by side, in the same run, on the same
   file: the read code of the first slice (index scan, ``fetchall`` into ``np.array``, and
   ``ROW_NUMBER()`` decimation). Target <= 300 ms.

``--baseline-tree DIR``: also time ``GET /api/compare`` of an older server on the same file (DIR is
a checkout of it, e.g. ``git worktree add /tmp/first-slice 5965305``; it must read the file as it is).

``python bench/bench_store.py [--quick]`` prints Markdown tables (``--quick``: 10 runs of 10 s).
"""

from __future__ import annotations

import argparse
import os
import platform
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.bench_server import ServerProcess  # noqa: E402
from softpneu.server.compare import build_comparison  # noqa: E402
from softpneu.server.store import Store  # noqa: E402

CHANNELS = ("t", "theta", "gamma", "theta_ref", "gamma_ref", "P1", "P2", "u1", "u2",
            "delta0_hat", "delta_e_hat", "zeta")


def fake_run(n: int, seed: int, rate: float = 1000.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    data = rng.normal(size=(n, len(CHANNELS)))
    data[:, 0] = np.arange(n) / rate
    data[:, 1] = 0.5 * (1 - np.exp(-data[:, 0] / (2 + seed % 5)))  # a step response
    data[:, 3] = 0.5
    return data


def ingest(path: str, runs: int, n: int, chunk: int) -> dict:
    """Queue ``runs`` runs of ``n`` rows, two at a time interleaved, in chunks; time until written."""
    store = Store(path)
    store.start()
    ids = [store.create_run(controller="idapbc", plant="planar", channels=list(CHANNELS), rate=1000.0,
                            duration=n / 1000.0, status="completed", gains={"kp": 0.3 + 0.05 * k},
                            metrics={"theta_iae": 1.0 + k}) for k in range(runs)]
    data = {rid: fake_run(n, rid) for rid in ids}
    producer = 0.0
    calls = 0
    t0 = time.perf_counter()
    for pair in range(0, runs, 2):
        pids = ids[pair:pair + 2]
        for k in range(0, n, chunk):
            for rid in pids:
                c0 = time.perf_counter()
                store.add_samples(rid, CHANNELS, data[rid][k:k + chunk])
                producer += time.perf_counter() - c0
                calls += 1
    store.barrier()
    elapsed = time.perf_counter() - t0
    store.stop()
    return dict(ids=ids, rows=runs * n, seconds=elapsed, rate=runs * n / elapsed,
                producer_us=producer / calls * 1e6, chunk=chunk, errors=store.write_errors)


# -- the first slice's read code, for the side-by-side figures ---------------------------------------------
def old_samples(path: str, run_id: int, channels, every: int = 1) -> np.ndarray:
    cols = ", ".join(f'"{c}"' for c in channels)
    conn = sqlite3.connect(path)
    try:
        if every <= 1:
            rows = conn.execute(f"SELECT {cols} FROM samples WHERE run_id = ? ORDER BY t", [run_id]).fetchall()
        else:
            rows = conn.execute(
                f"SELECT {cols} FROM (SELECT *, ROW_NUMBER() OVER (ORDER BY t) - 1 AS rn_ FROM samples "
                f"WHERE run_id = ?) WHERE rn_ % ? = 0 ORDER BY t", [run_id, int(every)]).fetchall()
    finally:
        conn.close()
    return np.array(rows, dtype=float) if rows else np.zeros((0, len(channels)))


def timed(fn, repeat: int) -> tuple[np.ndarray, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return np.array(times) * 1e3, out


def row(label: str, ms: np.ndarray, note: str = "") -> str:
    return (f"| {label} | {np.median(ms):.0f} | {np.percentile(ms, 90):.0f} | {ms.min():.0f} | {ms.size} | "
            f"{note} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="run store benchmark: ingest rate and comparison load time")
    ap.add_argument("--quick", action="store_true", help="10 runs of 10 s instead of 60 s, fewer repetitions")
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=None, help="length of each run (s) at 1 kHz")
    ap.add_argument("--baseline-tree", type=Path, default=None, metavar="DIR",
                    help="a checkout of an older server to time GET /api/compare with, side by side")
    args = ap.parse_args(argv)
    seconds = args.seconds or (10.0 if args.quick else 60.0)
    n = int(seconds * 1000)
    rep = 3 if args.quick else 7

    with tempfile.TemporaryDirectory(prefix="softpneu-bench-store-") as tmp:
        small = ingest(str(Path(tmp) / "ingest100.db"), 2, min(n, 60_000), 100)
        big = ingest(str(Path(tmp) / "ingest4096.db"), 2, min(n, 60_000), 4096)
        path = str(Path(tmp) / "compare.db")
        built = ingest(path, args.runs, n, 100)
        ids = built["ids"]
        runs_q = ",".join(map(str, ids))
        store = Store.open_direct(path)
        chans = list(CHANNELS)

        results = []
        with ServerProcess(path) as srv, httpx.Client(base_url=srv.url, timeout=600) as http:
            cold = time.perf_counter()
            r = http.get("/api/compare", params={"runs": runs_q})
            cold = (time.perf_counter() - cold) * 1e3
            r.raise_for_status()
            body = r.json()
            npts = len(body["t"])
            ms, _ = timed(lambda: http.get("/api/compare", params={"runs": runs_q}).raise_for_status(), rep)
            results.append(row("`GET /api/compare` (HTTP, JSON decoded by httpx not included)", ms,
                               f"{npts} points x 2 channels x {len(ids)} runs; first call {cold:.0f} ms, "
                               f"{len(r.content) / 1e6:.1f} MB"))
            ms, _ = timed(lambda: http.get("/api/compare", params={"runs": runs_q, "dt": 0.001}).raise_for_status(),
                          max(2, rep // 3))
            results.append(row("`GET /api/compare?dt=0.001` (every sample)", ms,
                               f"{n + 1} points x 2 channels x {len(ids)} runs"))
            ms, _ = timed(lambda: http.get(f"/api/runs/{ids[0]}/samples",
                                           params={"every": 30}).raise_for_status(), rep)
            results.append(row("`GET /api/runs/{id}/samples?every=30` (1 run, all channels)", ms,
                               f"{n // 30} rows x {len(chans)} channels"))
        if args.baseline_tree is not None:
            with ServerProcess(path, tree=args.baseline_tree) as srv, \
                    httpx.Client(base_url=srv.url, timeout=600) as http:
                r = http.get("/api/compare", params={"runs": runs_q})
                r.raise_for_status()
                ms, _ = timed(lambda: http.get("/api/compare", params={"runs": runs_q}).raise_for_status(),
                              max(2, rep // 3))
                results.insert(1, row(f"`GET /api/compare`, the server of {args.baseline_tree}", ms,
                                      f"{len(r.json()['t'])} points; before"))
        ms, out = timed(lambda: build_comparison(store, runs_q, None, "start", None), rep)
        results.append(row("store API: `build_comparison` (what the endpoint runs)", ms, f"{len(out['t'])} points"))
        ms, _ = timed(lambda: [store.samples(i, ["t", "theta", "theta_ref"], 30) for i in ids], rep)
        results.append(row("store API: `Store.samples(every=30)`, 3 channels, 10 runs", ms,
                           f"{len(ids) * (n // 30)} rows (rowid lookups)"))
        ms_old, _ = timed(lambda: [old_samples(path, i, ["t", "theta", "theta_ref"], 30) for i in ids],
                          max(2, rep // 3))
        results.append(row("first slice: `ROW_NUMBER()` decimation, same read", ms_old, "before"))
        ms, data = timed(lambda: [store.samples(i, chans) for i in ids], max(2, rep // 3))
        results.append(row(f"store API: `Store.samples`, every sample, {len(chans)} channels, 10 runs", ms,
                           f"{sum(d.shape[0] for d in data)} rows (rowid range scan)"))
        ms_old_full, _ = timed(lambda: [old_samples(path, i, chans) for i in ids], max(2, rep // 3))
        results.append(row("first slice: index scan + `fetchall` + `np.array`, same read", ms_old_full, "before"))
        conn = sqlite3.connect(path)
        plan = conn.execute("EXPLAIN QUERY PLAN SELECT t, theta FROM samples WHERE run_id = ? ORDER BY t",
                            [ids[0]]).fetchall()
        size = os.path.getsize(path) / 1e6
        conn.close()

    print(f"\n### Store ingest through the writer thread ({platform.python_implementation()} "
          f"{platform.python_version()}, SQLite {sqlite3.sqlite_version}, {os.cpu_count()} cores)\n")
    print("| chunk (rows) | samples | channels | seconds | samples/s | producer cost per chunk (us) | write errors |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in (small, big, built):
        print(f"| {r['chunk']} | {r['rows']} | {len(CHANNELS)} | {r['seconds']:.2f} | {r['rate']:,.0f} | "
              f"{r['producer_us']:.0f} | {r['errors']} |")
    print(f"\n### Loading a comparison of {len(ids)} runs x {seconds:g} s at 1 kHz "
          f"({len(ids) * n} samples x {len(CHANNELS)} channels, {size:.0f} MB file)\n")
    print("| what | median (ms) | p90 (ms) | min (ms) | repeats | notes |")
    print("| --- | --- | --- | --- | --- | --- |")
    for line in results:
        print(line)
    print(f"\nAn SQLite client's `WHERE run_id = ? ORDER BY t`: {plan[0][-1]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
