"""Trials of an experiment: their order, and the rest between them on the simulated plant."""

from __future__ import annotations

import numpy as np
import pytest

from softpneu.controllers import Controller
from softpneu.errors import InputError
from softpneu.params import preset
from softpneu.simulate import Stepper
from softpneu.trials import rested, trial_schedule


def test_sequential_runs_each_controller_s_trials_in_turn():
    assert trial_schedule(2, 3) == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)]


def test_random_order_is_seeded_and_goes_round_by_round():
    a = trial_schedule(3, 5, "random", seed=7)
    assert a == trial_schedule(3, 5, "random", seed=7)
    assert sorted(a) == sorted(trial_schedule(3, 5))  # every (arm, trial) once
    rounds = [a[i:i + 3] for i in range(0, 15, 3)]
    assert all(sorted(arm for arm, _ in r) == [0, 1, 2] and {k for _, k in r} == {i} for i, r in enumerate(rounds))
    orders = {tuple(trial_schedule(3, 5, "random", seed=s)) for s in range(20)}
    assert len(orders) > 10  # the seed matters


@pytest.mark.parametrize("args, field", [
    ((0, 3), "arms"), ((2, 0), "trials"), ((2, 1.5), "trials"), ((2, True), "trials"), ((2, 10_000), "trials"),
    ((2, 3, "shuffled"), "order"), ((2, 3, "random", -1), "seed"), ((2, 3, "random", 1.5), "seed"),
])
def test_bad_experiment_settings_name_the_field(args, field):
    with pytest.raises(InputError) as exc:
        trial_schedule(*args)
    assert exc.value.field == field


def test_the_rest_ends_once_the_chambers_are_vented_and_the_tip_is_still():
    params = preset("paper-sim")
    st = Stepper(params, Controller("idapbc", "planar"), (0.3, 0.0))
    st.advance(3000)  # a trial: bent to about 0.3 rad, P1 several bar
    t, theta, p1 = [], [], []
    done_at = None
    for _ in range(200):  # rest: valves closed, 0.1 s at a time
        rows = st.advance(100, hold=True)
        t += list(rows[:, 0])
        theta += list(rows[:, 1])
        p1 += list(rows[:, 5])
        if rested(np.array(t), np.array(theta), [np.array(p1)], params.Patm):
            done_at = t[-1]
            break
    assert done_at is not None and done_at < 20.0
    assert p1[0] - params.Patm > 2.0 and theta[0] > 0.2  # it did start bent and pressurised
    assert abs(p1[-1] - params.Patm) <= 0.02 and abs(theta[-1]) < 0.01
    # a block earlier it was not yet rested
    n = len(t) - 100
    assert not rested(np.array(t[:n]), np.array(theta[:n]), [np.array(p1[:n])], params.Patm)


def test_rested_needs_the_whole_window():
    t = np.arange(100) / 1000.0  # 0.1 s only
    flat = np.zeros(100)
    assert not rested(t, flat, [flat + 1.0], 1.0)
    t = np.arange(1000) / 1000.0
    assert rested(t, np.zeros(1000), [np.full(1000, 1.01)], 1.0)
    assert not rested(t, np.linspace(0, 0.01, 1000), [np.full(1000, 1.0)], 1.0)  # still moving
    assert not rested(t, np.zeros(1000), [np.full(1000, 1.05)], 1.0)  # still pressurised


def test_rested_by_drift_at_rest_under_a_noisy_tracker_not_while_moving():
    # the paper's tracker: 0.2 deg RMS at 40 Hz, held between its samples by a 200 Hz loop
    rng = np.random.default_rng(3)
    t = np.arange(0, 1.5, 0.005)
    noise = np.repeat(rng.normal(0.0, np.radians(0.2), t.size // 5 + 1), 5)[: t.size]
    vented = [np.full(t.size, 1.005)]
    assert not rested(t, 0.02 + noise, vented, 1.0, window=1.0, theta_tol=5e-3)  # its range: the noise's
    assert rested(t, 0.02 + noise, vented, 1.0, window=1.0, theta_tol=5e-3, drift=True)
    # still moving (settling at 0.03 rad/s): the halves' means differ by 0.015 rad
    assert not rested(t, 0.02 + 0.03 * t + noise, vented, 1.0, window=1.0, theta_tol=5e-3, drift=True)
    assert not rested(t, 0.02 + noise, [np.full(t.size, 1.05)], 1.0, window=1.0, theta_tol=5e-3, drift=True)
