"""Every law on its paper scenario (Section 5.1), and the claims of Figs. 2-5."""

import numpy as np
import pytest

from softpneu.controllers import CONTROLLERS, Controller, ControllerError, GainError
from softpneu.plant import Plant
from softpneu.scenarios import run_case, scenario
from softpneu.simulate import ClosedLoop, simulate


def _runs(fig):
    return {(c.panel, c.label): (c, run_case(c)) for c in scenario(fig)}


@pytest.fixture(scope="module")
def fig2():
    return _runs("fig2")


@pytest.fixture(scope="module")
def fig5():
    return _runs("fig5")


@pytest.mark.parametrize("D0", [0.03, 0.01])
def test_law_16_reaches_the_setpoint_smoothly_at_both_dampings(fig2, D0):
    _, r = fig2[("a: law (16)", f"D0={D0}")]
    m = r.metrics()
    assert r.status == "completed"
    assert m["theta_steady_state_error"] < 0.01 * 0.5
    assert m["theta_overshoot"] < 1.0
    assert m["theta_vibration"] < 1e-3


def test_law_40_vibrates_at_low_damping_but_not_at_high(fig2):
    smooth = fig2[("b: law (40)", "D0=0.03")][1].metrics()
    vib = fig2[("b: law (40)", "D0=0.01")][1].metrics()
    law16 = fig2[("a: law (16)", "D0=0.01")][1].metrics()
    assert smooth["theta_steady_state_error"] < 0.005 and smooth["theta_vibration"] < 1e-3
    assert vib["theta_vibration"] > 100 * smooth["theta_vibration"]
    assert vib["theta_vibration"] > 100 * law16["theta_vibration"]


@pytest.mark.parametrize("D0", [0.03, 0.01])
def test_clipped_pid_reaches_the_setpoint_and_unclipped_diverges(fig2, D0):
    clipped = fig2[("c: PID (44)", f"D0={D0}")][1].metrics()
    assert clipped["theta_steady_state_error"] < 0.01
    assert clipped["u_peak"] > 5 * fig2[("a: law (16)", f"D0={D0}")][1].metrics()["u_peak"]
    unclipped = fig2[("c: PID (44)", f"D0={D0} unclipped")][1].metrics()
    assert unclipped["theta_steady_state_error"] > 1.0  # ~10^4 times the flow of (16): far off


def test_larger_kp_km_ki_give_faster_transients():
    runs = {c.label: run_case(c).metrics()["theta_rise_time"] for c in scenario("fig3")}
    base = runs["kp=0.5 km=2.5"]
    assert runs["kp=1.0"] < base
    assert runs["km=5"] < base
    assert runs["ki=40"] < runs["ki=20"] < runs["ki=10"]


@pytest.mark.parametrize("f0", [2, 10])
@pytest.mark.parametrize("panel", ["a: law (63)", "b: SMC", "c: PID (44)"])
def test_spatial_laws_reach_theta_and_gamma(fig5, f0, panel):
    case, r = fig5[(panel, f"f0={f0}")]
    m = r.metrics()
    assert r.status == "completed"
    assert m["theta_steady_state_error"] < 0.015
    assert m["gamma_steady_state_error"] < 0.01


def test_law_63_commands_smoother_than_pid_and_smc(fig5):
    law = fig5[("a: law (63)", "f0=10")][1].metrics()
    for other in ("b: SMC", "c: PID (44)"):
        m = fig5[(other, "f0=10")][1].metrics()
        assert m["u_variation"] > 5 * law["u_variation"]
        assert m["theta_vibration"] > 10 * law["theta_vibration"]


@pytest.mark.parametrize("name,plant", sorted(CONTROLLERS))
def test_stepped_loop_matches_the_compiled_loop(name, plant, sim_params):
    p = sim_params if name != "regulator" else sim_params.replace(f0=0.0)
    sp = (0.2 if name == "regulator" else 0.5, 0.3 if plant == "spatial" else 0.0)
    res = simulate(p, Controller(name, plant), sp, 0.5, plant=plant)
    run_p = res.params  # the regulator switches the actuator
    io = Plant(run_p, plant == "spatial")
    loop = ClosedLoop(Controller(name, plant), io, io.par, sp)
    rows = np.array([loop.tick() for _ in range(500)])
    np.testing.assert_allclose(rows, res.data, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("n", [1, 2, 5, 10])
def test_idapbc_stays_stable_from_one_to_ten_links(n, sim_params):
    r = simulate(sim_params.replace(n=n), Controller("idapbc"), (0.4, 0.0), 20.0)
    assert r.status == "completed"
    assert abs(r["theta"][-1] - 0.4) < 0.02


def test_regulator_law_commands_a_pressure_and_reaches_the_setpoint():
    from softpneu.params import preset

    r = simulate(preset("prototype"), Controller("regulator"), (0.15, 0.0), 10.0)
    assert r.params.actuator == "regulator"
    assert abs(r["theta"][-1] - 0.15) < 0.005
    assert r["u1"].max() <= r.params.P0


def test_gain_validation_names_the_gain():
    with pytest.raises(GainError, match="gain kp: -1 is outside"):
        Controller("idapbc", gains={"kp": -1})
    with pytest.raises(GainError, match="gain Kq: unknown"):
        Controller("pid", gains={"Kq": 1})
    with pytest.raises(GainError, match="must be finite"):
        Controller("idapbc", gains={"alpha": float("nan")})
    with pytest.raises(ControllerError, match="planar plant only"):
        Controller("backstepping", "spatial")


def test_a_run_that_blows_up_ends_failed_with_its_samples():
    from softpneu.params import preset

    p = preset("paper-sim").replace(u_min=-1e9, u_max=1e9)
    r = simulate(p, Controller("pid", gains={"Kp": 1e6, "Kd": 0.0, "Ki": 0.0}), (0.5, 0.0), 5.0)
    assert r.status == "failed"
    assert "non-finite" in r.message
    assert 0 < r.data.shape[0] < 5000
    assert np.all(np.isfinite(r.data[:-1, 1]))
