"""The PettingZoo parallel environment (envs/parallel.py; docs/envs.md): PettingZoo's own API
test, each agent's reward its own field value (the swarm's mean is the vector env's reward),
failed robots leaving `agents` while they stay in the arena, and the truncation."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import taichi_swarm as ts
from taichi_swarm import envs
from taichi_swarm.sim import landscapes

SETTINGS = {"n_robots": 6, "arena_size": 10.0, "duration": 2.0}
FAILING = {**SETTINGS, "failures": {"fraction": 0.5, "time": 0.5}}  # 3 robots stop at period 5


@pytest.mark.parametrize("settings", [SETTINGS, FAILING], ids=["plain", "failures"])
def test_passes_pettingzoos_parallel_api_test(settings):
    parallel_api_test(envs.parallel_env(**settings), num_cycles=60)


def test_agents_and_spaces():
    env = envs.parallel_env(**SETTINGS)
    obs, infos = env.reset(seed=4)
    assert env.agents == env.possible_agents == [f"robot_{i}" for i in range(6)]
    assert set(obs) == set(infos) == set(env.agents)
    assert env.observation_space("robot_0").shape == (9,)
    assert env.action_space("robot_5").shape == (2,)
    sim = ts.Simulator(ts.SimConfig(**SETTINGS), 1)
    sim.reset(np.array([4]))
    np.testing.assert_array_equal(np.stack([obs[a] for a in env.agents]), sim.observe()[0])
    assert env.state().shape == (6, 3)


def test_each_agent_is_rewarded_with_its_own_field_value():
    cfg = ts.SimConfig(**SETTINGS)
    grid = landscapes.field_grid(cfg)
    env = envs.parallel_env(**SETTINGS)
    env.reset(seed=8)
    rng = np.random.default_rng(0)
    for _ in range(5):
        pos = env.state()[:, :2]
        own = landscapes.sample(cfg, grid, pos) / cfg.field_max
        _, rewards, *_ = env.step({a: rng.uniform(-0.1, 0.1, 2) for a in env.agents})
        np.testing.assert_allclose([rewards[a] for a in env.possible_agents], own, rtol=1e-5)


def test_failed_robots_leave_agents_and_stay_where_they_stopped():
    env = envs.parallel_env(**FAILING)
    env.reset(seed=2)
    go = {a: np.array([0.1, 0.3], np.float32) for a in env.possible_agents}
    for k in range(5):
        _, _, term, trunc, _ = env.step({a: go[a] for a in env.agents})
        assert not any(trunc.values())
        assert any(term.values()) == (k == 4)  # they fail in period 5: terminated after period 4
    failed = [a for a in env.possible_agents if a not in env.agents]
    assert len(failed) == 3 and len(env.agents) == 3
    where = env.state()[[env.possible_agents.index(a) for a in failed], :2]
    steps = 5
    while env.agents:
        _, rewards, term, trunc, _ = env.step({a: go[a] for a in env.agents})
        assert set(rewards) <= set(env.possible_agents) - set(failed)
        steps += 1
    index = [env.possible_agents.index(a) for a in failed]
    # stopped, bar the pushes of the others
    np.testing.assert_allclose(env.state()[index, :2], where, atol=0.02)
    assert steps == 20 and all(trunc.values())  # the live ones truncate at the duration


def test_another_task_rewards_every_agent_with_the_swarms_term():
    env = envs.parallel_env(**SETTINGS, task={"field": 1.0, "dispersion": -0.1})
    env.reset(seed=1)
    _, rewards, *_ = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert len(set(rewards.values())) == 1


def test_count_failed_keeps_its_meaning_for_the_swarms_reward():
    """With count_failed = false the swarm's reward (the vector env's) is the mean of the working
    robots' own rewards; with the default (true) the mean over all N, failed ones included."""
    import gymnasium

    from taichi_swarm.envs import ENV_ID

    for count in (False, True):
        settings = {**SETTINGS, "failures": {**FAILING["failures"], "count_failed": count}}
        env = envs.parallel_env(**settings)
        vec = gymnasium.make_vec(ENV_ID, num_envs=1, **settings)
        env.reset(seed=5)
        vec.reset(seed=5)
        go = np.array([0.08, 0.2], np.float32)
        cfg = ts.SimConfig(**settings)
        grid = landscapes.field_grid(cfg)
        for k in range(12):
            every = landscapes.sample(cfg, grid, env.state()[:, :2]).mean() / cfg.field_max
            _, rewards, *_ = env.step({a: go for a in env.agents})
            _, swarm, *_ = vec.step(np.broadcast_to(go, (1, 6, 2)).copy())
            assert len(rewards) == (6 if k < 5 else 3)  # the failed ones left after period 4
            working = np.mean(list(rewards.values()))
            np.testing.assert_allclose(swarm[0], every if count else working, rtol=1e-5)
