"""Two Taichi backends (CPU and CUDA) on the same spawns and genomes: do they agree?

Each backend runs in its own `spawn` subprocess (Taichi allows one backend per process). Two
comparisons, as the model is chaotic over a 600 s evaluation:

- short rollouts (50 periods, one random controller per swarm): recorded positions (S, T, N, 2)
  m, headings (S, T, N) rad and fitness (S,) must agree within float32 tolerance
  (POS_ATOL, HEAD_ATOL, FITNESS_ATOL), as long as no robot is carried across a discontinuity of
  the model (a 0.04 m field cell, the 2 m sensor edge, a quadrant edge) by the ~1e-6 m rounding
  differences; the seeds are those that tests/test_kernels_vs_reference.py checked for that;
- full-length fitness (600 s, one controller, >= 30 spawns): a distribution, whose means must
  lie within two standard errors of their difference, sqrt(var_a / n + var_b / n).
"""

from __future__ import annotations

import math

import numpy as np

from .. import backend
from ..config import GENOME_SIZE, STUDY_DURATION, SimConfig

# float32 tolerances of two backends over 50 free-running periods (100 substeps); the Taichi
# kernels against the float64 reference stay within 3.6e-5 m, 2e-4 rad and 4e-7 on these cases.
POS_ATOL = 1e-4  # m
HEAD_ATOL = 1e-3  # rad
FITNESS_ATOL = 1e-5
SHORT_PERIODS = 50
SHORT_SWARMS = 8
LONG_SWARMS = 32
SEED0 = 0


def controllers(cfg: SimConfig, n: int, seed: int = SEED0) -> tuple[np.ndarray, np.ndarray]:
    """Random genomes (n, 18) U(-2, 2) and reservoirs (n,) + cfg.reservoir_shape U(-s, s),
    rounded to float32 (what the kernels see)."""
    rng = np.random.default_rng(seed)
    s = cfg.reservoir_range
    g = rng.uniform(-2, 2, (n, GENOME_SIZE)).astype(np.float32).astype(np.float64)
    w = rng.uniform(-s, s, (n, *cfg.reservoir_shape)).astype(np.float32).astype(np.float64)
    return g, w


def rollout_here(cfg: dict, seeds, genomes, w_hidden, steps: int | None = None,
                 record: bool = False) -> dict:  # fmt: skip
    """One batched rollout on this process's Taichi backend: cfg a SimConfig.to_dict(), seeds
    (S,), genomes (S, 18), w_hidden (S,) + reservoir shape. Returns fitness (S,) and, with
    record, positions (S, T, N, 2) and headings (S, T, N)."""
    from ..sim.simulator import Simulator

    config = SimConfig.from_dict(cfg)
    sim = Simulator(config, len(seeds))
    sim.reset(np.asarray(seeds))
    sim.set_controllers(genomes, w_hidden)
    out = sim.run(steps=steps, record=record)
    result = {"fitness": out.fitness}
    if record:
        result.update(positions=out.positions, headings=out.headings)
    return result


def _child(arch: str, jobs: list[dict]) -> tuple[dict, list[dict]]:
    info = backend.init(arch)
    return info, [rollout_here(**job) for job in jobs]


def run_on(arch: str, jobs: list[dict], timeout: float = 1800) -> tuple[dict, list[dict]]:
    """`rollout_here(**job)` for each job in a fresh `spawn` subprocess on `arch`; returns that
    backend's info and the results. RuntimeError (one line) if the backend cannot start."""
    return backend.in_fresh_process(
        _child, arch, jobs, timeout=timeout, died=f"arch: the {arch!r} subprocess died"
    )


def agreement_jobs(short_periods: int = SHORT_PERIODS, short_swarms: int = SHORT_SWARMS,
                   long_swarms: int = LONG_SWARMS, long_duration: float = STUDY_DURATION,
                   long_controller=None) -> list[dict]:  # fmt: skip
    """[short recorded rollout, long fitness-only rollout] for `run_on`. long_controller
    (genome (18,), reservoir (9, 9)) defaults to the first random controller."""
    cfg = SimConfig(duration=short_periods * 0.1)
    g, w = controllers(cfg, short_swarms)
    lg, lw = long_controller if long_controller is not None else (g[0], w[0])
    long_cfg = cfg.replace(duration=long_duration)
    seeds = np.arange(SEED0, SEED0 + short_swarms)
    return [
        dict(cfg=cfg.to_dict(), seeds=seeds, genomes=g, w_hidden=w, record=True),
        dict(cfg=long_cfg.to_dict(), seeds=np.arange(10_000, 10_000 + long_swarms),
             genomes=np.repeat(np.asarray(lg)[None], long_swarms, axis=0),
             w_hidden=np.repeat(np.asarray(lw)[None], long_swarms, axis=0)),
    ]  # fmt: skip


def compare(a: list[dict], b: list[dict]) -> dict:
    """Differences between two backends' results of `agreement_jobs` (a and b in that order)."""
    short_a, short_b = a[0], b[0]
    dh = np.abs(short_a["headings"] - short_b["headings"])
    fa, fb = a[1]["fitness"], b[1]["fitness"]
    n = len(fa)
    se = math.sqrt(fa.var(ddof=1) / n + fb.var(ddof=1) / n) if n > 1 else math.inf
    report = {
        "short_periods": int(short_a["positions"].shape[1]),
        "short_swarms": int(len(short_a["fitness"])),
        "max_position_diff": float(np.abs(short_a["positions"] - short_b["positions"]).max()),
        "max_heading_diff": float(np.minimum(dh, 2 * np.pi - dh).max()),
        "max_fitness_diff": float(np.abs(short_a["fitness"] - short_b["fitness"]).max()),
        "long_swarms": n,
        "long_mean_a": float(fa.mean()), "long_mean_b": float(fb.mean()),
        "long_mean_diff": float(fa.mean() - fb.mean()), "long_standard_error": se,
        "long_max_diff": float(np.abs(fa - fb).max()),
    }  # fmt: skip
    report["short_agrees"] = bool(
        report["max_position_diff"] <= POS_ATOL and report["max_heading_diff"] <= HEAD_ATOL
        and report["max_fitness_diff"] <= FITNESS_ATOL
    )  # fmt: skip
    report["long_agrees"] = bool(abs(report["long_mean_diff"]) <= 2 * se)
    return report


def run_agreement(arch_a: str = "cpu", arch_b: str = "cuda", progress=print, **kwargs) -> dict:
    """Both backends on `agreement_jobs(**kwargs)`, compared; prints a markdown table."""
    jobs = agreement_jobs(**kwargs)
    info_a, res_a = run_on(arch_a, jobs)
    info_b, res_b = run_on(arch_b, jobs)
    report = compare(res_a, res_b) | {"a": info_a, "b": info_b}
    report["long_duration"] = jobs[1]["cfg"]["duration"]
    progress(format_agreement(report))
    return report


def format_agreement(r: dict) -> str:
    a, b = r["a"].get("arch"), r["b"].get("arch")
    ok = {True: "agree", False: "DISAGREE"}
    return "\n".join([
        f"**{a} against {b}, same spawns and genomes**", "",
        "| comparison | result | tolerance | verdict |", "|---|---:|---:|---|",
        f"| {r['short_swarms']} swarms x {r['short_periods']} periods: max position difference "
        f"| {r['max_position_diff']:.2g} m | {POS_ATOL:g} m | {ok[r['short_agrees']]} |",
        f"| same: max heading difference | {r['max_heading_diff']:.2g} rad | {HEAD_ATOL:g} rad | |",
        f"| same: max fitness difference | {r['max_fitness_diff']:.2g} | {FITNESS_ATOL:g} | |",
        f"| {r['long_swarms']} spawns x {r.get('long_duration', STUDY_DURATION):g} s: mean fitness "
        f"{a} - {b} "
        f"({r['long_mean_a']:.4f} - {r['long_mean_b']:.4f}) | {r['long_mean_diff']:.2g} | "
        f"2 SE = {2 * r['long_standard_error']:.2g} | {ok[r['long_agrees']]} |",
    ])  # fmt: skip
