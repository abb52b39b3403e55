"""``softpneu experiment``: trials of several controllers stored under one experiment; bad input names the flag."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from livesupport import wait_for

from softpneu.cli import main
from softpneu.server.store import Store, StoreError

PLAN = {"duration": 2, "steps": [{"at": 0, "setpoint": {"theta": 0.3}}, {"at": 1, "setpoint": {"theta": 0.4}}]}


def test_an_experiment_from_the_command_line(tmp_path, capsys):
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps(PLAN))
    db = tmp_path / "x.db"
    code = main(["experiment", str(plan), "--controller", "idapbc,backstepping", "--trials", "3", "--db", str(db),
                 "--gain", "idapbc:kp=0.8", "--json", "--quiet"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["status"] == "completed" and len(out["runs"]) == 6
    per = {g["controller"]: g for g in out["per_controller"]}
    assert per["idapbc"]["gains"]["kp"] == 0.8 and per["backstepping"]["trials"] == 3
    store = Store.open_direct(str(db))
    assert all(store.get_run(r["id"])["experiment_id"] == out["id"] for r in out["runs"])


def test_bad_input_names_the_flag(tmp_path, capsys):
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps(PLAN))
    for argv, flag in ((["--controller", "idapbc", "--trials", "0"], "--trials"),
                       (["--controller", "nosuch"], "--controller"),
                       (["--controller", "idapbc", "--gain", "pid:Kp=1"], "--gain")):
        assert main(["experiment", str(plan), "--db", str(tmp_path / "x.db"), *argv]) == 2
        assert f"error: {flag}" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"duration": 2, "steps": [{"at": 3, "setpoint": {"theta": 0.3}}]}))
    assert main(["experiment", str(bad), "--controller", "idapbc", "--db", str(tmp_path / "x.db")]) == 2
    assert "steps[0].at" in capsys.readouterr().err


@pytest.mark.realtime
def test_a_first_ctrl_c_pauses_and_asks_a_second_aborts(tmp_path):
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"duration": 60, "steps": [{"at": 0, "setpoint": {"theta": 0.3}}]}))
    db = tmp_path / "x.db"
    proc = subprocess.Popen([sys.executable, "-m", "softpneu.cli", "experiment", str(plan), "--controller", "idapbc",
                             "--realtime", "--db", str(db), "--quiet"], stdin=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        def running() -> bool:
            if not os.path.exists(db):
                return False
            try:
                total, runs = Store.open_direct(str(db)).list_runs()
            except StoreError:  # the file exists before its tables
                return False
            return total == 1 and runs[0]["status"] == "running"

        assert wait_for(running, 120)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        assert wait_for(lambda: any(e["kind"] == "pause" for e in Store.open_direct(str(db)).events(1)), 60)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "[r]esume or [a]bort?" in err and proc.returncode == 1
    store = Store.open_direct(str(db))
    assert store.get_run(1)["status"] == "stopped"
    assert store.list_experiments()[1][0]["status"] == "stopped"
