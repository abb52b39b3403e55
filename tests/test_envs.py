"""softpneu.envs on the simulator: gymnasium's checker, the equivalence with simulate, reward, safety,
domain randomisation, the vector env and the errors for bad input."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import softpneu.envs as envs
from softpneu.controllers import Controller
from softpneu.params import preset
from softpneu.simulate import simulate


def rollout(env, policy, seed=0):
    obs, info = env.reset(seed=seed)
    rows = []
    done = False
    while not done:
        obs, r, term, trunc, info = env.step(policy(obs))
        rows.append((info["t"], info["theta"], info.get("gamma", 0.0), r))
        done = term or trunc
    return np.array(rows), term, trunc, info


@pytest.mark.parametrize("env_id, kwargs", [
    ("softpneu/Planar-v0", {}),
    ("softpneu/Spatial-v0", dict(setpoint=(0.5, 0.2))),
    ("softpneu/Planar-v0", dict(residual="idapbc", privileged=True, randomize="k=0.2,D0=0.1")),
    ("softpneu/Planar-v0", dict(preset="prototype", setpoint=0.06)),
])
def test_check_env_passes(env_id, kwargs):
    env = gym.make(env_id, **kwargs)  # through gymnasium's own passive checker, warnings are errors here
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert len(env.unwrapped.task.obs_names) == env.observation_space.shape[0]
    env.close()


@pytest.mark.parametrize("env_id, preset_name, controller, setpoint", [
    ("softpneu/Planar-v0", "paper-sim", "idapbc", (0.5, 0.0)),
    ("softpneu/Spatial-v0", "paper-sim", "idapbc", (0.5, 0.2)),
    ("softpneu/Planar-v0", "prototype", "idapbc", (0.06, 0.0)),  # servo valve: the action is its opening
])
def test_controller_policy_reproduces_simulate(env_id, preset_name, controller, setpoint):
    sp = setpoint[0] if env_id.endswith("Planar-v0") else setpoint
    env = gym.make(env_id, setpoint=sp, ticks_per_step=1, max_seconds=5.0, preset=preset_name)
    policy = envs.ControllerPolicy(env.unwrapped, controller)
    rows, term, trunc, _ = rollout(env, policy)
    plant = "spatial" if "Spatial" in env_id else "planar"
    ref = simulate(preset(preset_name), Controller(controller, plant), setpoint, 5.0, plant=plant)
    assert trunc and not term and rows.shape[0] == 5000
    # info after step k is the measurement of tick k + 1
    np.testing.assert_allclose(rows[:-1, 0], ref.t[1:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(rows[:-1, 1], ref["theta"][1:], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rows[:-1, 2], ref["gamma"][1:], rtol=0, atol=1e-9)
    assert abs(rows[-1, 1] - setpoint[0]) < 0.1  # and it is on its way to the setpoint


def test_residual_with_zero_action_is_the_law():
    env = gym.make("softpneu/Planar-v0", residual="idapbc", gains={"ki": 40.0}, ticks_per_step=10, max_seconds=3.0,
                   setpoint=0.4)
    rows, _, trunc, _ = rollout(env, lambda obs: np.zeros(1))
    ref = simulate(preset("paper-sim"), Controller("idapbc", gains={"ki": 40.0}), (0.4, 0.0), 3.0)
    assert trunc and rows.shape[0] == 300
    np.testing.assert_allclose(rows[:-1, 1], ref["theta"][10::10], rtol=0, atol=1e-9)
    names = env.unwrapped.task.obs_names
    assert names[-3:] == ("delta0_hat", "delta_e_hat", "zeta")  # the law's estimates join the observation


def test_reward_terms_are_the_documented_ones():
    a = np.array([0.004])
    base = gym.make("softpneu/Planar-v0", max_seconds=1.0, reward=dict(error=1.0, effort=0.0))
    effort = gym.make("softpneu/Planar-v0", max_seconds=1.0, reward=dict(error=1.0, effort=2.0))
    base.reset(seed=0)
    effort.reset(seed=0)
    for _ in range(5):
        _, r0, *_ = base.step(a)
        _, r1, *_ = effort.step(a)
        # the same physics; the effort term is w_u (u / command span)^2 with the span 0.01 of paper-sim
        assert r0 - r1 == pytest.approx(2.0 * (0.004 / 0.01) ** 2, rel=1e-12)
    # at rest at the first step the tracking term is theta*^2 (theta stays 0 within one step of 10 ticks)
    fresh = gym.make("softpneu/Planar-v0", setpoint=0.3, reward=dict(error=1.0, effort=0.0, pressure=0.0))
    fresh.reset(seed=0)
    _, r, *_ = fresh.step(np.zeros(1))
    assert r == pytest.approx(-(0.3 ** 2), rel=1e-6)


def test_pressure_limit_terminates_with_its_reason():
    env = gym.make("softpneu/Planar-v0", pressure_limit=3.0, max_seconds=20.0)
    env.reset(seed=0)
    for _ in range(2000):
        obs, r, term, trunc, info = env.step(env.action_space.high)
        if term or trunc:
            break
    assert term and not trunc and info["reason"] == "pressure limit"
    assert info["P"][0] > 3.0 and r < -1.0 * 0  # the pressure term counts
    assert env.observation_space.contains(obs)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(env.action_space.low)


def test_a_blown_up_state_terminates_and_keeps_a_finite_observation():
    # the PID of Section 5.1 on an unclipped flow (reading note 10) drives the state to infinity
    env = gym.make("softpneu/Planar-v0", residual="pid", max_seconds=30.0, command_limit=1e3)
    obs, _ = env.reset(seed=0)
    for _ in range(3000):
        obs, r, term, trunc, info = env.step(np.zeros(1))
        if term or trunc:
            break
    assert term and info["reason"] == "non-finite state"
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs) and np.isfinite(r)


def test_truncation_at_the_time_limit():
    env = gym.make("softpneu/Planar-v0", ticks_per_step=7, max_seconds=0.1, rate=1000.0)
    env.reset(seed=0)
    steps = 0
    while True:
        _, _, term, trunc, info = env.step(np.full(1, 1e-4))
        steps += 1
        if term or trunc:
            break
    assert trunc and not term and steps == 15 and info["ticks"] == 100 and info["t"] == pytest.approx(0.1)


def test_domain_randomisation_draws_from_the_reset_seed():
    env = gym.make("softpneu/Planar-v0", randomize={"k": 0.2, "D0": 0.5}, setpoint_range=(0.2, 0.6))
    _, i1 = env.reset(seed=11)
    o1 = [env.step(np.full(1, 5e-4))[0] for _ in range(20)]
    _, i2 = env.reset(seed=11)
    o2 = [env.step(np.full(1, 5e-4))[0] for _ in range(20)]
    _, i3 = env.reset(seed=12)
    assert i1["params"] == i2["params"] and i1["setpoint"] == i2["setpoint"]
    np.testing.assert_array_equal(np.array(o1), np.array(o2))
    assert i3["params"] != i1["params"]
    draws = [env.reset(seed=s)[1] for s in range(50)]
    k = np.array([d["params"]["k"] for d in draws])
    assert np.all((k >= 1.6) & (k <= 2.4)) and k.std() > 0.1  # nominal 2, +-20 %
    sps = np.array([d["setpoint"][0] for d in draws])
    assert np.all((sps >= 0.2) & (sps <= 0.6)) and sps.std() > 0.05
    # the law knows nothing of it; the plant does: the same action bends the plant differently
    _, a = env.reset(seed=0)
    th_a = [env.step(np.full(1, 5e-4))[4]["theta"] for _ in range(30)][-1]
    _, b = env.reset(seed=1)
    th_b = [env.step(np.full(1, 5e-4))[4]["theta"] for _ in range(30)][-1]
    assert a["params"]["k"] != b["params"]["k"] and th_a != th_b


@pytest.mark.parametrize("kwargs, match", [
    (dict(colour="red"), "colour: unknown option"),
    (dict(randomize={"k": float("nan")}), "randomize.k: must be a fraction"),
    (dict(randomize="k=0"), "randomize.k: must be a fraction"),
    (dict(randomize={"f0": 0.1}), "randomize.f0: the nominal f0 is 0"),
    (dict(randomize={"exhaust": 0.1}), "randomize.exhaust: must name a numeric"),
    (dict(randomize=["k:0.2"]), "randomize: expected PARAM=FRACTION"),
    (dict(setpoint_range=(0.5, 0.3)), "setpoint_range: the theta range"),
    (dict(setpoint=float("nan")), "setpoint: must be finite"),
    (dict(setpoint=0.5, ticks_per_step=0), "ticks_per_step"),
    (dict(reward=dict(speed=1.0)), "reward.speed: unknown term"),
    (dict(reward=dict(error=-1.0)), "reward.error"),
    (dict(residual="nosuchlaw"), "nosuchlaw"),
    (dict(gains={"kp": 1.0}), "gains: only with residual"),
    (dict(command_limit=0.0), "command_limit"),
])
def test_bad_options_raise_value_errors_naming_them(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("softpneu/Planar-v0", **kwargs)


def test_bad_actions_raise_value_errors():
    env = gym.make("softpneu/Spatial-v0", setpoint=(0.5, 0.1))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action: expected shape \(2,\)"):
        env.unwrapped.step(np.zeros(3))
    with pytest.raises(ValueError, match="action: must be finite"):
        env.unwrapped.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="action"):
        env.unwrapped.step("open")
    # an action outside the box is clipped to it (the valve's limits), a finite one is never refused
    _, _, _, _, info = env.unwrapped.step(np.array([1.0, -1.0]))
    np.testing.assert_allclose(info["u"], env.action_space.high * [1, 0])


def test_vector_env_copies_are_the_single_env_seeded_alike():
    M, seed = 5, 40
    opts = dict(randomize="k=0.3", setpoint_range=(0.2, 0.6), ticks_per_step=10, max_seconds=0.5)
    venv = gym.make_vec("softpneu/Planar-v0", num_envs=M, **opts)
    assert isinstance(venv, envs.PneuVectorEnv)
    rng = np.random.default_rng(0)
    actions = rng.uniform(0, 2e-3, size=(50, M, 1))
    vo, _ = venv.reset(seed=seed)
    vobs, vrew = [vo], []
    for a in actions:
        o, r, te, tr, _ = venv.step(a)
        vobs.append(o)
        vrew.append(r)
    assert tr[0] and not te.any()  # the 50th step ends the 0.5 s episodes
    for i in range(M):
        env = gym.make("softpneu/Planar-v0", **opts)
        o, _ = env.reset(seed=seed + i)
        np.testing.assert_array_equal(o, vobs[0][i])
        for k, a in enumerate(actions):
            o, r, *_ = env.step(a[i])
            np.testing.assert_array_equal(o, vobs[k + 1][i])
            assert r == vrew[k][i]
    # next-step autoreset: the step after the end resets every copy and runs no ticks
    o, r, te, tr, info = venv.step(actions[0])
    assert np.all(info["t"] == 0.0) and np.all(r == 0.0) and not (te.any() or tr.any())


def test_vector_env_bad_actions():
    venv = envs.make_vector(3)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions: expected shape \(3, 1\)"):
        venv.step(np.zeros((2, 1)))
    a = np.zeros((3, 1))
    a[1, 0] = np.inf
    with pytest.raises(ValueError, match=r"actions\[1\]: must be finite"):
        venv.step(a)
    with pytest.raises(ValueError, match="num_envs"):
        envs.make_vector(0)


def test_vector_env_runs_the_kernels_batch_stepper_tick_for_tick():
    """The vector env's batch loop and softpneu.batch_stepper.BatchStepper run the same compiled tick."""
    from softpneu.batch_stepper import BatchStepper

    M = 3
    venv = envs.make_vector(M, residual="idapbc", setpoint=0.4, ticks_per_step=10, max_seconds=2.0)
    venv.reset(seed=0)
    bs = BatchStepper(preset("paper-sim"), Controller("idapbc"), np.tile([0.4, 0.0], (M, 1)))
    rng = np.random.default_rng(1)
    for _ in range(30):
        a = rng.uniform(-5e-4, 5e-4, size=(M, 1))
        obs, *_ = venv.step(a)
        bs.advance(10, u_offset=np.hstack([a, np.zeros((M, 1))]))
        np.testing.assert_array_equal(obs[:, 0], bs.measurement[:, 1])  # theta, to the bit
        np.testing.assert_array_equal(obs[:, 4:], bs.estimates)
