"""The rig kinds a session can run on: ``sim``, ``serial`` and ``emulator`` (:func:`default_rig_kinds`).

``sim``
    The simulated rig (:class:`softpneu.hardware.simrig.SimRig`), on virtual time.
``serial``
    The real rig (:class:`softpneu.hardware.serialrig.SerialRig`) described by the TOML file the server was
    started with (``softpneu serve --rig-config FILE``: :attr:`LabConfig.rig_config`).
``emulator``
    The same serial rig, talking over a real pty to the device emulator (``python -m
    softpneu.hardware.emulator``), which this server starts in a child process on first use (one per plant
    kind, after the session has been admitted) and stops when it exits. The whole hardware path
    runs without hardware.

The hardware kinds run their real-time loop in a process of its own, at the rig's default rate
unless the request gives one, and only in real time.
"""

from __future__ import annotations

import atexit
import functools
import json
import logging
import os
import select
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, replace
from typing import Any

import numpy as np

from softpneu.equilibrium import equilibrium
from softpneu.hardware.rigconfig import RigConfig, RigConfigError
from softpneu.hardware.rigconfig import load as load_config
from softpneu.hardware.serialrig import SerialRig

from .config import LabConfig
from .errors import FieldError
from .loop import make_sim_rig
from .loopproc import child_env
from .rigkinds import RigKind, RigKinds
from .spec import SessionSpec

__all__ = ["EmulatorProcess", "emulator_flags", "emulators", "serial_config", "default_rig_kinds", "SIM", "device_lock",
           "rig_config", "read_state", "clear_rig_fault", "venting_wait"]

log = logging.getLogger("softpneu.rigs")


def serial_config(path: str | None) -> RigConfig:
    """The serial rig's configuration (read again only when the file changes)."""
    if not path:
        raise FieldError(("body", "rig"), "no rig configuration: start the server with --rig-config FILE "
                                          "(or set SOFTPNEU_RIG_CONFIG)")
    try:
        mtime = os.stat(path).st_mtime_ns
    except OSError:
        mtime = None  # the loader says why it cannot read it
    return _load(path, mtime)


@functools.lru_cache(maxsize=8)
def _load(path: str, mtime_ns: int | None) -> RigConfig:
    try:
        return load_config(path)
    except RigConfigError as exc:
        raise FieldError(("body", "rig"), f"rig configuration {path}: {exc.field}: {exc.message}") from None


def _check_request(cfg: RigConfig, spec: SessionSpec) -> None:
    """Refuse (FieldError) a request the rig cannot serve safely."""
    if spec.rate > cfg.max_rate:
        raise FieldError(("body", "rate"), f"{spec.rate:g} Hz is above the rig's max_rate {cfg.max_rate:g} Hz")
    need = 2 if spec.spatial else 1
    if cfg.channels < need:
        raise FieldError(("body", "plant"), f"the rig has {cfg.channels} channel(s); {spec.plant} needs {need}")
    # a setpoint whose equilibrium needs more than the soft limit would only ever end in a trip
    peq = float(np.max(equilibrium(spec.params, spec.spatial, *spec.setpoint).P))
    if peq > cfg.soft_limit:
        raise FieldError(("body", "setpoint", "theta"), f"the equilibrium needs {peq:.2f} bar, above the rig's "
                                                        f"soft pressure limit {cfg.soft_limit:g} bar")


def _serial_defaults(path: str | None) -> tuple[float, str]:
    cfg = serial_config(path)
    return cfg.rate, cfg.preset


def _check_serial(path: str | None, spec: SessionSpec) -> None:
    _check_request(serial_config(path), spec)


def _prepare_serial(path: str | None, spec: SessionSpec) -> dict[str, Any]:
    return dict(config=asdict(serial_config(path)))


def _make_serial(spec: SessionSpec) -> SerialRig:
    cfg = RigConfig(**spec.rig_options["config"])
    return SerialRig(cfg, spec.params, spec.spatial, spec.rate)


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the server dies, however it dies (Linux prctl)."""
    try:
        import ctypes
        import signal

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except Exception:  # noqa: BLE001 - elsewhere the emulator outlives a killed server
        pass


class EmulatorProcess:
    """The lab's one way to start the device emulator: ``python -m softpneu.hardware.emulator --pty`` in a
    child process (its plant and threads never compete with a loop for the interpreter); its device path and
    tracker address. Used by the server's emulator rig (:data:`emulators`), ``softpneu reproduce --rig
    emulator`` and ``softpneu/Rig-v0``.

    ``extra``: further command-line flags (``--seed``, ``--set k=v``...; :func:`emulator_flags` makes them from
    the keyword arguments of :class:`softpneu.hardware.emulator.Emulator`). ``control``: the child answers
    :meth:`state` (the device's own view: armed, flags, servo pulses, pressures)."""

    def __init__(self, spatial: bool, extra: list[str] | None = None, watchdog_ms: int = 250,
                 control: bool = False) -> None:
        self.spatial = spatial
        self.watchdog_ms = int(watchdog_ms)
        self.extra = list(extra or [])
        self.control = bool(control)
        self.proc: subprocess.Popen | None = None
        self.device = ""
        self.tracker = ""
        self._buf = b""
        self._lock = threading.Lock()
        self._last: dict[str, Any] | None = None

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def _line(self, deadline: float, what: str) -> str | None:
        """The child's next line of output (None at its end); FieldError past ``deadline``."""
        assert self.proc is not None and self.proc.stdout is not None
        fd = self.proc.stdout.fileno()
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                raise FieldError(("body", "rig"), f"the device emulator did not {what} in time")
            chunk = os.read(fd, 4096)  # unbuffered: select() sees every byte not yet read
            if not chunk:
                return None
            self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        return line.decode().strip()

    def start(self, timeout: float = 180.0) -> None:
        """Start the emulator and read its device path and tracker address (FieldError if it cannot).

        ``timeout`` is generous: on a fresh install the emulator's first start compiles the plant's
        kernels (about a minute on a small machine) before it prints its addresses."""
        cmd = [sys.executable, "-m", "softpneu.hardware.emulator", "--pty", "--tracker-port", "0",
               "--watchdog-ms", str(self.watchdog_ms), *self.extra]
        if self.spatial:
            cmd.append("--spatial")
        if self.control:
            cmd.append("--control")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, env=child_env(), bufsize=0,
                                     stdin=subprocess.PIPE if self.control else subprocess.DEVNULL,
                                     preexec_fn=_die_with_parent)
        deadline = time.monotonic() + timeout
        while not (self.device and self.tracker):
            try:
                line = self._line(deadline, f"start within {timeout:g} s")
            except FieldError:
                self.stop()
                raise
            if line is None:
                code = self.proc.wait(5)
                self.stop()  # closes its pipe: nothing of it is left behind
                raise FieldError(("body", "rig"), f"the device emulator exited (code {code})")
            word, _, value = line.partition(" ")
            if word == "device":
                self.device = value
            elif word == "tracker":
                self.tracker = value
        log.info("device emulator (pid %s): %s, tracker %s", self.proc.pid, self.device, self.tracker)

    def state(self, timeout: float = 10.0) -> dict[str, Any]:
        """The device's own view now (``control=True``): ``armed``, ``flags``, ``servo_us``, ``pressures_bar``;
        once stopped, its view when :meth:`stop` ended it."""
        if self.control and not self.alive and self._last is not None:
            return self._last
        if not (self.control and self.alive):
            raise RuntimeError("state: the emulator runs without control (or has exited)")
        assert self.proc is not None and self.proc.stdin is not None
        with self._lock:
            self.proc.stdin.write(b"state\n")
            self.proc.stdin.flush()
            deadline = time.monotonic() + timeout
            while True:
                line = self._line(deadline, "answer")
                if line is None:
                    raise RuntimeError("state: the emulator exited")
                word, _, value = line.partition(" ")
                if word == "state":
                    self._last = json.loads(value)
                    return self._last

    @property
    def armed(self) -> bool:
        return bool(self.state()["armed"])

    @property
    def servo_us(self) -> tuple[int, ...]:
        return tuple(self.state()["servo_us"])

    def stop(self) -> None:
        if self.control and self.alive:
            try:
                self.state(timeout=2.0)  # the device's last view, for :meth:`state` after the end
            except (RuntimeError, FieldError, OSError, ValueError):
                pass
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        if self.proc is not None:
            for pipe in (self.proc.stdout, self.proc.stdin):
                if pipe is not None:
                    pipe.close()


#: :class:`softpneu.hardware.emulator.Emulator`'s keyword arguments that its command line takes, and the flag.
EMULATOR_FLAGS = {"seed": "--seed", "hard_limit_bar": "--hard-limit", "corrupt": "--corrupt",
                  "tracker_rate": "--tracker-rate", "preset": "--preset"}


def emulator_flags(options: dict[str, Any]) -> list[str]:
    """The emulator's command-line flags for keyword arguments of its class (``params_overrides``: ``--set``);
    ValueError naming one it has no flag for. ``watchdog_ms`` and ``spatial`` are :class:`EmulatorProcess`'s."""
    out: list[str] = []
    for name, value in options.items():
        if name == "params_overrides":
            for k, v in dict(value or {}).items():
                out += ["--set", f"{k}={v}"]
        elif name in EMULATOR_FLAGS:
            out += [EMULATOR_FLAGS[name], str(value)]
        else:
            known = ", ".join(["watchdog_ms", *EMULATOR_FLAGS, "params_overrides"])
            raise ValueError(f"emulator.{name}: not settable on the emulator's command line (known: {known})")
    return out


class _Emulators:
    """One emulator per plant kind, started on first use, stopped at exit.

    The emulators are started from one thread of their own that lives as long as the server: the
    child's death signal (``_die_with_parent``, Linux's PR_SET_PDEATHSIG) follows the *thread* that
    started it, and a request's worker thread is retired by the server's thread pool after 10 s idle,
    which killed an emulator started from one (its device gone in the middle of a session)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._by_kind: dict[bool, EmulatorProcess] = {}
        self._starter = ThreadPoolExecutor(1, thread_name_prefix="softpneu-emulators")
        atexit.register(self.stop_all)

    def get(self, spatial: bool, watchdog_ms: int = 250) -> EmulatorProcess:
        with self._lock:
            emu = self._by_kind.get(spatial)
            if emu is None or not emu.alive or emu.watchdog_ms != int(watchdog_ms):
                if emu is not None:
                    emu.stop()
                emu = EmulatorProcess(spatial, watchdog_ms=watchdog_ms)
                self._starter.submit(emu.start).result()
                self._by_kind[spatial] = emu
            return emu

    def stop_all(self) -> None:
        with self._lock:
            for emu in self._by_kind.values():
                emu.stop()
            self._by_kind.clear()


emulators = _Emulators()

#: The emulator rig: the example configuration's numbers (they match the emulator's defaults).
EMULATOR_CONFIG = replace(RigConfig(), tracker="stream", tracker_address="tcp://127.0.0.1:1", source="emulator")


def _emulator_defaults() -> tuple[float, str]:
    return EMULATOR_CONFIG.rate, EMULATOR_CONFIG.preset


def _check_emulator(spec: SessionSpec) -> None:
    _check_request(EMULATOR_CONFIG, spec)


def _prepare_emulator(watchdog_ms: int, spec: SessionSpec) -> dict[str, Any]:
    emu = emulators.get(spec.spatial, watchdog_ms)
    return dict(config=asdict(replace(EMULATOR_CONFIG, port=emu.device, tracker_address=emu.tracker)))


def _sim_defaults() -> tuple[float, str]:
    return 1000.0, "paper-sim"


#: The simulated rig: virtual time, the session's own loop in the server.
SIM = RigKind("sim", make=make_sim_rig, defaults=_sim_defaults, virtual_time=True,
              description="the simulated rig (the plant with sensor models), on virtual time")


def default_rig_kinds(config: LabConfig) -> RigKinds:
    """The rig kinds of a server started with ``config``: sim, serial (its --rig-config) and emulator."""
    path = os.path.abspath(config.rig_config) if config.rig_config else None
    return RigKinds([
        SIM,
        RigKind("serial", make=_make_serial, defaults=functools.partial(_serial_defaults, path),
                check=functools.partial(_check_serial, path), prepare=functools.partial(_prepare_serial, path),
                own_process=True, realtime_only=True, description="the real rig of the --rig-config file"),
        RigKind("emulator", make=_make_serial, defaults=_emulator_defaults, check=_check_emulator,
                prepare=functools.partial(_prepare_emulator, config.emulator_watchdog_ms), own_process=True,
                realtime_only=True, description="the serial rig on the device emulator (no hardware)"),
    ])


# -- the rig between sessions: its state, clearing a fault, waiting for the chambers to vent -----------------
#: One lock per device path: the idle reads, a fault's clearing and a session's venting wait never talk to
#: the device at the same time (a session's own loop holds it from its start to its end: see ``busy``).
_device_locks: dict[str, threading.Lock] = {}
_locks_lock = threading.Lock()


def device_lock(port: str) -> threading.Lock:
    """The lock of the device at ``port``."""
    with _locks_lock:
        return _device_locks.setdefault(port, threading.Lock())


def rig_config(kind: str, config: LabConfig, spatial: bool = False, start: bool = True) -> RigConfig | None:
    """The configuration of hardware rig ``kind`` (``serial``, ``emulator``), or None for the sim rig.

    For the emulator, ``start`` starts its process when it is not running (the emulated device's power);
    without it, None when it is not running. FieldError when there is no serial configuration."""
    if kind == "emulator":
        if not start:
            with emulators._lock:
                emu = emulators._by_kind.get(spatial)
            if emu is None or not emu.alive:
                return None
        else:
            emu = emulators.get(spatial, config.emulator_watchdog_ms)
        return replace(EMULATOR_CONFIG, port=emu.device, tracker_address=emu.tracker)
    if kind == "serial":
        return serial_config(os.path.abspath(config.rig_config) if config.rig_config else None)
    return None


def gauge(cfg: RigConfig, counts: Any, channels: int) -> list[float]:
    """Gauge pressures (bar) of raw counts against the configuration's offsets: what the tare compares."""
    return [float((counts[ch] - cfg.counts_offset[ch]) / cfg.counts_per_bar[ch]) for ch in range(channels)]


def read_state(cfg: RigConfig, patm: float = 1.0, readings: int = 3, busy: Any = None) -> dict[str, Any] | None:
    """The device's state, read without arming it (HELLO, then a few DISARMs): connected, pressures,
    servo positions, flags (armed, a latched trip, the watchdog), the limits and the tare tolerance.

    ``busy()``, asked with the device's lock held: a session runs on the device, whose loop alone may
    talk to it (a DISARM from here would end its run). Then nothing is sent and None is returned."""
    from softpneu.hardware import protocol as proto
    from softpneu.hardware.rig import RigError
    from softpneu.hardware.serialrig import DeviceLink

    out: dict[str, Any] = dict(connected=False, port=cfg.port, soft_limit=cfg.soft_limit, hard_limit=cfg.hard_limit,
                               tare_tolerance=cfg.tare_tolerance_bar, rest_timeout_s=cfg.rest_timeout_s,
                               servo_range_us=[cfg.servo_min_us, cfg.servo_max_us])
    with device_lock(cfg.port):
        if busy is not None and busy():
            return None
        try:
            link = DeviceLink(cfg.port, cfg.baudrate)
        except RigError as exc:
            return dict(out, error=str(exc))
        try:
            info = link.hello()
            if not isinstance(info, proto.Info):
                return dict(out, error="no answer to HELLO" if info is None else f"answered {type(info).__name__}")
            counts, st = link.read_counts(readings)
        except RigError as exc:
            return dict(out, error=str(exc))
        finally:
            link.close()
    if st is None or not len(counts):
        return dict(out, connected=True, error="no STATE answered")
    n = min(info.channels, cfg.channels)
    mean = counts.mean(axis=0)
    g = gauge(cfg, mean, n)
    span = cfg.servo_max_us - cfg.servo_min_us
    return dict(out, connected=True, firmware=info.firmware_version, channels=n, watchdog_ms=info.watchdog_ms,
                pressures=[patm + x for x in g], gauge=g, vented=all(abs(x) <= cfg.tare_tolerance_bar for x in g),
                servo_us=list(st.servo_us[:n]), servo=[(u - cfg.servo_min_us) / span for u in st.servo_us[:n]],
                flags=proto.describe_flags(st.flags), armed=bool(st.flags & proto.Flag.ARMED),
                trip=bool(st.flags & proto.Flag.OVERPRESSURE), sensor_fault=bool(st.flags & proto.Flag.SENSOR_FAULT),
                watchdog_tripped=bool(st.flags & proto.Flag.WATCHDOG))


def clear_rig_fault(cfg: RigConfig, busy: Any = None) -> str:
    """CLEAR_FAULT on the device (:func:`softpneu.hardware.rigcheck.clear_fault`); RigError if refused
    or if ``busy()`` (asked with the device's lock held: a session runs on it)."""
    from softpneu.hardware.rig import RigError
    from softpneu.hardware.rigcheck import clear_fault

    with device_lock(cfg.port):
        if busy is not None and busy():
            raise RigError("a session runs on the rig: stop it first")
        return clear_fault(cfg)


def venting_wait(session: Any, poll_s: float = 0.2) -> dict[str, Any] | None:
    """Before a hardware session's loop opens the rig: while a chamber reads above the tare tolerance
    (still venting from the last run), wait with the valves closed, the session's status ``venting``.

    Returns what was waited (``waited_s``, ``gauge``, ``vented``), or None when there was nothing to wait
    for (not a hardware rig, vented already, or the device does not answer: the rig's own open says why).
    After ``rest_timeout_s`` the loop starts anyway and its tare fails with its own message."""
    from softpneu.hardware.rig import RigError
    from softpneu.hardware.serialrig import DeviceLink

    raw = session.spec.rig_options.get("config")
    if not raw:
        return None
    cfg = RigConfig(**raw)
    n = 2 if session.spec.spatial else 1
    t0 = time.monotonic()
    deadline = t0 + cfg.rest_timeout_s
    g: list[float] = []
    with device_lock(cfg.port):
        try:
            link = DeviceLink(cfg.port, cfg.baudrate)
        except RigError:
            return None
        try:
            while True:
                counts, _st = link.read_counts(5)
                if not len(counts):
                    return None
                g = gauge(cfg, counts.mean(axis=0), n)
                vented = all(abs(x) <= cfg.tare_tolerance_bar for x in g)
                if vented or time.monotonic() >= deadline or session._stop_reason is not None:
                    break
                session.status = "venting"
                session.venting = dict(gauge=g, tolerance=cfg.tare_tolerance_bar, waited_s=time.monotonic() - t0,
                                       timeout_s=cfg.rest_timeout_s)
                time.sleep(poll_s)
        except RigError:
            return None
        finally:
            link.close()
    waited = time.monotonic() - t0
    if session.status == "venting":
        session.status = "starting"
    if getattr(session, "venting", None) is None:
        return None
    session.venting = dict(session.venting, gauge=g, waited_s=waited, vented=vented, done=True)
    log.info("session %s: waited %.1f s for the chambers to vent (%s)", session.id, waited,
             ", ".join(f"{x:+.3f}" for x in g))
    return dict(waited_s=waited, gauge=g, vented=vented, tolerance=cfg.tare_tolerance_bar)
