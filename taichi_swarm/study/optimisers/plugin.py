"""Your own optimiser inside `evolve` (docs/optimisers.md): `[optimiser] name =
"package.module:Class"`, the other keys of the table its settings.

The protocol a user's class follows (one instance per run; the project runs R of them side by
side, the way it runs its own optimisers):

    class MyOptimiser:
        def __init__(self, n_genes: int, population: int, rng: numpy.random.Generator,
                     **settings): ...
        def ask(self) -> numpy.ndarray: ...          # (population, n_genes) candidates
        def tell(self, candidates, fitness) -> None: ...  # fitness (population,): MAXIMISED

Fitness is maximised: a class that wraps a minimiser tells it `-fitness`. `rng` is run k's own
generator (the optimiser stream of run k, `sim.seeds.de_generator`); the class must draw every
random number from it (or from a seed drawn from it), so that a run is a function of the seed.
That is what resume rests on: without pickle, `resume` builds the instance anew from the same
generator and replays the logged generations (ask, then tell the logged fitness), checking that
every replayed ask equals the logged candidates; a class whose asks depend on anything else
(the clock, global random state, a library's own unseeded RNG) cannot resume and is told so in
one line naming the run file. `population` and `generations` are the project's (every
generation asks `population` candidates per run: one batched evaluation); the other keys are
passed to `__init__` as keywords, checked against its signature (a key it does not take, or a
required one missing, is one line naming `optimiser.<key>`), and a ValueError or TypeError of
`__init__` is one line naming `optimiser`. Genes are not clipped: bounds are the class's own.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...config import FieldError, fail, is_int, plugin_class, setting
from .base import Optimiser

FRAMEWORK_KEYS = ("population", "generations")  # the project's keys of a plug-in's table


@dataclass(frozen=True)
class PluginConfig:
    """A user's optimiser: its "package.module:Class" `spec`, `population` candidates per
    generation, `generations`, and `settings` (the table's other keys, (key, value) pairs
    sorted by key, JSON values) passed to the class as keywords."""

    spec: str = setting(None, "`name`: the class, \"package.module:Class\", on the Python "
                        "path", "", "yours")  # fmt: skip
    population: int = setting(30, "candidates asked per generation and run", "", "ours")
    generations: int = setting(100, "generations", "", "ours")
    settings: tuple = setting((), "the table's other keys, passed to the class's __init__ as "
                              "keywords", "", "yours")  # fmt: skip

    def __post_init__(self) -> None:
        if (
            not isinstance(self.spec, str)
            or self.spec.count(":") != 1
            or not all(self.spec.split(":"))
        ):
            fail("optimiser.name", "de, cmaes, map_elites or a plug-in 'package.module:Class'",
                 self.spec)  # fmt: skip
        if not is_int(self.population) or self.population < 1:
            fail("optimiser.population", "an integer >= 1", self.population)
        if not is_int(self.generations) or self.generations < 1:
            fail("optimiser.generations", "an integer >= 1", self.generations)
        settings = dict(self.settings)
        for key, value in settings.items():
            try:
                json.dumps(value, allow_nan=False)
            except (TypeError, ValueError):
                fail(f"optimiser.{key}", "a TOML value (a number, string, boolean, list or "
                     "table of those)", value)  # fmt: skip
        object.__setattr__(self, "settings", tuple(sorted(settings.items())))

    @classmethod
    def from_table(cls, spec: str, table: dict[str, Any]) -> PluginConfig:
        """The config of an `[optimiser]` table whose `name` is `spec` (name removed)."""
        table = dict(table)
        known = {k: table.pop(k) for k in FRAMEWORK_KEYS if k in table}
        return cls(spec, **known, settings=tuple(table.items()))

    def to_dict(self) -> dict[str, Any]:
        """The table's keys other than `name`: population, generations and the settings."""
        return {"population": self.population, "generations": self.generations,
                **dict(self.settings)}  # fmt: skip

    def replace(self, **changes: Any) -> PluginConfig:
        return dataclasses.replace(self, **changes)


def load_class(spec: str) -> type:
    """The user's class, imported (a FieldError naming optimiser.name when it cannot be)."""
    cls = plugin_class(spec, field="optimiser.name")
    if not inspect.isclass(cls) or not all(callable(getattr(cls, m, None)) for m in
                                           ("ask", "tell")):  # fmt: skip
        raise FieldError("optimiser.name", f"{spec!r} is not a class with ask() and tell() "
                         "(docs/optimisers.md, 'Your own optimiser')")  # fmt: skip
    return cls


def check_settings(cls: type, spec: str, settings: dict[str, Any]) -> None:
    """The settings against the signature of `cls.__init__(n_genes, population, rng, ...)`."""
    try:
        params = list(inspect.signature(cls).parameters.values())
    except (TypeError, ValueError):  # no signature to read (a C class): let __init__ judge
        return
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    if len(positional) < 3 and not any(p.kind == p.VAR_POSITIONAL for p in params):
        raise FieldError("optimiser.name", f"{spec}: __init__ must take (n_genes, population, "
                         "rng, **settings) (docs/optimisers.md)")  # fmt: skip
    takes_any = any(p.kind == p.VAR_KEYWORD for p in params)
    named = {p.name: p for p in (*positional[3:], *(p for p in params if p.kind ==
                                                    p.KEYWORD_ONLY))}  # fmt: skip
    for key in settings:
        if key not in named and not takes_any:
            accepted = ", ".join(sorted((*FRAMEWORK_KEYS, *named)))
            raise FieldError(f"optimiser.{key}", f"unknown setting of {spec}; accepted: "
                             f"name, {accepted}")  # fmt: skip
    for name, p in named.items():
        if p.default is p.empty and name not in settings:
            raise FieldError(f"optimiser.{name}", f"missing (required by {spec})")


class PluginOptimiser(Optimiser):
    """R instances of a user's class (the protocol of the module docstring), one per run."""

    def __init__(self, config: PluginConfig, n_runs: int, n_genes: int) -> None:
        if not isinstance(config, PluginConfig):
            raise ValueError(f"config: expected a PluginConfig, got {type(config).__name__}")
        super().__init__(config, n_runs, n_genes)
        self.name = config.spec
        self.cls = load_class(config.spec)
        check_settings(self.cls, config.spec, dict(config.settings))
        self.instances: list = []
        self._asked: np.ndarray | None = None

    def start(self, rngs: list[np.random.Generator]) -> None:
        settings = dict(self.config.settings)
        self.instances = []
        for rng in rngs:
            try:
                self.instances.append(self.cls(self.n_genes, self.config.population, rng,
                                               **settings))  # fmt: skip
            except (TypeError, ValueError) as exc:
                raise FieldError(
                    "optimiser",
                    f"{self.config.spec} refused its settings "
                    f"({type(exc).__name__}: {_first_line(exc)})",
                ) from None
        self.generation = 0
        self._asked = None

    def ask(self) -> np.ndarray:
        if self._asked is None:
            shape = (self.config.population, self.n_genes)
            asked = []
            for k, inst in enumerate(self.instances):
                x = np.asarray(inst.ask(), dtype=np.float64)
                if x.shape != shape or not np.all(np.isfinite(x)):
                    what = f"shape {x.shape}" if x.shape != shape else "non-finite genes"
                    raise FieldError("optimiser", f"{self.config.spec}.ask() of run {k} "
                                     f"returned {what}; expected finite candidates of shape "
                                     f"{shape} (population, genes)")  # fmt: skip
                asked.append(x.copy())
            self._asked = np.stack(asked)
        return self._asked.copy()

    def tell(self, candidates: np.ndarray, fitness: np.ndarray, descriptors=None) -> None:
        fitness = np.asarray(fitness, dtype=np.float64)
        for k, inst in enumerate(self.instances):
            inst.tell(candidates[k].copy(), fitness[k].copy())  # copies: theirs to keep
        self._track_best(candidates, fitness)
        self.generation += 1
        self._asked = None


def _first_line(exc: BaseException) -> str:
    text = str(exc)
    return text.splitlines()[0] if text else ""


__all__ = ["PluginConfig", "PluginOptimiser", "check_settings", "load_class"]
