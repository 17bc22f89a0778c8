"""The shared ask/tell shape of the optimisers (docs/model.md §7; docs/followups.md) and
the registry that picks one by name (`[optimiser] name = ...` of an experiment).

An `Optimiser` advances R independent runs at once; fitness is maximised. Per generation:
`x = opt.ask()` (R, P, n) candidates, evaluated to `fitness` (R, P) (and, for MAP-Elites,
`descriptors` (R, P, m)), then `opt.tell(x, fitness, descriptors)`. Every generation asks exactly
P = `config.population` candidates per run, so all runs are one batched evaluation and every row
of the run logs has the same shape.

Resume without pickle: the state of CMA-ES and MAP-Elites is a function of run k's generator
and of the sequence of tells, so `resume` rebuilds it by replaying the logged candidates and
fitness (`replay`, no simulation) and checks that every replayed ask equals the logged one.
DE keeps its own resume from the logged population and generator states (`de.py`).
"""

from __future__ import annotations

import json
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from ...config import FieldError, check_keys
from ..fsio import PathError

# the extra per-generation datasets of each optimiser's run logs: name -> (dims after the
# generation, dtype); the common ones are runlog.COMMON_DATASETS
RowSpec = dict[str, tuple[tuple[str, ...], str]]


class Optimiser(ABC):
    """R runs of one optimiser; `best_fitness` (R,) and `best_genome` (R, n) are the best so
    far over every evaluated candidate (NaN before the first tell)."""

    name: ClassVar[str]
    #: the config key that names its settings in each run file's root attributes
    config_attr: ClassVar[str] = "optimiser_config_json"
    needs_descriptors: ClassVar[bool] = False

    def __init__(self, config: Any, n_runs: int, n_genes: int) -> None:
        self.config = config
        self.n_runs = int(n_runs)
        self.n_genes = int(n_genes)
        self.generation = 0  # generations told
        self.best_fitness = np.full(self.n_runs, np.nan)
        self.best_genome = np.full((self.n_runs, self.n_genes), np.nan)

    @property
    def shape(self) -> tuple[int, int, int]:
        """(runs, P, n_genes): the shape of every ask."""
        return (self.n_runs, self.config.population, self.n_genes)

    @abstractmethod
    def start(self, rngs: list[np.random.Generator]) -> None:
        """Set up run k from generator k (consumed: the optimiser owns it from here on)."""

    @abstractmethod
    def ask(self) -> np.ndarray:
        """Candidates (R, P, n) of the next generation; asking twice without a tell returns
        the same candidates."""

    @abstractmethod
    def tell(self, candidates: np.ndarray, fitness: np.ndarray, descriptors=None) -> None:
        """The fitness (R, P) (and descriptors (R, P, m)) of the last ask's candidates."""

    def row_datasets(self) -> RowSpec:
        """Extra per-generation datasets of the run logs (see `row`)."""
        return {}

    def row_sizes(self) -> dict[str, int]:
        """Sizes of the dimensions `row_datasets` uses beyond candidate, gene, repetition."""
        return {}

    def row(self, k: int) -> dict[str, Any]:
        """Run k's extra datasets of the generation just told."""
        return {}

    def status(self, k: int) -> dict[str, Any]:
        """Run k's progress as a JSON-able mapping (the run log's per-generation `rng_state`
        column: checksummed with the row, not needed to resume)."""
        return {"generation": self.generation}

    def progress(self) -> float:
        """The mean fitness of the last tell, for the progress line."""
        return float(np.mean(self._last_fitness)) if hasattr(self, "_last_fitness") else np.nan

    def _track_best(self, candidates: np.ndarray, fitness: np.ndarray) -> None:
        runs = np.arange(self.n_runs)
        top = np.argmax(fitness, axis=1)
        improved = np.isnan(self.best_fitness) | (fitness[runs, top] > self.best_fitness)
        self.best_fitness = np.where(improved, fitness[runs, top], self.best_fitness)
        self.best_genome = np.where(improved[:, None], candidates[runs, top], self.best_genome)
        self._last_fitness = fitness

    def resume(self, rngs: list[np.random.Generator], rows: list[dict], generations: int,
               fitness: np.ndarray, descriptors=None, paths=None) -> None:  # fmt: skip
        """The state after `generations` logged generations: `start(rngs)`, then `replay` of
        run k's logged rows (`rows[k]`, as `runlog.read_run` gives them) with their aggregated
        fitness (G, R, P) and descriptors (G, R, P, m) or None."""
        self.start(rngs)
        cands = np.stack([r["candidates"][:generations] for r in rows], axis=1)
        self.replay(cands, fitness, descriptors, paths)

    def replay(self, candidates: np.ndarray, fitness: np.ndarray, descriptors=None,
               paths=None) -> None:  # fmt: skip
        """Rebuild the state of G logged generations: candidates (G, R, P, n), fitness
        (G, R, P), descriptors (G, R, P, m) or None. Each replayed ask must equal the logged
        candidates, else a PathError naming run k's file (`paths[k]`) and the generation."""
        for g in range(candidates.shape[0]):
            asked = self.ask()
            for k in range(self.n_runs):
                if not np.array_equal(asked[k], candidates[g, k]):
                    where = paths[k] if paths is not None else f"run {k}"
                    raise PathError(
                        where, f"generation {g}: replaying the log asks other candidates "
                        f"than it holds ({self.name} with other settings or another library "
                        "version?); `resume` cannot continue it bit-identically",
                    )  # fmt: skip
            self.tell(asked, fitness[g], None if descriptors is None else descriptors[g])


def config_from_table(table: dict[str, Any], where: str = "optimiser"):
    """The settings of an `[optimiser]` table: `name` picks the optimiser (required: a missing
    one silently ran DE with the other optimiser's settings refused or mistaken), the other keys
    are its config's fields; errors name the field as optimiser.<field>."""
    table = dict(table)
    if "name" not in table:
        raise FieldError(f"{where}.name", f"missing; expected one of {', '.join(OPTIMISERS)} "
                         "(for DE a [de] table alone will do)")  # fmt: skip
    name = table.pop("name")
    if isinstance(name, str) and ":" in name:  # a user's "package.module:Class" (plugin.py)
        from .plugin import PluginConfig

        return PluginConfig.from_table(name, table)
    if name not in OPTIMISERS:
        raise ValueError(f"{where}.name: expected one of {', '.join(OPTIMISERS)} or a plug-in "
                         f"'package.module:Class', got {name!r}")  # fmt: skip
    cls = config_class(name)
    check_keys(table, set(cls.__dataclass_fields__), where)
    try:
        return cls(**table)
    except FieldError as exc:  # "DEConfig.F: ..." -> "optimiser.F: ..."
        raise FieldError(f"{where}.{exc.field.split('.', 1)[-1]}", exc.message) from None


def config_class(name: str):
    if name == "de":
        from .de import DEConfig

        return DEConfig
    if name == "cmaes":
        from .cmaes import CMAESConfig

        return CMAESConfig
    from .map_elites import MAPElitesConfig

    return MAPElitesConfig


def make(name: str, config: Any, n_runs: int, n_genes: int) -> Optimiser:
    """The optimiser `name` of the registry (or a plug-in "package.module:Class", imported and
    its settings checked here) over n_runs runs of n_genes genes."""
    if name == "de":
        from .de import DEOptimiser

        return DEOptimiser(config, n_runs, n_genes)
    if name == "cmaes":
        from .cmaes import CMAES

        return CMAES(config, n_runs, n_genes)
    if name == "map_elites":
        from .map_elites import MAPElites

        return MAPElites(config, n_runs, n_genes)
    if ":" in name:
        from .plugin import PluginOptimiser

        return PluginOptimiser(config, n_runs, n_genes)
    raise ValueError(f"optimiser.name: expected one of {', '.join(OPTIMISERS)}, got {name!r}")


OPTIMISERS = ("de", "cmaes", "map_elites")  # built in; a "package.module:Class" is a plug-in


def config_json(name: str, config: Any) -> str:
    """The JSON of an optimiser's settings as run files record them."""
    return json.dumps({"name": name, **config.to_dict()})
