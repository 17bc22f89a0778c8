"""The adaptive controller against the fixed heterogeneous and the homogeneous swarm
(docs/followups.md, issue 14): one re-test on shared held-out spawns.

Controllers, each the best of its experiment (`rundir.best_controllers`):
- "homogeneous": the homogeneous experiment's (one W_out for every robot);
- "heterogeneous": the two-group experiment's, groups by robot index as evolved;
- "adaptive (sim)": the same two W_outs in every robot, picked by its field reading in the
  bands of the follow-up's simulation code (re-drawn every control period);
- "adaptive (robots)": the same with the real robots' table, re-drawn every 0.25 s.
Each runs at the spawn distance fractions s (box centre at s times the experiment's
`spawn_distance` from the arena centre), with held-out seeds (8, 0, arena in mm, distance
index, repetition), the same for every controller (a paired design). `adaptive.h5`: fitness
(variant, distance, repetition), every dataset with its CF-style long_name and units
(VARIABLES; docs/runlog.md); the statistics compare each adaptive variant with each fixed
controller at every distance (Mann-Whitney U).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..backend import backend_info
from ..config import SimConfig, check_int, fail, is_number
from ..sim.limits import check_fits
from ..sim.seeds import arena_millimetres, retest_seeds
from . import interrupts
from .experiment import check_scope, table_values
from .fsio import check_regular
from .h5io import atomic_file, label_datasets, labels_of, now, provenance, write_array
from .rundir import best_controllers, record_written, run_sources, writer_lock
from .stats import describe, mann_whitney

SCHEMA_VERSION = 1
VARIANTS = ("homogeneous", "heterogeneous", "adaptive (sim)", "adaptive (robots)")
ROBOTS_INTERVAL = 0.25  # s: the real robots re-draw every 5th call of their 20 Hz loop
# CF-style (long_name, units) of adaptive.h5's datasets beyond h5io.SHARED_LABELS ("": text)
VARIABLES = {
    "variant": ("controller variant (VARIANTS)", ""),
}


@dataclass(frozen=True)
class AdaptiveConfig:
    """The `[adaptive]` TOML table: repetitions per cell, spawn distance fractions, duration
    (None: the heterogeneous experiment's) and seed (None: its seed)."""

    repetitions: int = 60
    distances: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
    duration: float | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        check_int("adaptive.repetitions", self.repetitions)
        d = self.distances if isinstance(self.distances, list | tuple) else (self.distances,)
        if not d or not all(is_number(x) and 0 <= x <= 1 for x in d) or len(set(d)) != len(d):
            fail("adaptive.distances", "distinct fractions in [0, 1]", self.distances)
        object.__setattr__(self, "distances", tuple(float(x) for x in d))
        check_scope("adaptive", None, self.duration, self.seed)

    @classmethod
    def load(cls, path: str | Path | None = None, **flags: Any) -> AdaptiveConfig:
        """Defaults, then the table [adaptive] of `path`, then flags that are not None."""
        return cls(**table_values(cls, "adaptive", path, flags))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def variant_configs(hetero: SimConfig, homo: SimConfig) -> dict[str, SimConfig]:
    """The model of each controller variant (module docstring)."""
    return {
        "homogeneous": homo,
        "heterogeneous": hetero,
        "adaptive (sim)": hetero.replace(group_policy="adaptive", adaptive_table="sim"),
        "adaptive (robots)": hetero.replace(
            group_policy="adaptive", adaptive_table="robots", adaptive_interval=ROBOTS_INTERVAL
        ),  # fmt: skip
    }


def _only_arena(runs_dir: Path, n_controllers: int):
    exp, best = best_controllers(runs_dir)
    if len(best) != 1:
        raise ValueError(f"adaptive: {runs_dir} has {len(best)} arenas; the re-test takes one")
    ((arena, ctl),) = best.items()
    cfg = exp.sim_config(arena)
    if cfg.n_controllers != n_controllers:
        raise ValueError(f"adaptive: {runs_dir} evolved {cfg.n_controllers} controller(s) per "
                         f"swarm; expected {n_controllers}")  # fmt: skip
    return exp, arena, ctl, cfg


def adaptive(hetero_dir: str | Path, homo_dir: str | Path, rc: AdaptiveConfig) -> dict:
    """fitness (variant, distance, repetition) on shared held-out spawns."""
    from ..sim import seeds as seedlib
    from ..sim.evaluate import simulator_for  # Taichi: the report reads this module without it

    exp, arena, het, hcfg = _only_arena(Path(hetero_dir), 2)
    _, arena_b, hom, bcfg = _only_arena(Path(homo_dir), 1)
    if arena_b != arena or bcfg.n_robots != hcfg.n_robots:
        raise ValueError(
            f"adaptive: the experiments differ in arena or swarm size ({arena:g} m, N = "
            f"{hcfg.n_robots} against {arena_b:g} m, N = {bcfg.n_robots})"
        )
    if rc.duration is not None:
        hcfg, bcfg = (c.replace(duration=float(rc.duration)) for c in (hcfg, bcfg))
    seed = exp.seed if rc.seed is None else rc.seed
    R, D = rc.repetitions, len(rc.distances)
    cfgs = variant_configs(hcfg, bcfg)
    check_fits([(c, D * R) for c in cfgs.values()])
    seeds = np.stack([retest_seeds(seed, "adaptive", arena_millimetres(arena), d, R)
                      for d in range(D)])  # fmt: skip
    fit = np.empty((len(VARIANTS), D, R))
    for v, name in enumerate(VARIANTS):
        interrupts.check()
        cfg = cfgs[name]
        ctl = hom if name == "homogeneous" else het
        pos, head = zip(*[seedlib.spawn(cfg.replace(spawn_distance=cfg.spawn_distance * s),
                                        seeds[d]) for d, s in enumerate(rc.distances)],
                        strict=True)  # fmt: skip
        sim = simulator_for(cfg, D * R)
        sim.set_state(np.concatenate(pos), np.concatenate(head), noise_seeds=seeds.reshape(-1))
        sim.set_controllers(np.repeat(ctl.genome[None], D * R, axis=0), ctl.reservoir)
        fit[v] = sim.run().fitness.reshape(D, R)
    return {"fitness": fit, "seeds": seeds, "variant": np.array(VARIANTS),
            "distance": np.array(rc.distances), "arena": arena,
            "runs": {"heterogeneous": het.run, "homogeneous": hom.run}}  # fmt: skip


def statistics(result: dict) -> list[dict]:
    rows = []
    fit, names = result["fitness"], list(result["variant"])
    for d, s in enumerate(result["distance"]):
        for a in ("adaptive (sim)", "adaptive (robots)"):
            for b in ("heterogeneous", "homogeneous"):
                t = mann_whitney(fit[names.index(a), d], fit[names.index(b), d])
                rows.append({"distance": float(s), "variant": a, "against": b, **t})
    return rows


def format_table(result: dict, stats: list[dict]) -> str:
    fit, names = result["fitness"], list(result["variant"])
    lines = [
        f"adaptive: mean ± sd fitness over {fit.shape[-1]} held-out spawns per spawn distance "
        "fraction s (the same spawns for every controller)",
        "| controller | " + " | ".join(f"s = {s:g}" for s in result["distance"]) + " |",
        "|---" * (len(result["distance"]) + 1) + "|",
    ]
    for v, name in enumerate(names):
        cells = [describe(fit[v, d]) for d in range(fit.shape[1])]
        lines.append(f"| {name} | " + " | ".join(f"{c['mean']:.3f} ± {c['sd']:.3f}"
                                                  for c in cells) + " |")  # fmt: skip
    for r in stats:
        lines.append(
            f"s = {r['distance']:g}: {r['variant']} vs {r['against']}: Mann-Whitney U p = "
            f"{r['p_value']:.3g}, rank-biserial r = {r['rank_biserial']:+.2f}"
        )
    return "\n".join(lines)


def write(path: Path, result: dict, stats: list[dict], exp, baseline, rc: AdaptiveConfig,
          sources: dict[str, str]) -> None:  # fmt: skip
    """`adaptive.h5`: the fitness table, seeds, statistics, both experiments and provenance."""
    with atomic_file(path) as f:
        f.attrs.update(schema_version=SCHEMA_VERSION, kind="adaptive", status="complete",
                       created_time=now(), experiment_json=exp.to_json(),
                       baseline_json=baseline.to_json(), retest_json=json.dumps(rc.to_dict()),
                       statistics_json=json.dumps(stats), runs_json=json.dumps(result["runs"]),
                       sources_json=json.dumps(sources, sort_keys=True),
                       **provenance(backend_info()))  # fmt: skip
        f.create_dataset("variant", data=result["variant"].astype("S")).make_scale()
        f.create_dataset("distance", data=result["distance"]).make_scale("distance")
        write_array(f, "fitness", result["fitness"], ("variant", "distance", "repetition"))
        write_array(f, "seeds", result["seeds"], ("distance", "repetition"))
        label_datasets(f, VARIABLES)


def read(path: str | Path) -> dict:
    """A complete adaptive.h5 as plain arrays and its JSON attributes, with labels ({name:
    {"long_name", "units"}} of those arrays and of repetition, `h5io.labels_of`); ValueError
    otherwise."""
    import h5py

    try:
        with h5py.File(check_regular(path), "r") as f:
            if f.attrs.get("kind") != "adaptive" or f.attrs.get("status") != "complete":
                raise ValueError(f"adaptive: {path} is not a complete adaptive re-test file")
            out = {"fitness": f["fitness"][()], "distance": f["distance"][()],
                   "variant": np.array([x.decode() for x in f["variant"][()]])}  # fmt: skip
            for key in ("statistics", "retest", "sources"):
                out[key] = json.loads(f.attrs[f"{key}_json"])
            out["labels"] = labels_of(f, ("fitness", "variant", "distance", "repetition"),
                                      VARIABLES)  # fmt: skip
    except OSError as exc:
        raise ValueError(f"adaptive: {path} is unreadable ({exc})") from None
    return out


def run_adaptive(hetero_dir: str | Path, homo_dir: str | Path, rc: AdaptiveConfig,
                 out: str | Path | None = None, echo=print) -> Path:  # fmt: skip
    """Compute, write (hetero_dir/adaptive.h5 by default) and print the re-test."""
    hetero_dir = Path(hetero_dir)
    path = Path(out) if out else hetero_dir / "adaptive.h5"
    with writer_lock(hetero_dir, "adaptive", path):
        exp, _ = best_controllers(hetero_dir)
        exp_b, _ = best_controllers(homo_dir)
        sources = {**run_sources(hetero_dir, exp),
                   **{f"{Path(homo_dir).name}/{k}": v
                      for k, v in run_sources(homo_dir, exp_b).items()}}  # fmt: skip
        result = adaptive(hetero_dir, homo_dir, rc)
        stats = statistics(result)
        record_written(hetero_dir, path)
        write(path, result, stats, exp, exp_b, rc, sources)
        echo(format_table(result, stats))
        echo(f"written: {path}")
    return path
