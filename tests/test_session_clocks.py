"""Sessions on the sim rig run on virtual time: every tick, whatever the load, equal to ``softpneu simulate``."""

from __future__ import annotations

import io
import subprocess
import sys

import httpx
import numpy as np
import pytest
from conftest import app_config
from fastapi.testclient import TestClient
from livesupport import running_server, wait_for
from test_server_live import Viewer

from softpneu.cli import main
from softpneu.controllers import Controller
from softpneu.params import preset
from softpneu.server.api.app import create_app
from softpneu.simulate import simulate

pytestmark = pytest.mark.realtime  # sessions paced by the wall clock


@pytest.fixture
def cpu_hog():
    """A busy loop on the other core for the length of the test (the kernels compiled before it starts)."""
    simulate(preset("paper-sim"), Controller("idapbc", "planar"), (0.5, 0.0), 0.01)
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        yield hog
    finally:
        hog.kill()
        hog.wait(10)


def simulate_csv(tmp_path, *argv: str) -> np.ndarray:
    out = tmp_path / "ref.csv"
    assert main(["simulate", *argv, "--out", str(out)]) == 0
    return np.genfromtxt(out, delimiter=",", names=True)


def test_a_realtime_sim_session_under_load_with_viewers_stores_every_tick_of_simulate(tmp_path, cpu_hog, capsys):
    with running_server(str(tmp_path / "experiments.db")) as port, \
            httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60) as http:
        r = http.post("/api/sessions", json={"controller": "idapbc", "setpoint": {"theta": 0.5}, "duration": 5.0,
                                             "rate": 1000.0, "realtime": True})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        viewers = [Viewer(f"ws://127.0.0.1:{port}/api/sessions/{sid}/stream?rate=30") for _ in range(5)]
        for v in viewers:
            v.start()
        for v in viewers:
            v.join(60)
            assert v.error is None and v.end is not None and v.end["status"] == "completed"
            assert len(v.frames) > 10  # they saw it live
        snap = http.get(f"/api/sessions/{sid}").json()
        assert snap["ticks"] == 5000 and snap["skipped"] == 0 and snap["clock"] == "virtual"
        assert snap["lateness_ms"]["n"] > 0  # lateness behind the wall clock is measured and shown ...
        run = http.get(f"/api/runs/{sid}").json()
        assert run["timing"]["lateness_ms"]["n"] > 0 and run["timing"]["skipped"] == 0  # ... and stored
        text = http.get(f"/api/runs/{sid}/samples", params={"format": "csv"}).text
    got = np.genfromtxt(io.StringIO(text), delimiter=",", names=True)
    ref = simulate_csv(tmp_path, "--controller", "idapbc", "--setpoint", "0.5", "--duration", "5")
    assert got.shape == ref.shape == (5000,)
    assert got.dtype.names == ref.dtype.names
    for name in ref.dtype.names:
        np.testing.assert_allclose(got[name], ref[name], rtol=0, atol=1e-9, err_msg=name)


def test_the_thread_and_the_process_loop_store_identical_samples(tmp_path):
    body = {"controller": "backstepping", "setpoint": {"theta": 0.4}, "duration": 1.0, "realtime": True,
            "wait": True, "disturbances": {"f0": 1.0}}
    stored = {}
    for loop in ("thread", "process"):
        with TestClient(create_app(app_config(tmp_path / f"{loop}.db", loop=loop))) as c:
            r = c.post("/api/sessions", json=body)
            assert r.status_code == 201 and r.json()["status"] == "completed", r.text
            assert r.json()["loop"] == loop
            s = c.get(f"/api/runs/{r.json()['id']}/samples").json()
            stored[loop] = np.array([s["samples"][ch] for ch in s["channels"]], dtype=float)
    assert stored["thread"].shape[1] == 1000
    np.testing.assert_array_equal(stored["thread"], stored["process"])


def test_a_setpoint_change_takes_effect_within_a_chunk_and_is_logged_at_its_sample(tmp_path):
    with TestClient(create_app(app_config(tmp_path / "x.db"))) as c:
        sid = c.post("/api/sessions", json={"setpoint": {"theta": 0.5}, "duration": 30.0}).json()["id"]
        assert wait_for(lambda: (c.get(f"/api/sessions/{sid}").json()["t"] or 0) > 0.2, 60)
        assert c.patch(f"/api/sessions/{sid}", json={"setpoint": {"theta": 0.3}}).status_code == 200
        assert wait_for(lambda: c.get(f"/api/sessions/{sid}").json()["setpoint"]["theta"] == 0.3, 60)
        c.post(f"/api/sessions/{sid}/stop")
        ev = [e for e in c.get(f"/api/runs/{sid}").json()["events"] if e["kind"] == "setpoint"]
        s = c.get(f"/api/runs/{sid}/samples", params={"channels": "theta_ref"}).json()["samples"]
    t, ref = np.array(s["t"]), np.array(s["theta_ref"])
    first = int(np.argmax(ref == 0.3))
    assert len(ev) == 1 and ev[0]["t"] == t[first]  # the event at the first sample that has it
    assert np.all(ref[:first] == 0.5) and np.all(ref[first:] == 0.3)
