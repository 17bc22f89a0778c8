"""Statistics of docs/model.md §8: two-sided Mann-Whitney U with the rank-biserial effect size."""

from __future__ import annotations

import numpy as np


def mann_whitney(a, b) -> dict[str, float]:
    """Two-sided Mann-Whitney U of samples a and b (scipy.stats), with the rank-biserial r.

    U is the statistic of `a`; r = 2 U / (n_a n_b) - 1 in [-1, 1], +1 when every a exceeds
    every b, -1 when every b exceeds every a, 0 for complete overlap.
    """
    from scipy.stats import mannwhitneyu

    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    if a.size == 0 or b.size == 0:
        raise ValueError("mann_whitney: both samples need at least one value")
    res = mannwhitneyu(a, b, alternative="two-sided")
    u = float(res.statistic)
    return {"U": u, "p_value": float(res.pvalue), "rank_biserial": 2 * u / (a.size * b.size) - 1}


def describe(x) -> dict[str, float]:
    """Mean and sample standard deviation (0 for a single value)."""
    x = np.asarray(x, float).ravel()
    return {"mean": float(x.mean()), "sd": float(x.std(ddof=1)) if x.size > 1 else 0.0}


def significance_mark(p: float) -> str:
    """* p < 0.05, ** p < 0.01, *** p < 0.001, ns otherwise (or without a p): the marks of every
    table and figure of a Mann-Whitney U test."""
    if p is None or not np.isfinite(p):
        return "ns"
    return "***" if p < 0.001 else "**" if p < 0.01 else "*" if p < 0.05 else "ns"
