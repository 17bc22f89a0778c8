"""DE (docs/model.md §7): draw order, convergence, selection, bounds, determinism, resume."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from taichi_swarm.study.optimisers.de import VARIANTS, DEConfig, DEState, DifferentialEvolution


def sphere(x: np.ndarray) -> np.ndarray:
    return (x**2).sum(-1)


def rastrigin(x: np.ndarray) -> np.ndarray:
    return 10.0 * x.shape[-1] + (x**2 - 10.0 * np.cos(2.0 * np.pi * x)).sum(-1)


def rngs(seeds) -> list[np.random.Generator]:
    return [np.random.default_rng(s) for s in seeds]


def minimise(f, config: DEConfig, seeds, history: list | None = None) -> DEState:
    """Run DE to completion on f (maximising -f); optionally record each told state."""
    de = DifferentialEvolution(config, len(seeds))
    state = de.init(rngs(seeds))
    while not de.done(state):
        x, state = de.ask(state)
        state = de.tell(state, x, -f(x))
        if history is not None:
            history.append(state)
    return state


def box(**kw) -> DEConfig:
    kw = {"n_genes": 10, "lower": -5.12, "upper": 5.12, "init_low": -5.12, "init_high": 5.12} | kw
    return DEConfig(**kw)


def fake(x: np.ndarray) -> np.ndarray:
    """A fixed fitness of 3 genes, (..., 3) -> (...): products and differences only, so it is
    the same bit for bit on a row or on a batch (a sum's order could differ)."""
    a, b, c = x[..., 0] - 0.5, x[..., 1] + 0.25, x[..., 2]
    return x[..., 0] * x[..., 1] - a * a - b * b - c * c


# The small golden DE: 2 runs (generators from SeedSequence(2022).spawn(2)), P = 5, n = 3,
# clipping at +-2.5 (some trials hit it), fitness `fake`.
SMALL = {"population": 5, "n_genes": 3, "F": 0.8, "CR": 0.5, "lower": -2.5, "upper": 2.5}


def small(variant: str, generations: int) -> DEConfig:
    return DEConfig(**SMALL, generations=generations, variant=variant)


def small_rngs() -> list[np.random.Generator]:
    return [np.random.default_rng(s) for s in np.random.SeedSequence(2022).spawn(2)]


def run_all(config: DEConfig, f, gens) -> tuple[list[np.ndarray], list[DEState]]:
    """Every ask (R, P, n) and every told state of a DE run to completion."""
    de = DifferentialEvolution(config, len(gens))
    state = de.init(gens)
    asks, told = [], []
    while not de.done(state):
        x, state = de.ask(state)
        state = de.tell(state, x, f(x))
        asks.append(x)
        told.append(state)
    return asks, told


def study_loop(rng: np.random.Generator, f, c: DEConfig, select_first: bool = False):
    """The study's DE for one run in plain Python, target by target: the oracle of "original".

    Returns the candidates asked in every generation (G, P, n), the final population (P, n)
    and fitness (P,), and the best fitness of every evaluated candidate. select_first: select
    every target before building any trial (rand1bin's pool, with this order's draws).
    """
    P, n = c.population, c.n_genes
    x = [list(row) for row in rng.uniform(c.init_low, c.init_high, size=(P, n))]
    trials = [row[:] for row in x]  # generation 0 evaluates the initial population
    asks = [trials]
    trial_fitness = [float(f(np.array(t))) for t in trials]
    fx = trial_fitness[:]
    best = max(trial_fitness)

    def select(i: int) -> None:
        if trial_fitness[i] > fx[i]:
            x[i], fx[i] = trials[i], trial_fitness[i]

    for _ in range(1, c.generations):
        if select_first:
            for i in range(P):
                select(i)
        new = []
        for i in range(P):
            if not select_first:
                select(i)  # x[j] is selected for j <= i, not yet for j > i
            k = rng.choice(P - 1, size=3, replace=False)
            r0, r1, r2 = (int(v) + (int(v) >= i) for v in k)
            assert len({r0, r1, r2, i}) == 4
            mask = rng.random(n) < c.CR
            j_rand = int(rng.integers(0, n))
            trial = []
            for j in range(n):
                if mask[j] or j == j_rand:
                    v = x[r0][j] + c.F * (x[r1][j] - x[r2][j])
                else:
                    v = x[i][j]
                trial.append(min(max(v, c.lower), c.upper))
            new.append(trial)
        trials = new
        asks.append(trials)
        trial_fitness = [float(f(np.array(t))) for t in trials]
        best = max(best, *trial_fitness)
    for i in range(P):  # the final selection pass
        select(i)
    return np.array(asks), np.array(x), np.array(fx), best


# Golden values: they pin the draw order documented in taichi_swarm/study/optimisers/de.py.
# Seed 1234, 2 runs (generators from SeedSequence(1234).spawn(2)), P = 6, n = 5, generation 0
# told with -sphere; first 4 genes of trials 0 and 5 of each run in generation 1. "rand1bin"'s
# values were recorded when it was called "original" (before the study's in-loop order).
GOLDEN = {
    "original": {
        (0, 0): [0.117383576399, 0.134693528132, -0.316455237316, 0.283753699716],
        (0, 5): [0.427228174291, 0.922283750037, 0.815063106083, -1.113252092542],
        (1, 0): [-0.122542250327, 0.37819358967, -0.732828403227, 0.467265220621],
        (1, 5): [-2.872864846616, -2.782656389489, 1.360277185743, 1.673895834402],
    },
    "rand1bin": {
        (0, 0): [-0.567685657991, 0.134693528132, -0.316455237316, 0.283753699716],
        (0, 5): [1.187625885818, -0.194478333488, 0.219023409389, 0.892664482459],
        (1, 0): [-0.122542250327, -0.497096887189, -0.732828403227, 0.467265220621],
        (1, 5): [1.308897124933, 1.957779686812, 0.841081118702, 2.404483461622],
    },
    "paper": {
        (0, 0): [-0.567685657991, 0.134693528132, -0.316455237316, 0.283753699716],
        (0, 5): [1.324510745389, 2.212946816471, -2.615241604303, -0.087608440081],
        (1, 0): [1.897262937795, 0.786836848644, 0.450997289908, -0.435630223015],
        (1, 5): [1.870907603892, 1.929669526406, 1.857104240625, 0.811102251169],
    },
}
GOLDEN_INIT = [0.117383576399, -1.067530922192, 1.042802257002, 1.976208833001]


@pytest.mark.parametrize("variant", VARIANTS)
def test_golden_first_trials(variant):
    de = DifferentialEvolution(DEConfig(population=6, n_genes=5, variant=variant), 2)
    state = de.init([np.random.default_rng(s) for s in np.random.SeedSequence(1234).spawn(2)])
    x, state = de.ask(state)
    np.testing.assert_allclose(x[0, 0, :4], GOLDEN_INIT, rtol=0, atol=1e-12)
    state = de.tell(state, x, -sphere(x))
    trials, _ = de.ask(state)
    for (run, i), genes in GOLDEN[variant].items():
        np.testing.assert_allclose(trials[run, i, :4], genes, rtol=0, atol=1e-12)


@pytest.mark.parametrize("variant", ["rand1bin", "paper"])
def test_trials_follow_documented_draw_order(variant):
    """An independent loop over the documented draws reproduces ask exactly (for "original",
    see test_original_is_the_study_loop)."""
    c = DEConfig(
        population=7,
        n_genes=6,
        F=0.8,
        CR=0.5,
        variant=variant,
        lower=-1.5,
        upper=1.5,
        init_low=-1.0,
        init_high=1.0,
    )
    de = DifferentialEvolution(c, 2)
    state = de.init(rngs([5, 6]))
    x, state = de.ask(state)
    state = de.tell(state, x, -sphere(x))
    trials, _ = de.ask(state)
    for k in range(2):
        rng = np.random.default_rng(k + 5)
        pop = rng.uniform(c.init_low, c.init_high, size=(c.population, c.n_genes))
        np.testing.assert_array_equal(pop, state.population[k])
        picks = []
        for i in range(c.population):
            if variant == "rand1bin":
                r = rng.choice(c.population - 1, size=3, replace=False)
                picks.append(r + (r >= i))
            else:
                picks.append(rng.choice(c.population, size=3, replace=False))
        mask = rng.random((c.population, c.n_genes)) < c.CR
        if variant == "rand1bin":
            j_rand = rng.integers(0, c.n_genes, size=c.population)
        for i, (a, b, d) in enumerate(picks):
            if variant == "rand1bin":
                assert len({a, b, d, i}) == 4
                m = mask[i].copy()
                m[j_rand[i]] = True
                other = pop[i]
            else:
                assert len({a, b, d}) == 3
                m, other = mask[i], pop[a]
            y = pop[a] + c.F * (pop[b] - pop[d])
            expected = np.clip(np.where(m, y, other), c.lower, c.upper)
            np.testing.assert_array_equal(trials[k, i], expected)


# "original" in the small golden DE (4 generations), as the study's loop computes it: literal
# trials (generation, run, target) -> genes, so that a change of draw order fails.
GOLDEN_STUDY = {
    (1, 0, 1): [1.6181858474956525, -1.29487820855167, -1.0224356070167997],
    (1, 0, 4): [-1.7122099239677215, 2.5, 2.5],
    (1, 1, 2): [-2.5, -0.23917714534003887, -1.0494018114584613],
    (2, 0, 3): [-2.3670522938122995, -2.2889487962179738, 0.6430706412491167],
}


def test_original_is_the_study_loop():
    """Every ask, the final population and the best so far equal the plain loop's, exactly."""
    config = small("original", generations=4)
    asks, told = run_all(config, fake, small_rngs())
    for k, rng in enumerate(small_rngs()):
        want, population, fitness, best = study_loop(rng, fake, config)
        assert np.array_equal(np.stack([x[k] for x in asks]), want)
        assert np.array_equal(told[-1].population[k], population)
        assert np.array_equal(told[-1].fitness[k], fitness)
        assert told[-1].best_fitness[k] == best
    for (g, k, i), genes in GOLDEN_STUDY.items():
        assert asks[g][k, i].tolist() == genes, (g, k, i)
    assert np.sum(np.abs(np.stack(asks)) == 2.5) > 0  # the clip is exercised


# "rand1bin" in the small golden DE (6 generations), recorded from "original" before the
# study's in-loop order came in (commit 7d69aa8): SHA-256 of every ask, then the final
# population, fitness and best fitness (float64 bytes, little-endian), and literal trials.
RAND1BIN_SHA256 = "cd3eafc768972ca4f4d392a6cbf938812b682a08e9c1920f0ac6b8e53992d5af"
GOLDEN_RAND1BIN = {
    (1, 0, 1): [-0.7986824727287171, 0.7299969296289746, 1.4940469782913373],
    (1, 0, 4): [1.41568228176448, -1.4585333863018763, -1.0992780247239673],
    (1, 1, 2): [0.30100007625483594, -0.23917714534003887, -1.361021227278261],
    (2, 0, 3): [-2.2042312362229337, -2.5, -2.5],
}


def test_rand1bin_is_the_former_original_bit_for_bit():
    asks, told = run_all(small("rand1bin", generations=6), fake, small_rngs())
    h = hashlib.sha256()
    for a in (*asks, told[-1].population, told[-1].fitness, told[-1].best_fitness):
        h.update(np.ascontiguousarray(a, dtype="<f8").tobytes())
    assert h.hexdigest() == RAND1BIN_SHA256
    for (g, k, i), genes in GOLDEN_RAND1BIN.items():
        assert asks[g][k, i].tolist() == genes, (g, k, i)


def test_original_and_rand1bin_where_they_differ():
    """Generation 0 is the same. From generation 1 on the draws come in another order, so the
    asks differ. With the same draws (the loop with every target selected first), generation 1
    still agrees: the pool before the first selection is the initial population, and so is the
    selected one. Later, trial i differs once a donor j > i, not yet selected in the loop, was
    replaced; never for the first difference's last target, whose donors are all below it."""
    config = small("original", generations=10)
    asks, told = run_all(config, fake, small_rngs())
    other, _ = run_all(small("rand1bin", generations=10), fake, small_rngs())
    assert np.array_equal(asks[0], other[0])
    assert all(not np.array_equal(asks[g], other[g]) for g in range(1, 10))
    assert np.array_equal(told[0].previous, told[0].population)
    first_differences = []
    for k, rng in enumerate(small_rngs()):
        in_loop, *_ = study_loop(rng, fake, config)
        first, *_ = study_loop(small_rngs()[k], fake, config, select_first=True)
        differ = [g for g in range(10) if not np.array_equal(in_loop[g], first[g])]
        assert differ and differ[0] >= 2, k
        g = differ[0]
        assert np.array_equal(in_loop[g, -1], first[g, -1])
        first_differences.append(g)
    assert first_differences == [5, 2]  # run 0's early selections replaced no later donor


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_original_donors_and_forced_gene(seed):
    """CR = 0 leaves only the forced gene: each trial differs from its (selected) target in at
    most one gene, and the donors of the study loop are distinct and != i (the oracle asserts
    it) for every target of every generation."""
    config = DEConfig(population=6, n_genes=4, CR=0.0, generations=8)
    asks, told = run_all(config, lambda x: -sphere(x), [np.random.default_rng(seed)])
    changed = 0
    for g in range(1, len(asks)):
        diff = np.sum(asks[g][0] != told[g - 1].population[0], axis=1)
        assert np.all(diff <= 1), g
        changed += int(diff.sum())
    assert changed > 0.9 * 6 * 7  # y_j == x_j by chance is rare
    want, *_ = study_loop(np.random.default_rng(seed), lambda x: -sphere(x), config)
    assert np.array_equal(np.stack([x[0] for x in asks]), want)


def test_sphere_converges_original():
    state = minimise(sphere, box(population=30, generations=300), seeds=[0, 1, 2])
    assert np.all(-state.best_fitness < 1e-6)  # seeds 0-29: < 1.8e-10 (rand1bin: < 1.5e-11)
    np.testing.assert_allclose(-sphere(state.best_genome), state.best_fitness, rtol=0, atol=0)


def test_sphere_converges_paper():
    # (mu + lambda) with base-vector crossover loses diversity fast: P = 30 stalls near 0.3 on some
    # seeds; P = 50, 300 generations gave < 2e-2 on 30 of 30 seeds (median 6e-8).
    state = minimise(sphere, box(population=50, generations=300, variant="paper"), seeds=[0, 1])
    assert np.all(-state.best_fitness < 1e-1)


def test_rastrigin_converges_original():
    # CR = 0.2 suits the separable Rastrigin; 300 generations reached < 0.41 on seeds 0-29
    # (rand1bin: < 1.0).
    state = minimise(rastrigin, box(population=30, generations=300, CR=0.2), seeds=[0, 1])
    assert np.all(-state.best_fitness < 1.0)


def test_rastrigin_improves_paper():
    # Random 10-D points score ~ 190 on average; 300 generations gave < 31 on 30 of 30 seeds.
    state = minimise(rastrigin, box(population=30, generations=300, variant="paper"), seeds=[0, 1])
    assert np.all(-state.best_fitness < 40.0)


@pytest.mark.parametrize("variant", ["original", "rand1bin"])
def test_greedy_selection_never_lowers_fitness(variant):
    history: list[DEState] = []
    config = box(population=10, generations=60, variant=variant)
    minimise(rastrigin, config, seeds=[3, 4], history=history)
    for before, after in zip(history, history[1:], strict=False):
        assert np.all(after.fitness >= before.fitness)
        assert np.all(after.best_fitness >= before.best_fitness)
        np.testing.assert_array_equal(after.best_fitness, after.fitness.max(axis=1))
        kept = after.fitness == before.fitness  # ties and losers keep their target
        np.testing.assert_array_equal(after.population[kept], before.population[kept])


@pytest.mark.parametrize("variant", ["original", "rand1bin"])
def test_greedy_ties_keep_targets(variant):
    de = DifferentialEvolution(DEConfig(population=5, n_genes=3, variant=variant), 1)
    state = de.init(rngs([0]))
    x, state = de.ask(state)
    state = de.tell(state, x, np.zeros((1, 5)))
    x, after_ask = de.ask(state)
    after = de.tell(after_ask, x, np.zeros((1, 5)))
    np.testing.assert_array_equal(after.population, state.population)


def test_mu_plus_lambda_best_never_decreases():
    history: list[DEState] = []
    config = box(population=10, generations=60, variant="paper")
    minimise(rastrigin, config, seeds=[3, 4], history=history)
    for before, after in zip(history, history[1:], strict=False):
        assert np.all(after.best_fitness >= before.best_fitness)
        assert np.all(after.fitness[:, 0] >= before.fitness[:, 0])
        assert np.all(np.diff(after.fitness, axis=1) <= 0)  # stored best first
        np.testing.assert_array_equal(after.fitness[:, 0], after.best_fitness)


def test_mu_plus_lambda_ties_keep_parents_first():
    de = DifferentialEvolution(DEConfig(population=5, n_genes=3, variant="paper"), 1)
    state = de.init(rngs([0]))
    x, state = de.ask(state)
    state = de.tell(state, x, np.zeros((1, 5)))
    x, after_ask = de.ask(state)
    after = de.tell(after_ask, x, np.array([[0.0, 1.0, 0.0, 0.0, 0.0]]))
    np.testing.assert_array_equal(after.population[0, 0], x[0, 1])
    np.testing.assert_array_equal(after.population[0, 1:], state.population[0, :4])


@pytest.mark.parametrize("variant", VARIANTS)
def test_bounds_hold_for_every_candidate(variant):
    c = DEConfig(
        population=8,
        n_genes=6,
        F=2.0,
        lower=-1.0,
        upper=1.0,
        init_low=-1.0,
        init_high=1.0,
        variant=variant,
    )
    de = DifferentialEvolution(c, 2)
    state = de.init(rngs([7, 8]))
    noise = np.random.default_rng(99)
    clipped = 0
    for _ in range(30):
        x, state = de.ask(state)
        assert x.min() >= c.lower and x.max() <= c.upper
        clipped += int(np.sum(np.abs(x) == 1.0))
        state = de.tell(state, x, noise.random((2, 8)))
    assert clipped > 0


@pytest.mark.parametrize("variant", VARIANTS)
def test_same_seeds_same_results(variant):
    a = minimise(sphere, box(population=8, generations=15, variant=variant), seeds=[11, 12])
    b = minimise(sphere, box(population=8, generations=15, variant=variant), seeds=[11, 12])
    np.testing.assert_array_equal(a.population, b.population)
    np.testing.assert_array_equal(a.fitness, b.fitness)
    assert a.rng_states == b.rng_states


def test_ask_is_pure():
    de = DifferentialEvolution(box(population=8), 2)
    state = de.init(rngs([1, 2]))
    x, state = de.ask(state)
    state = de.tell(state, x, -sphere(x))
    snapshot = json.dumps(state.to_json_dict()["rng_states"])
    t1, s1 = de.ask(state)
    t2, s2 = de.ask(state)
    np.testing.assert_array_equal(t1, t2)
    assert s1.rng_states == s2.rng_states and json.dumps(state.rng_states) == snapshot
    assert state.trials is None
    t3, s3 = de.ask(s1)  # trials already pending: the same ones again
    np.testing.assert_array_equal(t3, t1)


def _round_trip(state: DEState) -> DEState:
    d = state.to_json_dict()
    meta = json.loads(json.dumps({k: d[k] for k in ("generation", "rng_states")}))
    arrays = {k: None if d[k] is None else d[k].copy() for k in DEState.ARRAYS}
    return DEState.from_json_dict(meta | arrays)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("pending", [False, True])
def test_resume_from_round_tripped_state(variant, pending):
    config = box(population=8, generations=20, variant=variant)
    de = DifferentialEvolution(config, 2)
    state = de.init(rngs([21, 22]))
    for _ in range(5):
        x, state = de.ask(state)
        state = de.tell(state, x, -rastrigin(x))
    if pending:
        _, state = de.ask(state)
    resumed = _round_trip(state)

    def finish(s: DEState) -> DEState:
        while not de.done(s):
            x, s = de.ask(s)
            s = de.tell(s, x, -rastrigin(x))
        return s

    a, b = finish(state), finish(resumed)
    for name in ("population", "fitness", "best_genome", "best_fitness"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.rng_states == b.rng_states and a.generation == b.generation == 20


def test_state_needs_the_previous_population():
    de = DifferentialEvolution(DEConfig(population=5, n_genes=3), 2)
    state = de.init(rngs([1, 2]))
    np.testing.assert_array_equal(state.previous, state.population)
    x, state = de.ask(state)
    told = de.tell(state, x, np.zeros((2, 5)))
    np.testing.assert_array_equal(told.previous, state.population)  # before the selection
    d = told.to_json_dict()
    for bad in (None, d["previous"][:, :4]):
        with pytest.raises(ValueError, match="previous must have shape"):
            DEState.from_json_dict(d | {"previous": bad})


@pytest.mark.parametrize("variant", VARIANTS)
def test_runs_are_independent(variant):
    config = box(population=8, generations=12, variant=variant)
    many = minimise(rastrigin, config, seeds=[31, 32, 33])
    for k, seed in enumerate([31, 32, 33]):
        one = minimise(rastrigin, config, seeds=[seed])
        np.testing.assert_array_equal(many.population[k], one.population[0])
        np.testing.assert_array_equal(many.best_fitness[k], one.best_fitness[0])


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("population", 3),
        ("population", 2.0),
        ("generations", 0),
        ("F", 0.0),
        ("F", float("nan")),
        ("CR", 1.5),
        ("CR", -0.1),
        ("upper", -10.0),
        ("init_high", 20.0),
        ("init_low", 3.0),
        ("variant", "bogus"),
        ("n_genes", 0),
    ],
)
def test_bad_config_names_field(field, value):
    with pytest.raises(ValueError, match=field):
        DEConfig(**{field: value})


def test_bad_variant_lists_the_variants():
    with pytest.raises(ValueError, match=r"DEConfig\.variant: expected one of original, rand1bin, "
                       r"paper, got 'bogus'"):  # fmt: skip
        DEConfig(variant="bogus")


def test_config_minimum_population_per_variant_and_dicts():
    assert DEConfig(population=3, variant="paper").population == 3
    for variant in ("original", "rand1bin"):
        assert DEConfig(population=4, variant=variant).population == 4
        with pytest.raises(ValueError, match=f"population: expected an integer >= 4 for variant "
                           f"'{variant}'"):  # fmt: skip
            DEConfig(population=3, variant=variant)
    config = DEConfig(F=1, CR=0.5, variant="paper")
    assert DEConfig.from_dict(config.to_dict()) == config and isinstance(config.F, float)
    with pytest.raises(ValueError, match="mutation_rate"):
        DEConfig.from_dict({"mutation_rate": 0.1})


def test_bad_tell_and_init():
    de = DifferentialEvolution(DEConfig(population=5, n_genes=3), 2)
    with pytest.raises(ValueError, match="rngs"):
        de.init(rngs([1]))
    state = de.init(rngs([1, 2]))
    with pytest.raises(ValueError, match="ask first"):
        de.tell(state, state.population, np.zeros((2, 5)))
    x, state = de.ask(state)
    with pytest.raises(ValueError, match="fitness must have shape"):
        de.tell(state, x, np.zeros((2, 4)))
    with pytest.raises(ValueError, match="candidates must have shape"):
        de.tell(state, x[:1], np.zeros((2, 5)))
    bad = np.zeros((2, 5))
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        de.tell(state, x, bad)
    with pytest.raises(ValueError, match="differ"):
        de.tell(state, x + 1.0, np.zeros((2, 5)))
    with pytest.raises(ValueError, match="shape"):
        DifferentialEvolution(DEConfig(population=6, n_genes=3), 2).ask(state)
