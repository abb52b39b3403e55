"""softpneu.linear: the check's linearised loop handed to python-control (poles, DC gain, margins, step_info)."""

from __future__ import annotations

import json
import math

import control  # the `control` extra (part of the test install)
import numpy as np
import pytest

from softpneu.cli import main
from softpneu.controllers import Controller
from softpneu.errors import InputError
from softpneu.linear import INPUTS, OUTPUTS, linear_loop, linearize, loop_at_command, margins
from softpneu.metrics import axis_metrics
from softpneu.params import preset
from softpneu.simulate import simulate
from softpneu.stability import check


@pytest.fixture(scope="module")
def law16():
    return linearize("idapbc", "planar", 0.5)


def test_labels_period_and_states(law16):
    assert law16.input_labels == list(INPUTS) == ["theta_ref", "gamma_ref", "f0"]
    assert law16.output_labels == list(OUTPUTS) == ["theta", "gamma", "P1", "P2", "u1", "u2"]
    assert law16.dt == pytest.approx(1e-3)
    assert law16.nstates == len(check("idapbc").local.labels)


@pytest.mark.parametrize("name, plant, setpoint", [("idapbc", "planar", 0.5), ("backstepping", "planar", 0.4),
                                                   ("idapbc", "spatial", (0.5, 0.2))])
def test_poles_are_the_checks_eigenvalues(name, plant, setpoint):
    sys = linearize(name, plant, setpoint)
    sp = (setpoint, 0.0) if np.isscalar(setpoint) else setpoint
    ev = check(name, plant, setpoint=sp).local.eigenvalues
    np.testing.assert_allclose(np.sort_complex(sys.poles()), np.sort_complex(ev), rtol=0, atol=1e-9)
    assert np.max(np.abs(sys.poles())) < 1.0


def test_dc_gain_of_law16_is_one_and_the_tip_force_is_rejected(law16):
    dc = control.dcgain(law16)
    assert dc[OUTPUTS.index("theta"), INPUTS.index("theta_ref")] == pytest.approx(1.0, abs=1e-6)
    # the observer (17) estimates the constant tip force: no steady-state deflection from it
    assert abs(dc[OUTPUTS.index("theta"), INPUTS.index("f0")]) < 1e-5
    # the planar plant has no gamma and no second chamber: those outputs see nothing
    for out in ("gamma", "P2", "u2"):
        assert np.all(dc[OUTPUTS.index(out)] == 0.0)


def test_the_linear_model_predicts_a_small_step_of_the_nonlinear_loop():
    """A 5 mrad setpoint step from the settled loop, against the compiled nonlinear simulation."""
    lin = linear_loop("idapbc", "planar", 0.5)
    sys = linearize("idapbc", "planar", 0.5)
    t0, dur, step = 40.0, 8.0, 0.005
    res = simulate(preset("paper-sim"), Controller("idapbc"), duration=t0 + dur,
                   schedule=[(0.0, 0.5, 0.0), (t0, 0.5 + step, 0.0)])
    k0 = int(round(t0 * 1000))
    assert abs(res["theta"][k0 - 1] - lin.y0[0]) < 1e-6  # settled at the linearisation point
    T = np.arange(int(round(dur * 1000))) * 1e-3
    resp = control.forced_response(sys[[0, 2, 4], 0], T, np.full(T.size, step))
    for row, name in enumerate(("theta", "P1", "u1")):
        got = res[name][k0:] - lin.y0[OUTPUTS.index(name)]
        want = resp.outputs[row]
        scale = np.max(np.abs(want))
        assert scale > 0
        assert np.max(np.abs(got - want)) < 0.02 * scale, name  # second order in the 1 % step


def test_step_metrics_agree_with_control_step_info(law16):
    s = law16[0, 0]
    T = np.arange(0, 40.0, law16.dt)
    resp = control.step_response(s, T)
    y = np.asarray(resp.outputs).ravel()
    yfinal = float(control.dcgain(s))
    info = control.step_info(y, T, yfinal=yfinal, SettlingTimeThreshold=0.02, RiseTimeLimits=(0.1, 0.9))
    ours = axis_metrics(T, y, ref=yfinal, x0=0.0, band=0.02)
    assert math.isfinite(ours["settling_time"]) and ours["settling_time"] > 1.0
    assert ours["settling_time"] == pytest.approx(info["SettlingTime"], abs=1.5 * law16.dt)
    assert ours["rise_time"] == pytest.approx(info["RiseTime"], abs=1e-12)
    assert ours["overshoot"] == pytest.approx(info["Overshoot"], abs=1e-9)


def test_the_broken_loop_closes_to_the_same_poles(law16):
    L = loop_at_command("idapbc", "planar", 0.5)
    assert L.input_labels == ["v_u1"] and L.output_labels == ["L_u1"]
    closed = control.feedback(L, 1)  # negative feedback: L is minus the law's answer to the valve command
    np.testing.assert_allclose(np.sort_complex(closed.poles()), np.sort_complex(law16.poles()), atol=1e-6)


def test_margins_at_the_command_are_those_of_the_frequency_response():
    m = margins("idapbc", "planar", 0.5)["u1"]
    assert 0.0 < m["phase_margin_deg"] < 180.0
    L = loop_at_command("idapbc", "planar", 0.5)
    z = np.exp(1j * 2 * np.pi * m["gain_crossover_hz"] * 1e-3)
    Lz = complex(L(z))
    assert abs(Lz) == pytest.approx(1.0, abs=2e-3)  # the gain crossover
    assert 180.0 + math.degrees(np.angle(Lz)) == pytest.approx(m["phase_margin_deg"], abs=0.2)


def test_check_bode_and_margins_from_the_command_line(capsys, tmp_path):
    png = tmp_path / "bode.png"
    verdict = 0 if check("idapbc").holds else 1  # the exit code is the paper's conditions' verdict
    code = main(["check", "--controller", "idapbc", "--margins", "--bode", str(png), "--json"])
    out, _ = capsys.readouterr()
    assert code == verdict
    got = json.loads(out)
    assert got["bode"] == str(png) and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert got["margins"]["u1"]["phase_margin_deg"] == pytest.approx(margins()["u1"]["phase_margin_deg"], rel=1e-9)
    code = main(["check", "--controller", "idapbc", "--margins"])
    out, _ = capsys.readouterr()
    assert code == verdict and "margins at u1" in out and "phase margin" in out


def test_bad_input_names_its_field(capsys, tmp_path):
    assert main(["check", "--controller", "idapbc", "--bode", str(tmp_path / "bode.svg")]) == 2
    assert "--bode" in capsys.readouterr().err
    with pytest.raises(InputError) as e:
        linearize(setpoint=float("nan"))
    assert e.value.field == "setpoint"
    with pytest.raises(InputError) as e:
        loop_at_command(channel="u2")
    assert e.value.field == "channel"
