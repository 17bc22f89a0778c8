"""Any of nevergrad's optimisers inside `evolve` (docs/optimisers.md "Wrapping a library"):
`pip install nevergrad` (or the project's `nevergrad` extra), this folder on the Python path, and

    [optimiser]
    name = "nevergrad_optimiser:Nevergrad"
    population = 30           # candidates per generation: nevergrad's num_workers
    generations = 100
    optimizer = "TwoPointsDE" # any name of nevergrad.optimizers.registry
    lower = -5.0
    upper = 5.0

nevergrad minimises, the project maximises: it is told -fitness. Its random numbers come from
the parametrization's `random_state`, seeded from run k's generator, so a run is a function of the
experiment's seed and resumes by replaying its log (the project checks every replayed ask).
"""

from __future__ import annotations

import nevergrad as ng
import numpy as np


class Nevergrad:
    """nevergrad's `optimizer` over genes in [lower, upper], asked `population` candidates per
    generation (its `num_workers`) and told them all at once; `budget` is nevergrad's (None:
    unbounded; some optimisers tune themselves to it)."""

    def __init__(self, n_genes: int, population: int, rng: np.random.Generator, *,
                 optimizer: str = "TwoPointsDE", lower: float = -5.0, upper: float = 5.0,
                 budget: int | None = None) -> None:  # fmt: skip
        if optimizer not in ng.optimizers.registry:
            raise ValueError(f"optimizer: expected a name of nevergrad.optimizers.registry "
                             f"(e.g. TwoPointsDE, NGOpt, PSO), got {optimizer!r}")  # fmt: skip
        if not lower < upper:
            raise ValueError(f"lower < upper expected, got {lower}, {upper}")
        param = ng.p.Array(shape=(n_genes,), lower=lower, upper=upper)
        param.random_state = np.random.RandomState(int(rng.integers(2**32)))
        self.opt = ng.optimizers.registry[optimizer](parametrization=param, budget=budget,
                                                     num_workers=population)  # fmt: skip
        self.population = population
        self._asked: list = []

    def ask(self) -> np.ndarray:
        self._asked = [self.opt.ask() for _ in range(self.population)]
        return np.stack([c.value for c in self._asked])

    def tell(self, candidates: np.ndarray, fitness: np.ndarray) -> None:
        for cand, f in zip(self._asked, fitness, strict=True):
            self.opt.tell(cand, -float(f))  # nevergrad minimises
