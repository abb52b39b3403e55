"""The tip tracker (hardware/tracker.py): angles from 5-DOF directions, the polling process."""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest
from livesupport import wait_for

from softpneu.hardware.tracker import PolledTracker, PoseEstimator, TrackerSample, mount_rotation


def _direction(theta: float, gamma: float) -> np.ndarray:
    return np.array([math.sin(theta) * math.cos(gamma), math.sin(theta) * math.sin(gamma), math.cos(theta)])


def _feed(est: PoseEstimator, dirs, start_seq: int = 1) -> int:
    seq = start_seq
    for d in dirs:
        est.update(TrackerSample(seq, time.monotonic(), d, np.zeros(3), True))
        seq += 1
    return seq


@pytest.mark.parametrize("spatial", [False, True])
def test_angles_are_recovered_through_the_mount_and_a_tilted_start(spatial):
    mount = mount_rotation((20.0, -35.0, 110.0))
    tilt = mount_rotation((0.0, -0.8, 1.5))  # tilted 1.7 deg off the mount's axis (no twist about it)
    est = PoseEstimator(spatial, rate_hz=40.0, cutoff_hz=6.0, mount=mount, zero_samples=10)
    seq = _feed(est, [mount @ tilt @ _direction(0.0, 0.0)] * 10)
    assert est.zeroed
    for theta, gamma in [(0.3, 0.0), (-0.25, 0.0)] if not spatial else [(0.4, 0.7), (0.2, -2.0)]:
        seq = _feed(est, [mount @ tilt @ _direction(theta, gamma)], seq)
        assert est.pose[0] == pytest.approx(theta, abs=2e-3)  # the tilt correction is the minimal rotation
        if spatial:
            assert est.pose[1] == pytest.approx(gamma, abs=5e-3)


def test_rates_follow_a_ramp_and_stale_or_invisible_frames_are_ignored():
    est = PoseEstimator(False, rate_hz=40.0, cutoff_hz=6.0, zero_samples=5)
    seq = _feed(est, [_direction(0.0, 0.0)] * 5)
    for k in range(80):  # 0.5 rad/s for 2 s
        seq = _feed(est, [_direction(0.5 * (k + 1) / 40.0, 0.0)], seq)
    assert est.pose[2] == pytest.approx(0.5, rel=0.02)
    before = est.pose.copy()
    assert not est.update(TrackerSample(seq - 1, 0.0, _direction(0.9, 0.0), np.zeros(3), True))  # same seq
    assert not est.update(TrackerSample(seq, 0.0, _direction(0.9, 0.0), np.zeros(3), False))  # tool not seen
    assert np.array_equal(est.pose, before)


class _LineServer:
    """A tracker stream on loopback that sends ``lines`` frames, then keeps the connection silent."""

    def __init__(self, lines: int, rate: float = 40.0) -> None:
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(1)
        self.port = self.sock.getsockname()[1]
        self.lines, self.rate = lines, rate
        self.done = threading.Event()
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        with self.sock:
            conn, _ = self.sock.accept()
        with conn:
            for k in range(self.lines):
                d = _direction(0.01 * k, 0.0)
                conn.sendall(f"{k / self.rate:.4f} 0 0 30 {d[0]:.6f} {d[1]:.6f} {d[2]:.6f} OK\n".encode())
                time.sleep(1.0 / self.rate)
            # held open until the test ends: a closed stream makes the tracker reconnect, maybe to another test's port
            self.done.wait(300)


def test_the_polling_process_never_blocks_the_reader_when_the_tracker_stalls():
    server = _LineServer(lines=8)
    tr = PolledTracker("stream", f"tcp://127.0.0.1:{server.port}")
    try:
        tr.open()
        # the 8 frames are sent, then the stream goes silent
        assert wait_for(lambda: (s := tr.newest()) is not None and s.seq == 8, 60.0)
        last = tr.newest()
        assert last.direction == pytest.approx(_direction(0.07, 0.0), abs=1e-5)
        t0 = time.perf_counter()
        for _ in range(1000):
            s = tr.newest()
        per_read = (time.perf_counter() - t0) / 1000
        # the silent device never blocks a tick: a blocked read would wait out the stream's timeout (0.5 s)
        assert s.seq == 8 and per_read < 0.05
        # ...and the reader can see how old the frame is: it ages while nothing new comes
        assert wait_for(lambda: time.monotonic() - tr.newest().t > 0.2, 60.0)
        assert tr.newest().seq == 8
    finally:
        server.done.set()
        tr.close()


def test_a_tracker_that_cannot_connect_fails_open_with_a_message():
    from softpneu.hardware.rig import RigError

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens here once closed
    tr = PolledTracker("stream", f"tcp://127.0.0.1:{port}")
    with pytest.raises(RigError, match="failed to start|no frame"):
        tr.open(first_frame_timeout=5.0)
    tr.close()


def test_gamma_does_not_wind_up_on_noise_near_the_straight_pose():
    rng = np.random.default_rng(4)
    est = PoseEstimator(True, rate_hz=40.0, cutoff_hz=6.0, zero_samples=5)
    seq = _feed(est, [_direction(0.0, 0.0)] * 5)
    # nearly straight: the azimuth of the noise goes all the way round, many times
    seq = _feed(est, [_direction(0.004, g) for g in rng.uniform(-math.pi, math.pi, 400)], seq)
    assert est.pose[1] == 0.0
    # then a real bend: gamma is its azimuth, not that plus whole turns
    seq = _feed(est, [_direction(0.05 * k / 20, 0.7) for k in range(1, 21)], seq)
    assert est.pose[1] == pytest.approx(0.7, abs=1e-6)
    _feed(est, [_direction(0.3, 0.7 - 2 * math.pi)], seq)  # the same direction, read continuously
    assert est.pose[1] == pytest.approx(0.7, abs=1e-6)
