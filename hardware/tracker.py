"""The tip tracker: an EM tracker's 5-DOF sensor (NDI Aurora) or the emulator's stand-in.

A tracker is its own device on its own port. Its backends block (the Aurora answers a poll in
several ms, a TCP stream waits for its next line), so :class:`PolledTracker` runs a backend in a
child process and the control loop only ever reads the newest sample from shared memory: a slow
or dead tracker can never stall a tick; it shows up as a sample that stops getting newer.

Angles (docs/hardware.md, "tracker"): the 5-DOF sensor gives the direction ``d`` of the tip's
axis. In the base frame the manipulator's bending gives ``d = (sin t cos g, sin t sin g, cos t)``
(``t`` = theta, ``g`` = gamma, the bending plane's direction). :class:`PoseEstimator` maps tracker
directions into the base frame (the configured mount rotation, then a tilt correction that makes
the mean direction of the first samples — the straight manipulator at start — the base axis), and
reads theta (signed, in the x-z plane, for a planar rig; the bending angle for a spatial one) and
gamma — only above ``gamma_min_theta`` (0.02 rad) of bending: nearer to straight the azimuth is the
tracker's noise (0.2 deg of noise is 10 deg of azimuth at theta = 0.02), so gamma holds its last value
(0 at start) and is unwrapped only from reliable readings. A 5-DOF sensor cannot tell the plane
orientation phi from the joints' own twist: this reads ``gamma`` as the whole azimuth (phi = gamma).
Rates come from :class:`softpneu.rates.RateEstimator`, updated once per new tracker frame.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import socket
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from softpneu.rates import RateEstimator

from .rig import RigError

__all__ = ["TrackerSample", "TrackerBackend", "StreamTracker", "AuroraTracker", "PolledTracker", "PoseEstimator",
           "make_backend", "mount_rotation"]


@dataclass
class TrackerSample:
    seq: int  # grows by one per frame the backend delivered
    t: float  # time.monotonic() when the host received it
    direction: np.ndarray  # unit vector, tracker frame
    position: np.ndarray  # mm, tracker frame
    ok: bool  # the tool is seen


class TrackerBackend(ABC):
    """One device: ``open``, then ``poll`` blocks until the next frame."""

    @abstractmethod
    def open(self) -> None: ...

    @abstractmethod
    def poll(self) -> tuple[np.ndarray, np.ndarray, bool]:
        """The next frame: (direction, position mm, tool seen). Raises OSError when the device is gone."""

    def close(self) -> None:  # noqa: B027 - optional
        pass


class StreamTracker(TrackerBackend):
    """The emulator's tracker: text lines ``t x y z dx dy dz status`` over TCP (hardware/emulator.py)."""

    def __init__(self, address: str, timeout: float = 2.0) -> None:
        if not address.startswith("tcp://"):
            raise ValueError(f"tracker address must be tcp://host:port, got {address!r}")
        host, _, port = address[len("tcp://"):].rpartition(":")
        self.host, self.port, self.timeout = host, int(port), timeout
        self._sock: socket.socket | None = None
        self._buf = b""

    def open(self) -> None:
        self._sock = socket.create_connection((self.host, self.port), timeout=self.timeout)

    def poll(self) -> tuple[np.ndarray, np.ndarray, bool]:
        assert self._sock is not None
        while b"\n" not in self._buf:
            chunk = self._sock.recv(4096)
            if not chunk:
                raise OSError("the tracker closed its stream")
            self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        parts = line.split()
        if len(parts) != 8:
            raise OSError(f"bad tracker line {line[:80]!r}")
        vals = np.array([float(v) for v in parts[1:7]])
        return vals[3:6], vals[0:3], parts[7] == b"OK"

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class AuroraTracker(TrackerBackend):
    """An NDI Aurora through scikit-surgerynditracker (``pip install 'softpneu[aurora]'``).

    The 5-DOF tool's pose comes as a 4x4 matrix; its z column is the sensor axis.
    """

    def __init__(self, port: str = "") -> None:
        self.port = port
        self._t = None

    def open(self) -> None:
        try:
            from sksurgerynditracker.nditracker import NDITracker
        except ImportError as exc:
            raise RigError("the Aurora tracker needs scikit-surgerynditracker: pip install 'softpneu[aurora]'") \
                from exc
        settings = {"tracker type": "aurora", "use quaternions": False}
        if self.port:
            settings["serial port"] = self.port
        self._t = NDITracker(settings)
        self._t.start_tracking()

    def poll(self) -> tuple[np.ndarray, np.ndarray, bool]:
        assert self._t is not None
        _ports, _ts, _frames, tracking, _quality = self._t.get_frame()
        m = np.asarray(tracking[0], float)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            return np.array([0.0, 0.0, 1.0]), np.zeros(3), False
        return m[:3, 2] / np.linalg.norm(m[:3, 2]), m[:3, 3], True

    def close(self) -> None:
        if self._t is not None:
            self._t.stop_tracking()
            self._t.close()
            self._t = None


def make_backend(kind: str, address: str) -> TrackerBackend:
    if kind == "stream":
        return StreamTracker(address)
    if kind == "aurora":
        return AuroraTracker(address)
    raise ValueError(f"no tracker backend {kind!r}")


# --- the polling process --------------------------------------------------------------------------
# shared layout: [write count (odd while writing), seq, t, dx, dy, dz, x, y, z, ok, error]
_NSLOT = 11


def _poll_main(kind: str, address: str, shared, stop, parent: int) -> None:
    """The child process: poll the backend forever, publish each frame (a seqlock on slot 0)."""
    backend = make_backend(kind, address)
    seq = 0
    try:
        backend.open()
        while not stop.is_set() and os.getppid() == parent:
            d, p, ok = backend.poll()
            seq += 1
            shared[0] += 1
            shared[1:10] = [seq, time.monotonic(), *d, *p, 1.0 if ok else 0.0]
            shared[0] += 1
    except Exception:  # noqa: BLE001 - the parent sees the error slot and the frames stop
        shared[10] = 1.0
    finally:
        backend.close()


class PolledTracker:
    """A tracker backend in its own process; :meth:`newest` never blocks."""

    def __init__(self, kind: str, address: str) -> None:
        self.kind, self.address = kind, address
        ctx = mp.get_context("spawn")  # no fork of a process that runs threads
        self._shared = ctx.RawArray("d", _NSLOT)
        self._stop = ctx.Event()
        self._proc = ctx.Process(target=_poll_main, args=(kind, address, self._shared, self._stop, os.getpid()),
                                 daemon=True, name=f"tracker-{kind}")
        self._last: TrackerSample | None = None

    def open(self, first_frame_timeout: float = 5.0) -> None:
        self._proc.start()
        deadline = time.monotonic() + first_frame_timeout
        while self.newest() is None:
            if self._shared[10] or not self._proc.is_alive():
                raise RigError(f"the {self.kind} tracker at {self.address or 'its port'} failed to start")
            if time.monotonic() > deadline:
                raise RigError(f"no frame from the {self.kind} tracker within {first_frame_timeout:g} s")
            time.sleep(0.005)

    @property
    def failed(self) -> bool:
        return bool(self._shared[10]) or not self._proc.is_alive()

    def newest(self) -> TrackerSample | None:
        """The newest frame (None before the first). A read that keeps meeting the writer mid-frame
        (it was descheduled while writing) returns the previous frame: never a torn one."""
        s = self._shared
        for _ in range(50):
            w = s[0]
            if int(w) % 2:
                continue
            vals = list(s[1:10])
            if s[0] == w:
                if vals[0] > 0:
                    self._last = TrackerSample(int(vals[0]), vals[1], np.array(vals[2:5]), np.array(vals[5:8]),
                                               vals[8] > 0.5)
                break
        return self._last

    def close(self) -> None:
        self._stop.set()
        if self._proc.is_alive():
            self._proc.join(1.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(1.0)


def mount_rotation(euler_deg: tuple[float, float, float]) -> np.ndarray:
    """Rotation base -> tracker frame ``R = Rz(a) Ry(b) Rx(c)`` for ``(a, b, c)`` in degrees (the
    emulator's ``tracker_mount`` convention)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("ZYX", euler_deg, degrees=True).as_matrix()


class PoseEstimator:
    """theta, gamma and their rates from tracker directions (see the module docstring)."""

    def __init__(self, spatial: bool, rate_hz: float, cutoff_hz: float, mount: np.ndarray | None = None,
                 zero_samples: int = 10, gamma_min_theta: float = 0.02) -> None:
        self.spatial = spatial
        # below this bending (rad; ~6x the Aurora's 0.2 deg noise) gamma is not read: it is held
        self.gamma_min_theta = gamma_min_theta
        self.to_base = np.eye(3) if mount is None else np.asarray(mount, float).T
        self.zero_samples = zero_samples
        self._zero: list[np.ndarray] = []
        self._tilt = np.eye(3)
        self.rates = RateEstimator(cutoff_hz, 1.0 / rate_hz, channels=2)
        self.pose = np.zeros(4)  # theta, gamma, theta', gamma'
        self.last_seq = 0

    @property
    def zeroed(self) -> bool:
        return len(self._zero) >= self.zero_samples

    def update(self, sample: TrackerSample) -> bool:
        """Take a sample if it is new; returns True when the pose changed."""
        if sample.seq == self.last_seq or not sample.ok:
            return False
        self.last_seq = sample.seq
        d = self.to_base @ sample.direction
        if not self.zeroed:
            self._zero.append(d)
            if self.zeroed:
                self._tilt = _align(np.mean(self._zero, axis=0), np.array([0.0, 0.0, 1.0]))
            return False
        d = self._tilt @ d
        d /= np.linalg.norm(d)
        if self.spatial:
            theta = math.acos(max(-1.0, min(1.0, d[2])))
            if theta > self.gamma_min_theta:
                gamma = math.atan2(d[1], d[0])
                gamma = self.pose[1] + (gamma - self.pose[1] + math.pi) % (2 * math.pi) - math.pi  # unwrap
            else:  # nearly straight: the azimuth is the tracker's noise; hold the last reliable one
                gamma = self.pose[1]
        else:
            theta, gamma = math.atan2(d[0], d[2]), 0.0
        rates = self.rates.update(np.array([theta, gamma]))
        self.pose[:] = theta, gamma, rates[0], rates[1]
        return True


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector direction ``a`` onto ``b``."""
    a = a / np.linalg.norm(a)
    v = np.cross(a, b)
    c = float(a @ b)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)
