"""sim.hostmath: the C library's scalar functions, element by element, whatever SIMD loops
NumPy would pick on this CPU (docs/portability.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from taichi_swarm.config import SimConfig
from taichi_swarm.sim import hostmath, landscapes


@pytest.mark.parametrize("name", ["exp", "log", "sin", "cos"])
def test_elementwise_equals_math_bit_for_bit(name):
    x = np.random.default_rng(0).uniform(0.001, 30.0, (3, 5, 7))
    got = getattr(hostmath, name)(x)
    assert got.shape == x.shape and got.dtype == np.float64
    want = np.array([getattr(math, name)(v) for v in x.ravel()]).reshape(x.shape)
    assert got.tobytes() == want.tobytes()
    assert getattr(hostmath, name)(2.0).shape == ()


def test_bimodal_equal_field_is_built_from_scalar_exp():
    cfg = SimConfig(landscape="bimodal_equal", arena_size=2.0)
    xc = landscapes.cell_centres(cfg)
    L, decay = cfg.arena_size, landscapes.BIMODAL_EQUAL_DECAY * cfg.arena_size
    s = np.zeros((xc.size, xc.size))
    for j, y in enumerate(xc):
        for i, x in enumerate(xc):
            s[j, i] = sum(math.exp(-math.hypot(x - fx * L, y - fy * L) / decay)
                          for fx, fy in landscapes.BIMODAL_EQUAL_PEAKS)  # fmt: skip
    want = (cfg.field_max * (s - s.min()) / (s.max() - s.min())).astype(np.float32)
    assert landscapes.field_grid(cfg).tobytes() == want.tobytes()
