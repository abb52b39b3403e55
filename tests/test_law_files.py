"""A law in a file outside the package, from the command line and the server: it runs, it is listed, its runs
name the file; bad files exit 2 (or the server does not start) naming the file and the field."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys

import httpx
from conftest import app_config
from fastapi.testclient import TestClient
from lawsupport import BAD, write
from livesupport import free_port, wait_for

from softpneu import laws
from softpneu.cli import main
from softpneu.server.api.app import create_app

PLAN = {"duration": 1.5, "steps": [{"at": 0, "setpoint": {"theta": 0.4}}]}


def test_simulate_with_a_law_file_reaches_the_setpoint(tmp_path, capsys):
    law = write(tmp_path)
    out = tmp_path / "run.json"
    code = main(["simulate", "--law-file", str(law), "--controller", "pi_theta", "--setpoint", "0.5",
                 "--duration", "6", "--out", str(out), "--json"])
    assert code == 0, capsys.readouterr().err
    summary = json.loads(capsys.readouterr().out)
    run = json.loads(out.read_text())
    theta = [row[run["channels"].index("theta")] for row in run["samples"]]
    assert summary["status"] == "completed" and summary["controller"] == "pi_theta"
    assert abs(theta[-1] - 0.5) < 0.03


def test_three_bad_law_files_exit_2_naming_the_file_and_the_field(tmp_path, capsys):
    for fault in ("numba", "clash", "bounds"):
        text, field = BAD[fault]
        bad = write(tmp_path, text, name=f"bad_{fault}.py")
        assert main(["simulate", "--law-file", str(bad), "--controller", "pi_bad", "--duration", "1"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1, err
        assert err.startswith("softpneu simulate: error: --law-file: ") and str(bad.resolve()) in err
        assert f": {field}: " in err, err
        # and the server refuses to start on it, from the flag or from SOFTPNEU_LAW_FILES
        assert main(["serve", "--law-file", str(bad), "--port", str(free_port()), "--db",
                     str(tmp_path / "x.db")]) == 2
        assert f": {field}: " in capsys.readouterr().err
    env = dict(os.environ, SOFTPNEU_LAW_FILES=str(tmp_path / "bad_bounds.py"))
    p = subprocess.run([sys.executable, "-m", "softpneu.cli", "serve", "--port", str(free_port()), "--db",
                        str(tmp_path / "y.db")], env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and "SOFTPNEU_LAW_FILES: " in p.stderr and "gains.Kp.default" in p.stderr, p.stderr
    assert not (tmp_path / "y.db").exists()  # nothing stored


def test_an_experiment_of_a_file_law_against_idapbc(tmp_path, capsys):
    law = write(tmp_path)
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps(PLAN))
    code = main(["experiment", str(plan), "--law-file", str(law), "--controller", "pi_theta,idapbc", "--trials", "2",
                 "--db", str(tmp_path / "x.db"), "--json", "--quiet"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["status"] == "completed" and len(out["runs"]) == 4
    assert {g["controller"] for g in out["per_controller"]} == {"pi_theta", "idapbc"}


def test_a_server_started_with_a_law_file_lists_it_runs_it_and_names_it_in_the_run(tmp_path):
    law = write(tmp_path)
    sha = hashlib.sha256(law.read_bytes()).hexdigest()
    port = free_port()
    errlog = tmp_path / "server.err"
    with errlog.open("w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "softpneu.cli", "serve", "--law-file", str(law), "--port",
                                 str(port), "--db", str(tmp_path / "x.db"), "--log-level", "warning"],
                                stdout=subprocess.DEVNULL, stderr=err)
    base = f"http://127.0.0.1:{port}"
    try:
        def up() -> bool:
            try:
                return httpx.get(f"{base}/api/controllers", timeout=5).status_code == 200
            except httpx.HTTPError:
                return False

        assert wait_for(up, 180.0, poll=0.5), errlog.read_text()
        listed = {c["name"]: c for c in httpx.get(f"{base}/api/controllers", timeout=10).json()["controllers"]}
        assert listed["pi_theta"]["source"] == {"file": str(law.resolve()), "sha256": sha}
        assert [g["name"] for g in listed["pi_theta"]["gains"]] == ["Kp", "Ki", "Kd"]
        r = httpx.post(f"{base}/api/sessions", json={"controller": "pi_theta", "setpoint": {"theta": 0.4},
                                                     "duration": 2.0, "wait": True}, timeout=300)
        assert r.status_code == 201, r.text
        assert r.json()["status"] == "completed"
        row = httpx.get(f"{base}/api/runs/{r.json()['run_id']}", timeout=10).json()
        assert row["controller"] == "pi_theta"
        assert row["provenance"]["law"] == {"law": "pi_theta", "file": str(law.resolve()), "sha256": sha}
        bad = httpx.post(f"{base}/api/sessions", json={"controller": "pi_theta", "gains": {"Kp": 5.0},
                                                       "duration": 1.0}, timeout=30)
        assert bad.status_code == 422 and "Kp" in bad.text
    finally:
        proc.terminate()
        proc.wait(30)


def test_a_file_law_in_a_loop_process_loads_the_same_file(tmp_path):
    law = write(tmp_path)
    laws.load_file(law)
    app = create_app(app_config(tmp_path / "x.db", loop="process"))
    with TestClient(app) as c:
        r = c.post("/api/sessions", json={"controller": "pi_theta", "setpoint": {"theta": 0.4}, "duration": 1.5,
                                          "realtime": True, "wait": True})
        assert r.status_code == 201, r.text
        s = r.json()
        assert s["loop"] == "process" and s["status"] == "completed", s
        row = c.get(f"/api/runs/{s['run_id']}").json()
        assert row["provenance"]["law"]["file"] == str(law.resolve())
        assert row["channels"][-1] == "integral"
