"""Benchmark of the experiment server's live side: stream latency and real-time tick lateness.

Starts the server as its own process (``softpneu.server.api.main.serve`` on a free 127.0.0.1 port, a
temporary ``experiments.db``: what ``softpneu serve`` runs), then, one after the other in the
same run, for each viewer count (default 0, 1 and 20):

1. starts a real-time session at 1 kHz on the simulated rig (IDA-PBC, planar, theta* = 0.5),
2. connects that many real ``websockets`` clients to ``/api/sessions/{id}/stream?rate=30``,
3. records every frame's arrival time and reads the session's tick lateness, skipped ticks
   and overruns from ``GET /api/sessions/{id}`` when it has ended.

Stream latency: a frame carries the sample's ``t`` (run time, float32); the sample was created
at ``started_wall + t`` (``started_wall``: the Unix time of tick 0, from the session's status),
when tick ``k`` starts at its deadline ``t0 + k/rate``. The latency is ``arrival - (started_wall
+ t)``: it includes the tick's own lateness and compute time, the 30 Hz stream's wait for its next
send (at most one control period old: the stream sends the newest sample), the encoding, the
socket and the client's event loop. The clients run in this process, the server in its own
(both on the same machine; on 2 cores they compete for the CPU).

The machine's own floor, measured in the same run: the same loop (``softpneu.server.loop.drive`` on
the simulated rig, same law) in a bare process with no server, at normal and at real-time
priority. On a virtual machine shared with other work, stalls of a millisecond or more happen
to any process; the floor shows how many of the missed ticks the server is not responsible for.

Server configurations (``--configs``, default all four): ``SOFTPNEU_LOOP`` thread or process,
``SOFTPNEU_RT_PRIORITY`` 0 (normal) or 50 (SCHED_FIFO; needs the right to, else it says so).

Optional load scenario (``--load``): 20 viewers plus a ``GET /api/compare`` of 10 stored runs
every second, the heaviest request a panel makes, to show what other work in the server process
does to the control loop.

``python bench/bench_server.py [--quick] [--duration S] [--viewers 0,1,20] [--load]``
prints Markdown tables.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
from websockets.asyncio.client import connect

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServerProcess:
    """``serve('127.0.0.1', port, db)`` in a child process (stopped with SIGTERM at the end)."""

    def __init__(self, db: str, extra_env: dict[str, str] | None = None, tree: Path = ROOT) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws = f"ws://127.0.0.1:{self.port}"
        code = (f"from softpneu.server.api.main import serve; "
                f"serve('127.0.0.1', {self.port}, {db!r}, log_level='warning')")
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tree), str(ROOT), os.environ.get("PYTHONPATH", "")]),
               **(extra_env or {})}
        self.proc = subprocess.Popen([sys.executable, "-c", code], cwd=str(tree), env=env)

    def __enter__(self) -> ServerProcess:
        deadline = time.monotonic() + 60
        with httpx.Client(base_url=self.url, timeout=5) as http:
            while True:
                try:
                    if http.get("/api").status_code == 200:
                        return self
                except httpx.TransportError:
                    pass
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    self.close()
                    raise RuntimeError("the server did not start")
                time.sleep(0.05)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)

    def __exit__(self, *exc: object) -> None:
        self.close()


async def viewer(url: str, arrivals: list[tuple[float, float]], header: dict) -> dict:
    """One stream client: (arrival wall time, sample t) per frame, then the end message."""
    async with connect(url, open_timeout=30, max_size=None) as ws:
        header.update(json.loads(await ws.recv()))
        while True:
            msg = await ws.recv()
            now = time.time()
            if isinstance(msg, str):
                return json.loads(msg)
            arrivals.append((now, float(np.frombuffer(msg, dtype="<f4", count=1)[0])))


async def compare_load(http: httpx.AsyncClient, ids: list[int], stop: asyncio.Event, times: list[float]) -> None:
    while not stop.is_set():
        t0 = time.perf_counter()
        r = await http.get("/api/compare", params={"runs": ",".join(map(str, ids))})
        r.raise_for_status()
        times.append(time.perf_counter() - t0)
        try:
            await asyncio.wait_for(stop.wait(), 1.0)
        except TimeoutError:
            pass


async def one_session(srv: ServerProcess, n_viewers: int, duration: float, view_rate: float,
                      compare_ids: list[int] | None = None) -> dict:
    async with httpx.AsyncClient(base_url=srv.url, timeout=120) as http:
        r = await http.post("/api/sessions", json={"controller": "idapbc", "setpoint": {"theta": 0.5},
                                                   "duration": duration, "rate": 1000.0, "realtime": True})
        r.raise_for_status()
        sid = r.json()["id"]
        per_viewer: list[list[tuple[float, float]]] = [[] for _ in range(n_viewers)]
        headers: list[dict] = [{} for _ in range(n_viewers)]
        tasks = [asyncio.create_task(viewer(f"{srv.ws}/api/sessions/{sid}/stream?rate={view_rate:g}", a, h))
                 for a, h in zip(per_viewer, headers, strict=True)]
        stop = asyncio.Event()
        cmp_times: list[float] = []
        load = asyncio.create_task(compare_load(http, compare_ids, stop, cmp_times)) if compare_ids else None
        while True:  # wait for the end of the session
            snap = (await http.get(f"/api/sessions/{sid}")).json()
            if snap["status"] not in ("starting", "running"):
                break
            await asyncio.sleep(0.25)
        stop.set()
        ends = await asyncio.gather(*tasks)
        if load is not None:
            await load
        snap = (await http.get(f"/api/sessions/{sid}")).json()
    lat = []
    for arr in per_viewer:
        if arr:
            a = np.array(arr)
            lat.append(a[:, 0] - (snap["started_wall"] + a[:, 1]))
    lat_all = np.concatenate(lat) * 1e3 if lat else np.zeros(0)
    return dict(viewers=n_viewers, sid=sid, status=snap["status"], ticks=snap["ticks"], skipped=snap["skipped"],
                scheduling=f"{snap.get('loop')}, {snap.get('scheduling')}",
                overruns=snap["overruns"], lateness=snap["lateness_ms"], latency_ms=lat_all,
                frames=[len(a) for a in per_viewer], ends=[e.get("status") for e in ends],
                compare_s=np.array(cmp_times))


def seed_runs(srv: ServerProcess, n: int, duration: float) -> list[int]:
    """Scripted runs to compare (for --load)."""
    ids = []
    with httpx.Client(base_url=srv.url, timeout=600) as http:
        for k in range(n):
            r = http.post("/api/sessions", json={"controller": "idapbc", "gains": {"kp": 0.3 + 0.1 * k},
                                                 "setpoint": {"theta": 0.5}, "duration": duration,
                                                 "realtime": False, "wait": True})
            r.raise_for_status()
            ids.append(r.json()["id"])
    return ids


FLOOR_CODE = """
import gc, json, select, sys
from dataclasses import replace
import numpy as np
from softpneu.server.config import ServerConfig
from softpneu.server.documents import Rows
from softpneu.server.bodies import RigPlanBody
from softpneu.server.loop import drive, set_fifo
from softpneu.server.rigs import SIM, default_rig_kinds
from softpneu.server.spec import build_spec
duration, prio = float(sys.argv[1]), int(sys.argv[2])
spec = build_spec(dict(controller="idapbc", setpoint={"theta": 0.5}, duration=duration, rate=1000.0, realtime=True),
                  default_rig_kinds(ServerConfig()))
spec.kind = replace(SIM, virtual_time=False)  # the wall clock of a hardware rig: the machine's own floor
rig = spec.kind.make(spec)
rig.open()
rig.arm()
body = RigPlanBody(spec, rig)
gc.collect()
gc.freeze()
sched = set_fifo(prio) if prio else "normal"
late = []
class Control:
    def stop_reason(self): return None
    def take_setpoint(self): return None
    def take_commands(self): return []
    def wait(self, timeout):
        select.select([], [], [], timeout)
        return False
def emit(doc):
    if isinstance(doc, Rows):
        late.extend(doc.late.tolist())
c = dict(ticks=0, skipped=0, overruns=0, t=0.0)
drive(spec, body, Control(), emit, c)
a = np.array(late) * 1e3
p50, p99, p999 = np.percentile(a, [50, 99, 99.9])
print(json.dumps(dict(scheduling=sched, ticks=c["ticks"], skipped=c["skipped"], overruns=c["overruns"],
                      lateness=dict(p50=p50, p99=p99, p999=p999, max=a.max()))))
"""


def floor(duration: float, prio: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, "-c", FLOOR_CODE, str(duration), str(prio)], cwd=str(ROOT), env=env,
                         capture_output=True, text=True, check=True, timeout=duration + 120)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    return dict(r, viewers="-", status="completed", scheduling=f"bare loop, no server, {r['scheduling']}",
                compare_s=np.zeros(0), latency_ms=np.zeros(0))


def pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="stream latency and real-time lateness of the experiment server")
    ap.add_argument("--quick", action="store_true", help="5 s sessions instead of 60 s")
    ap.add_argument("--duration", type=float, default=None, help="session length (s), default 60 (quick: 5)")
    ap.add_argument("--viewers", default="0,1,20", help="comma-separated viewer counts")
    ap.add_argument("--view-rate", type=float, default=30.0, help="viewer rate (Hz)")
    ap.add_argument("--load", action="store_true", help="add 20 viewers + a GET /api/compare every second")
    ap.add_argument("--configs", default="thread:0,thread:50,process:0,process:50",
                    help="comma-separated LOOP:PRIORITY server configurations to run side by side "
                         "(SOFTPNEU_LOOP, SOFTPNEU_RT_PRIORITY; priority 0: normal scheduling)")
    args = ap.parse_args(argv)
    duration = args.duration or (5.0 if args.quick else 60.0)
    counts = [int(x) for x in args.viewers.split(",") if x.strip()]
    configs = [tuple(c.split(":")) for c in args.configs.split(",") if c.strip()]
    results = [floor(duration, prio) for prio in (0, 50)]
    with tempfile.TemporaryDirectory(prefix="softpneu-bench-") as tmp:
        for loop_kind, prio in configs:
            env = {"SOFTPNEU_RT_PRIORITY": prio, "SOFTPNEU_LOOP": loop_kind}
            with ServerProcess(str(Path(tmp) / f"bench-{loop_kind}-{prio}.db"), env) as srv:
                for n in counts:
                    results.append(dict(asyncio.run(one_session(srv, n, duration, args.view_rate)), prio=prio))
                if args.load:
                    ids = seed_runs(srv, 10, 10.0 if args.quick else 60.0)
                    results.append(dict(asyncio.run(one_session(srv, 20, duration, args.view_rate,
                                                                compare_ids=ids)), prio=prio))

    print(f"\n### Real-time session, 1 kHz, simulated rig, {duration:g} s "
          f"({platform.python_implementation()} {platform.python_version()}, {os.cpu_count()} cores)\n")
    print("| loop scheduling | viewers | ticks run | missed ticks | overruns | lateness p50 (ms) | p99 (ms) | "
          "p99.9 (ms) | max (ms) | status |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in results:
        late = r["lateness"] or {}
        label = f"{r['viewers']}" + (" + compare/s" if r["compare_s"].size else "")
        print(f"| {r['scheduling']} | {label} | {r['ticks']} | {r['skipped']} | {r['overruns']} | "
              f"{late.get('p50', float('nan')):.3f} | {late.get('p99', float('nan')):.3f} | "
              f"{late.get('p999', float('nan')):.3f} | {late.get('max', float('nan')):.3f} | {r['status']} |")
    print(f"\n### Stream latency, sample creation to client arrival, {args.view_rate:g} Hz per viewer\n")
    print("| loop scheduling | viewers | frames | median (ms) | p90 (ms) | p99 (ms) | max (ms) | frames/viewer/s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in results:
        if not isinstance(r["viewers"], int) or not r["viewers"]:
            continue
        lat = r["latency_ms"]
        label = f"{r['viewers']}" + (" + compare/s" if r["compare_s"].size else "")
        fps = np.mean(r["frames"]) / duration
        print(f"| {r['scheduling']} | {label} | {lat.size} | {pct(lat, 50):.2f} | {pct(lat, 90):.2f} | "
              f"{pct(lat, 99):.2f} | "
              f"{lat.max() if lat.size else float('nan'):.2f} | {fps:.1f} |")
    for r in results:
        if r["compare_s"].size:
            c = r["compare_s"] * 1e3
            print(f"\nGET /api/compare of 10 runs during the session: {c.size} requests, median {pct(c, 50):.0f} ms, "
                  f"max {c.max():.0f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
