"""The rig page and the venting wait on the hardware path: the idle emulator's state (pressures, servo,
limits, trip, watchdog) on the rig page and in the header, Clear fault answered, and a session started on
the emulator rig the moment the previous one ends (by a script; the idle page follows it) waits `venting`
(shown by the page, as its status or afterwards as "vented N s first", and by the API) and then completes.
A real uvicorn server, the server's device emulator over a pty, Playwright with Debian's Chromium."""

from __future__ import annotations

import re
import time

import httpx
import pytest
from livesupport import running_server, wait_for
from websupport import panel

from softpneu.server.rigs import emulators


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    with running_server(str(tmp_path_factory.mktemp("rigpage") / "experiments.db")) as port:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=240) as http:
            yield f"http://127.0.0.1:{port}", http
    emulators.stop_all()


@pytest.mark.parametrize("size", [(1280, 800), (1440, 1000)], ids=lambda s: f"{s[0]}x{s[1]}")
def test_the_idle_rig_page_shows_the_emulators_pressures(live, browser, size):
    base, http = live
    with panel(browser, base + "/?view3d=0#/rig?kind=emulator", *size) as page:
        page.wait_for_function("(window.softpneuRig.state || {}).kind === 'emulator' && "
                               "window.softpneuRig.state.connected === true", timeout=240_000)
        st = page.evaluate("window.softpneuRig.state")
        api = http.get("/api/rigs/emulator/state").json()
        assert st["busy"] is None and api["busy"] is None
        # the emulator at rest: atmospheric, valves closed, nothing latched, the watchdog's period
        assert st["pressures"][0] == pytest.approx(1.0, abs=0.05)
        assert api["pressures"][0] == pytest.approx(1.0, abs=0.05)
        assert st["servo_us"] == [750] and st["trip"] is False and st["watchdog_ms"] > 0
        assert st["soft_limit"] == 3.0 and st["hard_limit"] == 3.1
        text = page.inner_text('#rig-table tr[data-name="pressure P1"]')
        shown = float(re.match(r"pressure P1\s+([0-9.]+) bar", text).group(1))
        assert shown == pytest.approx(1.0, abs=0.05)
        assert "no" in page.inner_text('#rig-table tr[data-name="trip latched"]')
        assert page.locator('#rig-bars .bar[data-chamber="1"] .limit.hard').count() == 1
        assert "rig emulator" in page.inner_text("#rig-state") and "P1 1.0" in page.inner_text("#rig-state")
        # polled, at most 5 Hz (one request in flight, every 0.5 s here)
        n0 = page.evaluate("window.softpneuRig.polls")
        page.wait_for_timeout(2000)
        n1 = page.evaluate("window.softpneuRig.polls")
        assert 1 <= n1 - n0 <= 10
        # nothing latched: Clear fault answers with the device's flags
        page.click("#rig-clear")
        page.wait_for_function("window.softpneuRig.cleared.length === 1", timeout=30_000)
        assert page.inner_text("#rig-clear-msg").startswith("cleared; flags now")


def test_a_session_right_after_another_waits_venting_then_completes(live, browser):
    base, http = live
    with panel(browser, base + "/?view3d=0") as page:
        page.select_option("#rig", "emulator")
        page.select_option("#controller", "pid")
        for name, value in (("Kp", "20"), ("Kd", "2"), ("Ki", "10")):
            page.fill(f"#gain-{name}", value)
        page.fill("#theta", "0.1")
        page.fill("#duration", "3")
        page.click("#start")
        page.wait_for_function("window.softpneu.session !== null", timeout=240_000)
        first = page.evaluate("window.softpneu.session")
        # the next session the moment this one ends: started by a script (the page's own click came 1-3 s
        # after the end with a CPU hog on the other core, and the chamber of a 0.1 rad run vents in about 2 s)
        # and followed by the idle page, which shows its venting wait
        assert wait_for(lambda: http.get(f"/api/sessions/{first}").json()["status"] not in ("starting", "running",
                                                                                            "venting"),
                        240.0, poll=0.02)
        ended = time.monotonic()
        body = {"rig": "emulator", "controller": "pid", "gains": {"Kp": 20.0, "Kd": 2.0, "Ki": 10.0},
                "setpoint": {"theta": 0.1}, "duration": 3.0}
        r = http.post("/api/sessions", json=body)
        assert r.status_code == 201, r.text
        sid, gap = r.json()["id"], time.monotonic() - ended
        # (on a starved machine the emulator may miss the loop's deadline and the rig abort the run: the
        # chambers are pressurised either way, which is what the next session meets)
        assert http.get(f"/api/sessions/{first}").json()["status"] in ("completed", "aborted")
        assert gap < 10.0, gap
        page.wait_for_function(f"window.softpneu.session === {sid}", timeout=60_000)
        assert page.inner_text("#session-origin") == "(started elsewhere)"
        page.wait_for_function("window.softpneu.end !== null", timeout=120_000)
        assert page.evaluate("window.softpneu.end.status") == "completed"
        snap = http.get(f"/api/sessions/{sid}").json()
        assert snap["status"] == "completed" and snap["error"] is None
        # the wait: shown by the page (as the status while it lasts, or after it as "vented N s first": a
        # wait shorter than the page's 1 Hz poll is seen only then), then the run went on within the tolerance
        v = snap["venting"]
        if v is None:  # what the failure needs to say: how the first run ended, and its chamber's last pressure
            p1 = http.get(f"/api/runs/{first}/samples", params={"channels": "P1"}).json()["samples"]["P1"]
            first_run = http.get(f"/api/runs/{first}").json()
            raise AssertionError(f"no venting wait: gap {gap:.3f} s, the first run {first_run['status']} "
                                 f"({first_run.get('error')}), its last P1 {p1[-3:] if p1 else None}")
        assert v["vented"] is True and v["waited_s"] > 0 and abs(v["gauge"][0]) <= v["tolerance"], (gap, v)
        page.wait_for_function("window.softpneu.ventingSeen === true", timeout=30_000)
        assert page.inner_text("#session-vented") == f"· vented {v['waited_s']:.1f} s first"
        run = http.get(f"/api/runs/{sid}").json()
        assert [e["kind"] for e in run["events"]].count("venting") == 1
