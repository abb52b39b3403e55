"""DNS rebinding and cross-site pages: the Host header and the Origin of mutating requests are checked."""

from __future__ import annotations

import httpx
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

BODY = {"setpoint": {"theta": 0.5}, "duration": 0.5, "realtime": False, "wait": True}


@pytest.fixture(scope="module")
def port(live_server):
    return live_server(allowed_hosts=("rig-pc.lab",)).port


def test_a_foreign_host_header_is_refused_and_starts_nothing(port):
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as http:
        before = http.get("/api/runs").json()["total"]
        r = http.post("/api/sessions", json=BODY, headers={"Host": f"evil.example:{port}"})
        assert r.status_code == 400 and r.json()["detail"][0]["loc"] == ["header", "host"]
        assert http.get("/", headers={"Host": "evil.example"}).status_code == 400  # the page too
        assert http.get("/api/runs").json()["total"] == before
        for host in (f"127.0.0.1:{port}", f"localhost:{port}", "rig-pc.lab"):  # its own names
            assert http.get("/api/controllers", headers={"Host": host}).status_code == 200, host


def test_a_cross_site_origin_cannot_start_or_stop_but_the_panel_can(port):
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as http:
        r = http.post("/api/stop", headers={"Origin": "https://evil.example"})
        assert r.status_code == 403 and r.json()["detail"][0]["loc"] == ["header", "origin"]
        assert http.post("/api/stop", headers={"Origin": "null"}).status_code == 403
        assert http.get("/api/runs", headers={"Origin": "https://evil.example"}).status_code == 200  # reads: CORS
        r = http.post("/api/sessions", json=BODY, headers={"Origin": f"http://127.0.0.1:{port}"})
        assert r.status_code == 201 and r.json()["status"] == "completed"
        sid = r.json()["id"]
    with pytest.raises(InvalidStatus) as err:
        connect(f"ws://127.0.0.1:{port}/api/sessions/{sid}/stream", origin="https://evil.example", open_timeout=10)
    assert err.value.response.status_code == 403
    with connect(f"ws://127.0.0.1:{port}/api/sessions/{sid}/stream", origin=f"http://localhost:{port}",
                 open_timeout=10) as ws:
        assert '"channels"' in ws.recv(timeout=10)
