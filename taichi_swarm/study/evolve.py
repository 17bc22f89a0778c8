"""The evolution driver: every run of every arena advances generation by generation.

Per generation and arena, the candidates x repetitions of all runs form one batched `evaluate`
call (docs/model.md §7). Spawn seeds and reservoirs come from the experiment seed (§6);
the optimiser's generator k is `default_rng(SeedSequence(seed, spawn_key=(10, k)))`, shared by
run k of every arena like its reservoir and spawns (a paired design across arenas). The
optimiser (DE, CMA-ES or MAP-Elites: `optimisers.base`) is told the `aggregate` ("min" of the
study, "median", "mean") of each candidate's repetitions (docs/followups.md). Each generation is
committed to each run's HDF5 log atomically (`runlog`), and `resume=True` continues from the last
generation every run has, bit for bit: DE from its logged state, the others by replaying the
logged candidates and fitness.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import backend
from ..config import FieldError, SimConfig
from ..sim.evaluate import evaluate
from ..sim.limits import check_fits
from ..sim.plugins import plugin_record, source_record
from ..sim.seeds import PURPOSES, candidate_fixed, de_generator, run_fixed, spawn_seeds
from . import fsio, h5io, interrupts, runlog
from .experiment import ExperimentConfig
from .fsio import PathError
from .lock import experiment_lock
from .optimisers import base as optimisers
from .optimisers.base import Optimiser
from .optimisers.de import DEState, state_from_rows
from .rundir import (
    discard_temporaries,
    existing_outputs,
    foreign_files,
    load_experiment,
    not_this_run,
    remove_owned,
    run_paths,
    write_experiment,
)


def _check_resumable(out_dir: Path, exp: ExperimentConfig) -> None:
    """The stored experiment must equal this one, except that the generations may grow."""
    stored, wanted = load_experiment(out_dir).to_dict(), exp.to_dict()
    tables = ("sim", "de", "optimiser")
    keys = set(stored) | set(wanted)
    diff = [k for k in sorted(keys) if k not in (*tables, "arch", "fast_math")
            and stored.get(k) != wanted.get(k)]  # fmt: skip
    for table in tables:
        if table not in stored and table not in wanted:
            continue
        stored[table], wanted[table] = stored.get(table, {}), wanted.get(table, {})
        keys = sorted(set(stored[table]) | set(wanted[table]))
        diff += [f"{table}.{k}" for k in keys if k != "generations"
                 and stored[table].get(k) != wanted[table].get(k)]  # fmt: skip
    if diff:
        raise FieldError(
            "resume", f"{out_dir} was started with other settings ({', '.join(sorted(diff))} "
            "differ); use the same config, or `overwrite` to start again",
        )  # fmt: skip


@dataclass
class ArenaRuns:
    """The runs of one arena: its model, files, reservoirs (runs, ...) and their optimiser."""

    arena: float
    config: SimConfig
    paths: list[Path]
    reservoirs: np.ndarray
    opt: Optimiser
    runs: tuple[int, ...] = ()  # the run indices of paths and reservoirs (all, or a unit's)


def _read_for_resume(path: Path, exp: ExperimentConfig, a: ArenaRuns, k: int) -> dict:
    """A run file that resume may continue: whole (`runlog.verify`: every dataset one row per
    generation, every row its checksum) and run k of this experiment (its run index, seed,
    model, reservoir and sizes); otherwise a PathError saying what is wrong."""
    try:
        d = runlog.read_run(path)
    except PathError as exc:
        raise PathError(exc.path, f"{exc.message}; `resume` trusts none of it: restore the file, "
                        "or start again with `overwrite`") from None  # fmt: skip
    wrong = not_this_run(d, exp, a.arena, k, a.reservoirs[a.runs.index(k)])
    made = made_with_fast_math(d["attrs"])
    if made != exp.fast_math:
        wrong.append(f"it was computed with fast_math = {str(made).lower()}, and this run asks "
                     f"for {str(exp.fast_math).lower()}: resume it with fast_math = "
                     f"{str(made).lower()} (--fast-math {'on' if made else 'off'}) to continue "
                     "it bit for bit")  # fmt: skip
    if wrong:
        raise PathError(path, f"not run {k} of this experiment ({'; '.join(wrong)}); `resume` "
                        "cannot continue it")  # fmt: skip
    return d


def made_with_fast_math(attrs: dict) -> bool:
    """The fast-math setting a run file was computed with: its backend_fast_math attribute;
    files from before that attribute were all computed with Taichi's default, on."""
    return bool(attrs.get("backend_fast_math", True))


def _state_from_runs(rows: list[dict], generations: int) -> DEState:
    """The DE state after `generations` (>= 1) generations from each run's logged rows."""
    return state_from_rows(rows, generations)


def aggregate(fitness: np.ndarray, how: str) -> np.ndarray:
    """A candidate's fitness from its repetitions (..., R): "min" (the study, docs/model.md §5),
    "median" (the follow-ups: of 3) or "mean"."""
    if how == "min":
        return fitness.min(axis=-1)
    if how == "median":
        return np.median(fitness, axis=-1)
    if how == "mean":
        return fitness.mean(axis=-1)
    raise ValueError(f"aggregate: expected one of min, median, mean, got {how!r}")


def pick_descriptors(fitness: np.ndarray, measures: dict[str, np.ndarray],
                     names: tuple[str, ...]) -> np.ndarray:  # fmt: skip
    """Descriptors (..., m) of each candidate: the measures `names` (each (..., R)) of its one
    repetition whose fitness (..., R) is closest to the median, the first on ties
    (docs/followups.md)."""
    pick = median_repetition(fitness)[..., None]
    return np.stack([np.take_along_axis(measures[m], pick, axis=-1)[..., 0] for m in names],
                    axis=-1)  # fmt: skip


def median_repetition(fitness: np.ndarray) -> np.ndarray:
    """Index (...,) of the repetition whose fitness (..., R) is closest to the median, the first
    on ties (docs/followups.md: the repetition MAP-Elites takes the descriptors from)."""
    med = np.median(fitness, axis=-1, keepdims=True)
    return np.argmin(np.abs(fitness - med), axis=-1)


def run_evolution(
    exp: ExperimentConfig, out_dir: str | Path, resume: bool = False, overwrite: bool = False,
    show_progress: bool = True,
) -> Path:  # fmt: skip
    """Run (or resume) the experiment into out_dir, holding its lock; returns out_dir.
    `study.cluster` runs the same experiment as units (`prepare_directory`, `evolve_unit`)."""
    out_dir = Path(out_dir)
    if resume and overwrite:
        raise FieldError("resume", "`resume` and `overwrite` exclude each other; choose one")
    # field grids and arrays, MAP-Elites' archives, before any file is written
    check_fits(exp.simulators(), extra=exp.optimiser_arrays(exp.total_runs))
    with experiment_lock(out_dir, "evolve"):  # one writer: what follows reads and writes it
        _run_evolution(exp, out_dir, resume, overwrite, show_progress)
    return out_dir


def prepare_directory(exp: ExperimentConfig, out_dir: str | Path, resume: bool = False,
                      overwrite: bool = False) -> None:  # fmt: skip
    """What `run_evolution` does before its first generation, without Taichi: every check
    (and, for resume, every run file read and checked), then overwrite's removal and
    experiment.json with its manifest. The caller holds out_dir's lock (a cluster's driver)."""
    if resume and overwrite:
        raise FieldError("resume", "`resume` and `overwrite` exclude each other; choose one")
    _run_evolution(exp, Path(out_dir), resume, overwrite, False, prepare=True)


def evolve_unit(exp: ExperimentConfig, out_dir: str | Path, arena: float, runs: range,
                guard=None) -> dict:  # fmt: skip
    """Evolve runs `runs` of one arena into out_dir (a cluster's work unit), continuing each from
    its committed generations: the files a local run writes, bit for bit (timings aside: run k
    depends only on the experiment seed and k). The driver holds out_dir's lock and wrote
    experiment.json (`prepare_directory`); this writes only the unit's run files, and calls
    `guard()` before every commit (it raises when the driver no longer owns out_dir)."""
    t = time.perf_counter()
    _run_evolution(exp, Path(out_dir), True, False, False, unit=(float(arena), runs), guard=guard)
    return {"arena": float(arena), "runs": [runs.start, runs.stop],
            "seconds": time.perf_counter() - t}  # fmt: skip


def _run_evolution(
    exp: ExperimentConfig, out_dir: Path, resume: bool, overwrite: bool, show_progress: bool,
    prepare: bool = False, unit: tuple[float, range] | None = None, guard=None,
) -> None:  # fmt: skip
    existing = existing_outputs(out_dir)
    if existing and not (resume or overwrite):
        raise FieldError(
            "out_dir", f"{out_dir} already holds an experiment; `resume` continues it, "
            "`overwrite` replaces it",
        )  # fmt: skip
    if resume and not existing:
        raise FieldError("resume", f"{out_dir} holds no experiment to resume (no "
                         "experiment.json: nothing of one was saved, e.g. it was killed while "
                         "starting); run the same command without `resume` to start it",
                         )  # fmt: skip
    if overwrite and existing:  # remove only what the old experiment wrote (its manifest)
        foreign = foreign_files(out_dir)
        if foreign:
            more = f" and {len(foreign) - 8} more" if len(foreign) > 8 else ""
            raise FieldError(
                "overwrite", f"{out_dir} holds files its experiment did not write: "
                f"{', '.join(foreign[:8])}{more}; `overwrite` removes only the files "
                "experiment.json lists: move these away, or choose another `out_dir`",
            )  # fmt: skip
    arenas = []
    for arena in exp.arenas if unit is None else [unit[0]]:
        cfg = exp.sim_config(arena)
        ks = tuple(range(exp.runs) if unit is None else unit[1])
        res = np.stack([run_fixed(cfg, exp.seed, k) for k in ks])
        paths = [run_paths(out_dir, exp, arena)[k] for k in ks]
        opt = optimisers.make(exp.optimiser_name, exp.opt, len(ks), exp.n_genes)
        arenas.append(ArenaRuns(arena, cfg, paths, res, opt, runs=ks))
    done = {}
    if resume:  # read and check everything before touching anything
        _check_resumable(out_dir, exp)
        for a in arenas:
            for k, p in zip(a.runs, a.paths, strict=True):
                if p.exists():
                    done[p] = _read_for_resume(p, exp, a, k)
        most = max((d["generations"] for d in done.values()), default=0)
        if most > exp.generations:
            raise FieldError(
                "generations", f"{out_dir} already holds {most} generations; resume with at "
                f"least that many (asked for {exp.generations})",
            )  # fmt: skip
    g_start = min((done[p]["generations"] if p in done else 0
                   for a in arenas for p in a.paths), default=0)  # fmt: skip
    for a in arenas:  # the optimisers' states, before any file is touched (a replay may fail)
        rngs = [de_generator(exp.seed, k) for k in a.runs]
        if g_start == 0:
            a.opt.start(rngs)
        else:
            rows = [done[p] for p in a.paths]
            fit = np.stack([aggregate(r["candidate_fitness"][:g_start], exp.aggregate)
                            for r in rows], axis=1)  # fmt: skip
            desc = (np.stack([r["descriptors"][:g_start] for r in rows], axis=1)
                    if a.opt.needs_descriptors else None)  # fmt: skip
            a.opt.resume(rngs, rows, g_start, fit, desc, a.paths)
    if not prepare:
        backend.ensure_init(exp.arch, fast_math=exp.fast_math)
        info = backend.backend_info()
    if overwrite and existing:
        remove_owned(out_dir)
    fsio.make_dirs(out_dir)
    if unit is None:
        discard_temporaries(out_dir, [p for a in arenas for p in a.paths])  # a crash mid-commit
        runs = [str(p.relative_to(out_dir)) for a in arenas for p in a.paths]
        write_experiment(out_dir, exp, written=runs)  # lists the run files before they exist
    else:  # a unit touches only its own files: other units are writing theirs
        for p in (p for a in arenas for p in a.paths):
            fsio.discard(fsio.temporary(p))
    if prepare:
        return
    provenance = h5io.provenance(info)  # this segment's: resumes record their own
    plugins = plugin_record(exp.sim_config(exp.arenas[0]))  # module, name, source hash
    if ":" in exp.optimiser_name:  # a plug-in optimiser's code is recorded as well
        plugins["optimiser"] = source_record(exp.optimiser_name)
    if plugins:
        provenance["plugins_json"] = json.dumps(plugins, sort_keys=True)
    opt_attr = arenas[0].opt.config_attr
    opt_json = (json.dumps(exp.de.to_dict()) if exp.optimiser is None
                else optimisers.config_json(exp.optimiser_name, exp.optimiser))  # fmt: skip
    attrs_common = {
        "experiment_seed": exp.seed, "seed_sequence_entropy": str(exp.seed),
        "experiment_json": exp.to_json(), opt_attr: opt_json, **provenance,
    }  # fmt: skip
    if exp.optimiser is not None:
        attrs_common |= {"optimiser": exp.optimiser_name, "aggregate": exp.aggregate}
    P, R = exp.population, exp.repetitions
    for a in arenas:
        layout = None if exp.optimiser is None else runlog.optimiser_layout(a.opt.row_datasets())
        for i, (k, p) in enumerate(zip(a.runs, a.paths, strict=True)):
            if guard is not None:
                guard()
            if p not in done or g_start == 0:
                runlog.create(
                    p, reservoir=a.reservoirs[i], population=P, genes=exp.n_genes,
                    repetitions=R, attrs={**attrs_common, "run": k,
                                          "sim_config_json": a.config.to_json()},
                    segment=provenance, layout=layout, sizes=a.opt.row_sizes(),
                )  # fmt: skip
            else:
                if done[p]["generations"] > g_start:
                    runlog.truncate(p, g_start)
                runlog.begin_segment(p, g_start, provenance,
                                     experiment_json=attrs_common["experiment_json"],
                                     **{opt_attr: opt_json})  # fmt: skip
    bar = _progress(exp, g_start, show_progress)
    for g in range(g_start, exp.generations):
        t_gen = time.perf_counter()
        stats = []
        for a in arenas:
            interrupts.check()
            _generation(exp, a, g, guard)
            stats.append((a.arena, float(np.max(a.opt.best_fitness)), a.opt.progress()))
        rate = sum(len(a.runs) for a in arenas) * P * R / (time.perf_counter() - t_gen)
        if bar is not None:
            bar.set_postfix_str(
                " ".join(f"{L:g}m best={b:.3f} mean={m:.3f}" for L, b, m in stats)
                + f" | {rate:.0f} evals/s"
            )
            bar.update(1)
    if bar is not None:
        bar.close()
    for a in arenas:
        for p in a.paths:
            if guard is not None:
                guard()
            runlog.mark_complete(p)


def _generation(exp: ExperimentConfig, a: ArenaRuns, g: int, guard=None) -> None:
    """Ask, evaluate every run's candidates in one batched call, tell, commit each run
    (after `guard()`, if given)."""
    P, R, n = exp.population, exp.repetitions, exp.n_genes
    opt = a.opt
    cands = opt.ask()
    K = len(a.runs)
    seeds = spawn_seeds(exp.seed, PURPOSES["evolution"], a.runs, g, P, R)
    t = time.perf_counter()
    fixed = np.concatenate([candidate_fixed(a.config, exp.seed, k, g, P, a.reservoirs[i])
                            for i, k in enumerate(a.runs)])  # fmt: skip
    args = (a.config, cands.reshape(-1, n), fixed, seeds.reshape(-1, R))
    descriptors = None
    if opt.needs_descriptors:  # MAP-Elites: the behaviour measures of every repetition too
        names = tuple(exp.optimiser.descriptors)
        fit, measures = evaluate(*args, reduce=None, measures=names)
        fit = fit.reshape(K, P, R)
        descriptors = pick_descriptors(fit, {m: measures[m].reshape(K, P, R)
                                             for m in names}, names)  # fmt: skip
    else:
        fit = evaluate(*args, reduce=None).reshape(K, P, R)
    seconds = time.perf_counter() - t
    agg = aggregate(fit, exp.aggregate)
    opt.tell(cands, agg, descriptors)
    if guard is not None:
        guard()
    for k, path in enumerate(a.paths):
        row = {
            "candidates": cands[k], "candidate_fitness": fit[k], "seeds": seeds[k],
            "best_fitness": opt.best_fitness[k], "best_genome": opt.best_genome[k],
            "evaluation_seconds": seconds, **opt.row(k),
        }  # fmt: skip
        if exp.optimiser is not None:
            row["fitness"] = agg[k]
        runlog.append_generation(path, row, opt.status(k), g)


def saved_generations(out_dir: str | Path, exp: ExperimentConfig) -> tuple[int, int] | None:
    """(fewest, most) generations the runs of the experiment in out_dir hold now (resume
    continues from the fewest); None where out_dir holds no experiment.json. Reads only
    attributes, without HDF5 file locks, so it is quick and safe after an interrupt."""
    out_dir = Path(out_dir)
    if not (out_dir / "experiment.json").is_file():
        return None
    held = [runlog.held_generations(p) for a in exp.arenas for p in run_paths(out_dir, exp, a)]
    return min(held), max(held)


def _progress(exp: ExperimentConfig, g_start: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=exp.generations, initial=g_start, desc=f"evolve {exp.name}",
                unit="gen", dynamic_ncols=True)  # fmt: skip
