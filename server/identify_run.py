"""Identification of a stored run: load its samples and settings, fit (softpneu.identify), compare.

:func:`identify_stored_run` reads a run of ``experiments.db`` (any rig: the measured ``theta``,
``gamma``, ``P1``, ``P2`` and the commands ``u1``, ``u2`` it recorded), fits the chosen parameters
by open-loop replay of its commands and re-simulates the run's closed loop (same controller, gains
and setpoint schedule) with the run's parameters and with the fitted ones, for a side-by-side
comparison of the metrics and of theta against the measurement.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from softpneu.identify import IdentifyError, fit, noise_level, tracker_hold

from .errors import Conflict, NotFound
from .presets import params_from_json
from .store import Store

__all__ = ["identify_stored_run", "load_run", "resimulate", "store_identify_result", "MAX_FIT_SAMPLES"]

#: Residual samples per channel a fit uses by default (``every`` is chosen to give about this many).
MAX_FIT_SAMPLES = 2000


def load_run(db_path: str, run_id: int) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """A run's row and its samples by channel (404 / 409 as :class:`FieldError`)."""
    store = Store.open_direct(db_path)
    run = store.get_run(run_id)
    if run is None:
        raise NotFound(("path", "id"), f"no run {run_id}")
    if run["status"] == "running":
        raise Conflict(("path", "id"), f"run {run_id} is still running")
    chans = [c for c in ("t", "theta", "gamma", "P1", "P2", "u1", "u2", "theta_ref", "gamma_ref", "t_device")
             if c in (run.get("channels") or [])]
    if "u1" not in chans or "theta" not in chans:
        raise Conflict(("path", "id"), f"run {run_id} has no recorded commands u1, u2 and theta")
    data = store.samples(run_id, chans)
    return run, {c: data[:, i] for i, c in enumerate(chans)}


def _schedule(t: np.ndarray, th: np.ndarray, ga: np.ndarray) -> list[tuple[float, float, float]]:
    sched = [(0.0, float(th[0]), float(ga[0]))]
    change = np.flatnonzero((np.diff(th) != 0) | (np.diff(ga) != 0)) + 1
    for k in change:
        sched.append((float(t[k] - t[0]), float(th[k]), float(ga[k])))
    return sched


def resimulate(run: Mapping[str, Any], series: Mapping[str, np.ndarray], params: Any) -> Any:
    """The run's closed loop (controller, gains, setpoint schedule, duration) on ``params``."""
    from softpneu.controllers import Controller
    from softpneu.simulate import simulate

    ctrl = Controller(run["controller"], run["plant"], run.get("gains") or {})
    n = series["theta"].size
    rate = float(run.get("rate") or 1000.0)
    sched = _schedule(series["t"], series["theta_ref"], series.get("gamma_ref", np.zeros(n)))
    return simulate(params, ctrl, None, n / rate, plant=run["plant"], rate=rate, schedule=sched, check=False)


def identify_stored_run(db_path: str, run_id: int, names: Sequence[str], *, channels: str | Sequence[str] | None = None,
                        every: int | None = None, max_seconds: float | None = None,
                        initial: Mapping[str, float] | None = None, compare: bool = True) -> dict[str, Any]:
    """Fit ``names`` to stored run ``run_id``; a JSON-ready report plus ``params_fitted`` (a Params or None)."""
    run, s = load_run(db_path, run_id)
    params = params_from_json(run.get("parameters") or {})
    rate = float(run.get("rate") or 1000.0)
    n = s["theta"].size
    if max_seconds is not None:
        if not (math.isfinite(max_seconds) and max_seconds > 0):
            raise IdentifyError("max_seconds", f"must be a positive number of seconds, got {max_seconds}")
        n = min(n, int(round(max_seconds * rate)))
    # the replay starts from rest at t = 0: the run must too (every stored run does, from its first tick)
    u = np.stack([s["u1"][:n], s.get("u2", np.zeros(n))[:n]], axis=1)
    if isinstance(channels, str):
        channels = [c.strip() for c in channels.split(",") if c.strip()]
    want = list(channels) if channels else ["theta", "gamma", "P1", "P2"]
    for c in want:
        if c not in ("theta", "gamma", "P1", "P2"):
            raise IdentifyError("channels", f"{c!r} is not a measured channel (theta, gamma, P1, P2)")
        if c not in s:
            raise IdentifyError("channels", f"run {run_id} has no channel {c!r}")
    # a serial rig's sample k holds the pressures of the STATE that answered command k - 1 (SerialRig.read):
    # the replay's pressure before command k is the rig's sample k + 1
    device = run.get("rig") in ("serial", "emulator")
    lag = 1 if device else 0
    n -= lag
    u = u[:n]
    measured = {c: s[c][lag:n + lag] if c.startswith("P") else s[c][:n] for c in want}
    if every is None:
        every = max(1, n // MAX_FIT_SAMPLES)
    from softpneu.controllers import controller_spec

    # an openloop run recorded servo positions (the actuator's unit), not flows
    native = controller_spec(run["controller"], run["plant"]).command == "native"
    kw = _hardware_path(run, s, measured, n, rate)
    res = fit(params, run["plant"], rate, u, measured, names, every=every, initial=initial, native=native, **kw)
    report = res.as_dict()
    report.update(run=run_id, controller=run["controller"], plant=run["plant"], every=every, seconds=n / rate,
                  method="open-loop replay of the recorded commands", params_fitted=res.params,
                  replay=dict(device_step=kw.get("device_step"),
                              tick_times=None if kw.get("t") is None else ("device" if "t_device" in s else "host"),
                              tracker_hold=kw.get("hold") is not None, tare_std=kw.get("offset_std")))
    if compare and res.params is not None:
        report["comparison"] = _compare(run, {k: v[:n] for k, v in s.items()}, params, res.params)
    return report


#: The largest plant step of a device's replay (s): the emulator integrates its plant in 1 ms steps.
DEVICE_STEP_S = 1e-3


def _hardware_path(run: Mapping[str, Any], s: Mapping[str, np.ndarray], measured: dict[str, np.ndarray],
                   n: int, rate: float) -> dict[str, Any]:
    """What the replay must do as the run's rig did (docs/experiments.md, "the emulator's bias").

    - A device (emulator, serial rig): its servo moves and its plant integrates within the tick, in
      1 ms steps (the replay held the servo for the 50 Hz tick and took one step: -0.6 %); the commands
      are held for the recorded tick periods (the device's ``t_device`` where the run has it, else the
      host's ``t``; not ``k / rate``); each pressure carries the
      constant error of the tare measured at open (its noise over the square root of the readings).
    - The sim rig with a tracker rate: theta and gamma are held between the tracker's samples.
    """
    kw: dict[str, Any] = {}
    if run.get("rig") in ("serial", "emulator"):
        kw["device_step"] = DEVICE_STEP_S
        tdev = s.get("t_device")
        if tdev is not None and n > 0 and np.all(np.isfinite(tdev[:n])):
            # the device's clock (a step test records it): when it applied each command
            t = np.asarray(tdev[:n], float).copy()
            t += np.cumsum(np.r_[0.0, np.diff(t) < -1000.0]) * (2 ** 32 * 1e-6)  # t_us is mod 2^32
            # a device time that repeats at row k: the answer to command k was lost (row k kept the state
            # of k - 1); the device handled command k late, with command k + 1 (a stall): it was applied at
            # the next time recorded, and held for no time
            stale = np.r_[False, np.diff(t) <= 0]
            for k in range(t.size - 1, 0, -1):
                if stale[k]:
                    t[k] = t[k + 1] if k + 1 < t.size else t[k - 1] + 1.0 / rate
            kw["t"] = t - t[0]
            # and the next sample holds the pressure of the answer before it (stale): left out
            for c, v in measured.items():
                if c.startswith("P") and stale.any():
                    v = np.array(v, dtype=float)
                    v[stale[:v.size]] = np.nan
                    measured[c] = v
        elif "t" in s and n > 0 and np.all(np.isfinite(s["t"][:n])):  # the host's clock at each read
            kw["t"] = np.asarray(s["t"][:n], float) - float(s["t"][0])
        from softpneu.hardware.rigconfig import RigConfig

        info = run.get("rig_info") or {}
        tare_n = info.get("tare_samples", RigConfig().tare_samples) if isinstance(info, Mapping) else 20
        if isinstance(tare_n, (int, float)) and tare_n > 0:
            kw["offset_std"] = {c: noise_level(v) / math.sqrt(tare_n) for c, v in measured.items()
                                if c.startswith("P")}
    sensors = run.get("sensors") or {}
    tr = sensors.get("tracker_rate") if isinstance(sensors, Mapping) else None
    if run.get("rig") == "sim" and isinstance(tr, (int, float)) and tr > 0:
        kw["hold"] = tracker_hold(n, rate, float(tr))
    return kw


#: The keys of an identification report kept in the run's ``identify`` event.
STORED_KEYS = ("status", "message", "estimates", "interval_level", "interval_method", "coverage", "residual_rms",
               "initial_rms", "channel_rms", "channels", "every", "seconds", "samples", "replay")


def store_identify_result(store: Store, run_id: int, report: Mapping[str, Any]) -> dict[str, Any]:
    """Keep an identification of run ``run_id`` with the run: an ``identify`` event holding each estimate
    with its 95 % interval, the interval's method and the coverage check (``GET /api/runs/{id}`` lists it)."""
    from .store import jsonsafe

    data = jsonsafe({k: report[k] for k in STORED_KEYS if k in report})
    store.add_event(run_id, None, "identify", data, wait=True)
    return data


def _compare(run: Mapping[str, Any], s: Mapping[str, np.ndarray], original: Any, fitted: Any) -> dict[str, Any]:
    from softpneu.metrics import step_metrics

    measured = step_metrics(_Series(s, run["plant"]))
    a = resimulate(run, s, original)
    b = resimulate(run, s, fitted)
    ma, mb = a.metrics(), b.metrics()
    keys = [k for k in measured if k in ma]
    th = s["theta"]

    def rms(r: Any) -> float:
        k = min(th.size, r["theta"].size)
        return float(np.sqrt(np.nanmean((r["theta"][:k] - th[:k]) ** 2)))

    return dict(metrics={k: dict(measured=measured[k], run_params=ma[k], fitted=mb[k]) for k in keys},
                theta_rms=dict(run_params=rms(a), fitted=rms(b)))


class _Series:
    """Stored samples indexable like a SimResult, for :func:`softpneu.metrics.step_metrics`."""

    def __init__(self, s: Mapping[str, np.ndarray], plant: str) -> None:
        self.s = s
        self.plant = plant

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self.s and name in ("gamma", "gamma_ref", "P2", "u2"):
            return np.zeros_like(self.s["t"])
        return self.s[name]
