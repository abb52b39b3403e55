"""Soak: many scripted sessions back to back through a real server; its RSS must stay bounded.

``python bench/soak_sessions.py [--sessions 1000] [--duration 20] [--parallel 4]`` starts the server in
its own process (a scratch ``experiments.db``), posts ``--sessions`` scripted sessions (``realtime:
false, wait: true``) ``--parallel`` at a time, and reads the server's RSS (``/proc/PID/status``) after
each hundred. Goal (issue 21): the RSS after the last within 100 MB of the RSS after the first 100.

``--trace N``: instead, run N sessions in this process (the app under ``TestClient``) with
``tracemalloc`` on, and print what grew between the N/4-th and the N-th session (file:line, size):
how the growth beyond the kept sessions was found.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.bench_store import Server  # noqa: E402


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


def body(k: int, duration: float) -> dict:
    return {"controller": ("idapbc", "backstepping")[k % 2], "setpoint": {"theta": 0.2 + 0.001 * (k % 300)},
            "duration": duration, "realtime": False, "wait": True}


def soak(n: int, duration: float, parallel: int) -> int:
    with tempfile.TemporaryDirectory(prefix="softpneu-soak-") as tmp, Server(str(Path(tmp) / "e.db")) as srv:
        pid = srv.proc.pid
        done, failed, lock = [0], [0], threading.Lock()
        marks: list[tuple[int, float, float]] = []
        t0 = time.perf_counter()

        def worker(ks: range) -> None:
            with httpx.Client(base_url=srv.url, timeout=600) as http:
                for k in ks:
                    r = http.post("/api/sessions", json=body(k, duration))
                    with lock:
                        done[0] += 1
                        if r.status_code != 201 or r.json()["status"] != "completed":
                            failed[0] += 1
                        if done[0] % 100 == 0:
                            marks.append((done[0], rss_mb(pid), time.perf_counter() - t0))
                            print(f"{done[0]:5d} sessions  RSS {marks[-1][1]:7.1f} MB  {marks[-1][2]:6.0f} s",
                                  flush=True)

        threads = [threading.Thread(target=worker, args=(range(i, n, parallel),)) for i in range(parallel)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        print("\n| sessions | RSS (MB) | wall (s) |\n| --- | --- | --- |")
        for m in marks:
            print(f"| {m[0]} | {m[1]:.1f} | {m[2]:.0f} |")
        growth = marks[-1][1] - marks[0][1]
        print(f"\n{n} scripted {duration:g} s sessions, {parallel} at a time, {failed[0]} not completed; RSS after "
              f"the first 100 {marks[0][1]:.1f} MB, after the last {marks[-1][1]:.1f} MB: {growth:+.1f} MB "
              f"({'within' if growth <= 100 else 'beyond'} the 100 MB goal)")
        return 0 if growth <= 100 and not failed[0] else 1


def trace(n: int, duration: float) -> int:
    import gc
    import tracemalloc

    from fastapi.testclient import TestClient

    from softpneu.server.api.app import create_app
    from softpneu.server.config import ServerConfig

    with tempfile.TemporaryDirectory(prefix="softpneu-trace-") as tmp:
        app = create_app(ServerConfig(db=str(Path(tmp) / "e.db"), allowed_hosts=("testserver",)))
        with TestClient(app) as c:
            app.state.sessions.keep = 20  # past the kept sessions sooner
            tracemalloc.start(12)
            first = None
            for k in range(n):
                r = c.post("/api/sessions", json=body(k, duration))
                assert r.status_code == 201, r.text
                if k + 1 == n // 4:
                    gc.collect()
                    first = tracemalloc.take_snapshot()
            gc.collect()
            last = tracemalloc.take_snapshot()
            stats = last.compare_to(first, "traceback")
            print(f"grew between session {n // 4} and {n}: {sum(s.size_diff for s in stats) / 1e6:.2f} MB")
            for s in stats[:8]:
                print(f"\n{s.size_diff / 1e3:+.0f} kB in {s.count_diff:+d} blocks")
                for line in s.traceback.format()[-8:]:
                    print("   ", line)
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=1000)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--parallel", type=int, default=4)
    ap.add_argument("--trace", type=int, default=None, metavar="N")
    args = ap.parse_args()
    if args.trace:
        return trace(args.trace, args.duration)
    return soak(args.sessions, args.duration, args.parallel)


if __name__ == "__main__":
    sys.exit(main())
