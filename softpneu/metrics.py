"""Step-response metrics of a run (per axis: theta, and gamma on the spatial plant), per run and per plan step.

:func:`step_metrics` scores a run's last setpoint segment; :func:`plan_step_metrics` scores every
step of an experiment plan (:mod:`softpneu.plan`): after a setpoint change its settling time,
overshoot and steady error, after a disturbance step the peak deviation and the recovery time.
:func:`align_offsets` gives the time offset per run that lines runs up on a chosen step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import InputError

if TYPE_CHECKING:
    from .plan import Plan

__all__ = ["step_metrics", "axis_metrics", "disturbance_metrics", "plan_step_metrics", "setpoint_changes",
           "align_offsets", "METRIC_NAMES", "STEP_METRIC_NAMES"]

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

    Parameters
    ----------
    t : ndarray
        Sample times (s).
    x : ndarray
        The response.
    ref : float
        Its setpoint.
    x0 : float, optional
        Where the step starts (default: ``x[0]``).
    band : float
        Settling band, a fraction of the step.

    Returns
    -------
    dict
        ``settling_time, rise_time, overshoot, steady_state_error, iae, vibration``.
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
        with np.errstate(over="ignore", invalid="ignore"):  # a run that blew up scores inf (or nan), not a warning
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

    Parameters
    ----------
    result : SimResult
        A run's samples: ``result[name]`` gives a channel (``t``, ``theta``, ``theta_ref``, ...).
    band : float
        Settling band as a fraction of the step (0.02: 2 %).

    Returns
    -------
    dict
        The metrics named above; empty for a run without samples.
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


#: Per-step metrics (prefixed by the axis, ``theta_`` or ``gamma_``): setpoint steps take
#: :func:`axis_metrics`' names, disturbance steps these, sine steps ``rms_error``.
STEP_METRIC_NAMES = ("peak_deviation", "recovery_time", "steady_state_error")


def disturbance_metrics(t: np.ndarray, x: np.ndarray, ref: np.ndarray, band: float = 0.02,
                        tol: float | None = None) -> dict[str, float]:
    """How a loop rides out a disturbance switched on at ``t[0]``: peak deviation and recovery time.

    Parameters
    ----------
    t, x, ref : ndarray
        Times from the disturbance step on, the axis and its setpoint at each time.
    band : float
        The deviation counts as recovered once it stays within ``band`` of its peak (as a settling
        time stays within ``band`` of the step).
    tol : float, optional
        An absolute recovery band (rad) instead, e.g. a sensor's noise floor.

    Returns
    -------
    dict
        ``peak_deviation`` (max ``|ref - x|``, rad), ``recovery_time`` (s from ``t[0]`` until the
        deviation stays within the band; 0 if it never leaves it, inf if it has not come back by the
        end) and ``steady_state_error`` (mean ``|ref - x|`` over the last tenth).
    """
    e = np.abs(np.asarray(ref, dtype=float) - np.asarray(x, dtype=float))
    if t.size == 0:
        return dict(peak_deviation=math.nan, recovery_time=math.nan, steady_state_error=math.nan)
    peak = float(np.max(e))
    within = band * peak if tol is None else float(tol)
    outside = np.nonzero(e > within)[0]
    if outside.size == 0:
        rec = 0.0
    elif outside[-1] == t.size - 1:
        rec = math.inf
    else:
        rec = float(t[outside[-1] + 1] - t[0])
    tail = max(1, t.size // 10)
    return dict(peak_deviation=peak, recovery_time=rec, steady_state_error=float(np.mean(e[-tail:])))


def plan_step_metrics(result: Any, plan: Plan, band: float = 0.02, tol: float | None = None,
                      times: Sequence[float | None] | None = None) -> list[dict[str, Any]]:
    """Metrics of every step of ``plan`` that the run reached.

    A step's window runs from its ``at`` to the next step (of any kind) with a later time, or to
    the end of the run, so a disturbance that follows a setpoint change does not count against
    the change's settling. Steps at the same time share a window.

    Parameters
    ----------
    result : SimResult or mapping of channels
        Indexable by channel name (``t``, ``theta``, ``theta_ref``, ``gamma``, ...); its ``plant``
        attribute (or ``"plant"`` key), if any, adds gamma on the spatial plant.
    plan : Plan
    band : float
        Settling and recovery band (fraction of the step, of the peak deviation).
    tol : float, optional
        Absolute recovery band for disturbance steps (see :func:`disturbance_metrics`).
    times : sequence of float or None, optional
        The run time at which each step began (``SimResult.meta["step_times"]``: a pause shifts
        the later steps; None for a step not reached); default the plan's ``at``.

    Returns
    -------
    list of dict
        One per reached step: ``step`` (index in the plan), ``at``, ``kind`` and, per axis the step
        moves or every axis for a disturbance, ``<axis>_<metric>``: a setpoint step
        :func:`axis_metrics` (settling time from ``at``, so including a ramp; overshoot in % of the
        step from the value at ``at``; steady-state error), a disturbance step
        :func:`disturbance_metrics`, a sine step ``rms_error`` while the sine runs.
    """
    t = np.asarray(result["t"], dtype=float)
    plant = getattr(result, "plant", None)
    if plant is None and isinstance(result, dict):
        plant = result.get("plant")
    axes = ("theta", "gamma") if plant == "spatial" else ("theta",)
    when = [s.at for s in plan.steps] if times is None else list(times)
    starts = [t.size if w is None else int(np.searchsorted(t, w - 1e-9)) for w in when]
    ends = [t.size] * len(plan.steps)  # the start of the next step with a later time (times do not decrease)
    for i in range(len(plan.steps) - 2, -1, -1):
        later = plan.steps[i + 1].at > plan.steps[i].at
        ends[i] = starts[i + 1] if later else ends[i + 1]
    out: list[dict[str, Any]] = []
    for i, s in enumerate(plan.steps):
        a, b = starts[i], ends[i]
        if a >= t.size:
            continue
        row: dict[str, Any] = dict(step=i, at=s.at, kind=s.kind)
        if when[i] != s.at:
            row["t"] = float(when[i])
        tw = t[a:b]
        for ax in axes:
            x = np.asarray(result[ax], dtype=float)[a:b]
            ref = np.asarray(result[f"{ax}_ref"], dtype=float)[a:b]
            if s.setpoint is not None:
                if ax not in s.setpoint:
                    continue
                m = axis_metrics(tw, x, float(s.setpoint[ax]), x0=float(x[0]), band=band)
            elif s.sine is not None:
                if ax != s.sine.axis:
                    continue
                u = int(np.searchsorted(tw, tw[0] + s.sine.until - s.at - 1e-9))
                m = dict(rms_error=float(np.sqrt(np.mean((ref[:u] - x[:u]) ** 2))) if u else math.nan)
            else:
                m = disturbance_metrics(tw, x, ref, band=band, tol=tol)
            row.update({f"{ax}_{k}": v for k, v in m.items()})
        out.append(row)
    return out


def setpoint_changes(t: np.ndarray, theta_ref: np.ndarray, gamma_ref: np.ndarray | None = None) -> list[float]:
    """Times of a run's setpoint steps: its start, then every tick where the setpoint changes.

    For runs without a plan (a constant setpoint, a schedule). A ramp or sine changes the
    setpoint every tick: align plan runs on the plan's step times instead.

    Parameters
    ----------
    t, theta_ref : ndarray
        The run's times and theta setpoints.
    gamma_ref : ndarray, optional
        Its gamma setpoints (spatial runs).

    Returns
    -------
    list of float
        ``t[0]``, then the time of each change.
    """
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        return []
    refs = np.asarray(theta_ref, dtype=float)[:, None]
    if gamma_ref is not None:
        refs = np.concatenate([refs, np.asarray(gamma_ref, dtype=float)[:, None]], axis=1)
    changes = np.nonzero(np.any(np.diff(refs, axis=0) != 0, axis=1))[0] + 1
    return [float(t[0])] + [float(v) for v in t[changes]]


def align_offsets(step_times: Sequence[Sequence[float]], step: int) -> list[float]:
    """The time offset per run that lines the runs up on their step ``step``.

    Parameters
    ----------
    step_times : sequence of sequences of float
        Per run, the times of its steps: a plan's ``[s.at for s in plan.steps]``, or
        :func:`setpoint_changes` for a run without a plan (step 0 is its start, 1 its first change).
    step : int
        The step to align on.

    Returns
    -------
    list of float
        Per run, the time of its step ``step``: plot ``t - offset`` to put every run's step at 0.

    Raises
    ------
    InputError
        ``field="step"`` when ``step`` is negative or a run has fewer steps.
    """
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0:
        raise InputError("step", f"must be a step index (0, 1, ...), got {step!r}")
    out = []
    for r, times in enumerate(step_times):
        if step >= len(times):
            raise InputError("step", f"run {r} has no step {step} (it has {len(times)})")
        out.append(float(times[step]))
    return out
