"""Take the screenshots of docs/panel.md: ``python docs/panel/screenshots.py URL [RIG]`` against a running
``softpneu serve`` (any store: it adds two plan runs and an experiment, on the sim rig with noisy sensor
models, each trial its own seed, or on RIG, e.g. ``emulator``: two controllers, two trials of an 8 s
plan, rest 30 s, whose trials differ by the rig's noise). Headless Debian Chromium through Playwright at
1280x800 (software WebGL); the PNGs land next to this file."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import httpx
from playwright import sync_api

HERE = Path(__file__).resolve().parent
PLAN = {"duration": 4.0, "steps": [{"at": 0, "setpoint": {"theta": 0.3}}, {"at": 1.0, "disturbances": {"f0": 0.05}},
                                   {"at": 2.0, "setpoint": {"theta": 0.45}}]}


EMULATOR_PLAN = {"duration": 8.0, "steps": [{"at": 0, "setpoint": {"theta": 0.05}},
                                            {"at": 4.0, "setpoint": {"theta": 0.08}}]}
EMULATOR_ARMS = [{"name": "idapbc", "gains": {"kp": 1.0, "ki": 80.0, "alpha_p": 40.0}},
                 {"name": "pid", "gains": {"Kp": 20.0, "Kd": 2.0, "Ki": 10.0}}]


def main(url: str, rig: str = "sim") -> None:
    http = httpx.Client(base_url=url, timeout=300)
    runs = []
    for kp in (0.5, 1.0):
        r = http.post("/api/sessions", json={"controller": "idapbc", "gains": {"kp": kp}, "plan": PLAN,
                                             "realtime": False, "wait": True, "tags": ["docs"]})
        r.raise_for_status()
        runs.append(r.json()["id"])
    if rig == "sim":
        # the tracker's and the pressure sensors' noise, trial k with the seed 1 + k: the trials differ by it
        body = {"plan": PLAN, "controllers": [{"name": "idapbc"}, {"name": "backstepping"}], "trials": 3,
                "sensors": {"tracker_noise": 0.004, "pressure_noise": 0.01, "seed": 1}}
    else:
        body = {"plan": EMULATOR_PLAN, "controllers": EMULATOR_ARMS, "trials": 2, "rest": 30.0, "rig": rig}
    r = http.post("/api/experiments", json=dict(body, name=f"docs: two laws on {rig}"))
    r.raise_for_status()
    eid = r.json()["id"]
    while http.get(f"/api/experiments/{eid}").json()["status"] == "running":
        time.sleep(1)
    with sync_api.sync_playwright() as pw:
        b = pw.chromium.launch(executable_path="/usr/bin/chromium",
                               args=["--headless", "--no-sandbox", "--disable-gpu"])
        page = b.new_context(viewport={"width": 1280, "height": 800}).new_page()

        def shot(address: str, name: str, ready: str) -> None:
            page.goto(url + "/" + address)
            page.wait_for_function("window.softpneu && window.softpneu.ready === true", timeout=60_000)
            page.wait_for_function(ready, timeout=60_000)
            page.wait_for_timeout(2500)  # the 3D view's first frames
            page.screenshot(path=str(HERE / name))

        # Live during a session: started from the form, as a user does
        page.goto(url + "/#/live")
        page.wait_for_function("window.softpneu && window.softpneu.ready === true", timeout=60_000)
        page.fill("#theta", "0.5")
        page.fill("#f0", "1")
        page.fill("#duration", "30")
        page.click("#start")
        page.wait_for_function("window.softpneu.latest && window.softpneu.latest.t > 6", timeout=60_000)
        page.screenshot(path=str(HERE / "live.png"))
        page.keyboard.press("Escape")
        page.wait_for_function("window.softpneu.end !== null", timeout=60_000)
        shot(f"#/runs/{runs[0]}", "run.png", "window.softpneu.runPage.drawn > 0")
        over = page.locator("#run-plots .u-over").first
        box = over.bounding_box()
        over.hover(position={"x": box["width"] * 0.62, "y": box["height"] / 2})
        page.wait_for_timeout(2500)
        page.screenshot(path=str(HERE / "run.png"))
        shot(f"#/compare?runs={runs[0]},{runs[1]}&align=step&step=2&channels=theta,P1", "compare.png",
             "window.softpneu.compare !== null")
        page.goto(url + f"/?view3d=0#/experiments/{eid}")
        page.wait_for_function("(window.softpneuExperiments.overlay || {}).runs", timeout=60_000)
        page.fill("#exp-step", "1")
        page.dispatch_event("#exp-step", "change")
        page.wait_for_function("window.softpneuExperiments.overlay.step === 1", timeout=60_000)
        page.wait_for_timeout(1000)
        page.screenshot(path=str(HERE / "experiment.png"))
        b.close()


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "http://127.0.0.1:8000",
         sys.argv[2] if len(sys.argv) > 2 else "sim")
