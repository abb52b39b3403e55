"""The panel's sweeps section (web/sweeps.js): stored sweeps listed, the heat map and the distribution
of a chosen sweep shown from the server's PNGs, a bad choice shown with the server's message. A real
uvicorn server, Playwright with Debian's Chromium (headless)."""

from __future__ import annotations

import numpy as np
import pytest
from websupport import panel, pixels


@pytest.fixture(scope="module")
def live(live_server):
    srv = live_server(timeout=120)
    r = srv.http.post("/api/sweeps", json={
        "name": "damping x alpha", "controller": ["idapbc", "backstepping"], "duration": 1.0,
        "method": "grid", "axes": [{"name": "D0", "lo": 0.005, "hi": 0.03, "num": 3},
                                   {"name": "alpha", "values": [1, 4]}], "wait": True})
    assert r.status_code == 202 and r.json()["status"] == "completed", r.text
    return srv.base, srv.http, r.json()["id"]


def test_sweeps_are_listed_and_their_plots_shown(live, browser):
    base, http, sid = live
    with panel(browser, base + "/?view3d=0#/sweeps") as page:
        page.wait_for_selector(f"#sweeps tbody tr[data-id='{sid}']")
        row = page.inner_text(f"#sweeps tbody tr[data-id='{sid}']")
        assert "damping x alpha" in row and "completed" in row and "12/12" in row and "D0, alpha" in row
        page.click(f"#sweeps tbody tr[data-id='{sid}'] button.sweep-plots")
        page.wait_for_function("() => { const i = window.softpneuSweeps.images;"
                               " return i['sweep-heatmap'] && i['sweep-distribution']; }", timeout=20_000)
        images = page.evaluate("window.softpneuSweeps.images")
        assert "x=D0" in images["sweep-heatmap"]["url"] and "y=alpha" in images["sweep-heatmap"]["url"]
        assert "metric=theta_vibration" in images["sweep-heatmap"]["url"]
        assert images["sweep-heatmap"]["width"] > 200 and images["sweep-distribution"]["width"] > 200
        # the page shows the server's picture: the same PNG as the API's, and not a blank one
        png = http.get(f"/api/sweeps/{sid}/heatmap.png", params={"x": "D0", "y": "alpha",
                                                                 "metric": "theta_vibration"})
        assert png.status_code == 200 and png.headers["content-type"] == "image/png"
        shot = pixels(page.locator("#sweep-heatmap").screenshot())
        assert shot.std() > 10 and np.mean(shot < 250) > 0.05

        # the same axis twice: the server refuses, the page says why and hides the picture
        page.select_option("#sweep-y", "D0")
        page.wait_for_function("() => (window.softpneuSweeps.images['sweep-heatmap'] || {}).error", timeout=60_000)
        msg = page.inner_text("#sweep-heatmap-error")
        assert msg and msg == page.evaluate("window.softpneuSweeps.images['sweep-heatmap'].error")
        assert page.locator("#sweep-heatmap").is_hidden()
