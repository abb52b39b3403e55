"""POST /api/runs/{id}/identify: each estimate with its 95 % interval, method and coverage check, kept with the run."""

from __future__ import annotations

import pytest
from conftest import app_config
from fastapi.testclient import TestClient

from softpneu.server.api.app import create_app

TRUTH = {"valve_C0": 1.2e-5, "exhaust_C": 1.8e-5}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = create_app(app_config(tmp_path_factory.mktemp("identify") / "experiments.db"))
    with TestClient(app) as c:
        yield c


def test_the_identify_answer_carries_the_interval_its_method_and_the_coverage_check(client):
    body = {"rig": "sim", "preset": "prototype", "controller": "openloop", "gains": {"u1": 0.6},
            "setpoint": {"theta": 0.0}, "duration": 6.0, "rate": 200.0, "realtime": False, "wait": True,
            "sensors": {"pressure_noise": 0.002, "tracker_rate": 40, "tracker_noise": 0.0035, "seed": 4}}
    r = client.post("/api/sessions", json=body)
    assert r.status_code == 201, r.text
    rid = r.json()["id"]
    start = {"valve_C0": 1.92e-5, "exhaust_C": 1.08e-5}
    r = client.post(f"/api/runs/{rid}/identify", json={"fit": list(TRUTH), "initial": start, "resimulate": False})
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["status"] == "identified", out["message"]
    assert out["interval_level"] == 0.95 and "HAC sandwich" in out["interval_method"]
    assert out["coverage"]["applies"] is True and "sim_rig" in out["coverage"]["measured"]
    for e in out["estimates"]:
        lo, hi = e["interval"]
        assert lo < e["estimate"] < hi and lo <= TRUTH[e["name"]] <= hi
        assert e["interval_method"] == out["interval_method"]
    events = [e for e in client.get(f"/api/runs/{rid}").json()["events"] if e["kind"] == "identify"]
    assert len(events) == 1 and events[0]["data"]["estimates"] == out["estimates"]

