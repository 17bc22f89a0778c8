"""stats: Mann-Whitney U with the rank-biserial effect size (docs/model.md §8), by hand."""

from __future__ import annotations

import numpy as np
import pytest

from taichi_swarm.study.stats import describe, mann_whitney


def test_u_and_rank_biserial_by_counting_pairs():
    a, b = np.array([0.1, 0.5, 0.7, 0.9]), np.array([0.2, 0.3, 0.5])
    u = sum(float(x > y) + 0.5 * float(x == y) for x in a for y in b)  # U of a
    r = mann_whitney(a, b)
    assert r["U"] == u and r["rank_biserial"] == pytest.approx(2 * u / 12 - 1)
    assert 0 < r["p_value"] <= 1


def test_extremes_and_symmetry():
    hi, lo = np.arange(10, 20), np.arange(10)
    assert mann_whitney(hi, lo)["rank_biserial"] == 1.0
    assert mann_whitney(lo, hi)["rank_biserial"] == -1.0
    assert mann_whitney(hi, lo)["p_value"] == pytest.approx(mann_whitney(lo, hi)["p_value"])
    assert mann_whitney(hi, lo)["p_value"] < 1e-3


def test_empty_samples_are_an_error():
    with pytest.raises(ValueError, match="at least one value"):
        mann_whitney([], [1.0])


def test_describe():
    assert describe([1.0, 3.0]) == {"mean": 2.0, "sd": pytest.approx(np.sqrt(2))}
    assert describe([5.0]) == {"mean": 5.0, "sd": 0.0}
