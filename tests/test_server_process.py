"""Real-time sessions whose loop runs in its own process (``loop="process"``)."""

from __future__ import annotations

import math
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import app_config
from fastapi.testclient import TestClient
from livesupport import wait_for

from softpneu.hardware.rig import RigError
from softpneu.hardware.simrig import SimRig
from softpneu.server.api.app import create_app
from softpneu.server.loop import CHUNK_SECONDS
from softpneu.server.rigkinds import RigKind
from softpneu.server.rigs import SIM

pytestmark = pytest.mark.realtime  # real-time sessions, each loop in its own process

SP = {"theta": 0.5, "gamma": 0.0}


class FaultyRig(SimRig):
    """Reports a rig fault after 300 reads (registered at import: a loop process imports this module)."""

    def __init__(self, spec) -> None:
        super().__init__(spec.params, spec.spatial)
        self.reads = 0

    def read(self):
        self.reads += 1
        if self.reads > 300:
            raise RigError("tracker lost")
        return super().read()


def make_faulty(spec):
    return FaultyRig(spec)


FAULTY = RigKind("test-faulty", make=make_faulty, defaults=SIM.defaults)


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state != "Z"


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = create_app(app_config(tmp_path_factory.mktemp("proc") / "experiments.db", loop="process"))
    app.state.rigs.register(FAULTY)
    with TestClient(app) as c:
        yield c
        c.post("/api/stop")


def start(client, **body) -> dict:
    r = client.post("/api/sessions", json={"setpoint": SP, "realtime": True, **body})
    assert r.status_code == 201, r.text
    return r.json()


def running(client, sid: int) -> dict:
    # a loop process starts in about 1 s; far longer only if it must compile the kernels (a cold numba cache)
    assert wait_for(lambda: client.get(f"/api/sessions/{sid}").json()["status"] != "starting", 90.0)
    return client.get(f"/api/sessions/{sid}").json()


def test_a_realtime_session_in_its_own_process(client):
    s = start(client, controller="backstepping", duration=1.5)
    assert s["loop"] == "process"
    snap = running(client, s["id"])
    pid = snap["loop_pid"]
    assert snap["status"] == "running" and pid and pid != os.getpid() and alive(pid)
    with client.websocket_connect(f"/api/sessions/{s['id']}/stream?rate=50") as ws:
        header = ws.receive_json()
        assert header["channels"][:2] == ["t", "theta"]
        frames = [np.frombuffer(ws.receive_bytes(), dtype="<f4") for _ in range(10)]
        assert np.all(np.diff([f[0] for f in frames]) > 0)  # newest samples, in order, from the other process
        r = client.patch(f"/api/sessions/{s['id']}", json={"setpoint": {"theta": 0.3}})
        assert r.status_code == 200
        while True:
            msg = ws.receive()
            if msg.get("text"):
                break
    assert '"status":"completed"' in msg["text"].replace(" ", "")
    assert wait_for(lambda: not alive(pid), 5.0)
    snap = client.get(f"/api/sessions/{s['id']}").json()
    # a sim session runs on virtual time: every tick, none skipped, lateness measured once per chunk
    assert snap["status"] == "completed" and snap["ticks"] == 1500 and snap["skipped"] == 0
    assert snap["clock"] == "virtual" and snap["lateness_ms"]["n"] == math.ceil(1500 / round(CHUNK_SECONDS * 1000))
    assert snap["setpoint"] == {"theta": 0.3, "gamma": 0.0}
    run = client.get(f"/api/runs/{s['id']}").json()
    assert run["samples"] == snap["ticks"] and run["metrics"]["theta_iae"] > 0
    assert run["rig_info"]["kind"] == "sim"
    kinds = [e["kind"] for e in run["events"]]
    assert kinds[0] == "start" and kinds[-1] == "end" and kinds.count("setpoint") == 1
    sp = next(e for e in run["events"] if e["kind"] == "setpoint")
    data = client.get(f"/api/runs/{s['id']}/samples", params={"channels": "theta_ref"}).json()["samples"]
    t, ref = np.array(data["t"]), np.array(data["theta_ref"])
    assert np.all(ref[t < sp["t"]] == 0.5) and np.all(ref[t >= sp["t"]] == 0.3) and (t >= sp["t"]).any()
    assert np.all(np.diff(t) > 0)


def test_stop_and_stop_all_end_the_processes(client):
    a, b, c = (start(client, duration=60.0) for _ in range(3))
    c_stop = client.post(f"/api/sessions/{c['id']}/stop")  # at once, maybe before its process is up
    assert c_stop.status_code == 200 and c_stop.json()["status"] == "stopped"
    pids = [running(client, x["id"])["loop_pid"] for x in (a, b)]
    assert all(alive(p) for p in pids)
    time.sleep(0.3)
    r = client.post(f"/api/sessions/{a['id']}/stop")
    assert r.status_code == 200 and r.json()["status"] == "stopped"
    r = client.post("/api/stop")
    assert r.status_code == 200 and r.json()["stopped"] == [b["id"]]
    assert wait_for(lambda: not any(alive(p) for p in pids), 5.0)
    for x, reason in ((a, "stop"), (b, "stop-all"), (c, "stop")):
        run = client.get(f"/api/runs/{x['id']}").json()
        assert run["status"] == "stopped"
        stop = [e for e in run["events"] if e["kind"] == "stop"]
        assert stop and stop[0]["data"] == {"reason": reason}
    assert client.get(f"/api/runs/{a['id']}").json()["samples"] >= 200


def test_rig_faults_and_unknown_rigs_in_the_process(client, monkeypatch):
    s = start(client, rig="test-faulty", duration=10.0)
    running(client, s["id"])
    assert wait_for(lambda: client.get(f"/api/sessions/{s['id']}").json()["status"] == "aborted")
    snap = client.get(f"/api/sessions/{s['id']}").json()
    assert snap["error"] == "rig fault: tracker lost"
    run = client.get(f"/api/runs/{s['id']}").json()
    assert run["samples"] == 299 and [e["kind"] for e in run["events"]][-2:] == ["fault", "end"]
    # a rig kind whose functions a fresh process cannot import (a lambda) fails its session with the reason
    client.app.state.rigs.register(RigKind("runtime-only", make=lambda spec: SimRig(spec.params, spec.spatial),
                                           defaults=SIM.defaults))
    try:
        s = start(client, rig="runtime-only", duration=10.0)
        assert wait_for(lambda: client.get(f"/api/sessions/{s['id']}").json()["status"] == "failed")
        assert "cannot be sent to a loop process" in client.get(f"/api/sessions/{s['id']}").json()["error"]
    finally:
        client.app.state.rigs.unregister("runtime-only")


def test_a_killed_loop_process_fails_its_session_only(client):
    other = start(client, duration=60.0)
    s = start(client, duration=60.0)
    pid = running(client, s["id"])["loop_pid"]
    running(client, other["id"])
    # half a second of the run sent (at 1 kHz), however long the busy machine takes for it
    assert wait_for(lambda: (client.get(f"/api/sessions/{s['id']}").json()["t"] or 0) >= 0.5, 60.0)
    os.kill(pid, signal.SIGKILL)
    assert wait_for(lambda: client.get(f"/api/sessions/{s['id']}").json()["status"] == "failed")
    snap = client.get(f"/api/sessions/{s['id']}").json()
    assert snap["error"] == "the session's loop process ended without reporting (exit code -9)"
    assert client.get(f"/api/runs/{s['id']}").json()["samples"] >= 300  # what it had sent is stored
    assert client.get(f"/api/sessions/{other['id']}").json()["status"] == "running"
    assert client.post(f"/api/sessions/{other['id']}/stop").json()["status"] == "stopped"
