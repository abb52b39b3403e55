"""The device emulator (hardware/emulator.py) over a real pty and over TCP, with hardware/protocol.py.

Every test talks to the emulator the way the host does: pyserial's ``serial_for_url`` on the pty
slave path or on ``socket://127.0.0.1:PORT``, frames from :mod:`softpneu.hardware.protocol`.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import serial
from livesupport import wait_for

from softpneu.hardware import protocol as P
from softpneu.hardware.emulator import DeviceLogic, Emulator, EmulatorError

ROOT = Path(__file__).resolve().parents[1]
OPEN_US, CLOSED_US = 2250, 750


class Host:
    """A minimal host: one request, one answer matched by its sequence number."""

    def __init__(self, url: str) -> None:
        self.port = serial.serial_for_url(url, baudrate=921600, timeout=0.05)
        self.dec = P.Decoder()
        self.seq = 0
        self.pending: list[P.Message] = []

    def send(self, msg_type, *args) -> int:
        self.seq = (self.seq + 1) & 0xFFFF
        self.port.write(P.encode(msg_type(self.seq, *args)))
        return self.seq

    def answer(self, seq: int, timeout: float = 1.0) -> P.Message | None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for i, m in enumerate(self.pending):
                if m.seq == seq:
                    return self.pending.pop(i)
            data = self.port.read(self.port.in_waiting or 1)
            self.pending += self.dec.feed(data)
        return None

    def ask(self, msg_type, *args, timeout: float = 1.0) -> P.Message | None:
        return self.answer(self.send(msg_type, *args), timeout)

    def close(self) -> None:
        # pyserial's socket:// close() shuts the socket down before closing it and skips the close
        # when the peer is gone (ENOTCONN): close the socket ourselves so that nothing leaks
        sock = getattr(self.port, "_socket", None)
        self.port.close()
        if sock is not None:
            sock.close()


@pytest.fixture
def emu():
    with Emulator(seed=7) as e:
        yield e


@pytest.fixture
def host(emu):
    h = Host(emu.start_pty())
    yield h
    h.close()


@pytest.mark.realtime
def test_handshake_reports_the_configuration(host, emu):
    info = host.ask(P.Hello)
    assert isinstance(info, P.Info)
    assert info.protocol == P.PROTOCOL_VERSION
    assert info.firmware == (1, 0, 0) and info.board_id == 0x1768_0001
    assert (info.watchdog_ms, info.channels, info.servo_min_us, info.servo_max_us) == (100, 1, 750, 2250)
    # hard limit 3.1 bar absolute (the twin's ceiling, docs/experiments.md) = 2.1 bar gauge through
    # offset 2000 + 30000 counts/bar
    assert info.hard_limit_counts == 2000 + 63000 == emu.hard_limit_counts
    assert emu.counts_to_pressure(info.hard_limit_counts) == pytest.approx(3.1)
    nack = host.ask(P.Hello, 2)
    assert isinstance(nack, P.NackMsg) and nack.reason == P.Nack.VERSION


@pytest.mark.realtime
def test_boot_is_safe_until_armed(host, emu):
    st = host.ask(P.Disarm)
    assert isinstance(st, P.State)
    assert st.flags & P.Flag.BOOT and not st.armed and st.servo_us == (CLOSED_US,)
    assert st.pressure_counts[0] == pytest.approx(2000, abs=30)  # atmospheric: the sensor's offset
    nack = host.ask(P.Command, (OPEN_US,))
    assert isinstance(nack, P.NackMsg) and nack.reason == P.Nack.NOT_ARMED
    assert emu.servo_us == (CLOSED_US,) and not emu.armed
    assert emu.stats["nacks"] == {"NOT_ARMED": 1}


@pytest.fixture
def slow_watchdog_host():
    """A host on an emulator with a 1 s watchdog: a loaded machine cannot trip it mid-test."""
    with Emulator(seed=7, watchdog_ms=1000) as e:
        h = Host(e.start_pty())
        yield h, e
        h.close()


@pytest.mark.realtime
def test_arm_and_commands_open_the_valve_and_the_pressure_rises(slow_watchdog_host):
    host, emu = slow_watchdog_host
    st = host.ask(P.Arm)
    assert st.armed and not st.flags & P.Flag.BOOT
    # out of range, wrong channel count: refused, not acted on
    assert host.ask(P.Command, (OPEN_US + 1,)).reason == P.Nack.RANGE
    assert host.ask(P.Command, (OPEN_US, OPEN_US)).reason == P.Nack.RANGE
    assert emu.servo_us == (CLOSED_US,)
    first = st = host.ask(P.Command, (OPEN_US,))
    # command until the servo is well open (it slews the full range in 0.7 s) and the chamber has filled a
    # little (the twin's valve takes seconds); the device's clock, not ours
    deadline = time.monotonic() + 60.0
    # (the reading must also pass 1.12 bar: a rise of 3000 counts from a first reading just under 1 bar
    # stopped at 1.0989 once, below the 1.1 asserted next)
    while (emu.servo_position[0] <= 0.3 or st.pressure_counts[0] <= first.pressure_counts[0] + 3000
           or emu.counts_to_pressure(st.pressure_counts[0]) <= 1.12) and time.monotonic() < deadline:
        st = host.ask(P.Command, (OPEN_US,))
        assert isinstance(st, P.State) and st.armed and st.servo_us == (OPEN_US,)
        time.sleep(0.005)
    assert emu.servo_position[0] > 0.3  # the servo slews towards the open end
    assert st.pressure_counts[0] > first.pressure_counts[0] + 3000  # > 0.1 bar of rise
    # the reading follows the transfer; the pressure only rises while the valve opens
    assert 1.1 < emu.counts_to_pressure(st.pressure_counts[0]) <= emu.pressures_bar[0] + 0.02
    assert st.t_us > first.t_us  # the round trip's latency is measured in bench/bench_rig.py, not here


@pytest.mark.realtime
def test_watchdog_closes_the_valves_when_commands_stop(host, emu):
    host.ask(P.Arm)
    for _ in range(10):
        time.sleep(0.01)
        assert host.ask(P.Command, (OPEN_US,)).armed
    t_last = time.monotonic()  # the device received the last frame just before its answer
    while not emu.flags & P.Flag.WATCHDOG and time.monotonic() - t_last < 30.0:
        time.sleep(0.002)
    delay = time.monotonic() - t_last
    assert emu.flags & P.Flag.WATCHDOG
    # never before the 100 ms period; how late a busy machine lets it be is bench_rig's to measure
    assert 0.095 < delay < 5.0, delay
    assert emu.servo_us == (CLOSED_US,) and not emu.armed
    assert [e.what for e in emu.events if e.what in ("watchdog", "disarm")] == ["watchdog", "disarm"]
    assert emu.stats["watchdog_trips"] == 1
    st = host.ask(P.Disarm)
    assert st.flags & P.Flag.WATCHDOG and not st.armed and st.servo_us == (CLOSED_US,)
    assert host.ask(P.Command, (OPEN_US,)).reason == P.Nack.NOT_ARMED
    st = host.ask(P.Arm)  # the next ARM clears the flag
    assert st.armed and not st.flags & P.Flag.WATCHDOG


@pytest.mark.realtime
def test_overpressure_trips_latches_and_clears_below_the_limit_over_tcp():
    with Emulator(seed=3, hard_limit_bar=1.5) as emu:
        port = emu.start_tcp()
        host = Host(f"socket://127.0.0.1:{port}")
        try:
            emu.exhaust_blocked = True  # the trip's pressure then stays above the limit however slow the test
            assert host.ask(P.Arm).armed
            t_end = time.monotonic() + 30.0
            while time.monotonic() < t_end:
                ans = host.ask(P.Command, (OPEN_US,))
                if not isinstance(ans, P.State):
                    break
                time.sleep(0.01)
            assert isinstance(ans, P.NackMsg) and ans.reason == P.Nack.NOT_ARMED  # tripped, disarmed
            st = host.ask(P.Disarm)
            assert st.flags & P.Flag.OVERPRESSURE and st.servo_us == (CLOSED_US,)
            assert max(st.pressure_counts) >= emu.hard_limit_counts - 200
            assert emu.stats["overpressure_trips"] == 1
            assert host.ask(P.Arm).reason == P.Nack.TRIPPED
            assert host.ask(P.ClearFault).reason == P.Nack.STILL_HIGH  # the chamber cannot vent
            emu.exhaust_blocked = False
            t_end = time.monotonic() + 30.0
            while emu.pressures_bar[0] > 1.45 and time.monotonic() < t_end:
                time.sleep(0.005)
            st = host.ask(P.Disarm)
            assert st.flags & P.Flag.OVERPRESSURE  # still latched below the limit
            assert host.ask(P.Arm).reason == P.Nack.TRIPPED
            st = host.ask(P.ClearFault)
            assert isinstance(st, P.State) and not st.flags & P.Flag.OVERPRESSURE
            assert host.ask(P.Arm).armed
            assert [e.what for e in emu.events if e.what in ("trip", "clear_fault")] == ["trip", "clear_fault"]
        finally:
            host.close()


@pytest.mark.realtime
def test_corrupt_bytes_are_counted_and_good_frames_still_answered():
    with Emulator(seed=11, corrupt=0.01) as emu:
        host = Host(emu.start_pty())
        try:
            answered = 0
            n = 300
            for _ in range(n):
                ans = host.ask(P.Hello, timeout=0.5)  # a lost frame costs its timeout: generous, not slow
                answered += isinstance(ans, P.Info)
            st = None
            for _ in range(20):  # one clean-enough STATE to read the device's counter
                st = host.ask(P.Disarm, timeout=0.5)
                if isinstance(st, P.State):
                    break
            assert isinstance(st, P.State)
            rejected = sum(emu.stats["rx_errors"].values())
            # a 7-byte frame survives 1 % noise per byte with probability ~0.93
            assert 0.8 * n < answered < n
            assert rejected >= 5 and st.rx_errors >= 5
            assert emu.stats["rx_frames"] >= answered
        finally:
            host.close()


@pytest.mark.realtime
def test_shared_vectors_bad_frames_are_rejected_and_crc_intact_ones_nacked(host, emu):
    before = 0
    for line in P.VECTORS.read_text().splitlines():
        if line.startswith("#") or "ERROR" not in line:
            continue
        _, frame, expected = (s.strip() for s in line.split("|"))
        host.port.write(bytes.fromhex(frame))
        before += 1
    got: list = []  # the answers to the CRC-intact ones (5 NACKs), however long a busy machine takes

    def five_answers() -> bool:
        got.extend(host.dec.feed(host.port.read(host.port.in_waiting or 1)))
        return len(got) >= 5

    assert wait_for(five_answers, 30.0, 0.0), got
    st = host.ask(P.Disarm)
    assert st.rx_errors == before == sum(emu.stats["rx_errors"].values())
    assert emu.stats["rx_frames"] == 1 and not emu.armed
    # CRC intact: type, length, value (channel count) errors answered so the host need not time out
    assert sorted(m.reason for m in got) == sorted(
        [P.Nack.TYPE, P.Nack.LENGTH, P.Nack.LENGTH, P.Nack.RANGE, P.Nack.RANGE])
    assert all(isinstance(m, P.NackMsg) for m in got)


@pytest.mark.realtime
def test_device_side_noise_is_rejected_by_the_host(host, emu):
    emu.inject(b"\x13\x37\xff\x00garbage\x00")
    assert isinstance(host.ask(P.Hello), P.Info)
    assert host.dec.rejected == 2


@pytest.mark.realtime
def test_disconnect_makes_the_host_read_fail_and_reconnect_reboots(host, emu):
    assert host.ask(P.Arm).armed
    emu.disconnect()
    assert not emu.armed and emu.servo_us == (CLOSED_US,)
    with pytest.raises(serial.SerialException):
        for _ in range(20):
            host.port.write(P.encode(P.Hello(1)))
            host.port.read(1)
    host.close()
    path = emu.reconnect()
    assert path.startswith("/dev/") and os.path.exists(path)
    h2 = Host(path)
    try:
        st = h2.ask(P.Disarm)
        assert st.flags & P.Flag.BOOT and st.rx_errors == 0
        assert isinstance(h2.ask(P.Hello), P.Info)
    finally:
        h2.close()
    assert [e.what for e in emu.events].count("connect") == 2


@pytest.mark.realtime
def test_tcp_disconnect_and_reconnect_on_the_same_port():
    with Emulator(seed=1) as emu:
        port = emu.start_tcp()
        h = Host(f"socket://127.0.0.1:{port}")
        assert isinstance(h.ask(P.Hello), P.Info)
        emu.disconnect()
        with pytest.raises(serial.SerialException):
            for _ in range(20):
                h.port.write(P.encode(P.Hello(1)))
                h.port.read(1)
        h.close()
        assert emu.reconnect() == f"socket://127.0.0.1:{port}"
        h = Host(f"socket://127.0.0.1:{port}")
        assert isinstance(h.ask(P.Hello), P.Info)
        h.close()


def _tracker_lines(port: int, count: int, timeout: float = 60.0) -> list[list[str]]:
    """The first ``count`` whole lines of the tracker stream (fails after ``timeout`` s without them)."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        buf = b""
        deadline = time.monotonic() + timeout
        while buf.count(b"\n") < count:
            assert time.monotonic() < deadline, f"fewer than {count} tracker lines in {timeout} s: {buf!r}"
            buf += s.recv(65536)
    return [ln.split() for ln in buf.decode().splitlines()[:count]]


@pytest.mark.realtime
def test_tracker_stream_rate_noise_and_format():
    with Emulator(seed=5) as emu:
        port = emu.start_tracker()
        rows = _tracker_lines(port, 54)  # 1.3 s of the 40 Hz stream
        rows = rows[2:]  # the first frames may come before the pace settles
        assert all(len(r) == 8 and r[7] == "OK" for r in rows)
        v = np.array([[float(x) for x in r[:7]] for r in rows])
        t = v[:, 0]
        rate = (len(t) - 1) / (t[-1] - t[0])
        assert rate == pytest.approx(40.0, rel=0.1)  # ~40.0 on an idle machine
        d = v[:, 4:7]
        assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)
        # at rest (straight) the axis is +z; each tilt component carries 0.2 deg RMS
        noise_deg = np.degrees(np.sqrt(np.mean(d[:, :2] ** 2)))
        assert 0.15 < noise_deg < 0.26, noise_deg
        assert np.allclose(v[:, 1:4], 1000 * emu.params.l_T * d, atol=1e-3)
        emu.tracker_visible = False
        rows = _tracker_lines(port, 6)[1:]  # the first may have been composed before the marker went
        assert rows and all(r[7] == "MISSING" and math.isnan(float(r[1])) for r in rows)


@pytest.mark.realtime
def test_tracker_follows_the_bending_in_the_mount_frame():
    with Emulator("prototype", True, seed=2, tracker_noise_deg=0.0, tracker_mount=(0.0, 90.0, 0.0),
                  watchdog_ms=1000) as emu:
        port = emu.start_tracker()
        rows = _tracker_lines(port, 3)
        d = np.array([float(x) for x in rows[-1][4:7]])
        assert d == pytest.approx([1.0, 0.0, 0.0], abs=1e-6)  # Ry(90) takes the rest axis +z to +x
        host = Host(emu.start_pty())
        try:
            assert host.ask(P.Hello).channels == 2  # spatial: two chambers
            assert host.ask(P.Arm).armed
            # the twin's valves fill a chamber over seconds (docs/experiments.md): command until it bends
            deadline = time.monotonic() + 30.0
            while emu.pose[0] <= 0.03 and time.monotonic() < deadline:
                host.ask(P.Command, (OPEN_US, 1200))
                time.sleep(0.01)
            theta, gamma = emu.pose
            row = emu.tracker_line().split()  # the stream's line, microseconds later
            assert theta > 0.02
            d_base = np.array([np.sin(theta) * np.cos(gamma), np.sin(theta) * np.sin(gamma), np.cos(theta)])
            d = np.array([float(x) for x in row[4:7]])
            # R = Ry(90): base (x, y, z) -> tracker (z, y, -x)
            assert d == pytest.approx([d_base[2], d_base[1], -d_base[0]], abs=1e-3)
            assert abs(gamma) > 0.05  # chamber 1 more open than chamber 2: the bending plane turns
        finally:
            host.close()


@pytest.mark.realtime
def test_cli_prints_the_path_and_answers_a_hello():
    proc = subprocess.Popen([sys.executable, "-m", "softpneu.hardware.emulator", "--pty", "--seed", "1"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        dev = proc.stdout.readline().split()
        trk = proc.stdout.readline().split()
        assert dev[0] == "device" and dev[1].startswith("/dev/")
        assert trk[0] == "tracker" and trk[1].startswith("tcp://127.0.0.1:")
        h = Host(dev[1])
        try:
            assert isinstance(h.ask(P.Hello, timeout=2.0), P.Info)
        finally:
            h.close()
        tport = int(trk[1].rsplit(":", 1)[1])
        assert len(_tracker_lines(tport, 2)) == 2  # the stream runs (however busy the machine)
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err


@pytest.mark.parametrize(("args", "flag"), [
    (["--corrupt", "2"], "--corrupt"), (["--watchdog-ms", "0"], "--watchdog-ms"), (["--preset", "nope"], "--preset"),
    (["--hard-limit", "x"], "--hard-limit"), (["--bogus"], "--bogus"), (["--tcp", "70000"], "--tcp"),
    (["--set", "k=-1"], "--set"), (["--set", "k"], "--set"), (["--set", "=1"], "--set")])
def test_cli_bad_flags_exit_2_with_one_line_naming_the_flag(args, flag, capsys):
    from softpneu.hardware.emulator import main
    with pytest.raises(SystemExit) as e:
        main(args)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and flag in err[0], err


def test_constructor_validates_and_names_the_argument():
    with pytest.raises(EmulatorError) as e:
        Emulator(watchdog_ms=0)
    assert e.value.field == "watchdog_ms"
    with pytest.raises(EmulatorError) as e:
        Emulator("paper-sim")
    assert e.value.field == "preset"
    with pytest.raises(EmulatorError) as e:
        Emulator(params_overrides={"k": -1.0})
    assert e.value.field == "params_overrides.k"


def test_device_logic_without_io():
    """The firmware's state machine on a fake clock (mirrors the C++ host tests)."""
    events = []
    d = DeviceLogic(2, hard_limit_counts=40000, on_event=lambda w, s: events.append(w))

    def ask(msg):
        ans, _ = d.handle(P.encode(msg)[:-1])
        return P.decode(ans[:-1])

    d.poll(0, [2000, 2000])
    assert d.flags == P.Flag.BOOT and d.servo_us == [750, 750]
    assert ask(P.Command(1, (1000, 1000))).reason == P.Nack.NOT_ARMED
    assert ask(P.Arm(2)).flags == P.Flag.ARMED
    assert ask(P.Command(3, (1000, 2250))).servo_us == (1000, 2250)
    d.poll(99_000, [2000, 2000])
    assert d.armed
    d.poll(100_000, [2000, 2000])
    assert not d.armed and d.flags == P.Flag.WATCHDOG and d.servo_us == [750, 750]
    assert ask(P.Arm(4)).armed
    d.poll(110_000, [2000, 40000])
    assert d.flags == P.Flag.OVERPRESSURE and d.servo_us == [750, 750]
    assert ask(P.Arm(5)).reason == P.Nack.TRIPPED
    assert ask(P.ClearFault(6)).reason == P.Nack.STILL_HIGH
    d.poll(120_000, [2000, 39999])
    assert ask(P.ClearFault(7)).flags == 0
    d.poll(130_000, [2000, 0])  # a dead sensor: flagged, no arming while it lasts
    assert d.flags & P.Flag.SENSOR_FAULT and ask(P.Arm(8)).reason == P.Nack.TRIPPED
    d.poll(140_000, [2000, 2000])
    assert ask(P.Arm(9)).armed
    # a frame after a long silence finds the device disarmed, even without a poll in between
    ans, _ = d.handle(P.encode(P.Command(10, (1000, 1000)))[:-1], 400_000)
    assert P.decode(ans[:-1]).reason == P.Nack.NOT_ARMED and d.flags & P.Flag.WATCHDOG
    assert events == ["boot", "arm", "watchdog", "disarm", "arm", "trip", "disarm", "clear_fault", "sensor_fault",
                      "arm", "watchdog", "disarm"]


@pytest.mark.realtime
def test_closed_pulse_is_configurable_and_shuts_the_valve():
    with Emulator(seed=4, servo_closed_us=900, watchdog_ms=1000) as emu:
        host = Host(emu.start_pty())
        try:
            st = host.ask(P.Disarm)
            assert st.servo_us == (900,) and emu.servo_us == (900,)
            assert host.ask(P.Arm).armed
            host.ask(P.Command, (800,))  # inside the range, below the closed pulse: still shut
            time.sleep(0.05)
            assert emu.servo_position == (0.0,) and emu.pressures_bar[0] == pytest.approx(1.0, abs=1e-6)
            host.ask(P.Command, (2250,))
            assert wait_for(lambda: emu.servo_position[0] > 0.03, 30.0)
            assert host.ask(P.Disarm).servo_us == (900,)
        finally:
            host.close()
