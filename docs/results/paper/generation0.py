"""Generation 0 of `runs/paper.toml` against the study's logged evolution data (issue 20).

Generation 0 of a DE run is its 25 initial genomes, each scored as the minimum over 2 spawns of
600 s. This script draws them exactly as `taichi-swarm evolve` does (the DE's initial
population from run k's optimiser generator, run k's reservoir, the spawn seeds of
(run k, generation 0)), evaluates them and compares the best per run with the study's; then it
swaps the study's genomes and reservoirs in and out, on the same spawns, to see which of the
three (initial genomes, reservoirs, spawns) a difference would come from.

    python docs/results/paper/generation0.py --study STUDY_H5 [--seeds 2022 2026 2030]
        [--arenas 10 30 45] [--cache DIR] [--only main|cross] [--out JSON]

Every evaluation is cached in --cache (one .npy per arena, seed and condition), so the work
can be done in pieces (`--only main`, then `--only cross`) and the JSON rebuilt from the cache.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import h5py
import numpy as np
from scipy import stats

ROOT = Path(__file__).resolve().parents[3]
P, R, RUNS, STORED = 25, 2, 30, 20  # the study stored genomes and reservoirs of runs 0-19
SPAWN_VARIANTS = {
    "spawn_distance_0.35": {"spawn_distance": 0.35},
    "spawn_distance_0.45": {"spawn_distance": 0.45},
    "spawn_box_2m": {"spawn_box": 2.0},
    "spawn_box_4m": {"spawn_box": 4.0},
}


def experiment():
    from taichi_swarm.study.experiment import ExperimentConfig

    return ExperimentConfig.from_toml(ROOT / "runs" / "paper.toml")


def our_draws(exp, arena: float, seed: int, runs):
    """What `evolve` evaluates at generation 0: the model, genomes (K, P, 18), reservoirs
    (K, 9, 9) and spawn seeds (K, P, R) of these runs."""
    from taichi_swarm.sim.seeds import PURPOSES, de_generator, reservoir, spawn_seeds
    from taichi_swarm.study.optimisers.de import DifferentialEvolution

    cfg = exp.sim_config(arena)
    genomes = DifferentialEvolution(exp.de, len(runs)).init(
        [de_generator(seed, k) for k in runs]
    ).population
    reservoirs = np.stack([reservoir(cfg, seed, k) for k in runs])
    return cfg, genomes, reservoirs, spawn_seeds(seed, PURPOSES["evolution"], runs, 0, P, R)


def cached(cache: Path, name: str, cfg, genomes, reservoirs, seeds) -> np.ndarray:
    """(K, P, R) fitness of every repetition, from the cache or evaluated (and cached)."""
    path = cache / f"{name}.npy"
    if path.exists():
        return np.load(path)
    import taichi_swarm as ts

    t = time.perf_counter()
    flat = genomes.reshape(-1, genomes.shape[-1])
    w = np.repeat(reservoirs, P, axis=0)
    fit = ts.evaluate(cfg, flat, w, seeds.reshape(-1, R), reduce=None).reshape(-1, P, R)
    print(f"{name}: {time.perf_counter() - t:.0f} s", flush=True)
    np.save(path, fit)
    return fit


def load_study(path: Path) -> dict:
    out = {}
    with h5py.File(path, "r") as f:
        for g in (f[name] for name in ("arena10", "arena30", "arena45")):
            out[float(g.attrs["arena_size"])] = {
                "fitness0": g["fitness"][:, 0, :],  # (30, 25): every run, generation 0
                "genomes0": g["genomes"][:, 0],  # (20, 25, 18): runs 0-19
                "reservoir": g["reservoir"][()],  # (20, 9, 9)
            }
    return out


def describe(x) -> dict:
    x = np.asarray(x, float).ravel()
    q = np.quantile(x, [0.05, 0.25, 0.5, 0.75, 0.95])
    sd = float(x.std(ddof=1))
    return {"n": int(x.size), "mean": float(x.mean()), "sd": sd, "se": sd / np.sqrt(x.size),
            "min": float(x.min()), "q05": float(q[0]), "q25": float(q[1]),
            "median": float(q[2]), "q75": float(q[3]), "q95": float(q[4]),
            "max": float(x.max())}  # fmt: skip


def compare(ours, study) -> dict:
    """ours - study: difference, its SE, Mann-Whitney U (two-sided, rank-biserial r of
    ours), Welch's t, Kolmogorov-Smirnov, and the spread (sd ratio, Levene)."""
    ours, study = np.ravel(ours), np.ravel(study)
    mw = stats.mannwhitneyu(ours, study, alternative="two-sided")
    se = float(np.sqrt(ours.var(ddof=1) / ours.size + study.var(ddof=1) / study.size))
    diff = float(ours.mean() - study.mean())
    return {"difference": diff, "se_difference": se, "z": diff / se,
            "mann_whitney_p": float(mw.pvalue),
            "rank_biserial": float(2 * mw.statistic / (ours.size * study.size) - 1),
            "welch_p": float(stats.ttest_ind(ours, study, equal_var=False).pvalue),
            "ks_p": float(stats.ks_2samp(ours, study).pvalue),
            "sd_ratio": float(ours.std(ddof=1) / study.std(ddof=1)),
            "levene_p": float(stats.levene(ours, study, center="median").pvalue)}  # fmt: skip


def paired(a, b) -> dict:
    d = np.asarray(a) - np.asarray(b)
    return {"difference": float(d.mean()), "se": float(d.std(ddof=1) / np.sqrt(d.size)),
            "wilcoxon_p": float(stats.wilcoxon(d).pvalue)}  # fmt: skip


def uniform_check(x: np.ndarray, low: float, high: float, items: int) -> dict:
    """x (..., items) against U(low, high): pooled range, mean, sd and KS p; per item (gene or
    reservoir entry) the smallest KS p, how many are below 0.05, and the range of the means."""
    cdf = stats.uniform(loc=low, scale=high - low).cdf
    flat = x.reshape(-1, items)
    per = np.array([stats.kstest(flat[:, j], cdf).pvalue for j in range(items)])
    means, sds = flat.mean(axis=0), flat.std(axis=0)
    return {"min": float(x.min()), "max": float(x.max()), "mean": float(x.mean()),
            "sd": float(x.std()), "sd_uniform": (high - low) / np.sqrt(12),
            "ks_p_pooled": float(stats.kstest(x.ravel(), cdf).pvalue), "items": items,
            "ks_p_min_item": float(per.min()), "items_ks_p_below_0.05": int((per < 0.05).sum()),
            "item_mean_range": [float(means.min()), float(means.max())],
            "item_sd_range": [float(sds.min()), float(sds.max())],
            "distinct_fraction": float(np.unique(x).size / x.size)}  # fmt: skip


def draws_section(exp, study, seeds) -> dict:
    ours = [our_draws(exp, 10.0, seed, range(RUNS)) for seed in seeds]  # arena-independent
    og, ow = np.concatenate([o[1] for o in ours]), np.concatenate([o[2] for o in ours])
    out = {}
    for arena, s in study.items():
        g, w = s["genomes0"], s["reservoir"]
        corr = np.corrcoef(g.reshape(-1, 18).T)  # between genes (independent draws: ~0)
        out[f"{arena:g}"] = {
            "study_genomes": uniform_check(g, -2, 2, 18),
            "study_genomes_max_abs_gene_correlation": float(
                np.abs(corr[~np.eye(18, dtype=bool)]).max()
            ),
            "study_reservoirs": uniform_check(w, -1, 1, 81),
            "ours_genomes": uniform_check(og, -2, 2, 18),
            "ours_reservoirs": uniform_check(ow, -1, 1, 81),
            "study_vs_ours_genomes_ks_p": float(stats.ks_2samp(g.ravel(), og.ravel()).pvalue),
            "study_vs_ours_reservoirs_ks_p": float(stats.ks_2samp(w.ravel(), ow.ravel()).pvalue),
        }
    return out


def main_section(args, exp, arena: float, s: dict) -> dict:
    """Our 30 runs x each seed against the study's 30 runs."""
    sbest = s["fitness0"].max(axis=1)
    per_seed, bests, cands, reps = {}, [], [], []
    for seed in args.seeds:
        draws = our_draws(exp, arena, seed, range(RUNS))
        fit = cached(args.cache, f"main_{arena:g}_{seed}", *draws)
        cand = fit.min(axis=2)
        best = cand.max(axis=1)
        bests.append(best)
        cands.append(cand)
        reps.append(fit.reshape(-1, R))
        per_seed[str(seed)] = {"best_per_run": describe(best),
                               "best_first_10_runs": float(best[:10].mean()),
                               "first_10_runs_vs_study": compare(best[:10], sbest),
                               "vs_study": compare(best, sbest)}  # fmt: skip
    allb, allc, reps = np.concatenate(bests), np.concatenate(cands), np.concatenate(reps)
    out = {"per_seed": per_seed, "best_per_run": describe(allb), "vs_study": compare(allb, sbest),
           "candidates": describe(allc), "candidates_vs_study": compare(allc, s["fitness0"]),
           # the mean candidate of each run (the calibration's "mean" statistic)
           "run_mean_candidate_vs_study": compare(allc.mean(axis=1), s["fitness0"].mean(axis=1)),
           "rep_correlation": float(np.corrcoef(reps.T)[0, 1]),
           "ten_run_block_means": [float(b) for b in allb.reshape(-1, 10).mean(axis=1)],
           "tail_fractions": {f"{t:g}": {"ours": float((allc >= t).mean()),
                                         "study": float((s["fitness0"] >= t).mean())}
                              for t in (0.25, 0.3, 0.35, 0.4)}}  # fmt: skip
    issue = per_seed.get("2026", {}).get("best_first_10_runs")
    if issue is not None:  # how often 10 runs average at least the issue's runs 0-9
        rng = np.random.default_rng(20)
        boot = rng.choice(allb, size=(100_000, 10)).mean(axis=1)
        boot_s = rng.choice(sbest, size=(100_000, 10)).mean(axis=1)
        out["chance_of_10_run_mean_at_least_issue"] = {
            "issue_value": issue, "from_our_runs": float((boot >= issue).mean()),
            "from_study_runs": float((boot_s >= issue).mean())}  # fmt: skip
    return out


def cross_section(args, exp, arena: float, s: dict) -> dict:
    """Runs 0-19 on our spawns of each seed, with the genomes and reservoirs swapped."""
    logged = s["fitness0"][:STORED]
    best, mean = {}, []
    for seed in args.seeds:
        cfg, g, w, sd = our_draws(exp, arena, seed, range(STORED))
        conds = {"ours_genomes_ours_reservoirs": (g, w),
                 "study_genomes_study_reservoirs": (s["genomes0"], s["reservoir"]),
                 "ours_genomes_study_reservoirs": (g, s["reservoir"]),
                 "study_genomes_ours_reservoirs": (s["genomes0"], w)}  # fmt: skip
        for name, (gg, ww) in conds.items():
            main = args.cache / f"main_{arena:g}_{seed}.npy"
            if name == "ours_genomes_ours_reservoirs" and main.exists():
                fit = np.load(main)[:STORED]  # the same runs, draws and spawns
            else:
                fit = cached(args.cache, f"{name}_{arena:g}_{seed}", cfg, gg, ww, sd)
            best.setdefault(name, []).append(fit.min(axis=2).max(axis=1))
            if name == "study_genomes_study_reservoirs":
                mean.append(fit.min(axis=2).mean(axis=1))
    out = {"study_logged": describe(logged.max(axis=1))}
    for name, b in best.items():
        b = np.stack(b)  # (seeds, 20)
        out[name] = {"best_per_run": describe(b), "per_seed_mean": [float(v) for v in b.mean(1)],
                     "vs_study_logged": compare(b.ravel(), logged.max(axis=1))}  # fmt: skip
    # paired on the same spawns: each run's best averaged over the seeds' spawn sets
    avg = {name: np.stack(b).mean(axis=0) for name, b in best.items()}
    base = avg["study_genomes_study_reservoirs"]
    out["swap_effects"] = {
        "spawns_and_model": paired(base, logged.max(axis=1)),
        "genomes": paired(avg["ours_genomes_study_reservoirs"], base),
        "reservoirs": paired(avg["study_genomes_ours_reservoirs"], base),
        "genomes_and_reservoirs": paired(avg["ours_genomes_ours_reservoirs"], base),
    }
    out["run_mean_candidate_ours_model_minus_logged"] = paired(
        np.mean(mean, axis=0), logged.mean(axis=1)
    )
    return out


def combinations(args, exp, arena: float, s: dict) -> dict:
    """Each (genomes, reservoir) pair of runs 0-19, the study's 20 and ours (20 per seed),
    scored on every seed's spawn set and its best averaged over them: a comparison between the
    pairs (the draws) with the spawn noise averaged down."""
    ours, study = [], []
    for d in args.seeds:
        _, g, w, _ = our_draws(exp, arena, d, range(STORED))
        per = []
        for sp in args.seeds:
            cfg, _, _, sd = our_draws(exp, arena, sp, range(STORED))
            main = args.cache / f"main_{arena:g}_{d}.npy"
            if d == sp and main.exists():
                fit = np.load(main)[:STORED]
            elif d == sp:
                name = f"ours_genomes_ours_reservoirs_{arena:g}_{d}"
                fit = cached(args.cache, name, cfg, g, w, sd)
            else:
                fit = cached(args.cache, f"draws{d}_spawns{sp}_{arena:g}", cfg, g, w, sd)
            per.append(fit.min(axis=2).max(axis=1))
        ours.append(np.mean(per, axis=0))
    for sp in args.seeds:
        fit = np.load(args.cache / f"study_genomes_study_reservoirs_{arena:g}_{sp}.npy")
        study.append(fit.min(axis=2).max(axis=1))
    ours, study = np.concatenate(ours), np.mean(study, axis=0)
    logged = s["fitness0"][:STORED].max(axis=1)
    return {"spawn_sets": len(args.seeds), "ours_pairs": describe(ours),
            "study_pairs": describe(study), "ours_vs_study_pairs": compare(ours, study),
            "study_pairs_vs_logged_correlation": float(np.corrcoef(study, logged)[0, 1]),
            }  # fmt: skip


def spawn_sensitivity(args, exp, arena: float, s: dict) -> dict:
    """How far generation 0 moves when the spawn geometry changes: our draws of the first
    seed and its spawn seeds, the box centre 0.05 L nearer or farther, the box 1 m smaller or
    larger; differences paired run by run with the unchanged spawns."""
    seed = args.seeds[0]
    cfg, g, w, sd = our_draws(exp, arena, seed, range(RUNS))
    base = np.load(args.cache / f"main_{arena:g}_{seed}.npy").min(axis=2)
    out = {"seed": seed, "baseline_best": float(base.max(axis=1).mean()),
           "baseline_candidate_mean": float(base.mean())}  # fmt: skip
    for name, change in SPAWN_VARIANTS.items():
        c = dataclasses.replace(cfg, **change)
        fit = cached(args.cache, f"{name}_{arena:g}_{seed}", c, g, w, sd).min(axis=2)
        d = paired(fit.max(axis=1), base.max(axis=1))
        dm = paired(fit.mean(axis=1), base.mean(axis=1))
        out[name] = {"best": float(fit.max(axis=1).mean()), "best_difference": d["difference"],
                     "best_se": d["se"], "candidate_mean": float(fit.mean()),
                     "candidate_difference": dm["difference"], "candidate_se": dm["se"],
                     "best_vs_study": compare(fit.max(axis=1), s["fitness0"].max(axis=1)),
                     }  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--study", required=True, type=Path, help="the study's logged evolution data")
    ap.add_argument("--seeds", type=int, nargs="+", default=[2022, 2026, 2030])
    ap.add_argument("--arenas", type=float, nargs="+", default=[10.0, 30.0, 45.0])
    ap.add_argument("--cache", type=Path, default=Path("/tmp/generation0"))
    ap.add_argument("--only", choices=("main", "cross"), default=None)
    ap.add_argument("--out", type=Path, default=Path(__file__).with_suffix(".json"))
    args = ap.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)

    import taichi_swarm as ts

    ts.init(arch="cpu")
    exp = experiment()
    study = load_study(args.study)
    result = {"seeds": args.seeds, "runs": RUNS, "population": P, "repetitions": R,
              "config": "runs/paper.toml",
              "backend": {k: str(v) for k, v in ts.backend_info().items()},
              "draws": draws_section(exp, study, args.seeds)}  # fmt: skip
    for arena in args.arenas:
        s = study[arena]
        sec = {"study": {"best_per_run": describe(s["fitness0"].max(axis=1)),
                         "candidates": describe(s["fitness0"])}}  # fmt: skip
        if args.only != "cross":
            sec["ours"] = main_section(args, exp, arena, s)
        if args.only != "main":
            sec["cross_runs_0_19"] = cross_section(args, exp, arena, s)
            sec["combinations_runs_0_19"] = combinations(args, exp, arena, s)
            if arena == 10.0:
                sec["spawn_sensitivity"] = spawn_sensitivity(args, exp, arena, s)
        result[f"{arena:g}"] = sec
    if args.out.exists():  # keep the sections that another `--only` wrote
        old = json.loads(args.out.read_text())
        for key, sec in result.items():
            if isinstance(sec, dict) and isinstance(old.get(key), dict):
                old[key].update(sec)
            else:
                old[key] = sec
        result = old
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
