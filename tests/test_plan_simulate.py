"""Plans run: ``simulate(..., plan=...)`` and ``softpneu simulate --plan`` on the chunked Stepper."""

from __future__ import annotations

import json

import numpy as np
import pytest

from softpneu.cli import main
from softpneu.controllers import Controller
from softpneu.params import preset
from softpneu.plan import PlanError, compile_plan, parse_plan
from softpneu.simulate import SimulationError, Stepper, prepare, simulate

TWO_STEP = {"duration": 35, "steps": [
    {"at": 0, "setpoint": {"theta": 0.3}},
    {"at": 12, "setpoint": {"theta": 0.5}},
    {"at": 20, "disturbances": {"f0": 2.0}}]}
SIM = preset("paper-sim")


def _write(tmp_path, plan, name="plan.json"):
    path = tmp_path / name
    path.write_text(json.dumps(plan))
    return str(path)


def test_two_step_plan_with_a_tip_force_on_the_command_line(tmp_path, capsys):
    out = tmp_path / "run.csv"
    code = main(["simulate", "--controller", "idapbc", "--plan", _write(tmp_path, TWO_STEP), "--out", str(out),
                 "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["status"] == "completed" and summary["duration"] == 35
    assert summary["plan"] == parse_plan(TWO_STEP).as_dict()
    data = np.genfromtxt(out, delimiter=",", names=True)
    t, theta, p1 = data["t"], data["theta"], data["P1"]
    assert t.size == 35_000
    before12 = np.searchsorted(t, 12.0) - 1
    assert t[before12] < 12.0 and abs(theta[before12] - 0.3) < 2e-3
    assert abs(theta[-1] - 0.5) < 5e-3
    assert np.all(data["theta_ref"][t < 12] == 0.3) and np.all(data["theta_ref"][t >= 12] == 0.5)
    # the 2 N tip force from 20 s: the loop needs more pressure to hold 0.5 rad
    at20 = np.searchsorted(t, 20.0)
    assert p1[-1] - p1[at20 - 1] > 0.5
    assert np.max(np.abs(theta[at20:] - 0.5)) > 0.02  # it bent the manipulator back first
    steps = summary["steps"]
    assert [(s["step"], s["kind"]) for s in steps] == [(0, "setpoint"), (1, "setpoint"), (2, "disturbances")]
    assert steps[2]["theta_peak_deviation"] > 0.02 and 0 < steps[2]["theta_recovery_time"] < 15


def test_a_plan_of_one_setpoint_is_simulate_bit_for_bit():
    ctrl = Controller("idapbc", "planar")
    plan = parse_plan({"duration": 3, "steps": [{"at": 0, "setpoint": {"theta": 0.4}}]})
    a = simulate(SIM, ctrl, plan=plan)
    b = simulate(SIM, ctrl, (0.4, 0.0), 3.0)
    assert a.channels == b.channels and a.status == b.status == "completed"
    np.testing.assert_array_equal(a.data, b.data)
    np.testing.assert_array_equal(a.extra, b.extra)
    # setpoint steps are a schedule
    plan = parse_plan({"duration": 3, "steps": [{"at": 0, "setpoint": {"theta": 0.4}},
                                                {"at": 1.5, "setpoint": {"theta": 0.2}}]})
    c = simulate(SIM, ctrl, plan=plan)
    d = simulate(SIM, ctrl, schedule=[(0.0, 0.4, 0.0), (1.5, 0.2, 0.0)], duration=3.0)
    np.testing.assert_array_equal(c.data, d.data)
    assert c.meta["plan"] == plan


def test_plan_samples_are_reproducible_in_any_chunking():
    # the server steps the same Stepper in its own chunks: the switches must fall at the same ticks
    ctrl = Controller("pid", "planar")
    plan = parse_plan({"duration": 4, "steps": [
        {"at": 0, "setpoint": {"theta": 0.3}},
        {"at": 0.5, "setpoint": {"theta": 0.4}, "ramp": 0.5},
        {"at": 1.5, "sine": {"axis": "theta", "amplitude": 0.05, "frequency": 2.0, "until": 2.5}},
        {"at": 2.0, "disturbances": {"f0": 1.0, "sigma_amp": 0.05}},
        {"at": 3.0, "disturbances": {"tip_mass": 0.0035}}]})
    clipped = preset("paper-sim-clipped")  # the PID's flows need the valve's limit (reading note 10)
    res = simulate(clipped, ctrl, plan=plan)
    assert res.status == "completed"
    again = simulate(clipped, ctrl, plan=plan)
    np.testing.assert_array_equal(res.data, again.data)
    cp = compile_plan(plan, prepare(ctrl, clipped, "planar"), False, 1000.0)
    st = Stepper(cp.switches[0][1], ctrl, (0.3, 0.0), rate=1000.0, check=False)
    rows, k = [], 0
    switch = dict(cp.switches)
    while k < cp.nticks:
        n = min(333, cp.nticks - k, min((s - k for s in switch if s > k), default=cp.nticks))
        if k in switch and k:
            st.set_params(switch[k])
        rows.append(st.advance(n, theta_ref=cp.theta_ref[k:k + n], gamma_ref=cp.gamma_ref[k:k + n]))
        k += n
    np.testing.assert_array_equal(np.concatenate(rows), res.data)
    # the plan's setpoints are the run's, tick for tick
    np.testing.assert_array_equal(res["theta_ref"], cp.theta_ref)
    # and the disturbances took effect: the same plan without them differs after 2 s only
    calm = parse_plan({**plan.as_dict(), "steps": plan.as_dict()["steps"][:3]})
    other = simulate(clipped, ctrl, plan=calm)
    np.testing.assert_array_equal(other.data[:2000], res.data[:2000])
    assert np.max(np.abs(other["theta"][2000:] - res["theta"][2000:])) > 1e-3


def test_a_spatial_plan_with_a_gamma_sine():
    ctrl = Controller("idapbc", "spatial")
    plan = parse_plan({"duration": 2, "steps": [
        {"at": 0, "setpoint": {"theta": 0.4, "gamma": 0.2}},
        {"at": 1, "sine": {"axis": "gamma", "amplitude": 0.05, "frequency": 1.0, "until": 2}}]})
    res = simulate(SIM, ctrl, plan=plan)
    assert res.status == "completed" and res.plant == "spatial"
    assert res["gamma_ref"][1250] == pytest.approx(0.25)
    assert np.all(res["theta_ref"] == 0.4)


def test_bad_plans_in_python_are_errors_naming_the_field():
    ctrl = Controller("idapbc", "planar")
    plan = parse_plan(TWO_STEP)
    with pytest.raises(SimulationError) as exc:
        simulate(SIM, ctrl, (0.3, 0.0), plan=plan)
    assert exc.value.field == "plan"
    with pytest.raises(PlanError) as exc:
        simulate(preset("prototype"), ctrl, plan=plan)  # 0.3 rad needs 4.3 bar of the 4 bar supply
    assert exc.value.loc == ("plan", "steps", 0, "setpoint", "theta")


@pytest.mark.parametrize("extra, flag", [
    (["--setpoint", "0.4"], "--setpoint"),
    (["--duration", "5"], "--duration"),
    (["--setpoint-gamma", "0"], "--setpoint-gamma"),
])
def test_plan_with_setpoint_or_duration_flags_is_a_cli_error(tmp_path, capsys, extra, flag):
    code = main(["simulate", "--controller", "idapbc", "--plan", _write(tmp_path, TWO_STEP), *extra])
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"softpneu simulate: error: {flag}: ") and "--plan" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("plan, args, text", [
    ({**TWO_STEP, "steps": [TWO_STEP["steps"][0], {"at": 12, "setpoint": {"theta": "high"}}]}, [],
     "--plan: steps[1].setpoint.theta: must be a number"),
    (TWO_STEP, ["--preset", "prototype"], "--plan: steps[0].setpoint.theta: 0.3 rad needs"),
    ({**TWO_STEP, "suspenders": [{"channel": "P5", "above": 8}]}, [], "--plan: suspenders[0].channel: unknown"),
    ("{not json", [], "--plan: "),
])
def test_a_bad_plan_file_names_the_step(tmp_path, capsys, plan, args, text):
    if isinstance(plan, str):
        path = tmp_path / "bad.json"
        path.write_text(plan)
    else:
        path = _write(tmp_path, plan)
    code = main(["simulate", "--controller", "idapbc", "--plan", str(path), *args])
    assert code == 2
    err = capsys.readouterr().err
    assert f"softpneu simulate: error: {text}" in err and "Traceback" not in err


def test_without_a_plan_the_defaults_are_unchanged(capsys):
    assert main(["simulate", "--controller", "idapbc", "--duration", "0.5", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["setpoint"] == {"theta": 0.5, "gamma": 0.0} and summary["duration"] == 0.5
    assert "plan" not in summary
