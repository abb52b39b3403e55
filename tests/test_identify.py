"""System identification (softpneu.identify): recovery within the reported uncertainty, unidentifiable runs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from softpneu.cli import main
from softpneu.controllers import Controller
from softpneu.identify import IdentifyError, fit, noise_level, replay
from softpneu.params import preset
from softpneu.server.presets import stored_presets
from softpneu.server.store import Store
from softpneu.simulate import simulate

TRUE = preset("paper-sim-clipped").replace(f0=2.0)


@pytest.fixture(scope="module")
def run():
    return simulate(TRUE, Controller("idapbc", "planar"), (0.5, 0.0), 4.0)


def _u(res):
    return np.stack([res["u1"], res["u2"]], axis=1)


def _noisy(res, seed=0, s_theta=1e-3, s_p=5e-3):
    rng = np.random.default_rng(seed)
    n = res["theta"].size
    return dict(theta=res["theta"] + rng.normal(0, s_theta, n), P1=res["P1"] + rng.normal(0, s_p, n))


def test_replay_of_the_recorded_commands_is_the_closed_loop(run):
    out = replay(TRUE, "planar", _u(run), 1000.0)
    np.testing.assert_array_equal(out[:, 0], run["theta"])
    np.testing.assert_array_equal(out[:, 2], run["P1"])


def test_noise_level():
    rng = np.random.default_rng(1)
    t = np.linspace(0, 4, 4000)
    y = np.sin(t) + rng.normal(0, 0.01, t.size)
    assert noise_level(y) == pytest.approx(0.01, rel=0.1)


@pytest.mark.parametrize("seed", [0, 1])
def test_parameters_are_recovered_within_their_uncertainty(run, seed):
    names = ["k", "D0", "V0", "delta_e"]
    start = dict(k=2.6, D0=0.02, V0=13.0, delta_e=2.6e-4)
    res = fit(TRUE, "planar", 1000.0, _u(run), _noisy(run, seed), names, every=4, initial=start)
    assert res.status == "identified", res.message
    for n in names:
        truth = getattr(TRUE, n)
        assert res.std[n] > 0 and res.rel_std(n) < 0.1
        assert abs(res.estimate[n] - truth) <= 3.5 * res.std[n], (n, res.estimate[n], truth, res.std[n])
    assert res.residual_rms == pytest.approx(1.0, abs=0.1)  # fitted down to the noise
    assert res.initial_rms > 10 * res.residual_rms
    assert res.channel_rms["theta"] == pytest.approx(1e-3, rel=0.1)
    assert res.params is not None and res.params.k == res.estimate["k"]


def test_a_run_without_excitation_is_unidentifiable():
    u = np.zeros((2000, 2))  # no command: the manipulator stays at rest, nothing depends on k or D0
    rng = np.random.default_rng(0)
    meas = dict(theta=rng.normal(0, 1e-3, 2000), P1=1.0 + rng.normal(0, 5e-3, 2000))
    res = fit(TRUE, "planar", 1000.0, u, meas, ["k", "D0"])
    assert res.status == "unidentifiable" and res.params is None
    assert not any(res.identifiable.values())
    assert res.estimate == {"k": None, "D0": None} and "do not depend" in res.message


def test_too_little_excitation_is_reported_not_fitted(run):
    # the first 0.2 s of the step: the link has barely moved, damping is buried in the noise
    n = 200
    meas = {k: v[:n] for k, v in _noisy(run, s_theta=2e-3, s_p=2e-2).items()}
    res = fit(TRUE, "planar", 1000.0, _u(run)[:n], meas, ["D0", "D1", "k"])
    assert res.status == "unidentifiable"
    assert not res.identifiable["D1"] and res.estimate["D1"] is None
    assert "D1" in res.message and res.params is None


def test_a_parameter_the_actuator_never_uses(run):
    res = fit(TRUE, "planar", 1000.0, _u(run), _noisy(run), ["k", "valve_C0"], every=4)
    assert res.status == "unidentifiable"
    assert res.identifiable == {"k": True, "valve_C0": False}
    assert res.estimate["k"] == pytest.approx(2.0, rel=0.01) and res.std["k"] > 0  # the rest still fitted


@pytest.mark.parametrize("kw, field", [
    (dict(names=["mass"]), "fit"), (dict(names=[]), "fit"), (dict(every=0), "every"),
    (dict(measured={}), "channels"), (dict(initial={"k": -2.0}), "initial"),
])
def test_bad_input(run, kw, field):
    args = dict(names=["k"], measured=_noisy(run), every=4)
    args.update(kw)
    with pytest.raises(IdentifyError) as info:
        fit(TRUE, "planar", 1000.0, _u(run), args.pop("measured"), args.pop("names"), **args)
    assert info.value.field == field


def _stored(db, res, params):
    store = Store(db)
    store.start()
    try:
        rid = store.create_run(rig="sim", plant="planar", controller="idapbc", gains=res.gains,
                               setpoint={"theta": 0.5, "gamma": 0.0}, parameters=params.as_dict(),
                               preset="paper-sim-clipped", rate=1000.0, duration=4.0, realtime=False,
                               channels=list(res.channels))
        rng = np.random.default_rng(5)
        data = res.data.copy()
        data[:, 1] += rng.normal(0, 1e-3, data.shape[0])
        data[:, 5] += rng.normal(0, 5e-3, data.shape[0])
        store.add_samples(rid, res.channels, data)
        store.finish_run(rid, "completed", metrics=res.metrics())
        store.barrier()
    finally:
        store.stop()
    return rid


def test_cli_identify_saves_a_preset_and_compares(tmp_path, run, capsys):
    db = str(tmp_path / "experiments.db")
    rid = _stored(db, run, TRUE.replace(k=2.4, V0=11.0))  # the run's stored model is off: the fit corrects it
    rc = main(["identify", str(rid), "--db", db, "--fit", "k,V0", "--save-preset", "fitted", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["status"] == "identified" and out["saved_preset"] == "fitted"
    est = {e["name"]: e for e in out["estimates"]}
    assert abs(est["k"]["estimate"] - 2.0) < 4 * est["k"]["std"]
    assert abs(est["V0"]["estimate"] - 10.0) < 4 * est["V0"]["std"]
    cmp_ = out["comparison"]
    assert cmp_["theta_rms"]["fitted"] < cmp_["theta_rms"]["run_params"]
    assert "theta_settling_time" in cmp_["metrics"]
    assert [p["name"] for p in stored_presets(db)] == ["fitted"]
    rc = main(["identify", str(rid), "--db", db, "--fit", "valve_C0", "--every", "4", "--max-seconds", "2",
               "--channels", "theta,P1"])
    text = capsys.readouterr().out
    assert rc == 1 and "unidentifiable" in text
    rc = main(["identify", str(rid), "--db", db, "--fit", "mass"])
    assert rc == 2 and "softpneu identify: error: --fit:" in capsys.readouterr().err
    rc = main(["identify", "77", "--db", db])
    assert rc == 2 and "RUN: no run 77" in capsys.readouterr().err
