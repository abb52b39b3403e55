"""The real rig: the microcontroller on a serial line (hardware/protocol.py) and a tip tracker.

:class:`SerialRig` implements :class:`softpneu.hardware.rig.Rig` over pyserial's ``serial_for_url``, so
``/dev/ttyACM0``, ``socket://127.0.0.1:5000`` (the emulator on TCP) and ``spy:///dev/ttyACM0?file=log``
(a traffic log) all work. Per tick the loop reads the newest measurement (pressures from the last
``STATE``, angles from the tracker process) and writes one ``COMMAND`` whose ``STATE`` answer it
waits for (at most ``timeout_ms``, and never longer than most of a tick).

Safety, in the order it acts:

1. The host disarms (and the session aborts) when a chamber passes the soft limit.
2. The firmware trips at the hard limit and latches; the host sees ``OVERPRESSURE`` and aborts.
3. The firmware's communication watchdog closes the valves when commands stop (host crash,
   killed loop process, unplugged cable); the host sees ``WATCHDOG`` in the next ``STATE``.
4. Every exit path of a session disarms: normal end, stop, emergency stop, error, SIGTERM to the
   loop process and the server going away (the session code calls :meth:`Rig.close`).

Line faults: a corrupt or out-of-order answer is dropped and counted (``describe()["link"]``); a
tick without its answer keeps the last state; the run ends
(``RigError``) once no answer came for the device's watchdog period, as does a lost device.
"""

from __future__ import annotations

import logging
import sys
import time
from typing import Any

import numpy as np
import serial

from softpneu import layout as L
from softpneu.params import Params
from softpneu.pneumatics import servo_target

from . import protocol as proto
from .rig import Rig, RigError
from .rigconfig import RigConfig
from .tracker import PolledTracker, PoseEstimator, mount_rotation

__all__ = ["SerialRig", "DeviceLink"]

log = logging.getLogger("softpneu.serialrig")


class DeviceLink:
    """Request/answer exchange with the device: sequence numbers, timeouts, reject counters."""

    def __init__(self, url: str, baudrate: int) -> None:
        try:
            self.port = serial.serial_for_url(url, baudrate=baudrate, timeout=0, write_timeout=0.5)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise RigError(f"cannot open the device at {url}: {exc}") from None
        self.url = url
        self.decoder = proto.Decoder()
        self.seq = 0
        self.stale = 0  # valid answers to an earlier request (late, or out of order)
        self.timeouts = 0
        self.nacks = 0
        self._rtt: list[float] = []
        self._pending: list[proto.Message] = []

    def request(self, msg_type: type, *args: Any, timeout: float) -> proto.Message | None:
        """Send one message; its answer, or None after ``timeout`` seconds (nothing acted on)."""
        self.seq = (self.seq + 1) & 0xFFFF
        frame = proto.encode(msg_type(self.seq, *args))
        t0 = time.perf_counter()
        try:
            self.port.write(frame)
        except (serial.SerialException, OSError) as exc:
            raise RigError(f"device lost ({self.url}): {exc}") from None
        deadline = t0 + timeout
        while True:
            while self._pending:
                m = self._pending.pop(0)
                if m.seq == self.seq and isinstance(m, proto.Info | proto.State | proto.NackMsg):
                    if len(self._rtt) < 100_000:
                        self._rtt.append(time.perf_counter() - t0)
                    if isinstance(m, proto.NackMsg):
                        self.nacks += 1
                    return m
                self.stale += 1
            left = deadline - time.perf_counter()
            if left <= 0:
                self.timeouts += 1
                return None
            try:
                data = self._read(left)
            except (serial.SerialException, OSError) as exc:
                raise RigError(f"device lost ({self.url}): {exc}") from None
            if data:
                self._pending += self.decoder.feed(data)

    def hello(self, tries: int = 3) -> proto.Message | None:
        """HELLO until the device answers (the first frame after opening a port may meet a
        half-received one): its INFO or NACK, or None."""
        for _ in range(tries):
            answer = self.request(proto.Hello, proto.PROTOCOL_VERSION, timeout=0.3)
            if answer is not None:
                return answer
        return None

    def read_counts(self, n: int) -> tuple[np.ndarray, proto.State | None]:
        """``n`` DISARMs (nothing opens): the raw pressure counts of those answered, one row each, and
        the last STATE."""
        rows, last = [], None
        for _ in range(n):
            st = self.request(proto.Disarm, timeout=0.3)
            if isinstance(st, proto.State):
                rows.append(st.pressure_counts)
                last = st
            time.sleep(0.002)
        return np.array(rows, float).reshape(len(rows), -1), last

    def _read(self, timeout: float) -> bytes:
        port = self.port
        n = port.in_waiting
        if n:
            return port.read(n)
        port.timeout = timeout
        try:
            first = port.read(1)
        finally:
            port.timeout = 0
        if not first:
            return b""
        return first + port.read(port.in_waiting)

    def stats(self) -> dict[str, Any]:
        rtt = np.array(self._rtt) * 1e3
        out = dict(rejected=dict(self.decoder.errors), stale=self.stale, timeouts=self.timeouts, nacks=self.nacks,
                   frames=self.decoder.frames)
        if rtt.size:
            out["rtt_ms"] = dict(p50=float(np.percentile(rtt, 50)), p99=float(np.percentile(rtt, 99)),
                                 max=float(rtt.max()), n=int(rtt.size))
        return out

    def close(self) -> None:
        try:
            self.port.close()
        except Exception:  # noqa: BLE001 - closing a port that is gone
            pass
        # pyserial's socket:// skips closing its socket when the peer has gone (shutdown raises first)
        sock = getattr(self.port, "_socket", None)
        if sock is not None:
            sock.close()
        # pyserial's spy:// never closes its log file
        out = getattr(getattr(self.port, "formatter", None), "output", None)
        if out is not None and out not in (sys.stdout, sys.stderr):
            out.close()


class SerialRig(Rig):
    """The rig of Section 5.2 on a serial line. ``params`` are the closed loop's (valve conductance,
    supply, the servo's flow-to-position map); ``config`` the rig's TOML (:mod:`softpneu.hardware.rigconfig`)."""

    kind = "serial"

    def __init__(self, config: RigConfig, params: Params, spatial: bool = False, rate: float | None = None) -> None:
        super().__init__()
        self.config = config
        self.params = params
        self.spatial = bool(spatial)
        self.nch = 2 if spatial else 1
        self.rate = float(rate or config.rate)
        # the flow -> servo position map uses the rig's own valve conductance where the file gives one
        servo_params = params.replace(valve_C0=config.conductance) if config.conductance else params
        self.par = servo_params.to_array(spatial)
        self.link: DeviceLink | None = None
        self.info: proto.Info | None = None
        self.tracker: PolledTracker | None = None
        self.pose: PoseEstimator | None = None
        self.tare = list(config.counts_offset)
        self.state_msg: proto.State | None = None
        self.pressures = np.full(3, params.Patm)
        self.lost_in_row = 0
        self.soft_trip: str | None = None
        self._t0 = 0.0
        self._armed_at = self._last_answer = 0.0
        self._first_command = True
        self._cmd = (config.servo_min_us,) * config.channels
        #: The commands written are servo positions 0..1 (the ``openloop`` law), not flows.
        self.native = False

    # -- helpers ---------------------------------------------------------------------------------------
    @property
    def _timeout(self) -> float:
        return min(self.config.timeout_ms / 1e3, 0.8 / self.rate)

    def _expect_state(self, msg: proto.Message | None, what: str) -> proto.State:
        if msg is None:
            raise RigError(f"{what}: no answer from the device within {self.config.timeout_ms:g} ms")
        if isinstance(msg, proto.NackMsg):
            reason = proto.Nack(msg.reason).name if msg.reason in proto.Nack._value2member_map_ else msg.reason
            if msg.reason == proto.Nack.TRIPPED:
                raise RigError(f"{what}: the device's over-pressure trip is latched (vent the chambers, then "
                               f"`softpneu rig clear`)")
            raise RigError(f"{what}: the device refused ({reason})")
        if not isinstance(msg, proto.State):
            raise RigError(f"{what}: unexpected answer {type(msg).__name__}")
        self._take_state(msg)
        return msg

    def _take_state(self, st: proto.State) -> None:
        self.state_msg = st
        for ch in range(min(len(st.pressure_counts), 3)):
            self.pressures[ch] = self.config.counts_to_bar(st.pressure_counts[ch], ch, self.tare[ch],
                                                          self.params.Patm)

    # -- life cycle ------------------------------------------------------------------------------------
    def _do_open(self) -> None:
        cfg = self.config
        if cfg.channels < self.nch:
            raise RigError(f"a {'spatial' if self.spatial else 'planar'} session needs {self.nch} channels; "
                           f"the rig has {cfg.channels}")
        self.link = link = DeviceLink(cfg.port, cfg.baudrate)
        try:
            self._handshake(link)
            self._measure_tare(link)
            if cfg.tracker == "none":
                raise RigError("this rig has no tracker ([tracker] kind = none): a session needs theta")
            self.tracker = PolledTracker(cfg.tracker, cfg.tracker_address)
            self.tracker.open()
            self.pose = PoseEstimator(self.spatial, cfg.tracker_rate, cfg.rate_cutoff_hz,
                                      mount_rotation(cfg.tracker_mount))
            deadline = time.monotonic() + 3.0
            while not self.pose.zeroed:  # the base frame: the straight manipulator at start
                s = self.tracker.newest()
                if s is not None:
                    self.pose.update(s)
                if time.monotonic() > deadline:
                    raise RigError("the tracker does not see its tool (no valid frames to zero the base frame)")
                time.sleep(0.2 / cfg.tracker_rate)
                self._keepalive(link)
        except BaseException:
            self._release()
            raise
        self._t0 = time.monotonic()

    def _keepalive(self, link: DeviceLink) -> None:
        """A DISARM keeps the device answering (and safe) while the host waits for something else."""
        st = link.request(proto.Disarm, timeout=0.05)
        if isinstance(st, proto.State):
            self._take_state(st)

    def _handshake(self, link: DeviceLink) -> None:
        cfg = self.config
        info = link.hello()
        if info is None:
            raise RigError(f"no answer to HELLO from {cfg.port} (is the firmware running?)")
        if isinstance(info, proto.NackMsg):
            raise RigError(f"the device does not speak protocol {proto.PROTOCOL_VERSION} (NACK {info.reason})")
        if not isinstance(info, proto.Info):
            raise RigError(f"unexpected answer to HELLO: {type(info).__name__}")
        if info.protocol != proto.PROTOCOL_VERSION:
            raise RigError(f"the device speaks protocol {info.protocol}, the host {proto.PROTOCOL_VERSION}")
        if info.channels < self.nch:
            raise RigError(f"the device has {info.channels} channels, the session needs {self.nch}")
        if (info.servo_min_us, info.servo_max_us) != (cfg.servo_min_us, cfg.servo_max_us):
            raise RigError(f"servo range: the device has {info.servo_min_us}-{info.servo_max_us} us, the "
                           f"configuration {cfg.servo_min_us}-{cfg.servo_max_us} us")
        device_limit = cfg.counts_to_bar(info.hard_limit_counts, 0, patm=self.params.Patm)
        if abs(device_limit - cfg.hard_limit) > 0.02:
            raise RigError(f"hard pressure limit: the device trips at {device_limit:.3f} bar, the configuration "
                           f"says {cfg.hard_limit:g} bar")
        if not cfg.soft_limit < device_limit:
            raise RigError(f"soft limit {cfg.soft_limit:g} bar is not below the device's trip {device_limit:.3f}")
        self.info = info
        self._cmd = (cfg.servo_min_us,) * info.channels

    def _measure_tare(self, link: DeviceLink) -> None:
        cfg = self.config
        self._expect_state(link.request(proto.Disarm, timeout=0.3), "disarm at open")
        if cfg.tare_samples == 0:
            return
        counts, st = link.read_counts(cfg.tare_samples)
        if len(counts) < cfg.tare_samples // 2 + 1:
            raise RigError(f"tare: only {len(counts)} of {cfg.tare_samples} readings answered")
        mean = counts.mean(axis=0)
        for ch in range(self.nch):
            off_bar = (mean[ch] - cfg.counts_offset[ch]) / cfg.counts_per_bar[ch]
            if abs(off_bar) > cfg.tare_tolerance_bar:
                raise RigError(f"tare: chamber {ch + 1} reads {off_bar:+.3f} bar gauge with the valves closed "
                               f"(tolerance {cfg.tare_tolerance_bar:g}; vent it or check the sensor)")
            self.tare[ch] = float(mean[ch])
        assert st is not None
        self._take_state(st)

    def _do_arm(self) -> None:
        self._arm_device()
        self.soft_trip = None
        self.lost_in_row = 0
        self._first_command = True

    def _arm_device(self) -> None:
        assert self.link is not None
        st = self._expect_state(self.link.request(proto.Arm, timeout=0.3), "arm")
        if not st.armed:
            raise RigError(f"arm: the device stayed disarmed (flags {proto.describe_flags(st.flags)})")
        self._armed_at = self._last_answer = time.monotonic()

    def _do_disarm(self) -> None:
        if self.link is None:
            return
        last: Exception | None = None
        # a device answers in a few ms; a longer wait each try is for a starved host or an emulator on one
        # (a stop under a CPU hog waited out 3 x 0.1 s and reported an unconfirmed disarm)
        for timeout in (0.1, 0.3, 0.9):
            try:
                st = self.link.request(proto.Disarm, timeout=timeout)
            except RigError as exc:  # the device is gone: its watchdog closes the valves
                last = exc
                break
            if isinstance(st, proto.State) and not st.armed:
                self._take_state(st)
                return
        raise RigError(f"disarm not confirmed by the device{f': {last}' if last else ''}; its watchdog closes "
                       f"the valves within {self.info.watchdog_ms if self.info else '?'} ms")

    def _do_close(self) -> None:
        self._release()

    def _release(self) -> None:
        if self.tracker is not None:
            self.tracker.close()
        if self.link is not None:
            self.link.close()

    # -- the closed loop's io ----------------------------------------------------------------------------
    def read(self) -> np.ndarray:
        self._check_readable()
        assert self.tracker is not None and self.pose is not None
        s = self.tracker.newest()
        now = time.monotonic()
        if s is None or now - s.t > self.config.tracker_timeout_s or self.tracker.failed:
            why = "its process failed" if self.tracker.failed else f"no frame for {self.config.tracker_timeout_s:g} s"
            raise RigError(f"tracker: {why}")
        self.pose.update(s)
        self._pose_t = s.t
        y = np.zeros(L.NY)
        y[L.Y_T] = now - self._t0
        y[L.Y_THETA], y[L.Y_GAMMA], y[L.Y_THETA_DOT], y[L.Y_GAMMA_DOT] = self.pose.pose
        y[L.Y_P1], y[L.Y_P2], y[L.Y_P3] = self.pressures
        if not self.spatial:
            y[L.Y_P2] = y[L.Y_P3] = self.params.Patm
        return y

    @property
    def tracker_age_ms(self) -> float:
        """Milliseconds since the tracker's newest frame arrived (a suspender's ``tracker_age_ms``)."""
        t = getattr(self, "_pose_t", None)
        return 0.0 if t is None else (time.monotonic() - t) * 1e3

    def servo_command(self, u: np.ndarray) -> tuple[int, ...]:
        """Pulse widths for flow command ``u``: the valve opening that delivers it at the measured pressure
        (the same map as the simulated servo actuator), over the configured servo range."""
        cfg = self.config
        span = cfg.servo_max_us - cfg.servo_min_us
        out = [cfg.servo_min_us] * len(self._cmd)
        for ch in range(self.nch):
            if not np.isfinite(u[ch]):
                s = 0.0
            elif self.native:  # openloop: the command is the servo position itself
                s = min(max(float(u[ch]), 0.0), 1.0)
            else:
                s = servo_target(float(u[ch]), float(self.pressures[ch]), self.par)
            out[ch] = int(round(cfg.servo_min_us + s * span))
        return tuple(out)

    def _why_disarmed(self) -> proto.State | None:
        """The device's STATE, whose flags tell why it is not armed (watchdog or trip): a DISARM asks for one
        without acting. The run's end, not a tick: the answer gets the link's whole timeout, and a second try."""
        assert self.link is not None
        for _ in range(2):
            st = self.link.request(proto.Disarm, timeout=max(self._timeout, self.config.timeout_ms / 1e3))
            if isinstance(st, proto.State):
                return st
        return None

    def write(self, u: np.ndarray, dt: float) -> None:
        self._check_armed()
        assert self.link is not None
        self._cmd = self.servo_command(np.asarray(u, float))
        if self._first_command:
            # the session sets up between arm and its first tick; if that took long enough for the
            # device's watchdog to disarm it, arm again now (only before the first command: a watchdog
            # trip during the run ends it)
            self._first_command = False
            if self.info is not None and time.monotonic() - self._armed_at > 0.5e-3 * self.info.watchdog_ms:
                self._arm_device()
        msg = self.link.request(proto.Command, self._cmd, timeout=self._timeout)
        now = time.monotonic()
        if msg is None:
            # a lost or corrupted frame: keep the last state; past the watchdog period without any
            # answer the device has disarmed itself anyway
            self.lost_in_row += 1
            silent = now - self._last_answer
            if silent > 1e-3 * (self.info.watchdog_ms if self.info else 100):
                # the run ends either way; a device that answers late (a starved host) says why it disarmed
                st = self._why_disarmed()
                if st is None or st.armed:
                    raise RigError(f"no answer from the device for {1e3 * silent:.0f} ms ({self.lost_in_row} "
                                   f"commands)")
                msg = st
            else:
                return
        self.lost_in_row = 0
        self._last_answer = now
        if isinstance(msg, proto.NackMsg) and msg.reason == proto.Nack.NOT_ARMED:
            msg = self._why_disarmed() or msg
        if isinstance(msg, proto.NackMsg) or not isinstance(msg, proto.State):
            self._expect_state(msg, "command")
        assert isinstance(msg, proto.State)
        self._take_state(msg)
        if not msg.armed:
            if msg.flags & proto.Flag.OVERPRESSURE:
                raise RigError(f"the device tripped at its hard pressure limit ({self.config.hard_limit:g} bar); "
                               f"pressures {self._pstr()}")
            if msg.flags & proto.Flag.WATCHDOG:
                raise RigError(f"the device's watchdog closed the valves (no command for "
                               f"{self.info.watchdog_ms if self.info else '?'} ms)")
            raise RigError(f"the device disarmed itself (flags {proto.describe_flags(msg.flags)})")
        over = [ch for ch in range(self.nch) if self.pressures[ch] > self.config.soft_limit]
        if over:
            self.soft_trip = f"chamber {over[0] + 1} at {self.pressures[over[0]]:.3f} bar"
            try:
                self.disarm()
            except RigError as exc:  # the device's own watchdog closes the valves
                log.error("disarm after the soft limit failed: %s", exc)
            raise RigError(f"soft pressure limit {self.config.soft_limit:g} bar passed ({self.soft_trip}); disarmed")

    def _pstr(self) -> str:
        return ", ".join(f"{p:.3f}" for p in self.pressures[: self.nch]) + " bar"

    def describe(self) -> dict[str, Any]:
        cfg = self.config
        info = self.info
        return dict(
            kind=self.kind, state=self.state, plant="spatial" if self.spatial else "planar", port=cfg.port,
            config=cfg.source, virtual_time=False,
            device=None if info is None else dict(protocol=info.protocol, firmware=info.firmware_version,
                                                  board_id=f"{info.board_id:#010x}", watchdog_ms=info.watchdog_ms,
                                                  channels=info.channels),
            tare_counts=self.tare[: self.nch], soft_limit=cfg.soft_limit, hard_limit=cfg.hard_limit,
            tracker=cfg.tracker, link=None if self.link is None else self.link.stats(),
            flags=None if self.state_msg is None else proto.describe_flags(self.state_msg.flags),
            device_rx_errors=None if self.state_msg is None else self.state_msg.rx_errors)
