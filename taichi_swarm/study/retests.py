"""Re-tests of docs/model.md §8 on held-out spawns: flexibility (cross-validation) and
scalability of each arena's best controller, written to HDF5 with named dimensions.

Best controller of an arena: the final best-so-far genome of its run with the highest final
best-so-far fitness, with that run's reservoir. Held-out spawn seeds (docs/model.md §6):
cross-validation `(1, 0, 0, test arena in mm, r)`, scalability `(2, 0, arena in mm, N, r)`,
behaviour `(3, 0, arena in mm, 0, r)`; the same spawns for every controller tested in one arena,
so controllers are compared on identical spawns, and disjoint from evolution's (purpose 0).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from ..backend import backend_info
from ..sim.limits import check_fits
from ..sim.seeds import arena_millimetres, retest_seeds
from . import interrupts
from .experiment import ExperimentConfig, RetestConfig
from .h5io import atomic_file, fixed_dims, label_datasets, now, provenance, write_array
from .rundir import (
    RETEST_VARIABLES,
    Controller,
    best_controllers,
    changed_sources,
    read_retest,
    record_written,
    run_sources,
    writer_lock,
)
from .stats import describe, mann_whitney


def simulate(cfg, genome: np.ndarray, reservoir: np.ndarray, seeds: np.ndarray):
    """One controller on len(seeds) spawns: fitness (R,) and final positions (R, N, 2)."""
    from ..sim.evaluate import simulator_for  # Taichi: the report reads this module without it

    sim = simulator_for(cfg, len(seeds))
    sim.reset(seeds)
    sim.set_controllers(np.repeat(genome[None], len(seeds), axis=0), reservoir)
    out = sim.run()
    return out.fitness, sim.get_state()[0]


def run_here(fn, jobs: list[tuple]) -> list:
    """[fn(*job) for job in jobs] in this process, checking for an interrupt before each: how a
    re-test runs its conditions unless a cluster (`study.cluster.Units`) runs them."""
    out = []
    for job in jobs:
        interrupts.check()
        out.append(fn(*job))
    return out


def evaluate_condition(cfg, genomes: np.ndarray, reservoirs: np.ndarray,
                       seeds: np.ndarray) -> np.ndarray:  # fmt: skip
    """fitness (controllers, repetitions) of one batched re-test condition (a work unit)."""
    from ..sim.evaluate import evaluate  # Taichi: see `simulate`

    return evaluate(cfg, genomes, reservoirs, seeds, reduce=None)


def crossval(exp: ExperimentConfig, best: dict[float, Controller], rc: RetestConfig,
             units=run_here) -> dict:  # fmt: skip
    """fitness (controller arena, test arena, repetition) of every best controller everywhere.

    All controllers share each test arena's spawns and run in one batch per test arena (one
    work unit each: `units(fn, jobs)` runs them, here or on a cluster)."""
    seed = exp.seed if rc.seed is None else rc.seed
    tests = rc.arenas or exp.arenas
    ctrl = sorted(best)
    genomes = np.stack([best[a].genome for a in ctrl])
    reservoirs = np.stack([best[a].reservoir for a in ctrl])
    for arena in tests:  # memory of every condition, before the first one runs
        check_fits([(_cfg(exp, arena, rc), len(ctrl) * rc.repetitions)])
    fit = np.empty((len(ctrl), len(tests), rc.repetitions))
    seeds = np.empty((len(tests), rc.repetitions), dtype=np.uint64)
    for t, arena in enumerate(tests):
        seeds[t] = retest_seeds(seed, "crossval", arena_millimetres(arena), 0, rc.repetitions)
    jobs = [(_cfg(exp, arena, rc), genomes, reservoirs, np.tile(seeds[t], (len(ctrl), 1)))
            for t, arena in enumerate(tests)]  # fmt: skip
    for t, f in enumerate(units(evaluate_condition, jobs)):
        fit[:, t] = f
    return {"fitness": fit, "seeds": seeds, "controller_arena": np.array(ctrl),
            "test_arena": np.array(tests, float)}  # fmt: skip


def scalability(exp: ExperimentConfig, best: dict[float, Controller], rc: RetestConfig,
                units=run_here) -> dict:  # fmt: skip
    """fitness (controller arena, n_robots, repetition) of each controller in its own arena
    (one work unit per controller: `units(fn, jobs)` runs them, here or on a cluster)."""
    seed = exp.seed if rc.seed is None else rc.seed
    ctrl = [a for a in sorted(best) if rc.arenas is None or a in rc.arenas]
    if not ctrl:
        raise ValueError(f"--arena: none of {list(rc.arenas)} has a best controller")
    R, nmax = rc.repetitions, max(rc.sizes)
    for a in ctrl:  # memory of every condition, before the first one runs
        for N in rc.sizes:
            check_fits([(_cfg(exp, a, rc).replace(n_robots=N), R)])
    fit = np.empty((len(ctrl), len(rc.sizes), R))
    final = np.full((len(ctrl), len(rc.sizes), R, nmax, 2), np.nan, dtype=np.float32)
    seeds = np.empty((len(ctrl), len(rc.sizes), R), dtype=np.uint64)
    for c, a in enumerate(ctrl):
        for n, N in enumerate(rc.sizes):
            seeds[c, n] = retest_seeds(seed, "scalability", arena_millimetres(a), N, R)
    jobs = [([_cfg(exp, a, rc).replace(n_robots=N) for N in rc.sizes], best[a], seeds[c])
            for c, a in enumerate(ctrl)]  # fmt: skip
    for c, (f, positions) in enumerate(units(scale_controller, jobs)):
        fit[c] = f
        for n, N in enumerate(rc.sizes):
            final[c, n, :, :N] = positions[n]
    return {"fitness": fit, "seeds": seeds, "final_positions": final,
            "controller_arena": np.array(ctrl), "n_robots": np.array(rc.sizes)}  # fmt: skip


def scale_controller(cfgs: list, ctl: Controller, seeds: np.ndarray) -> tuple[np.ndarray, list]:
    """One controller at each swarm size of `cfgs` on seeds (sizes, R): fitness (sizes, R)
    and the final positions (R, N, 2) of each size (a work unit)."""
    fit, final = np.empty(seeds.shape), []
    for n, cfg in enumerate(cfgs):
        interrupts.check()
        fit[n], pos = simulate(cfg, ctl.genome, ctl.reservoir, seeds[n])
        final.append(pos)
    return fit, final


def _cfg(exp: ExperimentConfig, arena: float, rc: RetestConfig):
    return rc.sim_config(exp, arena)


# Files, statistics and tables ------------------------------------------------------------
OWN_AXIS = {"crossval": ("test_arena", "controller_arena"), "scalability": ("n_robots", None)}
SCHEMA_VERSION = 1


def statistics(kind: str, result: dict, own_n: int) -> list[dict]:
    """Per controller: its own condition (own arena / N = own_n) against each other one."""
    axis = result[OWN_AXIS[kind][0]]
    rows = []
    for c, arena in enumerate(result["controller_arena"]):
        own = arena if kind == "crossval" else own_n
        if own not in axis:
            continue
        i = int(np.flatnonzero(axis == own)[0])
        for j, other in enumerate(axis):
            if j != i:
                t = mann_whitney(result["fitness"][c, i], result["fitness"][c, j])
                rows.append({"controller_arena": float(arena), "own": np.asarray(own).item(),
                             "other": np.asarray(other).item(), **t})  # fmt: skip
    return rows


def comparisons(stats: list[dict], controller_arena: float) -> list[dict]:
    """The rows of `statistics` of one controller: its own condition against each other one.
    The one reader of the re-test's p-values: the table prints them and the figures mark
    them, both from the rows the file stores."""
    return [r for r in stats if np.isclose(float(r["controller_arena"]), float(controller_arena))]


def format_table(kind: str, result: dict, stats: list[dict]) -> str:
    axis_name = OWN_AXIS[kind][0]
    axis = result[axis_name]
    label = (lambda v: f"{v:g} m") if kind == "crossval" else (lambda v: f"N={v}")
    lines = [
        f"{kind}: fitness mean ± sd over {result['fitness'].shape[-1]} held-out spawns "
        f"(rows: controller evolved in; columns: {axis_name.replace('_', ' ')})",
        "| controller | " + " | ".join(label(v) for v in axis) + " |",
        "|---" * (len(axis) + 1) + "|",
    ]
    for c, arena in enumerate(result["controller_arena"]):
        cells = [describe(result["fitness"][c, j]) for j in range(len(axis))]
        cells = [f"{d['mean']:.3f} ± {d['sd']:.3f}" for d in cells]
        lines.append(f"| {arena:g} m | " + " | ".join(cells) + " |")
    for t in (r for arena in result["controller_arena"] for r in comparisons(stats, arena)):
        lines.append(
            f"{t['controller_arena']:g} m controller, {label(t['own'])} vs {label(t['other'])}: "
            f"Mann-Whitney U p = {t['p_value']:.3g}, rank-biserial r = {t['rank_biserial']:+.2f}"
        )
    return "\n".join(lines)


def write(path: Path, kind: str, result: dict, exp: ExperimentConfig,
          best: dict[float, Controller], rc: RetestConfig, stats: list[dict],
          sources: dict[str, str] | None = None, backend: dict | None = None) -> None:  # fmt: skip
    """`crossval.h5` / `scalability.h5`: the fitness table, seeds, controllers, provenance (of
    `backend`: what ran them, default this process's), and `sources_json`, the content hash of
    every run file it came from (`rundir.run_sources`); every dataset labelled with its
    long_name and units (`rundir.RETEST_VARIABLES`, `h5io.SHARED_LABELS`)."""
    dims = {"crossval": ("controller_arena", "test_arena", "repetition"),
            "scalability": ("controller_arena", "n_robots", "repetition")}[kind]  # fmt: skip
    with atomic_file(path) as f:
        f.attrs.update(schema_version=SCHEMA_VERSION, kind=kind, status="complete",
                       created_time=now(), experiment_json=exp.to_json(),
                       retest_json=json.dumps(rc.to_dict()), statistics_json=json.dumps(stats),
                       sources_json=json.dumps(sources or {}, sort_keys=True),
                       **provenance(backend or backend_info()))  # fmt: skip
        for d in dims[:2]:
            f.create_dataset(d, data=result[d]).make_scale(d)
        write_array(f, "fitness", result["fitness"], dims)
        if kind == "crossval":
            write_array(f, "seeds", result["seeds"], ("test_arena", "repetition"))
        else:
            write_array(f, "seeds", result["seeds"], dims)
            write_array(f, "final_positions", result["final_positions"],
                        (*dims, "robot", "xy"), compression="gzip")  # fmt: skip
        ctl = [best[a] for a in result["controller_arena"]]
        write_array(f, "genome", np.stack([c.genome for c in ctl]), ("controller_arena", "gene"))
        res = np.stack([c.reservoir for c in ctl])
        write_array(f, "reservoir", res, ("controller_arena", *fixed_dims(res.shape[1:])))
        write_array(f, "run", np.array([c.run for c in ctl]), ("controller_arena",))
        write_array(f, "evolution_fitness", np.array([c.fitness for c in ctl]),
                    ("controller_arena",))  # fmt: skip
        label_datasets(f, RETEST_VARIABLES)


def run_retest(kind: str, runs_dir: str | Path, rc: RetestConfig, out: str | Path | None = None,
               overwrite: bool = False, echo=print, units=None) -> Path:  # fmt: skip
    """Compute, write and print a crossval or scalability re-test; a finished one is kept.
    `units`: a cluster's `study.cluster.Units` to run the conditions on (default: here)."""
    runs_dir = Path(runs_dir)
    path = Path(out) if out else runs_dir / f"{kind}.h5"
    with writer_lock(runs_dir, kind, path):
        return _run_retest(kind, runs_dir, rc, path, overwrite, echo, units)


def _run_retest(kind: str, runs_dir: Path, rc: RetestConfig, path: Path, overwrite: bool,
                echo, units=None) -> Path:  # fmt: skip
    if path.exists() and not overwrite:
        kept = read_retest(path, kind)
        echo(f"kept the finished {kind} re-test {path} (--overwrite recomputes it)")
        for line in changed_sources(runs_dir, kept["sources"], path.name):
            warnings.warn(line, stacklevel=3)
        echo(format_table(kind, kept, kept["statistics"]))
        return path
    exp, best = best_controllers(runs_dir)
    sources = run_sources(runs_dir, exp)  # what the controllers came from
    result = (crossval if kind == "crossval" else scalability)(exp, best, rc, units or run_here)
    stats = statistics(kind, result, exp.sim_config(exp.arenas[0]).n_robots)
    record_written(runs_dir, path)
    write(path, kind, result, exp, best, rc, stats, sources, getattr(units, "backend", None))
    echo(format_table(kind, result, stats))
    echo(f"written: {path}")
    return path
