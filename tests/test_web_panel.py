"""The browser panel (web/) on a real uvicorn server, driven by Playwright with Chromium (tests/websupport.py)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def live(live_server):
    srv = live_server()
    return srv.base, srv.http


@pytest.fixture
def page(live, browser):
    base, http = live
    ctx = browser.new_context(viewport={"width": 1280, "height": 900})
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(base + "/")
    pg.wait_for_function("window.softpneu && window.softpneu.ready === true", timeout=60_000)
    yield pg
    http.post("/api/stop")
    ctx.close()
    assert not errors, errors


def _js(page, expr: str):
    return page.evaluate(expr)


def test_page_and_static_files_are_served(live):
    base, http = live
    r = http.get("/")
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    for path in ("/web/api.js", "/web/plans.js", "/web/app.js", "/web/sweeps.js", "/web/experiments.js",
                 "/web/style.css",
                 "/web/vendor/uPlot-1.6.32.iife.min.js", "/web/vendor/uPlot-1.6.32.min.css"):
        assert http.get(path).status_code == 200, path
    assert "/" not in http.get("/openapi.json").json()["paths"]
    assert http.get("/api/nothing").json()["detail"][0]["loc"] == ["path"]


def test_page_lists_the_controllers(page, live):
    _, http = live
    names = {c["name"] for c in http.get("/api/controllers").json()["controllers"] if c["plant"] == "planar"}
    options = set(page.eval_on_selector_all("#controller option", "os => os.map(o => o.value)"))
    assert options == names
    assert page.input_value("#gain-kp") == "0.5"  # the schema's default
    page.select_option("#plant", "spatial")
    assert page.is_visible("#gamma")
    page.select_option("#plant", "planar")
    assert not page.is_visible("#gamma")


def test_page_reads_the_statuses_and_channels_from_api_meta(page, live):
    _, http = live
    meta = http.get("/api/meta").json()
    assert _js(page, "window.softpneu.meta") == meta
    options = page.eval_on_selector_all("#f-status option", "os => os.map(o => o.value)")
    assert options == [""] + meta["statuses"]  # "any", then the server's statuses in order


def test_idapbc_session_approaches_the_setpoint_stops_and_is_in_the_history(page, live):
    _, http = live
    page.select_option("#controller", "idapbc")
    page.fill("#theta", "0.5")
    page.fill("#duration", "30")
    page.click("#start")
    page.wait_for_function("window.softpneu.frames > 5", timeout=60_000)
    sid = _js(page, "window.softpneu.session")
    assert http.get(f"/api/sessions/{sid}").json()["status"] == "running"
    # theta rises towards theta* = 0.5 (about 0.25 after 1.5 s with the paper's gains)
    page.wait_for_function("window.softpneu.latest.theta > 0.2", timeout=60_000)
    latest = _js(page, "window.softpneu.latest")
    assert latest["theta_ref"] == pytest.approx(0.5)
    assert abs(latest["theta"] - 0.5) < 0.3
    n, nt = _js(page, "[window.softpneu.buffers.theta.length, window.softpneu.buffers.t.length]")  # one moment
    assert n > 10 and nt == n
    page.click("#stop")
    page.wait_for_function("window.softpneu.end !== null", timeout=60_000)
    assert _js(page, "window.softpneu.end.status") == "stopped"
    assert http.get(f"/api/sessions/{sid}").json()["status"] == "stopped"
    row = page.locator(f'#runs tbody tr[data-run="{sid}"]')
    row.wait_for(state="attached", timeout=5_000)  # on the Runs page (#/runs)
    assert "idapbc" in row.inner_text() and "stopped" in row.inner_text()


def test_gain_out_of_bounds_shows_the_message_and_starts_nothing(page, live):
    _, http = live
    before = len(http.get("/api/sessions").json()["sessions"])
    page.select_option("#controller", "idapbc")
    page.fill("#gain-kp", "-1")
    page.click("#start")
    err = page.locator('[id="err-gains.kp"]')
    err.wait_for(state="visible", timeout=5_000)
    page.wait_for_function("window.softpneu.status === 'invalid'", timeout=5_000)
    assert err.inner_text() == "-1 is outside (0, 100]"  # the server's own message (POST /api/check)
    assert _js(page, "window.softpneu.session") is None
    assert len(http.get("/api/sessions").json()["sessions"]) == before


def test_server_422_is_shown_next_to_its_field(page, live):
    _, http = live
    before = len(http.get("/api/sessions").json()["sessions"])
    page.fill("#theta", "5")  # unreachable: only the server knows
    page.click("#start")
    page.wait_for_function("window.softpneu.status === 'invalid'", timeout=5_000)
    assert "outside" in page.locator('[id="err-setpoint.theta"]').inner_text()
    assert len(http.get("/api/sessions").json()["sessions"]) == before


def test_emergency_stop_ends_a_running_session(page, live):
    _, http = live
    page.fill("#duration", "30")
    page.click("#start")
    page.wait_for_function("window.softpneu.frames > 2", timeout=60_000)
    sid = _js(page, "window.softpneu.session")
    page.click("#stop-all")
    page.wait_for_function("window.softpneu.end !== null", timeout=60_000)
    assert _js(page, "window.softpneu.end.status") == "stopped"
    page.wait_for_function("window.softpneu.stoppedAll !== undefined", timeout=60_000)
    assert _js(page, "window.softpneu.stoppedAll") == [sid]
    assert http.get("/api/sessions?active=true").json()["sessions"] == []


def test_setpoint_changes_while_the_run_goes(page, live):
    _, http = live
    page.select_option("#controller", "idapbc")
    page.fill("#theta", "0.5")
    page.fill("#duration", "30")
    assert page.is_disabled("#set-theta")  # nothing running yet
    page.click("#start")
    page.wait_for_function("window.softpneu.frames > 2", timeout=60_000)
    assert _js(page, "window.softpneu.latest.theta_ref") == pytest.approx(0.5)
    sid = _js(page, "window.softpneu.session")
    page.fill("#theta", "0.3")
    page.click("#set-theta")
    page.wait_for_function("Math.abs(window.softpneu.latest.theta_ref - 0.3) < 1e-6", timeout=5_000)
    assert _js(page, "window.softpneu.session") == sid  # the same run, not a new one
    assert http.get(f"/api/sessions/{sid}").json()["setpoint"]["theta"] == pytest.approx(0.3)
    page.click("#stop")
    page.wait_for_function("window.softpneu.end !== null", timeout=60_000)
    assert page.is_disabled("#set-theta")
    kinds = [e["kind"] for e in http.get(f"/api/runs/{sid}").json()["events"]]
    assert "setpoint" in kinds


def test_stability_badge_follows_the_gains(page):
    page.select_option("#controller", "idapbc")
    page.fill("#theta", "0.5")
    # the paper's gains: condition (25) fails (lambda_min(Theta(25)) < 0)
    page.wait_for_function("""() => { const s = window.softpneu.stability;
        return s && s.controller === 'idapbc' && s.setpoint[0] === 0.5 && !!s.conditions; }""", timeout=60_000)
    badge = page.locator("#stability")
    # amber, not red: the paper's sufficient conditions fail, the linearised loop is stable (with its damping)
    rep = _js(page, "window.softpneu.stability")
    assert rep["holds"] is False and rep["local"]["stable"] is True
    zeta = rep["local"]["least_damped"]["damping"]
    assert 0 < zeta < 1
    assert "badge-warn" in badge.get_attribute("class")
    assert badge.inner_text() == ("the paper's sufficient conditions are not met ((25) lambda_min(Theta(25)) > 0, "
                                  f"margin {next(c for c in rep['conditions'] if not c['holds'])['margin']:.3f}), "
                                  f"the linearised loop is stable (ζ = {zeta:.3f})")
    # red only when the linearised loop is unstable: the PID law (its default gains) at the same setpoint
    page.select_option("#controller", "pid")
    page.wait_for_function("""() => { const s = window.softpneu.stability;
        return s && s.controller === 'pid' && s.setpoint[0] === 0.5 && !!s.local; }""", timeout=60_000)
    assert _js(page, "window.softpneu.stability.local.stable") is False
    assert "badge-fail" in badge.get_attribute("class")
    assert badge.inner_text().startswith("unstable: the linearised loop is unstable (ζ = ")
    page.select_option("#controller", "regulator")
    page.fill("#theta", "0.2")
    page.wait_for_function("""() => { const s = window.softpneu.stability;
        return s && s.controller === 'regulator' && s.setpoint[0] === 0.2; }""", timeout=60_000)
    assert "badge-ok" in badge.get_attribute("class")
    assert badge.inner_text().startswith("stable")
    # an invalid gain sends nothing and says which field to fix
    page.fill("#gain-kp", "-1")
    page.wait_for_function("window.softpneu.stability && window.softpneu.stability.invalid", timeout=5_000)
    assert "gains.kp" in badge.inner_text()


def test_compare_two_runs(page, live):
    _, http = live
    ids = []
    for kp in (0.5, 1.0):
        r = http.post("/api/sessions", json={"controller": "idapbc", "setpoint": {"theta": 0.3}, "duration": 0.5,
                                             "realtime": False, "wait": True, "gains": {"kp": kp}})
        assert r.status_code == 201, r.text
        ids.append(r.json()["id"])
    page.evaluate("location.hash = '#/runs'")  # the Runs page
    page.click("#refresh-runs")
    for rid in ids:
        cb = page.locator(f'#runs tbody tr[data-run="{rid}"] input.cmp')
        cb.wait_for(timeout=5_000)
        cb.check()
    page.click("#compare-runs")
    page.wait_for_function("window.softpneu.compare !== null", timeout=60_000)
    assert _js(page, "window.softpneu.compare.runs") == ids
    assert _js(page, "window.softpneu.compare.series.length") == 2
    assert page.locator("#plot-compare canvas").count() == 1
    differ = page.locator("#compare-differ tbody tr")
    assert differ.count() == 1  # only the gain that differs
    assert "gains.kp" in differ.first.inner_text()
    assert "0.500" in differ.first.inner_text() and "1.000" in differ.first.inner_text()
    assert page.locator('#compare-metrics tbody tr[data-name="theta_iae"]').count() == 1
