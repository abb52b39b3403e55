"""The panel's run view shows the run's last identification: estimate, 95 % interval, method, coverage check."""

from __future__ import annotations

import httpx
import pytest
from livesupport import running_server
from websupport import panel


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    with running_server(str(tmp_path_factory.mktemp("webid") / "experiments.db")) as port:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=300) as http:
            yield f"http://127.0.0.1:{port}", http
            http.post("/api/stop")


def test_the_run_view_shows_the_interval_its_method_and_the_coverage_check(live, browser):
    url, http = live
    body = {"rig": "sim", "preset": "prototype", "controller": "openloop", "gains": {"u1": 0.6},
            "setpoint": {"theta": 0.0}, "duration": 4.0, "rate": 200.0, "realtime": False, "wait": True,
            "sensors": {"pressure_noise": 0.002, "seed": 2}}
    r = http.post("/api/sessions", json=body)
    assert r.status_code == 201, r.text
    rid = r.json()["id"]
    r = http.post(f"/api/runs/{rid}/identify", json={"fit": ["valve_C0", "exhaust_C"], "resimulate": False})
    assert r.status_code == 200 and r.json()["status"] == "identified", r.text
    lo, hi = r.json()["estimates"][0]["interval"]
    with panel(browser, f"{url}/?view3d=0#/runs/{rid}") as page:  # the run's own page
        page.wait_for_function("() => (document.getElementById('run-view-identify') || {}).textContent", timeout=60_000)
        text = page.inner_text("#run-view-identify")
    assert text.startswith("identify: identified")
    est = r.json()["estimates"][0]["estimate"]
    assert f"valve_C0 {_js_exp(est)} [{_js_exp(lo)}, {_js_exp(hi)}]" in text
    assert "HAC sandwich" in text and "coverage check applies" in text


def _js_exp(v: float) -> str:
    """``Number.prototype.toExponential(4)``: 1.2000e-5."""
    return f"{v:.4e}".replace("e-0", "e-").replace("e+0", "e+")
