import math

import pytest

from softpneu.params import PRESETS, ParamError, Params, preset


@pytest.mark.parametrize("name,value,expect", [
    ("k", 0.0, "must be positive"),
    ("k", -1.0, "must be positive"),
    ("m_T", 0.0, "must be positive"),
    ("l_T", -0.1, "must be positive"),
    ("V0", 0.0, "must be positive"),
    ("D0", math.nan, "NaN"),
    ("A", math.inf, "finite"),
    ("n", 0, "between 1 and 20"),
    ("n", 2.5, "integer"),
    ("exhaust", "leaky", "one of"),
    ("actuator", "magic", "one of"),
])
def test_invalid_parameter_is_refused_with_its_name(name, value, expect):
    with pytest.raises(ParamError) as e:
        Params().replace(**{name: value})
    assert e.value.param == name
    assert expect in str(e.value)
    assert str(e.value).startswith(name)


def test_unknown_parameter_is_named():
    with pytest.raises(ParamError, match="stiffnes: unknown parameter"):
        Params().replace(stiffnes=1.0)


def test_overrides_parse_strings_by_type():
    p = Params().with_overrides({"n": "5", "D0": "0.01", "self_weight": "true", "exhaust": "orifice"})
    assert (p.n, p.D0, p.self_weight, p.exhaust) == (5, 0.01, True, "orifice")
    with pytest.raises(ParamError, match="D0: must be a number"):
        Params().with_overrides({"D0": "abc"})


def test_section_5_1_values():
    p = preset("paper-sim")
    assert (p.k, p.A, p.r, p.D0, p.D1, p.m_T, p.l_T, p.P0) == (2.0, 10.0, 0.003, 0.03, 0.01, 1.5, 0.1, 6.0)
    assert p.V0 == pytest.approx(10 * p.A * p.l_T)
    assert p.RsT == pytest.approx(287 * 293)


def test_prototype_values_and_presets_are_valid():
    p = preset("prototype")
    assert (p.l_T, p.k, p.D1, p.P0, p.actuator) == (0.03, 1.0, 0.015, 4.0, "servo")
    assert p.V0 == pytest.approx(10 * p.A * p.l_T)
    for name in PRESETS:
        preset(name)
    with pytest.raises(ParamError, match="unknown preset"):
        preset("nope")
