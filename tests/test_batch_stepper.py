"""BatchStepper: M runs in one compiled call, each equal to its own Stepper fed the same inputs."""

from __future__ import annotations

import numpy as np
import pytest

from softpneu.batch_stepper import BatchStepper
from softpneu.controllers import Controller
from softpneu.equilibrium import SetpointError
from softpneu.params import preset
from softpneu.simulate import SimulationError, Stepper, simulate

BASE = preset("paper-sim-clipped").replace(f0=2.0)


def _runs(plant):
    if plant == "planar":
        params = [BASE, BASE.replace(k=2.5, D0=0.04), BASE.replace(f0=4.0), BASE]
        ctrls = [Controller("idapbc"), Controller("idapbc", gains={"kp": 1.0}), Controller("idapbc"),
                 Controller("idapbc", gains={"km": 3.0})]
        sps = np.array([[0.5, 0.0], [0.3, 0.0], [0.6, 0.0], [0.4, 0.0]])
    else:
        params = [BASE, BASE.replace(f0=5.0), BASE.replace(D0=0.05)]
        ctrls = [Controller("idapbc", "spatial"), Controller("idapbc", "spatial", {"kI": 10.0}),
                 Controller("idapbc", "spatial")]
        sps = np.array([[0.5, 0.3], [0.4, -0.2], [0.6, 0.1]])
    return params, ctrls, sps


@pytest.mark.parametrize("parallel", [True, False])
@pytest.mark.parametrize("plant", ["planar", "spatial"])
def test_each_run_is_its_own_stepper_fed_the_same_inputs(plant, parallel):
    params, ctrls, sps = _runs(plant)
    M = len(params)
    bs = BatchStepper(params, ctrls, sps, parallel=parallel)
    solo = [Stepper(p, c, tuple(s)) for p, c, s in zip(params, ctrls, sps, strict=True)]
    rng = np.random.default_rng(7)
    for chunk in range(6):
        n = [1, 7, 250, 3, 400, 60][chunk]
        uoff = np.column_stack([rng.uniform(0, 1e-3, M), rng.uniform(0, 1e-3, M)])
        hold = np.arange(M) == chunk % M if chunk in (2, 4) else False
        if chunk == 3:  # new setpoints for some runs between chunks
            bs.set_setpoints([[0.45, 0.1 if plant == "spatial" else 0.0]] * 2, indices=[0, 2])
            for i in (0, 2):
                solo[i].setpoint = tuple(bs.setpoints[i])
        kw = dict(u_offset=uoff) if chunk % 2 else {}
        rows = bs.advance(n, hold=hold, **kw)
        assert rows.shape == (M, n, len(bs.channels))
        for i, st in enumerate(solo):
            h = bool(np.broadcast_to(hold, (M,))[i])
            ref = st.advance(n, hold=h, u_offset=uoff[i] if chunk % 2 else None)
            np.testing.assert_array_equal(rows[i], ref)
            np.testing.assert_array_equal(bs.extra[i], st.extra)
    for i, st in enumerate(solo):
        np.testing.assert_array_equal(bs.state[i], st.state)
        np.testing.assert_array_equal(bs.estimates[i], st.estimates)
        np.testing.assert_array_equal(bs.measurement[i], st.measurement)
    assert list(bs.ticks) == [st.ticks for st in solo] and bs.status == ["running"] * M


def test_a_batch_without_inputs_equals_simulate():
    params, ctrls, sps = _runs("planar")
    bs = BatchStepper(params, ctrls, sps)
    rows = np.concatenate([bs.advance(300), bs.advance(200)], axis=1)
    for i in range(len(params)):
        ref = simulate(params[i], ctrls[i], tuple(sps[i]), 0.5)
        np.testing.assert_array_equal(rows[i], ref.data)


def test_per_tick_references_per_run():
    params, ctrls, sps = _runs("spatial")
    bs = BatchStepper(params, ctrls, sps)
    k = np.arange(200)
    th = np.stack([0.3 + 0.001 * k * (i + 1) for i in range(3)])
    ga = np.stack([0.1 * np.sin(k / 30 + i) for i in range(3)])
    rows = bs.advance(200, theta_ref=th, gamma_ref=ga)
    for i in range(3):
        st = Stepper(params[i], ctrls[i], tuple(sps[i]))
        np.testing.assert_array_equal(rows[i], st.advance(200, theta_ref=th[i], gamma_ref=ga[i]))
    np.testing.assert_array_equal(bs.setpoints, np.column_stack([th[:, -1], ga[:, -1]]))


def test_reset_restarts_one_run_and_leaves_the_others():
    params, ctrls, sps = _runs("planar")
    bs = BatchStepper(params, ctrls, sps)
    first = bs.advance(500)
    bs.reset([1], params=BASE.replace(f0=3.0), setpoints=[0.35, 0.0])
    assert list(bs.ticks) == [500, 0, 500, 500]
    second = bs.advance(500)
    fresh = Stepper(BASE.replace(f0=3.0), ctrls[1], (0.35, 0.0))
    np.testing.assert_array_equal(second[1], fresh.advance(500))
    again = Stepper(params[0], ctrls[0], tuple(sps[0]))
    np.testing.assert_array_equal(np.concatenate([first[0], second[0]]), again.advance(1000))


def test_a_failed_run_stops_alone_until_reset():
    bad = preset("paper-sim").replace(u_min=-1e9, u_max=1e9)
    ctrls = [Controller("pid", gains={"Kp": 1e6, "Kd": 0.0, "Ki": 0.0}), Controller("pid")]
    bs = BatchStepper([bad, BASE], ctrls, [[0.5, 0.0], [0.5, 0.0]], check=False)
    rows = bs.advance(5000)
    ref = simulate(bad, ctrls[0], (0.5, 0.0), 5.0)
    assert bs.status == ["failed", "running"] and bs.message[0] == ref.message
    nd = bs.done[0]
    assert nd == ref.data.shape[0] < 5000 and bs.done[1] == 5000
    np.testing.assert_array_equal(rows[0, :nd], ref.data)
    assert np.all(np.isnan(rows[0, nd:])) and np.all(np.isfinite(rows[1]))
    later = bs.advance(10)
    assert np.all(np.isnan(later[0])) and bs.done[0] == 0 and bs.ticks[1] == 5010
    bs.reset([0], params=BASE)
    assert bs.status == ["running", "running"] and np.all(np.isfinite(bs.advance(10)))


def test_bad_arguments_name_their_field():
    params, ctrls, sps = _runs("planar")
    bs = BatchStepper(params, ctrls, sps)
    for call, field in ((lambda: bs.advance(-2), "n"),
                        (lambda: bs.advance(5, theta_ref=np.zeros((4, 4))), "theta_ref"),
                        (lambda: bs.advance(5, u_offset=np.zeros((3, 2))), "u_offset"),
                        (lambda: bs.advance(5, hold=[True, False]), "hold"),
                        (lambda: bs.set_setpoints([[0.5, 0.0]] * 3), "setpoints"),
                        (lambda: bs.reset([9]), "indices"),
                        (lambda: bs.set_params(BASE.replace(n=5), [0]), "n"),
                        (lambda: BatchStepper([BASE, BASE.replace(n=4)], ctrls[0], sps[:2]), "n"),
                        (lambda: BatchStepper(BASE, [Controller("idapbc"), Controller("pid")], sps[:2]), "controller")):
        with pytest.raises(SimulationError) as err:
            call()
        assert err.value.field == field
    with pytest.raises(SetpointError):
        bs.set_setpoints([-0.1, 0.0], indices=[2])
    np.testing.assert_array_equal(bs.setpoints, sps)
    assert list(bs.ticks) == [0, 0, 0, 0]
