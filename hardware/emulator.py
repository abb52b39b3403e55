"""A stand-in for the rig's microcontroller (and the tracker) that speaks the wire protocol.

The emulator answers the exact protocol of :mod:`softpneu.hardware.protocol` on a pty (``start_pty``, the
slave path such as ``/dev/pts/5`` is what the host opens) or on a TCP port of 127.0.0.1
(``start_tcp``, the host opens ``socket://127.0.0.1:PORT``). Behind it runs the softpneu plant on
the wall clock: preset ``prototype`` by default (servo needle valves, orifice exhausts), planar (one
chamber) or spatial (two chambers).

Device behaviour
    :class:`DeviceLogic` mirrors the firmware's ``Device`` class (``hardware/firmware/core/device.cpp``);
    both follow the one behaviour description in ``hardware/firmware/README.md`` (boot safe until ARM,
    COMMAND only when armed, pulse range and channel count checks, the communication watchdog, the
    latched over-pressure trip, CLEAR_FAULT, rx_errors, the version NACK).

Actuators and sensors
    A COMMAND's pulse width per channel sets the servo's target position
    ``s* = (us - servo_closed_us) / (servo_max_us - servo_closed_us)`` clipped to [0, 1] (with the
    default ``servo_closed_us = servo_min_us``: ``(us - 750) / 1500``); the servo moves towards it
    with the model's slew limit and dead band (:func:`softpneu.pneumatics.servo_move`) and its
    position is the plant's valve input (``uin[ch] = s``, as :func:`softpneu.plant.actuate` does for
    the servo actuator). A closed valve is the pulse ``servo_closed_us`` (``servo_min_us`` unless
    given). The pressure sensor (MPX2200GP through its amplifier into the ADC) reads
    ``counts = counts_offset + counts_per_bar * (P - Patm + noise)``, rounded and clipped to
    ``0..65535``, with Gaussian ``noise`` of ``pressure_noise_bar`` RMS on each reported reading (the
    firmware's median of several ADC samples). The host's inverse is ``P = Patm + (counts -
    counts_offset) / counts_per_bar`` (bar, absolute). The hard limit ``hard_limit_bar`` (absolute) is
    converted with the same transfer to the ``hard_limit_counts`` reported in INFO.

Time
    One clock, seconds since the emulator was created: the device time of ``STATE.t_us`` (mod 2^32)
    and the tracker's ``t_s``. The plant is advanced in steps of at most 1 ms up to "now" whenever a
    frame arrives and at least every 2 ms by the device thread. If the OS does not run that thread
    for more than 10 ms (a loaded machine), the communication watchdog's clock is held for that
    stall, so that the emulator's own stall does not trip it (``stats["stalls"]``,
    ``stats["max_stall_ms"]`` count them); a real microcontroller does not stall.

Tracker stream (the Aurora's stand-in, :meth:`Emulator.start_tracker`)
    A TCP server on 127.0.0.1; every connected client receives one text line per frame at
    ``tracker_rate`` Hz::

        <t_s> <x_mm> <y_mm> <z_mm> <dx> <dy> <dz> <status>\\n

    ``t_s`` is the device time in seconds; ``x, y, z`` the tip sensor's position (mm) and
    ``dx, dy, dz`` the unit direction of its axis, both in the TRACKER frame; ``status`` is ``OK`` or
    ``MISSING`` (then the six numbers are ``nan``; set :attr:`Emulator.tracker_visible` to False to
    take the tool out of the field). In the base frame the direction is
    ``d = (sin(theta) cos(gamma), sin(theta) sin(gamma), cos(theta))`` with ``theta, gamma`` from
    :func:`softpneu.plant.measure` (planar: ``gamma = 0``), plus angular noise: two independent
    Gaussian tilts of ``tracker_noise_deg`` RMS about two axes perpendicular to ``d`` (so ``theta``
    carries ``tracker_noise_deg`` RMS of noise; the total angular error is ``sqrt(2)`` times that).
    The position is ``origin + l_T * d`` (mm, ``l_T`` of the preset). Both are then rotated into the
    tracker frame by the mount rotation ``R = Rz(a) Ry(b) Rx(c)`` for ``tracker_mount = (a, b, c)``
    (degrees) and offset by ``tracker_origin_mm``: ``p_tracker = tracker_origin_mm + R p_base``,
    ``d_tracker = R d``.

Faults for tests
    ``corrupt`` flips one random bit of each byte from the host with that probability (line noise);
    :meth:`Emulator.inject` sends raw bytes to the host; :meth:`Emulator.disconnect` makes the device
    disappear (pty master or TCP socket closed) and :meth:`Emulator.reconnect` brings it back,
    rebooted (flags BOOT, disarmed, counters zero), on a new pty or the same TCP port.

Command line::

    python -m softpneu.hardware.emulator [--pty | --tcp PORT] [--tracker-port PORT] [--preset NAME] [--spatial]
        [--watchdog-ms N] [--hard-limit BAR] [--corrupt P] [--seed N] [--set PARAM=VALUE ...] [--nice N]

prints ``device <path or socket://127.0.0.1:PORT>`` and ``tracker tcp://127.0.0.1:PORT`` (the first
two lines, flushed) and runs until SIGINT or SIGTERM.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import queue
import select
import signal
import socket
import struct
import sys
import threading
import time
import tty
from collections import Counter
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from cobs import cobs

from softpneu import layout as L
from softpneu.errors import InputError
from softpneu.hardware import protocol as P
from softpneu.hardware.priority import NICE_STEP, raise_nice
from softpneu.hardware.tracker import mount_rotation
from softpneu.pairs import parse_pairs
from softpneu.params import Params, preset
from softpneu.plant import Plant, measure
from softpneu.pneumatics import servo_move
from softpneu.specialise import advance_for, shape_of

__all__ = ["Emulator", "DeviceLogic", "EmulatorError", "Event", "FIRMWARE_VERSION", "main"]

#: The firmware version the emulator reports (the firmware's own, hardware/firmware/core/device.h).
FIRMWARE_VERSION = (1, 0, 0)
#: Median readings at or beyond these ADC counts mean the sensor is unplugged or shorted.
SENSOR_LOW_COUNTS = 16
SENSOR_HIGH_COUNTS = 65519
_STEP = 1e-3  # largest plant step, s
_POLL = 2e-3  # the device thread wakes at least this often, s
_STALL = 10e-3  # a longer gap between its wake-ups is the emulator's own stall (the OS did not run it)


class EmulatorError(ValueError):
    """An invalid emulator setting; ``.field`` names the constructor argument."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


class Event(NamedTuple):
    """One entry of :attr:`Emulator.events`: device time (s), what happened, details."""

    t: float
    what: str  # boot, arm, disarm, watchdog, trip, clear_fault, connect, disconnect
    detail: str = ""


def _seq_of(chunk: bytes) -> int | None:
    """The sequence number of a frame whose COBS and CRC are intact (None otherwise)."""
    try:
        raw = cobs.decode(chunk)
    except cobs.DecodeError:
        return None
    if len(raw) < 5 or P.crc16(raw[:-2]) != struct.unpack("<H", raw[-2:])[0]:
        return None
    return struct.unpack_from("<H", raw, 1)[0]


class DeviceLogic:
    """The firmware's device logic (``hardware/firmware/core/device.cpp``), in Python.

    No I/O and no clock of its own: :meth:`handle` takes one frame (without its delimiter) and
    returns the encoded answer (or None); :meth:`poll` takes the time and the newest pressure
    counts and runs the over-pressure trip, the sensor check and the communication watchdog.
    ``servo_us`` is what the servo outputs are driven with. ``on_event(what, detail)`` is called
    for every state change. Times are microseconds (any monotonic origin).
    """

    def __init__(self, channels: int, *, watchdog_ms: int = 100, servo_min_us: int = 750,
                 servo_max_us: int = 2250, servo_closed_us: int | None = None,
                 hard_limit_counts: int = 47000, board_id: int = 0x1768_0001,
                 firmware: tuple[int, int, int] = FIRMWARE_VERSION, hw_reset: bool = False,
                 on_event: Callable[[str, str], None] | None = None) -> None:
        self.channels = channels
        self.watchdog_ms = watchdog_ms
        self.servo_min_us = servo_min_us
        self.servo_max_us = servo_max_us
        self.servo_closed_us = servo_min_us if servo_closed_us is None else servo_closed_us
        self.hard_limit_counts = hard_limit_counts
        self.board_id = board_id
        self.firmware = firmware
        self.hw_reset = hw_reset
        self._on_event = on_event or (lambda what, detail: None)
        self.boot(0)

    # -- state -------------------------------------------------------------------------------
    def boot(self, now_us: int) -> None:
        """Power-up: valves closed, disarmed, flag BOOT, counters zero."""
        self.armed = False
        self.tripped = False
        self.booted = True  # the BOOT flag: not armed since power-up
        self.watchdog_fired = False
        self.sensor_fault = False
        self.rx_errors = 0
        self.servo_us = [self.servo_closed_us] * self.channels
        self.pressure_counts = [0] * self.channels
        self.last_valid_us = now_us
        self.now_us = now_us
        self._on_event("boot", "hw_reset" if self.hw_reset else "")

    @property
    def flags(self) -> int:
        f = 0
        if self.armed:
            f |= P.Flag.ARMED
        if self.watchdog_fired:
            f |= P.Flag.WATCHDOG
        if self.tripped:
            f |= P.Flag.OVERPRESSURE
        if self.booted:
            f |= P.Flag.BOOT
        if self.hw_reset:
            f |= P.Flag.HW_RESET
        if self.sensor_fault:
            f |= P.Flag.SENSOR_FAULT
        return int(f)

    def _close_valves(self) -> None:
        self.servo_us = [self.servo_closed_us] * self.channels

    def _disarm(self, why: str) -> None:
        was = self.armed
        self.armed = False
        self._close_valves()
        if was:
            self._on_event("disarm", why)

    # -- periodic ----------------------------------------------------------------------------
    def poll(self, now_us: int, counts: list[int]) -> None:
        """New pressure readings (the median per channel) at ``now_us``, then the checks."""
        self.pressure_counts = list(counts)
        self._check(now_us)

    def _check(self, now_us: int) -> None:
        """Trip, sensor check, watchdog, in that order (``Device::check``)."""
        self.now_us = now_us
        counts = self.pressure_counts
        high = [ch for ch, c in enumerate(counts) if c >= self.hard_limit_counts]
        if high and not self.tripped:
            self.tripped = True
            self._on_event("trip", f"channel {high[0]}: {counts[high[0]]} >= {self.hard_limit_counts} counts")
            self._disarm("overpressure")
        elif high:
            self._disarm("overpressure")
        fault = any(c <= SENSOR_LOW_COUNTS or c >= SENSOR_HIGH_COUNTS for c in counts)
        if fault and not self.sensor_fault:
            self._on_event("sensor_fault", ",".join(str(c) for c in counts))
        self.sensor_fault = fault
        if fault:
            self._disarm("sensor_fault")  # the over-pressure trip cannot see a dead sensor
        silent = (now_us - self.last_valid_us) & 0xFFFFFFFF  # as the firmware's u32 clock, across its wrap
        if self.armed and silent >= self.watchdog_ms * 1000:
            self.watchdog_fired = True
            self._on_event("watchdog", f"no valid frame for {silent / 1000:.1f} ms")
            self._disarm("watchdog")

    # -- frames ------------------------------------------------------------------------------
    def rx_error(self) -> None:
        """A frame that fails COBS, CRC, length, type or value checks (never acted on)."""
        self.rx_errors = min(self.rx_errors + 1, 0xFFFF)

    def _state(self, seq: int) -> bytes:
        return P.encode(P.State(seq, self.now_us & 0xFFFFFFFF, self.flags, self.rx_errors,
                                tuple(self.pressure_counts), tuple(self.servo_us)))

    def _nack(self, seq: int, reason: P.Nack) -> bytes:
        self.last_nack = reason
        return P.encode(P.NackMsg(seq, int(reason)))

    def handle(self, chunk: bytes, now_us: int | None = None) -> tuple[bytes | None, str | None]:
        """Handle one frame (no delimiter) at ``now_us``: ``(answer or None, reject reason or None)``.

        A frame that fails COBS, CRC or the header length gets no answer. One whose CRC is intact
        but whose type, length or channel count is wrong is counted and answered with NACK TYPE,
        LENGTH or RANGE (the host learns why without waiting for a timeout). Only valid frames
        feed the watchdog.
        """
        self.last_nack = None
        try:
            msg = P.decode(chunk)
        except P.FrameError as e:
            self.rx_error()
            seq = _seq_of(chunk) if e.reason in ("type", "length", "value") else None
            if seq is None:
                return None, e.reason
            reason = {"type": P.Nack.TYPE, "length": P.Nack.LENGTH, "value": P.Nack.RANGE}[e.reason]
            return self._nack(seq, reason), e.reason
        # a frame after a silence longer than the watchdog finds the device disarmed
        self._check(self.now_us if now_us is None else now_us)
        self.last_valid_us = self.now_us
        return self._dispatch(msg), None

    def _dispatch(self, msg: P.Message) -> bytes:
        seq = msg.seq
        if isinstance(msg, P.Hello):
            if msg.protocol != P.PROTOCOL_VERSION:
                return self._nack(seq, P.Nack.VERSION)
            return P.encode(P.Info(seq, P.PROTOCOL_VERSION, self.firmware, self.board_id, self.watchdog_ms,
                                   self.channels, self.servo_min_us, self.servo_max_us, self.hard_limit_counts))
        if isinstance(msg, P.Arm):
            if self.tripped or self.sensor_fault:
                return self._nack(seq, P.Nack.TRIPPED)
            if not self.armed:
                self._on_event("arm", "")
            self.armed = True
            self.booted = False
            self.watchdog_fired = False
            return self._state(seq)
        if isinstance(msg, P.Disarm):
            self._disarm("host")
            return self._state(seq)
        if isinstance(msg, P.ClearFault):
            if self.tripped:
                if any(c >= self.hard_limit_counts for c in self.pressure_counts):
                    return self._nack(seq, P.Nack.STILL_HIGH)
                self.tripped = False
                self._on_event("clear_fault", "")
            return self._state(seq)
        if isinstance(msg, P.Command):
            if not self.armed:
                return self._nack(seq, P.Nack.NOT_ARMED)
            if len(msg.servo_us) != self.channels or not all(
                    self.servo_min_us <= v <= self.servo_max_us for v in msg.servo_us):
                return self._nack(seq, P.Nack.RANGE)
            self.servo_us = list(msg.servo_us)
            return self._state(seq)
        return self._nack(seq, P.Nack.TYPE)  # INFO, STATE, NACK: the device's own messages


def _listen(port: int, backlog: int) -> socket.socket:
    """A non-blocking listening socket on 127.0.0.1:port (0: a free port)."""
    ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        ls.bind(("127.0.0.1", port))
    except OSError:
        ls.close()
        raise
    ls.listen(backlog)
    ls.setblocking(False)
    return ls


class Emulator:
    """The rig's microcontroller and tracker, emulated over a pty or TCP (module docstring).

    Observable state for tests: :attr:`armed`, :attr:`flags`, :attr:`pressures_bar` (absolute, one
    per chamber), :attr:`servo_us` (the pulses the servos are driven with), :attr:`servo_position`
    (where the servos are, 0..1), :attr:`pose` (theta, gamma), :attr:`stats`, :attr:`events` (a list
    of :class:`Event` ``(t, what, detail)``; ``what`` is boot, connect, disconnect, arm, disarm,
    watchdog, trip, clear_fault or sensor_fault).

    ``stats``: ``rx_frames`` (valid frames), ``rx_errors`` (rejected frames by reason: cobs, crc,
    length, type, value, overflow), ``tx_frames``, ``tx_bytes``, ``tx_dropped`` (the host did not
    read), ``nacks`` (by :class:`~softpneu.hardware.protocol.Nack` name), ``watchdog_trips``,
    ``overpressure_trips``, ``connections``, ``stalls`` / ``max_stall_ms`` (the emulator's own).

    ``servo_closed_us`` (default ``servo_min_us``) and ``hw_reset`` (report ``HW_RESET``) go beyond
    the firmware's INFO; ``params_overrides`` are softpneu parameters (``{"k": 1.2}`` or strings).
    """

    def __init__(self, preset: str = "prototype", spatial: bool = False, *, watchdog_ms: int = 100,
                 hard_limit_bar: float = 3.1,
                 servo_min_us: int = 750, servo_max_us: int = 2250, servo_closed_us: int | None = None,
                 counts_offset: int = 2000, counts_per_bar: float = 30000.0, pressure_noise_bar: float = 0.002,
                 tracker_rate: float = 40.0, tracker_noise_deg: float = 0.2,
                 tracker_mount: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 tracker_origin_mm: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 corrupt: float = 0.0, seed: int | None = None, board_id: int = 0x1768_0001,
                 params_overrides: dict[str, Any] | None = None, hw_reset: bool = False) -> None:
        self.params = self._params(preset, params_overrides)
        self.spatial = bool(spatial)
        _check_int("watchdog_ms", watchdog_ms, 1, 0xFFFF)
        _check_int("servo_min_us", servo_min_us, 1, 0xFFFF)
        _check_int("servo_max_us", servo_max_us, servo_min_us + 1, 0xFFFF)
        if servo_closed_us is not None:
            _check_int("servo_closed_us", servo_closed_us, servo_min_us, servo_max_us)
        _check_int("counts_offset", counts_offset, 0, 0xFFFF)
        _check_int("board_id", board_id, 0, 0xFFFFFFFF)
        _check_num("hard_limit_bar", hard_limit_bar, lo=self.params.Patm, strict=True)
        _check_num("counts_per_bar", counts_per_bar, lo=0.0, strict=True)
        _check_num("pressure_noise_bar", pressure_noise_bar, lo=0.0)
        _check_num("tracker_rate", tracker_rate, lo=0.0, strict=True, hi=1000.0)
        _check_num("tracker_noise_deg", tracker_noise_deg, lo=0.0)
        _check_num("corrupt", corrupt, lo=0.0, hi=1.0)
        if seed is not None:
            _check_int("seed", seed, 0, 2**63)
        for name, v in (("tracker_mount", tracker_mount), ("tracker_origin_mm", tracker_origin_mm)):
            if len(v) != 3 or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in v):
                raise EmulatorError(name, f"must be three finite numbers, got {v!r}")
        self.preset = preset
        self.watchdog_ms = int(watchdog_ms)
        self.hard_limit_bar = float(hard_limit_bar)
        self.servo_min_us = int(servo_min_us)
        self.servo_max_us = int(servo_max_us)
        self.counts_offset = int(counts_offset)
        self.counts_per_bar = float(counts_per_bar)
        self.pressure_noise_bar = float(pressure_noise_bar)
        self.tracker_rate = float(tracker_rate)
        self.tracker_noise_deg = float(tracker_noise_deg)
        self.corrupt = float(corrupt)
        self.board_id = int(board_id)
        #: False takes the tracker's tool out of the field (status MISSING).
        self.tracker_visible = True
        self._mount = mount_rotation(tracker_mount)
        self._origin_mm = np.array(tracker_origin_mm, float)

        self._rng = np.random.default_rng(seed)
        self._rng_line = np.random.default_rng(None if seed is None else seed + 1)  # line noise
        self._rng_tracker = np.random.default_rng(None if seed is None else seed + 2)
        self._lock = threading.RLock()
        self._plant = Plant(self.params, self.spatial)
        # this shape's integrator only (plant.advance would compile every generated shape)
        self._advance = advance_for(*shape_of(self._plant.par), self._plant.method)
        self._exhaust: tuple[float, float] | None = None  # the restrictor's values while blocked
        self._nch = self._plant.nch
        self._servo = np.zeros(2)  # servo positions 0..1 (the valve inputs)
        self._uin = np.zeros(2)
        self._y = np.empty(L.NY)
        self._warm_up()
        self._t0 = time.monotonic()
        self._events: list[Event] = []
        self._stats: dict[str, Any] = dict(rx_frames=0, rx_errors=Counter(), tx_frames=0, tx_bytes=0,
                                           tx_dropped=0, nacks=Counter(), watchdog_trips=0,
                                           overpressure_trips=0, connections=0, stalls=0, max_stall_ms=0.0)
        self.hard_limit_counts = min(0xFFFF, int(round(counts_offset + counts_per_bar
                                                       * (hard_limit_bar - self.params.Patm))))
        self.logic = DeviceLogic(self._nch, watchdog_ms=self.watchdog_ms, servo_min_us=self.servo_min_us,
                                 servo_max_us=self.servo_max_us, servo_closed_us=servo_closed_us,
                                 hard_limit_counts=self.hard_limit_counts, board_id=self.board_id,
                                 hw_reset=hw_reset, on_event=self._event)
        self._rxbuf = bytearray()
        self._rx_overflow = False
        # connection (owned by the device thread once it runs)
        self._mode: str | None = None  # "pty" or "tcp"
        self._master: int | None = None
        self._slave: int | None = None
        self._path: str | None = None
        self._listener: socket.socket | None = None
        self._conn: socket.socket | None = None
        self._tcp_port: int | None = None
        self._requests: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._tracker_thread: threading.Thread | None = None
        self._tracker_listener: socket.socket | None = None
        self._tracker_clients: list[socket.socket] = []
        self._stopped = False

    @staticmethod
    def _params(name: str, overrides: dict[str, Any] | None) -> Params:
        try:
            par = preset(name)
            if overrides:
                if all(isinstance(v, str) for v in overrides.values()):
                    par = par.with_overrides(overrides)
                else:
                    par = par.replace(**overrides)
        except ValueError as e:  # ParamError names its parameter
            field = getattr(e, "field", "preset")
            raise EmulatorError("preset" if field == "preset" else f"params_overrides.{field}",
                                getattr(e, "message", str(e))) from None
        if par.actuator != "servo":
            raise EmulatorError("preset", f"the emulator needs the servo actuator, {name!r} has {par.actuator!r}")
        return par

    def _warm_up(self) -> None:
        """Call every compiled kernel once, on scratch copies: loading them from numba's cache
        takes ~0.1 s, which must not land inside the first round trip."""
        p = self._plant
        servo_move(0.0, 0.0, _STEP, p.par)
        self._advance(0.0, p.x.copy(), self._uin, p.par, _STEP, 1, p.sc, p.method)
        measure(0.0, p.x, self._uin, p.par, self._y)

    # -- time and physics ----------------------------------------------------------------------
    def _now(self) -> float:
        return time.monotonic() - self._t0

    def _now_us(self) -> int:
        return int(self._now() * 1e6)

    def _event(self, what: str, detail: str) -> None:
        if what == "watchdog":
            self._stats["watchdog_trips"] += 1
        elif what == "trip":
            self._stats["overpressure_trips"] += 1
        self._events.append(Event(round(self._now(), 6), what, detail))

    def _servo_target(self, ch: int) -> float:
        # the valve is shut at the closed pulse and fully open at servo_max_us
        us = self.logic.servo_us[ch]
        closed = self.logic.servo_closed_us
        if self.servo_max_us <= closed:
            return 0.0
        return min(max((us - closed) / (self.servo_max_us - closed), 0.0), 1.0)

    def _advance_to(self, t: float) -> None:
        """Integrate the plant in steps of at most 1 ms up to ``t`` (call with the lock held)."""
        p = self._plant
        span = t - p.t
        if span <= 1e-9:
            return
        n = max(1, math.ceil(span / _STEP - 1e-9))
        h = span / n
        targets = [self._servo_target(ch) for ch in range(self._nch)]
        for _ in range(n):
            for ch in range(self._nch):
                self._servo[ch] = servo_move(self._servo[ch], targets[ch], h, p.par, ch)
                self._uin[ch] = self._servo[ch]
            self._advance(p.t, p.x, self._uin, p.par, h, 1, p.sc, p.method)
            p.t += h

    def _measure(self) -> np.ndarray:
        measure(self._plant.t, self._plant.x, self._uin, self._plant.par, self._y)
        return self._y

    def _counts(self) -> list[int]:
        y = self._measure()
        out = []
        for ch in range(self._nch):
            gauge = y[L.Y_P1 + ch] - self.params.Patm
            if self.pressure_noise_bar > 0:
                gauge += self._rng.normal(0.0, self.pressure_noise_bar)
            c = round(self.counts_offset + self.counts_per_bar * gauge)
            out.append(min(max(c, 0), 0xFFFF))
        return out

    def _tick(self) -> None:
        """Physics up to now, then the device's periodic checks (lock held)."""
        now = self._now()
        self._advance_to(now)
        self.logic.poll(int(now * 1e6), self._counts())

    # -- observable state ------------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        with self._lock:
            return self.logic.armed

    @property
    def flags(self) -> int:
        with self._lock:
            return self.logic.flags

    @property
    def pressures_bar(self) -> np.ndarray:
        """Absolute chamber pressures now (bar), one per chamber, without sensor noise."""
        with self._lock:
            self._advance_to(self._now())
            return self._measure()[L.Y_P1:L.Y_P1 + self._nch].copy()

    @property
    def pose(self) -> tuple[float, float]:
        """``(theta, gamma)`` of the plant now (rad), without tracker noise."""
        with self._lock:
            self._advance_to(self._now())
            y = self._measure()
            return float(y[L.Y_THETA]), float(y[L.Y_GAMMA])

    @property
    def servo_us(self) -> tuple[int, ...]:
        with self._lock:
            return tuple(self.logic.servo_us)

    @property
    def servo_position(self) -> tuple[float, ...]:
        with self._lock:
            return tuple(float(s) for s in self._servo[:self._nch])

    @property
    def channels(self) -> int:
        return self._nch

    @property
    def stats(self) -> dict[str, Any]:
        with self._lock:
            s = dict(self._stats)
            s["rx_errors"] = dict(s["rx_errors"])
            s["nacks"] = dict(s["nacks"])
            return s

    @property
    def events(self) -> list[Event]:
        with self._lock:
            return list(self._events)

    @property
    def device_path(self) -> str | None:
        """The pty slave path or ``socket://127.0.0.1:PORT`` while connected, else None."""
        if self._mode == "pty":
            return self._path
        if self._mode == "tcp" and self._listener is not None:
            return f"socket://127.0.0.1:{self._tcp_port}"
        return None

    @property
    def exhaust_blocked(self) -> bool:
        """A blocked exhaust restrictor (a fault to inject): no outflow, the chambers hold their pressure."""
        return self._exhaust is not None

    @exhaust_blocked.setter
    def exhaust_blocked(self, blocked: bool) -> None:
        with self._lock:
            par = self._plant.par
            if blocked and self._exhaust is None:
                self._exhaust = (par[L.EXH_FLOW], par[L.EXH_C])
                par[L.EXH_FLOW] = par[L.EXH_C] = 0.0
            elif not blocked and self._exhaust is not None:
                par[L.EXH_FLOW], par[L.EXH_C] = self._exhaust
                self._exhaust = None

    def counts_to_pressure(self, counts: int) -> float:
        """The inverse transfer: absolute pressure (bar) of a reading."""
        return self.params.Patm + (counts - self.counts_offset) / self.counts_per_bar

    # -- connections -------------------------------------------------------------------------------
    def start_pty(self) -> str:
        """Start the device on a new pty; returns the slave path the host opens."""
        self._check_unstarted()
        self._mode = "pty"
        path = self._open_pty()
        self._start_thread()
        return path

    def start_tcp(self, port: int = 0) -> int:
        """Start the device on 127.0.0.1:``port`` (0: any free port); returns the port."""
        self._check_unstarted()
        self._mode = "tcp"
        self._open_tcp(port)
        self._start_thread()
        assert self._tcp_port is not None
        return self._tcp_port

    def _check_unstarted(self) -> None:
        if self._stopped:
            raise RuntimeError("emulator: stopped")
        if self._thread is not None:
            raise RuntimeError("emulator: the device is already started")

    def _start_thread(self) -> None:
        self._stats["connections"] += 1
        self._event("connect", self.device_path or "")
        self._thread = threading.Thread(target=self._run, name="emulator-device", daemon=True)
        self._thread.start()

    def _open_pty(self) -> str:
        master, slave = os.openpty()
        # raw before the host opens it: no echo (the device would read its own answers), no CR/LF mapping
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave  # keeping the slave open: no EIO before the host opens
        self._path = os.ttyname(slave)
        self._rxbuf.clear()
        return self._path

    def _open_tcp(self, port: int) -> None:
        ls = _listen(port, backlog=1)
        self._listener = ls
        self._tcp_port = ls.getsockname()[1]
        self._rxbuf.clear()

    def _close_connection(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None
        for s in (self._conn, self._listener):
            if s is not None:
                s.close()
        self._conn = self._listener = None

    def _request(self, what: str, arg: Any = None) -> Any:
        if self._thread is None or not self._thread.is_alive():
            raise RuntimeError("emulator: the device is not running")
        done: queue.Queue = queue.Queue()
        self._requests.put((what, arg, done))
        ok, value = done.get(timeout=5.0)
        if not ok:
            raise value
        return value

    def disconnect(self) -> None:
        """The device disappears: the pty master (or the TCP socket) is closed, the valves close."""
        self._request("disconnect")

    def reconnect(self) -> str:
        """The device comes back rebooted on a NEW pty (its path) or the same TCP port (its URL)."""
        return self._request("reconnect")

    def inject(self, data: bytes) -> None:
        """Send raw bytes to the host (device-side line noise)."""
        self._request("inject", bytes(data))

    def _serve_request(self, what: str, arg: Any) -> Any:
        if what == "disconnect":
            with self._lock:
                self.logic._disarm("disconnect")
                self._event("disconnect", self.device_path or "")
            self._close_connection()
            return None
        if what == "reconnect":
            self._close_connection()
            if self._mode == "pty":
                self._open_pty()
            else:
                assert self._tcp_port is not None
                self._open_tcp(self._tcp_port)
            with self._lock:
                self.logic.boot(self._now_us())
                self._stats["connections"] += 1
                self._event("connect", self.device_path or "")
            return self.device_path
        if what == "inject":
            self._send(arg, count=False)
            return None
        raise ValueError(what)

    # -- the device thread ---------------------------------------------------------------------------
    def _run(self) -> None:
        raise_nice(floor=NICE_STEP)  # the device has a CPU of its own: a busy host should not starve this thread
        t_prev = self._now()  # when this thread last looked at the line
        while not self._stop.is_set():
            try:
                while True:
                    what, arg, done = self._requests.get_nowait()
                    try:
                        done.put((True, self._serve_request(what, arg)))
                    except Exception as e:  # handed back to the caller
                        done.put((False, e))
            except queue.Empty:
                pass
            rlist: list[Any] = []
            if self._master is not None:
                rlist.append(self._master)
            if self._listener is not None:
                rlist.append(self._listener)
            if self._conn is not None:
                rlist.append(self._conn)
            if rlist:
                try:
                    ready, _, _ = select.select(rlist, [], [], _POLL)
                except (OSError, ValueError):
                    ready = []
            else:
                time.sleep(_POLL)
                ready = []
            data = b""
            for r in ready:
                if r is self._listener:
                    self._accept()
                elif r is self._conn:
                    try:
                        got = self._conn.recv(4096)
                    except (BlockingIOError, InterruptedError):
                        continue
                    except OSError:
                        got = b""
                    if not got:  # the host closed: wait for the next one
                        self._conn.close()
                        self._conn = None
                    data += got
                elif r == self._master:
                    try:
                        data += os.read(self._master, 4096)
                    except (BlockingIOError, InterruptedError):
                        pass
                    except OSError:
                        pass
            t_wake = self._now()
            with self._lock:
                stall = t_wake - t_prev - _POLL
                if stall > _STALL:
                    # The OS did not run this thread for a while (a loaded machine). A microcontroller
                    # does not stall, so the emulator's own stall must not count against the host: the
                    # watchdog's clock is held for its duration (frames the host sent meanwhile are
                    # waiting in `data`).
                    self.logic.last_valid_us += int(stall * 1e6)
                    self._stats["stalls"] += 1
                    self._stats["max_stall_ms"] = max(self._stats["max_stall_ms"], round(stall * 1e3, 1))
                self._tick()
                if data and self.device_path is not None:
                    self._receive(data, self.logic.now_us)
            t_prev = self._now()

    def _accept(self) -> None:
        assert self._listener is not None
        try:
            conn, _ = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        if self._conn is not None:  # one host at a time, like a serial port: the newest wins
            self._conn.close()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setblocking(False)
        self._conn = conn
        self._rxbuf.clear()

    def _receive(self, data: bytes, now_us: int) -> None:
        """Split the byte stream into frames and answer each (lock held)."""
        if self.corrupt > 0:
            buf = bytearray(data)
            hits = np.nonzero(self._rng_line.random(len(buf)) < self.corrupt)[0]
            for i in hits:
                buf[i] ^= 1 << int(self._rng_line.integers(8))
            data = bytes(buf)
        start = 0
        while True:
            end = data.find(b"\x00", start)
            if end < 0:
                self._rxbuf += data[start:]
                if len(self._rxbuf) >= P.MAX_FRAME:  # noise without a delimiter: drop up to the next one
                    self._rxbuf.clear()
                    self._rx_overflow = True
                return
            chunk = bytes(self._rxbuf) + data[start:end]
            start = end + 1
            self._rxbuf.clear()
            if self._rx_overflow:
                self._rx_overflow = False
                self.logic.rx_error()
                self._stats["rx_errors"]["overflow"] += 1
                continue
            if not chunk:
                continue
            if len(chunk) + 1 > P.MAX_FRAME:
                self.logic.rx_error()
                self._stats["rx_errors"]["overflow"] += 1
                continue
            answer, reason = self.logic.handle(chunk, now_us)
            if reason is None:
                self._stats["rx_frames"] += 1
            else:
                self._stats["rx_errors"][reason] += 1
            if self.logic.last_nack is not None:
                self._stats["nacks"][self.logic.last_nack.name] += 1
            if answer is not None:
                self._send(answer)

    def _send(self, frame: bytes, count: bool = True) -> None:
        """Write to the host; a full buffer drops the bytes (a UART without flow control)."""
        sent = False
        if self._master is not None:
            try:
                sent = os.write(self._master, frame) == len(frame)
            except OSError:  # EAGAIN: the host is not reading and the pty buffer is full
                sent = False
        elif self._conn is not None:
            try:
                self._conn.settimeout(0.05)
                self._conn.sendall(frame)
                sent = True
            except OSError:
                sent = False
            finally:
                if self._conn is not None:
                    self._conn.setblocking(False)
        if count:
            if sent:
                self._stats["tx_frames"] += 1
                self._stats["tx_bytes"] += len(frame)
            else:
                self._stats["tx_dropped"] += 1

    # -- tracker -------------------------------------------------------------------------------------------
    def start_tracker(self, port: int = 0) -> int:
        """Serve the tracker stream on 127.0.0.1:``port`` (0: any free port); returns the port."""
        if self._stopped:
            raise RuntimeError("emulator: stopped")
        if self._tracker_thread is not None:
            raise RuntimeError("emulator: the tracker is already started")
        ls = _listen(port, backlog=4)
        self._tracker_listener = ls
        self._tracker_thread = threading.Thread(target=self._run_tracker, name="emulator-tracker", daemon=True)
        self._tracker_thread.start()
        return ls.getsockname()[1]

    def tracker_line(self) -> str:
        """One tracker frame for the plant's pose now (the stream's line, newline included)."""
        with self._lock:
            self._advance_to(self._now())
            y = self._measure()
            t = self._now()
            theta = float(y[L.Y_THETA])
            gamma = float(y[L.Y_GAMMA]) if self.spatial else 0.0
        if not self.tracker_visible:
            return f"{t:.6f} nan nan nan nan nan nan MISSING\n"
        d = np.array([math.sin(theta) * math.cos(gamma), math.sin(theta) * math.sin(gamma), math.cos(theta)])
        if self.tracker_noise_deg > 0:
            # two axes perpendicular to d: the tilt errors about them are independent
            e1 = np.cross(d, [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0])
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(d, e1)
            n1, n2 = self._rng_tracker.normal(0.0, math.radians(self.tracker_noise_deg), 2)
            d = d + n1 * e1 + n2 * e2
            d /= np.linalg.norm(d)
        pos = self._origin_mm + self._mount @ (1000.0 * self.params.l_T * d)
        dt = self._mount @ d
        return (f"{t:.6f} {pos[0]:.4f} {pos[1]:.4f} {pos[2]:.4f} "
                f"{dt[0]:.7f} {dt[1]:.7f} {dt[2]:.7f} OK\n")

    def _run_tracker(self) -> None:
        raise_nice(floor=NICE_STEP)  # so does the tracker
        period = 1.0 / self.tracker_rate
        next_t = time.monotonic()
        ls = self._tracker_listener
        assert ls is not None
        while not self._stop.is_set():
            wait = max(0.0, min(next_t - time.monotonic(), 0.05))
            try:
                ready, _, _ = select.select([ls], [], [], wait)
            except (OSError, ValueError):
                break
            if ready:
                try:
                    c, _ = ls.accept()
                    c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    c.settimeout(0.05)
                    self._tracker_clients.append(c)
                except (BlockingIOError, InterruptedError):
                    pass
            now = time.monotonic()
            if now < next_t:
                continue
            # absolute deadlines: the rate does not drift; frames late by up to 4 periods (a loaded
            # machine) are caught up, a longer stall skips frames instead of bursting them
            next_t += period
            if next_t < now - 4 * period:
                next_t = now + period
            if not self._tracker_clients:
                continue
            line = self.tracker_line().encode()
            for c in list(self._tracker_clients):
                try:
                    c.sendall(line)
                except OSError:
                    c.close()
                    self._tracker_clients.remove(c)
        for c in self._tracker_clients:
            c.close()
        self._tracker_clients.clear()

    # -- life cycle ---------------------------------------------------------------------------------------
    def stop(self) -> None:
        """Stop the device and the tracker and close every descriptor (idempotent)."""
        if self._stopped:
            return
        self._stopped = True
        self._stop.set()
        for th in (self._thread, self._tracker_thread):
            if th is not None:
                th.join(timeout=2.0)
        self._close_connection()
        if self._tracker_listener is not None:
            self._tracker_listener.close()
            self._tracker_listener = None

    def __enter__(self) -> Emulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def __del__(self) -> None:
        try:
            self.stop()
        except Exception:
            pass


def _check_int(name: str, v: Any, lo: int, hi: int) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise EmulatorError(name, f"must be an integer, got {v!r}")
    if not lo <= v <= hi:
        raise EmulatorError(name, f"must be in [{lo}, {hi}], got {v}")


def _check_num(name: str, v: Any, *, lo: float | None = None, hi: float | None = None, strict: bool = False) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
        raise EmulatorError(name, f"must be a finite number, got {v!r}")
    if lo is not None and (v <= lo if strict else v < lo):
        raise EmulatorError(name, f"must be {'>' if strict else '>='} {lo:g}, got {v:g}")
    if hi is not None and v > hi:
        raise EmulatorError(name, f"must be <= {hi:g}, got {v:g}")


# -- command line -----------------------------------------------------------------------------------
_FLAG_OF = {"watchdog_ms": "--watchdog-ms", "hard_limit_bar": "--hard-limit", "corrupt": "--corrupt",
            "seed": "--seed", "preset": "--preset", "tracker_rate": "--tracker-rate"}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        # one line naming the flag (argparse's message does), exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="python -m softpneu.hardware.emulator",
                 description="Emulate the rig's microcontroller (wire protocol) and tracker on a pty or TCP.")
    where = ap.add_mutually_exclusive_group()
    where.add_argument("--pty", action="store_true", help="serve the device on a new pty (default)")
    where.add_argument("--tcp", type=int, metavar="PORT", help="serve the device on 127.0.0.1:PORT (0: any)")
    ap.add_argument("--tracker-port", type=int, default=0, metavar="PORT", help="tracker stream port (0: any)")
    ap.add_argument("--preset", default="prototype", help="softpneu parameter preset (default prototype)")
    ap.add_argument("--spatial", action="store_true", help="spatial plant, two chambers")
    ap.add_argument("--watchdog-ms", type=int, default=100, metavar="N")
    ap.add_argument("--hard-limit", type=float, default=3.1, metavar="BAR", help="absolute pressure that trips")
    ap.add_argument("--corrupt", type=float, default=0.0, metavar="P", help="probability per byte of a bit flip")
    ap.add_argument("--tracker-rate", type=float, default=40.0, metavar="HZ")
    ap.add_argument("--seed", type=int, default=None, metavar="N")
    ap.add_argument("--set", action="append", default=[], metavar="PARAM=VALUE", help="override a model parameter")
    ap.add_argument("--nice", type=int, default=NICE_STEP, metavar="N",
                    help="change of the process's nice value, best effort (default -10): the device stands in for a "
                         "microcontroller with a CPU of its own, so a busy host should not starve it; 0: leave it")
    ap.add_argument("--control", action="store_true",
                    help="read 'state' lines on stdin, answer each with a line 'state {JSON}' (armed, flags, "
                         "servo_us, pressures_bar); the end of stdin stops the emulator")
    return ap


def _state_json(emu: Emulator) -> str:
    """The device's observable state as one JSON line (``--control``)."""
    return json.dumps(dict(armed=emu.armed, flags=int(emu.flags), servo_us=list(emu.servo_us),
                           pressures_bar=[float(p) for p in emu.pressures_bar]))


def _serve_control(emu: Emulator, done: threading.Event) -> None:
    """``--control``: answer ``state`` lines on stdin until it ends."""
    for line in sys.stdin:
        if line.strip() == "state":
            print("state " + _state_json(emu), flush=True)
    done.set()


def main(argv: list[str] | None = None) -> int:
    """The ``python -m softpneu.hardware.emulator`` command."""
    ap = _parser()
    a = ap.parse_args(argv)
    for name, v in (("--tcp", a.tcp), ("--tracker-port", a.tracker_port)):
        if v is not None and not 0 <= v <= 65535:
            ap.error(f"argument {name}: must be a port in [0, 65535], got {v}")
    try:
        overrides = parse_pairs(a.set, "--set")
    except InputError as e:
        ap.error(f"argument --set: {e.message}")
    try:
        emu = Emulator(a.preset, a.spatial, watchdog_ms=a.watchdog_ms, hard_limit_bar=a.hard_limit,
                       corrupt=a.corrupt, tracker_rate=a.tracker_rate, seed=a.seed,
                       params_overrides=overrides or None)
    except EmulatorError as e:
        flag = "--set" if e.field.startswith("params_overrides") else _FLAG_OF.get(e.field, e.field)
        ap.error(f"argument {flag}: {e.message}")
    if a.nice:
        # before any thread starts: Linux nice is per thread, and new threads inherit it
        with contextlib.suppress(OSError):
            os.nice(a.nice)  # refused without root / CAP_SYS_NICE: the device then shares the host like any process
    done = threading.Event()

    def _on_signal(signum: int, frame: object) -> None:
        done.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    try:
        try:
            device = emu.start_pty() if a.tcp is None else f"socket://127.0.0.1:{emu.start_tcp(a.tcp)}"
            tport = emu.start_tracker(a.tracker_port)
        except OSError as e:
            print(f"python -m softpneu.hardware.emulator: error: {e}", file=sys.stderr)
            return 1
        print(f"device {device}", flush=True)
        print(f"tracker tcp://127.0.0.1:{tport}", flush=True)
        if a.control:
            threading.Thread(target=_serve_control, args=(emu, done), daemon=True).start()
        while not done.wait(0.5):
            pass
    finally:
        emu.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
