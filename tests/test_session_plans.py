"""Plans, pause/resume and suspenders through the session API (issue: experiments as plans)."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from conftest import app_config
from fastapi.testclient import TestClient
from livesupport import wait_for

from softpneu.cli import main
from softpneu.server.api.app import create_app

TWO_STEP = {"duration": 35, "steps": [{"at": 0, "setpoint": {"theta": 0.3}},
                                      {"at": 12, "setpoint": {"theta": 0.5}},
                                      {"at": 20, "disturbances": {"f0": 2.0}}]}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with TestClient(create_app(app_config(tmp_path_factory.mktemp("plans") / "experiments.db"))) as c:
        yield c
        c.post("/api/stop")


def csv_of(client, rid: int) -> np.ndarray:
    text = client.get(f"/api/runs/{rid}/samples", params={"format": "csv"}).text
    return np.genfromtxt(io.StringIO(text), delimiter=",", names=True)


def test_a_plan_over_the_api_stores_the_samples_of_simulate_plan(client, tmp_path):
    r = client.post("/api/sessions", json={"plan": TWO_STEP, "realtime": False, "wait": True})
    assert r.status_code == 201, r.text
    snap = r.json()
    assert snap["status"] == "completed" and snap["ticks"] == 35_000 and snap["plan"]["duration"] == 35
    plan_file = tmp_path / "plan.json"
    plan_file.write_text(json.dumps(TWO_STEP))
    out = tmp_path / "ref.csv"
    assert main(["simulate", "--controller", "idapbc", "--plan", str(plan_file), "--out", str(out)]) in (0, 1)
    ref = np.genfromtxt(out, delimiter=",", names=True)
    got = csv_of(client, snap["id"])
    assert got.shape == ref.shape == (35_000,)
    for name in ref.dtype.names:
        np.testing.assert_allclose(got[name], ref[name], rtol=0, atol=1e-9, err_msg=name)
    run = client.get(f"/api/runs/{snap['id']}").json()
    steps = [e for e in run["events"] if e["kind"] == "step"]
    assert [e["data"]["step"] for e in steps] == [0, 1, 2] and [e["t"] for e in steps] == [0.0, 12.0, 20.0]
    sm = run["step_metrics"]
    assert [m["kind"] for m in sm] == ["setpoint", "setpoint", "disturbances"]
    assert run["provenance"]["numpy"] == np.__version__ and "commit" in run["provenance"]["git"]


def test_bad_plans_get_a_422_pointing_into_the_plan(client):
    bad = {"duration": 10, "steps": [{"at": 0, "setpoint": {"theta": 0.3}}, {"at": 2, "setpoint": {"theta": 0.4}},
                                     {"at": 5, "setpoint": {"theta": 3.0}}]}
    r = client.post("/api/sessions", json={"plan": bad, "realtime": False})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "plan", "steps", 2, "setpoint", "theta"]
    r = client.post("/api/sessions", json={"plan": TWO_STEP, "setpoint": {"theta": 0.2}})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "setpoint"]
    sus = dict(TWO_STEP, suspenders=[{"channel": "P9", "above": 8.0, "action": "abort"}])
    r = client.post("/api/sessions", json={"plan": sus})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:4] == ["body", "plan", "suspenders", 0]
    sus = dict(TWO_STEP, suspenders=[{"channel": "P1", "above": "nan", "action": "abort"}])
    assert client.post("/api/sessions", json={"plan": sus}).status_code == 422


@pytest.mark.realtime
def test_pause_and_resume_a_realtime_session(client):
    sid = client.post("/api/sessions", json={"setpoint": {"theta": 0.5}, "duration": 6.0}).json()["id"]
    assert client.post(f"/api/sessions/{sid}/resume").status_code in (409,)  # not paused (or not yet running)
    assert wait_for(lambda: (client.get(f"/api/sessions/{sid}").json()["t"] or 0) >= 2.0, 60)
    r = client.post(f"/api/sessions/{sid}/pause")
    assert r.status_code == 200 and r.json()["paused"] is True
    r = client.post(f"/api/sessions/{sid}/pause")
    assert r.status_code == 409 and "paused" in r.json()["detail"][0]["msg"]
    t_pause = client.get(f"/api/sessions/{sid}").json()["t"]
    assert wait_for(lambda: client.get(f"/api/sessions/{sid}").json()["t"] >= t_pause + 2.0, 60)
    assert client.post(f"/api/sessions/{sid}/resume").json()["paused"] is False
    assert wait_for(lambda: client.get(f"/api/sessions/{sid}").json()["status"] != "running", 60)
    run = client.get(f"/api/runs/{sid}").json()
    assert run["status"] == "completed"
    ev = {e["kind"]: e for e in run["events"] if e["kind"] in ("pause", "resume")}
    p0, p1 = ev["pause"]["t"], ev["resume"]["t"]
    assert p1 - p0 >= 1.9
    s = client.get(f"/api/runs/{sid}/samples", params={"channels": "u1,theta"}).json()["samples"]
    t, u1 = np.array(s["t"]), np.array(s["u1"])
    held = (t >= p0 + 1e-9) & (t < p1 - 1e-9)
    assert held.sum() > 1500 and np.all(u1[held] == 0.0)  # the command is zero while paused
    assert np.any(u1[t < p0] != 0.0) and np.any(u1[t > p1 + 0.01] != 0.0)
    assert abs(t[-1] + 1e-3 - (6.0 + (p1 - p0))) < 2e-3  # the plan's 6 s, then the pause's length
    assert client.post(f"/api/sessions/{sid}/pause").status_code == 409  # ended


def test_a_suspender_aborts_the_run_before_the_pressure_overshoots(client):
    plan = {"duration": 20, "steps": [{"at": 0, "setpoint": {"theta": 0.5}}],
            "suspenders": [{"channel": "P1", "above": 8.0, "for": 0.0, "action": "abort"}]}
    r = client.post("/api/sessions", json={"plan": plan, "realtime": False, "wait": True})
    snap = r.json()
    assert snap["status"] == "aborted" and "P1" in snap["error"]
    run = client.get(f"/api/runs/{snap['id']}").json()
    trip = [e for e in run["events"] if e["kind"] == "suspender"]
    assert len(trip) == 1 and trip[0]["data"]["channel"] == "P1" and trip[0]["data"]["value"] > 8.0
    p1 = np.array(client.get(f"/api/runs/{snap['id']}/samples", params={"channels": "P1"}).json()["samples"]["P1"])
    rise = np.max(np.diff(p1))
    assert p1.max() <= 8.0 + rise and p1[-1] > 8.0 and np.all(p1[:-1] <= 8.0)


def test_a_plan_session_refuses_a_setpoint_patch(client):
    plan = {"duration": 30, "steps": [{"at": 0, "setpoint": {"theta": 0.3}}]}
    sid = client.post("/api/sessions", json={"plan": plan}).json()["id"]
    try:
        r = client.patch(f"/api/sessions/{sid}", json={"setpoint": {"theta": 0.4}})
        assert r.status_code == 409 and r.json()["detail"][0]["loc"] == ["body", "setpoint"]
    finally:
        client.post(f"/api/sessions/{sid}/stop")


def test_the_comparison_aligns_runs_on_a_chosen_step(client):
    a = {"duration": 6, "steps": [{"at": 0, "setpoint": {"theta": 0.3}}, {"at": 2, "setpoint": {"theta": 0.4}}]}
    b = {"duration": 6, "steps": [{"at": 0, "setpoint": {"theta": 0.3}}, {"at": 3, "setpoint": {"theta": 0.4}}]}
    ids = [client.post("/api/sessions", json={"plan": p, "realtime": False, "wait": True}).json()["id"] for p in (a, b)]
    c = client.get("/api/compare", params={"runs": ",".join(map(str, ids)), "align": "step", "step": 1, "dt": 0.01,
                                           "channels": "theta_ref"}).json()
    assert [r["t0"] for r in c["runs"]] == [2.0, 3.0]
    for rid in ids:  # both step to 0.4 at the aligned time 0
        ref = np.array(c["series"][str(rid)]["theta_ref"], dtype=float)
        assert ref[0] == 0.4
    r = client.get("/api/compare", params={"runs": str(ids[0]), "align": "step", "step": 5})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "step"]
