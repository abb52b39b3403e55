"""Where the server's CPU goes when N scripted runs are posted at once (the forty-runs test's load).

``python bench/cpu_scripted_runs.py [N] [SECONDS]`` (default 40 runs of 60 s): an in-process app
(``TestClient``) runs them with ``max_scripted`` at its default; the figures are CPU seconds of each part
(``time.thread_time`` around the session's and the store writer's functions) and of the whole process
(``getrusage``), so they depend little on the machine's load, unlike the wall time printed beside them.
"""

from __future__ import annotations

import functools
import os
import resource
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from conftest import app_config  # noqa: E402
from fastapi.testclient import TestClient  # noqa: E402

import softpneu.server.api.routes.sessions as routes  # noqa: E402
from softpneu.server import bodies, loop, session, store  # noqa: E402
from softpneu.server.api.app import create_app  # noqa: E402

acc: dict[str, float] = defaultdict(float)
cnt: dict[str, int] = defaultdict(int)
_lock = threading.Lock()
PARTS = [(session.Session, "_run_thread", "session thread (all)"), (loop, "drive", "  the loop (drive)"),
         (bodies.SimPlanBody, "run", "    the simulation (SimPlanBody.run)"),
         (session.Recorder, "__call__", "    recorder"), (session.Keeper, "__call__", "    keeper"),
         (session.Live, "__call__", "    live"), (bodies.SimPlanBody, "__init__", "  body set-up"),
         (loop, "_warm_up", "  warm-up"), (session.Session, "_metrics", "  end metrics"),
         (session.Session, "_ended", "  starting the next queued session"),
         (store.Store, "_flush", "writer: sample blocks"), (store.Store, "_ended_run", "writer: compaction"),
         (routes, "build_spec", "request: build_spec")]


def _wrap(owner, name: str, label: str) -> None:
    f = getattr(owner, name)

    @functools.wraps(f)
    def timed(*a, **k):
        t = time.thread_time()
        try:
            return f(*a, **k)
        finally:
            with _lock:
                acc[label] += time.thread_time() - t
                cnt[label] += 1

    setattr(owner, name, timed)


def cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main(argv: list[str]) -> int:
    n = int(argv[0]) if argv else 40
    seconds = float(argv[1]) if len(argv) > 1 else 60.0
    for owner, name, label in PARTS:
        _wrap(owner, name, label)
    with tempfile.TemporaryDirectory() as d, TestClient(create_app(app_config(os.path.join(d, "x.db")))) as c:
        body = {"controller": "idapbc", "setpoint": {"theta": 0.3}, "duration": 1.0, "realtime": False, "wait": True}
        c.post("/api/sessions", json=body)  # warm up: kernels loaded, the writer started
        acc.clear()
        cnt.clear()
        c0, t0 = cpu(), time.perf_counter()
        answers: list = [None] * n

        def post(k: int) -> None:
            answers[k] = c.post("/api/sessions", json={**body, "setpoint": {"theta": 0.2 + 0.01 * (k % 40)},
                                                       "duration": seconds})

        threads = [threading.Thread(target=post, args=(k,)) for k in range(n)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        wall, total = time.perf_counter() - t0, cpu() - c0
        assert all(a.status_code == 201 and a.json()["status"] == "completed" for a in answers)
    print(f"{n} x {seconds:g} s scripted runs: wall {wall:.2f} s ({n * seconds / wall:.0f}x real time), "
          f"process CPU {total:.2f} s, load average {os.getloadavg()[0]:.1f}")
    print("| part | CPU (s) | calls |\n| --- | --- | --- |")
    for _, _, label in PARTS:
        print(f"| {label.strip()} | {acc[label]:.3f} | {cnt[label]} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
