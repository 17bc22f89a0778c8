"""CMA-ES of the PPSN 2024 follow-up (docs/followups.md) from pycma, over many runs.

pycma's `cma.CMAEvolutionStrategy` with popsize P = `population` (30), sigma0 = 1, bounds
[-5, 5] per gene through its default `BoundTransform` (asked points are feasible), x0 ~
U(init_low, init_high) = U(-1, 1). pycma minimises: it is told -fitness (fitness maximised).
`restarts = "none"` is the follow-up's fixed number of generations, pycma's `stop()` ignored;
"ipop" restarts a stopped run with popsize x `incpopsize`; "bipop" interleaves those large
restarts with small ones (Hansen 2009, as `cma.fmin(..., bipop=True)` does).

Seeds. Run k draws from its own generator (`sim.seeds.de_generator`, the optimiser stream of
run k), in this order: x0 = `rng.uniform(init_low, init_high, n)`, then pycma's `seed` option
`rng.integers(1, 2**31)`; at each restart, for a small BIPOP one first `u_sigma, u_pop =
rng.uniform(size=2)`, then x0 and seed again. pycma samples from NumPy's global RNG, seeded
with its `seed` option; each run keeps its own copy of that global state and swaps it in around
every pycma call, so run k of a batch equals a lone pycma run with the same seed, and runs stay
independent of each other and of the caller's use of `np.random`.

Generations and populations. Every generation asks P candidates per run (one batched
evaluation, rows of one shape). An iteration with a larger population lambda = m P (IPOP/BIPOP
restarts) spans m generations: its candidates are asked in chunks of P and told to pycma once all
are evaluated, so `generations` x P is the evaluation budget of every run. BIPOP's small
population is rounded up to a multiple of P for that (a reading; pycma does not round).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...config import check_keys, fail, is_int, is_number, setting
from .base import Optimiser

RESTARTS = ("none", "ipop", "bipop")


@dataclass(frozen=True)
class CMAESConfig:
    """CMA-ES settings (docs/followups.md): popsize `population`, `generations` of P asks each,
    sigma0, bounds [lower, upper], x0 ~ U(init_low, init_high), restarts "none" | "ipop" |
    "bipop" with population growth `incpopsize`."""

    population: int = setting(30, "popsize: candidates per generation", "", "follow-ups")
    generations: int = setting(100, "generations of `population` asks each", "", "follow-ups")
    sigma0: float = setting(1.0, "the initial step size", "", "follow-ups")
    lower: float = setting(-5.0, "gene bounds [lower, upper] (pycma's BoundTransform)", "",
                           "follow-ups")  # fmt: skip
    upper: float = setting(5.0, "see lower", "", "follow-ups")
    init_low: float = setting(-1.0, "x0 ~ U(init_low, init_high) per gene", "", "follow-ups")
    init_high: float = setting(1.0, "see init_low", "", "follow-ups")
    restarts: str = setting("none", "a fixed number of generations, or IPOP / BIPOP restarts",
                            "", "ours", RESTARTS)  # fmt: skip
    incpopsize: int = setting(2, "the population's growth per IPOP restart", "", "pycma")

    def __post_init__(self) -> None:
        if not is_int(self.population) or self.population < 2:
            fail("CMAESConfig.population", "an integer >= 2", self.population)
        if not is_int(self.generations) or self.generations < 1:
            fail("CMAESConfig.generations", "an integer >= 1", self.generations)
        if not is_int(self.incpopsize) or self.incpopsize < 1:
            fail("CMAESConfig.incpopsize", "an integer >= 1", self.incpopsize)
        if self.restarts not in RESTARTS:
            fail("CMAESConfig.restarts", f"one of {', '.join(RESTARTS)}", self.restarts)
        for name in ("sigma0", "lower", "upper", "init_low", "init_high"):
            value = getattr(self, name)
            if not is_number(value):
                fail(f"CMAESConfig.{name}", "a finite number", value)
            object.__setattr__(self, name, float(value))
        if not self.sigma0 > 0:
            fail("CMAESConfig.sigma0", "a number > 0", self.sigma0)
        if not self.lower < self.upper:
            fail("CMAESConfig.upper", f"a number > lower = {self.lower}", self.upper)
        if not self.lower <= self.init_low < self.init_high <= self.upper:
            accepted = f"init_low < init_high inside [lower, upper] = [{self.lower}, {self.upper}]"
            fail("CMAESConfig.init_low/init_high", accepted, (self.init_low, self.init_high))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "CMAESConfig") -> CMAESConfig:
        check_keys(data, {f.name for f in dataclasses.fields(cls)}, where)
        return cls(**data)


@dataclass
class _Run:
    """One run's pycma instance and restart bookkeeping."""

    rng: np.random.Generator
    es: Any = None
    np_state: Any = None  # this run's copy of NumPy's global RNG state
    pending: np.ndarray | None = None  # (lambda, n) asked from pycma, not yet told
    solutions: list | None = None
    told: list = field(default_factory=list)  # fitness chunks (P,) of `pending`
    restart: int = 0
    runs_with_small: int = 0
    regime: str = "small"  # BIPOP's accounting puts the first run with the small ones
    evals: dict = field(default_factory=lambda: {"small": 0, "large": 0})
    maxiter0: float = math.inf
    stops: list = field(default_factory=list)  # pycma's stop() of each restart


class CMAES(Optimiser):
    """pycma CMA-ES over n_runs runs; see the module docstring for draws and chunking."""

    name = "cmaes"

    def __init__(self, config: CMAESConfig, n_runs: int, n_genes: int) -> None:
        if not isinstance(config, CMAESConfig):
            raise ValueError(f"config: expected a CMAESConfig, got {type(config).__name__}")
        super().__init__(config, n_runs, n_genes)
        self.runs: list[_Run] = []
        self._asked: np.ndarray | None = None

    @contextlib.contextmanager
    def _global_rng(self, run: _Run):
        """NumPy's global RNG holds this run's state inside (pycma draws from it)."""
        outer = np.random.get_state()
        if run.np_state is not None:
            np.random.set_state(run.np_state)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # pycma's notes (flat fitness, bounds)
                yield
        finally:
            run.np_state = np.random.get_state()
            np.random.set_state(outer)

    def _new_es(self, run: _Run, popsize: int, sigma: float, maxiter: float | None) -> None:
        import cma

        c = self.config
        x0 = run.rng.uniform(c.init_low, c.init_high, self.n_genes)
        seed = int(run.rng.integers(1, 2**31))
        opts = {"popsize": popsize, "bounds": [c.lower, c.upper], "seed": seed,
                "BoundaryHandler": cma.BoundTransform, "verbose": -9, "verb_disp": 0,
                "verb_log": 0}  # fmt: skip
        if maxiter is not None:
            opts["maxiter"] = maxiter
        with self._global_rng(run):
            run.es = cma.CMAEvolutionStrategy(x0, sigma, opts)
        if run.restart == 0:
            run.maxiter0 = float(run.es.opts["maxiter"])

    def start(self, rngs: list[np.random.Generator]) -> None:
        rngs = list(rngs)
        if len(rngs) != self.n_runs or not all(isinstance(g, np.random.Generator) for g in rngs):
            raise ValueError(f"rngs: expected {self.n_runs} numpy Generators, got {len(rngs)}")
        self.runs = [_Run(rng=g) for g in rngs]
        for run in self.runs:
            self._new_es(run, self.config.population, self.config.sigma0, None)
        self._asked = None

    def ask(self) -> np.ndarray:
        if self._asked is not None:
            return self._asked.copy()
        P = self.config.population
        chunks = []
        for run in self.runs:
            if run.pending is None:
                with self._global_rng(run):
                    run.solutions = run.es.ask()
                run.pending = np.array(run.solutions, dtype=np.float64)
                run.told = []
            start = P * len(run.told)
            chunks.append(run.pending[start : start + P])
        self._asked = np.stack(chunks)
        return self._asked.copy()

    def tell(self, candidates: np.ndarray, fitness: np.ndarray, descriptors=None) -> None:
        candidates, fitness = np.asarray(candidates), np.asarray(fitness, dtype=np.float64)
        if self._asked is None or not np.array_equal(candidates, self._asked):
            raise ValueError("tell: candidates differ from those the last ask returned")
        if fitness.shape != self.shape[:2] or np.isnan(fitness).any():
            raise ValueError(f"tell: fitness must be finite of shape {self.shape[:2]}")
        for run, f in zip(self.runs, fitness, strict=True):
            run.told.append(f.copy())
            if len(run.told) * self.config.population < len(run.pending):
                continue  # the iteration's population spans more generations
            with self._global_rng(run):
                run.es.tell(run.solutions, list(-np.concatenate(run.told)))
                stop = dict(run.es.stop()) if self.config.restarts != "none" else {}
            run.evals[run.regime] += len(run.pending)
            run.pending, run.solutions, run.told = None, None, []
            if stop:
                run.stops.append(sorted(stop))
                self._restart(run)
        self._asked = None
        self.generation += 1
        self._track_best(candidates, fitness)

    def _restart(self, run: _Run) -> None:
        """A new pycma instance after `stop()`: IPOP doubles the population (x incpopsize);
        BIPOP runs a small one (local sigma, random smaller population) whenever the small ones
        have used fewer evaluations than the large ones, as `cma.fmin(bipop=True)` does."""
        c, P = self.config, self.config.population
        run.restart += 1
        sigma, maxiter = c.sigma0, None
        if c.restarts == "bipop" and run.evals["small"] < max(1, run.evals["large"]):
            run.runs_with_small += 1
            u_sigma, u_pop = run.rng.uniform(size=2)
            sigma = c.sigma0 * 0.01**u_sigma
            multiplier = c.incpopsize ** (run.restart - run.runs_with_small)
            popsize = P * math.ceil(int(P * multiplier ** (u_pop**2)) / P)
            maxiter = max(1.0, min(run.maxiter0, 0.5 * run.evals["large"] / popsize))
            run.regime = "small"
        else:
            popsize = P * c.incpopsize ** (run.restart - run.runs_with_small)
            run.regime = "large"
        self._new_es(run, popsize, sigma, maxiter)

    def status(self, k: int) -> dict[str, Any]:
        run = self.runs[k]
        return {"generation": self.generation, "iteration": int(run.es.countiter),
                "restart": run.restart, "popsize": int(run.es.popsize),
                "sigma": float(run.es.sigma), "regime": run.regime,
                "stops": run.stops}  # fmt: skip
