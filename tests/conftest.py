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


def app_config(db, **settings):
    """The settings of an app under test: TestClient's requests name the host ``testserver``; tests that
    run several real-time sessions at once get room for 8 (the admission cap is tested on its own)."""
    from softpneu.server.config import ServerConfig

    settings.setdefault("max_realtime", 8)
    return ServerConfig(db=str(db), allowed_hosts=("testserver",), **settings)
