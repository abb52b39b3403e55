"""A plan's runner: suspenders acting at the tick, pause and resume with the plan's clock stopped."""

from __future__ import annotations

import numpy as np
import pytest

from softpneu.controllers import Controller
from softpneu.params import preset
from softpneu.plan import PlanError, parse_plan
from softpneu.simulate import plan_runner, simulate

SIM = preset("paper-sim")
IDA = Controller("idapbc", "planar")
# theta* = 0.5 needs 13.7 bar (reading note 8): a P1 ceiling of 8 bar trips on the way up
HIGH = {"duration": 6, "steps": [{"at": 0, "setpoint": {"theta": 0.5}}]}


def _plan(**suspender):
    return parse_plan({**HIGH, "suspenders": [suspender]})


def test_an_abort_ceiling_ends_the_run_at_the_tripping_tick():
    res = simulate(SIM, IDA, plan=_plan(channel="P1", above=8.0, action="abort"))
    free = simulate(SIM, IDA, plan=parse_plan(HIGH))
    p1 = res["P1"]
    assert res.status == "aborted" and "suspenders[0] (P1 above 8: abort)" in res.message
    k = p1.size - 1
    assert p1[k] > 8.0 and np.all(p1[:k] <= 8.0)  # the run ended at the first tick above
    assert p1[k] - 8.0 <= np.max(np.diff(free["P1"][: k + 2]))  # by at most one tick's rise
    np.testing.assert_array_equal(res.data, free.data[: k + 1])  # the same loop up to there
    (ev,) = res.meta["events"]
    assert ev["kind"] == "suspender" and ev["t"] == pytest.approx(res.t[-1])
    assert ev["data"]["channel"] == "P1" and ev["data"]["value"] == p1[k] and ev["data"]["suspender"] == 0
    assert ev["data"]["action"] == "abort" and "P1 above 8" in ev["data"]["condition"]


def test_for_delays_the_trip_by_its_time():
    res = simulate(SIM, IDA, plan=_plan(channel="P1", above=8.0, **{"for": 0.05}, action="abort"))
    above = np.nonzero(res["P1"] > 8.0)[0]
    assert res.status == "aborted"
    assert above.size == 51 and res.t[-1] - res.t[above[0]] == pytest.approx(0.05)


def test_a_user_pause_zeroes_the_command_freezes_the_law_and_stops_the_plan_clock():
    plan = parse_plan({"duration": 6, "steps": [{"at": 0, "setpoint": {"theta": 0.3}},
                                                {"at": 3, "setpoint": {"theta": 0.4}, "ramp": 1.0}]})
    r = plan_runner(SIM, IDA, plan)
    first = r.advance(2000)
    pause = r.pause()
    assert pause == {"kind": "pause", "t": pytest.approx(2.0), "data": {"by": "user"}}
    assert r.pause() is None and r.paused
    held = r.advance(2000)
    resume = r.resume()
    assert resume["kind"] == "resume" and resume["t"] == pytest.approx(4.0) and r.resume() is None
    rest = r.advance(10**6)
    assert r.status == "completed" and r.done and rest.events == []
    ch = r.channels
    rows = np.concatenate([first.rows, held.rows, rest.rows])
    assert rows.shape[0] == 8000  # the plan's 6 s plus the 2 s pause
    hold = held.rows
    assert np.all(hold[:, ch.index("u1")] == 0.0)
    for est in ("delta0_hat", "delta_e_hat", "zeta"):  # integrators and observers frozen
        assert np.all(hold[:, ch.index(est)] == hold[0, ch.index(est)])
    assert np.all(hold[:, ch.index("theta_ref")] == 0.3)
    theta = hold[:, ch.index("theta")]
    assert theta[-1] < theta[0] - 0.01  # the plant kept evolving: the chamber vents and it relaxes
    # the plan resumed where it stopped: the 3 s step came at run time 5 s, its ramp over 5..6 s
    t = rows[:, 0]
    ref = rows[:, ch.index("theta_ref")]
    assert np.all(ref[(t >= 4.0) & (t < 5.0)] == 0.3) and ref[np.searchsorted(t, 5.5)] == pytest.approx(0.35)
    assert r.step_times() == [0.0, pytest.approx(5.0)]


def test_a_pause_suspender_resumes_by_itself_once_clear():
    plan = _plan(channel="P1", above=8.0, action="pause", resume_after=0.5)
    res = simulate(SIM, IDA, plan=plan)
    assert res.status == "completed"
    kinds = [e["kind"] for e in res.meta["events"]]
    assert kinds[:6] == ["suspender", "pause", "resume", "suspender", "pause", "resume"]
    t, p1, u1 = res.t, res["P1"], res["u1"]
    assert np.max(p1) - 8.0 < 0.05  # never far above the ceiling
    ev = res.meta["events"]
    pause_t, resume_t = ev[1]["t"], ev[2]["t"]
    held = (t >= pause_t - 1e-9) & (t < resume_t - 1e-9)
    assert np.all(u1[held] == 0.0) and np.all(p1[held][-500:] <= 8.0)  # clear for the last 0.5 s of the hold
    assert ev[2]["data"]["by"] == "suspender" and ev[2]["data"]["channel"] == "P1"
    # every held tick is a row on top of the plan's 6 s
    held_ticks = sum(round((b["t"] - a["t"]) * 1000) for a, b in zip(ev[1::3], ev[2::3], strict=False))
    if kinds[-1] == "pause":  # paused at the end
        held_ticks += round((t[-1] + 1e-3 - ev[-1]["t"]) * 1000)
    assert t.size == 6000 + held_ticks


def test_a_pause_that_never_clears_ends_the_simulation():
    plan = _plan(channel="theta", below=0.01, action="pause")  # at rest theta is 0 and stays 0 while held
    res = simulate(SIM, IDA, plan=plan)
    assert res.status == "aborted" and "not clear after 6 s" in res.message
    assert np.all(res["u1"][1:] == 0.0) and res.t.size == 1 + 6001


def test_any_chunking_of_advance_gives_the_same_run():
    plan = parse_plan({"duration": 4, "steps": [{"at": 0, "setpoint": {"theta": 0.5}},
                                                {"at": 2, "disturbances": {"f0": 2.0}}],
                       "suspenders": [{"channel": "P1", "above": 9.0, "action": "pause", "resume_after": 0.2},
                                      {"channel": "theta", "above": 0.6, "action": "abort"}]})
    whole = plan_runner(SIM, IDA, plan)
    a = whole.run()
    bit = plan_runner(SIM, IDA, plan)
    rows, events = [], []
    sizes = iter([1, 7, 137, 999, 1000, 3] * 1000)
    while not bit.done:
        b = bit.advance(next(sizes))
        rows.append(b.rows)
        events += b.events
        if bit.paused and bit.held_ticks > 4000:
            break
    assert bit.status == whole.status
    np.testing.assert_array_equal(np.concatenate(rows), a.rows)
    assert events == a.events and len(events) >= 3


def test_suspenders_see_the_in_memory_channels_and_refuse_ones_the_run_lacks():
    free = simulate(SIM, IDA, plan=parse_plan(HIGH))
    ceiling = 0.5 * float(np.max(free["theta_dot"]))
    res = simulate(SIM, IDA, plan=_plan(channel="theta_dot", above=ceiling, action="abort"))
    assert res.status == "aborted" and res.meta["events"][0]["data"]["channel"] == "theta_dot"
    k = res.t.size - 1
    assert res["theta_dot"][k] > ceiling and np.all(res["theta_dot"][:k] <= ceiling)
    with pytest.raises(PlanError) as exc:  # the 3D law's bending-plane estimate on the planar law
        simulate(SIM, IDA, plan=_plan(channel="eta_hat", above=1.0))
    assert exc.value.loc == ("plan", "suspenders", 0, "channel")


def test_two_suspenders_tripping_at_one_tick_pause_the_run_once():
    both = parse_plan({**HIGH, "suspenders": [{"channel": "P1", "above": 8.0, "action": "pause", "resume_after": 0.3},
                                              {"channel": "P1", "above": 8.0, "action": "pause", "resume_after": 0.3}]})
    res = simulate(SIM, IDA, plan=both)
    ev = res.meta["events"]
    assert [e["kind"] for e in ev[:4]] == ["suspender", "suspender", "pause", "resume"]
    assert ev[0]["t"] == ev[1]["t"] and {ev[0]["data"]["suspender"], ev[1]["data"]["suspender"]} == {0, 1}
    assert ev[2]["t"] == pytest.approx(ev[0]["t"] + 1e-3)  # held from the next tick
