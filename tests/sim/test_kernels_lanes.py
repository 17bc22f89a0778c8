"""The SIMD-lane kernel for small swarms (`kernels_lanes`) against the general kernel.

Both compute the same model in float32; they differ in rounding only (polynomial sin/cos, the
order of some sums), so short rollouts agree to the free-running tolerances of
test_kernels_vs_reference (which checks both against the NumPy reference at N = 14 through
the default "auto" choice), and the counts that do not depend on rounding agree exactly.
"""

from __future__ import annotations

import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm import vector_width
from taichi_swarm.bench.speed import _workload
from taichi_swarm.sim import kernels_lanes

PERIODS = 50
POS_ATOL = 1e-4  # m, as test_kernels_vs_reference (float32 drift over 100 substeps)
HEAD_ATOL = 1e-3  # rad, the same


def _pair(cfg: ts.SimConfig, S: int = 6, state=None, steps: int = PERIODS, seed: int = 3):
    """Run the same swarms on both kernels; returns (lanes output, general output, states)."""
    genomes, w, pos, head = _workload(cfg, S, seed=seed)
    if state is not None:
        pos, head = state
    outs = []
    for kernel in ("lanes", "general"):
        sim = ts.Simulator(cfg, S, kernel=kernel)
        assert sim.kernel == kernel
        sim.set_state(pos, head)
        sim.set_controllers(genomes, w)
        outs.append((sim.run(steps=steps, traces=True), *sim.get_state()))
    return outs


@pytest.mark.parametrize(
    "n_robots, kw",
    [
        (1, {}),
        (2, {}),
        (5, {}),
        (14, {}),
        (14, {"controller": "paper"}),
        (14, {"walls": True, "arena_size": 4.0}),
        (14, {"landscape": "bimodal", "arena_size": 30.0}),
        (17, {}),
        (32, {}),
        (50, {}),  # the largest the default ("auto") search runs all pairs for
        (64, {"neighbour_search": "all_pairs"}),  # MAX_SMALL
    ],
)
def test_short_rollouts_agree(n_robots, kw):
    cfg = ts.SimConfig(n_robots=n_robots, **kw)
    (a, pa, ha), (b, pb, hb) = _pair(cfg)
    np.testing.assert_allclose(pa, pb, rtol=0, atol=POS_ATOL)
    np.testing.assert_allclose(ha, hb, rtol=0, atol=HEAD_ATOL)
    np.testing.assert_allclose(a.fitness, b.fitness, rtol=0, atol=1e-6)
    np.testing.assert_allclose(a.mean_field, b.mean_field, rtol=0, atol=1e-6)
    np.testing.assert_allclose(a.order, b.order, rtol=0, atol=5e-5)
    np.testing.assert_array_equal(a.collisions, b.collisions)


def test_first_period_exact_where_rounding_cannot_matter():
    # From the same state, the first period's record terms come before any motion: f_0 and
    # the collision count are exact, and Phi_0 differs only by sin/cos rounding.
    cfg = ts.SimConfig()
    (a, _, _), (b, _, _) = _pair(cfg, steps=1)
    np.testing.assert_array_equal(a.mean_field, b.mean_field)
    np.testing.assert_array_equal(a.collisions, b.collisions)
    np.testing.assert_allclose(a.order, b.order, rtol=0, atol=1e-6)


def test_coincident_and_overlapping_robots():
    # Pairs on top of each other and a tight cluster exercise the collision passes, including
    # the coincident rule (lower index towards -x) and the early end of the passes.
    cfg = ts.SimConfig(n_robots=6)
    pos = np.array([[[5.0, 5.0], [5.0, 5.0], [5.05, 5.0], [5.0, 5.06], [7.0, 7.0], [7.0, 7.0]]])
    head = np.zeros((1, 6))
    (a, pa, ha), (b, pb, hb) = _pair(cfg, S=1, state=(pos, head), steps=3)
    np.testing.assert_allclose(pa, pb, rtol=0, atol=1e-6)
    np.testing.assert_allclose(ha, hb, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(a.collisions, b.collisions)
    assert a.collisions[0, 0] >= 4  # the case really has overlapping pairs
    assert pa[0, 4, 0] < pa[0, 5, 0]  # coincident: the lower index went towards -x


def test_full_length_fitness_agrees_as_a_distribution():
    # Over 600 s the model is chaotic, so rounding differences grow: compare the kernels as
    # distributions of F over 30 spawns (means within two standard errors of the difference).
    cfg = ts.SimConfig()  # the paper's 600 s
    S = 30
    (a, _, _), (b, _, _) = _pair(cfg, S=S, steps=None, seed=11)
    diff = a.fitness - b.fitness
    se = np.sqrt(a.fitness.var(ddof=1) / S + b.fitness.var(ddof=1) / S)
    assert abs(diff.mean()) < 2 * se


def test_choice_of_kernel():
    assert ts.Simulator(ts.SimConfig(n_robots=14), 2).kernel == "lanes"
    assert ts.Simulator(ts.SimConfig(n_robots=14), 2).lanes == 16
    big = ts.SimConfig(n_robots=kernels_lanes.MAX_SMALL + 1, neighbour_search="all_pairs")
    assert ts.Simulator(big, 2).kernel == "general"
    # padded to 8 lanes, or to 16 where the lanes compile 16 floats wide (vector_width)
    fifty = 56 if vector_width.lane_multiple() == 8 else 64
    assert ts.Simulator(ts.SimConfig(n_robots=50), 2).lanes == fifty
    assert ts.Simulator(ts.SimConfig(n_robots=64), 2).lanes == 64  # all pairs up to 64 robots
    assert ts.Simulator(ts.SimConfig(n_robots=65), 2).kernel == "tiles"  # the grid from 65
    assert ts.Simulator(ts.SimConfig(n_robots=64, neighbour_search="all_pairs"), 2).lanes == 64
    assert kernels_lanes.lanes(1) == vector_width.lane_multiple()


def test_the_padding_follows_the_widest_forced_width(monkeypatch):
    monkeypatch.setitem(vector_width._state, "widest", None)
    assert [kernels_lanes.lanes(n) for n in (1, 8, 9, 17, 50, 64)] == [8, 8, 16, 24, 56, 64]
    monkeypatch.setitem(vector_width._state, "widest", 8)
    assert kernels_lanes.lanes(17) == 24
    monkeypatch.setitem(vector_width._state, "widest", 16)
    assert [kernels_lanes.lanes(n) for n in (1, 8, 9, 17, 50, 64)] == [16, 16, 16, 32, 64, 64]
    monkeypatch.setattr(kernels_lanes, "LANE", 8)  # an explicit multiple wins
    assert kernels_lanes.lanes(17) == 24


def test_bad_kernel_names_field_and_values():
    with pytest.raises(ValueError, match=r"^kernel: expected one of auto, lanes, tiles, general"):
        ts.Simulator(ts.SimConfig(), 2, kernel="fast")
    big = ts.SimConfig(n_robots=kernels_lanes.MAX_SMALL + 1)
    with pytest.raises(ValueError, match=r"^kernel: 'lanes' takes at most 64 robots"):
        ts.Simulator(big, 2, kernel="lanes")
    grid = ts.SimConfig(neighbour_search="grid")
    with pytest.raises(ValueError, match=r"^kernel: 'lanes' searches all pairs"):
        ts.Simulator(grid, 2, kernel="lanes")
    assert ts.Simulator(grid, 2).kernel == "tiles"  # an explicit grid is honoured


@pytest.mark.parametrize("n_robots", [5, 20, 40])
def test_results_do_not_depend_on_the_lane_padding(n_robots):
    """Lanes >= N are padding: padded to 16 lanes instead of 8 (N = 5: 8 -> 16 lanes, N = 20:
    24 -> 32, N = 40: 40 -> 48, where the measures' graph takes 64-bit words; where a vector
    width is forced, each at its own: 8 and 16 floats) every output is
    bit-identical, with every mechanism that loops over lanes on
    (sensor noise, failures, groups, measures; the same cases as the golden hashes)."""
    from golden.cases import FAMILIES, digest, rollout

    assert -(-n_robots // 8) * 8 != -(-n_robots // 16) * 16  # the widths do differ
    mixed = {"noise": {}, "heading_noise": 0.05, "groups": [2, n_robots - 2],
             "failures": {"mode": "stop", "fraction": 0.4, "time": 1.0}}  # fmt: skip
    for overrides, measures in ((FAMILIES["base"], False), (mixed, True)):
        cfg = {**overrides, "n_robots": n_robots}
        eight = rollout(cfg, "lanes", measures=measures, lane=8)
        sixteen = rollout(cfg, "lanes", measures=measures, lane=16)
        assert digest(eight) == digest(sixteen), [
            k for k in eight if not np.array_equal(eight[k], sixteen[k])
        ]
