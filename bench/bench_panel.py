"""Benchmark of the browser panel: its frame rate, the server's CPU for streaming and the 3D view, first load.

Starts the server as its own process (``softpneu.server.api.main.serve`` on a free 127.0.0.1 port, a temporary
``experiments.db``, what ``softpneu serve`` runs; ``bench_server.ServerProcess``) and Debian's Chromium
headless through Playwright (``/usr/bin/chromium``, software WebGL: no GPU here). Then, one after the
other in the same run, each over the same window of a real-time 1 kHz session (IDA-PBC, planar,
theta* = 0.5, f0 = 2):

1. ``no page``: the session alone;
2. ``page, no 3D``: the panel open at ``/?view3d=0`` (the live stream at 60 Hz and the uPlot plots);
3. ``page + 3D`` in two forms, interleaved and repeated (``--repeats``, the order alternating): the
   panel with the 3D view (the stream, the plots, and the viser scene redrawn at 30 Hz through the
   ``/viser/`` proxy), its frame on the page's own origin (``/?view3d=same``: the frame shares the
   page's renderer process and main thread, as before) and on the other loopback name (the page at
   127.0.0.1, the frame at localhost: a cross-site frame, which Chromium's site isolation renders in a
   process of its own; the panel's default on loopback).

For each: the server process's CPU time over the window (``psutil``: user + system, all threads: the
control loop, uvicorn, the stream, the 3D view's thread, viser's event loop and the proxy) as a share of
one core; the 3D view's own drawing time (``busy_s`` of ``GET /api/view3d``: geometry and messages, its
thread only); the browser's frame rate (``requestAnimationFrame`` callbacks per second in the page, and
in the 3D view's iframe) and the page's plot redraws; Chromium's CPU (all its processes); and the
session's missed ticks. The differences between the rows are the cost of streaming and of 3D updates.

First load: a new browser context (empty cache) opens ``/`` on loopback ``--loads`` times; the
navigation timing (``responseEnd``, ``DOMContentLoaded``, ``load``), the time until the panel is ready
(controllers, runs and presets loaded, form built: ``window.softpneu.ready``) and until the 3D view's
canvas exists, from the start of navigation.

``python bench/bench_panel.py [--quick] [--window S] [--loads N] [--repeats N]`` prints Markdown tables,
each row with the machine's load average at its end (the machine is shared: the ratios between rows
measured side by side are the figures that count).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import httpx
import psutil
from playwright import sync_api

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_server import ServerProcess  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEWPORT = {"width": 1280, "height": 800}  # the dashboard's smallest screen (docs/panel.md)
TARGET_REDRAWS = 30.0  # the live plots redraw at least this often, four plots and the 3D view open
SAME, OWN = "page + 3D, frame same origin (old)", "page + 3D, frame own process (new)"
#: the page's address per configuration
PAGES = {"page, no 3D": "/?view3d=0", SAME: "/?view3d=same", OWN: "/"}

# requestAnimationFrame counter, installed in the page and in the 3D view's frame
RAF = """() => { if (window.__raf) return; window.__raf = 0;
  const f = () => { window.__raf++; requestAnimationFrame(f); }; requestAnimationFrame(f); }"""


def cpu_seconds(proc: psutil.Process) -> float:
    t = proc.cpu_times()
    return t.user + t.system


def chromium_seconds() -> float:
    """CPU time of every Chromium process this script started."""
    total = 0.0
    for p in psutil.Process(os.getpid()).children(recursive=True):
        try:
            if "chrom" in p.name():
                total += cpu_seconds(p)
        except psutil.Error:
            pass
    return total


def measure(srv: ServerProcess, http: httpx.Client, browser: sync_api.Browser | None, mode: str,
            window: float) -> dict:
    """One configuration over ``window`` seconds of a running session (started for it)."""
    ctx = page = frame = None
    if browser is None:
        r = http.post("/api/sessions", json={"controller": "idapbc", "setpoint": {"theta": 0.5},
                                             "duration": window + 8, "rate": 1000.0, "realtime": True,
                                             "disturbances": {"f0": 2.0}})
        r.raise_for_status()
        sid = r.json()["id"]
    else:  # started from the form, as a user does: the stream and the 3D view follow it
        ctx = browser.new_context(viewport=VIEWPORT)
        page = ctx.new_page()
        page.goto(srv.url + PAGES[mode])
        page.wait_for_function("window.softpneu && window.softpneu.ready === true", timeout=30_000)
        page.select_option("#controller", "idapbc")
        page.fill("#theta", "0.5")
        page.fill("#f0", "2")
        page.fill("#duration", str(window + 8))
        page.click("#start")
        page.wait_for_function("window.softpneu.frames > 10", timeout=30_000)
        sid = page.evaluate("window.softpneu.session")
        plots = page.evaluate("Object.values(window.softpneu.plots).filter((s) => s.length).length")
        if mode in (SAME, OWN):
            page.frame_locator("#view3d-frame").locator("canvas").first.wait_for(timeout=30_000)
            frame = next(f for f in page.frames if "/viser/" in f.url)
        page.evaluate(RAF)
        if frame is not None:
            frame.evaluate(RAF)
    time.sleep(1.0)  # settle
    proc = psutil.Process(srv.proc.pid)
    loops = proc.children()  # loop=process: the session's own loop process
    v0 = http.get("/api/view3d").json()
    l0 = sum(cpu_seconds(p) for p in loops)
    c0, b0, w0 = cpu_seconds(proc), chromium_seconds(), time.perf_counter()
    raf0 = page.evaluate("[window.__raf, window.softpneu.framesAll, window.softpneu.redraws]") if page else None
    fraf0 = frame.evaluate("window.__raf") if frame else None
    time.sleep(window)
    c1, b1, w1 = cpu_seconds(proc), chromium_seconds(), time.perf_counter()
    l1 = sum(cpu_seconds(p) for p in loops)
    raf1 = page.evaluate("[window.__raf, window.softpneu.framesAll, window.softpneu.redraws]") if page else None
    fraf1 = frame.evaluate("window.__raf") if frame else None
    v1 = http.get("/api/view3d").json()
    wall = w1 - w0
    out = dict(mode=mode, wall=wall, server_cpu=(c1 - c0) / wall, loop_cpu=(l1 - l0) / wall if loops else None,
               chromium_cpu=(b1 - b0) / wall if page else None,
               view_busy=(v1["busy_s"] - v0["busy_s"]) / wall, view_updates=(v1["updates"] - v0["updates"]) / wall,
               fps=(raf1[0] - raf0[0]) / wall if page else None,
               stream_fps=(raf1[1] - raf0[1]) / wall if page else None,
               redraw_fps=(raf1[2] - raf0[2]) / wall if page else None,
               frame_fps=(fraf1 - fraf0) / wall if frame else None, plots=plots if page else None,
               load=os.getloadavg()[0], frame_url=frame.url.split("/viser/")[0] if frame else None)
    http.post(f"/api/sessions/{sid}/stop")
    snap = http.get(f"/api/sessions/{sid}").json()
    out.update(skipped=snap["skipped"], ticks=snap["ticks"], p99=(snap.get("lateness_ms") or {}).get("p99"))
    if ctx is not None:
        ctx.close()
    return out


def first_loads(srv: ServerProcess, browser: sync_api.Browser, n: int) -> list[dict]:
    out = []
    for _ in range(n):
        ctx = browser.new_context(viewport=VIEWPORT)  # a new context: nothing cached
        page = ctx.new_page()
        page.goto(srv.url + "/")
        page.wait_for_function("window.softpneu && window.softpneu.ready === true", timeout=30_000)
        ready = page.evaluate("performance.now()")
        page.frame_locator("#view3d-frame").locator("canvas").first.wait_for(timeout=30_000)
        canvas = page.evaluate("performance.now()")
        nav = page.evaluate("""() => { const n = performance.getEntriesByType('navigation')[0];
            return {response: n.responseEnd, dcl: n.domContentLoadedEventEnd, load: n.loadEventEnd}; }""")
        size = page.evaluate("""() => performance.getEntriesByType('resource').concat(
            performance.getEntriesByType('navigation')).reduce((a, e) => a + (e.transferSize || 0), 0)""")
        out.append(dict(nav, ready=ready, canvas=canvas, bytes=size))
        ctx.close()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="frame rate, server CPU and first load of the browser panel")
    ap.add_argument("--window", type=float, default=20.0, help="measurement window per configuration (s)")
    ap.add_argument("--loads", type=int, default=5, help="first loads to time")
    ap.add_argument("--quick", action="store_true", help="6 s windows, 3 loads, 2 repeats")
    ap.add_argument("--repeats", type=int, default=3, help="repeats of the two page + 3D configurations")
    ap.add_argument("--loop", choices=["thread", "process"], default="thread",
                    help="where the session's control loop runs (SOFTPNEU_LOOP)")
    args = ap.parse_args(argv)
    window, loads, repeats = (6.0, 3, 2) if args.quick else (args.window, args.loads, args.repeats)
    print(f"bench_panel: {platform.python_version()}, {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.2f}, window {window:g} s, loop {args.loop}")
    with tempfile.TemporaryDirectory(prefix="softpneu-bench-panel-") as tmp, \
            ServerProcess(str(Path(tmp) / "experiments.db"), {"SOFTPNEU_LOOP": args.loop}) as srv, \
            httpx.Client(base_url=srv.url, timeout=60) as http, sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            rows = [measure(srv, http, None, "no page", window),
                    measure(srv, http, browser, "page, no 3D", window)]
            for k in range(repeats):  # interleaved, the order alternating
                for mode in ((SAME, OWN) if k % 2 == 0 else (OWN, SAME)):
                    rows.append(measure(srv, http, browser, mode, window))
            loads_ = first_loads(srv, browser, loads)
        finally:
            browser.close()

    def f(x, spec=".1f", scale=1.0):
        return "-" if x is None else format(x * scale, spec)

    print(f"\n### With the panel open on a real-time 1 kHz session ({window:g} s window each, side by side)\n")
    print("| configuration | server CPU (% of a core) | loop process CPU | of which 3D drawing thread | 3D updates/s | "
          "page frames/s (rAF) | 3D iframe frames/s | stream frames/s | live plots | plot redraws/s | "
          "Chromium CPU (% of a core) | missed ticks | lateness p99 (ms) | load average |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['mode']} | {f(r['server_cpu'], '.1f', 100)} | {f(r['loop_cpu'], '.1f', 100)} | "
              f"{f(r['view_busy'], '.1f', 100)} | "
              f"{f(r['view_updates'])} | {f(r['fps'])} | {f(r['frame_fps'])} | {f(r['stream_fps'])} | "
              f"{r['plots'] if r['plots'] is not None else '-'} | "
              f"{f(r['redraw_fps'])} | {f(r['chromium_cpu'], '.0f', 100)} | {r['skipped']} | {f(r['p99'], '.2f')} | "
              f"{r['load']:.1f} |")
    med = {m: {k: statistics.median(r[k] for r in rows if r["mode"] == m) for k in ("fps", "redraw_fps", "frame_fps")}
           for m in (SAME, OWN)}
    old, new = med[SAME], med[OWN]
    print(f"\nMedians over {repeats} repeats: frame on the page's origin {old['fps']:.1f} page frames/s, "
          f"{old['redraw_fps']:.1f} plot redraws/s; frame in its own process {new['fps']:.1f} page frames/s, "
          f"{new['redraw_fps']:.1f} plot redraws/s (x{new['redraw_fps'] / max(old['redraw_fps'], 1e-9):.2f}); "
          f"the 3D frame itself {old['frame_fps']:.1f} vs {new['frame_fps']:.1f} frames/s.")
    with3d = med[OWN]
    verdict = "meets" if with3d["redraw_fps"] >= TARGET_REDRAWS else "MISSES"
    print(f"\nLive plots with {rows[-1]['plots']} plots and the 3D view open (the panel's default): "
          f"{with3d['redraw_fps']:.1f} redraws/s, {verdict} the {TARGET_REDRAWS:g} Hz target.")
    base = rows[0]["server_cpu"]
    own = statistics.median(r["server_cpu"] for r in rows if r["mode"] == OWN)
    print(f"\nServer CPU for streaming to the page: {100 * (rows[1]['server_cpu'] - base):+.1f} % of a core; "
          f"for the 3D view on top: {100 * (own - rows[1]['server_cpu']):+.1f} %.")
    med = {k: statistics.median(x[k] for x in loads_) for k in loads_[0]}
    print(f"\n### First load of the panel on loopback (new browser context each, median of {len(loads_)})\n")
    print("| HTML received (ms) | DOMContentLoaded (ms) | load (ms) | panel ready (ms) | 3D canvas (ms) | "
          "bytes transferred |")
    print("| --- | --- | --- | --- | --- | --- |")
    print(f"| {med['response']:.0f} | {med['dcl']:.0f} | {med['load']:.0f} | {med['ready']:.0f} | "
          f"{med['canvas']:.0f} | {med['bytes'] / 1e3:.0f} kB |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
