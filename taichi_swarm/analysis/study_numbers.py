"""What the GECCO 2022 study reported and logged (SPEC.md section 9), in one place: the report,
the tables and the figures read these and nothing else.

Three statistics that are easy to confuse: the paper's text (`PAPER_FINAL_BEST`), the mean
best-so-far that its code logged (`LOGGED_BEST_SO_FAR`, from `shared/reference/
study_evolution.h5`), and the best trial of its final generation (`LOGGED_FINAL_GENERATION_BEST`).
"""

from __future__ import annotations

from ..config import STUDY_DURATION

RUNS = 30  # evolution runs per arena
GENERATIONS = 100
DURATION = STUDY_DURATION  # s, one evaluation

# Mean and sd of the best fitness after 100 generations over 30 runs, as the paper's text gives it.
PAPER_FINAL_BEST = {10.0: (0.46, 0.038), 30.0: (0.39, 0.055), 45.0: (0.33, 0.040)}
# Mean best-so-far over the 30 logged runs, at generations 0, 25, 50 and after the last (99).
LOGGED_BEST_SO_FAR = {
    10.0: {0: 0.269, 25: 0.416, 50: 0.483, 99: 0.536},
    30.0: {0: 0.238, 25: 0.344, 50: 0.406, 99: 0.467},
    45.0: {0: 0.222, 25: 0.300, 50: 0.345, 99: 0.392},
}
# Mean over runs of the best trial of the final generation (nearer the paper's text).
LOGGED_FINAL_GENERATION_BEST = {10.0: 0.479, 30.0: 0.403, 45.0: 0.337}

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
