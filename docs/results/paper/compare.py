"""The paper reproduction's evolution against the study's logged one, like with like.

Per arena: the final best-so-far of our runs against the study's logged best-so-far at its last
generation (Mann–Whitney U), the largest gap between the two mean best-so-far curves and its
generation, and the best trial of the final generation (mean over runs) against the study's.
The study's data ship with the package (taichi_swarm/data/study_evolution.h5).

    python docs/results/paper/compare.py runs/paper [--out docs/results/paper/compare.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import h5py
import numpy as np
from scipy.stats import mannwhitneyu

from taichi_swarm.analysis.study_numbers import PAPER_FINAL_BEST
from taichi_swarm.data import STUDY_EVOLUTION
from taichi_swarm.study import runlog
from taichi_swarm.study.rundir import load_experiment, run_paths


def ours(runs_dir: Path, arena: float) -> tuple[np.ndarray, np.ndarray]:
    """(best-so-far (runs, generations), best trial of the final generation (runs,))."""
    exp = load_experiment(runs_dir)
    curves, last = [], []
    for path in run_paths(runs_dir, exp, arena):
        data = runlog.read_run(path)
        curves.append(np.asarray(data["best_fitness"]))
        # a trial's fitness is the minimum over its spawns (the study's aggregate)
        last.append(float(np.max(np.min(data["candidate_fitness"][-1], axis=-1))))
    return np.array(curves), np.array(last)


def study(arena: float) -> tuple[np.ndarray, np.ndarray]:
    with h5py.File(STUDY_EVOLUTION, "r") as f:
        g = f[f"arena{arena:g}"]
        return g["best_so_far"][()], g["fitness"][()][:, -1].max(axis=1)


def compare(runs_dir: Path) -> dict:
    exp = load_experiment(runs_dir)
    out = {}
    for arena in exp.arenas:
        curve, last = ours(runs_dir, arena)
        s_curve, s_last = study(arena)
        gap = curve.mean(axis=0) - s_curve.mean(axis=0)[: curve.shape[1]]  # a partial run: so far
        g = int(np.argmax(np.abs(gap)))
        out[f"{arena:g}"] = {
            "runs": int(len(curve)),
            "final_best_so_far": [float(curve[:, -1].mean()), float(curve[:, -1].std(ddof=1))],
            "study_final_best_so_far": [
                float(s_curve[:, -1].mean()),
                float(s_curve[:, -1].std(ddof=1)),
            ],  # fmt: skip
            "p_final_best_so_far": float(mannwhitneyu(curve[:, -1], s_curve[:, -1]).pvalue),
            "largest_gap": [float(gap[g]), g],
            "final_generation_best": float(last.mean()),
            "study_final_generation_best": float(s_last.mean()),
            "p_final_generation_best": float(mannwhitneyu(last, s_last).pvalue),
            "paper_text": list(PAPER_FINAL_BEST[arena]),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs_dir", type=Path)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    result = compare(args.runs_dir)
    for arena, r in result.items():
        m, s = r["final_best_so_far"]
        sm, ss = r["study_final_best_so_far"]
        gap, g = r["largest_gap"]
        print(f"| {arena} m | {m:.3f} ± {s:.3f} | {sm:.3f} ± {ss:.3f} | "
              f"{r['p_final_best_so_far']:.2f} | {gap:+.3f} ({g}) |")  # fmt: skip
    for arena, r in result.items():
        t = r["paper_text"]
        print(f"| {arena} m | {r['final_generation_best']:.3f} | "
              f"{r['study_final_generation_best']:.3f} | {r['p_final_generation_best']:.2f} | "
              f"{t[0]:.2f} ± {t[1]:.3f} |")  # fmt: skip
    if args.out:
        args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
