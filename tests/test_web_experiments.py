"""The panel's experiments view (web/experiments.js): an experiment of the plan in the editor over two
controllers and two trials started from the page, each controller's trials overlaid aligned on a plan
step with the mean ± sd band, and the server's per-controller statistics. A real uvicorn server,
Playwright with Debian's Chromium (headless)."""

from __future__ import annotations

import numpy as np
import pytest
from websupport import add_plan_row, panel, pixels


@pytest.fixture(scope="module")
def live(live_server):
    srv = live_server(timeout=120)
    return srv.base, srv.http


def _two_step_plan(page) -> None:
    page.fill("#plan-duration", "2")
    page.locator('#plan-steps tbody tr[data-step="0"] input[data-key="setpoint.theta"]').fill("0.3")
    row = add_plan_row(page)
    row.locator('input[data-key="at"]').fill("1")
    row.locator('input[data-key="setpoint.theta"]').fill("0.4")


def test_two_controllers_two_trials_overlaid_with_mean_and_sd(live, browser):
    base, http = live
    with panel(browser, base + "/?view3d=0") as page:
        _two_step_plan(page)
        page.fill("#exp-controllers", "idapbc, backstepping")
        page.fill("#exp-trials", "2")
        page.fill("#exp-name", "two laws")
        page.evaluate("location.hash = '#/experiments'")  # the Experiments page
        page.fill("#exp-step", "1")  # align on the second setpoint step
        page.click("#exp-start")
        page.wait_for_function("window.softpneuExperiments.started.length === 1", timeout=60_000)
        eid = page.evaluate("window.softpneuExperiments.started[0]")
        page.wait_for_function("""() => { const s = window.softpneuExperiments;
            return s.detail && s.detail.status === 'completed' && s.overlay && s.overlay.runs
              && s.overlay.runs.length === 4; }""", timeout=180_000)
        exp = http.get(f"/api/experiments/{eid}").json()
        assert exp["name"] == "two laws" and exp["status"] == "completed"
        assert [c["name"] for c in exp["controllers"]] == ["idapbc", "backstepping"]
        assert len(exp["runs"]) == 4 and {r["status"] for r in exp["runs"]} == {"completed"}
        ov = page.evaluate("window.softpneuExperiments.overlay")
        assert sorted(ov["runs"]) == sorted(r["id"] for r in exp["runs"])
        assert ov["controllers"] == ["idapbc", "backstepping"] and ov["bands"] == 2 and ov["step"] == 1
        assert sorted((t["controller"], t["trial"]) for t in ov["trials"]) == [
            ("backstepping", 0), ("backstepping", 1), ("idapbc", 0), ("idapbc", 1)]
        # aligned on step 1: each run's offset is its plan's step 1 (1 s)
        assert ov["offsets"] == pytest.approx([1.0] * 4)
        # the band is the mean ± sample sd of each controller's trials, point by point, on the server's series
        cmp = http.get("/api/compare", params={"runs": ",".join(map(str, ov["runs"])), "channels": "theta",
                                               "align": "step", "step": 1}).json()
        for st in ov["stats"]:
            ids = [r["id"] for r in exp["runs"] if r["controller"] == st["controller"]]
            cols = np.array([[np.nan if v is None else v for v in cmp["series"][str(i)]["theta"]] for i in ids])
            have = ~np.isnan(cols).any(axis=0)
            assert have.sum() > 100
            mean = np.array([np.nan if v is None else v for v in st["mean"]])
            sd = np.array([np.nan if v is None else v for v in st["sd"]])
            assert np.allclose(mean[have], cols[:, have].mean(axis=0), rtol=0, atol=1e-12)
            assert np.allclose(sd[have], cols[:, have].std(axis=0, ddof=1), rtol=0, atol=1e-12)
        # the two laws differ: their mean curves are not the same
        m0, m1 = (np.array([np.nan if v is None else v for v in st["mean"]], float) for st in ov["stats"])
        assert np.nanmax(np.abs(m0 - m1)) > 1e-3
        # the plot is drawn (not blank)
        canvas = page.locator("#plot-experiment canvas")
        assert canvas.count() == 1 and pixels(canvas.screenshot()).std() > 5
        # the statistics table: the server's per-controller mean ± sd of each metric
        for pc in exp["per_controller"]:
            s = pc["metrics"]["theta_iae"]
            row = page.locator(f'#exp-stats tbody tr[data-controller="{pc["controller"]}"][data-metric="theta_iae"]')
            cells = row.locator("td").all_inner_texts()
            assert cells[4] == f"{s['mean']:.3f} ± {s['sd']:.3f}" and cells[7] == "2"
        # the list shows it
        row = page.locator(f'#experiments tbody tr[data-id="{eid}"]')
        assert "completed" in row.inner_text() and "idapbc, backstepping" in row.inner_text()


def test_experiment_errors_are_shown(live, browser):
    base, http = live
    before = http.get("/api/experiments").json()["total"]
    with panel(browser, base + "/?view3d=0") as page:
        _two_step_plan(page)
        page.fill("#exp-controllers", "idapbc, nosuchlaw")
        page.click("#exp-start")
        err = page.locator("#err-exp")
        page.wait_for_function("document.getElementById('err-exp').textContent.length > 0", timeout=30_000)
        assert err.inner_text().startswith("controllers.1.name: ")
        # an unreachable plan step: the server's 422 at the editor's row
        page.fill("#exp-controllers", "idapbc")
        page.locator('#plan-steps tbody tr[data-step="1"] input[data-key="setpoint.theta"]').fill("5")
        page.click("#exp-start")
        cell = page.locator('#plan-steps tbody tr[data-step="1"] .plan-err')
        page.wait_for_function("""() => document.querySelector('#plan-steps tbody tr[data-step="1"] .plan-err')
            .textContent.length > 0""", timeout=30_000)
        assert cell.inner_text().startswith("setpoint.theta: ") and "outside" in cell.inner_text()
    assert http.get("/api/experiments").json()["total"] == before
