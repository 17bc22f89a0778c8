"""The shared ask/tell shape (study/optimisers/base.py): the registry, DE behind it bit for bit,
the `[optimiser]` table and `aggregate` of an experiment, and the repetition MAP-Elites takes its
descriptors from."""

from __future__ import annotations

import json

import numpy as np
import pytest

from taichi_swarm.sim.seeds import de_generator
from taichi_swarm.study.evolve import aggregate, median_repetition
from taichi_swarm.study.experiment import ExperimentConfig
from taichi_swarm.study.optimisers import base
from taichi_swarm.study.optimisers.cmaes import CMAES, CMAESConfig
from taichi_swarm.study.optimisers.de import DEConfig, DEOptimiser, DifferentialEvolution


def fake(x: np.ndarray) -> np.ndarray:
    return -((x - 0.25) ** 2).sum(-1)


@pytest.mark.parametrize("variant", ["original", "rand1bin", "paper"])
def test_de_behind_the_shared_shape_is_de_bit_for_bit(variant):
    c = DEConfig(population=5, generations=4, n_genes=3, variant=variant)
    de = DifferentialEvolution(c, 2)
    state = de.init([de_generator(1, k) for k in range(2)])
    opt = base.make("de", c, 2, 3)
    assert isinstance(opt, DEOptimiser)
    opt.start([de_generator(1, k) for k in range(2)])
    for _ in range(4):
        x, state = de.ask(state)
        y = opt.ask()
        np.testing.assert_array_equal(x, y)
        state = de.tell(state, x, fake(x))
        opt.tell(y, fake(y))
        for k in range(2):
            np.testing.assert_array_equal(opt.row(k)["population"], state.population[k])
            assert opt.status(k) == state.rng_states[k]
    np.testing.assert_array_equal(opt.best_genome, state.best_genome)
    assert opt.generation == 4


def test_registry_and_its_errors():
    assert base.OPTIMISERS[:2] == ("de", "cmaes")
    assert isinstance(base.make("cmaes", CMAESConfig(), 1, 18), CMAES)
    with pytest.raises(ValueError, match="optimiser.name: expected one of de, cmaes"):
        base.config_from_table({"name": "nelder_mead"})
    with pytest.raises(ValueError, match=r"^optimiser.name: missing; expected one of de, cmaes, "
                       r"map_elites \(for DE a \[de\] table alone will do\)$"):  # fmt: skip
        ExperimentConfig.from_dict({"optimiser": {"population": 30, "sigma0": 0.5}})
    with pytest.raises(ValueError, match=r"de.n_genes: expected the model's genome size 36"):
        base.make("de", DEConfig(), 1, 36)


def test_de_experiments_keep_their_keys_and_optimiser_de_is_de():
    exp = ExperimentConfig.from_dict({"de": {"population": 7}})
    assert set(exp.to_dict()) == {"name", "seed", "arenas", "runs", "repetitions",
                                  "retest_repetitions", "arch", "sim", "de"}  # fmt: skip
    same = ExperimentConfig.from_dict({"optimiser": {"name": "de", "population": 7}})
    assert same == exp and same.to_json() == exp.to_json()
    assert exp.optimiser_name == "de" and exp.population == 7 and exp.n_genes == 18
    with pytest.raises(ValueError, match=r"optimiser: \[de\] and \[optimiser\] exclude"):
        ExperimentConfig.from_dict({"de": {}, "optimiser": {"name": "cmaes"}})
    with pytest.raises(ValueError, match="optimiser.F: expected a number > 0"):
        ExperimentConfig.from_dict({"optimiser": {"name": "de", "F": -1.0}})


def test_cmaes_experiment_round_trip_and_flags():
    exp = ExperimentConfig.from_dict({"aggregate": "median", "optimiser": {"name": "cmaes"}})
    assert exp.optimiser_name == "cmaes" and exp.population == 30 and exp.generations == 100
    d = json.loads(exp.to_json())
    assert d["optimiser"]["name"] == "cmaes" and d["aggregate"] == "median" and "de" not in d
    assert ExperimentConfig.from_json(exp.to_json()) == exp
    small = exp.with_overrides(population=8, generations=3)
    assert small.optimiser == CMAESConfig(population=8, generations=3) and small.de == exp.de
    with pytest.raises(ValueError, match="optimiser.population: expected an integer >= 2"):
        exp.with_overrides(population=1)
    assert exp.simulators()[0][1] == exp.runs * 30 * exp.repetitions


def test_runs_homo_toml():
    exp = ExperimentConfig.from_toml("runs/homo.toml")
    assert (exp.optimiser_name, exp.aggregate, exp.runs, exp.repetitions) == (
        "cmaes", "median", 10, 3)  # fmt: skip
    assert exp.optimiser == CMAESConfig(population=30, generations=100)
    cfg = exp.sim_config(30.0)
    assert (exp.arenas, cfg.n_robots, cfg.duration, cfg.walls) == ((30.0,), 20, 600.0, False)
    assert cfg.spawn_box_side == pytest.approx(3.0, abs=1e-12)
    paper = ExperimentConfig.from_toml("runs/paper.toml").sim
    for key in ("wheel_efficiency", "body_wheel_base", "contact_friction"):
        assert exp.sim[key] == paper[key]


def test_aggregate_options():
    fit = np.array([[[0.3, 0.1, 0.2], [0.5, 0.5, 0.4]]])  # (R=1, P=2, 3 repetitions)
    np.testing.assert_array_equal(aggregate(fit, "min"), [[0.1, 0.4]])
    np.testing.assert_array_equal(aggregate(fit, "median"), [[0.2, 0.5]])
    np.testing.assert_allclose(aggregate(fit, "mean"), [[0.2, 1.4 / 3]], rtol=1e-15)
    np.testing.assert_array_equal(aggregate(fit, "min"), fit.min(axis=2))  # the study's, exactly
    with pytest.raises(ValueError, match="aggregate: expected one of min, median, mean"):
        aggregate(fit, "max")
    with pytest.raises(ValueError, match="aggregate: expected one of min, median, mean"):
        ExperimentConfig(aggregate="max")


def test_median_repetition_first_on_ties():
    rows = [[0.3, 0.1, 0.2], [0.5, 0.5, 0.4], [0.125, 0.75, 0.25, 1.0], [0.2, 0.2, 0.2]]
    # even R: the median 0.5 is as close to 0.75 as to 0.25 -> the first of them
    got = [int(median_repetition(np.array(row))) for row in rows]
    assert got == [2, 0, 1, 0]
    np.testing.assert_array_equal(median_repetition(np.array([rows[0], rows[1]])), [2, 0])
