"""softpneu/Rig-v0 on the device emulator over a real pty (and its tracker over TCP): episodes in real
time through SerialRig, stored as runs in a real SQLite store, with the rig's safety in force."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import pytest

import softpneu.envs as envs
from softpneu.server.store import Store

SP = 0.06  # rad: well below the twin's soft limit (3.0 bar)
TRIP = 2.2  # bar: the episodes' own pressure limit, below a fully open valve's 2.9 bar
PID = {"Kp": 20.0, "Kd": 2.0, "Ki": 10.0}  # the gains of the hardware-session tests
IDAPBC = {"kp": 1.0, "ki": 80.0, "alpha_p": 40.0}  # theirs too: no overshoot towards the soft limit under load


def make(tmp_path, **kw):
    # the emulator's watchdog longer than the firmware's 100 ms where the test is about something
    # else: a loaded 2-core machine stalls a process for 100+ ms now and then
    kw.setdefault("emulator", dict(watchdog_ms=400, seed=7))
    return gym.make("softpneu/Rig-v0", rig="emulator", db=str(tmp_path / "experiments.db"), **kw)


@pytest.mark.realtime
def test_an_episode_on_the_emulated_rig_is_stored_as_a_run_and_a_trip_ends_the_next(tmp_path):
    env = make(tmp_path, setpoint=SP, ticks_per_step=1, max_seconds=8.0, pressure_limit=TRIP)
    sim = gym.make("softpneu/Planar-v0", preset="prototype", setpoint=SP, rate=200.0, ticks_per_step=1)
    assert env.observation_space == sim.observation_space and env.action_space == sim.action_space
    try:
        policy = envs.ControllerPolicy(env.unwrapped, "idapbc", IDAPBC)
        obs, info = env.reset(seed=0)
        emu = env.unwrapped._emu
        assert info["settled"] and emu.armed
        thetas, rewards, actions = [], [], []
        while True:
            actions.append(policy(obs)[0])
            obs, r, term, trunc, info = env.step(actions[-1:])
            thetas.append(info["theta"])
            rewards.append(r)
            if term or trunc:
                break
        assert trunc and not term, info.get("reason")
        assert not emu.armed and emu.servo_us[0] == 750  # the episode's end disarmed the device
        tail = np.array(thetas[-400:])  # the last 2 s at 200 Hz
        assert abs(tail.mean() - SP) < 0.2 * SP
        assert np.mean(rewards[-400:]) > np.mean(rewards[:100])  # tracking improved over the episode
        first = info["run_id"]

        # the next episode opens the valve fully: the host's soft limit (TRIP) disarms, the episode ends
        obs, info = env.reset(seed=1)
        assert info["run_id"] != first and emu.armed
        while True:
            obs, r, term, trunc, info = env.step(env.action_space.high)
            if term or trunc:
                break
        assert term and not trunc and "pressure limit" in info["reason"]
        assert not emu.armed and env.observation_space.contains(obs)
        tripped = info["run_id"]
    finally:
        env.close()
    store = Store.open_direct(str(tmp_path / "experiments.db"))
    run = store.get_run(first)
    assert run["status"] == "completed" and run["rig"] == "emulator" and run["scenario"] == "gym"
    assert run["controller"] == "idapbc" and run["ticks"] == 1600 == store.sample_count(first)  # the policy's law
    assert "policy:ControllerPolicy" in run["tags"] and run["gains"] == dict(policy.controller.gains)
    assert run["rig_info"]["kind"] == "serial" and run["rig_info"]["device"]["protocol"] == 1
    rows = store.samples(first, ["t", "theta_ref", "u1"])
    np.testing.assert_allclose(rows[:, 0], np.arange(1600) / 200.0, atol=1e-12)
    assert np.all(rows[:, 1] == SP)
    np.testing.assert_allclose(rows[:, 2], actions, rtol=0, atol=1e-12)  # the valve opening the policy chose
    bad = store.get_run(tripped)
    assert bad["status"] == "aborted" and "pressure limit" in bad["error"]
    kinds = [e["kind"] for e in store.events(tripped)]
    assert kinds[0] == "start" and "fault" in kinds and kinds[-1] == "end"


@pytest.mark.realtime
def test_the_watchdog_ends_an_episode_whose_agent_stalls_and_close_disarms(tmp_path):
    # the emulator runs in a process of its own (as the server's emulator rig): 250 ms, the server's emulator
    # watchdog, so that a loaded machine's scheduling is not a stall; the agent below stalls for 1 s
    env = make(tmp_path, residual="idapbc", gains=IDAPBC, setpoint=SP, max_seconds=30.0,
               emulator=dict(watchdog_ms=250, seed=3))
    try:
        obs, info = env.reset(seed=0)
        emu = env.unwrapped._emu
        for _ in range(20):
            obs, r, term, trunc, info = env.step(np.zeros(1))
            assert not (term or trunc), info.get("reason")
        assert emu.armed
        time.sleep(1.0)  # the agent thinks for longer than the device's watchdog period
        obs, r, term, trunc, info = env.step(np.zeros(1))
        assert term and "watchdog" in info["reason"]
        assert not emu.armed
        stalled = info["run_id"]
        # close in the middle of an episode: the device is disarmed and the run marked stopped
        obs, info = env.reset(seed=1)
        for _ in range(5):
            *_, term, trunc, step_info = env.step(np.zeros(1))
            assert not (term or trunc), step_info.get("reason")
        assert emu.armed
        running = info["run_id"]
        env.close()
        assert not emu.armed
    finally:
        env.close()
    store = Store.open_direct(str(tmp_path / "experiments.db"))
    assert store.get_run(stalled)["status"] == "aborted"
    assert store.get_run(running)["status"] == "stopped"
    assert store.get_run(running)["controller"] == "idapbc" and store.get_run(running)["gains"]["ki"] == 80.0


@pytest.mark.parametrize("kwargs, match", [
    (dict(privileged=True), "privileged: a rig measures no joint state"),
    (dict(randomize="k=0.2"), "randomize"),
    (dict(rig="robot"), "rig: must be emulator or serial"),
    (dict(rig="serial"), "rig_config"),
    (dict(pressure_limit=3.5), "pressure_limit: 3.5 bar is above the rig's soft limit"),
    (dict(rate=2000.0), "rate: 2000 Hz is above the rig's max_rate"),
    (dict(colour="red"), "colour: unknown option"),
])
def test_bad_rig_options_are_refused_before_anything_opens(tmp_path, kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("softpneu/Rig-v0", db=str(tmp_path / "x.db"), **{"setpoint": SP, **kwargs})
    assert not (tmp_path / "x.db").exists()
