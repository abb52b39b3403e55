"""Rig configuration files (hardware/rigconfig.py): the example loads, every bad key is named."""

from __future__ import annotations

import tomllib

import pytest

from softpneu.hardware import rigconfig as rc


def _example() -> dict:
    return tomllib.loads(rc.EXAMPLE.read_text())


def test_the_example_file_loads_and_matches_the_defaults():
    cfg = rc.load(rc.EXAMPLE)
    assert cfg.port == "/dev/ttyACM0" and cfg.baudrate == 921600
    assert (cfg.servo_min_us, cfg.servo_max_us) == (750, 2250)
    assert cfg.counts_per_bar == (30000.0,) * 3
    assert cfg.soft_limit < cfg.hard_limit
    assert cfg.source.endswith("rig.example.toml")


def test_counts_and_pressure_convert_both_ways():
    cfg = rc.load(rc.EXAMPLE)
    assert cfg.counts_to_bar(2000, 0) == pytest.approx(1.0)
    assert cfg.counts_to_bar(32000, 1) == pytest.approx(2.0)
    assert cfg.bar_to_counts(cfg.counts_to_bar(12345, 2), 2) == pytest.approx(12345)
    # a re-measured tare replaces the file's offset
    assert cfg.counts_to_bar(2300, 0, offset=2300) == pytest.approx(1.0)


@pytest.mark.parametrize(("section", "key", "value", "field", "message"), [
    ("pressure", "soft_limit", 3.1, "pressure.soft_limit", "soft_limit < hard_limit"),
    ("pressure", "hard_limit", 4.0, "pressure.hard_limit", "beyond the sensor's range"),
    ("pressure", "counts_per_bar", [30000, 30000], "pressure.counts_per_bar", "one value per channel"),
    ("pressure", "counts_per_bar", -5, "pressure.counts_per_bar", "positive"),
    ("servo", "min_us", 2300, "servo.min_us", "min_us < max_us"),
    ("servo", "channels", 7, "servo.channels", "1..4"),
    ("device", "baudrate", "fast", "device.baudrate", "must be a number"),
    ("device", "timeout_ms", float("nan"), "device.timeout_ms", "finite"),
    ("control", "rate", 900.0, "control.rate", "above control.max_rate"),
    ("tracker", "kind", "optical", "tracker.kind", "none, stream, aurora"),
    ("tracker", "mount", [1, 2], "tracker.mount", "three angles"),
    ("device", "colour", "red", "device.colour", "unknown key"),
])
def test_a_bad_key_is_named_with_its_problem(section, key, value, field, message):
    data = _example()
    data[section][key] = value
    with pytest.raises(rc.RigConfigError) as e:
        rc.from_dict(data)
    assert e.value.field == field
    assert message in e.value.message


def test_unknown_sections_unreadable_and_invalid_files(tmp_path):
    data = _example()
    data["valves"] = {}
    with pytest.raises(rc.RigConfigError, match="unknown section") as e:
        rc.from_dict(data)
    assert e.value.field == "valves"
    with pytest.raises(rc.RigConfigError, match="cannot read"):
        rc.load(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[device\nport = 1")
    with pytest.raises(rc.RigConfigError, match="not valid TOML") as e:
        rc.load(bad)
    assert e.value.field == "config"


def test_a_stream_tracker_needs_a_tcp_address():
    data = _example()
    data["tracker"].update(kind="stream", address="/dev/ttyUSB0")
    with pytest.raises(rc.RigConfigError, match="tcp://") as e:
        rc.from_dict(data)
    assert e.value.field == "tracker.address"
