"""A run's page (#/runs/ID, web/runpage.js) and the compare page (#/compare?...): the whole run drawn, a
mark per stored event on every plot, one cursor for all plots driving the 3D replay (the replay's θ
read from the page's state), tags and notes saved, the exports, and the compare page's best value per
metric. One real uvicorn server and one headless Chromium for the module, at 1280x800 and 1440x1000."""

from __future__ import annotations

import pytest
from livesupport import wait_for
from websupport import panel, stored_plan_runs

SIZES = [(1280, 800), (1440, 1000)]
PLAN = {"duration": 2.0, "steps": [{"at": 0, "setpoint": {"theta": 0.3}},
                                   {"at": 0.6, "disturbances": {"f0": 0.05}},
                                   {"at": 1.2, "setpoint": {"theta": 0.45}}]}


@pytest.fixture(scope="module")
def live(live_server):
    server = live_server(timeout=120)  # tests/conftest.py: one server for the module
    http = server.http
    ids = stored_plan_runs(http, PLAN)
    return server.base, http, ids


def _hover(page, plot_index: int, fraction: float) -> None:
    over = page.locator("#run-plots .u-over").nth(plot_index)
    box = over.bounding_box()
    over.hover(position={"x": box["width"] * fraction, "y": box["height"] / 2})


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_a_finished_runs_page_draws_it_whole_with_its_events_and_the_cursor_moves_the_replay(live, browser, size):
    base, http, ids = live
    rid = ids[0]
    run = http.get(f"/api/runs/{rid}").json()
    samples = http.get(f"/api/runs/{rid}/samples", params={"channels": "theta"}).json()["samples"]
    with panel(browser, base + f"/#/runs/{rid}", *size) as page:
        page.wait_for_function(f"window.softpneu.runPage.id === {rid} && window.softpneu.runPage.drawn > 0",
                               timeout=30_000)
        st = page.evaluate("({points: window.softpneu.runPage.points, every: window.softpneu.runPage.every,"
                           " marks: window.softpneu.runPage.marks, plots: window.softpneu.runPage.plots})")
        # the whole run: from its first to its last stored sample
        assert st["every"] == 1 and st["points"] == run["samples"] == len(samples["t"])
        zoom = page.evaluate("window.softpneu.runPage.zoom")
        assert zoom == pytest.approx([samples["t"][0], samples["t"][-1]])
        # a mark per stored event, labelled, on each of the plots
        assert len(st["marks"]) == len(run["events"]) > 4
        assert [m["kind"] for m in st["marks"]] == [e["kind"] for e in run["events"]]
        assert {"start", "step", "disturbance", "end"} <= {m["kind"] for m in st["marks"]} or \
            {"start", "step", "end"} <= {m["kind"] for m in st["marks"]}
        labels = [m["label"] for m in st["marks"] if m["kind"] == "step"]
        assert labels == ["step 0", "step 1", "step 2"]
        assert page.locator("#run-plots canvas").count() == len(st["plots"]) >= 4
        # one cursor: hovering one plot moves every plot's cursor, and the replay follows it
        page.wait_for_function(f"window.softpneu.replay && window.softpneu.replay.run === {rid}", timeout=30_000)
        thetas = []
        for fraction in (0.25, 0.8):
            _hover(page, 1, fraction)
            page.wait_for_function("window.softpneu.runPage.cursor && window.softpneu.replay.t_now !== undefined && "
                                   "Math.abs(window.softpneu.replay.t_now - window.softpneu.runPage.cursor.t) < 1e-9",
                                   timeout=10_000)
            cur = page.evaluate("window.softpneu.runPage.cursor")
            rep = page.evaluate("window.softpneu.runPage.replay")
            assert rep["t"] == cur["t"] and rep["theta"] == pytest.approx(samples["theta"][cur["idx"]], abs=1e-6)
            cursors = page.evaluate("Array.from(document.querySelectorAll('#run-plots .u-cursor-x'))"
                                    ".map(e => e.style.transform || e.style.left)")
            assert len(set(cursors)) == 1  # the same time on every plot
            # the server's 3D view shows the stored sample at the cursor's time
            def shown(c=cur):
                return http.get("/api/view3d").json()["source"].get("t") == pytest.approx(c["t"])
            assert wait_for(shown, 10.0)
            thetas.append(rep["theta"])
        assert thetas[1] > thetas[0] + 0.05  # θ rises through the run: the replay moved
        # per-step metrics, the metrics, provenance
        assert page.locator("#step-metrics tbody tr").count() == len(run["step_metrics"]) == 3
        assert page.locator('#run-metrics tr[data-name="theta_iae"]').count() == 1
        prov = dict(page.evaluate("window.softpneu.runPage.provenance"))
        assert prov["softpneu"] == run["provenance"]["softpneu"] and "gains" in prov
        # exports: CSV always; Parquet/npz only when the server serves them
        href = page.get_attribute("#run-csv", "href")
        assert http.get(href).status_code == 200 and http.get(href).text.startswith(("t,", "#"))
        page.wait_for_function("window.softpneu.runPage.formats.length >= 1", timeout=10_000)
        for fmt in ("parquet", "npz"):
            offered = http.get(f"/api/runs/{rid}/samples", params={"format": fmt, "channels": "t"}).status_code == 200
            assert page.locator(f"#run-{fmt}").is_visible() == offered


def test_tags_and_notes_are_saved_from_the_runs_page(live, browser):
    base, http, ids = live
    rid = ids[1]
    with panel(browser, base + f"/?view3d=0#/runs/{rid}") as page:
        page.wait_for_function(f"window.softpneu.runPage.id === {rid}", timeout=30_000)
        page.fill("#run-tags", "baseline, dash")
        page.fill("#run-notes", "seen on its page")
        page.click("#run-save")
        page.wait_for_function("window.softpneu.runPage.saved === 1", timeout=10_000)
        run = http.get(f"/api/runs/{rid}").json()
        assert run["tags"] == ["baseline", "dash"] and run["notes"] == "seen on its page"
        # a refusal is shown, nothing changes
        page.fill("#run-tags", "x" * 65)
        page.click("#run-save")
        page.wait_for_function("document.getElementById('run-save-msg').className === 'err'", timeout=10_000)
        assert "64" in page.inner_text("#run-save-msg")
        assert http.get(f"/api/runs/{rid}").json()["tags"] == ["baseline", "dash"]


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_the_compare_address_reproduces_the_comparison_with_the_best_marked(live, browser, size):
    base, http, ids = live
    address = f"#/compare?runs={ids[0]},{ids[1]}&align=step&step=2&channels=theta,P1"
    with panel(browser, base + "/?view3d=0" + address, *size) as page:
        page.wait_for_function("window.softpneu.compare && window.softpneu.compare.data.align === 'step'",
                               timeout=30_000)
        c = page.evaluate("({runs: window.softpneu.compare.runs, channels: window.softpneu.compare.channels,"
                          " best: window.softpneu.compare.best, t0: window.softpneu.compare.data.runs.map(r => r.t0)})")
        assert c["runs"] == ids and c["channels"] == ["theta", "P1"]
        assert c["t0"] == pytest.approx([1.2, 1.2], abs=0.002)  # aligned on each run's step 2
        data = http.get("/api/compare", params={"runs": f"{ids[0]},{ids[1]}", "channels": "theta,P1",
                                                "align": "step", "step": 2}).json()
        # the best of each row is the smallest magnitude, marked in the table
        for name, by_run in data["metrics"].items():
            vals = {int(k): abs(v) for k, v in by_run.items() if isinstance(v, (int, float))}
            if len(vals) == 2 and len(set(vals.values())) == 2:
                assert c["best"][name] == [min(vals, key=vals.get)], name
        assert page.locator("#compare-metrics td.best").count() == len(c["best"])
        assert page.locator("#compare-differ tr.differs").count() == len(data["differ"]) >= 1
        # the page's own update writes the address that reproduces it
        page.check('.cmp-ch[value="u1"]')
        page.click("#cmp-apply")
        page.wait_for_function("window.softpneu.compare.channels.length === 3", timeout=30_000)
        assert page.evaluate("location.hash") == address + ",u1"
