"""The start-up check of a real rig (``softpneu rig check``): is it safe and sane to run a session?

Each item is checked against the connected device, never arming it: the firmware answers and
speaks this protocol, its servo range and hard pressure limit match the configuration, the soft
limit is below the trip, the pressure tare with the valves closed is near the configured offset,
no fault is latched, and the tracker sees its tool.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from . import protocol as proto
from .rig import RigError
from .rigconfig import RigConfig
from .serialrig import DeviceLink
from .tracker import PolledTracker

__all__ = ["CheckItem", "check_rig", "clear_fault"]


@dataclass
class CheckItem:
    name: str
    ok: bool
    detail: str

    def __post_init__(self) -> None:
        self.ok = bool(self.ok)  # numpy comparisons give numpy booleans


def check_rig(cfg: RigConfig, patm: float = 1.0, tracker_frames: int = 10) -> list[CheckItem]:
    """Every check item; stops early only when the device does not answer at all."""
    items: list[CheckItem] = []
    try:
        link = DeviceLink(cfg.port, cfg.baudrate)
    except RigError as exc:
        return [CheckItem("device", False, str(exc))]
    try:
        info = link.hello()
        if not isinstance(info, proto.Info):
            detail = "no answer to HELLO" if info is None else f"answered {type(info).__name__} {info}"
            return [CheckItem("device", False, f"{cfg.port}: {detail}")]
        items.append(CheckItem("firmware", info.protocol == proto.PROTOCOL_VERSION,
                               f"firmware {info.firmware_version}, protocol {info.protocol} (host "
                               f"{proto.PROTOCOL_VERSION}), board {info.board_id:#010x}, {info.channels} channel(s), "
                               f"watchdog {info.watchdog_ms} ms"))
        items.append(CheckItem("watchdog", 0 < info.watchdog_ms <= 500, f"{info.watchdog_ms} ms (at most 500)"))
        same = (info.servo_min_us, info.servo_max_us) == (cfg.servo_min_us, cfg.servo_max_us)
        items.append(CheckItem("servo range", same, f"device {info.servo_min_us}-{info.servo_max_us} us, "
                                                    f"configuration {cfg.servo_min_us}-{cfg.servo_max_us} us"))
        trip = cfg.counts_to_bar(info.hard_limit_counts, 0, patm=patm)
        items.append(CheckItem("hard limit", abs(trip - cfg.hard_limit) <= 0.02,
                               f"device trips at {trip:.3f} bar, configuration {cfg.hard_limit:g} bar"))
        items.append(CheckItem("soft limit", cfg.soft_limit < trip,
                               f"{cfg.soft_limit:g} bar, below the trip by {trip - cfg.soft_limit:.3f} bar"))
        counts, last = link.read_counts(max(cfg.tare_samples, 5))
        flags = last.flags if last is not None else 0
        if len(counts):
            mean = counts.mean(axis=0)
            for ch in range(min(cfg.channels, info.channels)):
                off = (mean[ch] - cfg.counts_offset[ch]) / cfg.counts_per_bar[ch]
                items.append(CheckItem(f"tare chamber {ch + 1}", abs(off) <= cfg.tare_tolerance_bar,
                                       f"{mean[ch]:.0f} counts = {off:+.3f} bar gauge with the valves closed "
                                       f"(tolerance {cfg.tare_tolerance_bar:g})"))
        else:
            items.append(CheckItem("tare", False, "no STATE answered"))
        latched = bool(flags & (proto.Flag.OVERPRESSURE | proto.Flag.SENSOR_FAULT))
        items.append(CheckItem("faults", not latched, f"flags {proto.describe_flags(flags)}"
                               + ("; clear with `softpneu rig clear`" if flags & proto.Flag.OVERPRESSURE else "")))
    finally:
        link.close()
    if cfg.tracker == "none":
        items.append(CheckItem("tracker", False, "no tracker configured ([tracker] kind = none)"))
        return items
    tr = PolledTracker(cfg.tracker, cfg.tracker_address)
    try:
        tr.open()
        seen, last, deadline = 0, 0, time.monotonic() + 2.0 + tracker_frames / cfg.tracker_rate
        while seen < tracker_frames and time.monotonic() < deadline:
            s = tr.newest()
            if s is not None and s.seq != last:
                last = s.seq
                seen += s.ok
            time.sleep(0.2 / cfg.tracker_rate)
        items.append(CheckItem("tracker", seen >= tracker_frames,
                               f"{cfg.tracker} at {cfg.tracker_address or 'auto'}: the tool seen in {seen} of "
                               f"{tracker_frames} frames"))
    except RigError as exc:
        items.append(CheckItem("tracker", False, str(exc)))
    finally:
        tr.close()
    return items


def clear_fault(cfg: RigConfig) -> str:
    """Send CLEAR_FAULT; the device's answer in words. Raises RigError if it refuses."""
    link = DeviceLink(cfg.port, cfg.baudrate)
    try:
        ans = link.request(proto.ClearFault, timeout=0.5)
    finally:
        link.close()
    if isinstance(ans, proto.State):
        return f"cleared; flags now {proto.describe_flags(ans.flags)}"
    if isinstance(ans, proto.NackMsg):
        why = proto.Nack(ans.reason).name if ans.reason in proto.Nack._value2member_map_ else str(ans.reason)
        raise RigError(f"the device refused to clear ({why}): vent the chambers below the hard limit first")
    raise RigError("no answer to CLEAR_FAULT")
