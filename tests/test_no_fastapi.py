"""The lab without its HTTP face: with fastapi, starlette, uvicorn and viser unimportable, every lab module
imports and the CLI's simulate, check, experiment, runs, sweep, identify and reproduce work.

One subprocess (a meta-path blocker installed before anything is imported) runs them all in turn, so that
the interpreter and numba's cache load once.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

SCRIPT = textwrap.dedent('''
    import contextlib, importlib, importlib.abc, io, json, pkgutil, sys, time

    BLOCKED = ("fastapi", "starlette", "uvicorn", "viser")

    class Blocker(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"{name} is blocked in this test")

    sys.meta_path.insert(0, Blocker())
    out = {}
    try:
        import fastapi  # noqa: F401
        out["blocker"] = "fastapi imported"
    except ImportError:
        out["blocker"] = "ok"

    import softpneu.server
    failed = {}
    for m in pkgutil.iter_modules(softpneu.server.__path__):
        if m.name != "api":
            try:
                importlib.import_module("softpneu.server." + m.name)
            except Exception as e:  # noqa: BLE001
                failed[m.name] = repr(e)
    out["lab_imports"] = failed

    from softpneu.cli import main
    tmp = sys.argv[1]
    db = tmp + "/x.db"

    times = {}

    def run(*argv):
        t0 = time.perf_counter()
        buf, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
            try:
                code = main(list(argv))
            except SystemExit as e:  # argparse's own exit
                code = e.code
        if code not in (0, 1):
            print(argv[0], code, err.getvalue()[-2000:], file=sys.stderr)
        times[argv[0]] = round(time.perf_counter() - t0, 1)
        return code, buf.getvalue(), err.getvalue()

    plan = tmp + "/plan.json"
    with open(plan, "w") as f:
        json.dump({"duration": 0.5, "steps": [{"at": 0, "setpoint": {"theta": 0.3}}]}, f)
    rc = {}
    rc["simulate"] = run("simulate", "--controller", "idapbc", "--duration", "0.3", "--json")[0]
    code, text, _ = run("check", "--controller", "idapbc", "--no-local", "--json")
    rc["check"] = code
    out["check_conditions"] = [c["equation"] for c in json.loads(text)["conditions"]]
    code, text, _ = run("experiment", plan, "--controller", "idapbc", "--trials", "2", "--db", db, "--json",
                        "--quiet")
    rc["experiment"] = code
    exp = json.loads(text)
    out["experiment_runs"] = [r["status"] for r in exp["runs"]]
    rc["runs"] = run("runs", "list", "--db", db)[0]
    rc["sweep"] = run("sweep", "--db", db, "--controller", "idapbc", "--design", "montecarlo", "--samples", "2",
                      "--duration", "0.2", "--uncertainty", "k=0.1", "--quiet")[0]
    code, text, _ = run("identify", str(exp["runs"][0]["id"]), "--db", db, "--fit", "k", "--max-seconds", "0.5",
                        "--json")
    rc["identify"] = code
    out["identify_status"] = json.loads(text)["status"]
    rc["reproduce"] = run("reproduce", "fig4", "--out", tmp + "/figs", "--quiet")[0]
    out["rc"] = rc
    out["times"] = times
    out["loaded"] = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
    print("RESULT " + json.dumps(out))
''')


def test_the_lab_and_the_cli_run_with_fastapi_unimportable(tmp_path):
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path)], capture_output=True, text=True,
                          timeout=900, cwd=ROOT)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, proc.stderr[-3000:]
    out = json.loads(lines[-1][len("RESULT "):])
    assert out["blocker"] == "ok"
    assert out["lab_imports"] == {}
    assert out["loaded"] == []
    assert out["experiment_runs"] == ["completed", "completed"]
    # check answers 1: the default idapbc gains violate the sufficient condition (25) (the command's verdict)
    assert out["rc"] == dict(simulate=0, check=1, experiment=0, runs=0, sweep=0, identify=0, reproduce=0), out
    assert "(25)" in out["check_conditions"]
    assert out["identify_status"] == "identified"
