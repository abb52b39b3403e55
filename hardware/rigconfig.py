"""A real rig's configuration, read from a TOML file (``hardware/rig.example.toml`` documents every key).

Everything the host needs to drive the rig of Section 5.2: the device port, the pressure sensors'
transfer function and tare, the servo range, the valve conductance, the soft and hard pressure
limits, the control rate and the tracker. :func:`load` validates every key; a bad one raises
:class:`RigConfigError` naming it (``pressure.soft_limit``), never a traceback.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Any

from softpneu.errors import InputError

__all__ = ["RigConfig", "RigConfigError", "load", "from_dict", "EXAMPLE", "TRACKER_KINDS"]

#: The documented example (the paper's rig on the emulator's defaults).
EXAMPLE = Path(str(files("softpneu.hardware") / "rig.example.toml"))
TRACKER_KINDS = ("none", "stream", "aurora")


class RigConfigError(InputError):
    """A rig configuration key with a bad value (``field`` is the dotted key)."""


@dataclass(frozen=True)
class RigConfig:
    """A validated rig configuration. Pressures in bar (absolute unless named gauge)."""

    # [device]
    port: str = "/dev/ttyACM0"
    baudrate: int = 921600
    timeout_ms: float = 20.0  # how long a command waits for its STATE
    # [control]
    rate: float = 200.0
    max_rate: float = 500.0
    preset: str = "prototype"
    # [servo]
    servo_min_us: int = 750
    servo_max_us: int = 2250
    channels: int = 3
    # [valve]
    conductance: float | None = None  # valve_C0 override of the preset
    # [pressure]
    counts_offset: tuple[float, ...] = (2000.0, 2000.0, 2000.0)  # counts at atmospheric pressure
    counts_per_bar: tuple[float, ...] = (30000.0, 30000.0, 30000.0)
    tare_samples: int = 20  # STATE readings averaged at open to re-measure the offset (0: keep the file's)
    tare_tolerance_bar: float = 0.05  # a tare further than this from the file's offset fails the check
    rest_timeout_s: float = 30.0  # a session waits (venting) this long for the chambers to read within tolerance
    # the twin's ceiling: a fully open valve holds 2.9 bar, the MPX2200GP reads up to 3 bar absolute
    soft_limit: float = 3.0  # the host disarms above this
    hard_limit: float = 3.1  # the firmware trips above this (the device's value is checked against it)
    # [tracker]
    tracker: str = "none"
    tracker_address: str = ""  # stream: tcp://host:port; aurora: serial port ("" = auto)
    tracker_rate: float = 40.0
    tracker_timeout_s: float = 0.5  # no tracker frame for this long: a rig fault
    # the rate estimator's corner (theta', gamma' from angles): at 6 Hz the 0.2 deg tracker noise in
    # theta' swings law (16)'s command across the valve's whole range (docs/experiments.md)
    rate_cutoff_hz: float = 1.0
    tracker_mount: tuple[float, ...] = (0.0, 0.0, 0.0)  # base -> tracker: R = Rz(a) Ry(b) Rx(c), degrees
    source: str = field(default="", compare=False)  # the file it came from

    # -- conversions -------------------------------------------------------------------------------
    def counts_to_bar(self, counts: int, ch: int, offset: float | None = None, patm: float = 1.0) -> float:
        """Absolute pressure (bar) of a raw ADC reading: ``Patm + (counts - offset) / gain``."""
        off = self.counts_offset[ch] if offset is None else offset
        return patm + (counts - off) / self.counts_per_bar[ch]

    def bar_to_counts(self, p_abs: float, ch: int, patm: float = 1.0) -> float:
        return self.counts_offset[ch] + (p_abs - patm) * self.counts_per_bar[ch]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


# key in the file -> (field, kind); kind: "str", "int", "pos" (>0 float), "nonneg", "list" (per channel)
_KEYS: dict[str, dict[str, tuple[str, str]]] = {
    "device": {"port": ("port", "str"), "baudrate": ("baudrate", "int"), "timeout_ms": ("timeout_ms", "pos")},
    "control": {"rate": ("rate", "pos"), "max_rate": ("max_rate", "pos"), "preset": ("preset", "str")},
    "servo": {"min_us": ("servo_min_us", "int"), "max_us": ("servo_max_us", "int"), "channels": ("channels", "int")},
    "valve": {"conductance": ("conductance", "pos")},
    "pressure": {"counts_offset": ("counts_offset", "list"), "counts_per_bar": ("counts_per_bar", "list"),
                 "tare_samples": ("tare_samples", "int"), "tare_tolerance": ("tare_tolerance_bar", "pos"),
                 "rest_timeout_s": ("rest_timeout_s", "nonneg"),
                 "soft_limit": ("soft_limit", "pos"), "hard_limit": ("hard_limit", "pos")},
    "tracker": {"kind": ("tracker", "str"), "address": ("tracker_address", "str"), "rate": ("tracker_rate", "pos"),
                "timeout_s": ("tracker_timeout_s", "pos"), "rate_cutoff_hz": ("rate_cutoff_hz", "pos"),
                "mount": ("tracker_mount", "euler")},
}


def _value(key: str, kind: str, v: Any, channels: int) -> Any:
    if kind == "str":
        if not isinstance(v, str):
            raise RigConfigError(key, f"must be a string, got {v!r}")
        return v
    if kind == "euler":
        if not isinstance(v, list) or len(v) != 3:
            raise RigConfigError(key, f"must be three angles [a, b, c] in degrees, got {v!r}")
        return tuple(_value(key, "float", x, channels) for x in v)
    if kind == "list":
        vals = v if isinstance(v, list) else [v] * channels
        if len(vals) != channels:
            raise RigConfigError(key, f"needs one value per channel ({channels}), got {len(vals)}")
        return tuple(_value(key, "float", x, channels) for x in vals)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise RigConfigError(key, f"must be a number, got {v!r}")
    if kind == "int":
        if not isinstance(v, int):
            raise RigConfigError(key, f"must be an integer, got {v!r}")
        return v
    v = float(v)
    if not math.isfinite(v):
        raise RigConfigError(key, f"must be finite, got {v!r}")
    if kind == "pos" and not v > 0:
        raise RigConfigError(key, f"must be positive, got {v:g}")
    return v


def from_dict(data: dict[str, Any], source: str = "") -> RigConfig:
    """A validated :class:`RigConfig` from parsed TOML; unknown sections and keys are refused."""
    if not isinstance(data, dict):
        raise RigConfigError("", "a rig configuration is a table of sections")
    channels = data.get("servo", {}).get("channels", RigConfig.channels) if isinstance(data.get("servo"), dict) else 3
    channels = _value("servo.channels", "int", channels, 1)
    if not 1 <= channels <= 4:
        raise RigConfigError("servo.channels", f"must be 1..4, got {channels}")
    kw: dict[str, Any] = {}
    for section, table in data.items():
        if section not in _KEYS:
            raise RigConfigError(section, f"unknown section (known: {', '.join(_KEYS)})")
        if not isinstance(table, dict):
            raise RigConfigError(section, "must be a table")
        for key, v in table.items():
            if key not in _KEYS[section]:
                raise RigConfigError(f"{section}.{key}", f"unknown key (known: {', '.join(_KEYS[section])})")
            name, kind = _KEYS[section][key]
            kw[name] = _value(f"{section}.{key}", kind, v, channels)
    for name in ("counts_offset", "counts_per_bar"):
        if name not in kw:
            kw[name] = (getattr(RigConfig, name)[0],) * channels
    cfg = RigConfig(**kw, source=source)
    _check(cfg)
    return cfg


def _check(c: RigConfig) -> None:
    if not 1 <= c.baudrate <= 10_000_000:
        raise RigConfigError("device.baudrate", f"must be 1..10000000, got {c.baudrate}")
    if not 400 <= c.servo_min_us < c.servo_max_us <= 2600:
        raise RigConfigError("servo.min_us", f"need 400 <= min_us < max_us <= 2600 us, got {c.servo_min_us}, "
                                             f"{c.servo_max_us}")
    if any(g <= 0 for g in c.counts_per_bar):
        raise RigConfigError("pressure.counts_per_bar", "must be positive (counts rise with pressure)")
    if not 1.0 < c.soft_limit < c.hard_limit:
        raise RigConfigError("pressure.soft_limit", f"need 1 bar < soft_limit < hard_limit, got {c.soft_limit:g} "
                                                    f"and {c.hard_limit:g}")
    top = min(c.bar_to_counts(c.hard_limit, ch) for ch in range(c.channels))
    if top >= 65535:
        raise RigConfigError("pressure.hard_limit", f"{c.hard_limit:g} bar is beyond the sensor's range "
                                                    f"({c.counts_to_bar(65535, 0):.3g} bar at the ADC rail)")
    if not c.rate <= c.max_rate:
        raise RigConfigError("control.rate", f"{c.rate:g} Hz is above control.max_rate {c.max_rate:g} Hz")
    if not 0 <= c.rest_timeout_s <= 3600:
        raise RigConfigError("pressure.rest_timeout_s", f"must be 0..3600 s, got {c.rest_timeout_s:g}")
    if c.tare_samples < 0:
        raise RigConfigError("pressure.tare_samples", f"must be >= 0, got {c.tare_samples}")
    if c.tracker not in TRACKER_KINDS:
        raise RigConfigError("tracker.kind", f"must be one of {', '.join(TRACKER_KINDS)}, got {c.tracker!r}")
    if c.tracker == "stream" and not c.tracker_address.startswith("tcp://"):
        raise RigConfigError("tracker.address", f"a stream tracker needs tcp://host:port, got {c.tracker_address!r}")
    if c.rate_cutoff_hz >= 0.5 * min(c.rate, c.tracker_rate if c.tracker != "none" else c.rate):
        raise RigConfigError("tracker.rate_cutoff_hz", f"{c.rate_cutoff_hz:g} Hz is not below half the sample rate")


def load(path: str | Path) -> RigConfig:
    """Read and validate a rig configuration file."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise RigConfigError("config", f"cannot read {p}: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RigConfigError("config", f"{p} is not valid TOML: {exc}") from None
    return from_dict(data, source=str(p))
