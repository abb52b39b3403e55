"""Suspenders: conditions on channels that pause or abort a run, evaluated block by block at the tick."""

from __future__ import annotations

import math

import numpy as np
import pytest

from softpneu.errors import PlanError
from softpneu.simulate import BASE_CHANNELS
from softpneu.suspenders import INPUT_CHANNELS, Suspender, Watch, parse_suspender

CH = BASE_CHANNELS + ("zeta",) + INPUT_CHANNELS
RATE = 1000.0


def _rows(n: int, **channels: np.ndarray) -> np.ndarray:
    rows = np.zeros((n, len(CH)))
    rows[:, 0] = np.arange(n) / RATE
    for name, v in channels.items():
        rows[:, CH.index(name)] = v
    return rows


def _feed_in_blocks(watch: Watch, rows: np.ndarray, sizes) -> list:
    out, k = [], 0
    for n in sizes:
        out += watch.feed(rows[k:k + n])
        k += n
    out += watch.feed(rows[k:])
    return out


def _reference(s: Suspender, rows: np.ndarray) -> list[tuple[str, int]]:
    """One row at a time, as the definition reads: the trips and clears of one suspender."""
    col = CH.index(s.channel)
    out, holding, since = [], False, None
    for k, row in enumerate(rows):
        hit = bool(s.condition(np.array([row[col]]))[0])
        want = not hit if holding else hit
        if not want:
            since = None
            continue
        since = row[0] if since is None else since
        if row[0] - since >= (s.resume_after if holding else s.hold) - 1e-9:
            out.append(("clear" if holding else "trip", k))
            if s.action == "abort":
                break
            holding, since = not holding, None
    return out


def test_a_ceiling_held_for_its_time_trips_at_that_tick_with_the_value():
    p1 = np.where(np.arange(1000) >= 300, 8.5, 7.0) + np.arange(1000) * 1e-4
    rows = _rows(1000, P1=p1)
    s = parse_suspender({"channel": "P1", "above": 8.0, "for": 0.05, "action": "abort"})
    trips = Watch([s], CH).feed(rows)
    assert len(trips) == 1
    tr = trips[0]
    assert (tr.kind, tr.tick, tr.suspender, tr.channel, tr.action) == ("trip", 350, 0, "P1", "abort")
    assert tr.t == pytest.approx(0.35) and tr.value == pytest.approx(p1[350])
    ev = tr.as_event(s)
    assert ev["channel"] == "P1" and ev["value"] == tr.value and "P1 above 8" in ev["condition"]


def test_an_excursion_shorter_than_for_does_not_trip_and_for_zero_trips_at_once():
    p1 = np.full(1000, 7.0)
    p1[100:140] = 9.0  # 40 ms above
    p1[500] = 9.0
    rows = _rows(1000, P1=p1)
    assert Watch([Suspender("P1", above=8.0, hold=0.05)], CH).feed(rows) == []
    trips = Watch([Suspender("P1", above=8.0, hold=0.0)], CH).feed(rows)
    assert [t.tick for t in trips] == [100]


@pytest.mark.parametrize("sizes", [[1000], [1] * 400, [7] * 100, [349, 1, 1], [350], [351, 10]])
def test_blocks_of_any_size_give_the_same_trips(sizes):
    rng = np.random.default_rng(3)
    rows = _rows(3000, P1=7.5 + rng.standard_normal(3000) * 0.2 + np.sin(np.arange(3000) / 300.0),
                 theta=0.3 + rng.standard_normal(3000) * 0.01)
    susp = [Suspender("P1", above=8.0, hold=0.01, action="pause", resume_after=0.02),
            Suspender("theta", outside=(0.28, 0.32), hold=0.002, action="pause", resume_after=0.0)]
    whole = Watch(susp, CH).feed(rows)
    assert len(whole) > 4
    assert _feed_in_blocks(Watch(susp, CH), rows, sizes) == whole


def test_the_evaluator_agrees_with_the_row_by_row_definition():
    rng = np.random.default_rng(11)
    seen = 0
    for trial in range(30):
        n = 2000
        v = np.cumsum(rng.standard_normal(n)) * 0.05
        v[rng.integers(0, n, 5)] = np.nan  # a NaN never trips
        rows = _rows(n, P2=v)
        lo = float(rng.uniform(-1, 0))
        kind = trial % 3
        s = Suspender("P2", above=lo + 0.5 if kind == 0 else None, below=lo if kind == 1 else None,
                      outside=(lo, lo + 0.8) if kind == 2 else None, hold=float(rng.choice([0.0, 0.003, 0.02])),
                      action="pause" if trial % 4 else "abort", resume_after=float(rng.choice([0.0, 0.01, 0.05])))
        got = [(e.kind, e.tick) for e in _feed_in_blocks(Watch([s], CH), rows, rng.integers(1, 300, 8))]
        assert got == _reference(s, rows), s
        seen += len(got)
    assert seen > 60  # the cases do trip and clear


def test_pause_holds_until_clear_for_resume_after_then_rearms():
    p1 = np.full(2000, 7.0)
    p1[200:400] = 9.0
    p1[450:460] = 9.0  # comes back before the pause has been clear for 0.1 s: still held
    p1[1500:1600] = 9.0
    s = Suspender("P1", above=8.0, hold=0.0, action="pause", resume_after=0.1)
    w = Watch([s], CH)
    first = w.feed(_rows(2000, P1=p1)[:300])
    assert [(e.kind, e.tick) for e in first] == [("trip", 200)]
    assert w.paused and w.holding() == [0]
    rest = w.feed(_rows(2000, P1=p1)[300:])
    assert [(e.kind, e.tick) for e in rest] == [("clear", 560), ("trip", 1500), ("clear", 1700)]
    assert not w.paused and w.ticks == 2000


def test_abort_ends_the_evaluation_and_later_trips_of_others_are_dropped():
    p1 = np.full(1000, 7.0)
    p1[100:] = 9.0
    theta = np.full(1000, 0.3)
    theta[50:60] = 0.5
    theta[200:] = 0.5
    w = Watch([Suspender("theta", above=0.4, action="pause", resume_after=0.0),
               Suspender("P1", above=8.0, hold=0.02, action="abort")], CH)
    events = w.feed(_rows(1000, P1=p1, theta=theta))
    assert [(e.kind, e.tick, e.suspender) for e in events] == [("trip", 50, 0), ("clear", 60, 0), ("trip", 120, 1)]
    assert w.aborted == events[-1]
    assert w.feed(_rows(10, P1=np.full(10, 9.0))) == []


def test_tracker_age_and_lateness_are_inputs_the_loop_feeds():
    age = np.zeros(500)
    age[300:] = np.arange(200) * 1.0  # no new pose from tick 300: age grows 1 ms per tick
    late = np.zeros(500)
    late[100] = 12.0
    w = Watch([parse_suspender({"channel": "tracker_age_ms", "above": 50, "action": "abort"}),
               parse_suspender({"channel": "lateness_ms", "above": 10, "action": "pause", "resume_after": 0.005})], CH)
    events = w.feed(_rows(500, tracker_age_ms=age, lateness_ms=late))
    assert [(e.kind, e.tick, e.channel) for e in events] == [
        ("trip", 100, "lateness_ms"), ("clear", 106, "lateness_ms"), ("trip", 351, "tracker_age_ms")]
    assert events[-1].value == 51.0


@pytest.mark.parametrize("data, loc", [
    ({"channel": "P7", "above": 1}, ("plan", "suspenders", 0, "channel")),
    ({"channel": 3, "above": 1}, ("plan", "suspenders", 0, "channel")),
    ({"channel": "P1", "above": math.inf}, ("plan", "suspenders", 0, "above")),
    ({"channel": "P1", "below": math.nan}, ("plan", "suspenders", 0, "below")),
    ({"channel": "P1", "below": "low"}, ("plan", "suspenders", 0, "below")),
    ({"channel": "P1", "outside": [1, math.inf]}, ("plan", "suspenders", 0, "outside", 1)),
    ({"channel": "P1", "outside": [2, 1]}, ("plan", "suspenders", 0, "outside")),
    ({"channel": "P1", "outside": 3}, ("plan", "suspenders", 0, "outside")),
    ({"channel": "P1", "above": 1, "below": 0}, ("plan", "suspenders", 0)),
    ({"channel": "P1"}, ("plan", "suspenders", 0)),
    ({"channel": "P1", "above": 1, "for": -1}, ("plan", "suspenders", 0, "for")),
    ({"channel": "P1", "above": 1, "action": "stop"}, ("plan", "suspenders", 0, "action")),
    ({"channel": "P1", "above": 1, "resume_after": 1}, ("plan", "suspenders", 0, "resume_after")),
    ({"channel": "P1", "above": 1, "action": "pause", "resume_after": -1}, ("plan", "suspenders", 0, "resume_after")),
    ({"channel": "P1", "above": 1, "when": "always"}, ("plan", "suspenders", 0, "when")),
    ("P1 > 8", ("plan", "suspenders", 0)),
])
def test_bad_suspenders_are_plan_errors_at_their_field(data, loc):
    with pytest.raises(PlanError) as exc:
        parse_suspender(data)
    assert exc.value.loc == loc


def test_a_channel_the_run_does_not_have_is_refused_when_the_watch_is_built():
    s = parse_suspender({"channel": "eta_hat", "above": 1.0})  # an estimate of the spatial IDA-PBC
    with pytest.raises(PlanError) as exc:
        Watch([Suspender("P1", above=8.0), s], CH)
    assert exc.value.loc == ("plan", "suspenders", 1, "channel") and "eta_hat" in exc.value.message
    with pytest.raises(ValueError):
        Watch([Suspender("P1", above=8.0)], CH).feed(np.zeros((3, 2)))
