"""The panel's run history and comparison, and its further inputs and plots (web/app.js), on a real
uvicorn server driven by Playwright with Debian's Chromium (headless)."""

from __future__ import annotations

import csv
import io
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from livesupport import wait_for
from websupport import panel


@pytest.fixture(scope="module")
def live(live_server):
    srv = live_server(timeout=15)
    return srv.base, srv.http


@pytest.fixture
def page(live, browser):
    base, http = live
    with panel(browser, base + "/?view3d=0#/runs") as pg:  # these tests do not look at the 3D view
        yield pg
    http.post("/api/stop")


def _scripted(http, controller="idapbc", theta=0.3, duration=0.5, **extra) -> int:
    body = {"controller": controller, "setpoint": {"theta": theta}, "duration": duration, "realtime": False,
            "wait": True, **extra}
    r = http.post("/api/sessions", json=body)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _row_ids(page) -> list[int]:
    return [int(x) for x in page.eval_on_selector_all("#runs tbody tr", "rs => rs.map(r => r.dataset.run)")]


def _wait_rows(page, want: list[int] | set[int], timeout=5.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while True:
        ids = _row_ids(page)
        if (set(ids) == want if isinstance(want, set) else ids == want):
            return ids
        assert time.monotonic() < deadline, (ids, want)
        time.sleep(0.05)


# -- panel inputs and plots ----------------------------------------------------------------------------------
def test_rig_tip_mass_gamma_and_estimate_plots(page, live):
    _, http = live
    page.evaluate("location.hash = '#/live'")  # the 3D view's place
    assert page.is_hidden("#view3d-frame") and page.is_visible("#view3d-show")  # ?view3d=0
    rigs = http.get("/api/presets").json()["rigs"]
    assert page.eval_on_selector_all("#rig option", "os => os.map(o => o.value)") == rigs
    spec = next(c for c in http.get("/api/controllers").json()["controllers"]
                if c["name"] == "idapbc" and c["plant"] == "spatial")
    page.select_option("#plant", "spatial")
    page.select_option("#controller", "idapbc")
    page.select_option("#rig", rigs[0])
    page.fill("#theta", "0.5")
    page.fill("#gamma", "0.3")
    page.fill("#tip_mass", "0.05")
    page.fill("#duration", "20")
    page.click("#start")
    page.wait_for_function("window.softpneu.frames > 3", timeout=60_000)
    sid = page.evaluate("window.softpneu.session")
    run = http.get(f"/api/runs/{sid}").json()
    assert run["rig"] == rigs[0] and run["parameters"]["tip_mass"] == pytest.approx(0.05)
    plots = page.evaluate("window.softpneu.plots")
    assert plots["plot-gamma"] == ["gamma", "gamma_ref"]
    assert plots["plot-estimates"] == spec["estimates"]  # every channel beyond the base ones
    assert page.is_visible("#plot-gamma canvas") and page.is_visible("#plot-estimates canvas")
    page.wait_for_function("window.softpneu.buffers.gamma_ref.length > 3", timeout=5_000)
    assert page.evaluate("window.softpneu.latest.gamma_ref") == pytest.approx(0.3)
    page.click("#stop")
    page.wait_for_function("window.softpneu.end !== null", timeout=60_000)
    # planar: no gamma plot; a negative tip mass is refused next to its field and nothing starts
    page.select_option("#plant", "planar")
    before = len(http.get("/api/sessions").json()["sessions"])
    page.fill("#tip_mass", "-1")
    page.click("#start")
    page.wait_for_function("window.softpneu.status === 'invalid'", timeout=5_000)
    assert page.inner_text('[id="err-disturbances.tip_mass"]') == "must be a number >= 0"
    assert len(http.get("/api/sessions").json()["sessions"]) == before


# -- runs table -------------------------------------------------------------------------------------------
def test_sort_and_filter_the_runs(page, live):
    _, http = live
    a = _scripted(http, "idapbc", 0.3, gains={"kp": 0.5})
    b = _scripted(http, "idapbc", 0.3, gains={"kp": 2.0})
    c = _scripted(http, "pid", 0.3)
    page.click("#refresh-runs")
    page.wait_for_selector(f'#runs tbody tr[data-run="{c}"]')
    runs = {r["id"]: r for r in http.get("/api/runs?limit=200").json()["runs"]}
    assert _row_ids(page) == sorted(runs, reverse=True)  # newest first by default
    # click a metric's header: ascending, unknown values last; again: descending
    page.click('#runs th[data-sort="theta_iae"]')

    def iae(rid):
        v = (runs[rid].get("metrics") or {}).get("theta_iae")
        return float("inf") if v == "inf" else v

    known = [r for r in runs if iae(r) is not None]
    unknown = [r for r in runs if iae(r) is None]
    want = sorted(known, key=lambda r: (iae(r), -r)) + sorted(unknown, reverse=True)
    assert _row_ids(page) == want
    assert page.get_attribute('#runs th[data-sort="theta_iae"]', "data-dir") == "asc"
    page.click('#runs th[data-sort="theta_iae"]')
    assert _row_ids(page) == sorted(known, key=lambda r: (-iae(r), -r)) + sorted(unknown, reverse=True)
    page.click('#runs th[data-sort="controller"]')
    ctrl = _row_ids(page)
    assert [runs[r]["controller"] for r in ctrl] == sorted(runs[r]["controller"] for r in runs)
    # filters go to GET /api/runs: controller, status, date
    page.select_option("#f-controller", "pid")
    _wait_rows(page, {r for r in runs if runs[r]["controller"] == "pid"})
    assert c in _row_ids(page) and a not in _row_ids(page)
    page.select_option("#f-controller", "idapbc")
    page.select_option("#f-status", "completed")
    _wait_rows(page, {r for r in runs if runs[r]["controller"] == "idapbc" and runs[r]["status"] == "completed"})
    assert {a, b} <= set(_row_ids(page))
    page.click("#f-clear")
    _wait_rows(page, set(runs))
    today = datetime.now(UTC).date()
    page.fill("#f-since", today.isoformat())
    _wait_rows(page, set(runs))
    page.fill("#f-since", "")
    page.fill("#f-until", (today - timedelta(days=1)).isoformat())  # runs created up to the end of yesterday
    _wait_rows(page, set())
    page.fill("#f-until", today.isoformat())  # ... up to the end of today: all
    _wait_rows(page, set(runs))
    assert page.inner_text("#runs-total").startswith(f"{len(runs)} run")


def test_edit_tags_and_notes_then_filter_by_tag(page, live):
    _, http = live
    rid = _scripted(http)
    other = _scripted(http)
    page.click("#refresh-runs")
    row = page.locator(f'#runs tbody tr[data-run="{rid}"]')
    row.wait_for()
    row.locator("td.edit-tags button.edit").click()
    row.locator("td.edit-tags .editor").fill("baseline, kp-sweep ,baseline")
    row.locator("td.edit-tags .editor").press("Enter")
    page.wait_for_function("window.softpneu.edited >= 1", timeout=5_000)
    assert http.get(f"/api/runs/{rid}").json()["tags"] == ["baseline", "kp-sweep"]
    assert row.locator("td.edit-tags .value").inner_text() == "baseline, kp-sweep"
    row.locator("td.edit-notes button.edit").click()
    row.locator("td.edit-notes .editor").fill("first try\nwith the paper's gains")
    row.locator("td.edit-notes button.save").click()
    page.wait_for_function("window.softpneu.edited >= 2", timeout=5_000)
    assert http.get(f"/api/runs/{rid}").json()["notes"] == "first try\nwith the paper's gains"
    # a tag that is too long: the server's message next to the editor, nothing changed
    row.locator("td.edit-tags button.edit").click()
    row.locator("td.edit-tags .editor").fill("x" * 65)
    row.locator("td.edit-tags button.save").click()
    row.locator("td.edit-tags .err").wait_for(state="visible", timeout=5_000)
    assert "at most 64 characters" in row.locator("td.edit-tags .err").inner_text()
    assert http.get(f"/api/runs/{rid}").json()["tags"] == ["baseline", "kp-sweep"]
    row.locator("td.edit-tags .editor").press("Escape")
    page.fill("#f-tag", "kp-sweep")
    _wait_rows(page, {rid})
    assert other not in _row_ids(page)


def test_delete_asks_first(page, live):
    _, http = live
    rid = _scripted(http)
    page.click("#refresh-runs")
    row = page.locator(f'#runs tbody tr[data-run="{rid}"]')
    row.wait_for()
    asked: list[str] = []

    def answer(accept):
        def handler(dialog):
            asked.append(dialog.message)
            dialog.accept() if accept else dialog.dismiss()
        return handler

    page.once("dialog", answer(False))
    row.locator("button.delete").click()
    page.wait_for_timeout(300)
    assert asked and f"Delete run {rid}" in asked[0] and "cannot be undone" in asked[0]
    assert http.get(f"/api/runs/{rid}").status_code == 200 and row.count() == 1  # dismissed: nothing deleted
    page.once("dialog", answer(True))
    row.locator("button.delete").click()
    row.wait_for(state="detached", timeout=5_000)
    assert len(asked) == 2 and page.evaluate("window.softpneu.deleted") == [rid]
    assert http.get(f"/api/runs/{rid}").status_code == 404


# -- comparison ---------------------------------------------------------------------------------------------
def _select(page, ids):
    page.evaluate("location.hash = '#/runs'")  # the Runs page
    page.click("#refresh-runs")
    for rid in ids:
        cb = page.locator(f'#runs tbody tr[data-run="{rid}"] input.cmp')
        cb.wait_for(timeout=5_000)
        cb.check()


def test_compare_shares_the_cursor_and_exports_exactly_what_is_compared(page, live):
    _, http = live
    ids = [_scripted(http, gains={"kp": kp}, duration=0.6) for kp in (0.5, 1.0)]
    _select(page, ids)
    page.click("#compare-runs")  # the Compare page (#/compare?runs=...)
    page.check('.cmp-ch[value="P1"]')
    page.check('.cmp-ch[value="u1"]')
    page.click("#cmp-apply")
    page.wait_for_function("window.softpneu.compare && window.softpneu.compare.channels.length === 3",
                           timeout=60_000)
    assert page.evaluate("window.softpneu.compare.channels") == ["theta", "P1", "u1"]
    assert page.locator("#plot-compare canvas").count() == 3
    # one cursor for all: hover the first plot, every plot shows the same sample
    over = page.locator("#plot-compare .u-over").first
    over.scroll_into_view_if_needed()
    box = over.bounding_box()
    over.hover(position={"x": box["width"] * 0.6, "y": box["height"] / 2})
    page.wait_for_function("window.softpneu.compare.cursors()[2] !== null", timeout=5_000)
    cursors = page.evaluate("window.softpneu.compare.cursors()")
    assert cursors[0] is not None and cursors == [cursors[0]] * 3 and cursors[0] > 0
    # the CSV is the compared data itself
    data = http.get("/api/compare", params={"runs": ",".join(map(str, ids)), "channels": "theta,P1,u1",
                                            "align": "start"}).json()
    with page.expect_download() as dl:
        page.click("#cmp-csv")
    text = Path(dl.value.path()).read_text()
    assert text == page.evaluate("window.softpneu.compare.csv")
    assert dl.value.suggested_filename == f"compare-{ids[0]}-{ids[1]}-start.csv"
    rows = list(csv.reader(io.StringIO(text)))
    assert rows[0][0].startswith("# softpneu compare")
    header = rows[1]
    assert header == ["t"] + [f"run{r}_{c}" for c in ("theta", "P1", "u1") for r in ids]
    body = rows[2:]
    assert len(body) == len(data["t"])
    for i, row in enumerate(body):
        assert float(row[0]) == data["t"][i]
        for j, name in enumerate(header[1:], start=1):
            run, ch = name[3:].split("_", 1)
            want = data["series"][run][ch][i]
            assert (row[j] == "" and want is None) or float(row[j]) == want


def test_compare_since_the_setpoint_change(page, live):
    _, http = live
    sids = []
    for kp in (0.5, 1.0):
        r = http.post("/api/sessions", json={"setpoint": {"theta": 0.3}, "duration": 3.0, "gains": {"kp": kp}})
        assert r.status_code == 201
        sids.append(r.json()["id"])
    # each run's setpoint changes once it has run a while (when exactly, the busy machine decides)
    assert wait_for(lambda: all((http.get(f"/api/sessions/{sid}").json()["t"] or 0) > 0.3 for sid in sids), 60.0)
    for sid in sids:
        assert http.patch(f"/api/sessions/{sid}", json={"setpoint": {"theta": 0.4}}).status_code == 200
    assert wait_for(lambda: all(http.get(f"/api/sessions/{sid}").json()["status"] != "running" for sid in sids), 60.0)
    changed = [next(e["t"] for e in http.get(f"/api/runs/{sid}").json()["events"] if e["kind"] == "setpoint")
               for sid in sids]
    _select(page, sids)
    page.click("#compare-runs")
    page.wait_for_function("window.softpneu.compare !== null", timeout=60_000)
    assert page.evaluate("window.softpneu.compare.data.align") == "start"
    page.select_option("#cmp-align", "setpoint")
    page.wait_for_function("window.softpneu.compare.data.align === 'setpoint'", timeout=60_000)
    t0 = page.evaluate("window.softpneu.compare.data.runs.map(r => r.t0)")
    assert t0 == pytest.approx(changed, abs=0.002)  # each run's own setpoint change is t = 0
    assert "align setpoint" in page.inner_text("#compare-title")
    assert page.evaluate("window.softpneu.compare.xlabel") == "t since the setpoint change (s)"
    assert page.evaluate("window.softpneu.compare.csv").splitlines()[1].startswith("t_since_setpoint,")
    # runs without a setpoint change cannot be aligned on one: the server's message, the old plot stays
    plain = [_scripted(http), _scripted(http)]
    page.evaluate("location.hash = '#/runs'")
    for sid in sids:
        page.uncheck(f'#runs tbody tr[data-run="{sid}"] input.cmp')
    _select(page, plain)
    page.click("#compare-runs")
    page.wait_for_function("document.getElementById('compare-msg').textContent.startsWith('cannot compare')",
                           timeout=60_000)
    assert "no setpoint change" in page.inner_text("#compare-msg")
