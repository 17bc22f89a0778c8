"""A small optimiser of one's own, defined outside the package (docs/optimisers.md).

Name it in an experiment's TOML, with this folder on the Python path (PYTHONPATH, or a package
installed beside taichi_swarm):

    [optimiser]
    name = "my_optimisers:SimpleES"
    population = 20
    generations = 50
    sigma = 0.5
    elite = 5

The protocol: `__init__(n_genes, population, rng, **settings)`, `ask()` -> (population, n_genes),
`tell(candidates, fitness)` with fitness (population,) to be maximised. Every random number comes
from `rng` (run k's own generator), so a run is a function of the experiment's seed and resumes
by replaying its log.
"""

from __future__ import annotations

import numpy as np


class SimpleES:
    """A (mu/mu, lambda) evolution strategy: `population` Gaussian candidates around a mean;
    the mean moves to the average of the `elite` best, and sigma shrinks by `decay` per
    generation. The mean starts ~ U(init_low, init_high) per gene."""

    def __init__(self, n_genes: int, population: int, rng: np.random.Generator, *,
                 sigma: float = 0.5, elite: int = 5, decay: float = 1.0,
                 init_low: float = -1.0, init_high: float = 1.0) -> None:  # fmt: skip
        if not (isinstance(elite, int) and 1 <= elite <= population):
            raise ValueError(f"elite: expected an integer in [1, population = {population}], "
                             f"got {elite!r}")  # fmt: skip
        if not sigma > 0 or not 0 < decay <= 1:
            raise ValueError(f"sigma > 0 and 0 < decay <= 1 expected, got {sigma}, {decay}")
        self.population, self.n_genes, self.rng = population, n_genes, rng
        self.sigma, self.elite, self.decay = float(sigma), elite, float(decay)
        self.mean = rng.uniform(init_low, init_high, n_genes)

    def ask(self) -> np.ndarray:
        noise = self.rng.standard_normal((self.population, self.n_genes))
        return self.mean + self.sigma * noise

    def tell(self, candidates: np.ndarray, fitness: np.ndarray) -> None:
        best = np.argsort(-fitness, kind="stable")[: self.elite]  # maximise
        self.mean = candidates[best].mean(axis=0)
        self.sigma *= self.decay
