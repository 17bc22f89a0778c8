"""Experiment settings: one TOML file in runs/ describes a whole study (docs/model.md §5–8).

    name = "quick"              # outputs go to runs/<name>/ unless --out says otherwise
    seed = 2022                 # the experiment seed of docs/model.md §6
    arenas = [10.0, 30.0, 45.0]
    runs = 4                    # evolution runs per arena
    repetitions = 2             # spawns per candidate; fitness is their minimum (§5)
    retest_repetitions = 10     # held-out spawns per genome in the evolution summary
    arch = "cpu"
    fast_math = false           # Taichi's fast-math: off (results the same on every CPU); a
                                # run made with it on resumes only with it on
    [sim]                       # SimConfig fields (arena_size comes from `arenas`)
    duration = 600.0
    [de]                        # DEConfig fields (§7)
    population = 25
    generations = 100
    # or, for another optimiser (study/optimisers; docs/followups.md, C), instead of [de]:
    # aggregate = "median"      # of the repetitions: "min" (the study, default), "median", "mean"
    # [optimiser]
    # name = "cmaes"            # required: "de" (then the [de] fields) | "cmaes" | "map_elites"
    #                           # | a plug-in "package.module:Class" (optimisers/plugin.py)
    # population = 30           # plus that optimiser's fields
    [crossval]                  # re-tests (retests.RetestConfig): repetitions, arenas,
    repetitions = 30            # sizes (scalability), duration, seed

Unknown keys anywhere are an error that names them; so are wrong types and out-of-range values.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..backend import ARCHES
from ..config import (
    GENOME_SIZE,
    MAX_ROBOTS,
    SPAWN_BOX_RULES,
    SimConfig,
    check_bool,
    check_choice,
    check_duration,
    check_int,
    check_keys,
    fail,
    is_int,
    is_number,
    load_toml,
    setting,
    shown_names,
)  # fmt: skip
from .optimisers.base import config_from_table
from .optimisers.de import DEConfig

TOP_KEYS = ("name", "seed", "arenas", "runs", "repetitions", "retest_repetitions", "arch")
OPTIONAL_KEYS = ("aggregate", "fast_math")  # in experiment.json only where not the default
AGGREGATES = ("min", "median", "mean")  # of a candidate's repetitions: its fitness
RETEST_TABLES = ("crossval", "scalability", "behaviour")  # read by RetestConfig below
# Tables of the follow-ups' re-tests, read by their own modules (study/ratios.py, robustness.py).
FOLLOWUP_TABLES = ("ratios", "robustness", "adaptive")
# Tables of the other commands, keyed by their flags (read by the command line, `--config`).
COMMAND_TABLES = ("summary", "report", "animate", "bench")
MAX_ARENAS = 1000  # arenas of one experiment (the study has 3): every one's simulator at once
CLUSTER_TABLE = "cluster"  # where work units run (study.cluster.ClusterSpec); not a result


@dataclass(frozen=True)
class ExperimentConfig:
    """A whole evolution experiment: arenas x runs of DE on the model of `sim`."""

    name: str = setting("default", "the experiment's name: outputs go to runs/<name>/", "",
                        "ours")  # fmt: skip
    seed: int = setting(2022, "the experiment seed every spawn, reservoir and optimiser "
                        "stream derives from", "", "ours")  # fmt: skip
    arenas: tuple[float, ...] = setting((10.0, 30.0, 45.0), "arena sizes L, one evolution each",
                                        "m", "study")  # fmt: skip
    runs: int = setting(4, "evolution runs per arena (the study: 30)", "", "ours")
    repetitions: int = setting(2, "spawns per candidate, reduced by `aggregate`", "", "study")
    retest_repetitions: int = setting(10, "held-out spawns per genome in the summary", "",
                                      "ours")  # fmt: skip
    arch: str = setting("cpu", "the Taichi backend", "", "ours", ARCHES)
    sim: dict[str, Any] = setting(None, "[sim]: SimConfig fields, the model (arena_size comes "
                                  "from `arenas`)", "table", "", factory=dict)  # fmt: skip
    de: DEConfig = setting(None, "[de]: DE's settings (when there is no [optimiser])", "table",
                           "study", factory=DEConfig)  # fmt: skip
    optimiser: Any = setting(None, "[optimiser]: name = \"de\" | \"cmaes\" | \"map_elites\" "
                             "| a plug-in \"package.module:Class\", and its settings; None: DE "
                             "with [de]", "table", "follow-ups; ours")  # fmt: skip
    aggregate: str = setting("min", "how a candidate's repetitions reduce to its fitness", "",
                             "study (min); follow-ups (median)", AGGREGATES)  # fmt: skip
    fast_math: bool = setting(False, "Taichi's fast-math: results then depend on the CPU; run "
                              "files record it", "", "ours")  # fmt: skip

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or "/" in self.name:
            fail("name", "a non-empty name without '/'", self.name)
        if not is_int(self.seed) or self.seed < 0:
            fail("seed", "a non-negative integer", self.seed)
        arenas = self.arenas
        if isinstance(arenas, int | float):
            arenas = (arenas,)
        if not isinstance(arenas, list | tuple) or not arenas:
            fail("arenas", "a non-empty list of arena sizes in m", self.arenas)
        if len(arenas) > MAX_ARENAS:  # before the per-arena checks, which would take minutes
            fail("arenas", f"at most MAX_ARENAS = {MAX_ARENAS} arena sizes (each a simulator "
                 "of its own, held at once)", self.arenas)  # fmt: skip
        if not all(is_number(a) and a > 0 for a in arenas):
            fail("arenas", "positive arena sizes in m", self.arenas)
        arenas = tuple(float(a) for a in arenas)
        if len(set(arenas)) != len(arenas):
            fail("arenas", "distinct arena sizes", self.arenas)
        labels = [self.arena_folder(a) for a in arenas]
        if len(set(labels)) != len(labels):
            fail("arenas", "sizes that differ in their first 6 significant digits", self.arenas)
        object.__setattr__(self, "arenas", arenas)
        for name in ("runs", "repetitions", "retest_repetitions"):
            check_int(name, getattr(self, name))
        check_choice("arch", self.arch, ARCHES)
        if not isinstance(self.sim, dict):
            fail("sim", "a table of SimConfig fields", self.sim)
        if "arena_size" in self.sim:
            raise ValueError("sim.arena_size: set the arena sizes with `arenas`, not in [sim]")
        if not isinstance(self.de, DEConfig):
            fail("de", "a DEConfig", self.de)
        check_choice("aggregate", self.aggregate, AGGREGATES)
        check_bool("fast_math", self.fast_math)
        if self.optimiser is not None and type(self.optimiser).__name__ not in (
            "CMAESConfig", "MAPElitesConfig", "PluginConfig"):  # fmt: skip
            fail("optimiser", "a CMAESConfig, a MAPElitesConfig, a PluginConfig or None (DE)",
                 self.optimiser)  # fmt: skip
        for a in arenas:  # validate the model once per arena, so errors surface before any run
            cfg = self.sim_config(a)
            for name, t in cfg.unreached_times().items():
                fail(f"sim.{name}", "a time before the end of an evaluation (duration = "
                     f"{cfg.duration:g} s), else it never happens", t)  # fmt: skip
        cfg = self.sim_config(arenas[0])
        genes = cfg.genome_size  # the layout's genes per controller ([sim] groups)
        if self.optimiser is None and self.de.n_genes != genes:
            per = cfg.layout.n_genes
            if self.de.n_genes != GENOME_SIZE and (per == 0 or self.de.n_genes % per):
                # neither the default nor the genome of any number of groups
                fail("de.n_genes", f"the model's genome size, {genes} ([sim] groups, "
                     f"[sim] controller)", self.de.n_genes)  # fmt: skip
            object.__setattr__(self, "de", dataclasses.replace(self.de, n_genes=genes))

    def sim_config(self, arena: float) -> SimConfig:
        """The SimConfig of one arena; errors name the field as sim.<field>."""
        try:
            return SimConfig.from_dict({**self.sim, "arena_size": float(arena)}, where="sim")
        except ValueError as exc:
            msg = str(exc)
            raise ValueError(msg if msg.startswith("sim") else f"sim.{msg}") from None

    def simulators(self) -> list[tuple[SimConfig, int]]:
        """(model, swarms) of the batched simulator each arena's evolution runs: every run's
        candidates x repetitions at once (what `sim.limits.check_fits` checks up front)."""
        swarms = self.runs * self.population * self.repetitions
        return [(self.sim_config(a), swarms) for a in self.arenas]

    def optimiser_arrays(self, runs: int) -> list[tuple[str, int, str, str]]:
        """What the optimisers of `runs` runs hold beside the simulators, for `check_fits`'s
        `extra`: MAP-Elites' archives (cells x genes each); DE's and CMA-ES's P x n are
        nothing beside a batch of swarms."""
        if self.optimiser_name != "map_elites":
            return []
        c = self.optimiser
        size = runs * c.archive_bytes(self.n_genes)
        cells = " x ".join(map(str, c.cells))
        return [("optimiser.cells", size, f"{runs} MAP-Elites archive{'s' if runs > 1 else ''} "
                 f"(one per run and arena) of {cells} = {c.n_cells:,} cells of "
                 f"{self.n_genes} genes", "use fewer cells")]  # fmt: skip

    @property
    def total_runs(self) -> int:
        """Runs over every arena (`runs` per arena): the experiment's run files."""
        return len(self.arenas) * self.runs

    @property
    def optimiser_name(self) -> str:
        """ "de", "cmaes", "map_elites" or a plug-in's "package.module:Class"."""
        if self.optimiser is None:
            return "de"
        kind = type(self.optimiser).__name__
        if kind == "PluginConfig":
            return self.optimiser.spec
        return "cmaes" if kind == "CMAESConfig" else "map_elites"

    @property
    def opt(self):
        """The settings of the optimiser that runs: `de`, or `optimiser`."""
        return self.de if self.optimiser is None else self.optimiser

    @property
    def population(self) -> int:
        """Candidates per generation and run (DE's population, CMA-ES's popsize, MAP-Elites'
        batch over all emitters)."""
        return self.opt.population

    @property
    def generations(self) -> int:
        return self.opt.generations

    @property
    def n_genes(self) -> int:
        """Genes per candidate: DE's `n_genes`; the model's genome size for the others."""
        if self.optimiser is None:
            return self.de.n_genes
        return self.sim_config(self.arenas[0]).genome_size

    def arena_folder(self, arena: float) -> str:
        """Directory name of an arena: arena10, arena30, arena12.5."""
        return f"arena{arena:g}"

    def to_dict(self) -> dict[str, Any]:
        out = {k: getattr(self, k) for k in TOP_KEYS}
        out["arenas"] = list(self.arenas)
        out["sim"] = dict(self.sim)
        # DE experiments keep exactly the keys they had before the other optimisers existed
        if self.optimiser is None:
            out["de"] = self.de.to_dict()
        else:
            out["optimiser"] = {"name": self.optimiser_name, **self.optimiser.to_dict()}
        if self.aggregate != "min":
            out["aggregate"] = self.aggregate
        if self.fast_math:  # experiments before the setting existed keep their keys
            out["fast_math"] = True
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    def replace(self, **changes: Any) -> ExperimentConfig:
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "experiment") -> ExperimentConfig:
        if not isinstance(data, dict):
            raise ValueError(f"{where}: expected a table of settings")
        tables = ("sim", "de", "optimiser", *RETEST_TABLES, *FOLLOWUP_TABLES, *COMMAND_TABLES,
                  CLUSTER_TABLE)  # fmt: skip
        unknown = sorted(set(data) - {*TOP_KEYS, *OPTIONAL_KEYS} - set(tables))
        if unknown:
            raise ValueError(
                f"{where}: unknown key(s) {shown_names(unknown)}; accepted: "
                f"{', '.join((*TOP_KEYS, *OPTIONAL_KEYS))}, [{'], ['.join(tables)}]"
            )
        values = {k: data[k] for k in (*TOP_KEYS, *OPTIONAL_KEYS) if k in data}
        if "arenas" in values and isinstance(values["arenas"], list):
            values["arenas"] = tuple(values["arenas"])
        sim = data.get("sim", {})
        if not isinstance(sim, dict):
            raise ValueError(f"{where}: [sim] must be a table of SimConfig fields")
        de = data.get("de", {})
        if not isinstance(de, dict):
            raise ValueError(f"{where}: [de] must be a table of DEConfig fields")
        optimiser = None
        if "optimiser" in data:
            table = data["optimiser"]
            if not isinstance(table, dict):
                raise ValueError(f"{where}: [optimiser] must be a table (name = ... and its "
                                 "settings)")  # fmt: skip
            if "de" in data:
                raise ValueError("optimiser: [de] and [optimiser] exclude each other; put the "
                                 "DE settings in [optimiser] with name = 'de', or keep [de] "
                                 "alone")  # fmt: skip
            optimiser = config_from_table(table, where="optimiser")
            if isinstance(optimiser, DEConfig):
                de, optimiser = optimiser, None
        if isinstance(de, dict):
            de = DEConfig.from_dict(de, where="de")
        return cls(sim=dict(sim), de=de, optimiser=optimiser, **values)

    @classmethod
    def from_toml(cls, path: str | Path) -> ExperimentConfig:
        return cls.from_dict(load_toml(path), where=str(path))

    @classmethod
    def from_json(cls, text: str) -> ExperimentConfig:
        return cls.from_dict(json.loads(text))

    def with_overrides(self, **flags: Any) -> ExperimentConfig:
        """Apply command-line flags (None = not given): arenas, runs, duration, generations,
        population, seed, arch, fast_math."""
        top = {k: flags[k] for k in ("arenas", "runs", "seed", "arch", "fast_math")
               if flags.get(k) is not None}  # fmt: skip
        sim = dict(self.sim)
        if flags.get("duration") is not None:
            sim["duration"] = float(flags["duration"])
        opt = self.opt.to_dict()
        for k in ("generations", "population"):
            if flags.get(k) is not None:
                opt[k] = flags[k]
        if self.optimiser is None:
            return dataclasses.replace(self, sim=sim, de=DEConfig.from_dict(opt, where="de"),
                                       **top)  # fmt: skip
        new = config_from_table({"name": self.optimiser_name, **opt}, where="optimiser")
        return dataclasses.replace(self, sim=sim, optimiser=new, **top)


def check_retest_tables(path: str | Path) -> None:
    """The re-test tables of an experiment file ([crossval], [scalability], [behaviour],
    [ratios], [robustness], [adaptive]) read as their commands read them, errors and all:
    `evolve` checks them before it starts, so that a typo there surfaces now, not after the
    evolution (it ignored them)."""
    import importlib

    data = load_toml(path)
    for kind in RETEST_TABLES:
        if kind in data:
            RetestConfig.load(kind, path)
    for table in FOLLOWUP_TABLES:
        if table in data:
            module = importlib.import_module(f"{__package__}.{table}")
            getattr(module, f"{table.capitalize()}Config").load(path)


def table_values(cls, table: str, path: str | Path | None, flags: dict[str, Any],
                 exclude: set[str] = frozenset()) -> dict[str, Any]:  # fmt: skip
    """A re-test's settings: the TOML table [table] of `path` (its keys the fields of dataclass
    `cls`, less `exclude`; unknown ones are an error naming them), then the flags that are not
    None; lists become tuples. The class's defaults fill the rest."""
    values: dict[str, Any] = {}
    if path is not None:
        found = load_toml(path).get(table, {})
        check_keys(found, {f.name for f in dataclasses.fields(cls)} - set(exclude),
                   f"{path} [{table}]")  # fmt: skip
        values.update(found)
    values.update({k: v for k, v in flags.items() if v is not None})
    return {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}


def check_scope(table: str, arenas: Any, duration: Any, seed: Any) -> tuple[float, ...] | None:
    """The fields every re-test shares, checked with errors naming `table.<field>`: arenas
    (None, or distinct positive sizes in m: returned as a tuple of floats), duration (None or
    seconds > 0) and seed (None or an integer >= 0)."""
    if arenas is not None:
        a = arenas if isinstance(arenas, list | tuple) else (arenas,)
        if not a or not all(is_number(x) and x > 0 for x in a):
            fail(f"{table}.arenas", "positive sizes in m", a)
        if len(set(a)) != len(a):
            fail(f"{table}.arenas", "distinct sizes", a)
        arenas = tuple(float(x) for x in a)
    if duration is not None:
        check_duration(f"{table}.duration", duration)
    if seed is not None and not (is_int(seed) and seed >= 0):
        fail(f"{table}.seed", "a non-negative integer", seed)
    return arenas


RETEST_DEFAULTS = {  # held-out spawns per condition
    "crossval": 30,
    "scalability": 30,
    "behaviour": 5,
}


@dataclass(frozen=True)
class RetestConfig:
    """Settings of one re-test; a `[crossval]`, `[scalability]` or `[behaviour]` TOML table."""

    kind: str = "crossval"
    repetitions: int = 30
    arenas: tuple[float, ...] | None = None  # None: every arena of the experiment
    sizes: tuple[int, ...] = (5, 14, 50)  # scalability only
    duration: float | None = None  # None: the experiment's
    seed: int | None = None  # None: the experiment's
    measures: bool = False  # behaviour only: also the behaviour measures (`sim.measures`)
    # None: the experiment's spawn box; else one of SPAWN_BOX_RULES for the re-test (e.g.
    # "scaled" where the L/10 box of a small arena cannot hold the swarm)
    spawn_box_rule: str | None = None

    def __post_init__(self) -> None:
        check_choice("kind", self.kind, tuple(RETEST_DEFAULTS))
        if self.spawn_box_rule is not None:
            check_choice(f"{self.kind}.spawn_box_rule", self.spawn_box_rule, SPAWN_BOX_RULES)
        check_bool(f"{self.kind}.measures", self.measures)
        if self.measures and self.kind != "behaviour":
            fail(f"{self.kind}.measures", "false (only the behaviour recording has measures)",
                 self.measures)  # fmt: skip
        check_int(f"{self.kind}.repetitions", self.repetitions)
        arenas = check_scope(self.kind, self.arenas, self.duration, self.seed)
        object.__setattr__(self, "arenas", arenas)
        s = self.sizes if isinstance(self.sizes, list | tuple) else (self.sizes,)
        if not s or not all(is_int(n) and 1 <= n <= MAX_ROBOTS for n in s):
            fail(f"{self.kind}.sizes", f"swarm sizes from 1 to {MAX_ROBOTS}", s)
        if len(set(s)) != len(s):
            fail(f"{self.kind}.sizes", "distinct swarm sizes", s)
        object.__setattr__(self, "sizes", tuple(s))

    @classmethod
    def load(cls, kind: str, path: str | Path | None = None, **flags: Any) -> RetestConfig:
        """Defaults, then the TOML table [kind] of `path`, then flags that are not None."""
        values = table_values(cls, kind, path, flags, exclude={"kind"})
        values.setdefault("repetitions", RETEST_DEFAULTS.get(kind, 30))
        return cls(kind=kind, **values)

    def sim_config(self, exp: ExperimentConfig, arena: float) -> SimConfig:
        """The model of a re-test condition: the experiment's in `arena`, with this re-test's
        duration and spawn box where set."""
        cfg = exp.sim_config(arena)
        changes: dict[str, Any] = {}
        if self.duration is not None:
            changes["duration"] = float(self.duration)
        if self.spawn_box_rule is not None:
            changes["spawn_box_rule"] = self.spawn_box_rule
        return cfg.replace(**changes) if changes else cfg

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        if self.spawn_box_rule is None:  # absent: older re-test files' settings compare equal
            out.pop("spawn_box_rule")
        return out
