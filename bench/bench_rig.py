"""Benchmark of the hardware path: the control loop on the device emulator over a pty.

Starts the server as its own process (``softpneu.server.api.main.serve`` on a free 127.0.0.1 port, a temporary
``experiments.db``), then, one after the other in the same run, for each control rate (default
200 and 500 Hz) and viewer count (default 0 and 20):

1. starts a session on the ``emulator`` rig (the server's device emulator, ``python -m
   softpneu.hardware.emulator --pty``, in its own process; the loop in its own process, as for a real
   rig), PID on the prototype preset at theta* = 0.05,
2. connects that many ``websockets`` clients to its stream at 30 Hz,
3. reads the tick lateness, skipped ticks and overruns from ``GET /api/sessions/{id}`` and the
   link's round-trip times (command written -> its STATE decoded) from the run's ``rig`` event.

On 2 cores the emulator (a Python process advancing the plant in 1 ms steps), the loop process,
the tracker process, the server and the viewers all compete for the CPU: a microcontroller
answers in ~0.1 ms with nothing else to do, so these round trips are an upper bound.

``python bench/bench_rig.py [--quick] [--duration S] [--rates 200,500] [--viewers 0,20]``
prints a Markdown table.
"""

from __future__ import annotations

import argparse
import asyncio
import platform
import sys
import tempfile
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_server import ServerProcess, viewer  # noqa: E402

GAINS = {"Kp": 20.0, "Kd": 2.0, "Ki": 10.0}


async def one(srv: ServerProcess, rate: float, n_viewers: int, duration: float) -> dict:
    async with httpx.AsyncClient(base_url=srv.url, timeout=120) as http:
        r = await http.post("/api/sessions", json={"rig": "emulator", "preset": "prototype", "controller": "pid",
                                                   "gains": GAINS, "setpoint": {"theta": 0.05},
                                                   "duration": duration, "rate": rate})
        r.raise_for_status()
        sid = r.json()["id"]
        tasks = [asyncio.create_task(viewer(f"{srv.ws}/api/sessions/{sid}/stream?rate=30", [], {}))
                 for _ in range(n_viewers)]
        while (await http.get(f"/api/sessions/{sid}")).json()["status"] in ("starting", "running"):
            await asyncio.sleep(0.25)
        await asyncio.gather(*tasks, return_exceptions=True)
        snap = (await http.get(f"/api/sessions/{sid}")).json()
        run = (await http.get(f"/api/runs/{sid}")).json()
    rig = next((e["data"] for e in run["events"] if e["kind"] == "rig"), {})
    link = rig.get("link") or {}
    return dict(rate=rate, viewers=n_viewers, status=snap["status"], error=snap["error"], ticks=snap["ticks"],
                skipped=snap["skipped"], overruns=snap["overruns"], lateness=snap["lateness_ms"] or {},
                rtt=link.get("rtt_ms") or {}, timeouts=link.get("timeouts"), stale=link.get("stale"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--rates", default="200,500")
    ap.add_argument("--viewers", default="0,20")
    ap.add_argument("--quick", action="store_true", help="8 s sessions")
    a = ap.parse_args()
    duration = 8.0 if a.quick else a.duration
    rates = [float(x) for x in a.rates.split(",")]
    viewers = [int(x) for x in a.viewers.split(",")]
    print(f"# hardware path on the emulator ({platform.node()}, {time.strftime('%Y-%m-%d %H:%M')}, "
          f"{duration:g} s per session)\n")
    print("| rate Hz | viewers | status | ticks | skipped | overruns | lateness p50 ms | p99 ms | max ms "
          "| RTT p50 ms | RTT p99 ms | no answer |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp, ServerProcess(str(Path(tmp) / "experiments.db")) as srv:
        for rate in rates:
            for n in viewers:
                r = asyncio.run(one(srv, rate, n, duration))
                lt, rt = r["lateness"], r["rtt"]
                print(f"| {rate:g} | {n} | {r['status']} | {r['ticks']} | {r['skipped']} | {r['overruns']} | "
                      f"{lt.get('p50', float('nan')):.3f} | {lt.get('p99', float('nan')):.3f} | "
                      f"{lt.get('max', float('nan')):.2f} | {rt.get('p50', float('nan')):.3f} | "
                      f"{rt.get('p99', float('nan')):.3f} | {r['timeouts']} |", flush=True)
                if r["error"]:
                    print(f"<!-- {rate:g} Hz, {n} viewers: {r['error']} -->")


if __name__ == "__main__":
    main()
