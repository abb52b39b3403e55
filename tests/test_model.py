"""Physics invariants of the rigid-link model (Section 2)."""

import numpy as np
import pytest

from softpneu.equilibrium import SetpointError, check_setpoint, equilibrium
from softpneu.model import mass_matrix, orientation
from softpneu.params import Params
from softpneu.plant import Plant, plant_sizes, stored_energy, substeps_for


@pytest.mark.parametrize("spatial", [False, True])
@pytest.mark.parametrize("n", [1, 3, 10])
def test_mass_matrix_is_symmetric_positive_definite(spatial, n, rng):
    par = Params(n=n).to_array(spatial)
    K, _ = plant_sizes(par)
    for _ in range(20):
        M = mass_matrix(par, rng.uniform(-1.5, 1.5, K))
        np.testing.assert_allclose(M, M.T, atol=0)
        assert np.linalg.eigvalsh(M).min() > 0


def test_mass_matrix_of_one_link_is_its_point_mass_inertia():
    p = Params(n=1, m_T=2.0, l_T=0.4)
    M = mass_matrix(p.to_array(False), np.array([0.7]))
    assert M[0, 0] == pytest.approx(2.0 * 0.2**2)


def _free_plant(spatial: bool, rng, **over):
    p = Params(D0=1e-12, D1=0.0, delta_e=0.0, **over)
    plant = Plant(p, spatial, integrator="rk4")
    K = plant.K
    plant.x[:K] = rng.uniform(0.0, 0.3, K)
    plant.x[K:2 * K] = rng.uniform(-0.5, 0.5, K)
    plant.x[2 * K:2 * K + plant.nch] = 5.0
    return plant


@pytest.mark.parametrize("spatial", [False, True])
def test_energy_is_conserved_without_damping_flow_or_disturbance(spatial, rng):
    plant = _free_plant(spatial, rng)
    plant.substeps = 16 * substeps_for(plant.par, 1e-3)  # RK4: 4th order, see docs/model.md
    E0 = stored_energy(plant.par, plant.x)
    for _ in range(500):
        plant.write(np.zeros(2), 1e-3)
    assert abs(stored_energy(plant.par, plant.x) - E0) < 1e-6 * abs(E0)


@pytest.mark.parametrize("spatial", [False, True])
def test_energy_never_increases_with_damping(spatial, rng):
    p = Params(delta_e=0.0)
    plant = Plant(p, spatial, integrator="rk4")
    K = plant.K
    plant.x[:K] = rng.uniform(0.0, 0.3, K)
    plant.x[K:2 * K] = rng.uniform(-0.5, 0.5, K)
    plant.x[2 * K:2 * K + plant.nch] = 5.0
    E = [stored_energy(plant.par, plant.x)]
    for _ in range(300):
        plant.write(np.zeros(2), 1e-3)
        E.append(stored_energy(plant.par, plant.x))
    dE = np.diff(E)
    assert np.all(dE <= 1e-9 * abs(E[0]))
    assert E[-1] < 0.99 * E[0]  # and it really dissipates


def test_orientation_increases_with_eta_and_stays_finite_at_zero_bending():
    phis = [orientation(1.0 + 5 * (1 - e), 1.0 + 5 * e, 1.0, 0.05)[0] for e in np.linspace(0, 1, 11)]
    assert np.all(np.diff(phis) > 0)
    phi, d1, d2 = orientation(1.0, 1.0, 1.0, 0.05)
    assert phi == 0.0 and np.isfinite(d1) and np.isfinite(d2)
    assert orientation(3.0, 3.0, 1.0, 0.05)[0] == pytest.approx(0.0)


def test_static_equilibrium_pressure_matches_note_8():
    # ~22 bar per rad of gauge pressure, and 13.7 bar absolute at theta* = 0.5 with f0 = 2
    p = Params()
    eq = equilibrium(p, False, 0.5)
    assert (eq.P[0] - p.Patm) / 0.5 == pytest.approx(22.2, rel=0.01)
    assert equilibrium(p.replace(f0=2.0), False, 0.5).P[0] == pytest.approx(13.7, abs=0.1)


def test_supply_limited_rig_refuses_a_setpoint_above_the_supply():
    p = Params(actuator="servo", P0=6.0)
    with pytest.raises(SetpointError, match="above the supply"):
        check_setpoint(p, False, 0.5)
    check_setpoint(p, False, 0.2)
    with pytest.raises(SetpointError) as e:
        check_setpoint(p, True, 0.2, 1.2)
    assert e.value.field == "gamma"


@pytest.mark.parametrize("n", [1, 3, 10])
def test_planar_fast_path_equals_the_general_chain(n, rng):
    from softpneu.model import chain_terms, make_work, planar_terms

    par = Params(n=n, tip_mass=0.3, self_weight=True, f0=1.5).to_array(False)
    for _ in range(5):
        q, qd = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
        g, f = np.array([-9.81, 0.0, 0.0]), np.array([0.0, 0.0, 1.5])
        outs = []
        for fn in (chain_terms, planar_terms):
            M, c, tau = np.zeros((n, n)), np.zeros(n), np.zeros(n)
            fn(q, qd, par, g, f, M, c, tau, make_work(n))
            outs.append((M, c, tau))
        for a, b in zip(*outs, strict=True):
            np.testing.assert_allclose(a, b, atol=1e-14)


def test_flow_limit_below_the_exhaust_makes_every_setpoint_unreachable():
    p = Params(u_max=1e-4, delta_e=2e-4)
    with pytest.raises(SetpointError, match="balance the exhaust"):
        check_setpoint(p, False, 0.3)
