"""The sweep and identification routes through FastAPI's TestClient (lifespan on, a temporary SQLite file)."""

from __future__ import annotations

import time

import pytest
from conftest import app_config
from fastapi.testclient import TestClient

from softpneu.server.api.app import create_app

GRID = dict(controller=["idapbc", "backstepping"], preset="paper-sim-clipped", params={"f0": 2.0}, duration=0.5,
            axes=[{"name": "D0", "lo": 0.005, "hi": 0.05, "num": 3, "log": True}, {"name": "alpha", "values": [2, 8]}],
            metrics=["theta_vibration", "theta_overshoot"])


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = create_app(app_config(tmp_path_factory.mktemp("sweeps") / "experiments.db"))
    with TestClient(app) as c:
        yield c


def _wait(client, sid, timeout=60.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        row = client.get(f"/api/sweeps/{sid}", params={"points": False}).json()
        if row["status"] not in ("pending", "running") and not row["live"]:
            return row
        time.sleep(0.2)
    raise AssertionError(f"sweep {sid} did not end: {row}")


@pytest.fixture(scope="module")
def grid_sweep(client):
    r = client.post("/api/sweeps", json={**GRID, "name": "map", "wait": True})
    assert r.status_code == 202, r.text
    return r.json()


def test_sweep_runs_in_its_own_process_and_reports_progress(client, grid_sweep):
    row = grid_sweep
    assert row["status"] == "completed", row
    assert (row["total"], row["done"], row["failed"], row["pending"], row["progress"]) == (12, 12, 0, 0, 1.0)
    assert row["design"]["controllers"] == ["idapbc", "backstepping"] and row["name"] == "map"
    assert row["sim_per_wall"] > 0 and row["live"] is False
    r = client.get(f"/api/sweeps/{row['id']}")
    pts = r.json()["points"]
    assert len(pts) == 12 and pts[0]["inputs"] == {"controller": "idapbc", "D0": 0.005, "alpha": 2.0}
    assert set(pts[0]["metrics"]) == {"theta_vibration", "theta_overshoot"}
    r = client.get("/api/sweeps")
    assert r.status_code == 200 and r.json()["total"] >= 1 and r.json()["sweeps"][0]["id"] == row["id"]
    r = client.get(f"/api/sweeps/{row['id']}", params={"status": "failed"})
    assert r.json()["points"] == []


def test_plots(client, grid_sweep):
    sid = grid_sweep["id"]
    r = client.get(f"/api/sweeps/{sid}/heatmap.png", params={"x": "D0", "y": "alpha", "metric": "theta_vibration"})
    assert r.status_code == 200 and r.headers["content-type"] == "image/png" and r.content[:4] == b"\x89PNG"
    r = client.get(f"/api/sweeps/{sid}/distribution.png", params={"metric": "theta_overshoot"})
    assert r.status_code == 200 and r.content[:4] == b"\x89PNG"
    for params, loc in (({"x": "kp", "y": "alpha"}, ["query", "x"]), ({"x": "D0", "y": "D0"}, ["query", "y"]),
                        ({"x": "D0", "y": "alpha", "metric": "speed"}, ["query", "metric"])):
        r = client.get(f"/api/sweeps/{sid}/heatmap.png", params=params)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == loc, r.text
    r = client.get("/api/sweeps/999/heatmap.png", params={"x": "D0", "y": "alpha"})
    assert r.status_code == 404 and r.json()["detail"][0]["loc"] == ["path", "id"]


@pytest.mark.parametrize("body, loc", [
    ({"axes": []}, ["body", "axes"]),
    ({"axes": [{"name": "D0", "lo": 0.05, "hi": 0.01, "num": 3}]}, ["body", "axes", 0, "hi"]),
    ({"axes": [{"name": "D0", "lo": "NaN", "hi": 0.01, "num": 3}]}, ["body", "axes", 0, "lo"]),
    ({"axes": [{"name": "zeta", "lo": 0.01, "hi": 0.05, "num": 3}]}, ["body", "axes", 0, "name"]),
    ({"axes": [{"name": "D0", "values": [0.01]}], "controller": "pidx"}, ["body", "controller"]),
    ({"axes": [{"name": "D0", "values": [0.01]}], "params": {"V0": -1}}, ["body", "params", "V0"]),
    ({"method": "montecarlo", "n": 5, "uncertainty": {"k": 2}}, ["body", "uncertainty", "k"]),
    ({"axes": [{"name": "D0", "values": [0.01]}], "duration": 3600, "n": None,
      "method": "grid"}, None),
    ({"axes": [{"name": "D0", "lo": 0.01, "hi": 0.05, "num": 1000}], "duration": 3600}, ["body", "axes"]),
    ({"axes": [{"name": "D0", "values": [0.01]}], "scheduler": "localhost:8786"}, ["body", "scheduler"]),
    ({"axes": [{"name": "D0", "values": [0.01]}], "threads": 0}, ["body", "threads"]),
    ({"axes": [{"name": "D0", "values": [0.01]}], "colour": "red"}, ["body", "colour"]),
])
def test_bad_sweeps_are_422_naming_the_field(client, body, loc):
    if loc is None:  # a valid, long sweep: accepted, then cancelled
        r = client.post("/api/sweeps", json=body)
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
        r = client.post(f"/api/sweeps/{sid}/cancel")
        assert r.status_code == 200 and r.json()["status"] in ("cancelled", "pending")
        return
    r = client.post("/api/sweeps", json=body)
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == loc


def test_resume_after_cancel(client):
    body = dict(GRID, controller="idapbc", duration=5.0, chunk=1,
                axes=[{"name": "D0", "lo": 0.01, "hi": 0.05, "num": 60}])
    r = client.post("/api/sweeps", json=body)
    sid = r.json()["id"]
    t_end = time.monotonic() + 60
    while client.get(f"/api/sweeps/{sid}", params={"points": False}).json()["status"] == "pending":
        assert time.monotonic() < t_end
        time.sleep(0.02)
    r = client.post(f"/api/sweeps/{sid}/cancel")  # its process has just started: most points are left
    row = r.json()
    assert row["status"] == "cancelled" and row["done"] < 60 and row["live"] is False, row
    r = client.post(f"/api/sweeps/{sid}/resume", json={})
    assert r.status_code == 202
    row = _wait(client, sid)
    assert row["status"] == "completed" and row["done"] == 60 and row["failed"] == 0
    pts = client.get(f"/api/sweeps/{sid}").json()["points"]
    assert {p["attempts"] for p in pts} == {1}  # no point ran twice
    assert client.post("/api/sweeps/12345/resume").status_code == 404
    assert client.get("/api/sweeps/12345").status_code == 404


def test_sweeps_beyond_the_process_cap_get_a_409_and_nothing_is_stored(client, monkeypatch):
    procs = client.app.state.sweep_procs
    monkeypatch.setattr(procs, "limit", 1)
    body = dict(GRID, controller="idapbc", duration=5.0, chunk=1,
                axes=[{"name": "D0", "lo": 0.01, "hi": 0.05, "num": 60}])
    first = client.post("/api/sweeps", json=body).json()["id"]
    try:
        total = client.get("/api/sweeps").json()["total"]
        r = client.post("/api/sweeps", json=body)
        assert r.status_code == 409, r.text
        d = r.json()["detail"][0]
        assert d["loc"] == ["body"]
        assert d["msg"].startswith("1 sweeps are running, the most this server runs at once (1)")
        assert client.get("/api/sweeps").json()["total"] == total  # the refused sweep was not stored
    finally:
        client.post(f"/api/sweeps/{first}/cancel")
    assert not procs.running(first)
    r = client.post(f"/api/sweeps/{first}/resume", json={})  # room again: it runs to its end
    assert r.status_code == 202, r.text
    assert _wait(client, first, 240.0)["status"] == "completed"


def test_point_samples(client):
    r = client.post("/api/sweeps", json=dict(GRID, controller="idapbc", samples_every=100, wait=True,
                                             axes=[{"name": "D0", "values": [0.02]}]))
    sid = r.json()["id"]
    r = client.get(f"/api/sweeps/{sid}/points/0/samples")
    assert r.status_code == 200 and r.json()["every"] == 100 and len(r.json()["samples"]["theta"]) == 5
    assert client.get(f"/api/sweeps/{sid}/points/1/samples").status_code == 404


def _noisy_run(client, **extra):
    body = {"setpoint": {"theta": 0.5}, "duration": 4.0, "realtime": False, "wait": True, "controller": "idapbc",
            "preset": "paper-sim-clipped", "disturbances": {"f0": 2.0},
            "sensors": {"tracker_noise": 1e-3, "pressure_noise": 5e-3, "seed": 3}, **extra}
    r = client.post("/api/sessions", json=body)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def test_identify_a_stored_run(client):
    rid = _noisy_run(client)
    start = {"k": 2.5, "D0": 0.02, "V0": 12.0, "delta_e": 2.6e-4}
    r = client.post(f"/api/runs/{rid}/identify", json={"fit": ["k", "D0", "V0", "delta_e"], "initial": start,
                                                       "save_preset": "fit-api"})
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["status"] == "identified", out["message"]
    truth = {"k": 2.0, "D0": 0.03, "V0": 10.0, "delta_e": 2e-4}
    for e in out["estimates"]:
        assert abs(e["estimate"] - truth[e["name"]]) <= 4 * e["std"], e
    assert out["saved_preset"] == "fit-api"
    presets = {p["name"]: p["params"] for p in client.get("/api/presets").json()["presets"]}
    assert presets["fit-api"]["k"] == pytest.approx(out["estimates"][0]["estimate"])
    new = out["resimulated_run"]
    assert client.get(f"/api/runs/{new}").json()["status"] == "completed"
    r = client.get("/api/compare", params={"runs": f"{rid},{new}"})
    assert r.status_code == 200 and "params.k" in r.json()["differ"]


def test_identify_errors(client):
    rid = _noisy_run(client, duration=0.5)
    for body, loc, status in (({"fit": ["mass"]}, ["body", "fit"], 422),
                              ({"fit": []}, ["body", "fit"], 422),
                              ({"fit": ["", ""]}, ["body", "fit"], 422),
                              ({"fit": [" k"]}, ["body", "fit"], 422),  # the schema's names, exactly
                              ({"initial": {"mass": 1.0}}, ["body", "initial"], 422),
                              ({"channels": ["u1"]}, ["body", "channels"], 422),
                              ({"save_preset": "paper-sim"}, ["body", "save_preset"], 422),
                              ({"initial": {"k": -1.0}}, ["body", "initial"], 422)):
        r = client.post(f"/api/runs/{rid}/identify", json=body)
        assert r.status_code == status and r.json()["detail"][0]["loc"] == loc, (body, r.text)
    r = client.post("/api/runs/99999/identify", json={})
    assert r.status_code == 404 and r.json()["detail"][0]["loc"] == ["path", "id"]
    short = _noisy_run(client, duration=0.008)  # 8 samples: too few to fit, whatever the body says
    r = client.post(f"/api/runs/{short}/identify", json={})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["path", "id"], r.text
    assert f"run {short}" in r.json()["detail"][0]["msg"] and "T >= 10" in r.json()["detail"][0]["msg"]
    r = client.post(f"/api/runs/{rid}/identify", json={"fit": ["valve_C0"], "save_preset": "never"})
    assert r.status_code == 200 and r.json()["status"] == "unidentifiable"
    assert r.json()["saved_preset"] is None and r.json()["resimulated_run"] is None
