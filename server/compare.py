"""Several stored runs on a common time base (``GET /api/compare``, ``softpneu runs compare``)."""

from __future__ import annotations

import io
import math
import re
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from .errors import FieldError, NotFound
from .store import Store, float_list, jsonsafe

__all__ = ["build_comparison", "comparison_json", "json_bytes", "differing", "metrics_side_by_side", "samples_csv",
           "settings_of", "MAX_COMPARE", "MAX_ID"]

MAX_ID = 2**62
MAX_COMPARE = 20


def settings_of(run: dict[str, Any]) -> dict[str, Any]:
    """The settings of a run as flat ``name -> value``: ``controller``, ``setpoint.theta``,
    ``gains.kp``, ``params.D0``, ``sensors.seed``, ..."""
    flat: dict[str, Any] = {}
    for k in ("rig", "plant", "controller", "preset", "scenario", "rate", "duration", "realtime"):
        flat[k] = run.get(k)
    for k, v in (run.get("setpoint") or {}).items():
        flat[f"setpoint.{k}"] = v
    for part in ("gains", "parameters", "sensors"):
        for k, v in (run.get(part) or {}).items():
            flat[f"{'params' if part == 'parameters' else part}.{k}"] = v
    return flat


def differing(runs: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The settings whose values are not all equal: ``{"gains.kp": {"<id>": value, ...}}``."""
    flats = [settings_of(r) for r in runs]
    keys = list(dict.fromkeys(k for f in flats for k in f))
    return {k: {str(r["id"]): f.get(k) for r, f in zip(runs, flats, strict=True)} for k in keys
            if len({repr(jsonsafe(f.get(k))) for f in flats}) > 1}


def metrics_side_by_side(runs: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """``{"theta_iae": {"<id>": value, ...}, ...}`` over every metric any of the runs has."""
    names = list(dict.fromkeys(k for r in runs for k in (r.get("metrics") or {})))
    return {k: {str(r["id"]): (r.get("metrics") or {}).get(k) for r in runs} for k in names}


def samples_csv(data: np.ndarray, channels: Sequence[str]) -> str:
    """A header row of channel names, then one row per sample (``%.9g``, like ``softpneu simulate --out``)."""
    buf = io.StringIO()
    buf.write(",".join(channels) + "\n")
    if data.size:
        np.savetxt(buf, data, delimiter=",", fmt="%.9g")
    return buf.getvalue()



def step_times(store: Store, run: dict[str, Any]) -> list[float]:
    """The run times of a run's steps: its plan's (``step`` events), or for a run without a plan its
    start (step 0) and each setpoint change (steps 1, 2, ...)."""
    events = store.events(run["id"])
    planned = [e for e in events if e["kind"] == "step" and e["t"] is not None]
    if planned:
        out: dict[int, float] = {}
        for e in planned:
            out.setdefault(int(e["data"]["step"]), float(e["t"]))
        return [out[k] for k in sorted(out)]
    return [0.0] + [float(e["t"]) for e in events if e["kind"] == "setpoint" and e["t"] is not None]


def build_comparison(store: Store, runs: str, channels: str | None, align: str, dt: float | None,
                     step: int = 1, arrays: bool = False) -> dict[str, Any]:
    """Runs on a common time base, metrics side by side and the settings that differ (GET /api/compare).

    Each run's series are read decimated in SQL: every ``floor(dt * rate)``-th sample, phased so
    that the sample at the run's offset (its first setpoint change for ``align=setpoint``, its step
    ``step`` for ``align=step``: :func:`step_times`) is one of
    them, then linearly interpolated onto the common base. The answer is JSON-ready (series are
    lists with ``None`` for NaN) and built without any per-value Python work but the lists;
    ``arrays=True``: ``t`` and the series as float64 numpy arrays instead (NaN where a list has
    ``None``), for a serializer that writes arrays itself (:func:`json_bytes`).
    """
    plan = _plan(store, runs, channels, align, dt, step)
    out = dict(plan.header)
    out["t"] = plan.tb if arrays else float_list(plan.tb)
    out["series"] = {str(r["id"]): {c: v if arrays else float_list(v) for c, v in plan.series(i).items()}
                     for i, r in enumerate(plan.recs)}
    return out


def comparison_json(store: Store, runs: str, channels: str | None, align: str, dt: float | None,
                    step: int = 1) -> Iterator[bytes]:
    """:func:`build_comparison` as JSON in pieces, the same bytes as ``json_bytes(build_comparison(...,
    arrays=True))``: the header and ``t``, then one run's series at a time, each read, interpolated and
    written as it is sent. Everything that can be refused is checked before this returns (a
    :class:`FieldError` or :class:`NotFound` here, never in the middle of an answer), so the server sends
    a run's series while it reads the next one's, and the client takes them as they come: 10 runs at full
    rate are 15 MB of JSON (bench/bench_store.py, section 4)."""
    plan = _plan(store, runs, channels, align, dt, step)
    return _pieces(plan)


def _pieces(plan: _Plan) -> Iterator[bytes]:
    head = json_bytes(plan.header)
    yield head[:-1] + b',"t":' + json_bytes(plan.tb) + b',"series":{'
    for i, r in enumerate(plan.recs):
        yield (b"," if i else b"") + json_bytes(str(r["id"])) + b":" + json_bytes(plan.series(i))
    yield b"}}"


class _Plan:
    """A checked comparison: the runs, their offsets and rates, the common base and the answer's header."""

    def __init__(self, store: Store, recs: list[dict[str, Any]], want: list[str], offsets: list[float],
                 rates: list[float], tb: np.ndarray, header: dict[str, Any]) -> None:
        self.store, self.recs, self.want, self.offsets, self.rates = store, recs, want, offsets, rates
        self.tb, self.header = tb, header

    def series(self, i: int) -> dict[str, np.ndarray]:
        """Run ``i``'s channels on the common base (NaN outside the run)."""
        r, off, rate, tb = self.recs[i], self.offsets[i], self.rates[i], self.tb
        npts = tb.size
        base = float(self.header["dt"])
        every = max(1, int(base * rate + 1e-9))
        phase = int(round(off * rate)) % every
        data = self.store.samples(r["id"], ["t", *self.want], every, start=phase)
        s: dict[str, np.ndarray] = {}
        t = data[:, 0] - off
        # outside the run: null; within half a control period of its ends (the rig's clock sums dt, so a
        # sample's t drifts by ~1e-13 s from k/rate): the end value
        outside = np.ones(npts, dtype=bool)
        if t.size:
            outside = (tb < t[0] - 0.5 / rate) | (tb > t[-1] + 0.5 / rate)
        # the base is the samples' own times (dt a multiple of the control period, the offset a sample's time):
        # the samples as they are; within 1e-6 of a period, as k / rate and k * dt differ in the last bits (what
        # np.interp would add there is below 1e-6 of a sample's step)
        same = 0 < t.size <= npts and bool(np.all(np.abs(t - tb[:t.size]) <= 1e-6 / rate))
        for j, c in enumerate(self.want):
            y = data[:, j + 1]
            if same and np.isfinite(y).all():
                vals = np.full(npts, np.nan)
                vals[:t.size] = y
                s[c] = vals
                continue
            ok = np.isfinite(y) & np.isfinite(t)
            vals = np.interp(tb, t[ok], y[ok]) if ok.any() else np.full(npts, np.nan)
            vals[outside] = np.nan
            s[c] = vals
        return s


def _plan(store: Store, runs: str, channels: str | None, align: str, dt: float | None, step: int) -> _Plan:
    ids: list[int] = []
    for part in runs.split(","):
        part = part.strip()
        if not part:
            continue
        if not re.fullmatch(r"[0-9]{1,20}", part) or not 1 <= int(part) <= MAX_ID:
            raise FieldError(("query", "runs"), f"{part!r} is not a run id")
        ids.append(int(part))
    ids = list(dict.fromkeys(ids))
    if not ids:
        raise FieldError(("query", "runs"), "give at least one run id")
    if len(ids) > MAX_COMPARE:
        raise FieldError(("query", "runs"), f"at most {MAX_COMPARE} runs, got {len(ids)}")
    recs = []
    for rid in ids:
        run = store.get_run(rid)
        if run is None:
            raise NotFound(("query", "runs"), f"no run {rid}")
        recs.append(run)
    if channels:
        want = list(dict.fromkeys(c.strip() for c in channels.split(",") if c.strip() and c.strip() != "t"))
    else:
        want = ["theta", "theta_ref"]
        if any(r.get("plant") == "spatial" for r in recs):
            want += ["gamma", "gamma_ref"]
    for r in recs:
        missing = [c for c in want if c not in (r.get("channels") or [])]
        if missing:
            raise FieldError(("query", "channels"), f"run {r['id']} has no channel {missing[0]!r}")
    offsets = []
    for r in recs:
        t0 = 0.0
        if align == "setpoint":
            evs = [e for e in store.events(r["id"]) if e["kind"] == "setpoint" and e["t"] is not None]
            if not evs:
                raise FieldError(("query", "align"), f"run {r['id']} has no setpoint change")
            t0 = float(evs[0]["t"])
        elif align == "step":
            times = step_times(store, r)
            if step >= len(times):
                raise FieldError(("query", "step"), f"run {r['id']} has {len(times)} steps (0..{len(times) - 1}), "
                                                    f"not step {step}")
            t0 = times[step]
        offsets.append(t0)
    rates = [float(r.get("rate") or 1000.0) for r in recs]
    spans = [max(0.0, float(r.get("duration") or 0.0) - o) for r, o in zip(recs, offsets, strict=True)]
    span = max(spans) if spans else 0.0
    base = dt if dt is not None else max(max(1.0 / x for x in rates), span / 2000.0 if span > 0 else 0.01)
    steps = span / base  # a float first: dt = 5e-324 makes it inf, which int() refuses (it was a 500)
    if not steps < 200_000:
        shown = f"{steps + 1:.0f}" if math.isfinite(steps) else "too many"
        raise FieldError(("query", "dt"), f"{shown} points on the common base; use a larger dt")
    npts = int(math.floor(steps + 1e-9)) + 1
    tb = np.arange(npts) * base
    summary = [dict(id=r["id"], controller=r.get("controller"), plant=r.get("plant"), gains=r.get("gains"),
                    setpoint=r.get("setpoint"), status=r.get("status"), error=r.get("error"),
                    tags=r.get("tags"), rate=r.get("rate"), duration=r.get("duration"),
                    metrics=r.get("metrics"), t0=o) for r, o in zip(recs, offsets, strict=True)]
    header = jsonsafe(dict(runs=summary, align=align, dt=base, channels=want, metrics=metrics_side_by_side(recs),
                           differ=differing(recs)))
    return _Plan(store, recs, want, offsets, rates, tb, header)


def json_bytes(obj: Any) -> bytes:
    """JSON of data that may hold float64 numpy arrays (NaN and +-inf as null), written by orjson: a
    comparison of 10 runs at full rate is a million numbers, which the json module takes 25x longer on."""
    import orjson

    return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY)
