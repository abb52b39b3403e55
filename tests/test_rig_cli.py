"""``softpneu rig check|clear`` and ``serve --rig-config`` against the device emulator over a pty."""

from __future__ import annotations

import json
import time

import pytest

from softpneu.cli import main
from softpneu.hardware import protocol as proto
from softpneu.hardware.emulator import Emulator


@pytest.fixture
def emu():
    e = Emulator(seed=21, watchdog_ms=400)
    e.start_pty()
    e.tracker_port = e.start_tracker()
    yield e
    e.stop()


def rig_toml(tmp_path, emu, **pressure) -> str:
    lines = [f'[device]\nport = "{emu.device_path}"', "[pressure]"]
    lines += [f"{k} = {v}" for k, v in pressure.items()]
    lines += ["[tracker]", 'kind = "stream"', f'address = "tcp://127.0.0.1:{emu.tracker_port}"']
    p = tmp_path / "rig.toml"
    p.write_text("\n".join(lines) + "\n")
    return str(p)


@pytest.mark.realtime
def test_check_passes_on_a_sane_rig_and_lists_every_item(emu, tmp_path, capsys):
    assert main(["rig", "check", "--config", rig_toml(tmp_path, emu), "--json"]) == 0
    items = {i["name"]: i for i in json.loads(capsys.readouterr().out)}
    assert {"firmware", "watchdog", "servo range", "hard limit", "soft limit", "tare chamber 1", "faults",
            "tracker"} <= set(items)
    assert all(i["ok"] for i in items.values())
    assert "protocol 1" in items["firmware"]["detail"] and "3.100 bar" in items["hard limit"]["detail"]
    assert not emu.armed  # the check never arms


@pytest.fixture
def low_limit_emu():
    # the twin's fully open valve holds 2.9 bar: a device set to trip at 2.5 bar trips on it
    e = Emulator(seed=21, watchdog_ms=400, hard_limit_bar=2.5)
    e.start_pty()
    e.tracker_port = e.start_tracker()
    yield e
    e.stop()


@pytest.mark.realtime
def test_check_fails_a_mismatched_limit_and_a_latched_trip_then_clear(low_limit_emu, tmp_path, capsys):
    emu = low_limit_emu
    assert main(["rig", "check", "--config", rig_toml(tmp_path, emu, hard_limit=2.4, soft_limit=2.1)]) == 1
    out = capsys.readouterr().out
    assert "FAIL  hard limit       device trips at 2.500 bar, configuration 2.4 bar" in out
    # trip the device: arm, open the valve fully until it latches
    from softpneu.hardware.serialrig import DeviceLink

    link = DeviceLink(emu.device_path, 921600)
    emu.exhaust_blocked = True  # the trip's pressure then stays above the limit however long the CLI takes
    link.request(proto.Arm, timeout=2.0)
    deadline = time.monotonic() + 20
    while not emu.flags & proto.Flag.OVERPRESSURE and time.monotonic() < deadline:
        link.request(proto.Command, (2250,), timeout=2.0)
        time.sleep(0.005)
    assert emu.flags & proto.Flag.OVERPRESSURE
    cfg = rig_toml(tmp_path, emu, hard_limit=2.5, soft_limit=2.2)
    assert main(["rig", "clear", "--config", cfg]) == 1  # still above the limit: refused
    assert "STILL_HIGH" in capsys.readouterr().out
    assert main(["rig", "check", "--config", cfg]) == 1
    assert "FAIL  faults" in capsys.readouterr().out
    emu.exhaust_blocked = False
    while emu.pressures_bar[0] > 2.3 and time.monotonic() < deadline + 20:  # the exhaust vents it
        link.request(proto.Disarm, timeout=2.0)
        time.sleep(0.02)
    link.close()
    assert main(["rig", "clear", "--config", cfg]) == 0
    assert not emu.flags & proto.Flag.OVERPRESSURE


def test_bad_files_and_flags_exit_2_naming_the_flag(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[pressure]\nsoft_limit = 9.0\n")
    assert main(["rig", "check", "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "softpneu rig: error: --config: pressure.soft_limit:" in err
    assert main(["serve", "--rig-config", str(tmp_path / "missing.toml")]) == 2
    assert "--rig-config" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["rig", "check"])
    assert e.value.code == 2
