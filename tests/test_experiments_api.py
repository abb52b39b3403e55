"""Experiments over the API: trials of several controllers grouped, with per-controller statistics."""

from __future__ import annotations

import numpy as np
from conftest import app_config
from fastapi.testclient import TestClient
from livesupport import wait_for

from softpneu.server.api.app import create_app

PLAN = {"duration": 4, "steps": [{"at": 0, "setpoint": {"theta": 0.3}}, {"at": 2, "setpoint": {"theta": 0.4}}]}


def test_a_three_trial_experiment_of_two_controllers(tmp_path):
    with TestClient(create_app(app_config(tmp_path / "x.db"))) as c:
        body = {"plan": PLAN, "controllers": [{"name": "idapbc"}, {"name": "backstepping"}],
                "trials": 3, "order": "random", "seed": 7, "name": "two laws"}
        r = c.post("/api/experiments", json=body)
        assert r.status_code == 202, r.text
        eid = r.json()["id"]
        assert wait_for(lambda: c.get(f"/api/experiments/{eid}").json()["status"] != "running", 120)
        exp = c.get(f"/api/experiments/{eid}").json()
        assert exp["status"] == "completed" and exp["name"] == "two laws"
        runs = exp["runs"]
        assert len(runs) == 6 and sorted(r_["trial"] for r_ in runs) == [0, 0, 1, 1, 2, 2]
        assert {r_["controller"] for r_ in runs} == {"idapbc", "backstepping"}
        per = {g["controller"]: g for g in exp["per_controller"]}
        assert per["idapbc"]["trials"] == per["backstepping"]["trials"] == 3
        for law in ("idapbc", "backstepping"):
            m = per[law]["metrics"]["theta_iae"]
            vals = [c.get(f"/api/runs/{rid}").json()["metrics"]["theta_iae"] for rid in per[law]["runs"]]
            assert np.isclose(m["mean"], np.mean(vals)) and np.isclose(m["min"], min(vals))
            assert m["sd"] == 0.0 or np.isclose(m["sd"], np.std(vals, ddof=1))  # the sim is deterministic
        run = c.get(f"/api/runs/{runs[0]['id']}").json()
        assert run["experiment_id"] == eid and run["plan"]["duration"] == 4
        assert c.get("/api/experiments").json()["experiments"][0]["id"] == eid


def test_an_experiment_is_validated_before_anything_runs(tmp_path):
    with TestClient(create_app(app_config(tmp_path / "x.db"))) as c:
        r = c.post("/api/experiments", json={"plan": PLAN, "controllers": [{"name": "idapbc"},
                                                                          {"name": "pid", "gains": {"Kp": -1}}]})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "controllers", 1, "gains", "Kp"]
        r = c.post("/api/experiments", json={"plan": PLAN, "controllers": [{"name": "nosuch"}]})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "controllers", 0, "name"]
        bad = {"duration": 4, "steps": [{"at": 5, "setpoint": {"theta": 0.3}}]}
        r = c.post("/api/experiments", json={"plan": bad, "controllers": [{"name": "idapbc"}]})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"][:3] == ["body", "plan", "steps"]
        assert c.get("/api/experiments").json()["total"] == 0 and c.get("/api/runs").json()["total"] == 0
        assert c.get("/api/experiments/99").status_code == 404
