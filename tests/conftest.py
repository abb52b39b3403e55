import numpy as np
import pytest

from softpneu.params import preset


@pytest.fixture
def sim_params():
    """Section 5.1 parameters with the tip force f0 = 2 and the valve limit."""
    return preset("paper-sim-clipped").replace(f0=2.0)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
