"""Batch mode: each run of a batch is the run :func:`simulate` gives for the same inputs."""

from __future__ import annotations

import numpy as np
import pytest

from softpneu.batch import BatchResult, parallel_backend, simulate_batch
from softpneu.controllers import Controller
from softpneu.params import preset
from softpneu.simulate import SimResult, SimulationError, simulate

BASE = preset("paper-sim").replace(f0=2.0)


def _solo(params, plant, gains, sp, duration, integrator="ros2"):
    return simulate(params, Controller("idapbc", plant, gains), sp, duration, integrator=integrator)


def _assert_same(batch: BatchResult, i: int, solo: SimResult, atol: float = 1e-9) -> None:
    dec = batch.decimate
    run = batch.result(i)
    assert run.status == solo.status
    assert run.channels == solo.channels
    np.testing.assert_allclose(run.data, solo.data[::dec], rtol=0, atol=atol)
    np.testing.assert_allclose(run.extra, solo.extra[::dec], rtol=0, atol=atol)
    np.testing.assert_allclose(batch.final_state[i], solo.meta["final_state"], rtol=0, atol=atol)


@pytest.fixture(scope="module")
def planar_cases():
    params = [BASE, BASE.replace(k=2.5, D0=0.04), BASE.replace(n=4)]
    gains = [{}, {"kp": 1.0, "ki": 20.0}, {"km": 3.0}]
    sps = np.array([[0.5, 0.0], [0.3, 0.0], [0.6, 0.0]])
    batch = simulate_batch(params, "idapbc", "planar", gains, sps, 1.0, decimate=10)
    return params, gains, sps, batch


def test_parallel_backend_reported():
    backend = parallel_backend()
    assert backend is None or backend in ("omp", "tbb", "workqueue")


def test_planar_runs_equal_simulate(planar_cases):
    params, gains, sps, batch = planar_cases
    assert batch.status == ["completed"] * 3
    assert batch.theta.shape == (3, 100) and batch.u.shape == (3, 100, 2)
    np.testing.assert_allclose(batch.t, np.arange(100) * 0.01)
    for i in range(3):
        _assert_same(batch, i, _solo(params[i], "planar", gains[i], tuple(sps[i]), 1.0))


def test_spatial_runs_equal_simulate():
    gains = [{}, {"kI": 10.0}]
    sps = np.array([[0.5, 0.3], [0.4, -0.2]])
    batch = simulate_batch(BASE, "idapbc", "spatial", gains, sps, 0.5, decimate=5)
    for i in range(2):
        _assert_same(batch, i, _solo(BASE, "spatial", gains[i], tuple(sps[i]), 0.5))
    assert np.all(np.isfinite(batch.gamma))


def test_rk4_substeps_per_run():
    params = [BASE, BASE.replace(D0=0.05)]
    batch = simulate_batch(params, "idapbc", "planar", {}, [[0.5, 0.0], [0.5, 0.0]], 0.1, integrator="rk4")
    for i in range(2):
        solo = _solo(params[i], "planar", {}, (0.5, 0.0), 0.1, integrator="rk4")
        assert batch.substeps[i] == solo.meta["substeps"]
        _assert_same(batch, i, solo)


def test_serial_fallback_is_identical(planar_cases):
    params, gains, sps, batch = planar_cases
    serial = simulate_batch(params, "idapbc", "planar", gains, sps, 1.0, decimate=10, parallel=False)
    assert not serial.parallel and serial.threads == 1
    np.testing.assert_array_equal(serial.data, batch.data)


def test_different_gains_give_different_runs():
    gains = [{"kp": 0.5}, {"kp": 2.0}, {"km": 1.0}]
    batch = simulate_batch(BASE, "idapbc", "planar", gains, [[0.5, 0.0]] * 3, 1.0)
    th = batch.theta
    assert np.max(np.abs(th[0] - th[1])) > 1e-3
    assert np.max(np.abs(th[0] - th[2])) > 1e-3
    assert batch.gains[1]["kp"] == 2.0 and batch.gains[1]["km"] == 2.5


def test_diverging_run_fails_alone():
    # alpha' dt = 10: the discrete outflow observer (22) is unstable and the state blows up
    gains = [{}, {"alpha_p": 1e4}, {"kp": 1.0}]
    batch = simulate_batch(BASE, "idapbc", "planar", gains, [[0.5, 0.0]] * 3, 0.5)
    assert batch.status == ["completed", "failed", "completed"]
    assert "non-finite" in batch.message[1]
    assert batch.ticks[1] < 500 and batch.nrec[1] < 50
    assert np.all(np.isnan(batch.theta[1, batch.nrec[1]:]))
    assert np.all(np.isfinite(batch.theta[1, : batch.nrec[1]]))
    solo = _solo(BASE, "planar", gains[1], (0.5, 0.0), 0.5)
    assert solo.status == "failed" and len(solo.t) == batch.ticks[1]
    for i in (0, 2):
        _assert_same(batch, i, _solo(BASE, "planar", gains[i], (0.5, 0.0), 0.5))
    summary = batch.summary()
    assert np.isnan(summary["final_error"][1]) and np.all(np.isfinite(summary["final_error"][[0, 2]]))
    assert batch.ok.tolist() == [True, False, True]
    assert batch.sim_seconds == pytest.approx(1.0 + batch.ticks[1] / 1000.0)


@pytest.mark.parametrize("kwargs, field", [
    (dict(setpoints=[[0.5, 0.0, 1.0]]), "setpoints"),
    (dict(gains=[{}, {}]), "gains"),
    (dict(decimate=0), "decimate"),
    (dict(duration=-1.0), "duration"),
    (dict(integrator="euler"), "integrator"),
])
def test_bad_settings_name_the_field(kwargs, field):
    args = dict(params_list=BASE, controller="idapbc", plant="planar", gains={}, setpoints=[[0.5, 0.0]] * 3,
                duration=0.1)
    args.update(kwargs)
    with pytest.raises(SimulationError) as err:
        simulate_batch(**args)
    assert err.value.field == field
