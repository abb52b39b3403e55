"""Sessions on the hardware path through the REST API: the server's serial rig, in its own loop
process, over a real pty to the device emulator (and its tracker over TCP)."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
from conftest import app_config
from fastapi.testclient import TestClient
from livesupport import TEST_WATCHDOG_MS, free_port, wait_for

from softpneu.hardware.emulator import Emulator
from softpneu.server.api.app import create_app
from softpneu.server.rigs import emulators

CONFIG_ENV = "SOFTPNEU_RIG_CONFIG"

SP = 0.06  # rad: the prototype's equilibrium needs 1.66 bar (soft limit 3.0)
SP_SPATIAL = 0.1  # rad: the spatial test's (its gamma is read from the tracker's azimuth, noisy at a small bend)


def write_config(path, emu: Emulator) -> None:
    text = f"""
[device]
port = "{emu.device_path}"
timeout_ms = 20
[control]
rate = 200.0
[tracker]
kind = "stream"
address = "tcp://127.0.0.1:{emu.tracker_port}"
"""
    path.write_text(text)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    # the tests' long watchdog (livesupport.TEST_WATCHDOG_MS): a 2-core CI machine with a CPU hog stalled a
    # session 400+ ms; the watchdog's own tests (test_serial_rig.py, the kill below) show it acting
    emu = Emulator(seed=11, watchdog_ms=TEST_WATCHDOG_MS)
    emu.start_pty()
    emu.tracker_port = emu.start_tracker()
    cfg = tmp_path_factory.mktemp("rig") / "rig.toml"
    write_config(cfg, emu)
    yield emu, cfg
    emu.stop()


@pytest.fixture(scope="module")
def client(rig, tmp_path_factory):
    _, cfg = rig
    # (the server's own emulator gets the same watchdog: app_config's default)
    app = create_app(app_config(tmp_path_factory.mktemp("hw") / "experiments.db", rig_config=str(cfg)))
    with TestClient(app) as c:
        yield c
        c.post("/api/stop")


def start(client, **body) -> dict:
    r = client.post("/api/sessions", json={"rig": "serial", "preset": "prototype", "setpoint": {"theta": SP},
                                           **body})
    assert r.status_code == 201, r.text
    return r.json()


def running(client, sid: int) -> dict:
    """The session's status once it has started: past ``starting`` and past the ``venting`` wait (the chamber
    of the previous session still above the tare tolerance, docs/panel.md)."""
    assert wait_for(lambda: client.get(f"/api/sessions/{sid}").json()["status"] not in ("starting", "venting"),
                    90.0)
    return client.get(f"/api/sessions/{sid}").json()


def theta_tail(client, rid: int, seconds: float) -> np.ndarray:
    s = client.get(f"/api/runs/{rid}/samples", params={"channels": "theta"}).json()["samples"]
    t, th = np.array(s["t"]), np.array(s["theta"], float)
    return th[t >= t[-1] - seconds]


@pytest.mark.parametrize(("controller", "gains"), [
    ("idapbc", {"kp": 1.0, "ki": 80.0, "alpha_p": 40.0}),
    ("pid", {"Kp": 20.0, "Kd": 2.0, "Ki": 10.0}),
])
@pytest.mark.realtime
def test_a_session_on_the_emulated_rig_reaches_its_setpoint(client, rig, controller, gains):
    emu, _ = rig
    r = client.post("/api/sessions", json={"rig": "serial", "preset": "prototype", "controller": controller,
                                           "gains": gains, "setpoint": {"theta": SP}, "duration": 8.0,
                                           "wait": True})
    assert r.status_code == 201, r.text
    run = r.json()
    assert run["status"] == "completed", run["error"]
    assert run["rate"] == 200.0 and run["loop"] == "process"  # the rig's rate, in its own process
    tail = theta_tail(client, run["id"], 2.0)
    assert abs(tail.mean() - SP) < 0.2 * SP  # within 20 % of theta* over the last 2 s (tracker noise 0.2 deg)
    assert not emu.armed and emu.servo_us[0] == 750  # the end disarmed the device: valves closed
    stored = client.get(f"/api/runs/{run['id']}").json()
    info = stored["rig_info"]
    assert info["kind"] == "serial" and info["device"]["protocol"] == 1 and info["tracker"] == "stream"
    # the link's counters at the end: one STATE per tick, none rejected on a clean line
    link = next(e for e in stored["events"] if e["kind"] == "rig")["data"]["link"]
    assert link["frames"] >= 0.9 * run["ticks"] and link["rejected"] == {}
    assert link["rtt_ms"]["p50"] < 5.0


@pytest.mark.realtime
def test_stop_and_the_emergency_stop_disarm_the_rig(client, rig):
    emu, _ = rig
    for how in ("stop", "stop-all"):
        s = start(client, duration=30.0)
        assert running(client, s["id"])["status"] == "running"
        assert wait_for(lambda: emu.armed, 10.0)
        if how == "stop":
            assert client.post(f"/api/sessions/{s['id']}/stop").status_code == 200
        else:
            assert s["id"] in client.post("/api/stop").json()["stopped"]
        assert wait_for(lambda sid=s["id"]: client.get(f"/api/sessions/{sid}").json()["status"] == "stopped", 10.0)
        assert not emu.armed and emu.servo_us[0] == 750


@pytest.mark.realtime
def test_a_killed_loop_process_leaves_the_valves_to_the_watchdog(client, rig):
    emu, _ = rig
    s = start(client, duration=30.0, controller="pid", gains={"Kp": 20.0, "Kd": 2.0, "Ki": 10.0})
    snap = running(client, s["id"])
    assert wait_for(lambda: emu.armed, 10.0)
    t0 = time.monotonic()
    os.kill(snap["loop_pid"], signal.SIGKILL)  # no disarm is ever sent
    assert wait_for(lambda: not emu.armed, 30.0)
    # the watchdog (TEST_WATCHDOG_MS here) closed them, long before the session's end; how late is bench_rig's
    assert time.monotonic() - t0 < 10.0
    assert emu.servo_us[0] == 750 and emu.stats["watchdog_trips"] >= 1
    assert wait_for(lambda: client.get(f"/api/sessions/{s['id']}").json()["status"] == "failed", 10.0)


@pytest.mark.realtime
def test_the_device_disappearing_aborts_the_run_keeps_its_samples_and_the_server_goes_on(client, rig):
    emu, cfg = rig
    s = start(client, duration=30.0)
    running(client, s["id"])
    time.sleep(1.5)
    emu.disconnect()
    assert wait_for(lambda: client.get(f"/api/sessions/{s['id']}").json()["status"] == "aborted", 10.0)
    run = client.get(f"/api/runs/{s['id']}").json()
    assert run["error"].startswith("rig fault:") and ("device lost" in run["error"] or "no answer" in run["error"])
    samples = client.get(f"/api/runs/{s['id']}/samples", params={"channels": "theta"}).json()
    assert samples["count"] >= 150 and samples["samples"]["t"][-1] > 1.0  # every sample up to the fault
    assert any(e["kind"] == "fault" for e in run["events"])
    # the server is up; with the device back (a new pty) a new session runs
    assert client.get("/api/").status_code == 200 or client.get("/api").status_code == 200
    emu.reconnect()
    write_config(cfg, emu)
    again = client.post("/api/sessions", json={"rig": "serial", "preset": "prototype", "setpoint": {"theta": SP},
                                               "duration": 1.0, "wait": True}).json()
    assert again["status"] == "completed", again["error"]


def test_requests_a_rig_cannot_serve_are_refused_with_the_field(client):
    cases = [
        # 0.2 rad needs 3.22 bar: within the 4 bar supply, above the rig's 3 bar (the twin's ceiling)
        (dict(setpoint={"theta": 0.2}), ["body", "setpoint", "theta"], "above the rig's soft pressure limit 3 bar"),
        (dict(rate=1000.0), ["body", "rate"], "above the rig's max_rate 500"),
        (dict(realtime=False), ["body", "realtime"], "real time only"),
    ]
    for extra, loc, msg in cases:
        r = client.post("/api/sessions", json={"rig": "serial", "preset": "prototype", "setpoint": {"theta": SP},
                                               **extra})
        assert r.status_code == 422, r.text
        d = r.json()["detail"][0]
        assert d["loc"] == loc and msg in d["msg"]


def test_without_a_configuration_the_serial_rig_says_how_to_give_one(tmp_path):
    with TestClient(create_app(app_config(tmp_path / "x.db"))) as c:
        r = c.post("/api/sessions", json={"rig": "serial", "setpoint": {"theta": SP}})
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["body", "rig"] and "--rig-config" in r.json()["detail"][0]["msg"]


@pytest.mark.realtime
def test_the_emulator_rig_runs_the_whole_hardware_path_without_hardware(client):
    try:
        r = client.post("/api/sessions", json={"rig": "emulator", "preset": "prototype", "controller": "pid",
                                               "gains": {"Kp": 20.0, "Kd": 2.0, "Ki": 10.0},
                                               "setpoint": {"theta": SP}, "duration": 2.0, "wait": True})
        assert r.status_code == 201, r.text
        run = r.json()
        assert run["status"] == "completed", run["error"]
        info = client.get(f"/api/runs/{run['id']}").json()["rig_info"]
        assert info["port"].startswith("/dev/pts/") and info["config"] == "emulator"
        assert emulators.get(False, 400).alive
    finally:
        emulators.stop_all()


@pytest.mark.realtime
def test_sigterm_to_the_loop_process_disarms_before_it_exits(client, rig):
    emu, _ = rig
    s = start(client, duration=30.0)
    snap = running(client, s["id"])
    assert wait_for(lambda: emu.armed, 10.0)
    n_before = emu.stats["watchdog_trips"]
    os.kill(snap["loop_pid"], signal.SIGTERM)
    assert wait_for(lambda: client.get(f"/api/sessions/{s['id']}").json()["status"] == "stopped", 10.0)
    assert not emu.armed and emu.stats["watchdog_trips"] == n_before  # a DISARM, not the watchdog
    assert emu.events[-1].what == "disarm"


@pytest.mark.realtime
def test_a_server_that_dies_has_its_loop_disarm_the_rig(rig, tmp_path):
    """SIGKILL the whole server: its loop process sees the command pipe close and disarms."""
    import subprocess
    import sys

    import httpx

    emu, cfg = rig
    port = free_port()
    db = str(tmp_path / "x.db")
    code = f"from softpneu.server.api.main import serve; serve('127.0.0.1', {port}, {db!r}, log_level='warning')"
    proc = subprocess.Popen([sys.executable, "-c", code], env={**os.environ, CONFIG_ENV: str(cfg)})
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as http:
            assert wait_for(lambda: _up(http), 60.0)
            r = http.post("/api/sessions", json={"rig": "serial", "preset": "prototype", "setpoint": {"theta": SP},
                                                 "duration": 30.0})
            assert r.status_code == 201, r.text
            assert wait_for(lambda: emu.armed, 30.0)
            n_before = emu.stats["watchdog_trips"]
            proc.kill()
            proc.wait(10)
            assert wait_for(lambda: not emu.armed, 2.0)
            assert emu.stats["watchdog_trips"] == n_before and emu.events[-1].what == "disarm"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def _up(http) -> bool:
    try:
        return http.get("/api").status_code == 200
    except Exception:  # noqa: BLE001 - not listening yet
        return False


def test_the_stability_check_uses_the_rigs_preset(client):
    emu = client.post("/api/check", json={"rig": "emulator", "controller": "idapbc", "setpoint": {"theta": SP}})
    proto_ = client.post("/api/check", json={"preset": "prototype", "controller": "idapbc", "setpoint": {"theta": SP}})
    sim = client.post("/api/check", json={"controller": "idapbc", "setpoint": {"theta": SP}})
    assert emu.status_code == proto_.status_code == sim.status_code == 200
    assert emu.json()["conditions"] == proto_.json()["conditions"] != sim.json()["conditions"]
    bad = client.post("/api/check", json={"rig": "nope", "controller": "idapbc"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "rig"]


@pytest.mark.realtime
def test_a_spatial_session_on_the_emulator_reaches_theta_and_gamma(client):
    """Two chambers, gamma read from the tracker's azimuth (docs/hardware.md, "tracker")."""
    try:
        r = client.post("/api/sessions", json={"rig": "emulator", "plant": "spatial", "controller": "pid",
                                               # softer than the planar tests' (20, 2, 10): on the twin's two
                                               # unequal valves those make gamma limit-cycle (docs/experiments.md)
                                               "gains": {"Kp": 10.0, "Kd": 2.0, "Ki": 2.0},
                                               # 14 s: the integral takes 10 s to bring gamma's mean to 0.3.
                                               # theta* = 0.1, not the planar tests' 0.06: the tracker's azimuth
                                               # is noisy at a small bend (sd of gamma over the last 4 s: 0.53
                                               # at 0.06, 0.38 at 0.1; its peak pressure 1.9 bar here)
                                               "setpoint": {"theta": SP_SPATIAL, "gamma": 0.3}, "duration": 14.0,
                                               "wait": True})
        assert r.status_code == 201, r.text
        run = r.json()
        assert run["status"] == "completed", run["error"]
        s = client.get(f"/api/runs/{run['id']}/samples", params={"channels": "theta,gamma,P2"}).json()["samples"]
        t = np.array(s["t"])
        tail = t >= t[-1] - 6.0
        assert abs(np.mean(np.array(s["theta"], float)[tail]) - SP_SPATIAL) < 0.2 * SP_SPATIAL
        # gamma's mean over the last 6 s: 0.289-0.299 on a quiet machine (3 runs, sd 0.39); 0.18 once over the last
        # 4 s at theta* = 0.06 with a CPU hog on the other core. From gamma = 0 at the start
        assert abs(np.mean(np.array(s["gamma"], float)[tail]) - 0.3) < 0.15
        assert np.max(np.array(s["P2"], float)) > 1.1  # the second chamber is driven
    finally:
        emulators.stop_all()
