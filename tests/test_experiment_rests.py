"""An experiment on the emulator rig: two controllers, two trials each, 4 s plans, rest 30 s. Every rest
between trials completes (it waits, venting, never tares, and ends once rested, before its 30 s), every
trial starts within the rig's tare tolerance, and ``per_controller`` lists the two laws only (rests are
not a controller). A real uvicorn server and the server's device emulator over a pty."""

from __future__ import annotations

import httpx
import pytest
from livesupport import running_server, wait_for

from softpneu.server.rigs import EMULATOR_CONFIG, emulators

PLAN = {"duration": 4.0, "steps": [{"at": 0, "setpoint": {"theta": 0.05}}, {"at": 2.0, "setpoint": {"theta": 0.08}}]}
ARMS = [{"name": "idapbc", "gains": {"kp": 1.0, "ki": 80.0, "alpha_p": 40.0}},
        {"name": "pid", "gains": {"Kp": 20.0, "Kd": 2.0, "Ki": 10.0}}]


@pytest.fixture(scope="module")
def http(tmp_path_factory):
    with running_server(str(tmp_path_factory.mktemp("rests") / "experiments.db")) as port:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=240) as c:
            yield c
    emulators.stop_all()


@pytest.mark.slow
def test_every_rest_completes_every_trial_starts_tared_and_rests_are_no_controller(http):
    r = http.post("/api/experiments", json={"rig": "emulator", "plan": PLAN, "controllers": ARMS, "trials": 2,
                                            "rest": 30.0, "name": "rests"})
    assert r.status_code == 202, r.text
    eid = r.json()["id"]
    assert wait_for(lambda: http.get(f"/api/experiments/{eid}").json()["status"] != "running", 600.0, poll=1.0)
    exp = http.get(f"/api/experiments/{eid}").json()
    assert exp["status"] == "completed", exp["error"]
    rests = [x for x in exp["runs"] if x["rest"]]
    trials = [x for x in exp["runs"] if not x["rest"]]
    assert len(rests) == 3 and len(trials) == 4  # a rest between each two trials
    for rest in rests:
        run = http.get(f"/api/runs/{rest['id']}").json()
        assert run["controller"] == "openloop" and "rest" in run["tags"]
        # a rest never fails on the tare (it does not tare); it ends once vented and still, before its 30 s
        assert run["status"] == "stopped", run["error"]
        assert [e["data"] for e in run["events"] if e["kind"] == "stop"] == [{"reason": "rested"}]
        assert not any(e["kind"] == "fault" for e in run["events"])
    tol = EMULATOR_CONFIG.tare_tolerance_bar
    for trial in trials:
        run = http.get(f"/api/runs/{trial['id']}").json()
        # never the tare (what the rests are for). On a machine loaded 12-14 on its 2 cores the emulator once
        # missed the loop's deadline in an 8 s trial ("no answer from the device", on a 250 ms watchdog; the
        # tests' is longer now), after a tared start: the machine's, not the rest's
        assert "tare" not in (run["error"] or ""), run["error"]
        starved = run["status"] == "aborted" and "no answer from the device" in (run["error"] or "")
        assert run["status"] == "completed" or starved, run["error"]
        assert run["samples"] > 0
        s = http.get(f"/api/runs/{trial['id']}/samples", params={"channels": "P1"}).json()["samples"]
        # the first samples: the chamber within the tare tolerance of atmospheric (the trial started from rest)
        assert abs(s["P1"][0] - 1.0) <= tol + 0.02, (trial["id"], s["P1"][:3])
    # the statistics: the two laws, two trials each; no openloop
    assert [pc["controller"] for pc in exp["per_controller"]] == ["idapbc", "pid"]
    assert [pc["trials"] for pc in exp["per_controller"]] == [2, 2]
    done = {pc["controller"]: pc["completed"] for pc in exp["per_controller"]}
    assert done == {c: sum(t["status"] == "completed" for t in trials if t["controller"] == c) for c in done}
