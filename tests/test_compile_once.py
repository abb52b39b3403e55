"""A process compiles only what it runs: one-off computations stay interpreted, with the compiled arithmetic."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from softpneu import equilibrium, model
from softpneu.equilibrium import check_setpoint
from softpneu.jit import interpreted, tiered
from softpneu.params import preset


@pytest.mark.parametrize("spatial", [False, True])
def test_the_interpreted_chain_terms_give_the_compiled_bits(spatial, rng):
    par = preset("paper-sim").replace(tip_mass=0.05, self_weight=True).to_array(spatial)
    K = 6 if spatial else 3
    q, qd = rng.uniform(-1.0, 1.0, K), rng.uniform(-2.0, 2.0, K)
    grav, ftip = np.array([-9.81, 0.5, 0.0]), np.array([0.0, 0.0, 2.0])
    out = []
    for fn in (model.chain_terms, interpreted(model.chain_terms)):
        M, c, tau = np.zeros((K, K)), np.zeros(K), np.zeros(K)
        fn(q, qd, par, grav, ftip, M, c, tau, interpreted(model.make_work)(K))
        out.append(np.r_[M.ravel(), c, tau])
    assert np.array_equal(out[0], out[1])
    assert interpreted(np.sum) is np.sum  # a plain function is its own interpreted version


def test_a_one_off_setpoint_check_compiles_nothing_and_many_compile_once(monkeypatch):
    fresh = njit(cache=False)(model.chain_terms.py_func)  # a copy numba's cache does not hold
    monkeypatch.setattr(equilibrium, "_CHAIN", tiered(fresh, budget=0.5))
    p = preset("paper-sim")
    eq = check_setpoint(p, True, 0.5, 0.1)
    assert not fresh.signatures, "one setpoint check compiled the chain's terms"
    assert equilibrium._CHAIN.spent > 0.0
    monkeypatch.setattr(equilibrium, "_CHAIN", tiered(fresh, budget=0.0))  # the budget spent: compiled
    again = check_setpoint(p, True, 0.5, 0.1)
    assert fresh.signatures, "a process past the budget did not compile"
    assert np.array_equal(eq.q, again.q) and np.array_equal(eq.P, again.P)
    assert again.P.shape == (2,) and np.all(again.P > p.Patm)
