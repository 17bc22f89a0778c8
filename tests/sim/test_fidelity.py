"""Fidelity to the study: its best controllers still climb the gradient in our model.

The controllers are the three best evolved ones of the GECCO 2022 study "Environment induced
emergence of collective behaviour in evolving swarms with limited sensing" (F. van Diggelen,
J. Luo, T. A. Karaguzel, N. Cambier, E. Ferrante, A. E. Eiben), from the published results of
its code base (branch GECCO_2022, DATA/DE-results; fixture `best_controllers`, see
tests/fixtures/README.md).
They were evolved in Isaac Gym; evaluated in an independent kinematic model of docs/model.md they
scored about 0.52 (10 m), 0.57 (30 m) and 0.32 (45 m, sd 0.13) over 12 fresh spawns, against
about 0.2 for random genomes (docs/model.md, introduction). This model must reproduce that picture.

Each evaluation is 600 s of 14 robots in the controller's own arena, 16 fresh spawns (held-out
re-test seeds, purpose 4, not the evolution's). With these spawns this model gives means of
0.51 / 0.57 / 0.34 (sd 0.03 / 0.04 / 0.10) and 0.19 - 0.20 for 16 random genomes U(-2, 2) with
random reservoirs U(-1, 1); the thresholds below sit several standard errors away from both.
"""

from __future__ import annotations

import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm.sim import seeds as seedlib

EXPERIMENT = 2022
SPAWNS = 16
RETEST = seedlib.PURPOSES["retest"]

# arena: (band for the best controller's mean fitness, margin it must keep above random genomes)
EXPECTED = {
    10.0: ((0.40, 0.62), 0.15),  # independent model: 0.52
    30.0: ((0.45, 0.68), 0.15),  # independent model: 0.57
    45.0: ((0.20, 0.50), 0.05),  # independent model: 0.32, widely spread (sd 0.13)
}


def fresh_seeds(run: int) -> np.ndarray:
    """(SPAWNS, 1) held-out spawn seeds."""
    return seedlib.spawn_seeds(EXPERIMENT, RETEST, [run], 0, SPAWNS, 1)[0]


@pytest.fixture(scope="module")
def scores(best_controllers):
    """arena -> (best controller's fitness per spawn, random genomes' fitness), (SPAWNS,) each."""
    out = {}
    rng = np.random.default_rng(EXPERIMENT)
    for L, (genome, w_hidden, _) in sorted(best_controllers.items()):
        cfg = ts.SimConfig(arena_size=L)
        best = ts.evaluate(cfg, np.tile(genome, (SPAWNS, 1)), w_hidden, fresh_seeds(0),
                           reduce=None)[:, 0]  # fmt: skip
        genomes = rng.uniform(-2.0, 2.0, (SPAWNS, 18))
        reservoirs = rng.uniform(-1.0, 1.0, (SPAWNS, 9, 9))
        rand = ts.evaluate(cfg, genomes, reservoirs, fresh_seeds(1), reduce=None)[:, 0]
        out[L] = (best, rand)
    return out


def test_fixture_holds_the_three_controllers(best_controllers):
    assert sorted(best_controllers) == [10.0, 30.0, 45.0]
    for genome, w_hidden, fitness in best_controllers.values():
        assert genome.shape == (18,) and w_hidden.shape == (9, 9)
        assert np.all(np.abs(genome) <= 10.0) and np.all(np.abs(w_hidden) <= 1.0)
        assert 0.0 < fitness < 1.0


@pytest.mark.parametrize("L", sorted(EXPECTED))
def test_best_controller_beats_random_genomes(scores, L):
    best, rand = scores[L]
    (lo, hi), margin = EXPECTED[L]
    assert np.all((best >= 0) & (best <= 1)) and np.all((rand >= 0) & (rand <= 1))
    assert lo <= best.mean() <= hi, best.mean()
    assert best.mean() > rand.mean() + margin, (best.mean(), rand.mean())
    assert 0.1 < rand.mean() < 0.3  # random genomes: about 0.2


def test_retest_below_fitness_during_evolution(scores, best_controllers):
    """The fitness during evolution was the best over 2500 candidates of a minimum over two noisy
    spawns, so a re-test on fresh spawns scores lower on average (selection bias), not higher."""
    for L, (_, _, during) in best_controllers.items():
        assert scores[L][0].mean() < during + 0.05, (L, scores[L][0].mean(), during)


def test_largest_arena_is_hardest(scores):
    means = {L: scores[L][0].mean() for L in scores}
    assert means[45.0] < min(means[10.0], means[30.0]) - 0.05, means
