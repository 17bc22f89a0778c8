"""The Gymnasium environments (envs/vector.py, envs/single.py, envs/batch.py; docs/envs.md): the
vector env's contract (spaces, shapes, dtypes, seeding, rewards against a NumPy oracle,
truncation, next-step autoreset, masked resets, rendering), Gymnasium's own checker on the
single-swarm env, and the registration on import."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm.config import FieldError
from taichi_swarm.envs import ENV_ID
from taichi_swarm.sim import landscapes

SETTINGS = {"n_robots": 6, "arena_size": 10.0, "duration": 1.0}  # 10 periods an episode
S = 5


@pytest.fixture(scope="module")
def envs():
    return gymnasium.make_vec(ENV_ID, num_envs=S, render_mode="rgb_array", **SETTINGS)


def spawn_obs(seeds_) -> np.ndarray:
    sim = ts.Simulator(ts.SimConfig(**SETTINGS), len(seeds_))
    sim.reset(np.asarray(seeds_))
    return sim.observe()


def commands(envs, k: int) -> np.ndarray:
    return np.random.default_rng(k).uniform(envs.action_space.low, envs.action_space.high
                                            ).astype(np.float32)  # fmt: skip


def test_spaces_shapes_and_dtypes(envs):
    from taichi_swarm.envs.vector import FieldClimbVectorEnv

    assert isinstance(envs, FieldClimbVectorEnv) and envs.num_envs == S
    assert envs.single_observation_space.shape == (6, 9)
    assert envs.single_action_space.shape == (6, 2)
    assert envs.observation_space.shape == (S, 6, 9) and envs.action_space.shape == (S, 6, 2)
    np.testing.assert_allclose(envs.single_action_space.high[0], [0.1, 0.6283], rtol=1e-6)
    assert envs.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
    obs, infos = envs.reset(seed=3)
    assert obs.dtype == np.float32 and obs.shape == (S, 6, 9) and isinstance(infos, dict)
    assert envs.observation_space.contains(obs)
    obs, rew, term, trunc, infos = envs.step(commands(envs, 0))
    assert obs.dtype == np.float32 and envs.observation_space.contains(obs)
    assert rew.shape == term.shape == trunc.shape == (S,)
    assert rew.dtype == np.float64 and term.dtype == trunc.dtype == np.bool_


def test_reset_seed_gives_swarm_i_the_spawn_of_seed_plus_i(envs):
    obs, _ = envs.reset(seed=11)
    np.testing.assert_array_equal(obs, spawn_obs(11 + np.arange(S)))
    again, _ = envs.reset(seed=11)
    np.testing.assert_array_equal(again, obs)
    assert not np.array_equal(obs[0], obs[1])


def test_rewards_are_the_field_at_the_sensed_state_and_truncation_at_the_duration(envs):
    """reward_k = mean_n G(p_n) / field_max at s_k, the NumPy oracle; 10 periods an episode."""
    cfg = ts.SimConfig(**SETTINGS)
    grid = landscapes.field_grid(cfg)
    envs.reset(seed=20)
    for k in range(10):
        pos, _ = envs.unwrapped.batch.sim.get_state()
        expect = landscapes.sample(cfg, grid, pos).mean(axis=1) / cfg.field_max
        _, rew, term, trunc, _ = envs.step(commands(envs, k))
        np.testing.assert_allclose(rew, expect, rtol=1e-5)
        assert not term.any()
        assert trunc.all() == (k == 9) and trunc.any() == (k == 9)


def test_next_step_autoreset_takes_each_swarms_next_seed(envs):
    envs.reset(seed=40)
    for k in range(10):
        envs.step(commands(envs, k))
    obs, rew, term, trunc, _ = envs.step(commands(envs, 99))  # the autoreset step
    np.testing.assert_array_equal(rew, 0.0)
    assert not term.any() and not trunc.any()
    np.testing.assert_array_equal(obs, spawn_obs(40 + np.arange(S) + S))  # episode 1: s + i + S
    _, rew, _, trunc, _ = envs.step(commands(envs, 0))
    assert (rew > 0).all() and not trunc.any()


def test_masked_reset_resets_only_the_masked_swarms(envs):
    obs0, _ = envs.reset(seed=60)
    for k in range(3):
        obs, *_ = envs.step(commands(envs, k))
    mask = np.array([True, False, True, False, False])
    after, _ = envs.reset(options={"reset_mask": mask})
    np.testing.assert_array_equal(after[~mask], obs[~mask])  # the others go on
    np.testing.assert_array_equal(after[mask], spawn_obs(60 + np.arange(S) + S)[mask])
    assert not np.array_equal(after[mask], obs0[mask])
    t = envs.unwrapped.batch.t
    assert list(t) == [0, 3, 0, 3, 3]
    for _ in range(7):  # the unmasked swarms truncate at their own 10th period
        *_, trunc, _ = envs.step(commands(envs, 0))
    assert list(trunc) == [False, True, False, True, True]
    obs, rew, _, trunc, _ = envs.step(commands(envs, 0))
    assert list(rew == 0) == [False, True, False, True, True] and not trunc.any()


@pytest.mark.parametrize(
    "options, message",
    [({"reset_mask": np.ones(3, bool)}, "options.reset_mask: expected a bool array of shape (5,)"),
     ({"mask": 1}, "options: expected a dict with at most the key 'reset_mask'")],
)  # fmt: skip
def test_bad_reset_options_name_the_field(envs, options, message):
    envs.reset(seed=1)
    with pytest.raises(FieldError) as err:
        envs.reset(options=options)
    assert str(err.value).startswith(message)


def test_a_partial_reset_is_refused_where_the_model_has_one_clock():
    envs = gymnasium.make_vec(ENV_ID, num_envs=2, noise={"distance_sigma": 0.01}, **SETTINGS)
    envs.reset(seed=1)
    with pytest.raises(FieldError, match=r"^options.reset_mask: a model with \[sim.noise\] has "
                       "one clock"):  # fmt: skip
        envs.reset(options={"reset_mask": np.array([True, False])})
    assert np.isinf(envs.single_observation_space.high).all()  # noisy readings: unbounded


def test_render_tiles_up_to_16_swarms():
    envs = gymnasium.make_vec(ENV_ID, num_envs=20, render_mode="rgb_array", **SETTINGS)
    envs.reset(seed=0)
    frame = envs.render()
    assert frame.shape == (640, 640, 3) and frame.dtype == np.uint8  # 4 x 4 tiles of 160
    assert (frame == 255).all(axis=-1).sum() >= 16 * 6 * 4  # white robots on every tile
    small = gymnasium.make_vec(ENV_ID, num_envs=3, render_mode="rgb_array", **SETTINGS)
    small.reset(seed=0)
    assert small.render().shape == (320, 320, 3)  # 2 x 2, one tile black
    assert gymnasium.make_vec(ENV_ID, num_envs=1, **SETTINGS).render() is None


def test_the_single_swarm_env_passes_gymnasiums_checker():
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make(ENV_ID, render_mode="rgb_array", **SETTINGS)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning of the checker either
        check_env(env.unwrapped)
    obs, _ = env.reset(seed=7)
    np.testing.assert_array_equal(obs, spawn_obs([7])[0])
    for _ in range(9):
        *_, trunc, _ = env.step(env.action_space.sample())
        assert not trunc
    *_, reward, _, trunc, _ = env.step(env.action_space.sample())
    assert trunc and isinstance(reward, float)


@pytest.mark.parametrize(
    "kwargs, message",
    [({"num_envs": 0}, "num_envs: expected an integer >= 1, got 0"),
     ({"num_envs": 1, "n_robot": 5}, "config: unknown key(s) n_robot; accepted: "),
     ({"num_envs": 1, "render_mode": "human"}, "render_mode: expected None or 'rgb_array'")],
)  # fmt: skip
def test_bad_settings_are_one_line_errors(kwargs, message):
    with pytest.raises(ValueError) as err:
        gymnasium.make_vec(ENV_ID, **kwargs)
    assert str(err.value).startswith(message)


def test_wrong_actions_name_the_field(envs):
    envs.reset(seed=1)
    with pytest.raises(FieldError, match=r"^actions: expected an array of shape \(5, 6, 2\)"):
        envs.step(np.zeros((5, 6)))


def test_importing_the_package_registers_the_id_without_importing_gymnasium():
    code = ("import sys, taichi_swarm; assert 'gymnasium' not in sys.modules; "
            "assert 'taichi' not in sys.modules; import gymnasium; "
            f"assert {ENV_ID!r} in gymnasium.registry; print('ok')")  # fmt: skip
    probed = (
        "import importlib.util, taichi_swarm; importlib.util.find_spec('gymnasium'); "
        f"import gymnasium; assert {ENV_ID!r} in gymnasium.registry; print('ok')"
    )
    first = ("import gymnasium, taichi_swarm; "
             f"assert {ENV_ID!r} in gymnasium.registry; print('ok')")  # fmt: skip
    for c in (code, probed, first):
        proc = subprocess.run([sys.executable, "-c", c], capture_output=True, text=True)
        assert proc.stdout.strip() == "ok", proc.stderr[-2000:]
