"""The rig interface and the simulated rig's sensor models."""

from __future__ import annotations

import numpy as np
import pytest

from softpneu.hardware.rig import RigError
from softpneu.hardware.simrig import SensorError, SensorModel, SimRig
from softpneu.params import preset
from softpneu.plant import Plant

U = np.array([5e-4, 0.0])


def _run(rig, n=50, dt=1e-3):
    ys = []
    for _ in range(n):
        ys.append(rig.read().copy())
        rig.write(U, dt)
    return np.array(ys)


def _opened(**sensors):
    rig = SimRig(preset("paper-sim"), sensors=SensorModel(**sensors))
    rig.open()
    rig.arm()
    return rig


def test_ideal_sensors_are_the_plant():
    plant = Plant(preset("paper-sim"))
    ref = []
    for _ in range(50):
        ref.append(plant.read().copy())
        plant.write(U, 1e-3)
    np.testing.assert_array_equal(_run(_opened()), np.array(ref))


def test_life_cycle_is_enforced():
    rig = SimRig(preset("paper-sim"))
    with pytest.raises(RigError):
        rig.read()
    rig.open()
    rig.read()
    with pytest.raises(RigError):
        rig.write(U, 1e-3)  # not armed
    rig.arm()
    rig.write(U, 1e-3)
    rig.disarm()
    with pytest.raises(RigError):
        rig.write(U, 1e-3)
    rig.close()
    rig.close()  # idempotent
    assert rig.describe()["state"] == "closed"


def test_tracker_rate_holds_the_pose():
    ys = _run(_opened(tracker_rate=100.0), n=40)
    theta = ys[:, 1]
    # a new pose every 10 ticks of 1 ms, held in between
    for start in (0, 10, 20, 30):
        assert np.all(theta[start:start + 10] == theta[start])
    assert theta[10] != theta[0] and theta[20] != theta[10]
    assert np.all(np.diff(ys[:, 0]) > 0)  # time itself is not held


def test_noise_is_seeded_and_off_by_default():
    a = _run(_opened(tracker_noise=1e-3, pressure_noise=0.01, seed=7))
    b = _run(_opened(tracker_noise=1e-3, pressure_noise=0.01, seed=7))
    c = _run(_opened(tracker_noise=1e-3, pressure_noise=0.01, seed=8))
    ideal = _run(_opened())
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[:, 1], c[:, 1])
    assert 1e-4 < np.std(a[:, 1] - ideal[:, 1]) < 1e-2
    assert 1e-3 < np.std(a[:, 5] - ideal[:, 5]) < 0.1
    np.testing.assert_array_equal(a[:, 6], ideal[:, 6])  # planar: no second chamber to measure


def test_hold_advances_virtual_time():
    rig = _opened()
    rig.write(U, 1e-3)
    rig.hold(1e-3, 9)
    assert rig.read()[0] == pytest.approx(0.010)


@pytest.mark.parametrize("kw, field", [({"tracker_rate": 0}, "tracker_rate"), ({"tracker_noise": -1}, "tracker_noise"),
                                       ({"pressure_noise": float("nan")}, "pressure_noise"), ({"seed": -1}, "seed")])
def test_bad_sensor_settings_name_the_field(kw, field):
    with pytest.raises(SensorError) as e:
        SensorModel(**kw)
    assert e.value.field == field


def test_injected_fault():
    rig = _opened()
    rig.inject_fault("tracker lost")
    with pytest.raises(RigError, match="tracker lost"):
        rig.read()
