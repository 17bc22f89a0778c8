"""The ratios re-test of the heterogeneous follow-up (docs/followups.md, docs/model.md "Reality
gap"): each
two-group best controller with other group mixes, started at other distances from the peak.

Group mix r: n0 = int(N r) robots run controller 0 and n1 = int(N (1 - r)) run controller 1
(so N = 10 and r = 0.25 or 0.75 gives 9 robots, as in the follow-up's own table). Spawn
distance fraction s: the spawn box centre lies at s times the experiment's `spawn_distance`
(0.4 L) from the arena centre, so s = 1 is the evolution's spawn and s = 0 starts on the peak.
Held-out spawn seeds: key (7, 0, arena in mm, distance index, repetition), the same for every
mix at one distance (a paired design across mixes), disjoint from every other purpose.

`ratios.h5`: fitness (controller_arena, ratio, distance, repetition), with the group sizes,
seeds, the controllers and provenance, every dataset with its CF-style long_name and units
(VARIABLES; docs/runlog.md); the statistics compare every mix with the evolved one at each
distance (Mann-Whitney U).
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..backend import backend_info
from ..config import check_int, fail, is_number
from ..sim.limits import check_fits
from ..sim.seeds import arena_millimetres, retest_seeds
from . import interrupts
from .experiment import ExperimentConfig, check_scope, table_values
from .fsio import check_regular
from .h5io import atomic_file, fixed_dims, label_datasets, labels_of, now, provenance, write_array
from .rundir import (
    Controller,
    best_controllers,
    changed_sources,
    record_written,
    run_sources,
    writer_lock,
)
from .stats import describe, mann_whitney

SCHEMA_VERSION = 1
DIMS = ("controller_arena", "ratio", "distance", "repetition")
# CF-style (long_name, units) of ratios.h5's datasets beyond h5io.SHARED_LABELS
VARIABLES = {
    "ratio": ("share r of the robots running controller 0", "1"),
    "group_sizes": ("robots running each controller (n0, n1)", "1"),
}


def _fractions(name: str, values: Any) -> tuple[float, ...]:
    v = values if isinstance(values, list | tuple) else (values,)
    if not v or not all(is_number(x) and 0 <= x <= 1 for x in v) or len(set(v)) != len(v):
        fail(f"ratios.{name}", "distinct fractions in [0, 1]", values)
    return tuple(float(x) for x in v)


@dataclass(frozen=True)
class RatiosConfig:
    """The `[ratios]` TOML table: repetitions per cell, the group mixes r (the share of
    controller 0), the spawn distance fractions s, arenas (None: every arena with a best
    controller), duration (None: the experiment's) and seed (None: the experiment's)."""

    repetitions: int = 60
    ratios: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
    distances: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
    arenas: tuple[float, ...] | None = None
    duration: float | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        check_int("ratios.repetitions", self.repetitions)
        object.__setattr__(self, "ratios", _fractions("ratios", self.ratios))
        object.__setattr__(self, "distances", _fractions("distances", self.distances))
        arenas = check_scope("ratios", self.arenas, self.duration, self.seed)
        object.__setattr__(self, "arenas", arenas)

    @classmethod
    def load(cls, path: str | Path | None = None, **flags: Any) -> RatiosConfig:
        """Defaults, then the table [ratios] of `path`, then flags that are not None."""
        return cls(**table_values(cls, "ratios", path, flags))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def group_sizes(n_robots: int, ratio: float) -> tuple[int, int]:
    """(n0, n1) = (int(N r), int(N (1 - r))), the follow-up's rounding (may sum to N - 1)."""
    return int(n_robots * ratio), int(n_robots * (1.0 - ratio))


def ratios(exp: ExperimentConfig, best: dict[float, Controller], rc: RatiosConfig) -> dict:
    """fitness (controller_arena, ratio, distance, repetition) of every two-group controller.

    One batched simulator per (controller, mix) steps every distance x repetition at once."""
    from ..sim import seeds as seedlib
    from ..sim.evaluate import simulator_for  # Taichi: the report reads this module without it

    ctrl = [a for a in sorted(best) if rc.arenas is None or a in rc.arenas]
    if not ctrl:
        raise ValueError(f"--arena: none of {list(rc.arenas)} has a best controller")
    seed = exp.seed if rc.seed is None else rc.seed
    R, D = rc.repetitions, len(rc.distances)
    base = {a: _cfg(exp, a, rc) for a in ctrl}
    for a in ctrl:
        if base[a].n_controllers != 2:
            raise ValueError(
                f"ratios: the {a:g} m experiment evolved {base[a].n_controllers} controller(s) "
                "per swarm; the ratios re-test needs a two-group one ([sim] groups = [n0, n1])"
            )
        for r in rc.ratios:  # memory of every condition, before the first one runs
            n0, n1 = group_sizes(base[a].n_robots, r)
            check_fits([(base[a].replace(n_robots=n0 + n1, groups=(n0, n1)), D * R)])
    fit = np.empty((len(ctrl), len(rc.ratios), D, R))
    seeds = np.empty((len(ctrl), D, R), dtype=np.uint64)
    sizes = np.empty((len(ctrl), len(rc.ratios), 2), dtype=np.int64)
    for c, a in enumerate(ctrl):
        mm = arena_millimetres(a)
        for d in range(D):
            seeds[c, d] = retest_seeds(seed, "ratios", mm, d, R)
        for i, r in enumerate(rc.ratios):
            interrupts.check()
            n0, n1 = group_sizes(base[a].n_robots, r)
            sizes[c, i] = n0, n1
            cfg = base[a].replace(n_robots=n0 + n1, groups=(n0, n1))
            pos, head = zip(*[
                seedlib.spawn(cfg.replace(spawn_distance=cfg.spawn_distance * s), seeds[c, d])
                for d, s in enumerate(rc.distances)
            ], strict=True)  # fmt: skip
            sim = simulator_for(cfg, D * R)
            sim.set_state(np.concatenate(pos), np.concatenate(head),
                          noise_seeds=seeds[c].reshape(-1))  # fmt: skip
            sim.set_controllers(np.repeat(best[a].genome[None], D * R, axis=0), best[a].reservoir)
            fit[c, i] = sim.run().fitness.reshape(D, R)
    return {"fitness": fit, "seeds": seeds, "group_sizes": sizes,
            "controller_arena": np.array(ctrl), "ratio": np.array(rc.ratios),
            "distance": np.array(rc.distances)}  # fmt: skip


def _cfg(exp: ExperimentConfig, arena: float, rc: RatiosConfig):
    cfg = exp.sim_config(arena)
    return cfg if rc.duration is None else cfg.replace(duration=float(rc.duration))


def evolved_ratio(exp: ExperimentConfig, arena: float) -> float:
    """The group mix the controllers were evolved with: n0 / N."""
    cfg = exp.sim_config(arena)
    return cfg.groups[0] / cfg.n_robots


def statistics(result: dict, own: dict[float, float]) -> list[dict]:
    """Per controller and distance: each mix against the evolved mix `own[arena]` (when it is
    one of the tested mixes), Mann-Whitney U on the repetitions."""
    rows = []
    for c, arena in enumerate(result["controller_arena"]):
        hits = np.flatnonzero(np.isclose(result["ratio"], own[float(arena)]))
        if not len(hits):
            continue
        i = int(hits[0])
        for d, s in enumerate(result["distance"]):
            for j, r in enumerate(result["ratio"]):
                if j != i:
                    t = mann_whitney(result["fitness"][c, i, d], result["fitness"][c, j, d])
                    own_r = float(result["ratio"][i])
                    rows.append({"controller_arena": float(arena), "distance": float(s),
                                 "own": own_r, "other": float(r), **t})  # fmt: skip
    return rows


def format_table(result: dict) -> str:
    """Mean fitness per mix (rows) and distance (columns), one table per controller."""
    lines = []
    for c, arena in enumerate(result["controller_arena"]):
        lines += [
            f"ratios, {arena:g} m controller: mean fitness over {result['fitness'].shape[-1]} "
            "held-out spawns (rows: share r of controller 0, robots n0 + n1; columns: spawn "
            "distance fraction s)",
            "| r (n0 + n1) | " + " | ".join(f"s = {s:g}" for s in result["distance"]) + " |",
            "|---" * (len(result["distance"]) + 1) + "|",
        ]
        for i, r in enumerate(result["ratio"]):
            n0, n1 = result["group_sizes"][c, i]
            cells = [f"{describe(result['fitness'][c, i, d])['mean']:.3f}"
                     for d in range(len(result["distance"]))]  # fmt: skip
            lines.append(f"| {r:g} ({n0} + {n1}) | " + " | ".join(cells) + " |")
        best = result["ratio"][np.argmax(result["fitness"][c].mean(axis=-1), axis=0)]
        lines.append(
            "best mix per distance: "
            + ", ".join(
                f"s = {s:g}: r = {b:g}" for s, b in zip(result["distance"], best, strict=True)
            )
        )
    return "\n".join(lines)


def write(path: Path, result: dict, exp: ExperimentConfig, best: dict[float, Controller],
          rc: RatiosConfig, stats: list[dict], sources: dict[str, str]) -> None:  # fmt: skip
    with atomic_file(path) as f:
        f.attrs.update(schema_version=SCHEMA_VERSION, kind="ratios", status="complete",
                       created_time=now(), experiment_json=exp.to_json(),
                       retest_json=json.dumps(rc.to_dict()), statistics_json=json.dumps(stats),
                       sources_json=json.dumps(sources, sort_keys=True),
                       **provenance(backend_info()))  # fmt: skip
        for d in DIMS[:3]:
            f.create_dataset(d, data=result[d]).make_scale(d)
        write_array(f, "fitness", result["fitness"], DIMS)
        write_array(f, "seeds", result["seeds"], ("controller_arena", "distance", "repetition"))
        write_array(f, "group_sizes", result["group_sizes"], ("controller_arena", "ratio", "group"))
        ctl = [best[a] for a in result["controller_arena"]]
        write_array(f, "genome", np.stack([c.genome for c in ctl]), ("controller_arena", "gene"))
        res = np.stack([c.reservoir for c in ctl])  # (controller_arena, group, hidden, input)
        write_array(
            f, "reservoir", res, ("controller_arena", *fixed_dims(res.shape[1:], grouped=True))
        )
        write_array(f, "run", np.array([c.run for c in ctl]), ("controller_arena",))
        label_datasets(f, VARIABLES)


def read(path: str | Path) -> dict:
    """A complete ratios.h5 as plain arrays and its JSON attributes, with labels ({name:
    {"long_name", "units"}} of those arrays and of repetition, `h5io.labels_of`); ValueError
    otherwise."""
    import h5py

    try:
        with h5py.File(check_regular(path), "r") as f:
            if f.attrs.get("kind") != "ratios" or f.attrs.get("status") != "complete":
                raise ValueError(f"ratios: {path} is not a complete ratios re-test file")
            out = {k: f[k][()] for k in ("fitness", "controller_arena", "ratio", "distance",
                                         "group_sizes", "run")}  # fmt: skip
            for key in ("statistics", "retest", "experiment", "sources"):
                out[key] = json.loads(f.attrs[f"{key}_json"])
            out["labels"] = labels_of(f, ("fitness", *DIMS, "group_sizes", "run"), VARIABLES)
    except OSError as exc:
        raise ValueError(f"ratios: {path} is unreadable ({exc})") from None
    return out


def run_ratios(runs_dir: str | Path, rc: RatiosConfig, out: str | Path | None = None,
               overwrite: bool = False, echo=print) -> Path:  # fmt: skip
    """Compute, write and print the ratios re-test; a finished one is kept unless overwrite."""
    runs_dir = Path(runs_dir)
    path = Path(out) if out else runs_dir / "ratios.h5"
    with writer_lock(runs_dir, "ratios", path):
        if path.exists() and not overwrite:
            kept = read(path)
            echo(f"kept the finished ratios re-test {path} (--overwrite recomputes it)")
            for line in changed_sources(runs_dir, kept["sources"], path.name):
                warnings.warn(line, stacklevel=2)
            echo(format_table(kept))
            return path
        exp, best = best_controllers(runs_dir)
        sources = run_sources(runs_dir, exp)
        result = ratios(exp, best, rc)
        stats = statistics(result, {a: evolved_ratio(exp, a) for a in best})
        record_written(runs_dir, path)
        write(path, result, exp, best, rc, stats, sources)
        echo(format_table(result))
        echo(f"written: {path}")
    return path
