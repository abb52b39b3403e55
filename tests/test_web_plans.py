"""The panel's plan editor and pause/resume (web/plans.js, web/app.js) on a real uvicorn server, driven by
Playwright with Debian's Chromium (headless; tests/websupport.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from websupport import add_plan_row, panel


@pytest.fixture(scope="module")
def live(live_server):
    srv = live_server(timeout=120)
    yield srv.base, srv.http
    srv.http.post("/api/stop")


def _row(page, i: int):
    return page.locator(f'#plan-steps tbody tr[data-step="{i}"]')


def _fill_two_steps(page, theta1: str) -> None:
    """Step 0: theta* 0.3 at 0 s (the editor's first row); step 1: theta* ``theta1`` at 1.5 s; 3 s in all."""
    page.check("#use-plan")
    page.fill("#plan-duration", "3")
    _row(page, 0).locator('input[data-key="setpoint.theta"]').fill("0.3")
    row = add_plan_row(page)
    row.locator('input[data-key="at"]').fill("1.5")
    row.locator('input[data-key="setpoint.theta"]').fill(theta1)


def test_a_two_step_plan_built_in_the_table_runs_to_completion(live, browser):
    base, http = live
    with panel(browser, base + "/?view3d=0") as page:
        _fill_two_steps(page, "0.5")
        assert page.locator("#plan-steps tbody tr").count() == 2
        plan = page.evaluate("window.softpneuPlan.read()")
        assert plan["bad"] == []
        assert plan["plan"] == {"duration": 3, "steps": [{"at": 0, "setpoint": {"theta": 0.3}},
                                                         {"at": 1.5, "setpoint": {"theta": 0.5}}]}
        page.click("#start")
        page.wait_for_function("window.softpneu.end !== null", timeout=120_000)
        assert page.evaluate("window.softpneu.end.status") == "completed"
        sid = page.evaluate("window.softpneu.session")
        run = http.get(f"/api/runs/{sid}").json()
        assert run["plan"]["steps"] == plan["plan"]["steps"] and run["plan"]["duration"] == 3
        assert [e["data"]["step"] for e in run["events"] if e["kind"] == "step"] == [0, 1]
        samples = http.get(f"/api/runs/{sid}/samples", params={"channels": "theta_ref"}).json()["samples"]
        refs = dict(zip(samples["t"], samples["theta_ref"], strict=True))
        assert refs[max(t for t in refs if t < 1.5)] == pytest.approx(0.3)
        assert samples["theta_ref"][-1] == pytest.approx(0.5)
        # the run view: one row of per-step metrics per step, the server's values
        page.wait_for_function(f"window.softpneu.runView && window.softpneu.runView.id === {sid}", timeout=30_000)
        rows = page.locator("#step-metrics tbody tr")
        assert rows.count() == 2 == len(run["step_metrics"])
        assert page.evaluate("window.softpneu.runView.step_metrics") == run["step_metrics"]
        heads = page.eval_on_selector_all("#step-metrics thead th", "ths => ths.map(t => t.textContent)")
        assert "theta_overshoot" in heads and "theta_steady_state_error" in heads
        err = run["step_metrics"][1]["theta_steady_state_error"]
        col = heads.index("theta_steady_state_error")
        assert rows.nth(1).locator("td").nth(col).inner_text() == f"{err:.3f}"


def test_plan_export_and_import_round_trip(live, browser, tmp_path):
    base, _ = live
    plan = {"duration": 30, "steps": [
        {"at": 0, "setpoint": {"theta": 0.3}},
        {"at": 10, "setpoint": {"theta": 0.5}, "ramp": 2.0},
        {"at": 16, "sine": {"axis": "theta", "amplitude": 0.05, "frequency": 0.5, "until": 22}},
        {"at": 20, "disturbances": {"f0": 2.0}},
        {"at": 25, "disturbances": {"f0": 0.0, "tip_mass": 0.0035, "sigma_amp": 0.1}}],
        "suspenders": [{"channel": "P1", "above": 8.0, "for": 0.05, "action": "abort"}]}
    src = tmp_path / "plan.json"
    src.write_text(json.dumps(plan))
    with panel(browser, base + "/?view3d=0") as page:
        page.set_input_files("#plan-import", str(src))
        page.wait_for_function("window.softpneuPlan.imported === 1", timeout=10_000)
        kinds = page.eval_on_selector_all("#plan-steps tbody tr select.plan-kind", "ss => ss.map(s => s.value)")
        assert kinds == ["setpoint", "setpoint", "sine", "disturbances", "disturbances"]
        assert _row(page, 1).locator('input[data-key="ramp"]').input_value() == "2"
        assert "1 suspender" in page.inner_text("#plan-count")
        with page.expect_download() as dl:
            page.click("#plan-export")
        exported = json.loads(Path(dl.value.path()).read_text())
        assert exported == plan  # what the table does not edit (sigma_amp, the suspenders) comes back too
        # removing a row removes that step
        _row(page, 2).locator("button.plan-remove").click()
        steps = page.evaluate("window.softpneuPlan.read().plan.steps")
        assert [s["at"] for s in steps] == [0, 10, 20, 25]


def test_unreachable_setpoint_shows_the_server_message_at_its_row(live, browser):
    base, http = live
    before = len(http.get("/api/sessions").json()["sessions"])
    with panel(browser, base + "/?view3d=0") as page:
        _fill_two_steps(page, "5")  # finite (the page sends it), unreachable: only the server knows
        body = {"controller": "idapbc", "plan": page.evaluate("window.softpneuPlan.read().plan")}
        expected = http.post("/api/sessions", json=body).json()["detail"][0]
        assert expected["loc"] == ["body", "plan", "steps", 1, "setpoint", "theta"]
        page.select_option("#controller", "idapbc")
        page.click("#start")
        page.wait_for_function("window.softpneu.status === 'invalid'", timeout=30_000)
        cell = _row(page, 1).locator(".plan-err")
        assert cell.inner_text() == "setpoint.theta: " + expected["msg"]
        assert "invalid" in _row(page, 1).locator('input[data-key="setpoint.theta"]').get_attribute("class")
        assert _row(page, 0).locator(".plan-err").inner_text() == ""
        assert page.evaluate("window.softpneu.session") is None
    assert len(http.get("/api/sessions").json()["sessions"]) == before


def test_a_blank_plan_value_is_refused_in_the_page_at_its_row(live, browser):
    base, http = live
    before = len(http.get("/api/sessions").json()["sessions"])
    with panel(browser, base + "/?view3d=0") as page:
        _fill_two_steps(page, "")
        page.click("#start")
        page.wait_for_function("window.softpneu.status === 'invalid'", timeout=30_000)
        assert _row(page, 1).locator(".plan-err").inner_text() == "setpoint.theta: must be a finite number"
    assert len(http.get("/api/sessions").json()["sessions"]) == before


def test_pause_and_resume_from_the_panel(live, browser):
    base, http = live
    with panel(browser, base + "/?view3d=0") as page:
        page.select_option("#controller", "idapbc")
        page.fill("#theta", "0.4")
        page.fill("#duration", "4")
        assert page.is_disabled("#pause") and page.is_disabled("#resume")  # no session yet
        page.click("#start")
        page.wait_for_function("window.softpneu.latest && window.softpneu.latest.t > 1.0", timeout=120_000)
        assert page.is_enabled("#pause") and page.is_disabled("#resume")
        sid = page.evaluate("window.softpneu.session")
        page.click("#pause")
        page.wait_for_function("window.softpneu.paused === true", timeout=30_000)
        assert page.inner_text("#session-status") == "paused"
        assert page.is_disabled("#pause") and page.is_enabled("#resume")
        assert http.get(f"/api/sessions/{sid}").json()["paused"] is True
        # the rig keeps running while paused (samples go on), with the commands at zero
        t_pause = page.evaluate("window.softpneu.latest.t")
        page.wait_for_function(f"window.softpneu.latest.t > {t_pause} + 1.0 && window.softpneu.latest.u1 === 0",
                               timeout=60_000)
        page.click("#resume")
        page.wait_for_function("window.softpneu.paused === false", timeout=30_000)
        page.wait_for_function("window.softpneu.end !== null", timeout=120_000)
        assert page.evaluate("window.softpneu.end.status") == "completed"
        assert page.is_disabled("#pause") and page.is_disabled("#resume")
        assert page.evaluate("window.softpneu.pauses.map(p => p.what)") == ["pause", "resume"]
    run = http.get(f"/api/runs/{sid}").json()
    ev = {e["kind"]: e for e in run["events"] if e["kind"] in ("pause", "resume")}
    assert set(ev) == {"pause", "resume"} and ev["pause"]["data"]["by"] == "user"
    held = ev["resume"]["t"] - ev["pause"]["t"]
    assert held > 1.0
    t_end = http.get(f"/api/runs/{sid}/samples", params={"channels": "t"}).json()["samples"]["t"][-1]
    assert t_end == pytest.approx(4.0 + held, abs=0.05)  # the plan's 4 s, plus the pause
