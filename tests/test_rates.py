import math

import numpy as np
import pytest

from softpneu.rates import RateEstimator


def test_rate_of_a_ramp_and_of_a_sine():
    dt = 1 / 40  # the Aurora's rate
    est = RateEstimator(5.0, dt, channels=2)
    t = np.arange(0, 6, dt)
    out = np.array([est.update([0.3 * tk, 0.1 * math.sin(2 * math.pi * 0.2 * tk)]) for tk in t])
    assert out[-1, 0] == pytest.approx(0.3, rel=1e-3)
    true = 0.1 * 2 * math.pi * 0.2 * np.cos(2 * math.pi * 0.2 * t)
    amp = 0.1 * 2 * math.pi * 0.2
    # the double low-pass delays by about 2 / w = 64 ms: under 10 % of the amplitude at 0.2 Hz
    assert np.max(np.abs(out[120:, 1] - true[120:])) < 0.1 * amp


def test_noise_is_attenuated(rng):
    dt = 1 / 40
    noise = np.deg2rad(0.2) * rng.standard_normal(4000)  # 0.2 deg RMS tracker noise
    est = RateEstimator(4.0, dt, channels=1)
    rates = np.array([est.update([v])[0] for v in noise])
    naive = np.diff(noise) / dt
    assert np.std(rates[100:]) < 0.25 * np.std(naive)


def test_causal_output_does_not_see_the_future():
    dt = 0.01
    est = RateEstimator(5.0, dt, channels=1)
    out = [est.update([0.0])[0] for _ in range(50)]
    out.append(est.update([1.0])[0])
    assert all(v == 0.0 for v in out[:50]) and out[50] > 0


@pytest.mark.parametrize("cut,dt", [(0.0, 0.01), (60.0, 0.01), (5.0, -1.0)])
def test_bad_settings_are_refused(cut, dt):
    with pytest.raises(ValueError):
        RateEstimator(cut, dt)
