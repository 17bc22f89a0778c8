"""What the GECCO 2022 study reported and logged (docs/model.md §9), in one place: the report,
the tables and the figures read these and nothing else.

Three statistics that are easy to confuse: the paper's text (`PAPER_FINAL_BEST`), the mean
best-so-far that its code logged (`LOGGED_BEST_SO_FAR`, from `taichi_swarm/data/
study_evolution.h5`), and the best trial of its final generation (`LOGGED_FINAL_GENERATION_BEST`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..config import STUDY_DURATION

RUNS = 30  # evolution runs per arena
GENERATIONS = 100
DURATION = STUDY_DURATION  # s, one evaluation

# Mean and sd of the best fitness after 100 generations over 30 runs, as the paper's text gives it.
PAPER_FINAL_BEST = {10.0: (0.46, 0.038), 30.0: (0.39, 0.055), 45.0: (0.33, 0.040)}


def study_curves() -> dict[float, dict[str, np.ndarray]]:
    """The study's logged curves per arena (m), over generations 0-99 (study_curves.json,
    derived from taichi_swarm/data/study_evolution.h5): best_so_far_mean, best_so_far_sd (over
    its 30 runs) and generation_best_mean (the best trial of each generation, mean over runs)."""
    data = json.loads((Path(__file__).with_name("study_curves.json")).read_text())
    return {float(a): {k: np.asarray(v) for k, v in c.items()} for a, c in data["arenas"].items()}


_CURVES = study_curves()
# Mean best-so-far over the 30 logged runs, at generations 0, 25, 50 and after the last (99).
LOGGED_BEST_SO_FAR = {a: {g: float(round(c["best_so_far_mean"][g], 3)) for g in (0, 25, 50, 99)}
                      for a, c in _CURVES.items()}  # fmt: skip
# Mean over runs of the best trial of the final generation (nearer the paper's text).
LOGGED_FINAL_GENERATION_BEST = {a: float(round(c["generation_best_mean"][-1], 3))
                                for a, c in _CURVES.items()}  # fmt: skip

# The qualitative findings, as the comparison table words them.
FINDINGS = {
    "order": "10 m > 30 m > 45 m, significant between all",
    "even": "45 m controller",
    "drop": "the 10 m controller drops in larger arenas",
    "best_n": "N = 14",
    "spread_n": "N = 50",
    "peaks": "peaks of order coincide with rises of f_t",
    "start": "highest at the start",
    "smallest": "highest in the smallest arena (10 m)",
}


def budget() -> str:
    """The study's evolution budget in words, for captions and tables."""
    return f"{RUNS} runs, {GENERATIONS} generations, {DURATION:g} s"


# The follow-up's stored ratio test (docs/model.md "Reality gap", CrazyThymio results/sim): mean
# fitness of its heterogeneous controller (N = 10, 10 m, 20 Hz with sensor noise) over 60
# repetitions per cell; rows: spawn distance fraction s, columns: share r of controller 0.
FOLLOWUP_RATIOS = {
    "n_robots": 10,
    "arena": 10.0,
    "ratio": (0.0, 0.25, 0.5, 0.75, 1.0),
    "distance": (0.0, 0.25, 0.5, 0.75, 1.0),
    "mean_fitness": (
        (0.692, 0.728, 0.751, 0.805, 0.818),
        (0.670, 0.715, 0.729, 0.781, 0.782),
        (0.649, 0.697, 0.707, 0.696, 0.611),
        (0.603, 0.636, 0.593, 0.523, 0.384),
        (0.471, 0.510, 0.414, 0.256, 0.211),
    ),
}
