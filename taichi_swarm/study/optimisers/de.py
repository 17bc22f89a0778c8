"""Differential Evolution of controller genomes (docs/model.md §7), plain NumPy, ask/tell.

Fitness is maximised. One `DifferentialEvolution` advances `runs` independent evolution runs at
once; run k draws only from its own generator, so run k of a many-run DE equals a one-run DE
given run k's generator. Shapes: R = runs, P = `population`, n = `n_genes`.

Protocol: `state = de.init(rngs)`; then per generation `x, state = de.ask(state)`, evaluate x
(R, P, n) to fitness (R, P), `state = de.tell(state, x, fitness)`. Generation 0 asks the initial
population itself; later generations ask one trial per target. `DEState` is the single source of
truth (the generators are rebuilt from its stored states), so `ask` is pure in the state and a
state saved at any point resumes bit-identically.

Variants. "original" (the study's code, in its order): in each later generation, for target
i = 0 .. P-1 in turn, target i is selected (the trial i of the previous generation replaces it
iff strictly fitter), then trial i is built from the population as it stands at that moment.
`tell` does all those selections at once (selecting i depends only on x_i and trial i), so the
told population `S` is the population after the loop; trial i's pool is then rows < i and row i
from `S` and rows > i from `DEState.previous`, the population before that selection. The final
`tell` is the study's final selection pass. "rand1bin": the same operators, all targets
selected first and every trial built from `S`. "paper" (the paper's text): random base vector in
the crossover, no forced gene, (mu + lambda) selection.

Exact draw order, per run, from that run's generator (golden tests pin it):

- `init`: `rng.uniform(init_low, init_high, size=(P, n))`, the initial population.
- `ask`, "original": for target i = 0 .. P-1 in turn: `k = rng.choice(P - 1, size=3,
  replace=False)` and `r = k + (k >= i)` gives r0, r1, r2 (distinct, != i); then the crossover
  mask row `rng.random(n) < CR`; then the forced gene `j_rand = rng.integers(0, n)`. With
  `z_j = S_j if j < i else previous_j` (j != i): trial i = clip(where(mask_i, z_r0 + F (z_r1 -
  z_r2), S_i)).
- `ask`, "rand1bin": for target i = 0 .. P-1 in turn, `k = rng.choice(P - 1, size=3,
  replace=False)`, `r = k + (k >= i)`; then, once for all targets, `rng.random((P, n))` (mask:
  `< CR`), then `rng.integers(0, n, size=P)` (j_rand of each target). Trial i =
  clip(where(mask_i, S_r0 + F (S_r1 - S_r2), S_i)).
- `ask`, "paper": for trial i = 0 .. P-1 in turn, `(a, b, c) = rng.choice(P, size=3,
  replace=False)` (distinct, may include i); then `rng.random((P, n))` (mask m: `< CR`, no forced
  gene). Trial i = clip(where(m_i, S_a + F (S_b - S_c), S_a)).

Selection in `tell` draws nothing. "original" and "rand1bin": greedy one-to-one, the trial
replaces its target iff its fitness is strictly higher. "paper": (mu + lambda), the best P of
parents then trials by a stable descending sort (ties keep parents first, then the lower index);
the population is stored in that sorted order. Best so far: over every evaluated candidate.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar, NoReturn

import numpy as np

from ...config import check_keys, fail, is_int, is_number, setting
from .base import Optimiser

VARIANTS = ("original", "rand1bin", "paper")


def _fail(name: str, accepted: str, value: Any) -> NoReturn:
    fail(f"DEConfig.{name}", accepted, value)


@dataclass(frozen=True)
class DEConfig:
    """DE settings of docs/model.md §7; `generations` counts generation 0 (25 x 100 = 2500).

    variant: "original" (default; the study's code, in its order: per target i in turn, select
    i, then build trial i from the population as it stands), "rand1bin" (select all, then build
    all trials) or "paper" (the paper's text). Draws per run and later generation, target i in
    turn: "original" `rng.choice(P - 1, 3, replace=False)` (shifted past i), `rng.random(n)`,
    `rng.integers(0, n)`; "rand1bin" the P choices, then `rng.random((P, n))`, then
    `rng.integers(0, n, size=P)`; "paper" P times `rng.choice(P, 3, replace=False)`, then
    `rng.random((P, n))`. Population: >= 4 for "original" and "rand1bin" (3 donors besides i),
    >= 3 for "paper".
    """

    population: int = setting(25, "P, candidates per generation", "", "study")
    generations: int = setting(100, "generations, generation 0 included", "", "study")
    F: float = setting(0.5, "the differential weight", "", "study")
    CR: float = setting(0.9, "the crossover probability", "", "study")
    lower: float = setting(-10.0, "genes are clipped to [lower, upper]", "", "study")
    upper: float = setting(10.0, "see lower", "", "study")
    init_low: float = setting(-2.0, "generation 0 ~ U(init_low, init_high) per gene", "", "study")
    init_high: float = setting(2.0, "see init_low", "", "study")
    variant: str = setting("original", "the study's code, all-at-once rand/1/bin, or the "
                           "paper's text (see above)", "", "study; paper", VARIANTS)  # fmt: skip
    n_genes: int = setting(18, "genes per candidate: set from the controller's layout", "",
                           "study (the reservoir's W_out)")  # fmt: skip

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            _fail("variant", f"one of {', '.join(VARIANTS)}", self.variant)
        minimum = 3 if self.variant == "paper" else 4
        if not is_int(self.population) or self.population < minimum:
            accepted = f"an integer >= {minimum} for variant {self.variant!r}"
            _fail("population", accepted, self.population)
        if not is_int(self.generations) or self.generations < 1:
            _fail("generations", "an integer >= 1", self.generations)
        if not is_int(self.n_genes) or self.n_genes < 1:
            _fail("n_genes", "an integer >= 1", self.n_genes)
        for name in ("F", "CR", "lower", "upper", "init_low", "init_high"):
            value = getattr(self, name)
            if not is_number(value):
                _fail(name, "a finite number", value)
            object.__setattr__(self, name, float(value))  # TOML writes 10 for 10.0
        if not self.F > 0:
            _fail("F", "a number > 0", self.F)
        if not 0 <= self.CR <= 1:
            _fail("CR", "a number in [0, 1]", self.CR)
        if not self.lower < self.upper:
            _fail("upper", f"a number > lower = {self.lower}", self.upper)
        if not self.lower <= self.init_low < self.init_high <= self.upper:
            accepted = f"init_low < init_high inside [lower, upper] = [{self.lower}, {self.upper}]"
            _fail("init_low/init_high", accepted, (self.init_low, self.init_high))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "DEConfig") -> DEConfig:
        """Build from a mapping; unknown keys are an error that names them."""
        check_keys(data, {f.name for f in dataclasses.fields(cls)}, where)
        return cls(**data)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return obj


def _rng_from_state(state: dict) -> np.random.Generator:
    bit_generator = getattr(np.random, state["bit_generator"])()
    bit_generator.state = state
    return np.random.Generator(bit_generator)


def _rng_state(rng: np.random.Generator) -> dict:
    return _jsonable(rng.bit_generator.state)


@dataclass(eq=False)
class DEState:
    """Everything needed to resume bit-identically. R = runs, P = population, n = genes.

    population (R, P, n) float64, after the last selection; fitness (R, P) float64, NaN before
    generation 0 is told; previous (R, P, n) float64, the population before the last selection
    (at first the initial population), whose rows above i "original" builds trial i from;
    generation: generations told so far; rng_states: one JSON-serialisable bit-generator state
    per run; trials (R, P, n), the asked candidates awaiting `tell` (None when nothing is
    pending); best_genome (R, n) and best_fitness (R,): best so far over every evaluated
    candidate (NaN before generation 0 is told).
    """

    ARRAYS: ClassVar[tuple[str, ...]] = (
        "population",
        "fitness",
        "previous",
        "trials",
        "best_genome",
        "best_fitness",
    )

    population: np.ndarray
    fitness: np.ndarray
    previous: np.ndarray
    generation: int
    rng_states: list[dict]
    trials: np.ndarray | None
    best_genome: np.ndarray
    best_fitness: np.ndarray

    def to_json_dict(self) -> dict[str, Any]:
        """`generation` and `rng_states` JSON-serialisable; the `ARRAYS` fields as array copies."""
        out: dict[str, Any] = {"generation": int(self.generation)}
        out["rng_states"] = [_jsonable(s) for s in self.rng_states]
        for name in self.ARRAYS:
            value = getattr(self, name)
            out[name] = None if value is None else np.array(value, dtype=np.float64)
        return out

    @classmethod
    def from_json_dict(cls, data: dict[str, Any]) -> DEState:
        """Inverse of `to_json_dict` (arrays may come back as any array-likes, e.g. from HDF5)."""
        arrays = {
            name: None if data.get(name) is None else np.array(data[name], dtype=np.float64)
            for name in cls.ARRAYS
        }
        if arrays["population"] is None or arrays["population"].ndim != 3:
            raise ValueError("DEState: population must be an array (runs, P, n_genes)")
        runs, pop, n = arrays["population"].shape
        expected = {"fitness": (runs, pop), "previous": (runs, pop, n), "trials": (runs, pop, n)}
        expected |= {"best_genome": (runs, n), "best_fitness": (runs,)}
        for name, shape in expected.items():
            if (arrays[name] is None and name != "trials") or (
                arrays[name] is not None and arrays[name].shape != shape
            ):
                raise ValueError(f"DEState: {name} must have shape {shape}")
        rng_states = [dict(s) for s in data["rng_states"]]
        if len(rng_states) != runs:
            raise ValueError(f"DEState: expected {runs} rng_states, got {len(rng_states)}")
        return cls(generation=int(data["generation"]), rng_states=rng_states, **arrays)


class DifferentialEvolution:
    """DE over `n_runs` independent runs; see the module docstring for the exact draw order."""

    def __init__(self, config: DEConfig, n_runs: int) -> None:
        if not isinstance(config, DEConfig):
            raise ValueError(f"config: expected a DEConfig, got {type(config).__name__}")
        if not is_int(n_runs) or n_runs < 1:
            raise ValueError(f"n_runs: expected an integer >= 1, got {n_runs!r}")
        self.config = config
        self.n_runs = int(n_runs)

    @property
    def shape(self) -> tuple[int, int, int]:
        """(runs, P, n_genes): the shape of the population and of every ask."""
        return (self.n_runs, self.config.population, self.config.n_genes)

    def init(self, rngs: list[np.random.Generator]) -> DEState:
        """Draw each run's initial population U(init_low, init_high) from its generator.

        rngs: one Generator per run, seeded by the caller; they are consumed (DE owns their
        streams from here on, through the states it stores).
        """
        rngs = list(rngs)
        if len(rngs) != self.n_runs or not all(isinstance(g, np.random.Generator) for g in rngs):
            raise ValueError(f"rngs: expected {self.n_runs} numpy Generators, got {len(rngs)}")
        c = self.config
        population = np.stack(
            [g.uniform(c.init_low, c.init_high, size=(c.population, c.n_genes)) for g in rngs]
        )
        runs = self.n_runs
        return DEState(
            population=population,
            fitness=np.full((runs, c.population), np.nan),
            previous=population.copy(),
            generation=0,
            rng_states=[_rng_state(g) for g in rngs],
            trials=None,
            best_genome=np.full((runs, c.n_genes), np.nan),
            best_fitness=np.full(runs, np.nan),
        )

    def done(self, state: DEState) -> bool:
        """True once `config.generations` generations (generation 0 included) are told."""
        return state.generation >= self.config.generations

    def ask(self, state: DEState) -> tuple[np.ndarray, DEState]:
        """Candidates (R, P, n) to evaluate, and the state with them pending.

        Generation 0: the initial population. Later: one trial per target. Pure in `state`
        (which is not modified); a state with trials already pending returns those again.
        """
        self._check_state(state)
        if state.trials is not None:
            return state.trials.copy(), state
        if state.generation == 0:
            trials = state.population.copy()
            return trials.copy(), dataclasses.replace(state, trials=trials)
        if self.config.variant == "original":
            trials, rng_states = self._ask_in_loop(state)
        else:
            trials, rng_states = self._ask_all_at_once(state)
        new = dataclasses.replace(state, rng_states=rng_states, trials=trials)
        return trials.copy(), new

    def _ask_in_loop(self, state: DEState) -> tuple[np.ndarray, list[dict]]:
        """Trials (R, P, n) of "original": trial i from rows < i and i of the selected population
        and rows > i of the previous one; each run draws per target in turn."""
        c = self.config
        pop, n = c.population, c.n_genes
        donors = np.empty((self.n_runs, pop, 3), dtype=np.intp)
        mask = np.empty((self.n_runs, pop, n), dtype=bool)
        rng_states = []
        for k, rng_state in enumerate(state.rng_states):
            rng = _rng_from_state(rng_state)
            for i in range(pop):
                r = rng.choice(pop - 1, size=3, replace=False)
                donors[k, i] = r + (r >= i)
                mask[k, i] = rng.random(n) < c.CR
                mask[k, i, rng.integers(0, n)] = True
            rng_states.append(_rng_state(rng))
        runs = np.arange(self.n_runs)[:, None, None]
        # donor j of trial i is already selected iff j < i (the study selects target j, then
        # builds trial j, in index order); j == i never occurs
        selected = donors < np.arange(pop)[None, :, None]
        z = np.where(
            selected[..., None], state.population[runs, donors], state.previous[runs, donors]
        )  # (R, P, 3, n)
        y = z[:, :, 0] + c.F * (z[:, :, 1] - z[:, :, 2])
        trials = np.clip(np.where(mask, y, state.population), c.lower, c.upper)
        return trials, rng_states

    def _ask_all_at_once(self, state: DEState) -> tuple[np.ndarray, list[dict]]:
        """Trials (R, P, n) of "rand1bin" and "paper", all built from the selected population."""
        c = self.config
        pop, n = c.population, c.n_genes
        rows = np.arange(pop)
        base, diff1, diff2 = (np.empty((self.n_runs, pop), dtype=np.intp) for _ in range(3))
        mask = np.empty((self.n_runs, pop, n), dtype=bool)
        rng_states = []
        for k, rng_state in enumerate(state.rng_states):
            rng = _rng_from_state(rng_state)
            for i in range(pop):
                if c.variant == "rand1bin":
                    r = rng.choice(pop - 1, size=3, replace=False)
                    r = r + (r >= i)
                else:
                    r = rng.choice(pop, size=3, replace=False)
                base[k, i], diff1[k, i], diff2[k, i] = r
            mask[k] = rng.random((pop, n)) < c.CR
            if c.variant == "rand1bin":
                mask[k, rows, rng.integers(0, n, size=pop)] = True
            rng_states.append(_rng_state(rng))
        x = state.population
        runs = np.arange(self.n_runs)[:, None]
        y = x[runs, base] + c.F * (x[runs, diff1] - x[runs, diff2])
        other = x if c.variant == "rand1bin" else x[runs, base]
        trials = np.clip(np.where(mask, y, other), c.lower, c.upper)
        return trials, rng_states

    def tell(self, state: DEState, candidates: np.ndarray, fitness: np.ndarray) -> DEState:
        """Select with the fitness (R, P) of the asked `candidates` (R, P, n); generation += 1."""
        self._check_state(state)
        if state.trials is None:
            raise ValueError("tell: no candidates pending; call ask first")
        candidates = np.asarray(candidates, dtype=np.float64)
        fitness = np.asarray(fitness, dtype=np.float64)
        if candidates.shape != self.shape:
            raise ValueError(
                f"tell: candidates must have shape {self.shape}, got {candidates.shape}"
            )
        if fitness.shape != self.shape[:2]:
            raise ValueError(f"tell: fitness must have shape {self.shape[:2]}, got {fitness.shape}")
        if np.isnan(fitness).any():
            where = [tuple(int(v) for v in ix) for ix in np.argwhere(np.isnan(fitness))[:5]]
            raise ValueError(f"tell: fitness has NaN at (run, candidate) {where}")
        if not np.array_equal(candidates, state.trials):
            raise ValueError("tell: candidates differ from those the last ask returned")
        if state.generation == 0:
            population, pop_fitness = candidates.copy(), fitness.copy()
        elif self.config.variant in ("original", "rand1bin"):
            better = fitness > state.fitness
            population = np.where(better[..., None], candidates, state.population)
            pop_fitness = np.where(better, fitness, state.fitness)
        else:
            both = np.concatenate([state.population, candidates], axis=1)
            both_fitness = np.concatenate([state.fitness, fitness], axis=1)
            order = np.argsort(-both_fitness, axis=1, kind="stable")[:, : self.config.population]
            population = np.take_along_axis(both, order[..., None], axis=1)
            pop_fitness = np.take_along_axis(both_fitness, order, axis=1)
        runs = np.arange(self.n_runs)
        top = np.argmax(fitness, axis=1)
        improved = np.isnan(state.best_fitness) | (fitness[runs, top] > state.best_fitness)
        best_fitness = np.where(improved, fitness[runs, top], state.best_fitness)
        best_genome = np.where(improved[:, None], candidates[runs, top], state.best_genome)
        return dataclasses.replace(
            state,
            population=population,
            fitness=pop_fitness,
            previous=state.population,
            generation=state.generation + 1,
            trials=None,
            best_genome=best_genome,
            best_fitness=best_fitness,
        )

    def _check_state(self, state: DEState) -> None:
        shapes = (state.population.shape, state.previous.shape)
        if shapes != (self.shape, self.shape) or len(state.rng_states) != self.n_runs:
            raise ValueError(
                f"state: population {shapes[0]}, previous {shapes[1]} and "
                f"{len(state.rng_states)} rng states do not match this DE's shape {self.shape}"
            )


class DEOptimiser(Optimiser):
    """`DifferentialEvolution` behind the shared ask/tell shape (`base.Optimiser`), its runs bit
    for bit: the same draws, the same logged rows (population, population_fitness, and the
    generator state as rng_state), and resume from the logged rows instead of a replay."""

    name = "de"
    config_attr = "de_config_json"

    def __init__(self, config: DEConfig, n_runs: int, n_genes: int | None = None) -> None:
        if n_genes is not None and n_genes != config.n_genes:
            raise ValueError(f"de.n_genes: expected the model's genome size {n_genes}, got "
                             f"{config.n_genes}")  # fmt: skip
        super().__init__(config, n_runs, config.n_genes)
        self.de = DifferentialEvolution(config, n_runs)
        self.state: DEState | None = None

    def _sync(self) -> None:
        self.generation = self.state.generation
        self.best_fitness, self.best_genome = self.state.best_fitness, self.state.best_genome

    def start(self, rngs: list[np.random.Generator]) -> None:
        self.state = self.de.init(rngs)
        self._sync()

    def ask(self) -> np.ndarray:
        x, self.state = self.de.ask(self.state)
        return x

    def tell(self, candidates: np.ndarray, fitness: np.ndarray, descriptors=None) -> None:
        self.state = self.de.tell(self.state, candidates, fitness)
        self._sync()

    def row(self, k: int) -> dict[str, Any]:
        return {"population": self.state.population[k],
                "population_fitness": self.state.fitness[k]}  # fmt: skip

    def status(self, k: int) -> dict[str, Any]:
        return self.state.rng_states[k]

    def progress(self) -> float:
        return float(np.mean(self.state.fitness))

    def resume(self, rngs, rows, generations, fitness=None, descriptors=None, paths=None) -> None:
        """The state after `generations` (>= 1) from the logged rows (`state_from_rows`);
        `rngs` are not used: the rows hold the generator states."""
        self.state = state_from_rows(rows, generations)
        self._sync()


def state_from_rows(rows: list[dict], generations: int) -> DEState:
    """The vectorised DE state after `generations` (>= 1) generations, from each run's logged
    rows: the last row, and the population before its selection (the row before; after
    generation 0 alone, the initial population), which "original" builds trials from."""
    g = generations - 1
    return DEState(
        population=np.stack([r["population"][g] for r in rows]),
        fitness=np.stack([r["population_fitness"][g] for r in rows]),
        previous=np.stack([r["population"][max(g - 1, 0)] for r in rows]),
        generation=generations,
        rng_states=[r["rng_state"][g] for r in rows],
        trials=None,
        best_genome=np.stack([r["best_genome"][g] for r in rows]),
        best_fitness=np.array([r["best_fitness"][g] for r in rows]),
    )
