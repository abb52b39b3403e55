"""Benchmark of scripted sessions on the sim rig: a run over REST, stored, against the simulator itself.

A scripted run (``POST /api/sessions`` with ``realtime: false, wait: true``) of IDA-PBC (16),
planar, 1 kHz, through a real uvicorn server in its own process, end to end (request to answer,
every sample stored and the end metrics computed), interleaved with ``softpneu.simulate.simulate``
of the same settings in this process, ``--repeat`` times each; plus the store's ingest alone
(``Store.add_samples`` in the session's chunk size until ``barrier()``). Prints Markdown.
Target: a 200 s run in under 2 s (>= 100x real time end to end).

``python bench/bench_sessions.py [--durations 200,2000] [--repeat 3]``
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.bench_server import ServerProcess  # noqa: E402
from softpneu.controllers import Controller  # noqa: E402
from softpneu.params import preset  # noqa: E402
from softpneu.server.store import Store  # noqa: E402
from softpneu.simulate import simulate  # noqa: E402


def rest_run(http: httpx.Client, duration: float) -> float:
    t = time.perf_counter()
    r = http.post("/api/sessions", json={"controller": "idapbc", "setpoint": {"theta": 0.5}, "duration": duration,
                                         "realtime": False, "wait": True}, timeout=3600)
    el = time.perf_counter() - t
    j = r.json()
    assert r.status_code == 201 and j["status"] == "completed" and j["ticks"] == round(duration * 1000), r.text
    return el


def sim_run(duration: float) -> float:
    t = time.perf_counter()
    simulate(preset("paper-sim"), Controller("idapbc", "planar"), (0.5, 0.0), duration)
    return time.perf_counter() - t


def ingest(db: str, rows: int, chunk: int) -> float:
    store = Store(db)
    store.start()
    try:
        data = np.random.default_rng(1).normal(size=(chunk, 12))
        ch = ["t", "theta", "gamma", "theta_ref", "gamma_ref", "P1", "P2", "u1", "u2", "e1", "e2", "e3"]
        rid = store.create_run(status="running", channels=ch)
        t = time.perf_counter()
        for _ in range(rows // chunk):
            store.add_samples(rid, ch, data)
        store.barrier()
        return rows / (time.perf_counter() - t)
    finally:
        store.stop()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--durations", default="200,2000")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    durations = [float(d) for d in args.durations.split(",")]
    sim_run(1.0)  # compile / load the kernels
    with tempfile.TemporaryDirectory() as tmp, ServerProcess(str(Path(tmp) / "experiments.db")) as srv, \
            httpx.Client(base_url=srv.url) as http:
        rest_run(http, 1.0)  # the server's kernels too
        res: dict[tuple[str, float], list[float]] = {}
        for _ in range(args.repeat):  # interleaved: the machine's noise falls on both alike
            for d in durations:
                res.setdefault(("rest", d), []).append(rest_run(http, d))
                res.setdefault(("sim", d), []).append(sim_run(d))
        rates = [ingest(os.path.join(tmp, f"ingest{i}.db"), 500_000, 500) for i in range(args.repeat)]
    print(f"load average at the end: {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)\n")
    print("| simulated s | REST scripted run, stored (s, median [min-max]) | x real time | simulate() (s) | "
          "x real time | REST / simulate |")
    print("|---|---|---|---|---|---|")
    for d in durations:
        a, b = np.array(res[("rest", d)]), np.array(res[("sim", d)])
        print(f"| {d:g} | {np.median(a):.2f} [{a.min():.2f}-{a.max():.2f}] | {d / np.median(a):.0f}x | "
              f"{np.median(b):.2f} | {d / np.median(b):.0f}x | {np.median(a / b):.1f} |")
    r = np.array(rates)
    print(f"\nstore ingest (500-row chunks): median {np.median(r) / 1e3:.0f}k samples/s "
          f"[{r.min() / 1e3:.0f}k-{r.max() / 1e3:.0f}k]")


if __name__ == "__main__":
    main()
