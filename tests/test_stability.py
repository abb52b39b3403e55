"""Stability: the paper's sufficient conditions (25)-(64) and the linearised discrete loop."""

import json
import math

import numpy as np
import pytest

from softpneu import stability as S
from softpneu.controllers import Controller
from softpneu.equilibrium import SetpointError
from softpneu.model import mass_matrix
from softpneu.params import preset
from softpneu.simulate import simulate

PAPER = preset("paper-sim")
FIG2 = PAPER.replace(f0=2.0)  # the scenario of Fig. 2: tip force f0 = 2, theta* = 0.5


def _vibration(params, name: str, duration: float = 20.0) -> float:
    """Std of the per-tick change of theta over the second half of a run from rest."""
    th = simulate(params, Controller(name), (0.5, 0.0), duration)["theta"]
    return float(np.std(np.diff(th)[th.size // 2:]))


# --- the paper's matrices -------------------------------------------------------------------


def test_theta_31_is_the_printed_matrix():
    m = S.theta_approx(PAPER, sigma0=0.001).matrix
    km, ki, a, ap, s0, Ar = 2.5, 30.0, 4.0, 2.5, 0.001, 0.03
    expected = np.array([
        [(0.03 - s0) / km, 0, 0, -(1 + a * s0 * km) / (2 * km), 0],
        [0, 0.01 / km, 0, 0, 0],
        [0, 0, ki * Ar, 0, -Ar / 2],
        [-(1 + a * s0 * km) / (2 * km), 0, 0, a, 0],
        [0, 0, -Ar / 2, 0, ap],
    ])
    np.testing.assert_allclose(m, expected, rtol=1e-14)


@pytest.mark.parametrize("eq", list(S.MATRICES))
def test_matrices_are_symmetric(eq, rng):
    for _ in range(5):
        g = dict(km=rng.uniform(0.5, 10), ki=rng.uniform(1, 50), alpha=rng.uniform(0.3, 10),
                 alpha_p=rng.uniform(0.5, 10))
        m = S.MATRICES[eq](PAPER.replace(D0=rng.uniform(0.005, 0.1)), g, rng.uniform(0, 0.003),
                           rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(0.1, 1.5)).matrix
        assert m.shape[0] == m.shape[1] and np.any(m != np.diag(np.diag(m)))
        np.testing.assert_array_equal(m, m.T)


def test_conditions_32_are_exactly_theta_31_positive(rng):
    """(31) splits into the blocks {q', z}, {q'^2}, {zeta, z'}: (32) is its positive definiteness."""
    seen = set()
    for _ in range(300):
        p = PAPER.replace(D0=rng.uniform(0.002, 0.05))
        g = dict(km=rng.uniform(0.5, 8), ki=10 ** rng.uniform(-3, 1), alpha=rng.uniform(0.3, 8),
                 alpha_p=10 ** rng.uniform(-2, 1))
        s0 = rng.uniform(0, 0.01)
        ok = all(c.holds for c in S.approx_conditions(p, g, s0))
        assert ok == S.theta_approx(p, g, s0).positive_definite
        seen.add(ok)
    assert seen == {True, False}


def test_full_theta_reduces_to_31_without_the_inertia_terms():
    """Remark 1: (31) is (25) with m_T l_T^2 -> 0 (c1 = c2 = 0) and h -> 1 (theta* -> 0)."""
    full = S.theta_full(PAPER, sigma0=0.002, c1=0.0, c2=0.0, theta_star=1e-9).matrix
    np.testing.assert_allclose(full, S.theta_approx(PAPER, sigma0=0.002).matrix, rtol=1e-9, atol=1e-15)
    assert not np.allclose(S.theta_full(PAPER, sigma0=0.002).matrix, full)


def test_paper_claim_theta_31_positive_for_sigma0_up_to_D0_over_15():
    """Section 5.1: the gains of (16) give Theta(31) > 0 for every sigma0 <= D0/15 (D0 = 0.03)."""
    for s0 in np.linspace(0.0, 0.03 / 15, 21):
        assert S.theta_approx(PAPER, sigma0=float(s0)).positive_definite
        assert all(c.holds for c in S.approx_conditions(PAPER, sigma0=float(s0)))
    lim = S.sigma0_limit(PAPER)
    # where it stops: (32b) with b = alpha km gives sigma0 = (sqrt(8 + 4 b D0) - 3)/b
    b = 4.0 * 2.5
    assert lim == pytest.approx((math.sqrt(8 + 4 * b * 0.03) - 3) / b, rel=1e-8)
    assert 0.03 / 15 < lim < 0.03 / 9  # about D0/9.05
    assert not S.theta_approx(PAPER, sigma0=lim * 1.001).positive_definite


def test_at_D0_001_the_condition_fails_already_at_sigma0_0_but_the_law_is_stable():
    p = PAPER.replace(D0=0.01)
    assert 4 * 4.0 * 0.01 * 2.5 < 1  # 4 alpha D0 km < 1: (32b) at sigma0 = 0
    c32 = {c.equation: c for c in S.approx_conditions(p)}
    assert c32["(32a)"].holds and c32["(32c)"].holds and not c32["(32b)"].holds
    assert S.sigma0_limit(p) is None
    assert S.linearise(Controller("idapbc"), FIG2.replace(D0=0.01)).stable


def test_bound_constants_from_the_inertia_matrix(rng):
    b = S.bound_constants(PAPER)
    mt = PAPER.m_T * PAPER.l_T ** 2
    par = PAPER.to_array(False)
    # M depends on the relative angles only; the straight chain has the largest inertia
    assert b.c1 == pytest.approx(np.linalg.eigvalsh(mass_matrix(par, np.zeros(3)))[-1] / mt, rel=1e-9)
    assert 0.3 < b.c1 < 1 and 0.05 < b.c2 < 1  # the paper's 0 < c1, c2 < 1
    # no admissible configuration and direction exceeds the sampled suprema (beyond rounding)
    for _ in range(40):
        q = rng.uniform(0, 1) * math.pi / 2 * rng.dirichlet(np.ones(3))
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)
        assert np.linalg.norm(mass_matrix(par, q) @ v) <= b.c1 * mt * (1 + 1e-9)
        h = 1e-6
        grad = [(v @ mass_matrix(par, q + h * e) @ v - v @ mass_matrix(par, q - h * e) @ v) / (2 * h)
                for e in np.eye(3)]
        assert np.linalg.norm(grad) <= b.c2 * mt * (1 + 1e-6)
    sp = S.bound_constants(PAPER, spatial=True)
    assert sp.c1 == pytest.approx(b.c1, rel=1e-9) and sp.c2 > b.c2


def test_full_conditions_fail_with_the_model_bounds():
    """A finding: alpha c1 m_T l_T^2 = 0.025 nearly cancels D0 = 0.03, and (25), (37), (64) fail."""
    full = S.theta_full(PAPER)
    assert full.derived["D0p"] == pytest.approx(0.03 - 4 * full.derived["c1"] * 0.015)
    assert 0 < full.derived["D0p"] < 0.006
    for m in (full, S.theta1(PAPER), S.theta_spatial(PAPER)):
        assert not m.positive_definite, m.name
    # with smaller constants than the model allows, (25) would hold
    assert S.theta_full(PAPER, c1=0.01, c2=0.01).positive_definite


def test_theta2_fails_by_orders_of_magnitude():
    """Theta2(41): the cross term R_s T/(2V) ~ 4200 against ki alpha' = 12.5."""
    m = S.theta2(PAPER)
    V = 10.0 + 0.03 * 0.5
    assert m.matrix[2, 4] == pytest.approx(-287 * 293 / (2 * V))
    assert m.min_eigenvalue < -1000
    assert 5.0 * 2.5 < 1e-6 * (287 * 293 / V) ** 2 / 4  # ki alpha' vs what the {zeta, z'} block needs
    assert not S.theta2(PAPER, c1=0.0, c2=0.0).positive_definite


def test_gains_in_the_right_direction_increase_the_margins():
    def margin(eq, gains, params=PAPER, s0=0.0):
        return {c.equation: c.margin for c in S.approx_conditions(params, gains, s0)}[eq]

    assert margin("(32b)", dict(alpha=8.0)) > margin("(32b)", {}) > 0
    assert S.sigma0_limit(PAPER, dict(alpha=8.0)) > S.sigma0_limit(PAPER)
    assert margin("(32c)", dict(ki=60.0)) > margin("(32c)", {})
    assert margin("(32c)", dict(alpha_p=5.0)) > margin("(32c)", {})
    assert margin("(32b)", dict(alpha=8.0), PAPER, 0.001) > margin("(32b)", {}, PAPER, 0.001)
    # at D0 = 0.01 a larger km restores (32b): 4 alpha D0 km = 1.6 > 1
    low = PAPER.replace(D0=0.01)
    assert margin("(32b)", {}, low) < 0 < margin("(32b)", dict(km=10.0), low)
    # more physical damping widens every matrix's range of sigma0
    assert S.sigma0_limit(PAPER.replace(D0=0.04), equation="(25)", c1=0.05, c2=0.1) > \
        S.sigma0_limit(PAPER, equation="(25)", c1=0.05, c2=0.1) > 0


def test_invalid_inputs_name_the_culprit():
    with pytest.raises(S.StabilityError, match="sigma0"):
        S.theta_approx(PAPER, sigma0=-1.0)
    with pytest.raises(S.StabilityError, match="c1"):
        S.theta_full(PAPER, c1=float("nan"))
    with pytest.raises(S.StabilityError, match="equation"):
        S.sigma0_limit(PAPER, equation="(99)")
    with pytest.raises(S.StabilityError, match="setpoint"):
        S.check("idapbc", setpoint=(-0.1, 0.0), local=False)


# --- the linearised discrete loop -----------------------------------------------------------


@pytest.mark.parametrize("D0", [0.03, 0.01])
def test_law_16_is_locally_stable_and_damped(D0):
    la = S.linearise(Controller("idapbc"), FIG2.replace(D0=D0))
    assert la.stable and la.residual < 1e-10 and not la.limits_active
    assert la.damping >= S.VIBRATION_ZETA
    assert 0.5 < la.slowest_time_constant < 10
    # the slots law (16) does not use are excluded with their trivial eigenvalue
    assert set(la.excluded) == {f"cs[{i}]" for i in range(2, 8)} | {"uin1", "uin2"}
    assert all(la.excluded[f"cs[{i}]"] == 1.0 for i in range(2, 8))
    assert la.labels[-2:] == ("mean_delta0_hat", "delta_hat")


def test_law_40_vibrates_at_low_damping_as_the_simulation_does():
    """Fig. 2: (40) smooth at D0 = 0.03, vibrating at D0 = 0.01; (16) smooth at both."""
    hi = S.linearise(Controller("backstepping"), FIG2)
    lo = S.linearise(Controller("backstepping"), FIG2.replace(D0=0.01))
    assert hi.stable and not lo.stable
    osc = lo.least_damped
    assert osc.kind == "oscillatory" and osc.damping < 0 and 2 < osc.frequency_hz < 4
    assert _vibration(FIG2.replace(D0=0.01), "backstepping") > 1e-4
    assert _vibration(FIG2, "backstepping") < 1e-6
    assert _vibration(FIG2.replace(D0=0.01), "idapbc") < 1e-5


def test_the_vibration_threshold_of_law_40_lies_between_the_two_dampings():
    thr = S.vibration_threshold_D0("backstepping")
    assert thr.D0 is not None and 0.01 < thr.D0 < 0.03
    boundary = S.vibration_threshold_D0("backstepping", zeta=0.0)
    assert 0.01 < boundary.D0 < thr.D0  # loses stability below about 0.0145
    # law (16) stays above the threshold far below D0 = 0.01
    ida = S.vibration_threshold_D0("idapbc")
    assert ida.D0 is not None and ida.D0 < 0.005


def test_the_observer_gain_alpha_drives_the_vibration_of_law_40():
    p = FIG2.replace(D0=0.01)
    slow = S.linearise(Controller("backstepping", gains=dict(alpha=1.0)), p)
    fast = S.linearise(Controller("backstepping", gains=dict(alpha=16.0)), p)
    assert slow.stable and slow.damping > S.VIBRATION_ZETA
    assert fast.damping < S.linearise(Controller("backstepping"), p).damping < 0


def test_fixed_point_is_where_the_simulation_settles():
    ctrl = Controller("idapbc")
    la = S.linearise(ctrl, FIG2)
    x = simulate(FIG2, ctrl, (0.5, 0.0), 60.0).meta["final_state"]
    fp = la.fixed_point
    np.testing.assert_allclose(x[:3], [fp["q1"], fp["q2"], fp["q3"]], atol=1e-7)
    assert x[6] == pytest.approx(fp["P1"], rel=1e-7)
    assert sum(x[:3]) == pytest.approx(0.5, abs=1e-8)


def test_eigenvalues_do_not_depend_on_the_difference_step():
    a = S.linearise(Controller("backstepping"), FIG2, rel_step=1e-4)
    b = S.linearise(Controller("backstepping"), FIG2, rel_step=1e-5)
    np.testing.assert_allclose(np.sort_complex(a.eigenvalues), np.sort_complex(b.eigenvalues), atol=5e-7)


def test_continuous_equivalent_does_not_depend_on_the_rate():
    """s = log(lambda)/dt of the physical modes is the same at 1 kHz and 4 kHz."""
    a = S.linearise(Controller("backstepping"), FIG2).least_damped
    b = S.linearise(Controller("backstepping"), FIG2, rate=4000.0).least_damped
    assert b.frequency_hz == pytest.approx(a.frequency_hz, rel=1e-3)
    assert b.damping == pytest.approx(a.damping, abs=2e-3)


def test_spatial_law_63_is_locally_stable():
    la = S.linearise(Controller("idapbc", "spatial"), PAPER, (0.5, 0.2))
    assert la.stable and la.damping > 0.1
    assert la.fixed_point["phi"] == pytest.approx(0.2, abs=1e-9)
    assert "eta_hat" in la.excluded  # logged only: (63) imposes (49) on the pressures directly
    assert {"P1", "P2", "delta_hat1", "delta_hat2"} <= set(la.labels)


def test_pid_on_the_clipped_valve_is_linearly_unstable_and_chatters():
    """The PID gains of Section 5.1 on a flow: unstable near 440 Hz; only the clipping bounds it."""
    p = preset("paper-sim-clipped").replace(f0=2.0)
    la = S.linearise(Controller("pid"), p)
    assert not la.limits_active  # the equilibrium flow (the exhaust's) is inside [0, u_max]
    assert la.command[0] == pytest.approx(p.delta_e, rel=1e-9)
    assert not la.stable and la.least_damped.frequency_hz > 100
    assert _vibration(p, "pid") > 1e-6


def test_regulator_law_is_locally_stable_within_the_supply():
    la = S.linearise(Controller("regulator"), PAPER, (0.2, 0.0))
    assert la.stable and la.damping > 0.3
    assert la.command[0] == pytest.approx(la.fixed_point["P1"], rel=1e-9)


def test_a_limit_active_at_the_equilibrium_is_reported():
    # the prototype's exhaust orifice needs more than its valve's maximum flow at theta* = 0.5:
    # the setpoint check refuses that before any analysis
    with pytest.raises(SetpointError, match="balance the exhaust"):
        S.linearise(Controller("idapbc"), preset("prototype").replace(actuator="flow"))
    # without an exhaust the equilibrium flow is 0, exactly on u_min: flagged too
    assert S.linearise(Controller("idapbc"), PAPER.replace(delta_e=0.0)).limits_active
    assert not S.linearise(Controller("idapbc"), PAPER).limits_active


# --- the report -----------------------------------------------------------------------------


def test_report_for_law_16():
    r = S.check("idapbc", "planar", None, PAPER)
    eqs = [c.equation for c in r.conditions]
    assert eqs == ["Lemma 1", "(32a)", "(32b)", "(32c)", "(25)"]
    assert all(c.holds for c in r.conditions[:4]) and not r.conditions[4].holds and not r.holds
    assert r.bounds_source == {"c1": "model", "c2": "model"}
    assert r.matrices["Theta(31)"] > 0 > r.matrices["Theta(25)"]
    assert r.sigma0_limits["Theta(31)"] > 0.002 and r.sigma0_limits["Theta(25)"] is None
    assert r.local is not None and r.local.stable
    text = json.dumps(r.as_dict(), allow_nan=False)
    assert '"(32b)"' in text and "local" in json.loads(text)
    assert "FAIL" in r.summary() and "(25)" in r.summary()
    given = S.check("idapbc", "planar", None, PAPER, c1=0.01, c2=0.01, local=False)
    assert given.holds and given.local is None and given.bounds_source["c1"] == "given"


def test_report_for_law_40_and_63():
    r = S.check("backstepping", params=PAPER, local=False)
    assert [c.equation for c in r.conditions] == ["Lemma 1", "(37)", "(41)"] and not r.holds
    assert r.matrices["Theta2(41)"] < -1000
    r3 = S.check("idapbc", "spatial", None, PAPER, c1=0.01, c2=0.01, setpoint=(0.5, 0.1))
    assert r3.conditions[-1].equation == "(64)" and r3.holds
    assert r3.local is not None and r3.local.stable and r3.local.setpoint == (0.5, 0.1)


def test_report_for_laws_without_conditions():
    r = S.check("pid", "planar", None, preset("paper-sim-clipped"))
    assert r.conditions == [] and r.matrices == {}
    assert r.local is not None and not r.local.stable
    assert not r.holds  # with no paper condition, the verdict is the local analysis's
    reg_ok = S.check("regulator", "planar", None, PAPER, setpoint=(0.2, 0.0))
    assert reg_ok.local is not None and reg_ok.local.stable and reg_ok.holds
    json.dumps(r.as_dict(), allow_nan=False)
    # the regulator cannot reach theta* = 0.5 from a 6 bar supply: no local analysis, a note
    reg = S.check("regulator", "planar", None, PAPER)
    assert reg.local is None and any("supply" in n for n in reg.notes)
    # nor can the servo's dead band be linearised
    proto = S.check("idapbc", "planar", None, preset("prototype"), setpoint=(0.2, 0.0))
    assert proto.local is None and any("dead band" in n for n in proto.notes)
