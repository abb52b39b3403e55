"""The generated straight-line steps: committed as generated, and the loops' numbers bit for bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from softpneu import fixed_kernels, kernelgen, plant, specialise
from softpneu.params import Params
from softpneu.staging import Sym, SymArray, Tracer

ROOT = Path(__file__).resolve().parent.parent


def test_the_committed_module_is_what_the_generator_writes():
    committed = (ROOT / "softpneu" / "fixed_kernels.py").read_text()
    assert committed == kernelgen.source(), "run: python -m softpneu.kernelgen softpneu/fixed_kernels.py"


CONFIGS = {
    "flow": dict(),
    "servo, orifice exhaust, self weight, tip mass, sigma": dict(actuator="servo", exhaust="orifice", self_weight=True,
                                                                 tip_mass=0.03, sigma_amp=0.02, sigma_freq=1.3),
    "regulator": dict(actuator="regulator", f0=1.5),
}


@pytest.mark.parametrize("config", CONFIGS)
@pytest.mark.parametrize("spatial,n", kernelgen.SHAPES)
def test_the_generated_step_equals_the_loops_bit_for_bit(spatial, n, config, rng):
    # the shape's own copy of its straight-line step, what a process runs (softpneu.specialise), not
    # fixed_kernels.advance_fixed: compiling that one compiles every shape's step (80-130 s in CI)
    advance = specialise.advance_for(spatial, n, 0)
    p = Params(n=n, **CONFIGS[config])
    par = p.to_array(spatial)
    K = 2 * n if spatial else n
    x0 = plant.Plant(p, spatial).initial_state()
    ws = plant.make_scratch(K, x0.shape[0])
    uin = np.array([0.4, 0.7]) if p.actuator == "servo" else (
        np.array([2.5, 1.8]) if p.actuator == "regulator" else np.array([3e-4, 1e-4]))
    for _ in range(20):
        x = x0.copy()
        x[:K] += rng.uniform(-0.4, 0.4, K)
        x[K:2 * K] += rng.uniform(-3.0, 3.0, K)
        x[2 * K:2 * K + (2 if spatial else 1)] += rng.uniform(0.0, 2.0, 2 if spatial else 1)
        t = float(rng.uniform(0.0, 10.0))
        loops, fixed = x.copy(), x.copy()
        plant.ros2_advance(t, loops, uin, par, 1e-3, 2, ws)
        advance(t, fixed, uin, par, 1e-3, 2, ws, 0)
        assert np.array_equal(fixed, loops), np.max(np.abs(fixed - loops))
        assert np.all(np.isfinite(fixed))


def test_other_shapes_and_rk4_run_the_loops():
    # the dispatch's own logic, run as Python (compiled, it would compile every shape's step)
    par = Params(n=4).to_array(False)
    x = plant.Plant(Params(n=4), False).initial_state()
    assert not fixed_kernels.advance_fixed.py_func(0.0, x, np.zeros(2), par, 1e-3, 1, 0)
    par3 = Params(n=3).to_array(False)
    assert not fixed_kernels.advance_fixed.py_func(0.0, x[:7].copy(), np.zeros(2), par3, 1e-3, 1, 1)
    # and a process's copy for those runs the loops, bit for bit
    for spatial, n, method in ((False, 4, 0), (False, 3, 1)):
        p = Params(n=n)
        pa = p.to_array(spatial)
        x0 = plant.Plant(p, spatial).initial_state()
        x0[:n] += 0.1
        ws = plant.make_scratch(n, x0.shape[0])
        uin = np.array([3e-4, 1e-4])
        a, b = x0.copy(), x0.copy()
        h = 1e-3 if method == 0 else 1e-4  # explicit RK4 needs the shorter step on this stiff plant
        (plant.ros2_advance if method == 0 else plant.rk4_advance)(0.0, a, uin, pa, h, 2, ws)
        specialise.advance_for(spatial, n, method)(0.0, b, uin, pa, h, 2, ws, method)
        assert np.all(np.isfinite(a)) and np.array_equal(a, b)


def test_the_tracer_refuses_a_branch_on_a_traced_value():
    tr = Tracer()
    a = SymArray(tr, "x", 2, load=True)
    with pytest.raises(TypeError, match="branch on the traced value"):
        if a[0] > 0.0:
            pass
    with pytest.raises(KeyError, match="read before it is written"):
        SymArray(tr, "ws", 3)[1]


def test_the_tracer_writes_each_operation_in_order_and_folds_identities():
    tr = Tracer()
    x, y = Sym(tr, "x"), Sym(tr, "y")
    z = (x + 0.0) * 1.0 - y * 2.0 + 0.0 * y
    assert z.name == "v2"
    assert tr.body == ["v1 = y * 2.0", "v2 = x - v1"]
