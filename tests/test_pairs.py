"""``NAME=VALUE`` items of the command line: one parser (softpneu.pairs) for every CLI."""

import pytest

from softpneu.errors import InputError
from softpneu.pairs import parse_pairs


def test_items_become_a_dict_stripped_and_a_later_name_wins():
    assert parse_pairs([" k = 1.2", "D0=0.3", "k=2"], "--set") == {"k": "2", "D0": "0.3"}
    assert parse_pairs(None, "--set") == {}
    assert parse_pairs(["kp=2", "kd=-0.5"], "--gain", numeric=True) == {"kp": 2.0, "kd": -0.5}


def test_a_value_may_hold_an_equals_sign():
    assert parse_pairs(["preset=a=b"], "--set") == {"preset": "a=b"}


@pytest.mark.parametrize(("item", "numeric", "says"), [
    ("k", False, "expected NAME=VALUE"), ("=1", False, "expected NAME=VALUE"), ("k=", False, "expected NAME=VALUE"),
    ("kp=fast", True, "kp=fast: not a number")])
def test_a_bad_item_names_the_flag(item, numeric, says):
    with pytest.raises(InputError) as e:
        parse_pairs(["ok=1", item], "--gain", numeric)
    assert e.value.field == "--gain"
    assert says in e.value.message
    assert str(e.value).startswith("--gain: ")
