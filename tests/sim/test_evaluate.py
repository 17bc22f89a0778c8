"""evaluate (docs/model.md §5 and §10): minimum over repetitions, per-repetition values, bad
input."""

from __future__ import annotations

import numpy as np
import pytest

import taichi_swarm as ts

N = 5


def test_evaluate_rejects_bad_input():
    cfg = ts.SimConfig(n_robots=N, duration=1.0)
    g, w, sd = np.zeros((2, 18)), np.zeros((9, 9)), np.arange(4).reshape(2, 2)
    with pytest.raises(ValueError, match="reduce.*min"):
        ts.evaluate(cfg, g, w, sd, reduce="mean")
    with pytest.raises(ValueError, match="seeds"):
        ts.evaluate(cfg, g, w, np.arange(6).reshape(3, 2))  # P mismatch
    with pytest.raises(ValueError, match="seeds"):
        ts.evaluate(cfg, g, w, np.arange(2))  # not (P, R)
    with pytest.raises(ValueError, match="genomes"):
        ts.evaluate(cfg, np.zeros((2, 9)), w, sd)
    with pytest.raises(ValueError, match="w_hidden"):
        ts.evaluate(cfg, g, np.zeros((3, 9, 9)), sd)
    with pytest.raises(ValueError, match="cfg"):
        ts.evaluate(None, g, w, sd)


def test_evaluate_reduce_none_and_min():
    cfg = ts.SimConfig(n_robots=N, duration=5.0)
    rng = np.random.default_rng(2)
    P, R = 4, 3
    g = rng.uniform(-2, 2, (P, 18))
    sd = np.arange(P * R).reshape(P, R) + 100
    w = rng.uniform(-1, 1, (9, 9))
    per_rep = ts.evaluate(cfg, g, w, sd, reduce=None)
    assert per_rep.shape == (P, R)
    assert np.all((per_rep >= 0) & (per_rep <= 1)) and np.ptp(per_rep) > 0
    best = ts.evaluate(cfg, g, w, sd)
    np.testing.assert_array_equal(best, per_rep.min(axis=1))
    # per-candidate reservoirs and steps
    short = ts.evaluate(cfg, g, np.zeros((P, 9, 9)), sd, reduce=None, steps=7)
    assert short.shape == (P, R)
