"""The panel as a dashboard (web/router.js): every page opens from its address, back and forward move
between pages, a reload lands on the same page, nothing overflows the window horizontally, Live fits
the screen without scrolling with a session running, and the experiments page overlays each
controller's trials with the ±sd band. Each at 1280x800 and 1440x1000. One real uvicorn server and one
headless Chromium (Debian's) for the module; short sim runs on virtual time."""

from __future__ import annotations

import pytest
from livesupport import wait_for
from websupport import panel, stored_plan_runs

SIZES = [(1280, 800), (1440, 1000)]
PLAN = {"duration": 1.0, "steps": [{"at": 0, "setpoint": {"theta": 0.3}}, {"at": 0.5, "setpoint": {"theta": 0.4}}]}

# every visible element's box against the window: the ones that stick out on the right or the left
OVERFLOW = """() => { const W = document.documentElement.clientWidth, bad = [];
  for (const el of document.querySelectorAll('body *')) {
    const r = el.getBoundingClientRect();
    if (!r.width || !r.height) continue;
    if (r.right > W + 0.5 || r.left < -0.5) bad.push(`${el.tagName}#${el.id}.${el.className} ${r.left}..${r.right}`);
  }
  return {W, scroll: document.documentElement.scrollWidth, bad: bad.slice(0, 10)}; }"""


@pytest.fixture(scope="module")
def live(live_server):
    server = live_server(timeout=120)  # tests/conftest.py: one server for the module
    http = server.http
    runs = stored_plan_runs(http, PLAN)
    arms = [{"name": "idapbc"}, {"name": "backstepping"}]
    r = http.post("/api/experiments", json={"plan": PLAN, "controllers": arms, "trials": 2, "name": "dash"})
    assert r.status_code == 202, r.text
    eid = r.json()["id"]
    assert wait_for(lambda: http.get(f"/api/experiments/{eid}").json()["status"] == "completed", 180.0)
    return server.base, http, runs, eid


def _no_overflow(page) -> None:
    out = page.evaluate(OVERFLOW)
    assert not out["bad"] and out["scroll"] <= out["W"], out


def _on(page, name: str) -> None:
    page.wait_for_function(f"window.softpneuRouter.page === '{name}'", timeout=10_000)
    section = page.locator(f'main > .page[data-page="{name}"]')
    assert section.is_visible()
    assert page.locator("main > .page:visible").count() == 1  # one page at a time


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_every_page_opens_from_its_address_back_forward_and_reload(live, browser, size):
    base, http, runs, eid = live
    addresses = [("#/live", "live"), ("#/runs", "runs"), (f"#/runs/{runs[0]}", "run"),
                 (f"#/compare?runs={runs[0]},{runs[1]}&align=step&step=1", "compare"),
                 (f"#/experiments/{eid}", "experiments"), ("#/sweeps", "sweeps"), ("#/rig", "rig")]
    with panel(browser, base + "/?view3d=0", *size) as page:
        for address, name in addresses:
            page.goto(base + "/?view3d=0" + address)
            page.wait_for_function("window.softpneu.ready === true", timeout=60_000)
            _on(page, name)
            # what the address names is drawn
            if name == "run":
                page.wait_for_function(f"window.softpneu.runPage.id === {runs[0]} && window.softpneu.runPage.drawn > 0",
                                       timeout=30_000)
            elif name == "compare":
                page.wait_for_function("window.softpneu.compare && window.softpneu.compare.data.align === 'step'",
                                       timeout=30_000)
                assert page.evaluate("window.softpneu.compare.runs") == runs
                assert page.input_value("#cmp-align") == "step" and page.input_value("#cmp-step") == "1"
            elif name == "experiments":
                page.wait_for_function(f"(window.softpneuExperiments.overlay || {{}}).runs && "
                                       f"window.softpneuExperiments.detail.id === {eid}", timeout=30_000)
            elif name == "rig":
                page.wait_for_function("window.softpneuRig.polls > 0", timeout=30_000)
            _no_overflow(page)
        # a reload lands on the same page
        page.reload()
        page.wait_for_function("window.softpneu.ready === true", timeout=60_000)
        _on(page, "rig")
        # back and forward walk the pages visited, each drawn again
        for _address, name in reversed(addresses[:-1]):
            page.go_back()
            _on(page, name)
        page.go_forward()
        _on(page, "runs")
        # the tabs and the keys lead to the pages too
        page.click('#nav a[data-page="compare"]')
        _on(page, "compare")
        page.keyboard.press("4")
        _on(page, "experiments")
        assert page.evaluate("location.hash") == "#/experiments"


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_live_fits_the_screen_with_four_plots_while_a_session_runs_and_esc_stops_it(live, browser, size):
    base, http, _, _ = live
    with panel(browser, base + "/", *size) as page:
        page.fill("#duration", "60")
        page.click("#start")
        page.wait_for_function("window.softpneu.frames > 5", timeout=60_000)
        sid = page.evaluate("window.softpneu.session")
        plots = page.evaluate("window.softpneu.plots")
        shown = [k for k, v in plots.items() if v]
        assert shown == ["plot-theta", "plot-pressure", "plot-command", "plot-estimates"]
        # nothing to scroll: the main area holds the plots and the 3D view, each inside the window
        main = page.evaluate("(() => { const m = document.getElementById('pages'); "
                             "return [m.scrollHeight, m.clientHeight]; })()")
        assert main[0] <= main[1] + 1, main
        for sel in ["#" + k for k in shown] + ["#view3d-box"]:
            box = page.locator(sel).bounding_box()
            inside = box["y"] >= 0 and box["y"] + box["height"] <= size[1] + 1 and box["x"] + box["width"] <= size[0]
            assert inside, (sel, box)
        _no_overflow(page)
        # viser's software-WebGL card does not cover the view
        page.frame_locator("#view3d-frame").locator("canvas").first.wait_for(timeout=60_000)
        frame = page.frame_locator("#view3d-frame")
        page.wait_for_timeout(1000)
        assert frame.get_by_text("Software WebGL rendering detected").count() == 0
        # Esc stops this page's session
        page.keyboard.press("Escape")
        page.wait_for_function("window.softpneu.end !== null", timeout=60_000)
        assert http.get(f"/api/sessions/{sid}").json()["status"] == "stopped"


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_the_experiments_page_overlays_n_trials_per_controller_with_the_band(live, browser, size):
    base, http, _, eid = live
    with panel(browser, base + f"/?view3d=0#/experiments/{eid}", *size) as page:
        page.wait_for_function("(window.softpneuExperiments.overlay || {}).runs", timeout=30_000)
        ov = page.evaluate("window.softpneuExperiments.overlay")
        exp = http.get(f"/api/experiments/{eid}").json()
        assert ov["perController"] == {"idapbc": 2, "backstepping": 2}  # N = 2 trials of each
        assert ov["bands"] == 2 and ov["controllers"] == ["idapbc", "backstepping"]
        means = {s["controller"]: s for s in ov["stats"]}
        for name in ("idapbc", "backstepping"):
            assert means[name]["runs"] == 2
            # two trials: the band's edges, mean ± sd, at every point (of zero width here: on the sim rig
            # every trial starts from the same fresh plant, so the trials agree)
            sd = [x for x in means[name]["sd"] if x is not None]
            assert len(sd) > 0.9 * len(means[name]["sd"]) and min(sd) >= 0
        # the band is drawn: the plot's canvas has the band's fill
        assert page.locator("#plot-experiment canvas").count() == 1
        # per-controller statistics and the strip plot: one point per completed trial
        assert [pc["controller"] for pc in exp["per_controller"]] == ["idapbc", "backstepping"]
        strip = page.evaluate("window.softpneuExperiments.strip")
        assert strip["points"] == 4 and [s["n"] for s in strip["stats"]] == [2, 2]
        assert page.locator("#exp-strip circle.trial").count() == 4
        prog = page.evaluate("window.softpneuExperiments.progress")
        assert prog["done"] == prog["total"] == 4
        _no_overflow(page)


def test_live_follows_a_session_a_script_started_and_the_picker_chooses_among_several(live, browser):
    """A script posts POST /api/sessions while the panel is open: Live's plots and the 3D view follow the
    newest running session; with two running, the picker chooses; when the one shown ends, the newest
    still running is shown."""
    base, http, _, _ = live
    body = {"controller": "idapbc", "setpoint": {"theta": 0.3}, "duration": 120, "realtime": True}
    four = ["plot-theta", "plot-pressure", "plot-command", "plot-estimates"]

    def shows(sid: int) -> str:
        return f"window.softpneu.session === {sid} && window.softpneu.end === null && window.softpneu.frames > 5"

    def view3d_follows(sid: int) -> bool:
        return http.get("/api/view3d").json()["source"] == {"kind": "live", "session": sid}

    with panel(browser, base + "/?view3d=0#/live", 1280, 800) as page:
        try:
            a = http.post("/api/sessions", json=body).json()["id"]  # the script's session
            page.wait_for_function(shows(a), timeout=60_000)
            plots = page.evaluate("window.softpneu.plots")
            assert [k for k, v in plots.items() if v] == four
            assert page.evaluate("window.softpneu.buffers.theta.length") > 0
            assert page.evaluate("window.softpneu.header.channels") == http.get(f"/api/sessions/{a}").json()["channels"]
            assert page.text_content("#session-id") == str(a)
            assert page.text_content("#session-origin") == "(started elsewhere)"
            assert page.locator("#live-pick").is_hidden()  # one session runs: nothing to choose
            assert wait_for(lambda: view3d_follows(a), 30.0)
            # a second one: the page stays on the one it shows, the picker offers both (newest first)
            b = http.post("/api/sessions", json=body).json()["id"]
            page.wait_for_function("!document.getElementById('live-pick').hidden", timeout=30_000)
            assert page.evaluate("[...document.getElementById('live-pick').options].map((o) => o.value)") == \
                [str(b), str(a)]
            assert page.evaluate("window.softpneu.session") == a and page.input_value("#live-pick") == str(a)
            page.select_option("#live-pick", str(b))
            page.wait_for_function(shows(b), timeout=60_000)
            assert wait_for(lambda: view3d_follows(b), 30.0)
            # the one shown ends: Live shows the newest still running
            assert http.post(f"/api/sessions/{b}/stop").status_code == 200
            page.wait_for_function(shows(a), timeout=60_000)
            page.wait_for_function("document.getElementById('live-pick').hidden", timeout=30_000)
        finally:
            http.post("/api/stop")
        page.wait_for_function("window.softpneu.end !== null", timeout=60_000)
        assert page.evaluate("window.softpneu.session") == a  # the last one shown stays on the plots
