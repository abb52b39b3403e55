"""Suspenders: conditions on a run's channels that pause or abort it (bluesky's SuspendCeil/SuspendFloor).

A :class:`Suspender` watches one channel: ``above`` a ceiling, ``below`` a floor or ``outside``
a band ``[lo, hi]``, for at least ``for`` seconds (0: the first tick). Its action is

- ``abort``: the run ends as aborted at the tick that trips it;
- ``pause``: the run pauses (commands to zero, the plan's clock stops) and resumes by itself once
  the condition has been clear for ``resume_after`` seconds.

Besides the sample channels (``P1``, ``theta``, an estimate, ...) the loop feeds two input
channels of its own (:data:`INPUT_CHANNELS`): ``tracker_age_ms``, the time since the tracker last
gave a new pose ("no new tracker pose for N ms" is ``{"channel": "tracker_age_ms", "above": N}``),
and ``lateness_ms``, how late the loop's tick is behind its clock.

:class:`Watch` is the evaluator: pure (no I/O, no clock of its own), fed blocks of sample rows in
order, it returns every :class:`Trip` (and every ``clear`` of a pause) with the tick index, the
suspender, its channel and the value that tripped it, so the loop can act at that very tick.
Time is the rows' ``t`` channel, so skipped ticks on a hardware rig do not stretch ``for``.
This is the project's own orchestration layer, not part of the paper; the built-in safety (soft
limit, firmware watchdog, hard trip) stays underneath it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import PlanError

__all__ = ["Suspender", "Trip", "Watch", "parse_suspender", "known_channels", "INPUT_CHANNELS", "ACTIONS"]

#: Channels the loop computes itself and feeds next to the samples (milliseconds).
INPUT_CHANNELS = ("tracker_age_ms", "lateness_ms")
ACTIONS = ("pause", "abort")
#: Seconds a pause suspender's condition must be clear before the run resumes, when not given.
RESUME_AFTER = 1.0
_FIELDS = ("channel", "above", "below", "outside", "for", "action", "resume_after")
_EPS = 1e-9


def known_channels() -> tuple[str, ...]:
    """Every channel a suspender may name: samples, in-memory extras, every controller's estimates, inputs."""
    from .channels import BASE_CHANNELS, EXTRA_CHANNELS
    from .controllers import CONTROLLERS

    names = list(BASE_CHANNELS[1:]) + list(EXTRA_CHANNELS)
    for spec in CONTROLLERS.values():
        names += [e for e in spec.estimates if e not in names]
    return tuple(names) + INPUT_CHANNELS


@dataclass(frozen=True)
class Suspender:
    """One condition and its action. ``hold`` is the JSON ``for`` (seconds)."""

    channel: str
    above: float | None = None
    below: float | None = None
    outside: tuple[float, float] | None = None
    hold: float = 0.0
    action: str = "abort"
    resume_after: float = RESUME_AFTER

    def condition(self, values: np.ndarray) -> np.ndarray:
        """Where the condition holds (a NaN value never trips)."""
        v = np.asarray(values, dtype=float)
        with np.errstate(invalid="ignore"):
            if self.above is not None:
                return v > self.above
            if self.below is not None:
                return v < self.below
            assert self.outside is not None
            return (v < self.outside[0]) | (v > self.outside[1])

    def describe(self) -> str:
        if self.above is not None:
            cond = f"{self.channel} above {self.above:g}"
        elif self.below is not None:
            cond = f"{self.channel} below {self.below:g}"
        else:
            assert self.outside is not None
            cond = f"{self.channel} outside [{self.outside[0]:g}, {self.outside[1]:g}]"
        return cond + (f" for {self.hold:g} s" if self.hold else "") + f": {self.action}"

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = dict(channel=self.channel)
        if self.above is not None:
            d["above"] = self.above
        if self.below is not None:
            d["below"] = self.below
        if self.outside is not None:
            d["outside"] = list(self.outside)
        if self.hold:
            d["for"] = self.hold
        d["action"] = self.action
        if self.action == "pause":
            d["resume_after"] = self.resume_after
        return d


def _bound(v: Any, loc: tuple) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise PlanError(loc, f"must be a number, got {v!r}")
    if not math.isfinite(v):
        raise PlanError(loc, f"must be finite, got {v!r}")
    return float(v)


def parse_suspender(data: Any, loc: tuple = ("plan", "suspenders", 0),
                    channels: Sequence[str] | None = None) -> Suspender:
    """A :class:`Suspender` from its JSON form; :class:`PlanError` with ``loc`` for any bad field.

    Parameters
    ----------
    data : mapping
        ``{"channel", one of "above" | "below" | "outside": [lo, hi], "for", "action", "resume_after"}``.
    loc : tuple
        Where the suspender is in the plan (the errors' ``loc`` prefix).
    channels : sequence of str, optional
        The channels it may name (default :func:`known_channels`).

    Returns
    -------
    Suspender
    """
    if not isinstance(data, Mapping):
        raise PlanError(loc, f"must be an object like {{\"channel\": \"P1\", \"above\": 8, \"action\": \"abort\"}}, "
                        f"got {data!r}")
    for key in data:
        if key not in _FIELDS:
            raise PlanError((*loc, str(key)), f"unknown field (known: {', '.join(_FIELDS)})")
    known = tuple(channels) if channels is not None else known_channels()
    channel = data.get("channel")
    if not isinstance(channel, str) or channel not in known:
        raise PlanError((*loc, "channel"), f"unknown channel {channel!r} (known: {', '.join(known)})")
    given = [k for k in ("above", "below", "outside") if k in data]
    if len(given) != 1:
        raise PlanError(loc, "give exactly one of above, below or outside (a band [lo, hi])"
                        + (f", got {', '.join(given)}" if given else ""))
    above = _bound(data["above"], (*loc, "above")) if "above" in data else None
    below = _bound(data["below"], (*loc, "below")) if "below" in data else None
    outside = None
    if "outside" in data:
        band = data["outside"]
        if not isinstance(band, (list, tuple)) or len(band) != 2:
            raise PlanError((*loc, "outside"), f"must be a band [lo, hi], got {band!r}")
        lo, hi = _bound(band[0], (*loc, "outside", 0)), _bound(band[1], (*loc, "outside", 1))
        if not lo < hi:
            raise PlanError((*loc, "outside"), f"the band's lo must be below its hi, got [{lo:g}, {hi:g}]")
        outside = (lo, hi)
    hold = _bound(data.get("for", 0.0), (*loc, "for"))
    if hold < 0:
        raise PlanError((*loc, "for"), f"must not be negative, got {hold:g}")
    action = data.get("action", "abort")
    if action not in ACTIONS:
        raise PlanError((*loc, "action"), f"must be one of {', '.join(ACTIONS)}, got {action!r}")
    resume_after = RESUME_AFTER
    if "resume_after" in data:
        if action != "pause":
            raise PlanError((*loc, "resume_after"), "only a pause resumes; an abort ends the run")
        resume_after = _bound(data["resume_after"], (*loc, "resume_after"))
        if resume_after < 0:
            raise PlanError((*loc, "resume_after"), f"must not be negative, got {resume_after:g}")
    return Suspender(channel=channel, above=above, below=below, outside=outside, hold=hold, action=action,
                     resume_after=resume_after)


@dataclass(frozen=True)
class Trip:
    """A suspender tripping (``kind="trip"``) or a pause's condition cleared (``kind="clear"``)."""

    kind: str
    tick: int  # index of the row (from 0, counting every row fed) where it happened
    t: float
    suspender: int  # index in the plan's suspenders
    channel: str
    value: float  # the channel's value at that tick
    action: str

    def as_event(self, suspender: Suspender | None = None) -> dict[str, Any]:
        """The data of the run event the loop stores (kind ``suspender``)."""
        d: dict[str, Any] = dict(kind=self.kind, suspender=self.suspender, channel=self.channel,
                                 value=self.value, action=self.action, tick=self.tick)
        if suspender is not None:
            d["condition"] = suspender.describe()
        return d


def _first_held(hit: np.ndarray, t: np.ndarray, start: int, since: float | None,
                hold: float) -> tuple[int, float | None]:
    """First index ``>= start`` where ``hit`` has held for ``hold`` seconds (``since``: the run's start
    time carried in from earlier rows, if it was already running). Returns ``(index or -1, since at end)``."""
    seg = hit[start:]
    if seg.size == 0:
        return -1, since
    if not seg.any():  # the usual case: nothing to look at
        return -1, None
    idx = np.arange(seg.size)
    last_miss = np.maximum.accumulate(np.where(seg, -1, idx))
    first = np.minimum(last_miss + 1, seg.size - 1)
    began = t[start + first]
    if since is not None:
        began = np.where(last_miss < 0, since, began)
    else:
        began = np.where(last_miss < 0, t[start], began)
    held = seg & (t[start:] - began >= hold - _EPS)
    if held.any():
        return start + int(np.argmax(held)), None
    return -1, (float(began[-1]) if seg[-1] else None)


class Watch:
    """Evaluates suspenders over the rows of one run, block by block.

    Parameters
    ----------
    suspenders : sequence of Suspender
        The plan's suspenders (their index is their name in the trips).
    channels : sequence of str
        The names of the rows' columns; must hold ``t`` and every suspender's channel.
    """

    def __init__(self, suspenders: Sequence[Suspender], channels: Sequence[str]) -> None:
        self.suspenders = tuple(suspenders)
        self.channels = tuple(channels)
        if "t" not in self.channels:
            raise PlanError(("plan", "suspenders"), "the rows need the time channel t")
        self._col = []
        for i, s in enumerate(self.suspenders):
            if s.channel not in self.channels:
                raise PlanError(("plan", "suspenders", i, "channel"),
                                f"this run has no channel {s.channel!r} (it has {', '.join(self.channels)})")
            self._col.append(self.channels.index(s.channel))
        self._t = self.channels.index("t")
        self.ticks = 0
        self.aborted: Trip | None = None
        self._since: list[float | None] = [None] * len(self.suspenders)
        self._holding = [False] * len(self.suspenders)

    def snapshot(self) -> tuple:
        """The evaluator's state, for :meth:`restore` (a loop that re-runs a block up to a trip)."""
        return self.ticks, self.aborted, list(self._since), list(self._holding)

    def restore(self, state: tuple) -> None:
        self.ticks, self.aborted = state[0], state[1]
        self._since, self._holding = list(state[2]), list(state[3])

    @property
    def paused(self) -> bool:
        """Whether a pause suspender holds the run (tripped and not yet clear for its ``resume_after``)."""
        return any(self._holding)

    def holding(self) -> list[int]:
        """Indices of the pause suspenders holding the run now."""
        return [i for i, h in enumerate(self._holding) if h]

    def feed(self, rows: np.ndarray) -> list[Trip]:
        """Evaluate the next rows; the trips and clears in them.

        Parameters
        ----------
        rows : ndarray (n, len(channels))
            One row per tick, in order, columns in ``channels`` order.

        Returns
        -------
        list of Trip
            In tick order (``tick`` counts every row fed so far). Rows after an ``abort`` trip are
            ignored, and so is every later call: the run is over.
        """
        rows = np.asarray(rows, dtype=float)
        if rows.ndim != 2 or rows.shape[1] != len(self.channels):
            raise ValueError(f"rows must be (n, {len(self.channels)}) for channels {self.channels}, "
                             f"got shape {rows.shape}")
        base = self.ticks
        self.ticks += rows.shape[0]
        if self.aborted is not None or rows.shape[0] == 0:
            return []
        t = rows[:, self._t]
        events: list[Trip] = []
        for i, s in enumerate(self.suspenders):
            hit = s.condition(rows[:, self._col[i]])
            pos = 0
            while pos < hit.size:
                if not self._holding[i]:
                    j, self._since[i] = _first_held(hit, t, pos, self._since[i], s.hold)
                    kind = "trip"
                else:
                    j, self._since[i] = _first_held(~hit, t, pos, self._since[i], s.resume_after)
                    kind = "clear"
                if j < 0:
                    break
                events.append(Trip(kind, base + j, float(t[j]), i, s.channel, float(rows[j, self._col[i]]), s.action))
                if s.action == "abort":
                    break
                self._holding[i] = kind == "trip"
                pos = j + 1
        events.sort(key=lambda e: (e.tick, e.suspender))
        for k, e in enumerate(events):
            if e.kind == "trip" and e.action == "abort":
                self.aborted = e
                return events[: k + 1]
        return events
