"""An experiment on the sim rig with noisy sensor models: each trial draws its own noise (seed
``sensors.seed + k`` for trial k, the same for every controller), stored with each run, so the trials
differ and the experiment's spread is the noise's; without noise the trials are identical (sd 0)."""

from __future__ import annotations

import numpy as np
from conftest import app_config
from fastapi.testclient import TestClient
from livesupport import wait_for

from softpneu.server.api.app import create_app

PLAN = {"duration": 1.0, "steps": [{"at": 0, "setpoint": {"theta": 0.3}}]}
NOISE = {"tracker_noise": 0.003, "pressure_noise": 0.01, "seed": 40}


def _experiment(c: TestClient, **body: object) -> dict:
    arms = [{"controller": "idapbc"}, {"controller": "backstepping"}]
    r = c.post("/api/experiments", json={"plan": PLAN, "controllers": arms, "trials": 2, **body})
    assert r.status_code == 202, r.text
    eid = r.json()["id"]
    assert wait_for(lambda: c.get(f"/api/experiments/{eid}").json()["status"] != "running", 120)
    exp = c.get(f"/api/experiments/{eid}").json()
    assert exp["status"] == "completed", exp["error"]
    return exp


def _theta(c: TestClient, rid: int) -> np.ndarray:
    return np.array(c.get(f"/api/runs/{rid}/samples", params={"channels": "theta"}).json()["samples"]["theta"])


def test_noisy_sensors_give_each_trial_its_seed_and_the_trials_differ(tmp_path):
    with TestClient(create_app(app_config(tmp_path / "x.db"))) as c:
        exp = _experiment(c, sensors=NOISE)
        for run in exp["runs"]:
            stored = c.get(f"/api/runs/{run['id']}").json()["sensors"]
            # trial k's seed, whatever the controller: the laws meet the same noise
            assert stored["seed"] == 40 + run["trial"] and stored["tracker_noise"] == 0.003
        by = {(r["controller"], r["trial"]): r["id"] for r in exp["runs"]}
        for law in ("idapbc", "backstepping"):
            a, b = _theta(c, by[(law, 0)]), _theta(c, by[(law, 1)])
            assert len(a) == len(b) and np.max(np.abs(a - b)) > 1e-4  # the trials differ: a band of width
            sd = next(pc for pc in exp["per_controller"] if pc["controller"] == law)["metrics"]["theta_iae"]["sd"]
            assert sd > 0
        # the seed is the trial's, not drawn anew: the same noise for the same trial of another experiment
        again = _experiment(c, sensors=NOISE)
        rid = {(r["controller"], r["trial"]): r["id"] for r in again["runs"]}[("backstepping", 1)]
        assert np.array_equal(_theta(c, rid), _theta(c, by[("backstepping", 1)]))


def test_without_noise_the_trials_are_identical_and_the_seed_stays(tmp_path):
    with TestClient(create_app(app_config(tmp_path / "x.db"))) as c:
        exp = _experiment(c, sensors={"seed": 5})
        assert {c.get(f"/api/runs/{r['id']}").json()["sensors"]["seed"] for r in exp["runs"]} == {5}
        by = {(r["controller"], r["trial"]): r["id"] for r in exp["runs"]}
        assert np.array_equal(_theta(c, by[("idapbc", 0)]), _theta(c, by[("idapbc", 1)]))
        assert all(pc["metrics"]["theta_iae"]["sd"] == 0 for pc in exp["per_controller"])
