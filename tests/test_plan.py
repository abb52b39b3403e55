"""Experiment plans: the JSON shape, validation with a loc into the plan, compilation to per-tick setpoints."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from softpneu.equilibrium import equilibrium
from softpneu.errors import InputError
from softpneu.params import preset
from softpneu.plan import (
    DISTURBANCES,
    PlanError,
    compile_plan,
    load_plan,
    parse_plan,
    tick_of,
)

# the issue's example plan, name for name
EXAMPLE = {"duration": 30,
           "steps": [
               {"at": 0, "setpoint": {"theta": 0.3}},
               {"at": 10, "setpoint": {"theta": 0.5}, "ramp": 2.0},
               {"at": 16, "sine": {"axis": "theta", "amplitude": 0.05, "frequency": 0.5, "until": 22}},
               {"at": 20, "disturbances": {"f0": 2.0}},
               {"at": 25, "disturbances": {"f0": 0.0, "tip_mass": 0.0035}}],
           "suspenders": [{"channel": "P1", "above": 8.0, "for": 0.05, "action": "abort"}]}
SIM = preset("paper-sim")


def _with(path, value):
    """EXAMPLE with the value at ``path`` replaced (or deleted when value is ...)."""
    d = copy.deepcopy(EXAMPLE)
    obj = d
    for p in path[:-1]:
        obj = obj[p]
    if value is ...:
        del obj[path[-1]]
    else:
        obj[path[-1]] = value
    return d


def test_the_issue_example_parses_and_round_trips():
    plan = parse_plan(EXAMPLE)
    assert plan.duration == 30.0
    assert [s.kind for s in plan.steps] == ["setpoint", "setpoint", "sine", "disturbances", "disturbances"]
    assert plan.steps[1].ramp == 2.0 and plan.steps[2].sine.until == 22.0
    assert plan.steps[4].disturbances == {"f0": 0.0, "tip_mass": 0.0035}
    s = plan.suspenders[0]
    assert (s.channel, s.above, s.hold, s.action) == ("P1", 8.0, 0.05, "abort")
    again = parse_plan(json.loads(json.dumps(plan.as_dict())))
    assert again == plan
    assert again.as_dict() == plan.as_dict()


def test_disturbance_names_are_the_sessions():
    assert DISTURBANCES == ("f0", "tip_mass", "self_weight", "g", "sigma_amp", "sigma_freq")


@pytest.mark.parametrize("data, loc", [
    (_with(("duration",), ...), ("plan", "duration")),
    (_with(("duration",), -1), ("plan", "duration")),
    (_with(("duration",), float("nan")), ("plan", "duration")),
    (_with(("duration",), "30"), ("plan", "duration")),
    (_with(("steps",), []), ("plan", "steps")),
    (_with(("steps", 2, "at"), 9), ("plan", "steps", 2, "at")),  # times must not decrease
    (_with(("steps", 4, "at"), 30), ("plan", "steps", 4, "at")),  # outside the duration
    (_with(("steps", 1, "ramp"), 25), ("plan", "steps", 1, "ramp")),  # ends after the duration
    (_with(("steps", 1, "ramp"), 0), ("plan", "steps", 1, "ramp")),
    (_with(("steps", 1, "setpoint", "theta"), None), ("plan", "steps", 1, "setpoint", "theta")),
    (_with(("steps", 1, "setpoint", "beta"), 0.1), ("plan", "steps", 1, "setpoint", "beta")),
    (_with(("steps", 1, "setpoint"), {}), ("plan", "steps", 1, "setpoint")),
    (_with(("steps", 2, "sine", "until"), 15), ("plan", "steps", 2, "sine", "until")),
    (_with(("steps", 2, "sine", "until"), 31), ("plan", "steps", 2, "sine", "until")),
    (_with(("steps", 2, "sine", "axis"), "phi"), ("plan", "steps", 2, "sine", "axis")),
    (_with(("steps", 2, "sine", "frequency"), ...), ("plan", "steps", 2, "sine", "frequency")),
    (_with(("steps", 2, "sine", "amplitude"), -0.1), ("plan", "steps", 2, "sine", "amplitude")),
    (_with(("steps", 2, "ramp"), 1.0), ("plan", "steps", 2, "ramp")),  # only setpoints ramp
    (_with(("steps", 3, "disturbances", "k"), 3.0), ("plan", "steps", 3, "disturbances", "k")),
    (_with(("steps", 3, "disturbances", "f0"), float("inf")), ("plan", "steps", 3, "disturbances", "f0")),
    (_with(("steps", 3, "disturbances", "self_weight"), 1), ("plan", "steps", 3, "disturbances", "self_weight")),
    (_with(("steps", 3, "colour"), "red"), ("plan", "steps", 3, "colour")),
    (_with(("steps", 0, "ramp"), 1.0), ("plan", "steps", 0, "ramp")),  # nothing to ramp from
    (_with(("steps", 0, "at"), ...), ("plan", "steps", 0, "at")),
    (_with(("steps", 0), {"at": 0, "setpoint": {"theta": 0.3}, "disturbances": {"f0": 1}}), ("plan", "steps", 0)),
    (_with(("steps", 0), {"at": 0, "setpoint": {"gamma": 0.1}}), ("plan", "steps", 0, "setpoint", "theta")),
    (_with(("steps", 0), {"at": 0, "disturbances": {"f0": 1.0}}), ("plan", "steps")),  # no setpoint at all
    (_with(("steps", 0), {"at": 1, "setpoint": {"theta": 0.3}}), ("plan", "steps")),  # not at 0 s
    (_with(("steps", 2, "at"), 11), ("plan", "steps", 2, "at")),  # sine starts inside the ramp
    (_with(("steps", 4), {"at": 20, "disturbances": {"tip_mass": 0.01}}), ("plan", "steps", 4, "at")),  # twice at 20
    (_with(("suspenders", 0, "channel"), "P9"), ("plan", "suspenders", 0, "channel")),
    (_with(("suspenders", 0, "above"), float("inf")), ("plan", "suspenders", 0, "above")),
    (_with(("plan_name",), "x"), ("plan", "plan_name")),
])
def test_bad_structure_is_a_plan_error_at_its_field(data, loc):
    with pytest.raises(PlanError) as exc:
        parse_plan(data)
    assert exc.value.loc == loc
    assert isinstance(exc.value, InputError) and isinstance(exc.value, ValueError)
    assert exc.value.field == "plan"
    assert str(exc.value).startswith(exc.value.where) and exc.value.message in str(exc.value)


def test_the_error_text_names_the_step():
    with pytest.raises(PlanError) as exc:
        parse_plan(_with(("steps", 2, "sine", "until"), 15))
    assert exc.value.where == "steps[2].sine.until"
    assert str(exc.value).startswith("steps[2].sine.until: must lie after the step's start (16 s)")


@pytest.mark.parametrize("change, loc", [
    # 0.8 rad needs more than the prototype's 4 bar supply
    ((("steps", 1, "setpoint", "theta"), 0.8), ("plan", "steps", 1, "setpoint", "theta")),
    # theta* must be positive
    ((("steps", 0, "setpoint", "theta"), -0.1), ("plan", "steps", 0, "setpoint", "theta")),
    # the sine's crest (0.2 + 0.2) is not reachable though its centre is
    ((("steps", 2, "sine", "amplitude"), 0.2), ("plan", "steps", 2, "sine", "amplitude")),
    # gamma on the planar plant
    ((("steps", 1, "setpoint", "gamma"), 0.1), ("plan", "steps", 1, "setpoint", "gamma")),
    ((("steps", 2, "sine", "axis"), "gamma"), ("plan", "steps", 2, "sine", "axis")),
    # a disturbance value Params refuses
    ((("steps", 4, "disturbances", "tip_mass"), -1.0), ("plan", "steps", 4, "disturbances", "tip_mass")),
    ((("steps", 3, "disturbances", "sigma_amp"), -0.5), ("plan", "steps", 3, "disturbances", "sigma_amp")),
])
def test_unreachable_setpoints_and_bad_disturbances_are_refused_before_the_run(change, loc):
    proto = preset("prototype")
    d = _with(("steps", 0, "setpoint", "theta"), 0.15)
    d["steps"][1]["setpoint"]["theta"] = 0.2  # the prototype reaches these and the sine's 0.23 (4 bar supply)
    d["steps"][2]["sine"]["amplitude"] = 0.03
    path, value = change
    obj = d
    for p in path[:-1]:
        obj = obj[p]
    obj[path[-1]] = value
    plan = parse_plan(d)
    with pytest.raises(PlanError) as exc:
        compile_plan(plan, proto, spatial=False, rate=1000.0)
    assert exc.value.loc == loc, str(exc.value)


def test_the_example_compiles_on_the_prototype_when_reachable():
    d = _with(("steps", 0, "setpoint", "theta"), 0.15)
    d["steps"][1]["setpoint"]["theta"] = 0.2
    d["steps"][2]["sine"]["amplitude"] = 0.03
    plan = parse_plan(d)
    c = compile_plan(plan, preset("prototype"), spatial=False, rate=1000.0)
    assert c.nticks == 30_000


def test_reachability_uses_the_disturbances_in_force():
    # a 2 N tip force needs more pressure: 0.45 rad holds without it at 6 bar but not with it
    base = SIM.replace(actuator="regulator")
    need0 = equilibrium(base, False, 0.2).peak_pressure
    need2 = equilibrium(base.replace(f0=2.0), False, 0.2).peak_pressure
    assert need2 > need0
    p0 = (need0 + need2) / 2  # a supply between the two
    params = base.replace(P0=p0)
    plan = {"duration": 10, "steps": [{"at": 0, "setpoint": {"theta": 0.2}}, {"at": 5, "disturbances": {"f0": 2.0}}]}
    with pytest.raises(PlanError) as exc:
        compile_plan(parse_plan(plan), params, spatial=False, rate=100.0)
    assert exc.value.loc == ("plan", "steps", 0, "setpoint", "theta")
    assert "steps[1]" in exc.value.message and "from 5 s" in exc.value.message
    # the same force switched off before the setpoint returns is fine ...
    plan["steps"].insert(0, {"at": 0, "disturbances": {"f0": 2.0}})
    plan["steps"][1] = {"at": 0, "setpoint": {"theta": 0.1}}
    plan["steps"][2] = {"at": 5, "disturbances": {"f0": 0.0}}
    plan["steps"].append({"at": 6, "setpoint": {"theta": 0.2}})
    compile_plan(parse_plan(plan), params, spatial=False, rate=100.0)
    # ... and a ramp's end is checked: ramping to 0.2 while the force is on is not
    plan["steps"][2] = {"at": 8, "disturbances": {"f0": 0.0}}
    plan["steps"][3] = {"at": 6, "setpoint": {"theta": 0.2}, "ramp": 1.0}
    plan["steps"] = [plan["steps"][i] for i in (0, 1, 3, 2)]
    with pytest.raises(PlanError) as exc:
        compile_plan(parse_plan(plan), params, spatial=False, rate=100.0)
    assert exc.value.loc == ("plan", "steps", 2, "setpoint", "theta")


def test_compiled_setpoints_steps_ramps_and_sines():
    c = compile_plan(parse_plan(EXAMPLE), SIM, spatial=False, rate=1000.0)
    th, ga = c.theta_ref, c.gamma_ref
    assert th.shape == ga.shape == (30_000,)
    assert np.all(ga == 0.0)
    assert np.all(th[:10_000] == 0.3)
    # the ramp: linear from 0.3 at 10 s to 0.5 at 12 s, then held
    k = np.arange(10_000, 12_000)
    np.testing.assert_allclose(th[k], 0.3 + 0.2 * (k / 1000.0 - 10.0) / 2.0, rtol=0, atol=1e-12)
    assert np.all(th[12_000:16_000] == 0.5)
    # the sine about 0.5 from 16 s to 22 s, then back to 0.5
    k = np.arange(16_000, 22_000)
    np.testing.assert_allclose(th[k], 0.5 + 0.05 * np.sin(2 * np.pi * 0.5 * (k / 1000.0 - 16.0)), atol=1e-12)
    assert th[16_000:22_000].max() == pytest.approx(0.55, abs=1e-6)
    assert th[16_000:22_000].min() == pytest.approx(0.45, abs=1e-6)
    assert np.all(th[22_000:] == 0.5)
    # the disturbances switch at their ticks, cumulatively
    assert [k for k, _ in c.switches] == [0, 20_000, 25_000]
    assert c.switches[0][1] == SIM
    assert c.switches[1][1] == SIM.replace(f0=2.0)
    assert c.switches[2][1] == SIM.replace(f0=0.0, tip_mass=0.0035)
    assert c.chunks() == [(0, 20_000, SIM), (20_000, 25_000, SIM.replace(f0=2.0)),
                          (25_000, 30_000, SIM.replace(tip_mass=0.0035))]
    assert c.params_at(19_999) == SIM and c.params_at(20_000).f0 == 2.0
    assert c.step_ticks == (0, 10_000, 16_000, 20_000, 25_000)


def test_setpoint_axes_left_out_keep_their_value_on_the_spatial_plant():
    plan = parse_plan({"duration": 4, "steps": [
        {"at": 0, "setpoint": {"theta": 0.3, "gamma": 0.2}},
        {"at": 1, "setpoint": {"theta": 0.4}},
        {"at": 2, "setpoint": {"gamma": -0.1}, "ramp": 1.0},
        {"at": 3, "sine": {"axis": "gamma", "amplitude": 0.05, "frequency": 2.0, "until": 3.5}}]})
    c = compile_plan(plan, SIM, spatial=True, rate=100.0)
    assert c.theta_ref[150] == 0.4 and c.gamma_ref[150] == 0.2
    assert c.gamma_ref[250] == pytest.approx(0.2 + (-0.1 - 0.2) * 0.5)
    assert c.theta_ref[250] == 0.4
    assert c.gamma_ref[312] == pytest.approx(-0.1 + 0.05 * math.sin(2 * math.pi * 2.0 * 0.12))
    assert c.gamma_ref[360] == -0.1


def test_a_step_between_ticks_takes_effect_at_the_next_tick():
    assert tick_of(0.0, 1000.0) == 0
    assert tick_of(12.0, 1000.0) == 12_000  # not 12_001 from float rounding
    assert tick_of(0.0125, 100.0) == 2
    plan = parse_plan({"duration": 1, "steps": [{"at": 0, "setpoint": {"theta": 0.3}},
                                                {"at": 0.0125, "setpoint": {"theta": 0.4}}]})
    c = compile_plan(plan, SIM, spatial=False, rate=100.0)
    assert list(c.theta_ref[:4]) == [0.3, 0.3, 0.4, 0.4]


def test_compile_refuses_a_sine_above_half_the_rate_and_a_plan_too_long():
    d = _with(("steps", 2, "sine", "frequency"), 60.0)
    with pytest.raises(PlanError) as exc:
        compile_plan(parse_plan(d), SIM, spatial=False, rate=100.0)
    assert exc.value.loc == ("plan", "steps", 2, "sine", "frequency")
    with pytest.raises(PlanError) as exc:
        compile_plan(parse_plan(_with(("duration",), 1e7)), SIM, spatial=False, rate=1000.0)
    assert exc.value.loc == ("plan", "duration")


def test_plan_files_json_and_toml(tmp_path):
    j = tmp_path / "p.json"
    j.write_text(json.dumps(EXAMPLE))
    t = tmp_path / "p.toml"
    t.write_text("""duration = 30
[[steps]]
at = 0
setpoint = { theta = 0.3 }
[[steps]]
at = 10
setpoint = { theta = 0.5 }
ramp = 2.0
[[steps]]
at = 16
sine = { axis = "theta", amplitude = 0.05, frequency = 0.5, until = 22 }
[[steps]]
at = 20
disturbances = { f0 = 2.0 }
[[steps]]
at = 25
disturbances = { f0 = 0.0, tip_mass = 0.0035 }
[[suspenders]]
channel = "P1"
above = 8.0
for = 0.05
action = "abort"
""")
    assert load_plan(j) == load_plan(t) == parse_plan(EXAMPLE)
    bad = tmp_path / "bad.json"
    bad.write_text("{\"duration\": 30,")
    for path, text in ((bad, "not valid JSON"), (tmp_path / "none.json", "cannot read"),
                       (tmp_path / "p.yaml", ".json or .toml")):
        with pytest.raises(PlanError) as exc:
            load_plan(path)
        assert exc.value.loc == ("plan",) and text in str(exc.value)


def _paths(obj, prefix=()):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, (*prefix, i))
    yield prefix


def test_any_mangled_plan_is_a_plan_error_or_a_plan_never_a_crash():
    rng = np.random.default_rng(2024)
    garbage = [None, "x", "", [], {}, [1, 2], {"theta": 1}, -1, 0, 1e308, -1e308, float("nan"), float("inf"), True,
               0.3, 12, "theta", "gamma", "abort", {"f0": "2"}]
    paths = [p for p in _paths(EXAMPLE) if p]
    outcomes = {"ok": 0, "error": 0}
    for _ in range(400):
        d = copy.deepcopy(EXAMPLE)
        for _ in range(int(rng.integers(1, 4))):
            path = paths[int(rng.integers(len(paths)))]
            obj = d
            try:
                for p in path[:-1]:
                    obj = obj[p]
                obj[path[-1]] = garbage[int(rng.integers(len(garbage)))]
            except (KeyError, IndexError, TypeError):
                continue  # an earlier change removed the path
        try:
            compile_plan(parse_plan(d), SIM, spatial=bool(rng.integers(2)), rate=100.0)
            outcomes["ok"] += 1
        except PlanError as exc:
            assert exc.loc[0] == "plan" and exc.message
            outcomes["error"] += 1
    assert outcomes["ok"] >= 3 and outcomes["error"] > 200  # both kinds of outcome are exercised


def test_the_json_in_docs_plans_md_parses():
    from pathlib import Path

    from softpneu.suspenders import parse_suspender

    text = (Path(__file__).resolve().parent.parent / "docs" / "plans.md").read_text()
    blocks = [b.split("```", 1)[0] for b in text.split("```json\n")[1:]]
    plans = [b for b in blocks if '"steps"' in b]
    assert parse_plan(json.loads(plans[0])) == parse_plan(EXAMPLE)
    suspenders = [line for b in blocks if '"steps"' not in b for line in b.splitlines() if line.strip()]
    assert len(suspenders) >= 4
    for line in suspenders:
        parse_suspender(json.loads(line))


def test_a_plan_has_at_most_max_steps():
    from softpneu.plan import MAX_STEPS

    steps = [{"at": 0, "setpoint": {"theta": 0.3}}] + [{"at": 0.01 * i, "disturbances": {"f0": 0.0}}
                                                       for i in range(1, MAX_STEPS + 1)]
    with pytest.raises(PlanError) as exc:
        parse_plan({"duration": 100, "steps": steps})
    assert exc.value.loc == ("plan", "steps") and str(MAX_STEPS) in exc.value.message
    assert len(parse_plan({"duration": 100, "steps": steps[:MAX_STEPS]}).steps) == MAX_STEPS
