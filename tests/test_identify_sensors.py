"""Identification of sim-rig runs with sensor models: the replay matches the rig, intervals cover, misfits say so."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from softpneu.cli import main
from softpneu.identify import fit, replay, sandwich_covariance
from softpneu.params import preset
from softpneu.server.config import ServerConfig
from softpneu.server.identify_run import identify_stored_run, load_run
from softpneu.server.manager import SessionManager
from softpneu.server.rigs import default_rig_kinds
from softpneu.server.spec import build_spec
from softpneu.server.store import Store

TRUTH = dict(valve_C0=1.2e-5, exhaust_C=1.8e-5)
START = dict(valve_C0=1.2e-5 * 1.6, exhaust_C=1.8e-5 * 0.6)  # 60 % above, 40 % below


def openloop_runs(db: str, sensor_sets: list[dict | None], duration: float = 12.0, rate: float = 1000.0,
                  u1: float = 0.6) -> list[int]:
    """Scripted ``openloop`` sessions on ``prototype`` (virtual time), one per sensor model; their run ids."""
    store = Store(db)
    store.start()
    try:
        manager = SessionManager(store)
        kinds = default_rig_kinds(ServerConfig())
        ids = []
        for sensors in sensor_sets:
            body = dict(rig="sim", preset="prototype", controller="openloop", gains={"u1": u1}, duration=duration,
                        rate=rate, realtime=False, setpoint={"theta": 0.0, "gamma": 0.0})
            if sensors:
                body["sensors"] = sensors
            session = manager.start(build_spec(body, kinds))
            assert session.wait(120.0)
            ids.append(int(session.id))
        store.barrier()
    finally:
        store.stop()
    return ids


@pytest.fixture(scope="module")
def three_runs(tmp_path_factory):
    db = str(tmp_path_factory.mktemp("sensors") / "runs.db")
    ids = openloop_runs(db, [None, {"tracker_rate": 40}, {"pressure_noise": 0.002}])
    return db, ids


def test_a_sensor_model_leaves_the_plant_alone(three_runs):
    # the bug: a sim-rig session with any sensor model took the openloop servo position for a flow
    db, (ideal, tracker, _) = three_runs
    a, b = load_run(db, ideal)[1], load_run(db, tracker)[1]
    np.testing.assert_allclose(b["P1"], a["P1"], rtol=1e-12, atol=1e-12)
    # u1 = 0.6 fills the chamber to about 1.9 bar; the bug's fully open valve reached 2.9
    assert 1.7 < b["P1"][-1] < 2.2


@pytest.mark.parametrize("which", [0, 1, 2], ids=["ideal", "tracker-40Hz", "pressure-noise-2mbar"])
def test_the_three_sim_rig_runs_are_identified_within_one_percent(three_runs, which):
    db, ids = three_runs
    rep = identify_stored_run(db, ids[which], list(TRUTH), initial=START, compare=False)
    assert rep["status"] == "identified", rep["message"]
    assert rep["residual_rms"] < 1.5  # down to the noise: the replay is the rig
    for e in rep["estimates"]:
        truth = TRUTH[e["name"]]
        assert e["estimate"] == pytest.approx(truth, rel=0.01)
        lo, hi = e["interval"]
        assert lo <= truth <= hi, (e["name"], lo, truth, hi)
        assert hi - lo < 0.01 * truth  # and the interval is informative
    assert "HAC sandwich" in rep["interval_method"]
    if which == 1:
        assert rep["replay"]["tracker_hold"]  # theta held between the 40 Hz tracker's samples, as on the rig


def test_cli_prints_and_stores_the_interval_and_its_method(three_runs, capsys):
    db, ids = three_runs
    rc = main(["identify", str(ids[2]), "--db", db, "--fit", "valve_C0,exhaust_C"])
    text = capsys.readouterr().out
    assert rc == 0 and "identified" in text
    assert "95 % interval" in text and "interval: 95 % Wald interval" in text and "HAC sandwich" in text
    assert "coverage check" in text
    events = [e for e in Store.open_direct(db).events(ids[2]) if e["kind"] == "identify"]
    assert events, "the identification is kept with the run"
    stored = events[-1]["data"]
    stored = json.loads(stored) if isinstance(stored, str) else stored
    assert stored["status"] == "identified" and "HAC sandwich" in stored["interval_method"]
    assert stored["coverage"]["level"] == 0.95 and "measured" in stored["coverage"]
    for e in stored["estimates"]:
        lo, hi = e["interval"]
        assert lo < e["estimate"] < hi and lo <= TRUTH[e["name"]] <= hi


# -- a misfit is not 'identified' -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def step_data():
    twin = preset("prototype")
    u = np.zeros((600, 2))
    u[:, 0] = np.repeat([0.3, 1.0, 0.6, 0.15], 150)
    clean = replay(twin, "planar", u, 50.0, native=True)
    rng = np.random.default_rng(3)
    meas = dict(theta=clean[:, 0] + rng.normal(0, math.radians(0.2), 600), P1=clean[:, 2] + rng.normal(0, 0.002, 600))
    return twin, u, meas


def test_a_fit_far_above_the_noise_says_it_did_not_fit(step_data):
    twin, u, meas = step_data
    wrong = twin.replace(k=twin.k * 1.5)  # held fixed and off: theta cannot be matched by the valves
    res = fit(wrong, "planar", 50.0, u, meas, list(TRUTH), initial=START, native=True)
    assert res.status == "did_not_fit" and res.params is None
    assert "did not fit" in res.message and "theta" in res.message and "systematic" in res.message
    assert res.meta["channel_weighted_rms"]["theta"] > 3.0
    assert res.coverage["applies"] is False


def test_the_same_data_with_the_right_model_fits(step_data):
    twin, u, meas = step_data
    res = fit(twin, "planar", 50.0, u, meas, list(TRUTH), initial=START, native=True)
    assert res.status == "identified", res.message
    assert res.coverage["applies"] is True
    for n, truth in TRUTH.items():
        lo, hi = res.interval[n]
        assert lo <= truth <= hi


def test_an_unidentifiable_parameter_gets_no_interval(step_data):
    twin, u, meas = step_data
    idle = np.zeros_like(u)  # the valve never opens: nothing depends on its conductance
    flat = {k: v[:1] * 0 + np.random.default_rng(0).normal(0, 1e-3, u.shape[0]) + (1.0 if k == "P1" else 0.0)
            for k, v in meas.items()}
    res = fit(twin, "planar", 50.0, idle, flat, ["valve_C0", "exhaust_C"], native=True)
    assert res.status == "unidentifiable" and res.params is None
    assert res.interval == {"valve_C0": None, "exhaust_C": None}
    assert not any(res.identifiable.values())


# -- the sandwich covers where the white-noise formula does not -----------------------------------------
def test_the_hac_sandwich_covers_with_correlated_residuals():
    rng = np.random.default_rng(7)
    n, rho, reps = 800, 0.9, 200
    x = np.linspace(-1, 1, n)
    J = np.stack([np.ones(n), x], axis=1)
    hits_hac = hits_white = 0
    for _ in range(reps):
        e = np.empty(n)
        e[0] = rng.normal()
        for i in range(1, n):  # AR(1) errors: the slow residuals of a rig
            e[i] = rho * e[i - 1] + math.sqrt(1 - rho ** 2) * rng.normal()
        beta, *_ = np.linalg.lstsq(J, e, rcond=None)  # true coefficients 0
        r = e - J @ beta
        cov, info = sandwich_covariance(-J, r, 1, n)
        s2 = r @ r / (n - 2)
        white = s2 * np.linalg.inv(J.T @ J)
        hits_hac += abs(beta[0]) <= 1.96 * math.sqrt(cov[0, 0])
        hits_white += abs(beta[0]) <= 1.96 * math.sqrt(white[0, 0])
    assert hits_hac / reps >= 0.85  # near 95 %
    assert hits_white / reps < 0.6  # the white-noise formula claims a precision the data do not have
    assert info["bandwidth"][0] > 5 and info["hac_factor"] > 5


def test_the_hac_sandwich_is_the_white_formula_for_white_residuals():
    rng = np.random.default_rng(1)
    n = 4000
    J = np.stack([np.ones(n), np.linspace(0, 1, n)], axis=1)
    r = rng.normal(0, 1, n)
    cov, info = sandwich_covariance(J, r, 1, n)
    white = (r @ r / (n - 2)) * np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(np.diag(cov), np.diag(white), rtol=0.25)
    assert info["bandwidth"][0] <= 3


# -- the replay of a device run is the device's own plant ----------------------------------------------
def test_the_replay_of_a_device_is_the_emulators_own_plant():
    from softpneu import layout as L
    from softpneu.hardware.emulator import Emulator

    twin = preset("prototype")
    rate = 50.0
    u = np.zeros((400, 2))
    u[:, 0] = np.repeat([0.3, 1.0, 0.6, 0.15], 100)
    rng = np.random.default_rng(0)
    t = np.cumsum(np.r_[0.0, 1 / rate + rng.uniform(-4e-3, 4e-3, u.shape[0] - 1)])  # jittered ticks
    emu = Emulator(seed=1, pressure_noise_bar=0.0)  # its plant, servo and sensor, on virtual time
    P = np.empty(u.shape[0])
    for k in range(u.shape[0]):
        emu._advance_to(t[k])
        P[k] = emu._measure()[L.Y_P1]  # what the STATE answering command k reads, before applying it
        emu.logic.servo_us[0] = int(round(750 + 1500 * u[k, 0]))
    new = replay(twin, "planar", u, rate, native=True, device_step=1e-3, t=t)[:, 2]
    old = replay(twin, "planar", u, rate, native=True)[:, 2]
    np.testing.assert_allclose(new, P, atol=1e-9)
    assert np.abs(old - P).max() > 3e-3  # the tick-held servo, one step per tick: the emulator's -0.6 % bias


def test_replay_on_the_nominal_tick_times_is_the_replay_without_times(step_data):
    twin, u, _ = step_data
    a = replay(twin, "planar", u, 50.0, native=True, device_step=1e-3)
    b = replay(twin, "planar", u, 50.0, native=True, device_step=1e-3, t=np.arange(u.shape[0]) / 50.0)
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
