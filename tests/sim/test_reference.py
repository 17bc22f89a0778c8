"""Self-checks of the NumPy reference model (taichi_swarm.reference) against docs/model.md by
hand."""

from __future__ import annotations

import numpy as np
import pytest

from taichi_swarm.config import SimConfig
from taichi_swarm.sim import reference as ref
from taichi_swarm.sim.landscapes import field_grid


def _state(points, headings):
    """One swarm: points (N, 2), headings (N,) -> (1, N, 2), (1, N) float64."""
    return np.array([points], dtype=np.float64), np.array([headings], dtype=np.float64)


def test_wrap_range_and_identity():
    a = np.array([-np.pi, np.pi, 3 * np.pi, -3 * np.pi, 0.3, -1e-300, 7.0, -7.0])
    w = ref.wrap(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    assert w[0] == -np.pi and w[1] == -np.pi and w[4] == 0.3  # in-range values unchanged
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)


def test_lone_robot_zero_genome_moves_straight():
    cfg = SimConfig(n_robots=1, duration=1.0)
    p0, h0 = _state([[3.0, 4.0]], [0.3])
    grid = field_grid(cfg)
    out = ref.rollout(cfg, grid, p0, h0, np.zeros((1, 18)), np.zeros((9, 9)))
    t = cfg.n_periods * cfg.control_period  # 1 s
    expected = p0[0, 0] + 0.075 * t * np.array([np.cos(0.3), np.sin(0.3)])
    np.testing.assert_allclose(out["final_positions"][0, 0], expected, atol=1e-12)
    np.testing.assert_allclose(out["final_headings"][0, 0], 0.3, atol=1e-15)
    v_b, w_b = ref.body_velocity(cfg, np.full((1, 1, 2), 0.5))
    np.testing.assert_allclose([v_b[0, 0], w_b[0, 0]], [0.075, 0.0], atol=1e-15)
    obs, neighbours, _ = ref.observe(cfg, grid, p0, h0)
    np.testing.assert_allclose(obs[0, 0, :8], [1.0] * 4 + [0.0] * 4)  # empty quadrants
    assert np.all(neighbours == -1)
    assert out["order"].shape == (1, 10) and np.all(out["order"] == 0.0)


def test_hard_turn_rates():
    cfg = SimConfig()
    v_b, w_b = ref.body_velocity(cfg, np.array([[[0.0, 1.0], [1.0, 1.0], [1.0, 0.0]]]))
    np.testing.assert_allclose(w_b[0, 0], 0.6283, rtol=1e-12)
    np.testing.assert_allclose(v_b[0, 0], 0.025, rtol=1e-12)
    v_r, v_l = 0.147, 0.125 - 0.6283 * 0.085 / 2  # right wheel clipped at max_wheel_speed
    np.testing.assert_allclose(w_b[0, 1], (v_r - v_l) / 0.085, rtol=1e-12)
    assert abs(w_b[0, 1] - 0.5729) < 1e-3
    np.testing.assert_allclose(v_b[0, 1], (v_r + v_l) / 2, rtol=1e-12)
    np.testing.assert_allclose(w_b[0, 2], -0.5729, atol=1e-3)  # left wheel clipped, mirrored
    # Through the controller: speed genes very negative, turn genes very positive -> a = (0, 1).
    cfg1 = SimConfig(n_robots=1, duration=1.0)
    p0, h0 = _state([[5.0, 5.0]], [0.0])
    genome = np.r_[np.full(9, -20.0), np.full(9, 20.0)][None]
    out = ref.rollout(cfg1, field_grid(cfg1), p0, h0, genome, np.zeros((9, 9)))
    np.testing.assert_allclose(out["final_headings"][0, 0], 0.6283, rtol=1e-9)


def test_quadrant_edges_and_relative_headings():
    cfg = SimConfig(n_robots=5)
    pts = [[5.0, 5.0], [6.0, 6.0], [4.0, 6.0], [4.0, 4.0], [6.0, 4.0]]
    pos, hd = _state(pts, [0.0, 0.5, -1.0, 2.0, 3.0])
    obs, neighbours, _ = ref.observe(cfg, field_grid(cfg), pos, hd)
    # bearings pi/4 -> left (1), 3pi/4 -> back (2), -3pi/4 -> right (3), -pi/4 -> front (0)
    assert neighbours[0, 0].tolist() == [4, 1, 2, 3]
    np.testing.assert_allclose(obs[0, 0, :4], np.sqrt(2.0) - 1.0)
    np.testing.assert_allclose(obs[0, 0, 4:8], np.array([3.0, 0.5, -1.0, 2.0]) / np.pi)
    # A quarter turn of the observer moves every neighbour one quadrant clockwise.
    pos, hd = _state(pts, [np.pi / 2, 0.5, -1.0, 2.0, 3.0])
    _, neighbours, _ = ref.observe(cfg, field_grid(cfg), pos, hd)
    assert neighbours[0, 0].tolist() == [1, 2, 3, 4]


def test_sensor_range_edge_and_ties():
    cfg = SimConfig(n_robots=2)
    grid = field_grid(cfg)
    _, nb, _ = ref.observe(cfg, grid, *_state([[5.0, 5.0], [7.0, 5.0]], [0.0, 0.0]))
    assert nb[0, 0, 0] == 1 and nb[0, 1, 2] == 0  # d = 2.0 exactly: seen, both ways
    _, nb, _ = ref.observe(cfg, grid, *_state([[5.0, 5.0], [7.01, 5.0]], [0.0, 0.0]))
    assert np.all(nb == -1)
    cfg3 = SimConfig(n_robots=3)  # equal distances in one quadrant: the lower index wins
    _, nb, _ = ref.observe(cfg3, grid, *_state([[5.0, 5.0], [6.0, 5.1], [6.0, 4.9]], [0.0] * 3))
    assert nb[0, 0, 0] == 1


def test_collisions_and_metrics():
    cfg = SimConfig(n_robots=3)
    r = cfg.robot_radius
    p = np.array([[[2.0, 2.0], [2.0, 2.0], [8.0, 8.0]]])  # 0 and 1 coincident
    q = ref.resolve_collisions(cfg, p, passes=1)
    np.testing.assert_allclose(q[0, :, 0], [2.0 - r, 2.0 + r, 8.0])  # lower index towards -x
    np.testing.assert_allclose(q[0, :, 1], [2.0, 2.0, 8.0])
    pos, hd = _state([[5.0, 5.0], [5.1, 5.0], [5.0, 8.0]], [0.2, 0.2, 1.0])
    f, order, coll = ref.metrics(cfg, field_grid(cfg), pos, hd)
    assert coll[0] == 1  # 0.1 m < 2r + 0.01 m; the far robot has no neighbour: phi = 0
    np.testing.assert_allclose(order[0], 2.0 / 3.0)
    np.testing.assert_allclose(f[0], ref.sample_field(cfg, field_grid(cfg), pos).mean() / 255.0)
    assert (
        ref.sample_field(cfg, field_grid(cfg), np.array([[[-0.01, 5.0], [10.0, 5.0]]])).max() == 0
    )


@pytest.mark.parametrize("n", [5, 14, 50])
def test_spawn_spacing_and_box(n):
    cfg = SimConfig(arena_size=30.0, n_robots=n)
    seeds = np.array([0, 1, 2**63 + 5])
    pos, hd = ref.spawn(cfg, seeds)
    assert pos.shape == (3, n, 2) and hd.shape == (3, n)
    assert np.all(hd >= -np.pi) and np.all(hd < np.pi)
    d = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1) + np.eye(n) * 1e9
    assert d.min() >= cfg.spawn_spacing
    w, c = cfg.spawn_box_side, np.array([15.0, 15.0])
    for s, seed in enumerate(seeds):
        alpha = np.random.default_rng(int(seed)).uniform(0, 2 * np.pi)
        b = c + 0.4 * 30.0 * np.array([np.sin(alpha), np.cos(alpha)])
        np.testing.assert_allclose(np.linalg.norm(b - c), 12.0)
        assert np.all(np.abs(pos[s] - b) <= w / 2)
    again, _ = ref.spawn(cfg, seeds)
    np.testing.assert_array_equal(pos, again)


def test_spawn_walls_and_impossible():
    cfg = SimConfig(arena_size=10.0, n_robots=50, walls=True)
    pos, _ = ref.spawn(cfg, np.arange(4))
    assert pos.min() >= cfg.robot_radius and pos.max() <= 10.0 - cfg.robot_radius
    bad = SimConfig(n_robots=14, spawn_spacing=5.0, spawn_max_draws=50)
    with pytest.raises(ValueError, match=r"n_robots=14.*spawn_spacing=5\.0.*w=3 m"):
        ref.spawn(bad, [0])


def test_evaluate_shapes_and_min():
    cfg = SimConfig(duration=0.5)
    rng = np.random.default_rng(1)
    genomes, w = rng.uniform(-2, 2, (3, 18)), rng.uniform(-1, 1, (9, 9))
    seeds = np.arange(6).reshape(3, 2)
    per_rep = ref.evaluate(cfg, genomes, w, seeds, reduce=None)
    assert per_rep.shape == (3, 2) and np.all((per_rep >= 0) & (per_rep <= 1))
    np.testing.assert_array_equal(ref.evaluate(cfg, genomes, w, seeds), per_rep.min(axis=1))
    paper = cfg.replace(controller="paper")
    wp = rng.uniform(-2, 2, (3, 2, 9, 9))  # per-candidate reservoirs
    assert ref.evaluate(paper, genomes, wp, seeds).shape == (3,)
    pos, hd = ref.spawn(cfg, seeds.reshape(-1))
    out = ref.rollout(cfg, field_grid(cfg), pos, hd, np.repeat(genomes, 2, 0), w, record=True,
                      record_every=2)  # fmt: skip
    assert out["positions"].shape == (6, 3, 14, 2) and out["headings"].shape == (6, 3, 14)
    np.testing.assert_array_equal(out["positions"][:, 0], pos)
    np.testing.assert_allclose(out["fitness"].reshape(3, 2), per_rep)
