"""The hardware rig kinds a session can run on, next to ``sim``.

``serial``
    The real rig (:class:`hardware.serialrig.SerialRig`) described by the TOML file the server was
    started with (``softpneu serve --rig-config FILE``, or ``SOFTPNEU_RIG_CONFIG``).
``emulator``
    The same serial rig, talking over a real pty to the device emulator (``python -m
    hardware.emulator``), which this server starts in a child process on first use (one per plant
    kind) and stops when it exits. The whole hardware path runs without hardware.

Both run their real-time loop in a process of its own (``PROCESS_RIGS``), at the rig's default
rate unless the request gives one, and only in real time.
"""

from __future__ import annotations

import atexit
import functools
import logging
import os
import select
import subprocess
import sys
import threading
import time
from dataclasses import asdict, replace
from typing import Any

import numpy as np

from hardware.rigconfig import RigConfig, RigConfigError
from hardware.rigconfig import load as load_config
from hardware.serialrig import SerialRig
from softpneu.equilibrium import equilibrium

from .errors import FieldError
from .sessions import PROCESS_RIGS, RIG_DEFAULTS, RIG_PREPARE, RIGS, SessionSpec, child_env

__all__ = ["CONFIG_ENV", "EmulatorProcess", "emulators", "serial_config"]

log = logging.getLogger("softpneu.rigs")

#: The environment variable that names the serial rig's configuration file.
CONFIG_ENV = "SOFTPNEU_RIG_CONFIG"
#: The emulator rig's watchdog period. The firmware's is 100 ms; the emulator is a Python process
#: sharing the machine with the server, and a 100+ ms stall of either on a busy laptop would end the
#: run. The 100 ms watchdog itself is tested on the emulator (tests/test_serial_rig.py).
#: ``SOFTPNEU_EMULATOR_WATCHDOG_MS`` sets another (read when an emulator starts).
EMULATOR_WATCHDOG_MS = 250


def serial_config() -> RigConfig:
    """The serial rig's configuration (read again only when the file changes)."""
    path = os.environ.get(CONFIG_ENV)
    if not path:
        raise FieldError(("body", "rig"), "no rig configuration: start the server with --rig-config FILE "
                                          f"(or set {CONFIG_ENV})")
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


def _check_request(cfg: RigConfig, req: dict[str, Any]) -> None:
    """Refuse (FieldError) a request the rig cannot serve safely."""
    if not req["realtime"]:
        raise FieldError(("body", "realtime"), "a hardware rig runs in real time only")
    if req["rate"] > cfg.max_rate:
        raise FieldError(("body", "rate"), f"{req['rate']:g} Hz is above the rig's max_rate {cfg.max_rate:g} Hz")
    need = 2 if req["plant"] == "spatial" else 1
    if cfg.channels < need:
        raise FieldError(("body", "plant"), f"the rig has {cfg.channels} channel(s); {req['plant']} needs {need}")
    # a setpoint whose equilibrium needs more than the soft limit would only ever end in a trip
    spatial = req["plant"] == "spatial"
    peq = float(np.max(equilibrium(req["params"], spatial, *req["setpoint"]).P))
    if peq > cfg.soft_limit:
        raise FieldError(("body", "setpoint", "theta"), f"the equilibrium needs {peq:.2f} bar, above the rig's "
                                                        f"soft pressure limit {cfg.soft_limit:g} bar")


def _prepare_serial(req: dict[str, Any]) -> dict[str, Any]:
    cfg = serial_config()
    _check_request(cfg, req)
    return dict(config=asdict(cfg))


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
    """``python -m hardware.emulator --pty`` in a child process: its device path and tracker address."""

    def __init__(self, spatial: bool, extra: list[str] | None = None) -> None:
        self.spatial = spatial
        self.extra = list(extra or [])
        self.proc: subprocess.Popen | None = None
        self.device = ""
        self.tracker = ""

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def start(self, timeout: float = 30.0) -> None:
        cmd = [sys.executable, "-m", "hardware.emulator", "--pty", "--tracker-port", "0",
               "--watchdog-ms", os.environ.get("SOFTPNEU_EMULATOR_WATCHDOG_MS", str(EMULATOR_WATCHDOG_MS)),
               *self.extra]
        if self.spatial:
            cmd.append("--spatial")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, env=child_env(), bufsize=0,
                                     preexec_fn=_die_with_parent)
        deadline = time.monotonic() + timeout
        assert self.proc.stdout is not None
        fd, buf = self.proc.stdout.fileno(), b""
        while not (self.device and self.tracker):
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                self.stop()
                raise FieldError(("body", "rig"), f"the device emulator did not start within {timeout:g} s")
            chunk = os.read(fd, 4096)  # unbuffered: select() sees every byte not yet read
            if not chunk:
                code = self.proc.wait(5)
                raise FieldError(("body", "rig"), f"the device emulator exited (code {code})")
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                word, _, value = line.decode().strip().partition(" ")
                if word == "device":
                    self.device = value
                elif word == "tracker":
                    self.tracker = value
        log.info("device emulator (pid %s): %s, tracker %s", self.proc.pid, self.device, self.tracker)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        if self.proc is not None and self.proc.stdout is not None:
            self.proc.stdout.close()


class _Emulators:
    """One emulator per plant kind, started on first use, stopped at exit."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._by_kind: dict[bool, EmulatorProcess] = {}
        atexit.register(self.stop_all)

    def get(self, spatial: bool) -> EmulatorProcess:
        with self._lock:
            emu = self._by_kind.get(spatial)
            if emu is None or not emu.alive:
                emu = EmulatorProcess(spatial)
                emu.start()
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


def _prepare_emulator(req: dict[str, Any]) -> dict[str, Any]:
    _check_request(EMULATOR_CONFIG, req)  # before an emulator is started for it
    emu = emulators.get(req["plant"] == "spatial")
    return dict(config=asdict(replace(EMULATOR_CONFIG, port=emu.device, tracker_address=emu.tracker)))


RIGS["serial"] = _make_serial
RIGS["emulator"] = _make_serial
RIG_PREPARE["serial"] = _prepare_serial
RIG_PREPARE["emulator"] = _prepare_emulator
RIG_DEFAULTS["serial"] = lambda: (serial_config().rate, serial_config().preset)
RIG_DEFAULTS["emulator"] = lambda: (EMULATOR_CONFIG.rate, EMULATOR_CONFIG.preset)
PROCESS_RIGS.update(("serial", "emulator"))
