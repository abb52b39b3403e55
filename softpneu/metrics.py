"""Step-response metrics of a run (per axis: theta, and gamma on the spatial plant)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["step_metrics", "axis_metrics", "METRIC_NAMES"]

METRIC_NAMES = ("settling_time", "rise_time", "overshoot", "steady_state_error", "iae",
                "vibration", "u_peak", "u_variation", "P_peak")


def _moving_average(x: np.ndarray, w: int) -> np.ndarray:
    if w <= 1 or x.size < w:
        return np.full_like(x, x.mean() if x.size else 0.0)
    c = np.cumsum(np.concatenate([[0.0], x]))
    ma = (c[w:] - c[:-w]) / w
    pad_l = (x.size - ma.size) // 2
    return np.concatenate([np.full(pad_l, ma[0]), ma, np.full(x.size - ma.size - pad_l, ma[-1])])


def axis_metrics(t: np.ndarray, x: np.ndarray, ref: float, x0: float | None = None,
                 band: float = 0.02) -> dict[str, float]:
    """Settling (``band`` of the step), 10-90 % rise, overshoot, steady-state error, IAE, vibration.

    ``vibration`` is the oscillation left after the transient: the RMS over the second
    half of the run of the rate ``x'`` minus its 0.5 s moving average (rad/s). A smooth
    exponential approach scores near zero; a limit cycle scores its rate amplitude.
    """
    if x0 is None:
        x0 = float(x[0])
    step = ref - x0
    e = ref - x
    out: dict[str, float] = {}
    if t.size < 2 or step == 0.0:
        return dict(settling_time=math.nan, rise_time=math.nan, overshoot=math.nan,
                    steady_state_error=float(np.mean(np.abs(e))) if e.size else math.nan,
                    iae=math.nan, vibration=math.nan)
    dt = float(t[1] - t[0])
    tol = band * abs(step)
    outside = np.nonzero(np.abs(e) > tol)[0]
    if outside.size == 0:
        out["settling_time"] = 0.0
    elif outside[-1] == t.size - 1:
        out["settling_time"] = math.inf
    else:
        out["settling_time"] = float(t[outside[-1] + 1] - t[0])
    frac = (x - x0) / step
    i10 = np.argmax(frac >= 0.1) if np.any(frac >= 0.1) else None
    i90 = np.argmax(frac >= 0.9) if np.any(frac >= 0.9) else None
    out["rise_time"] = float(t[i90] - t[i10]) if i10 is not None and i90 is not None else math.inf
    out["overshoot"] = float(max(0.0, np.max(frac) - 1.0) * 100.0)
    tail = max(1, t.size // 10)
    out["steady_state_error"] = float(np.mean(np.abs(e[-tail:])))
    out["iae"] = float(np.sum(np.abs(e)) * dt)
    half = x[t.size // 2:]
    if half.size > 3:
        rate = np.diff(half) / dt
        w = max(1, int(round(0.5 / dt)))
        out["vibration"] = float(np.sqrt(np.mean((rate - _moving_average(rate, w)) ** 2)))
    else:
        out["vibration"] = math.nan
    return out


def step_metrics(result: Any, band: float = 0.02) -> dict[str, float]:
    """Metrics of a :class:`~softpneu.simulate.SimResult` (or anything indexable the same way).

    ``band`` is the settling band as a fraction of the step (0.05 for the experiments of
    Section 5.2, whose tracker cannot resolve 2 %; :mod:`softpneu.scenarios`).

    Computed over the last setpoint segment (from the last setpoint change to the end).
    Keys: ``theta_<metric>`` (and ``gamma_<metric>`` on the spatial plant), ``u_peak``,
    ``u_variation`` (total variation of the commands), ``P_peak`` (absolute, bar).
    """
    t = result["t"]
    out: dict[str, float] = {}
    if t.size == 0:
        return out
    refs = np.stack([result["theta_ref"], result["gamma_ref"]], axis=1)
    changes = np.nonzero(np.any(np.diff(refs, axis=0) != 0, axis=1))[0]
    s = int(changes[-1] + 1) if changes.size else 0
    axes = ["theta"] + (["gamma"] if getattr(result, "plant", "planar") == "spatial" else [])
    for ax in axes:
        m = axis_metrics(t[s:], result[ax][s:], float(result[f"{ax}_ref"][-1]), band=band)
        out.update({f"{ax}_{k}": v for k, v in m.items()})
    u = np.stack([result["u1"], result["u2"]], axis=1)[s:]
    out["u_peak"] = float(np.max(np.abs(u)))
    out["u_variation"] = float(np.sum(np.abs(np.diff(u, axis=0))))
    out["P_peak"] = float(max(np.max(result["P1"][s:]), np.max(result["P2"][s:])))
    return out
