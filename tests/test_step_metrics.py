"""Per-step metrics of a plan on known responses, and aligning runs on a chosen step."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from softpneu.errors import InputError
from softpneu.metrics import align_offsets, disturbance_metrics, plan_step_metrics, setpoint_changes
from softpneu.plan import parse_plan

RATE = 1000.0
TAU = 0.5  # first-order lag of the setpoint responses
ZETA, WN = 0.3, 4.0  # the second-order response of the second step
D, TAU_D = 0.04, 0.4  # the disturbance's deviation: D (s/tau_d) exp(1 - s/tau_d), peak D at tau_d

PLAN = parse_plan({"duration": 24, "steps": [
    {"at": 0, "setpoint": {"theta": 0.3}},
    {"at": 8, "setpoint": {"theta": 0.5}},
    {"at": 16, "disturbances": {"f0": 2.0}},
    {"at": 21, "sine": {"axis": "theta", "amplitude": 0.01, "frequency": 1.0, "until": 23}}]})


def _second_order(s: np.ndarray) -> np.ndarray:
    wd = WN * math.sqrt(1 - ZETA ** 2)
    return 1 - np.exp(-ZETA * WN * s) * (np.cos(wd * s) + ZETA / math.sqrt(1 - ZETA ** 2) * np.sin(wd * s))


def _run() -> dict:
    t = np.arange(int(24 * RATE)) / RATE
    ref = np.where(t < 8, 0.3, 0.5)
    x = np.where(t < 8, 0.3 * (1 - np.exp(-t / TAU)), 0.0)
    s = t - 8
    x = np.where(t >= 8, 0.3 + 0.2 * _second_order(np.maximum(s, 0)), x)
    u = np.maximum(t - 16, 0) / TAU_D
    x = x - np.where(t >= 16, D * u * np.exp(1 - u), 0.0)
    ref = ref + np.where((t >= 21) & (t < 23), 0.01 * np.sin(2 * np.pi * (t - 21)), 0.0)
    return dict(t=t, theta=x, theta_ref=ref, gamma=np.zeros_like(t), gamma_ref=np.zeros_like(t), plant="planar")


def test_setpoint_steps_settling_overshoot_and_steady_error():
    steps = plan_step_metrics(_run(), PLAN)
    assert [(m["step"], m["kind"], m["at"]) for m in steps] == [
        (0, "setpoint", 0.0), (1, "setpoint", 8.0), (2, "disturbances", 16.0), (3, "sine", 21.0)]
    first, second = steps[0], steps[1]
    # a first-order lag enters a 2 % band after tau ln 50
    assert first["theta_settling_time"] == pytest.approx(TAU * math.log(50), abs=2 / RATE)
    assert first["theta_overshoot"] == 0.0
    assert first["theta_steady_state_error"] == pytest.approx(0.0, abs=1e-6)
    # a second-order step overshoots by exp(-pi zeta / sqrt(1 - zeta^2)) of the step (0.2 rad from 0.3)
    assert second["theta_overshoot"] == pytest.approx(100 * math.exp(-math.pi * ZETA / math.sqrt(1 - ZETA ** 2)),
                                                      rel=1e-3)
    # and stays in the band after the last crossing of the envelope, well before the disturbance at 16 s
    assert 2.5 < second["theta_settling_time"] < 4.0
    assert second["theta_steady_state_error"] < 1e-3
    assert "gamma_settling_time" not in second  # planar


def test_disturbance_step_peak_deviation_and_recovery_time():
    dist = plan_step_metrics(_run(), PLAN)[2]
    assert dist["theta_peak_deviation"] == pytest.approx(D, rel=1e-3)
    # recovered once the deviation stays within 2 % of its peak: u e^(1-u) = 0.02 on the decay
    u = brentq(lambda u: u * math.exp(1 - u) - 0.02, 1.0, 20.0)
    assert dist["theta_recovery_time"] == pytest.approx(u * TAU_D, abs=2 / RATE)
    # the response does not follow the sine at all: its RMS error is the sine's, 0.01 / sqrt(2)
    sine = plan_step_metrics(_run(), PLAN)[3]
    assert sine["theta_rms_error"] == pytest.approx(0.01 / math.sqrt(2), rel=1e-2)


def test_disturbance_metrics_absolute_band_and_no_recovery():
    t = np.arange(1000) / 100.0
    ref = np.full_like(t, 0.5)
    x = 0.5 - 0.1 * np.exp(-t)  # decays to 1e-3 at ln(100) = 4.6 s
    m = disturbance_metrics(t, x, ref, tol=1e-3)
    assert m["recovery_time"] == pytest.approx(math.log(100), abs=0.011)
    assert m["peak_deviation"] == pytest.approx(0.1)
    stuck = disturbance_metrics(t, 0.5 - 0.1 * np.minimum(t, 1.0), ref)
    assert stuck["recovery_time"] == math.inf and stuck["steady_state_error"] == pytest.approx(0.1)
    calm = disturbance_metrics(t, ref.copy(), ref)
    assert calm["recovery_time"] == 0.0 and calm["peak_deviation"] == 0.0


def test_steps_after_the_end_of_a_short_run_are_left_out():
    run = {k: (v[:10_000] if isinstance(v, np.ndarray) else v) for k, v in _run().items()}  # stopped at 10 s
    assert [m["step"] for m in plan_step_metrics(run, PLAN)] == [0, 1]


def test_spatial_runs_score_gamma_where_a_step_moves_it():
    plan = parse_plan({"duration": 4, "steps": [{"at": 0, "setpoint": {"theta": 0.3, "gamma": 0.2}},
                                                {"at": 2, "setpoint": {"gamma": 0.1}}]})
    t = np.arange(4000) / RATE
    gref = np.where(t < 2, 0.2, 0.1)
    run = dict(t=t, theta=np.full_like(t, 0.3), theta_ref=np.full_like(t, 0.3),
               gamma=np.where(t < 2, 0.2 * (1 - np.exp(-t / 0.1)), 0.2 - 0.1 * (1 - np.exp(-(t - 2) / 0.1))),
               gamma_ref=gref, plant="spatial")
    steps = plan_step_metrics(run, plan)
    assert steps[0]["gamma_settling_time"] == pytest.approx(0.1 * math.log(50), abs=2 / RATE)
    assert "theta_settling_time" in steps[0] and "theta_settling_time" not in steps[1]
    assert steps[1]["gamma_settling_time"] == pytest.approx(0.1 * math.log(50), abs=2 / RATE)


def test_runs_align_on_any_chosen_step():
    # two plan runs and one constant-setpoint schedule run
    a = [0.0, 8.0, 16.0]
    b = [0.0, 5.0, 12.5]
    t = np.arange(2000) / 100.0
    ref = np.where(t < 4.0, 0.3, np.where(t < 11.0, 0.5, 0.4))
    c = setpoint_changes(t, ref, np.zeros_like(t))
    assert c == [0.0, 4.0, 11.0]
    assert align_offsets([a, b, c], 1) == [8.0, 5.0, 4.0]
    assert align_offsets([a, b, c], 2) == [16.0, 12.5, 11.0]
    assert align_offsets([a, b, c], 0) == [0.0, 0.0, 0.0]
    for bad in (3, -1, 1.5, True):
        with pytest.raises(InputError) as exc:
            align_offsets([a, b, c], bad)
        assert exc.value.field == "step"
    assert setpoint_changes(np.array([]), np.array([])) == []


def test_a_run_that_blew_up_scores_inf_not_a_warning():
    # the unclipped PID of Figs. 2 and 4 diverges within 10 ms: samples growing past 1e150
    from softpneu.metrics import axis_metrics

    t = np.arange(9) / RATE
    x = np.array([0.0, -1.5e2, 5.6e3, -5.9e5, -3.3e8, 1.8e13, 4.1e22, -9.4e47, -1.4e158])
    m = axis_metrics(t, x, 0.5)  # the suite turns warnings into errors
    assert m["vibration"] == math.inf and m["settling_time"] == math.inf and m["overshoot"] > 1e20
