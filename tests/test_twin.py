"""The twin of the paper's rig (preset ``prototype``, docs/experiments.md): Section 5.2's numbers and
the outcomes the open choices were set to give."""

from __future__ import annotations

import csv
import dataclasses

import numpy as np
import pytest

from softpneu import layout as L
from softpneu.cli import main
from softpneu.controllers import Controller
from softpneu.metrics import step_metrics
from softpneu.params import ParamError, Params, preset
from softpneu.pneumatics import servo_move
from softpneu.scenarios import EXP_BAND, run_case, scenario
from softpneu.simulate import simulate

TWIN = preset("prototype")


def test_the_twin_is_built_from_section_5_2():
    p = TWIN
    assert (p.m_T, p.l_T, p.k, p.D0, p.D1, p.P0) == (1.5, 0.03, 1.0, 0.03, 0.015, 4.0)
    assert p.V0 == pytest.approx(10 * p.A * p.l_T)  # "the remaining parameters are the same as in the simulations"
    assert p.actuator == "servo" and p.exhaust == "orifice"
    assert p.servo_slew == pytest.approx(1 / 0.7)  # 180 deg in about 0.7 s with the valve attached
    assert p.u_max == pytest.approx(p.valve_C0 * p.P0 * p.rho0)  # Q = C P0 rho0 at full opening
    # the open choice that decides law (16): the chamber's exhaust time constant V0 / (R_s T C_exh)
    assert p.V0 / (p.RsT * p.exhaust_C) == pytest.approx(2.0, rel=0.02)


def test_openloop_full_servo_holds_the_chamber_between_2_5_and_3_bar(tmp_path):
    out = tmp_path / "F.csv"
    assert main(["simulate", "--preset", "prototype", "--controller", "openloop", "--gain", "u1=1",
                 "--setpoint", "0.1", "--duration", "20", "--out", str(out)]) == 0
    rows = list(csv.DictReader(out.read_text().splitlines()))
    P1 = np.array([float(r["P1"]) for r in rows])
    assert 2.5 < P1[-1] < 3.0  # the paper's exhaust: below 3 bar absolute at 180 deg
    assert abs(P1[-1] - P1[-1000]) < 0.01  # and there to stay (the last second)
    theta = np.array([float(r["theta"]) for r in rows])
    assert abs(theta[-1] - 0.1) > 0.05  # the setpoint plays no part in openloop


def test_fig9_settling_times_are_the_papers_within_25_percent():
    runs = {c.controller: step_metrics(run_case(c), band=c.band) for c in scenario("fig9")}
    assert 4.9 <= runs["idapbc"]["theta_settling_time"] <= 8.1  # 6.5 s on the rig
    assert runs["idapbc"]["theta_overshoot"] < 2.0  # "without overshoot"
    assert 3.75 <= runs["regulator"]["theta_settling_time"] <= 6.25  # 5 s
    assert runs["regulator"]["theta_overshoot"] < 2.0
    assert runs["regulator"]["theta_settling_time"] < runs["idapbc"]["theta_settling_time"]


def test_the_exhaust_time_constant_decides_law_16_and_the_regulator_lag_the_regulator_law():
    c16, creg = scenario("fig9")

    def settle(case, **change):
        changed = dataclasses.replace(case, params=case.params.replace(**change))
        return step_metrics(run_case(changed), band=EXP_BAND)["theta_settling_time"]

    base16, basereg = settle(c16), settle(creg)
    fast_exhaust = dict(valve_C0=TWIN.valve_C0 * 8, exhaust_C=TWIN.exhaust_C * 8, u_max=TWIN.u_max * 8)
    assert settle(c16, **fast_exhaust) > base16 + 2.0  # a 0.25 s exhaust: the outflow observer lags
    assert settle(c16, regulator_tau=0.01) == pytest.approx(base16)  # not a choice of the needle valve
    assert settle(creg, regulator_tau=0.01) < 0.3 * basereg  # the paper's 10 ms alone: 0.6 s, not 5 s


def test_the_tip_mass_slows_every_planar_law_and_law_16_least():
    runs = {(c.controller, c.label): step_metrics(run_case(c), band=c.band)["theta_settling_time"]
            for c in scenario("fig6")}
    slow = {law: runs[(law, "m0 = 3.5 g")] / runs[(law, "no tip mass")] - 1.0
            for law in ("idapbc", "backstepping", "pid")}
    assert all(v > 0.0 for v in slow.values())
    assert slow["idapbc"] < slow["backstepping"] and slow["idapbc"] < slow["pid"]


def test_two_valves_that_differ_fill_their_chambers_differently():
    g = {"u1": 1.0, "u2": 1.0}
    differ = simulate(TWIN, Controller("openloop", "spatial", g), (0.1, 0.3), 20.0)
    equal = simulate(TWIN.replace(valve2_scale=1.0, servo2_deadband=TWIN.servo_deadband),
                     Controller("openloop", "spatial", g), (0.1, 0.3), 20.0)
    assert differ["P2"][-1] < differ["P1"][-1] - 0.1  # valve 2 passes 20 % less
    assert equal["P2"][-1] == pytest.approx(equal["P1"][-1], abs=1e-6)
    # the planar plant has no valve 2: its runs do not see it
    a = simulate(TWIN, Controller("idapbc"), (0.1, 0.0), 2.0)
    b = simulate(TWIN.replace(valve2_scale=0.5, servo2_deadband=0.2), Controller("idapbc"), (0.1, 0.0), 2.0)
    np.testing.assert_array_equal(a.data, b.data)


@pytest.mark.parametrize("ch,band", [(0, TWIN.servo_deadband), (1, TWIN.servo2_deadband)])
def test_a_moving_servo_stops_a_dead_band_short_at_any_step_size(ch, band):
    par = TWIN.to_array(True)
    ends = []
    for dt in (1e-3, 2e-2):
        s = 0.0
        for _ in range(int(round(2.0 / dt))):
            s = servo_move(s, 0.6, dt, par, ch)
        ends.append(s)
    assert ends[0] == pytest.approx(0.6 - band, abs=1e-12) and ends[1] == pytest.approx(ends[0], abs=1e-12)
    assert servo_move(0.3, 0.3 + 0.9 * band, 0.01, par, ch) == 0.3  # inside the band: no motion
    assert par[L.DEADBAND2] == TWIN.servo2_deadband


@pytest.mark.parametrize("field,value", [("valve2_scale", 0.0), ("valve2_scale", float("nan")),
                                         ("servo2_deadband", -0.1), ("servo2_deadband", 0.6)])
def test_bad_valve_parameters_name_their_field(field, value):
    with pytest.raises(ParamError) as e:
        Params(**{field: value})
    assert e.value.field == field
