"""The server examples (examples/02_server) run against a live server (real uvicorn, real SQLite file)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from livesupport import running_server

from softpneu.server.store import Store

EXAMPLES = Path(__file__).resolve().parent.parent / "examples" / "02_server"


def test_the_gain_sweep_example_runs_its_sessions_and_compares_them(tmp_path):
    db = str(tmp_path / "experiments.db")
    with running_server(db, token="ex4mple") as port:
        out = subprocess.run([sys.executable, str(EXAMPLES / "01_gain_sweep.py"), "--url", f"http://127.0.0.1:{port}",
                              "--token", "ex4mple", "--values", "0.25,1.0"],
                             capture_output=True, text=True, timeout=600)
        assert out.returncode == 0, out.stderr
    runs = re.findall(r"^run (\d+): kp=(\S+) -> (\w+)$", out.stdout, flags=re.M)
    assert [(kp, status) for _, kp, status in runs] == [("0.25", "completed"), ("1", "completed")], out.stdout
    assert "gains.kp" in out.stdout.split("differing settings:", 1)[1].splitlines()[0]
    row = next(line for line in out.stdout.splitlines() if line.startswith("theta_settling_time"))
    assert len(row.split()) == 3 and all(float(v) > 0 for v in row.split()[1:])  # one finite value per run
    stored = {r["id"]: r for r in Store.open_direct(db).list_runs(tag="gain-sweep")[1]}  # reads: no writer thread
    assert sorted(stored) == sorted(int(i) for i, _, _ in runs)
    assert [stored[int(i)]["gains"]["kp"] for i, _, _ in runs] == [0.25, 1.0]


def test_the_example_says_which_status_it_got_on_bad_input(tmp_path):
    with running_server(str(tmp_path / "experiments.db")) as port:
        out = subprocess.run([sys.executable, str(EXAMPLES / "01_gain_sweep.py"), "--url", f"http://127.0.0.1:{port}",
                              "--values", "-1"], capture_output=True, text=True, timeout=300)
    assert out.returncode != 0 and out.stderr.startswith("422: ") and "kp" in out.stderr, out.stderr
