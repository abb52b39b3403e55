"""Stepper: the compiled closed loop advanced in chunks equals one simulate; the openloop law."""

from __future__ import annotations

import numpy as np
import pytest

from softpneu import _layout as L
from softpneu.controllers import CONTROLLERS, Controller
from softpneu.equilibrium import SetpointError
from softpneu.params import preset
from softpneu.simulate import SimulationError, Stepper, simulate

TICKS = 600


def _case(name, plant, sim_params):
    p = sim_params if name != "regulator" else sim_params.replace(f0=0.0)
    sp = (0.2 if name == "regulator" else 0.5, 0.3 if plant == "spatial" else 0.0)
    gains = {"u1": 0.004, "u2": 0.002} if name == "openloop" and plant == "spatial" else (
        {"u1": 0.004} if name == "openloop" else {})
    return p, Controller(name, plant, gains), sp


def _chunks(total, size):
    done = 0
    while done < total:
        yield min(size, total - done)
        done += size


@pytest.mark.parametrize("name,plant", sorted(CONTROLLERS))
def test_any_chunking_gives_the_rows_of_one_simulate(name, plant, sim_params):
    p, ctrl, sp = _case(name, plant, sim_params)
    ref = simulate(p, ctrl, sp, TICKS / 1000.0, plant=plant)
    assert ref.status == "completed"
    for size in (1, 7, 1000, TICKS):
        st = Stepper(p, ctrl, sp, plant=plant)
        sizes = list(_chunks(TICKS, size))
        data = np.concatenate([st.advance(n) for n in sizes])
        np.testing.assert_array_equal(data, ref.data)
        np.testing.assert_array_equal(st.extra, ref.extra[TICKS - sizes[-1]:])  # the last chunk's
        np.testing.assert_array_equal(st.state, ref.meta["final_state"])
        assert st.channels == ref.channels and st.ticks == TICKS and st.t == pytest.approx(TICKS / 1000.0)


def test_rk4_stepper_equals_simulate(sim_params):
    ctrl = Controller("idapbc", "spatial")
    ref = simulate(sim_params, ctrl, (0.5, 0.3), 0.05, integrator="rk4")
    st = Stepper(sim_params, ctrl, (0.5, 0.3), integrator="rk4")
    assert st.substeps == ref.meta["substeps"] > 1
    np.testing.assert_array_equal(np.concatenate([st.advance(13) for _ in range(3)] + [st.advance(11)]), ref.data)


def test_setpoint_change_between_chunks_equals_a_schedule(sim_params):
    ctrl = Controller("idapbc")
    ref = simulate(sim_params, ctrl, duration=0.8, schedule=[(0.0, 0.5, 0.0), (0.3, 0.3, 0.0)])
    st = Stepper(sim_params, ctrl, (0.5, 0.0))
    a = st.advance(300)
    st.setpoint = (0.3, 0.0)
    b = st.advance(500)
    np.testing.assert_array_equal(np.concatenate([a, b]), ref.data)
    assert st.setpoint == (0.3, 0.0)


def test_per_tick_references_equal_a_schedule_of_every_tick(sim_params):
    ctrl = Controller("idapbc", "spatial")
    k = np.arange(400)
    th = 0.3 + 0.2 * k / 400
    ga = 0.1 * np.sin(2 * np.pi * k / 400)
    ref = simulate(sim_params, ctrl, duration=0.4, schedule=[(i / 1000, th[i], ga[i]) for i in k], check=False)
    st = Stepper(sim_params, ctrl, (0.3, 0.0))
    rows = np.concatenate([st.advance(150, theta_ref=th[:150], gamma_ref=ga[:150]),
                           st.advance(250, theta_ref=th[150:], gamma_ref=ga[150:])])
    np.testing.assert_array_equal(rows, ref.data)
    np.testing.assert_array_equal(rows[:, 3], th)


def test_measurement_is_what_the_next_tick_measures(sim_params):
    st = Stepper(sim_params, Controller("idapbc"), (0.5, 0.0))
    st.advance(250)
    y = st.measurement
    row = st.advance(1)[0]
    assert y[L.Y_T] == row[0] == pytest.approx(0.25)
    assert (y[L.Y_THETA], y[L.Y_GAMMA], y[L.Y_P1], y[L.Y_P2]) == (row[1], row[2], row[5], row[6])
    np.testing.assert_array_equal(st.estimates, row[9:])


def test_hold_freezes_the_law_closes_the_valves_and_the_chambers_vent(sim_params):
    st = Stepper(sim_params, Controller("idapbc"), (0.5, 0.0))
    before = st.advance(8000)
    est = st.estimates
    held = st.advance(1000, hold=True)
    np.testing.assert_array_equal(held[:, 7:9], 0.0)  # u1, u2
    np.testing.assert_array_equal(held[:, 9:], np.tile(est, (1000, 1)))  # estimates frozen
    np.testing.assert_array_equal(st.estimates, est)
    assert held[-1, 5] < before[-1, 5] - 1.0  # P1 fell: the exhaust vents the chamber
    assert held[-1, 1] < before[-1, 1] - 0.04  # and the manipulator unbends
    after = st.advance(8000)
    assert abs(after[-1, 1] - 0.5) < 0.005  # the law picks up from its frozen state


def test_u_offset_is_added_to_the_command(sim_params):
    p = preset("paper-sim")
    base = Stepper(p, Controller("openloop", gains={"u1": 0.003}), (0.5, 0.0))
    moved = Stepper(p, Controller("openloop", gains={"u1": 0.001}), (0.5, 0.0))
    a = base.advance(200)
    b = moved.advance(200, u_offset=(0.002, 0.0))
    np.testing.assert_allclose(b[:, 7], a[:, 7], rtol=1e-15)
    np.testing.assert_allclose(b[:, 1], a[:, 1], rtol=1e-12, atol=1e-15)
    law = Stepper(sim_params, Controller("idapbc"), (0.5, 0.0))
    plain = Stepper(sim_params, Controller("idapbc"), (0.5, 0.0))
    r0, r1 = plain.advance(100), law.advance(100, u_offset=[1e-3, 0.0])
    assert np.all(r1[:, 7] > r0[:, 7])  # same first command plus the offset, then the loop reacts
    assert r1[0, 7] == pytest.approx(r0[0, 7] + 1e-3)


def test_set_params_switches_a_disturbance_between_chunks(sim_params):
    st = Stepper(sim_params, Controller("idapbc"), (0.5, 0.0))
    still = Stepper(sim_params, Controller("idapbc"), (0.5, 0.0))
    np.testing.assert_array_equal(st.advance(2000), still.advance(2000))
    st.set_params(sim_params.replace(f0=6.0))
    pushed, calm = st.advance(300), still.advance(300)
    assert pushed[-1, 1] < calm[-1, 1] - 1e-3  # the tip force pushes theta down
    assert st.params.f0 == 6.0
    with pytest.raises(ValueError, match="n: the plant's structure"):
        st.set_params(sim_params.replace(n=4))


def test_a_failed_stepper_says_so_and_stops(sim_params):
    p = preset("paper-sim").replace(u_min=-1e9, u_max=1e9)
    ctrl = Controller("pid", gains={"Kp": 1e6, "Kd": 0.0, "Ki": 0.0})
    ref = simulate(p, ctrl, (0.5, 0.0), 5.0)
    st = Stepper(p, ctrl, (0.5, 0.0))
    rows = np.concatenate([st.advance(100) for _ in range(50) if st.status == "running"])
    assert st.status == "failed" and st.message == ref.message
    np.testing.assert_array_equal(rows, ref.data)
    with pytest.raises(RuntimeError, match="failed"):
        st.advance(1)


def test_bad_arguments_name_their_field(sim_params):
    st = Stepper(sim_params, Controller("idapbc"), (0.5, 0.0))
    for call, field in ((lambda: st.advance(-1), "n"), (lambda: st.advance(2.5), "n"),
                        (lambda: st.advance(3, theta_ref=np.zeros(2)), "theta_ref"),
                        (lambda: st.advance(2, gamma_ref=[0.0, np.nan]), "gamma_ref"),
                        (lambda: st.advance(2, u_offset=(np.inf, 0.0)), "u_offset"),
                        (lambda: setattr(st, "setpoint", (0.5,)), "setpoint"),
                        (lambda: Stepper(sim_params, Controller("idapbc"), (0.5, 0.0), rate=0), "rate"),
                        (lambda: Stepper(sim_params, Controller("idapbc"), (0.5, 0.0), substeps=0), "substeps")):
        with pytest.raises(SimulationError) as err:
            call()
        assert err.value.field == field
    with pytest.raises(SetpointError, match="theta"):
        st.setpoint = (-0.2, 0.0)
    assert st.ticks == 0 and st.setpoint == (0.5, 0.0)


# --- the openloop law ------------------------------------------------------------------------


def test_openloop_fully_open_servo_valve_settles_the_pressure():
    p = preset("prototype")
    r = simulate(p, Controller("openloop", gains={"u1": 1.0}), (0.3, 0.0), 15.0)
    assert r.status == "completed" and r.params.actuator == "servo"
    act = r["act1"]
    # the servo slews to fully open, stopping within its dead band of the end
    assert 1.0 - p.servo_deadband <= act[-1] <= 1.0 and act[0] < 0.5
    P1 = r["P1"]
    tail = P1[-2000:]
    assert p.Patm + 0.1 < tail[-1] < p.P0  # the valve's inflow balances the orifice exhaust
    assert np.ptp(tail) < 1e-6 * tail[-1]  # settled to a constant
    half = simulate(p, Controller("openloop", gains={"u1": 0.3}), (0.3, 0.0), 15.0)
    assert p.Patm < half["P1"][-1] < tail[-1]  # a smaller opening, a lower pressure


def test_openloop_flow_is_the_gain_clipped_to_the_valve():
    p = preset("paper-sim-clipped")  # u_max = 0.01
    r = simulate(p, Controller("openloop", gains={"u1": 0.004}), (0.5, 0.0), 0.5)
    np.testing.assert_array_equal(r["act1"], 0.004)
    np.testing.assert_array_equal(r["u1"], 0.004)
    big = simulate(p, Controller("openloop", gains={"u1": 0.05}), (0.5, 0.0), 0.5)
    np.testing.assert_array_equal(big["act1"], 0.01)
    sp = simulate(p, Controller("openloop", "spatial", {"u1": 0.004, "u2": 0.02}), (0.5, 0.3), 0.2)
    np.testing.assert_array_equal(sp["act1"], 0.004)
    np.testing.assert_array_equal(sp["act2"], 0.01)
    assert np.all(np.diff(sp["P2"][1:]) > 0)  # more inflow than outflow: chamber 2 fills


def test_openloop_ignores_the_setpoint_and_the_check_does_not_refuse_it():
    p = preset("paper-sim")
    a = simulate(p, Controller("openloop", gains={"u1": 0.002}), (0.5, 0.0), 0.3)
    b = simulate(p, Controller("openloop", gains={"u1": 0.002}), (3.0, 0.0), 0.3)  # far beyond reach
    np.testing.assert_array_equal(a.data[:, [1, 5, 7]], b.data[:, [1, 5, 7]])
    st = Stepper(p, Controller("openloop"), (0.5, 0.0))
    st.setpoint = (-1.0, 0.0)  # not checked either
    assert Controller("openloop").spec.as_dict()["uses_setpoint"] is False


def test_openloop_pressure_on_the_regulator():
    p = preset("paper-sim").replace(actuator="regulator")
    r = simulate(p, Controller("openloop", gains={"u1": 1.8}), (0.5, 0.0), 3.0)
    np.testing.assert_array_equal(r["act1"], 1.8)
    assert r["P1"][-1] == pytest.approx(1.8, rel=1e-6)
    low = simulate(p, Controller("openloop", gains={"u1": 0.0}), (0.5, 0.0), 0.1)
    np.testing.assert_array_equal(low["act1"], p.Patm)  # clipped to [Patm, P0]
