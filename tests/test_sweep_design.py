"""Designs of experiments (softpneu.design): expansion, validation, evaluation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from softpneu.controllers import Controller
from softpneu.design import DesignError, design_from_spec, evaluate
from softpneu.errors import InputError
from softpneu.params import preset
from softpneu.simulate import simulate

BASE = dict(controller="idapbc", preset="paper-sim-clipped", params={"f0": 2.0}, duration=1.0)


def test_grid_is_the_cartesian_product_in_order():
    d = design_from_spec(dict(BASE, axes=[{"name": "D0", "lo": 0.01, "hi": 0.03, "num": 3},
                                         {"name": "alpha", "lo": 1, "hi": 16, "num": 3, "log": True},
                                         {"name": "theta", "values": [0.3, 0.5]}]))
    pts = d.points()
    assert len(pts) == d.size() == 18
    assert pts[0] == {"D0": 0.01, "alpha": 1.0, "theta": 0.3}
    assert pts[1] == {"D0": 0.01, "alpha": 1.0, "theta": 0.5}
    assert sorted({p["alpha"] for p in pts}) == pytest.approx([1.0, 4.0, 16.0])
    assert sorted({p["D0"] for p in pts}) == pytest.approx([0.01, 0.02, 0.03])


def test_controller_list_becomes_an_axis_and_prefixes_are_accepted():
    d = design_from_spec(dict(BASE, controller=["idapbc", "backstepping"],
                              axes=[{"name": "params.D0", "values": [0.01, 0.03]},
                                    {"name": "gains.alpha", "values": [4]}]))
    assert d.controllers == ("idapbc", "backstepping")
    assert [a.name for a in d.axes] == ["controller", "D0", "alpha"]
    assert d.points()[0] == {"controller": "idapbc", "D0": 0.01, "alpha": 4.0}
    assert len(d.points()) == 4


@pytest.mark.parametrize("method", ["random", "lhs"])
def test_sampled_designs_are_in_bounds_and_repeatable(method):
    spec = dict(BASE, method=method, n=50, seed=7, controller=["idapbc", "backstepping"],
                axes=[{"name": "D0", "lo": 0.005, "hi": 0.05, "log": True}, {"name": "kp", "lo": 0.2, "hi": 2.0}])
    d = design_from_spec(spec)
    pts = d.points()
    assert len(pts) == 100
    assert pts == design_from_spec(spec).points()
    assert pts != design_from_spec(dict(spec, seed=8)).points()
    d0 = np.array([p["D0"] for p in pts[:50]])
    kp = np.array([p["kp"] for p in pts[:50]])
    assert d0.min() >= 0.005 and d0.max() <= 0.05 and kp.min() >= 0.2 and kp.max() <= 2.0
    # common random numbers: both controllers see the same sample
    assert [p["D0"] for p in pts[:50]] == [p["D0"] for p in pts[50:]]
    if method == "lhs":  # one point in each of the 50 strata of every axis
        strata = np.floor((kp - 0.2) / 1.8 * 50).astype(int)
        assert sorted(strata.tolist()) == list(range(50))
        log_strata = np.floor(np.log(d0 / 0.005) / np.log(10) * 50).astype(int)
        assert sorted(log_strata.tolist()) == list(range(50))


def test_montecarlo_is_uniform_within_the_relative_uncertainty():
    d = design_from_spec(dict(BASE, method="montecarlo", n=400, seed=1,
                              uncertainty={"k": 0.2, "D0": 0.2, "V0": 0.2, "delta_e": 0.2}))
    pts = d.points()
    nominal = preset("paper-sim-clipped")
    for name in ("k", "D0", "V0", "delta_e"):
        v = np.array([p[name] for p in pts]) / getattr(nominal, name)
        assert v.min() >= 0.8 and v.max() <= 1.2
        assert v.min() < 0.82 and v.max() > 1.18 and abs(v.mean() - 1.0) < 0.03


@pytest.mark.parametrize("spec, loc, text", [
    (dict(axes=[]), ("axes",), "empty"),
    (dict(axes=[{"name": "D0", "values": []}]), ("axes", 0, "values"), "empty"),
    (dict(axes=[{"name": "D0", "lo": 0.01, "hi": 0.05, "num": 0}]), ("axes", 0, "num"), "no point"),
    (dict(axes=[{"name": "Dzero", "lo": 0.01, "hi": 0.05, "num": 3}]), ("axes", 0, "name"), "parameter or gain"),
    (dict(axes=[{"name": "params.Dzero", "lo": 0.01, "hi": 0.05, "num": 3}]), ("axes", 0, "name"), "unknown parameter"),
    (dict(axes=[{"name": "Kd", "lo": 1, "hi": 5, "num": 3}]), ("axes", 0, "name"), "not a gain of idapbc"),
    (dict(axes=[{"name": "D0", "lo": math.nan, "hi": 0.05, "num": 3}]), ("axes", 0, "lo"), "NaN"),
    (dict(axes=[{"name": "D0", "lo": 0.01, "hi": math.inf, "num": 3}]), ("axes", 0, "hi"), "finite"),
    (dict(axes=[{"name": "D0", "values": [0.01, math.nan]}]), ("axes", 0, "values", 1), "NaN"),
    (dict(axes=[{"name": "D0", "lo": 0.05, "hi": 0.01, "num": 3}]), ("axes", 0, "hi"), "reversed"),
    (dict(axes=[{"name": "D0", "lo": 0.05, "hi": 0.05, "num": 3}]), ("axes", 0, "hi"), "empty range"),
    (dict(axes=[{"name": "D0", "lo": -0.01, "hi": 0.05, "num": 3}]), ("axes", 0, "lo"), "positive"),
    (dict(axes=[{"name": "kp", "lo": 0.1, "hi": 500, "num": 3}]), ("axes", 0, "hi"), "outside"),
    (dict(axes=[{"name": "D0", "lo": 0.01, "hi": 0.05}]), ("axes", 0, "num"), "needs num"),
    (dict(axes=[{"name": "D0", "lo": 0, "hi": 0.05, "num": 2, "log": True}]), ("axes", 0, "lo"), "log"),
    (dict(axes=[{"name": "D0", "values": [1]}, {"name": "D0", "values": [2]}]), ("axes", 1, "name"), "twice"),
    (dict(method="lhs", axes=[{"name": "D0", "lo": 0.01, "hi": 0.05}]), ("n",), "needs n"),
    (dict(method="lhs", n=0, axes=[{"name": "D0", "lo": 0.01, "hi": 0.05}]), ("n",), "between"),
    (dict(method="montecarlo", n=10), ("uncertainty",), "at least one"),
    (dict(method="montecarlo", n=10, uncertainty={"k": 1.5}), ("uncertainty", "k"), "fraction"),
    (dict(method="montecarlo", n=10, uncertainty={"k": math.nan}), ("uncertainty", "k"), "NaN"),
    (dict(method="bogus", axes=[{"name": "D0", "values": [1]}]), ("method",), "must be one of"),
    (dict(controller="nope", axes=[{"name": "D0", "values": [1]}]), ("controller",), "unknown controller"),
    (dict(params={"k": -1}, axes=[{"name": "D0", "values": [1]}]), ("params", "k"), "positive"),
    (dict(params={"kk": 1}, axes=[{"name": "D0", "values": [1]}]), ("params", "kk"), "unknown parameter"),
    (dict(gains={"kp": math.nan}, axes=[{"name": "D0", "values": [1]}]), ("gains", "kp"), "NaN"),
    (dict(metrics=["speed"], axes=[{"name": "D0", "values": [1]}]), ("metrics", 0), "unknown metric"),
    (dict(duration=-1, axes=[{"name": "D0", "values": [1]}]), ("duration",), "(0, 3600]"),
])
def test_bad_designs_name_the_field(spec, loc, text):
    with pytest.raises(DesignError) as info:
        design_from_spec(dict(BASE, **spec))
    err = info.value
    assert isinstance(err, InputError)
    assert err.loc == loc and err.field == loc[0]
    assert text in str(err)


def test_a_point_equals_simulate():
    d = design_from_spec(dict(BASE, controller=["idapbc", "backstepping"], axes=[{"name": "D0", "values": [0.01]},
                                                                                {"name": "alpha", "values": [8.0]}]))
    res = evaluate(d, list(enumerate(d.points())))
    for r, ctrl in zip(res, ("idapbc", "backstepping"), strict=True):
        ref = simulate(preset("paper-sim-clipped").replace(f0=2.0, D0=0.01), Controller(ctrl, "planar", {"alpha": 8.0}),
                       (0.5, 0.0), 1.0).metrics()
        assert r["status"] == "completed" and r["error"] is None and r["sim_seconds"] == 1.0
        assert r["metrics"] == pytest.approx(ref, rel=1e-12, abs=0)


def test_failed_points_are_reported_and_the_rest_runs():
    d = design_from_spec(dict(BASE, preset="paper-sim", params={}, rate=50.0, metrics=["theta_vibration"],
                              axes=[{"name": "alpha_p", "values": [2.5, 1e4]},
                                    {"name": "theta", "values": [0.5, 2.0]}]))
    res = {tuple(p.values()): r for p, r in zip(d.points(), evaluate(d, list(enumerate(d.points()))), strict=True)}
    assert res[(2.5, 0.5)]["status"] == "completed" and math.isfinite(res[(2.5, 0.5)]["metrics"]["theta_vibration"])
    blown = res[(1e4, 0.5)]
    assert blown["status"] == "failed" and "non-finite" in blown["error"] and blown["metrics"] == {}
    for key in ((2.5, 2.0), (1e4, 2.0)):  # unreachable setpoint: refused before it runs
        assert res[key]["status"] == "failed" and "setpoint theta" in res[key]["error"]


def test_samples_are_returned_when_asked():
    d = design_from_spec(dict(BASE, axes=[{"name": "D0", "values": [0.02]}]))
    r = evaluate(d, [(5, d.points()[0])], samples_every=100)[0]
    assert r["index"] == 5
    assert r["samples"]["channels"][:2] == ["t", "theta"] and r["samples"]["data"].shape == (10, 12)
    assert r["samples"]["data"].dtype == np.float32


def test_a_design_with_one_plan_for_every_point():
    from softpneu.controllers import Controller
    from softpneu.design import design_from_spec, evaluate
    from softpneu.params import preset
    from softpneu.plan import parse_plan
    from softpneu.simulate import simulate

    plan = {"duration": 3, "steps": [{"at": 0, "setpoint": {"theta": 0.3}}, {"at": 1.5, "disturbances": {"f0": 1.0}}]}
    d = design_from_spec({"plan": plan, "axes": [{"name": "kp", "values": [0.5, 0.8]}]})
    assert d.duration == 3 and d.setpoint == (0.3, 0.0)
    out = evaluate(d, list(enumerate(d.points())))
    ref = simulate(preset("paper-sim"), Controller("idapbc", "planar", {"kp": 0.8}), plan=parse_plan(plan))
    assert [r["status"] for r in out] == ["completed", "completed"]
    assert out[1]["metrics"]["theta_iae"] == ref.metrics()["theta_iae"]
    assert out[0]["metrics"]["theta_iae"] != out[1]["metrics"]["theta_iae"]
    with pytest.raises(DesignError) as err:
        design_from_spec({"plan": plan, "duration": 5, "axes": [{"name": "kp", "values": [0.5]}]})
    assert err.value.loc == ("duration",)
    with pytest.raises(DesignError) as err:
        design_from_spec({"plan": {"duration": 3, "steps": [{"at": 4, "setpoint": {"theta": 0.3}}]},
                          "axes": [{"name": "kp", "values": [0.5]}]})
    assert err.value.loc[:3] == ("plan", "steps", 0)
    with pytest.raises(DesignError) as err:
        design_from_spec({"plan": plan, "axes": [{"name": "theta", "values": [0.2, 0.3]}]})
    assert err.value.loc == ("axes", 0, "name")
