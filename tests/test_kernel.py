"""The flat kernels equal the reference forms; the closed loop's tick exists once."""

from __future__ import annotations

import numpy as np
import pytest

from softpneu.controllers import Controller
from softpneu.model import chain_flat, chain_terms, make_work, planar_flat, planar_terms
from softpneu.params import Params, preset
from softpneu.simulate import Stepper
from softpneu.stability import _Loop


def _flat(fn, q, qd, par, grav, ftip, K):
    ws = np.zeros(3 * K * K + 12 * K + 3)
    src = np.concatenate([q, qd])
    oM, oc, ow = 0, K * K, K * K + 2 * K
    n = K if fn is planar_flat else K // 2
    if fn is planar_flat:
        fn(src, 0, n, par, grav[0], ftip[0], ftip[2], ws, oM, oc, ow)
    else:
        fn(src, 0, n, par, grav[0], grav[1], grav[2], ftip[0], ftip[1], ftip[2], ws, oM, oc, ow)
    return ws[oM:oM + K * K].reshape(K, K), ws[oc:oc + K], ws[oc + K:oc + 2 * K]


@pytest.mark.parametrize("spatial", [False, True])
@pytest.mark.parametrize("n", [1, 3, 7])
def test_flat_chain_terms_equal_the_reference(spatial, n, rng):
    par = Params(n=n, tip_mass=0.05, self_weight=True).to_array(spatial)
    K = 2 * n if spatial else n
    for _ in range(10):
        q, qd = rng.uniform(-1.0, 1.0, K), rng.uniform(-2.0, 2.0, K)
        grav = np.array([-9.81 * np.cos(0.3), 9.81 * np.sin(0.3) if spatial else 0.0, 0.0])
        ftip = np.array([0.0, 0.0, 2.0])
        M, c, tau = np.zeros((K, K)), np.zeros(K), np.zeros(K)
        (chain_terms if spatial else planar_terms)(q, qd, par, grav, ftip, M, c, tau, make_work(K))
        Mf, cf, tf = _flat(chain_flat if spatial else planar_flat, q, qd, par, grav, ftip, K)
        np.testing.assert_allclose(Mf, M, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(cf, c, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(tf, tau, rtol=1e-13, atol=1e-15)
        assert np.linalg.eigvalsh(Mf).min() > 0


@pytest.mark.parametrize("name,plant", [("idapbc", "planar"), ("idapbc", "spatial"), ("pid", "planar")])
def test_the_stability_map_is_the_loops_tick(name, plant):
    p = preset("paper-sim-clipped").replace(f0=2.0)
    sp = (0.5, 0.3 if plant == "spatial" else 0.0)
    ctrl = Controller(name, plant)
    loop = _Loop(ctrl, p, plant, sp, 1000.0, "ros2", None)
    loop.par_lin = loop.par  # the limits do not bind on the first tick from rest
    X = loop.rest()
    st = Stepper(p, ctrl, sp)
    for _ in range(3):  # the map is autonomous (t = 0); so is this loop without sigma
        X = loop.F(X)
        st.advance(1)
        np.testing.assert_allclose(X[:loop.nx], st.state, rtol=1e-13, atol=1e-15)
