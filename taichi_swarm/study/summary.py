"""Evolution summary (docs/model.md §8–9): final best fitness per arena, held-out re-tests of
each run's final and generation-0 best genomes, and Mann-Whitney U tests between arenas.

The re-test spawns are purpose 4 of docs/model.md §6 with key (4, run, 0, 0, repetition): the same
held-out spawns for a run's final and generation-0 genome, so the two are compared pairwise.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np

from .. import backend
from ..sim.evaluate import evaluate
from ..sim.seeds import PURPOSES, spawn_seed
from . import interrupts
from .rundir import (
    best_fixed,
    complete_runs,
    load_experiment,
    record_written,
    write_json_atomic,  # fmt: skip
    writer_lock,
)
from .stats import mann_whitney


def summarize(out_dir: str | Path, write: bool = True) -> dict[str, Any]:
    """Compute (and write to out_dir/summary.json, holding the experiment's lock) the summary
    of an evolution experiment."""
    out_dir = Path(out_dir)
    if write:
        with writer_lock(out_dir, "summary", out_dir / "summary.json"):
            return _summarize(out_dir, write)
    return _summarize(out_dir, write)


def _summarize(out_dir: Path, write: bool) -> dict[str, Any]:
    exp = load_experiment(out_dir)
    backend.ensure_init()
    R = exp.retest_repetitions
    result: dict[str, Any] = {"experiment": exp.name, "retest_repetitions": R, "arenas": {}}
    finals: dict[float, np.ndarray] = {}
    for arena in exp.arenas:
        interrupts.check()
        runs = complete_runs(out_dir, exp, arena)
        if not runs:
            continue
        final = np.array([d["best_fitness"][-1] for _, d in runs])
        genomes = np.concatenate([[d["best_genome"][-1] for _, d in runs],
                                  [d["best_genome"][0] for _, d in runs]])  # fmt: skip
        res = np.stack([best_fixed(exp, arena, k, d, row)[0] for row in (-1, 0)
                        for k, d in runs])  # fmt: skip
        seeds = np.array([[spawn_seed(exp.seed, PURPOSES["retest"], k, 0, 0, r) for r in range(R)]
                          for k, _ in runs] * 2, dtype=np.uint64)  # fmt: skip
        retest = evaluate(exp.sim_config(arena), genomes, res, seeds, reduce=None).mean(axis=1)
        n = len(runs)
        finals[arena] = final
        result["arenas"][f"{arena:g}"] = {
            "runs": [k for k, _ in runs],
            "final_best_fitness": final.tolist(),
            "final_best_mean": float(final.mean()),
            "final_best_sd": float(final.std(ddof=1)) if n > 1 else 0.0,
            "retest_final_best": retest[:n].tolist(),
            "retest_final_best_mean": float(retest[:n].mean()),
            "retest_generation0_best": retest[n:].tolist(),
            "retest_generation0_best_mean": float(retest[n:].mean()),
        }
    if not result["arenas"]:
        raise ValueError(f"{out_dir}: no complete run to summarise")
    result["mann_whitney_final_best"] = {
        f"{a:g} vs {b:g}": mann_whitney(finals[a], finals[b])
        for a, b in itertools.combinations(finals, 2)
    }
    if write:
        record_written(out_dir, out_dir / "summary.json")
        write_json_atomic(out_dir / "summary.json", result)
    return result


def format_summary(s: dict[str, Any]) -> str:
    lines = [
        f"Evolution summary of {s['experiment']!r} (re-tests: {s['retest_repetitions']} held-out "
        "spawns per genome)",
        "| arena | runs | final best (mean ± sd) | re-test final best | re-test gen-0 best |",
        "|---:|---:|---:|---:|---:|",
    ]
    for arena, a in s["arenas"].items():
        lines.append(
            f"| {arena} m | {len(a['runs'])} | "
            f"{a['final_best_mean']:.3f} ± {a['final_best_sd']:.3f}"
            f" | {a['retest_final_best_mean']:.3f} | {a['retest_generation0_best_mean']:.3f} |"
        )
    for pair, t in s["mann_whitney_final_best"].items():
        lines.append(f"Mann-Whitney U final best {pair} m: p = {t['p_value']:.3g}, "
                     f"rank-biserial r = {t['rank_biserial']:+.2f}")  # fmt: skip
    return "\n".join(lines)
