"""Lemma 2: the exhaust-outflow observer (22) converges as exp(-alpha' t)."""

import numpy as np
import pytest

from softpneu.controllers import Controller
from softpneu.params import preset
from softpneu.plant import Plant
from softpneu.simulate import ClosedLoop


@pytest.mark.parametrize("alpha_p", [1.0, 2.5, 6.0])
def test_outflow_observer_error_decays_at_alpha_prime(alpha_p):
    p = preset("paper-sim").replace(f0=2.0)
    plant = Plant(p, False)
    plant.x[2 * plant.K] = 4.0  # start pressurised: the outflow is constant from the first tick
    ctrl = Controller("idapbc", "planar", {"alpha_p": alpha_p})
    loop = ClosedLoop(ctrl, plant, plant.par, (0.5, 0.0))
    j = ctrl.estimate_names.index("delta_e_hat")
    rows = np.array([loop.tick() for _ in range(1500)])
    t = rows[:, 0]
    z = rows[:, 9 + j] - p.delta_e
    assert abs(z[0]) == pytest.approx(p.delta_e)
    rate = -np.polyfit(t, np.log(np.abs(z)), 1)[0]
    assert rate == pytest.approx(alpha_p, rel=0.01)
    # exactly the discrete form of exp(-alpha' t): (1 - alpha' dt)^k with the command held
    np.testing.assert_allclose(z, z[0] * (1.0 - alpha_p * 1e-3) ** np.arange(t.size), rtol=1e-3,
                               atol=1e-4 * p.delta_e)  # the integrator conserves P V to ~1e-5
