"""examples/learn_through_env.py (docs/envs.md): the ES through the vector env runs, both
learners see the same spawns, and the reservoir's fitness through the batched evaluator equals
its fitness stepped through the env with the controller's own commands."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import gymnasium
import numpy as np

import taichi_swarm as ts
from taichi_swarm.envs import ENV_ID

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "learn_through_env.py"


def load():
    spec = importlib.util.spec_from_file_location("learn_through_env", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_example_writes_both_curves(tmp_path):
    mod = load()
    result = mod.main(["--generations", "2", "--pairs", "2", "--duration", "2", "--robots", "5",
                       "--out", str(tmp_path)])  # fmt: skip
    data = json.loads((tmp_path / "curves.json").read_text())
    assert set(data["curves"]) == set(result["curves"]) and len(data["curves"]) == 2
    for c in data["curves"].values():
        assert len(c["mean"]) == len(c["centre"]) == 2 and all(0 < f < 1 for f in c["mean"])
    assert (tmp_path / "curves.png").stat().st_size > 10_000


def test_the_envs_spawns_are_the_evaluators():
    """A reservoir controller's mean reward through the env, driven by its own commands,
    equals its fitness from `evaluate` on the same seeds (the two roads of the example)."""
    mod = load()
    cfg = ts.SimConfig(n_robots=5, arena_size=10.0, duration=2.0)
    rng = np.random.default_rng(3)
    genomes, w = rng.uniform(-1, 1, (2, 18)), rng.uniform(-1, 1, (9, 9))
    expect = mod.reservoir_fitness(cfg, w, genomes, 2, 500)
    envs = gymnasium.make_vec(ENV_ID, num_envs=4, config=cfg)
    envs.reset(seed=500)
    sim = envs.unwrapped.batch.sim
    sim.set_controllers(np.repeat(genomes, 2, axis=0), w)
    total = np.zeros(4)
    for _ in range(cfg.n_periods):
        _, reward, *_ = envs.step(sim.actions())
        total += reward
    np.testing.assert_allclose((total / cfg.n_periods).reshape(2, 2).mean(axis=1), expect,
                               rtol=1e-5)  # fmt: skip
