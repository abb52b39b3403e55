"""The ``softpneu`` command line contract (driven in-process, and once as a real process)."""

import csv
import json
import subprocess
import sys

import pytest

from softpneu.cli import main
from softpneu.controllers import Controller
from softpneu.params import preset
from softpneu.simulate import BASE_CHANNELS, simulate


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_simulate_json_matches_the_library(capsys):
    code, out, _ = run(capsys, "simulate", "--controller", "idapbc", "--setpoint", "0.4", "--tip-force", "2",
                       "--duration", "3", "--gain", "ki=40", "--json")
    assert code == 0
    got = json.loads(out)
    ref = simulate(preset("paper-sim").replace(f0=2.0), Controller("idapbc", gains={"ki": 40.0}), (0.4, 0.0), 3.0)
    assert got["status"] == "completed" and got["gains"]["ki"] == 40.0
    assert got["metrics"]["theta_iae"] == pytest.approx(ref.metrics()["theta_iae"], rel=1e-12)


def test_simulate_csv_has_the_contract_columns(capsys, tmp_path):
    path = tmp_path / "run.csv"
    code, _, _ = run(capsys, "simulate", "--plant", "spatial", "--controller", "idapbc", "--setpoint", "0.5",
                     "--setpoint-gamma", "0.2", "--duration", "1", "--rate", "500", "--out", str(path))
    assert code == 0
    rows = list(csv.reader(path.read_text().splitlines()))
    assert tuple(rows[0][:9]) == BASE_CHANNELS
    assert rows[0][9:] == list(Controller("idapbc", "spatial").estimate_names)
    assert len(rows) == 1 + 500
    assert float(rows[-1][4]) == 0.2 and float(rows[1][5]) == pytest.approx(1.0)  # gamma_ref, P1 absolute


def test_simulate_text_output_lists_metrics(capsys):
    code, out, _ = run(capsys, "simulate", "--controller", "pid", "--preset", "paper-sim-clipped", "--duration", "2")
    assert code == 0
    assert "pid on the planar plant: completed" in out and "theta_settling_time" in out


@pytest.mark.parametrize("argv,flag,text", [
    (["--controller", "nope"], "--controller", "unknown controller 'nope'"),
    (["--controller", "idapbc", "--gain", "kp=-1"], "--gain", "kp: -1 is outside"),
    (["--controller", "idapbc", "--gain", "kx=1"], "--gain", "gain kx: unknown"),
    (["--controller", "idapbc", "--gain", "kp"], "--gain", "expected NAME=VALUE"),
    (["--controller", "idapbc", "--gain", "kp=abc"], "--gain", "not a number"),
    (["--controller", "idapbc", "--setpoint", "-0.1"], "--setpoint", "outside"),
    (["--controller", "idapbc", "--setpoint", "nan"], "--setpoint", "finite"),
    (["--controller", "idapbc", "--plant", "spatial", "--setpoint-gamma", "1.5"], "--setpoint-gamma", "outside"),
    (["--controller", "pid", "--preset", "prototype", "--setpoint", "0.5"], "--setpoint", "above the supply"),
    (["--controller", "idapbc", "--set", "k=0"], "--set", "k: must be positive"),
    (["--controller", "idapbc", "--set", "nope=1"], "--set", "nope: unknown parameter"),
    (["--controller", "idapbc", "--preset", "nope"], "--preset", "unknown preset"),
    (["--controller", "idapbc", "--duration", "-1"], "--duration", "must be positive"),
    (["--controller", "backstepping", "--plant", "spatial"], "--controller", "planar plant only"),
    (["--controller", "idapbc", "--out", "run.txt", "--duration", "0.1"], "--out", ".csv or .json"),
])
def test_bad_input_exits_2_with_one_line_naming_the_flag(capsys, argv, flag, text):
    code, out, err = run(capsys, "simulate", *argv)
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"softpneu simulate: error: {flag}:")
    assert text in lines[0]


def test_argparse_errors_are_one_line_with_code_2(capsys):
    with pytest.raises(SystemExit) as e:
        main(["simulate", "--controller", "idapbc", "--duration", "soon"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--duration" in err[0]


def test_reproduce_writes_figures_and_a_metrics_table(capsys, tmp_path):
    code, out, _ = run(capsys, "reproduce", "fig4", "--out", str(tmp_path), "--quiet")
    assert code == 0
    png = tmp_path / "fig4.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    rows = list(csv.DictReader((tmp_path / "metrics.csv").read_text().splitlines()))
    assert {r["controller"] for r in rows} == {"idapbc", "pid"}
    assert "| fig4 |" in (tmp_path / "metrics.md").read_text()
    code, _, err = run(capsys, "reproduce", "fig10", "--out", str(tmp_path))
    assert code == 2 and "unknown figure 'fig10'" in err


def test_console_script_runs_as_a_process():
    out = subprocess.run([sys.executable, "-m", "softpneu.cli", "simulate", "--controller", "idapbc",
                          "--duration", "0.5", "--json"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["status"] == "completed"


def test_check_reports_the_paper_conditions_and_exits_by_them(capsys):
    code, out, _ = run(capsys, "check", "--controller", "idapbc", "--no-local", "--json")
    rep = json.loads(out)
    by_eq = {c["equation"]: c for c in rep["conditions"]}
    assert all(by_eq[e]["holds"] for e in ("(32a)", "(32b)", "(32c)"))
    assert not by_eq["(25)"]["holds"]  # the full matrix with the model's c1, c2 fails
    assert code == 1
    # the paper's claim: Theta (31) > 0 for sigma0 <= D0/15, and where it stops
    assert rep["sigma0_limits"]["Theta(31)"] > 0.03 / 15
    code, out, _ = run(capsys, "check", "--controller", "regulator", "--setpoint", "0.2", "--set", "f0=0")
    assert code == 0 and "stable" in out
    code, out, _ = run(capsys, "check", "--controller", "pid", "--preset", "paper-sim-clipped")
    assert code == 1 and "UNSTABLE" in out


@pytest.mark.parametrize("argv,flag", [
    (["--c1", "-1"], "--c1"),
    (["--sigma0", "-0.1"], "--sigma0"),
    (["--setpoint", "-1"], "--setpoint"),
    (["--gain", "alpha=0"], "--gain"),
])
def test_check_bad_input_exits_2(capsys, argv, flag):
    code, out, err = run(capsys, "check", "--controller", "idapbc", "--no-local", *argv)
    assert code == 2 and out == ""
    assert err.strip().startswith(f"softpneu check: error: {flag}:") and len(err.strip().splitlines()) == 1
