"""MAP-Elites with CMA-ME emitters (docs/followups.md) from pyribs, over many runs.

Per run: a `ribs.archives.GridArchive` over the behaviour descriptors (default alignment x
cohesion x separation, 10 x 10 x 10 cells on [0, 1]^3, `qd_score_offset` 0: our fitness is >= 0),
`emitters` (5) `ribs.emitters.EvolutionStrategyEmitter`s (CMA-ME: x0 = 0, sigma0 = 1, ranker
"2imp", bounds [lower, upper] = +-5 per gene, batch `population / emitters` = 6) and a
`ribs.schedulers.Scheduler`; otherwise pyribs' defaults (CMA-ES inside, restart on no
improvement). The asked solutions are clipped to the bounds, as the follow-up did (a no-op:
pyribs resamples out-of-bounds points). Fitness (the objective) is maximised.

Seeds. Run k draws `rng.integers(0, 2**63, size=1 + emitters)` from its own generator
(`sim.seeds.de_generator`): the archive's seed, then each emitter's. pyribs draws only from those
seeded generators, so the state is a function of the seeds and the tells, which `replay` uses.

Logged per generation (`row`): the descriptors (P, m) the archive was told, its QD score (sum
of elite objectives less the offset), coverage (fraction of cells filled) and the objective of
every cell (cells, C order over the descriptor axes, NaN where empty).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...config import check_keys, fail, is_int, is_number, setting
from ...sim.measures import FINAL, SWARM
from .base import Optimiser

RANKERS = ("2imp", "imp", "2rd", "rd", "2obj", "obj")
DESCRIPTORS = ("alignment", "cohesion", "separation")
SCALAR_MEASURES = SWARM + FINAL  # one value per swarm: what a descriptor may be (sim.measures)


def _fail(name: str, accepted: str, value: Any):
    fail(f"MAPElitesConfig.{name}", accepted, value)


@dataclass(frozen=True)
class MAPElitesConfig:
    """MAP-Elites settings (docs/followups.md): `population` candidates per generation over all
    `emitters`, `generations` iterations, the grid `cells` over `descriptors` within `ranges`."""

    population: int = setting(30, "candidates per iteration, over all emitters", "",
                              "follow-ups")  # fmt: skip
    generations: int = setting(100, "iterations", "", "follow-ups")
    emitters: int = setting(5, "pyribs evolution-strategy emitters", "", "follow-ups")
    sigma0: float = setting(1.0, "the emitters' initial step size", "", "follow-ups")
    lower: float = setting(-5.0, "gene bounds [lower, upper]", "", "follow-ups")
    upper: float = setting(5.0, "see lower", "", "follow-ups")
    ranker: str = setting("2imp", "pyribs' ranker of the emitters", "", "follow-ups", RANKERS)
    descriptors: tuple[str, ...] = setting(
        DESCRIPTORS, "the behaviour descriptors: swarm measures", "", "follow-ups", SCALAR_MEASURES
    )
    cells: tuple[int, ...] = setting((10, 10, 10), "the grid archive's cells per descriptor",
                                     "", "follow-ups")  # fmt: skip
    ranges: tuple[tuple[float, float], ...] = setting(
        ((0.0, 1.0), (0.0, 1.0), (0.0, 1.0)), "each descriptor's range", "", "follow-ups"
    )
    qd_score_offset: float = setting(0.0, "subtracted from every elite's fitness in the QD "
                                     "score", "", "follow-ups")  # fmt: skip

    def __post_init__(self) -> None:
        for name in ("descriptors", "cells", "ranges"):
            value = getattr(self, name)
            if isinstance(value, list):
                value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
                object.__setattr__(self, name, value)
        if not is_int(self.emitters) or self.emitters < 1:
            _fail("emitters", "an integer >= 1", self.emitters)
        if not is_int(self.population) or self.population < self.emitters or (
            self.population % self.emitters
        ):  # fmt: skip
            _fail("population", f"an integer multiple of emitters = {self.emitters} (the batch "
                  "per emitter is population / emitters)", self.population)  # fmt: skip
        if not is_int(self.generations) or self.generations < 1:
            _fail("generations", "an integer >= 1", self.generations)
        if self.ranker not in RANKERS:
            _fail("ranker", f"one of {', '.join(RANKERS)}", self.ranker)
        d = self.descriptors
        if not isinstance(d, tuple) or not d or not all(isinstance(x, str) and x for x in d):
            _fail("descriptors", "a non-empty list of measure names", d)
        if len(set(d)) != len(d) or not set(d) <= set(SCALAR_MEASURES):
            _fail("descriptors", f"distinct names from {', '.join(SCALAR_MEASURES)}", d)
        if not isinstance(self.cells, tuple) or len(self.cells) != len(d) or not all(
            is_int(c) and c >= 1 for c in self.cells
        ):  # fmt: skip
            _fail("cells", f"{len(d)} integers >= 1, one per descriptor", self.cells)
        r = self.ranges
        if not isinstance(r, tuple) or len(r) != len(d) or not all(
            isinstance(p, tuple) and len(p) == 2 and all(is_number(v) for v in p) and p[0] < p[1]
            for p in r
        ):  # fmt: skip
            _fail("ranges", f"{len(d)} [low, high] pairs with low < high, one per descriptor", r)
        object.__setattr__(self, "ranges", tuple((float(a), float(b)) for a, b in r))
        for name in ("sigma0", "lower", "upper", "qd_score_offset"):
            value = getattr(self, name)
            if not is_number(value):
                _fail(name, "a finite number", value)
            object.__setattr__(self, name, float(value))
        if not self.sigma0 > 0:
            _fail("sigma0", "a number > 0", self.sigma0)
        if not self.lower < self.upper:
            _fail("upper", f"a number > lower = {self.lower}", self.upper)

    @property
    def n_cells(self) -> int:
        return math.prod(self.cells)

    def archive_bytes(self, n_genes: int) -> int:
        """Bytes of one run's archive: per cell pyribs' solution (n_genes), objective, measures
        (m) and threshold as float64, its occupied flag and index (measured: 189 bytes per cell
        at 18 genes and 3 descriptors), and the row of objectives each generation logs."""
        return self.n_cells * (8 * (n_genes + len(self.descriptors) + 3) + 5)

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["descriptors"] = list(self.descriptors)
        out["cells"] = list(self.cells)
        out["ranges"] = [list(p) for p in self.ranges]
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "MAPElitesConfig") -> MAPElitesConfig:
        check_keys(data, {f.name for f in dataclasses.fields(cls)}, where)
        return cls(**data)


def cache_pyribs_numba() -> int:
    """Let numba keep the machine code of pyribs' CMA-ES helpers on disk (its cache, as
    `@jit(cache=True)` would); returns how many helpers this call set. pyribs compiles them
    without a cache, 4.5 s in every process that runs MAP-Elites (a run, a resume, each cluster
    worker), where loading them takes well under a second. numba keys its cache on the
    function's source file and the CPU, so what runs is what it would compile. Where numba
    finds no folder it may write (its own cache folder included), they compile as before."""
    from numba.core.caching import NullCache
    from numba.core.dispatcher import Dispatcher
    from ribs.emitters.opt import CMAEvolutionStrategy

    done = 0
    for f in vars(CMAEvolutionStrategy).values():
        f = getattr(f, "__func__", f)  # the helpers are static methods
        if isinstance(f, Dispatcher) and isinstance(f._cache, NullCache):
            try:
                f.enable_caching()
            except RuntimeError:  # numba: "no locator available" (nowhere to write)
                continue
            done += 1
    return done


class MAPElites(Optimiser):
    """pyribs CMA-ME over n_runs runs; see the module docstring."""

    name = "map_elites"
    needs_descriptors = True

    def __init__(self, config: MAPElitesConfig, n_runs: int, n_genes: int) -> None:
        if not isinstance(config, MAPElitesConfig):
            raise ValueError(f"config: expected a MAPElitesConfig, got {type(config).__name__}")
        super().__init__(config, n_runs, n_genes)
        self.schedulers: list = []
        self.archives: list = []
        self._asked: np.ndarray | None = None
        self._descriptors: np.ndarray | None = None

    def start(self, rngs: list[np.random.Generator]) -> None:
        from ribs.archives import GridArchive
        from ribs.emitters import EvolutionStrategyEmitter
        from ribs.schedulers import Scheduler

        cache_pyribs_numba()
        rngs = list(rngs)
        if len(rngs) != self.n_runs or not all(isinstance(g, np.random.Generator) for g in rngs):
            raise ValueError(f"rngs: expected {self.n_runs} numpy Generators, got {len(rngs)}")
        c, n = self.config, self.n_genes
        self.schedulers, self.archives = [], []
        for rng in rngs:
            seeds = rng.integers(0, 2**63, size=1 + c.emitters)
            archive = GridArchive(solution_dim=n, dims=list(c.cells), ranges=list(c.ranges),
                                  qd_score_offset=c.qd_score_offset, seed=int(seeds[0]),
                                  dtype=np.float64)  # fmt: skip
            emitters = [
                EvolutionStrategyEmitter(
                    archive,
                    x0=np.zeros(n),
                    sigma0=c.sigma0,
                    ranker=c.ranker,
                    bounds=[(c.lower, c.upper)] * n,
                    batch_size=c.population // c.emitters,
                    seed=int(s),
                )  # fmt: skip
                for s in seeds[1:]
            ]
            self.archives.append(archive)
            self.schedulers.append(Scheduler(archive, emitters))
        self._asked = None

    def ask(self) -> np.ndarray:
        if self._asked is None:
            c = self.config
            asked = [np.asarray(s.ask(), dtype=np.float64) for s in self.schedulers]
            self._asked = np.clip(np.stack(asked), c.lower, c.upper)
        return self._asked.copy()

    def tell(self, candidates: np.ndarray, fitness: np.ndarray, descriptors=None) -> None:
        candidates, fitness = np.asarray(candidates), np.asarray(fitness, dtype=np.float64)
        if self._asked is None or not np.array_equal(candidates, self._asked):
            raise ValueError("tell: candidates differ from those the last ask returned")
        if fitness.shape != self.shape[:2] or not np.isfinite(fitness).all():
            raise ValueError(f"tell: fitness must be finite of shape {self.shape[:2]}")
        m = len(self.config.descriptors)
        d = None if descriptors is None else np.asarray(descriptors, dtype=np.float64)
        if d is None or d.shape != (*self.shape[:2], m) or not np.isfinite(d).all():
            raise ValueError(f"tell: descriptors must be finite of shape {(*self.shape[:2], m)} "
                             f"({', '.join(self.config.descriptors)})")  # fmt: skip
        for k, scheduler in enumerate(self.schedulers):
            scheduler.tell(fitness[k], d[k])
        self._asked, self._descriptors = None, d
        self.generation += 1
        self._track_best(candidates, fitness)

    def row_datasets(self) -> dict:
        return {
            "descriptors": (("candidate", "measure"), "f8"),
            "qd_score": ((), "f8"),
            "coverage": ((), "f8"),
            "archive_objective": (("cell",), "f8"),
        }

    def row_sizes(self) -> dict[str, int]:
        return {"measure": len(self.config.descriptors), "cell": self.config.n_cells}

    def archive_objective(self, k: int) -> np.ndarray:
        """(cells,) the objective of run k's elite per cell, C order over the descriptor axes
        (index = ravel_multi_index of the cell's grid coordinates), NaN where empty."""
        out = np.full(self.config.n_cells, np.nan)
        data = self.archives[k].data(["index", "objective"])
        out[np.asarray(data["index"], dtype=np.intp)] = data["objective"]
        return out

    def row(self, k: int) -> dict[str, Any]:
        stats = self.archives[k].stats
        return {"descriptors": self._descriptors[k], "qd_score": float(stats.qd_score),
                "coverage": float(stats.coverage),
                "archive_objective": self.archive_objective(k)}  # fmt: skip

    def status(self, k: int) -> dict[str, Any]:
        emitters = self.schedulers[k].emitters
        return {"generation": self.generation, "elites": int(self.archives[k].stats.num_elites),
                "restarts": [int(e.restarts) for e in emitters]}  # fmt: skip
