"""SerialRig (hardware/serialrig.py) against the device emulator over a real pty: the wire protocol,
pyserial, the tracker process and every safety path of the host and the device."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest
from livesupport import wait_for

from softpneu import layout as L
from softpneu.hardware import protocol as proto
from softpneu.hardware.emulator import Emulator
from softpneu.hardware.rig import RigError
from softpneu.hardware.rigconfig import RigConfig
from softpneu.hardware.serialrig import DeviceLink, SerialRig
from softpneu.params import preset

pytestmark = pytest.mark.realtime  # every test drives the device emulator on the wall clock

PARAMS = preset("prototype")
OPEN = np.array([PARAMS.u_max, 0.0])  # the largest flow the valve gives: the servo fully open


def started(e: Emulator, tcp: bool = False) -> Emulator:
    if tcp:
        e.start_tcp()
    else:
        e.start_pty()
    e.tracker_port = e.start_tracker()
    return e


@pytest.fixture
def emu():
    # a longer watchdog than the firmware's 100 ms where the test is about something else: a loaded
    # 2-core test machine stalls a process for 100+ ms now and then (the watchdog test uses 100 ms)
    e = started(Emulator(seed=7, watchdog_ms=400))
    yield e
    e.stop()


def config(e: Emulator, **kw) -> RigConfig:
    return replace(RigConfig(), port=e.device_path, tracker="stream",
                   tracker_address=f"tcp://127.0.0.1:{e.tracker_port}", **kw)


def ticks(rig: SerialRig, u: np.ndarray, n: int, rate: float = 200.0) -> np.ndarray:
    y = rig.read()
    for _ in range(n):
        y = rig.read()
        rig.write(u, 1.0 / rate)
        time.sleep(1.0 / rate)
    return y


def test_open_shakes_hands_tares_and_zeroes_the_tracker(emu):
    rig = SerialRig(config(emu), PARAMS)
    rig.open()
    try:
        d = rig.describe()
        assert d["device"] == dict(protocol=1, firmware=d["device"]["firmware"], board_id="0x17680001",
                                   watchdog_ms=400, channels=1)
        assert abs(rig.tare[0] - 2000) < 60  # 2000 counts at atmosphere; 20 readings of 60 counts RMS noise
        y = rig.read()
        assert abs(y[L.Y_THETA]) < 0.02 and y[L.Y_P1] == pytest.approx(1.0, abs=0.02)
        assert not emu.armed  # safe until armed
    finally:
        rig.close()


def test_commands_open_the_valve_and_the_tracker_sees_the_bend(emu):
    rig = SerialRig(config(emu), PARAMS)
    rig.open()
    rig.arm()
    # tick until the chamber has filled a little (how many ticks that takes, a busy machine decides)
    y = ticks(rig, OPEN, 200)
    deadline = time.monotonic() + 60.0
    while y[L.Y_P1] <= 1.15 and time.monotonic() < deadline:
        y = ticks(rig, OPEN, 1)
    assert emu.servo_us[0] > 2000  # a flow command near u_max becomes a nearly open servo
    assert y[L.Y_P1] > 1.15 and y[L.Y_P1] == pytest.approx(emu.pressures_bar[0], abs=0.05)
    assert y[L.Y_THETA] > 0.005 and y[L.Y_THETA] == pytest.approx(emu.pose[0], abs=0.03)
    link = rig.describe()["link"]
    # the round trips are measured (their size is bench/bench_rig.py's to report) and no frame was rejected
    assert 0 < link["rtt_ms"]["p50"] < 1000 and link["rejected"] == {}
    rig.close()
    assert not emu.armed and emu.servo_us[0] == 750  # close disarms: valves closed


def test_the_host_disarms_at_the_soft_limit(emu):
    rig = SerialRig(config(emu, soft_limit=1.4), PARAMS)
    rig.open()
    rig.arm()
    with pytest.raises(RigError, match="soft pressure limit 1.4 bar passed"):
        ticks(rig, OPEN, 2000)
    assert not emu.armed and emu.servo_us[0] == 750
    assert not emu.flags & proto.Flag.OVERPRESSURE  # the host acted first: the device never tripped
    # caught after it passed, before the device's hard limit (how far past: the tick's lateness); the message
    # rounds to 3 decimals, so a reading of 1.4003 bar says 1.400
    assert 1.4 <= float(rig.soft_trip.split(' at ')[1].split()[0]) < 2.5
    rig.close()


def test_the_device_trips_at_the_hard_limit_and_latches():
    # the twin's fully open valve holds 2.9 bar: a device set to trip at 2.5 bar trips on it
    emu = started(Emulator(seed=7, watchdog_ms=400, hard_limit_bar=2.5))
    try:
        _trip_and_latch(emu)
    finally:
        emu.stop()


def _trip_and_latch(emu: Emulator) -> None:
    rig = SerialRig(config(emu, hard_limit=2.5, soft_limit=2.2), PARAMS)
    rig.open()
    rig.arm()
    rig.config = replace(rig.config, soft_limit=10.0)  # a host whose own limit fails: the device still trips
    with pytest.raises(RigError, match="tripped at its hard pressure limit"):
        ticks(rig, OPEN, 4000)
    assert emu.flags & proto.Flag.OVERPRESSURE and not emu.armed and emu.servo_us[0] == 750
    assert emu.stats["overpressure_trips"] == 1
    rig.disarm()
    with pytest.raises(RigError, match="trip is latched"):
        rig.arm()
    rig.close()


@pytest.mark.parametrize("answer", ["in time", "late"])
def test_the_watchdog_closes_the_valves_when_the_host_goes_quiet(answer, monkeypatch):
    emu = started(Emulator(seed=8, watchdog_ms=100))
    rig = SerialRig(config(emu), PARAMS)
    rig.open()
    rig.arm()
    ticks(rig, OPEN, 40)
    assert emu.armed and emu.servo_us[0] > 2000
    rig.read()
    # the clock starts before the last frame is sent (ticks' last sleep may run late on a busy machine: a
    # clock started after it read 88 ms once)
    t_quiet = time.monotonic()
    rig.write(OPEN, 0.005)
    assert wait_for(lambda: not emu.armed, 30.0, poll=0.002)
    closed_after = time.monotonic() - t_quiet
    # never before the 100 ms period (how late on a busy machine is for bench/bench_rig.py to measure)
    assert 0.099 < closed_after < 5.0
    assert emu.servo_us[0] == 750 and emu.flags & proto.Flag.WATCHDOG
    if answer == "late":  # the device's answer to the next command comes after the tick's timeout (a starved host)
        monkeypatch.setattr(SerialRig, "_timeout", property(lambda self: 0.0))
    # either way the host says why the device disarmed: it asks (a DISARM) once the command finds it so
    with pytest.raises(RigError, match="watchdog closed the valves"):
        rig.write(OPEN, 0.005)
    rig.close()
    emu.stop()


def test_a_device_that_disappears_is_a_rig_fault_not_a_hang(emu):
    rig = SerialRig(config(emu), PARAMS)
    rig.open()
    rig.arm()
    ticks(rig, OPEN, 20)
    emu.disconnect()
    t0 = time.monotonic()
    with pytest.raises(RigError, match="device lost|no answer"):
        ticks(rig, OPEN, 200)
    assert time.monotonic() - t0 < 1.0
    with pytest.raises(RigError):
        rig.close()  # the disarm cannot be confirmed (the device closed its valves itself)
    assert not emu.armed
    # back on a new pty: a new rig opens normally
    path = emu.reconnect()
    rig2 = SerialRig(replace(config(emu), port=path), PARAMS)
    rig2.open()
    rig2.arm()
    ticks(rig2, OPEN, 10)
    rig2.close()


def test_corrupted_bytes_are_rejected_and_counted_and_the_loop_goes_on():
    e = started(Emulator(seed=3, corrupt=0.002, watchdog_ms=400))  # one byte in 500 from the host is flipped
    try:
        rig = SerialRig(config(e), PARAMS)
        rig.open()
        rig.arm()
        ticks(rig, OPEN * 0.3, 300)
        for _ in range(20):  # device-side noise, too: garbage frames to the host
            e.inject(bytes([0x05, 0x11, 0x22, 0x33, 0x44, 0x00]))
        ticks(rig, OPEN * 0.3, 50)
        d = rig.describe()
        assert e.stats["rx_errors"] and sum(e.stats["rx_errors"].values()) > 0  # the device counted them
        assert d["device_rx_errors"] > 0
        assert sum(d["link"]["rejected"].values()) >= 20  # the host counted the injected ones
        assert d["link"]["timeouts"] > 0  # the commands the device dropped: no answer, no action
        assert rig.state == "armed" and e.armed
        rig.close()
    finally:
        e.stop()


def test_handshake_refuses_a_mismatched_device(emu):
    with pytest.raises(RigError, match="servo range: the device has 750-2250 us, the configuration 800-2200"):
        SerialRig(config(emu, servo_min_us=800, servo_max_us=2200), PARAMS).open()
    with pytest.raises(RigError, match="the device trips at 3.100 bar, the configuration says 2.4"):
        SerialRig(config(emu, hard_limit=2.4), PARAMS).open()
    link = DeviceLink(emu.device_path, 921600)
    answer = link.request(proto.Hello, 2, timeout=0.5)  # a host of a newer protocol
    assert answer == proto.NackMsg(link.seq, proto.Nack.VERSION)
    link.close()
    with pytest.raises(RigError, match="cannot open the device at /dev/nonexistent"):
        SerialRig(replace(config(emu), port="/dev/nonexistent"), PARAMS).open()
    assert not emu.armed


def test_a_tcp_device_works_the_same():
    e = started(Emulator(seed=5, watchdog_ms=400), tcp=True)
    try:
        assert e.device_path.startswith("socket://127.0.0.1:")
        rig = SerialRig(config(e), PARAMS)
        rig.open()
        rig.arm()
        y = ticks(rig, OPEN * 0.5, 100)
        assert y[L.Y_P1] > 1.1 and e.armed
        rig.close()
        assert not e.armed
    finally:
        e.stop()


def test_a_spy_url_logs_the_traffic(emu, tmp_path):
    log = tmp_path / "traffic.txt"
    rig = SerialRig(replace(config(emu), port=f"spy://{emu.device_path}?file={log}"), PARAMS)
    rig.open()
    rig.arm()
    ticks(rig, OPEN * 0.5, 5)
    rig.close()
    text = log.read_text()
    assert "TX" in text and "RX" in text
