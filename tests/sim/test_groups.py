"""Heterogeneous swarms (SimConfig.groups, docs/followups.md; docs/model.md
"Heterogeneous swarms"): robot i runs its group's W_out and reservoir in both kernels, the NumPy
reference, `evaluate` and `observe`/`actions`; two groups with one controller are the
homogeneous swarm. The adaptive controller picks its bands' controllers with the configured
probabilities, exactly as the reference does, on any thread count."""

from __future__ import annotations

import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm import config
from taichi_swarm.sim import noise
from taichi_swarm.sim import reference as ref
from taichi_swarm.sim import seeds as seedlib
from taichi_swarm.sim.landscapes import field_grid

S, N, STEPS = 3, 14, 30
POS_ATOL, HEAD_ATOL = 1e-4, 1e-3  # as tests/sim/test_kernels_lanes.py


def run(cfg, genomes, w, kernel, steps=STEPS):
    sim = ts.Simulator(cfg, S, kernel=kernel)
    sim.reset(np.arange(S) + 1)
    sim.set_controllers(genomes, w)
    out = sim.run(steps=steps)  # no traces: the kernels `evaluate` compiles serve every test
    return out, *sim.get_state(), sim.actions()


def controllers(cfg, seed=2):
    """Random genomes (S, cfg.genome_size) and reservoirs (S,) + cfg.reservoir_shape."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-2, 2, (S, cfg.genome_size)), rng.uniform(-1, 1, (S, *cfg.reservoir_shape))


@pytest.mark.parametrize("groups", [(7, 7), (0, 14), (14, 0)])
def test_groups_with_one_controller_are_the_homogeneous_swarm(groups):
    """Bit for bit in both kernels and in `actions` (the general kernel and `observe` pick
    each robot's weights at run time; with fast-math on, the default before it was turned off,
    that context rounded the same controller differently; docs/model.md)."""
    base = ts.SimConfig(n_robots=N)
    het = base.replace(groups=groups)
    g, w = controllers(base)
    for kernel in ("lanes", "general"):
        (a, pa, ha, act_a) = run(base, g, w, kernel)
        (b, pb, hb, act_b) = run(het, np.tile(g, 2), np.stack([w, w], 1), kernel)
        for x, y in ((a.fitness, b.fitness), (pa, pb), (ha, hb), (act_a, act_b)):
            assert np.array_equal(x, y), kernel


def test_an_empty_group_leaves_the_other_group_alone():
    """groups (0, 14): every robot runs controller 1, whatever controller 0 holds."""
    base = ts.SimConfig(n_robots=N)
    g, w = controllers(base)
    junk_g, junk_w = controllers(base, seed=9)
    want = run(base, g, w, "lanes")[1]
    got = run(base.replace(groups=(0, 14)), np.hstack([junk_g, g]), np.stack([junk_w, w], 1),
              "lanes")[1]  # fmt: skip
    assert np.array_equal(want, got)


def test_kernels_and_reference_agree_with_groups():
    cfg = ts.SimConfig(n_robots=N, groups=(5, 9))
    g, w = controllers(cfg)
    (a, pa, ha, act_a), (b, pb, hb, act_b) = (run(cfg, g, w, k) for k in ("lanes", "general"))
    np.testing.assert_allclose(pa, pb, rtol=0, atol=POS_ATOL)
    np.testing.assert_allclose(ha, hb, rtol=0, atol=HEAD_ATOL)
    np.testing.assert_allclose(a.fitness, b.fitness, rtol=0, atol=1e-6)
    pos, head = seedlib.spawn(cfg, np.arange(S) + 1)
    r = ref.rollout(cfg, field_grid(cfg), pos, head, g, w, steps=STEPS)
    assert np.array_equal(r["controllers"][0, 0], [0] * 5 + [1] * 9)
    np.testing.assert_allclose(pb, r["final_positions"], atol=POS_ATOL)
    np.testing.assert_allclose(b.fitness, r["fitness"], atol=1e-5)
    obs, _, _ = ref.observe(cfg, field_grid(cfg), pb.astype(np.float64), hb.astype(np.float64))
    np.testing.assert_allclose(act_b, ref.controller(cfg, obs, g, w), atol=1e-5)
    # the groups are read: group 1's weights move robots 5..13, and only them
    g1 = g.copy()
    g1[:, 18:] = g[:, :18]
    w1 = w.copy()
    w1[:, 1] = w[:, 0]
    homo = run(cfg, g1, w1, "general")[1]
    assert not np.allclose(homo[:, 5:], pb[:, 5:], atol=1e-3)


def test_evaluate_with_groups_matches_the_reference():
    cfg = ts.SimConfig(n_robots=N, groups=(7, 7), duration=2.0)
    g, _ = controllers(cfg)
    w = seedlib.reservoir(cfg, 5, 0)
    seeds = np.arange(6).reshape(3, 2) + 40
    got = ts.evaluate(cfg, g, w, seeds, reduce=None)
    np.testing.assert_allclose(got, ref.evaluate(cfg, g, w, seeds, reduce=None), atol=1e-5)


def test_wrong_genome_or_reservoir_shapes_are_one_line_errors():
    cfg = ts.SimConfig(n_robots=N, groups=(7, 7))
    sim = ts.Simulator(cfg, S)
    g, w = controllers(cfg)
    with pytest.raises(ValueError, match=r"^genomes: expected shape \(3, 36\), got \(3, 18\)$"):
        sim.set_controllers(g[:, :18], w)
    with pytest.raises(ValueError, match=r"^w_hidden: .*\(2, 9, 9\).*2 groups.*\n?$") as err:
        sim.set_controllers(g, w[:, 0])
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match=r"^genomes: expected shape \(any, 36\)"):
        ts.evaluate(cfg, g[:, :18], w[0], np.zeros((3, 1), np.int64))


def test_one_reservoir_per_group_and_group_0_is_the_homogeneous_one():
    homo = ts.SimConfig(n_robots=N)
    het = homo.replace(groups=(4, 4, 6), controller="paper")
    w = seedlib.reservoir(het, 11, 3)
    assert w.shape == het.reservoir_shape == (3, 2, 9, 9)
    assert np.array_equal(w[0], seedlib.reservoir(homo.replace(controller="paper"), 11, 3))
    assert not np.allclose(w[1], w[0]) and not np.allclose(w[2], w[1])
    assert np.array_equal(seedlib.reservoir(homo.replace(groups=(7, 7)), 11, 3)[0],
                          seedlib.reservoir(homo, 11, 3))  # fmt: skip
    assert np.abs(w).max() <= het.reservoir_range
    assert w[1, 0, 0, 0] == pytest.approx(0.0324368, abs=1e-6)  # golden: key (9, run, group)


# The adaptive controller (group_policy = "adaptive") ------------------------------------------

ADAPT = {"n_robots": 20, "groups": (10, 10), "group_policy": "adaptive"}


def stepwise(sim, steps):
    """Run one period at a time: the controller each robot used per period, (steps, S, N)."""
    used = []
    for _ in range(steps):
        sim.run(steps=1)
        used.append(sim.controller_index())
    return np.stack(used)


@pytest.mark.parametrize("table", ["sim", "robots"])
def test_adaptive_band_choice_on_uniform_fields(tmp_path, table):
    """A uniform map inside each band (band 1 exactly at its float32 threshold): the fraction
    of robot-periods on controller 0 is P_k within 4 standard errors (exact for P = 0, 1)."""
    T, P = config.ADAPTIVE_THRESHOLDS, config.ADAPTIVE_TABLES[table]
    values = [240.0, float(np.float32(T[1])), 150.0, 100.0, 30.0]
    S_, T_ = 10, 40
    for k, value in enumerate(values):
        path = tmp_path / f"band{k}.npy"
        np.save(path, np.full((5, 5), value, np.float32))  # spawned at the centre: all on it
        cfg = ts.SimConfig(**ADAPT, adaptive_table=table, landscape="map", map_file=str(path),
                           spawn_distance=0.0)  # fmt: skip
        sim = ts.Simulator(cfg, S_, kernel="lanes")
        sim.reset(np.arange(S_) + 100 * k)
        sim.set_controllers(np.zeros((S_, 36)), np.zeros(cfg.reservoir_shape))
        frac = np.mean(stepwise(sim, T_) == 0)
        sd = np.sqrt(P[k] * (1 - P[k]) / (S_ * 20 * T_))
        assert abs(frac - P[k]) <= 4 * sd, (k, value, frac, P[k])


@pytest.mark.parametrize("kernel", ["lanes", "general"])
def test_adaptive_choices_equal_the_references(kernel):
    """The choice of every robot in every period is the reference's, exactly; with 0.25 s
    re-draws the robots keep their choice in between; runs in chunks are the stepwise run."""
    cfg = ts.SimConfig(**ADAPT, adaptive_interval=0.25)
    g, w = controllers(cfg)
    seeds = np.arange(S) + 7
    sim = ts.Simulator(cfg, S, kernel=kernel)
    sim.reset(seeds)
    sim.set_controllers(g, w)
    pos, head = seedlib.spawn(cfg, seeds)
    obs, _, field = ref.observe(cfg, field_grid(cfg), pos, head)
    first = ref.adaptive_choice(cfg, field, noise.split_seed(seeds), 0)
    np.testing.assert_allclose(sim.actions(), ref.controller(cfg, obs, g, w, first), atol=1e-5)
    used = stepwise(sim, 30)
    r = ref.rollout(cfg, field_grid(cfg), pos, head, g, w, steps=30, noise_seeds=seeds)
    assert np.array_equal(used, r["controllers"].transpose(1, 0, 2))
    assert 0.2 < used.mean() < 0.8  # both controllers in use (band 4 or 3: P = 0.5)
    redraws = [t for t in range(30) if ref.adaptive_redraws(cfg, t)[0]]
    assert redraws[:5] == [0, 3, 5, 8, 10]  # every 2.5 periods
    for t in range(1, 30):
        if t not in redraws:
            assert np.array_equal(used[t], used[t - 1])
    np.testing.assert_allclose(sim.get_state()[0], r["final_positions"], atol=POS_ATOL)
    chunked = ts.Simulator(cfg, S, kernel=kernel)
    chunked.reset(seeds)
    chunked.set_controllers(g, w)
    chunked.run(steps=13)
    chunked.run(steps=17)
    assert np.array_equal(chunked.get_state()[0], sim.get_state()[0])
    assert np.array_equal(chunked.controller_index(), used[-1])
