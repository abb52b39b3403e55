"""Admission: at most ``max_realtime`` real-time sessions at once; a refused start starts nothing."""

from __future__ import annotations

import os
from pathlib import Path

from conftest import app_config
from fastapi.testclient import TestClient

from softpneu.server.api.app import create_app
from softpneu.server.config import ServerConfig
from softpneu.server.rigs import emulators

SP = {"theta": 0.05}


def children() -> set[int]:
    """This process's live child processes (Linux /proc)."""
    me, out = os.getpid(), set()
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == me and fields[0] != "Z":
                out.add(int(d.name))
    return out


def test_beyond_the_cap_a_409_names_it_and_no_emulator_is_started(tmp_path):
    emulators.stop_all()
    with TestClient(create_app(app_config(tmp_path / "x.db", max_realtime=2))) as c:
        ids = []
        try:
            for _ in range(2):
                r = c.post("/api/sessions", json={"setpoint": SP, "duration": 60.0})
                assert r.status_code == 201, r.text
                ids.append(r.json()["id"])
            before = children()
            r = c.post("/api/sessions", json={"rig": "emulator", "preset": "prototype", "setpoint": SP,
                                              "duration": 5.0})
            assert r.status_code == 409
            d = r.json()["detail"][0]
            assert d["loc"] == ["body", "realtime"] and "at most 2 real-time sessions" in d["msg"]
            assert all(str(i) in d["msg"] for i in ids)  # names the running sessions
            assert children() == before and not emulators._by_kind  # nothing was started for it
            # a scripted (not real-time) run is not held back by the real-time cap
            r = c.post("/api/sessions", json={"setpoint": {"theta": 0.5}, "duration": 1.0, "realtime": False,
                                              "wait": True})
            assert r.status_code == 201 and r.json()["status"] == "completed"
            assert c.get("/api/sessions").json()["max_realtime"] == 2
        finally:
            c.post("/api/stop")
        # once one has ended, a new one is admitted
        r = c.post("/api/sessions", json={"setpoint": SP, "duration": 0.2, "wait": True})
        assert r.status_code == 201 and r.json()["status"] == "completed"


def test_the_default_cap_is_the_number_of_cores():
    assert ServerConfig().max_realtime == (os.cpu_count() or 1)


def _prepare_broken_emulator(spec):
    from softpneu.server.rigs import EmulatorProcess

    EmulatorProcess(spec.spatial, extra=["--set", "no_such_parameter=1"]).start()  # exits at once: 422


def test_a_failed_start_leaves_no_child_process_and_no_run(tmp_path):
    from softpneu.server.rigkinds import RigKind
    from softpneu.server.rigs import SIM

    with TestClient(create_app(app_config(tmp_path / "x.db"))) as c:
        c.app.state.rigs.register(RigKind("broken", make=SIM.make, defaults=SIM.defaults,
                                          prepare=_prepare_broken_emulator))
        before, runs = children(), c.get("/api/runs").json()["total"]
        r = c.post("/api/sessions", json={"rig": "broken", "setpoint": {"theta": 0.5}, "duration": 1.0})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "rig"]
        assert "emulator exited" in r.json()["detail"][0]["msg"]
        assert children() == before and c.get("/api/runs").json()["total"] == runs
        # the slot it was admitted to is free again
        assert c.post("/api/sessions", json={"setpoint": {"theta": 0.5}, "duration": 0.1, "wait": True}).json()[
            "status"] == "completed"
