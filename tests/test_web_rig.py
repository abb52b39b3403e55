"""The panel on the hardware path: a session on the emulator rig started from the form, the rig's
limits shown next to the field, STOP ALL disarming the device. A real uvicorn server, the server's
device emulator over a pty, Playwright with Debian's Chromium (headless)."""

from __future__ import annotations

import pytest
from livesupport import wait_for
from websupport import panel

from softpneu.hardware import protocol as proto
from softpneu.hardware.serialrig import DeviceLink
from softpneu.server.rigs import emulators


@pytest.fixture(scope="module")
def live(live_server):
    srv = live_server(timeout=30)
    yield srv.base, srv.http
    emulators.stop_all()


@pytest.mark.realtime
def test_an_emulator_session_from_the_panel_and_stop_all_disarms_it(live, browser):
    base, http = live
    with panel(browser, base + "/?view3d=0") as page:
        page.select_option("#rig", "emulator")
        page.select_option("#plant", "planar")
        page.select_option("#controller", "pid")
        for name, value in (("Kp", "20"), ("Kd", "2"), ("Ki", "10")):
            page.fill(f"#gain-{name}", value)
        # theta* = 0.2 needs 3.22 bar: below the supply, above the rig's soft limit: refused at its field
        page.fill("#theta", "0.2")
        page.fill("#duration", "30")
        before = len(http.get("/api/sessions").json()["sessions"])
        page.click("#start")
        page.wait_for_function("document.getElementById('err-setpoint.theta').textContent.length > 0",
                               timeout=60_000)
        assert page.inner_text('[id="err-setpoint.theta"]') == ("the equilibrium needs 3.22 bar, above the rig's soft "
                                                                "pressure limit 3 bar")
        assert len(http.get("/api/sessions").json()["sessions"]) == before

        page.fill("#theta", "0.05")
        page.click("#start")
        page.wait_for_function("window.softpneu.frames > 20 && window.softpneu.latest.P1 > 1.05", timeout=60_000)
        sid = page.evaluate("window.softpneu.session")
        snap = http.get(f"/api/sessions/{sid}").json()
        assert snap["rig"] == "emulator" and snap["loop"] == "process" and snap["rate"] == 200.0
        page.click("#stop-all")
        page.wait_for_function("window.softpneu.end !== null", timeout=60_000)
        assert http.get(f"/api/sessions/{sid}").json()["status"] == "stopped"

    # the device the session drove is disarmed, its valves at the closed pulse
    emu = emulators.get(False)
    link = DeviceLink(emu.device, 921600)
    try:
        assert wait_for(lambda: isinstance(link.request(proto.Disarm, timeout=0.2), proto.State), 5.0)
        st = link.request(proto.Disarm, timeout=0.5)
        assert isinstance(st, proto.State) and not st.armed and st.servo_us[0] == 750
        assert not st.flags & (proto.Flag.OVERPRESSURE | proto.Flag.WATCHDOG)  # a DISARM, not a trip
    finally:
        link.close()
    run = http.get(f"/api/runs/{sid}").json()
    link_stats = next(e for e in run["events"] if e["kind"] == "rig")["data"]["link"]
    assert link_stats["frames"] > 100 and link_stats["rejected"] == {}
