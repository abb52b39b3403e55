"""The 3D view (server/api/view3d.py, server/api/proxy.py): its colours, the viser proxy and
its token rule, and the view in the panel (real uvicorn, real viser, Debian's Chromium headless)."""

from __future__ import annotations

import time

import httpx
import numpy as np
import pytest
import viser
from livesupport import running_server
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect
from websupport import panel, pixels

from softpneu.geometry import centreline, pose_from_sample
from softpneu.params import preset
from softpneu.server.api.proxy import QUIET_TAG
from softpneu.server.api.view3d import Body, pressure_colour


# -- drawing (the geometry itself: tests/test_geometry.py) ------------------------------------------------
def test_pressure_colours_and_full_scale():
    body = Body.of(preset("paper-sim"), spatial=False)
    assert body.P_full > 13.7  # the static pressure at theta* = pi/2 is above that of theta* = 0.5
    assert pressure_colour(body.Patm, body.Patm, body.P_full) == (40, 90, 220)
    assert pressure_colour(body.P_full * 2, body.Patm, body.P_full) == (215, 30, 30)
    assert pressure_colour(float("nan"), body.Patm, body.P_full) == (150, 150, 150)


# -- the proxy and the token -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def secured(live_server):
    return live_server(token="s3cret").port


def test_viser_is_reached_through_the_app_with_the_token_only(secured):
    base = f"http://127.0.0.1:{secured}"
    with httpx.Client(base_url=base, timeout=60) as http:
        r = http.get("/viser/")
        assert r.status_code == 401 and r.json()["detail"][0]["loc"] == ["query", "token"]
        assert http.put("/api/view3d", json={}).status_code == 401
        r = http.get("/viser/?token=s3cret")
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
        status = http.get("/api/view3d").json()
        assert status["started"] and status["port"] != secured
        # what viser itself serves, which listens on loopback only, with one script tag before </head>
        # (web/view3d-quiet.js: it removes viser's software-WebGL card from within the frame)
        direct = httpx.get(f"http://127.0.0.1:{status['port']}/", timeout=10)
        assert b"Viser" in r.content and r.content.count(QUIET_TAG) == 1 and QUIET_TAG not in direct.content
        at = direct.content.index(b"</head>")
        assert r.content == direct.content[:at] + QUIET_TAG + direct.content[at:]
        assert http.get("/web/view3d-quiet.js").status_code == 200
        assert http.get("/viser/", headers={"Authorization": "Bearer s3cret"}).status_code == 200
        assert http.get("/viser", params={"token": "s3cret"}, follow_redirects=False).headers["location"] == \
            "/viser/?token=s3cret"
    ws = f"ws://127.0.0.1:{secured}/viser/ws"
    protocol = f"viser-v{viser.__version__}"
    with pytest.raises(InvalidStatus) as refused:
        connect(ws, subprotocols=[protocol], open_timeout=5)
    assert refused.value.response.status_code == 403
    with pytest.raises(InvalidStatus):
        connect(ws + "?token=wrong", subprotocols=[protocol], open_timeout=5)
    with connect(ws + "?token=s3cret", subprotocols=[protocol], open_timeout=5, max_size=None) as c:
        assert c.subprotocol == protocol
        assert isinstance(c.recv(timeout=5), bytes)  # viser's scene state, relayed


# -- the view in the panel --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def live(live_server):
    srv = live_server()
    return srv.base, srv.http


def _central(png: bytes) -> np.ndarray:
    """The middle of the 3D view, where the manipulator is (away from viser's overlays)."""
    a = pixels(png)
    h, w, _ = a.shape
    return a[int(0.15 * h):int(0.95 * h), int(0.3 * w):int(0.7 * w)]


def _wait_view(http, cond, timeout=10.0):
    import time

    deadline = time.monotonic() + timeout
    while True:
        s = http.get("/api/view3d").json()
        if cond(s):
            return s
        assert time.monotonic() < deadline, s
        time.sleep(0.05)


def test_live_session_is_drawn_in_the_3d_view(live, browser):
    base, http = live
    with panel(browser, base + "/") as page:
        frame = page.locator("#view3d-frame")
        page.frame_locator("#view3d-frame").locator("canvas").first.wait_for(timeout=60_000)
        page.wait_for_timeout(300)
        blank = _central(frame.screenshot())  # before any session: the manipulator at rest (straight, empty)
        page.fill("#theta", "0.8")
        page.fill("#f0", "2")
        page.fill("#duration", "30")
        page.click("#start")
        page.wait_for_function("window.softpneu.frames > 2", timeout=60_000)
        sid = page.evaluate("window.softpneu.session")
        s = _wait_view(http, lambda s: s["source"] == {"kind": "live", "session": sid} and s["clients"] >= 1
                       and s["pose"] and s["pose"]["theta"] > 0.3)
        pose = s["pose"]
        # the drawn tube follows the sampled state: its tip is the centreline's for that theta
        q, _ = pose_from_sample(pose["theta"], 0.0, 3, False)
        assert np.allclose(pose["tip"], centreline(q, 3, 0.1)[0][-1], atol=1e-9)
        assert pose["length"] == pytest.approx(0.1) and pose["f0"] == 2
        assert pose["P"][0] > 2.0 and pose["colours"][0] != [40, 90, 220]  # the chamber is no longer "empty"
        page.wait_for_timeout(500)  # a few 30 Hz frames
        drawn = _central(frame.screenshot())
        assert drawn.std() > 20, "the 3D canvas is blank"
        # the manipulator bent (tube, chambers, ghost, tip frame, arrow) is not the one at rest
        assert np.mean(np.abs(drawn - blank).max(axis=2) > 40) > 0.02
        page.click("#stop")
        page.wait_for_function("window.softpneu.end !== null", timeout=60_000)
        page.wait_for_timeout(200)
        done = http.get("/api/view3d").json()["updates"]
        page.wait_for_timeout(500)  # the run has ended: the picture no longer changes, nothing is sent
        assert http.get("/api/view3d").json()["updates"] == done


def test_the_manipulator_is_drawn_at_rest_before_any_session(tmp_path, browser):
    with running_server(str(tmp_path / "experiments.db")) as port:
        base = f"http://127.0.0.1:{port}"
        with httpx.Client(base_url=base, timeout=60) as http, panel(browser, base + "/") as page:
            assert http.get("/api/sessions").json()["sessions"] == []
            frame = page.locator("#view3d-frame")
            page.frame_locator("#view3d-frame").locator("canvas").first.wait_for(timeout=60_000)
            s = _wait_view(http, lambda s: s["clients"] >= 1 and s["pose"] is not None, timeout=60.0)
            pose = s["pose"]
            # straight up along +z, l_T long, the chamber at atmospheric pressure (blue), no session time
            assert pose["t"] is None and pose["theta"] == 0.0 and pose["gamma"] == 0.0
            assert np.allclose(pose["tip"], [0.0, 0.0, 0.1], atol=1e-12) and pose["length"] == pytest.approx(0.1)
            assert pose["P"] == [1.0] and pose["colours"] == [[40, 90, 220]] and pose["f0"] == 0.0
            assert s["source"] == {"kind": "live", "session": None}
            # and on the canvas: the tube over the grid, not a blank frame
            shot = None
            deadline = time.monotonic() + 30.0
            while time.monotonic() < deadline:
                page.wait_for_timeout(300)
                shot = _central(frame.screenshot())
                blue = (shot[..., 2] > shot[..., 0] + 60) & (shot[..., 2] > 120)  # the chamber's blue
                if shot.std() > 20 and blue.mean() > 0.002:
                    break
            assert shot is not None and shot.std() > 20, "the 3D canvas is blank before any session"
            assert blue.mean() > 0.002, "no chamber drawn before any session"


def test_replay_slider_moves_the_pose(live, browser):
    base, http = live
    r = http.post("/api/sessions", json={"controller": "idapbc", "setpoint": {"theta": 0.6}, "duration": 3.0,
                                         "realtime": False, "wait": True, "disturbances": {"f0": 1.0}})
    assert r.status_code == 201, r.text
    rid = r.json()["id"]
    samples = http.get(f"/api/runs/{rid}/samples", params={"channels": "theta,P1"}).json()["samples"]
    t, theta = np.array(samples["t"]), np.array(samples["theta"])
    with panel(browser, base + "/") as page:
        page.frame_locator("#view3d-frame").locator("canvas").first.wait_for(timeout=60_000)
        page.evaluate("location.hash = '#/runs'")  # the Runs page; the button opens the run's page
        page.click("#refresh-runs")
        page.locator(f'#runs tbody tr[data-run="{rid}"] button.replay').click()
        page.locator("#replay").wait_for(state="visible", timeout=5_000)
        assert float(page.get_attribute("#replay-t", "max")) == pytest.approx(t[-1], abs=0.05)
        shots = {}
        for when in (0.05, 2.5):
            k = int(np.searchsorted(t, when, side="right") - 1)  # the stored sample at or before t
            page.fill("#replay-t", str(when))  # a range input: fill sets it and fires "input"
            s = _wait_view(http, lambda s, w=when, tk=t[k]: s["source"].get("kind") == "replay"
                           and s["source"]["run"] == rid and s["source"]["t"] == w and s["pose"]
                           and abs(s["pose"]["t"] - tk) < 1e-9)
            assert s["pose"]["theta"] == pytest.approx(theta[k])
            page.wait_for_timeout(300)
            shots[when] = _central(page.locator("#view3d-frame").screenshot())
        assert theta[int(np.searchsorted(t, 2.5)) - 1] > theta[int(np.searchsorted(t, 0.05)) - 1] + 0.2
        # the picture follows: the bent manipulator at 2.5 s is not the nearly straight one at 0.05 s
        assert np.mean(np.abs(shots[2.5] - shots[0.05]) > 40) > 0.002
        assert "replay of run" in page.inner_text("#view3d-mode")
        page.click("#view3d-live")
        _wait_view(http, lambda s: s["source"]["kind"] == "live")
        assert page.is_hidden("#replay")


def test_view_source_errors_name_the_field(live):
    _, http = live
    r = http.put("/api/view3d", json={"run": 999999, "t": 0})
    assert r.status_code == 404 and r.json()["detail"][0]["loc"] == ["body", "run"]
    r = http.put("/api/view3d", json={"session": 999999})
    assert r.status_code == 404 and r.json()["detail"][0]["loc"] == ["body", "session"]
    r = http.put("/api/view3d", json={"run": 1, "session": 1})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "session"]
    assert http.put("/api/view3d", json={"t": -1}).status_code == 422


def test_panel_with_a_token_opens_the_view_through_the_proxy(secured, browser):
    base = f"http://127.0.0.1:{secured}"
    with panel(browser, base + "/?token=s3cret") as page:
        page.frame_locator("#view3d-frame").locator("canvas").first.wait_for(timeout=60_000)
        src = page.get_attribute("#view3d-frame", "src")
        # on the other loopback name (a cross-site frame: a renderer process of its own), with the token
        assert src.startswith(f"http://localhost:{secured}/viser/?token=s3cret&websocket=")
        with httpx.Client(base_url=base, timeout=60) as http:
            s = _wait_view(http, lambda s: s["clients"] >= 1)  # its websocket got through with the token
            assert s["source"]["kind"] == "live"
