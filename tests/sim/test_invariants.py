"""Exact hand-built cases on the Taichi Simulator (docs/model.md §1–4), no reference needed.

Controllers are chosen so their outputs are known exactly in float32: the zero genome gives
a = (0.5, 0.5) whatever the inputs (sigmoid(0) = 0.5), and with a zero reservoir every hidden unit
is softplus(0) = ln 2 > 0, so genes of +-50 put +-312 into a sigmoid, which float32 saturates to
exactly 0 or 1. Positions are placed on values exact in float32 where an edge is tested.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm.sim import reference as ref
from taichi_swarm.sim.landscapes import field_grid

ZERO = np.zeros(18)
R = 0.055  # robot radius
PERIOD_STEP = 0.075 * 0.1  # m per period at a = (0.5, 0.5): v_b = 0.05 + 0.025


def saturating(a0: float, a1: float) -> np.ndarray:
    """Genome driving a to exactly (a0, a1) in {0, 0.5, 1}^2 with the zero reservoir."""
    gene = {0.0: -50.0, 0.5: 0.0, 1.0: 50.0}
    return np.r_[np.full(9, gene[a0]), np.full(9, gene[a1])]


def make(cfg, positions, headings, genome=ZERO, w_hidden=None):
    """A Simulator over len(positions) swarms: positions (S, N, 2), headings (S, N)."""
    positions = np.asarray(positions, dtype=np.float64)
    headings = np.asarray(headings, dtype=np.float64)
    S = positions.shape[0]
    sim = ts.Simulator(cfg, S)
    sim.set_state(positions, headings)
    genome = np.asarray(genome, dtype=np.float64)
    genomes = np.broadcast_to(genome, (S, 18)) if genome.ndim == 1 else genome
    sim.set_controllers(genomes, np.zeros(cfg.reservoir_shape) if w_hidden is None else w_hidden)
    return sim


def f32(x):
    return float(np.float32(x))


# --------------------------------------------------------------------------------------------
# Controller outputs
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("controller", ["original", "paper"])
def test_zero_genome_gives_half_whatever_the_inputs(controller):
    cfg = ts.SimConfig(controller=controller)
    rng = np.random.default_rng(11)
    S = 3
    pos = rng.uniform(3.0, 7.0, (S, 14, 2))
    head = rng.uniform(-np.pi, np.pi, (S, 14))
    w = rng.uniform(-2, 2, (S, *cfg.reservoir_shape))
    sim = make(cfg, pos, head, np.zeros((S, 18)), w)
    assert np.ptp(sim.observe()) > 1.0  # the inputs do vary
    v = np.float32(cfg.max_speed) * np.float32(0.5)  # a = 0.5: half speed, no turn
    np.testing.assert_array_equal(sim.actions(), np.broadcast_to([v, 0.0], (S, 14, 2)))


def test_large_genes_saturate_exactly():
    cfg = ts.SimConfig(n_robots=3)
    pos = [[[2.0, 2.0], [2.5, 2.0], [8.0, 8.0]]] * 4
    genomes = np.array([saturating(a0, a1) for a0, a1 in [(0, 0), (0, 1), (1, 0), (1, 1)]])
    sim = make(cfg, pos, np.zeros((4, 3)), genomes)
    a = sim.actions()
    a01 = np.array([[0, 0], [0, 1], [1, 0], [1, 1]], dtype=np.float32)  # the outputs a
    v, w = np.float32(cfg.max_speed), np.float32(cfg.max_turn_rate)
    expected = np.stack([v * a01[:, 0], w * (2 * a01[:, 1] - 1)], -1)  # the commands
    np.testing.assert_array_equal(a, np.broadcast_to(expected[:, None, :], (4, 3, 2)))


# --------------------------------------------------------------------------------------------
# Kinematics
# --------------------------------------------------------------------------------------------


def test_lone_robot_zero_genome_drives_straight():
    """a = (0.5, 0.5): v = 0.05, omega = 0, both wheels 0.075 m/s: straight at 0.075 m/s."""
    cfg = ts.SimConfig(n_robots=1)
    heads = np.array([0.3, -2.0, 3.0, -3.1, 1.5707964])
    p0 = np.array([[3.0, 4.0], [6.0, 6.0], [7.0, 5.0], [6.5, 2.5], [5.0, 1.0]])
    sim = make(cfg, p0[:, None, :], heads[:, None])
    k = 40
    out = sim.run(steps=k, record=True)
    pos, head = sim.get_state()
    th = heads.astype(np.float32).astype(np.float64)
    unit = np.stack([np.cos(th), np.sin(th)], axis=-1)

    # Each substep adds the same float32 increment to a coordinate below 8 m, rounding by at most
    # half an ulp (2.4e-7 m), possibly in the same direction every time: 2 j such roundings after
    # j periods (1.9e-5 m after 40). Driving at 0.07 instead of 0.075 m/s would be 2e-2 m off.
    def bound(j):
        return (2 * j + 1) * 2.4e-7

    for j in range(k):  # recorded s_j
        np.testing.assert_allclose(
            out.positions[:, j, 0], p0 + PERIOD_STEP * j * unit, rtol=0, atol=bound(j)
        )
    np.testing.assert_allclose(pos[:, 0], p0 + PERIOD_STEP * k * unit, rtol=0, atol=bound(k))
    # omega_b = 0 exactly, so the heading never changes, not even by rounding.
    np.testing.assert_array_equal(head[:, 0], heads.astype(np.float32))
    np.testing.assert_array_equal(out.headings[:, :, 0], np.repeat(th[:, None], k, 1))
    # empty quadrants: d input 1, h input 0; alone, phi = 0
    obs = sim.observe()
    np.testing.assert_array_equal(obs[:, 0, :8], [[1.0] * 4 + [0.0] * 4] * 5)
    np.testing.assert_array_equal(out.order, 0.0)
    np.testing.assert_array_equal(out.collisions, 0)


CLIPPED = (0.147 - (0.125 - 0.6283 * 0.0425)) / 0.085  # a = (1, 1): right wheel at the clip


@pytest.mark.parametrize(
    ("a0", "a1", "omega"),
    [(0, 1, 0.6283), (0, 0, -0.6283), (1, 1, CLIPPED), (1, 0, -CLIPPED)],
)
def test_turn_rates_from_headings(a0, a1, omega):
    """Hard turns: a = (0, 1) turns at 0.6283 rad/s; a = (1, 1) is limited by the 0.147 m/s wheel
    clip to (0.147 - (0.125 - 0.6283 * 0.0425)) / 0.085 = 0.573 rad/s. Read off the headings."""
    assert abs(CLIPPED - 0.5729) < 1e-3
    cfg = ts.SimConfig(n_robots=1)
    theta0 = 0.25
    sim = make(cfg, [[[5.0, 5.0]]], [[theta0]], saturating(a0, a1))
    k = 30  # 3 s: about 1.8 rad, so the headings also pass through a wrap for omega < 0
    out = sim.run(steps=k, record=True)
    _, head = sim.get_state()
    t = np.arange(k) * 0.1
    expected = ref.wrap(f32(theta0) + omega * t)
    np.testing.assert_allclose(ref.wrap(out.headings[0, :, 0] - expected), 0.0, rtol=0, atol=1e-5)
    assert abs(ref.wrap(head[0, 0] - (f32(theta0) + omega * k * 0.1))) < 1e-5
    # unwrapped rate from consecutive headings
    rates = ref.wrap(np.diff(out.headings[0, :, 0].astype(np.float64))) / 0.1
    np.testing.assert_allclose(rates, omega, rtol=0, atol=5e-5)


# --------------------------------------------------------------------------------------------
# Sensing
# --------------------------------------------------------------------------------------------


def test_bearings_exactly_on_quadrant_edges():
    """Observer at (5, 5) heading 0; neighbours at bearings +pi/4 (left), +3pi/4 (back), -3pi/4
    (right), -pi/4 (front): each edge belongs to the quadrant it opens (docs/model.md §3)."""
    cfg = ts.SimConfig(n_robots=5)
    a = 0.5
    pts = [[5.0, 5.0], [5 + a, 5 + a], [5 - a, 5 + a], [5 - a, 5 - a], [5 + a, 5 - a]]
    heads = [0.0, 0.1, 0.2, 0.3, 0.4]  # robot j has heading j / 10, so h_q names the robot
    sim = make(cfg, [pts], [heads])
    obs = sim.observe()[0, 0]
    d_in = 2 * math.hypot(a, a) / 2.0 - 1.0
    np.testing.assert_allclose(obs[:4], d_in, rtol=0, atol=1e-6)
    # q0 front <- robot 4 (-pi/4), q1 left <- robot 1 (+pi/4), q2 back <- 2, q3 right <- 3
    np.testing.assert_allclose(
        obs[4:8], np.float32([0.4, 0.1, 0.2, 0.3]) / np.pi, rtol=0, atol=1e-7
    )
    # Each alone in the scene lands in the same quadrant.
    for j, q in [(1, 1), (2, 2), (3, 3), (4, 0)]:
        cfg2 = ts.SimConfig(n_robots=2)
        sim2 = make(cfg2, [[pts[0], pts[j]]], [[0.0, heads[j]]])
        o = sim2.observe()[0, 0]
        assert o[4 + q] == pytest.approx(np.float32(heads[j]) / np.pi, abs=1e-7)
        others = [qq for qq in range(4) if qq != q]
        np.testing.assert_array_equal(o[others], 1.0)
        np.testing.assert_array_equal(o[[4 + qq for qq in others]], 0.0)


def test_sensor_range_edge():
    """A neighbour at 2.0 m is seen (0 < d <= 2), one at 2.01 m is not."""
    cfg = ts.SimConfig(n_robots=2)
    sim = make(cfg, [[[5.0, 5.0], [7.0, 5.0]], [[5.0, 5.0], [7.01, 5.0]]], [[0.0, 1.0]] * 2)
    obs = sim.observe()
    # seen: front quadrant at distance 2 (input 2 * 2 / 2 - 1 = 1) with relative heading 1 rad
    assert obs[0, 0, 0] == pytest.approx(1.0, abs=1e-7)
    assert obs[0, 0, 4] == pytest.approx(1.0 / np.pi, abs=1e-7)
    # and it sees the observer behind it (bearing pi - 1 rad: left quadrant), h = -1 rad
    assert obs[0, 1, 5] == pytest.approx(-1.0 / np.pi, abs=1e-7)
    # not seen: the empty-quadrant defaults
    np.testing.assert_array_equal(obs[1, :, :8], [[1.0] * 4 + [0.0] * 4] * 2)


def test_nearest_neighbour_ties_go_to_lower_index():
    cfg = ts.SimConfig(n_robots=3)
    # robots 1 and 2 both 1.25^0.5 m away in the front quadrant, mirror images of each other
    layouts = [
        [[5.0, 5.0], [6.0, 5.5], [6.0, 4.5]],
        [[5.0, 5.0], [6.0, 4.5], [6.0, 5.5]],
        [[5.0, 5.0], [6.0, 5.5], [5.75, 4.5]],  # robot 2 strictly nearer: it wins
    ]
    heads = [[0.0, 0.3, -0.7]] * 3
    obs = make(cfg, layouts, heads).observe()
    np.testing.assert_allclose(obs[:, 0, 4], np.float32([0.3, 0.3, -0.7]) / np.pi, atol=1e-7)
    np.testing.assert_allclose(obs[0, 0, 0], 2 * math.sqrt(1.25) / 2 - 1, atol=1e-6)
    np.testing.assert_allclose(obs[2, 0, 0], 2 * math.hypot(0.75, 0.5) / 2 - 1, atol=1e-6)


def _expected_circle(L, x, y):
    """G of the cell holding (x, y), from the docs/model.md §1 formula in float64."""
    if not (0 <= x < L and 0 <= y < L):
        return 0.0
    cx = (math.floor(x / 0.04) + 0.5) * 0.04
    cy = (math.floor(y / 0.04) + 0.5) * 0.04
    return 255.0 * max(0.0, 1.0 - math.hypot(cx - L / 2, cy - L / 2) / (L / 2))


@pytest.mark.parametrize("L", [10.0, 30.0, 45.0])
def test_field_values_centre_ring_outside(L):
    """Points 0.01 m inside a cell (far from float32 cell-edge ambiguity)."""
    c = L / 2
    ring = 0.4 * L
    pts = [
        [c + 0.01, c + 0.01],  # arena centre
        [c + 0.01, c + ring + 0.01],  # spawn ring, box centre for alpha = 0
        [c + ring + 0.01, c + 0.01],  # spawn ring, alpha = pi / 2
        [L - 0.03, c + 0.01],  # last cell column, inside
        [-0.01, c],  # outside, left
        [L, c],  # x = L is outside [0, L)
        [c, L + 0.5],  # outside, top
        [c + 3.0, -1e-3],  # outside, bottom
    ]
    cfg = ts.SimConfig(arena_size=L, n_robots=len(pts))
    sim = make(cfg, [pts], [[0.0] * len(pts)])
    obs = sim.observe()[0]
    g = (obs[:, 8].astype(np.float64) + 1.0) * 127.5
    expected = np.array([_expected_circle(L, x, y) for x, y in pts])
    # g / 127.5 - 1 in float32: 1e-6 on the input is 1.3e-4 on g
    np.testing.assert_allclose(g, expected, rtol=0, atol=2e-4)
    assert expected[0] > 0.99 * 255
    assert abs(expected[1] - 0.2 * 255) < 2 and abs(expected[2] - 0.2 * 255) < 2
    np.testing.assert_array_equal(obs[4:, 8], -1.0)  # outside: g = 0 -> input -1 exactly
    out = sim.run(steps=1, traces=True)
    np.testing.assert_allclose(out.mean_field[0, 0], expected.mean() / 255.0, atol=1e-6)


# --------------------------------------------------------------------------------------------
# Record terms
# --------------------------------------------------------------------------------------------


def test_order_aligned_isolated_and_mixed():
    cfg = ts.SimConfig(n_robots=3)
    layouts = [
        [[5.0, 5.0], [5.5, 5.2], [4.6, 5.7]],  # aligned group, all within 2 m
        [[1.0, 1.0], [4.0, 1.0], [1.0, 4.0]],  # isolated: > 2 m apart
        [[5.0, 5.0], [5.5, 5.0], [8.5, 8.5]],  # a pair at right angles, one isolated
    ]
    heads = [[0.7, 0.7, 0.7], [0.1, 2.0, -2.5], [0.0, np.pi / 2, 1.0]]
    out = make(cfg, layouts, heads).run(steps=1, traces=True)
    phi = out.order[:, 0]
    assert phi[0] == pytest.approx(1.0, abs=1e-6)
    assert phi[1] == 0.0
    assert phi[2] == pytest.approx(2 * (math.sqrt(2) / 2) / 3, abs=1e-6)


def test_collision_count_of_known_layout():
    """Pairs closer than 2r + 0.01 = 0.12 m count once each."""
    cfg = ts.SimConfig(n_robots=7)
    h = 0.115 * math.sqrt(3) / 2
    pts = [
        [2.0, 2.0], [2.1199, 2.0],  # 0.1199 m: counted
        [6.0, 6.0], [6.1201, 6.0],  # 0.1201 m: not counted
        [3.0, 8.0], [3.115, 8.0], [3.0575, 8.0 + h],  # triangle of side 0.115 m: 3 pairs
    ]  # fmt: skip
    out = make(cfg, [pts], [[0.0] * 7]).run(steps=1, traces=True)
    assert out.collisions[0, 0] == 4
    _, _, coll = ref.metrics(cfg, field_grid(cfg), np.array([pts]), np.zeros((1, 7)))
    assert coll[0] == 4


# --------------------------------------------------------------------------------------------
# Collisions
# --------------------------------------------------------------------------------------------


def one_pass_cfg(n, passes=1):
    return ts.SimConfig(n_robots=n, collision_iterations=passes, control_period=0.05,
                        duration=0.05)  # fmt: skip


def test_overlapping_pair_separated_by_one_pass():
    """Both heading +y (perpendicular to their separation): kinematics moves them identically by
    0.075 * 0.05 m, then one pass pushes each by half the overlap: distance exactly 2r."""
    cfg = one_pass_cfg(2)
    sim = make(cfg, [[[5.0, 5.0], [5.08, 5.0]]], [[np.pi / 2, np.pi / 2]])
    sim.run(steps=1)
    pos, _ = sim.get_state()
    p = pos[0].astype(np.float64)
    assert np.linalg.norm(p[1] - p[0]) == pytest.approx(2 * R, abs=1e-6)
    np.testing.assert_allclose(p[:, 0], [5.04 - R, 5.04 + R], atol=1e-6)
    np.testing.assert_allclose(p[:, 1], 5.0 + 0.075 * 0.05, atol=1e-6)


def test_coincident_robots_pushed_along_x():
    cfg = one_pass_cfg(2)
    sim = make(cfg, [[[5.0, 5.0], [5.0, 5.0]]], [[np.pi / 2, np.pi / 2]])
    sim.run(steps=1)
    p = sim.get_state()[0][0].astype(np.float64)
    np.testing.assert_allclose(p[:, 0], [5.0 - R, 5.0 + R], atol=1e-6)  # lower index to -x
    np.testing.assert_allclose(p[:, 1], 5.0 + 0.075 * 0.05, atol=1e-6)
    # three coincident: each pair pushes by r, lower index towards -x -> -2r, 0, +2r
    cfg3 = one_pass_cfg(3)
    sim3 = make(cfg3, [[[5.0, 5.0]] * 3], [[np.pi / 2] * 3])
    sim3.run(steps=1)
    p3 = sim3.get_state()[0][0].astype(np.float64)
    np.testing.assert_allclose(p3[:, 0], [5.0 - 2 * R, 5.0, 5.0 + 2 * R], atol=1e-6)
    expected = ref.resolve_collisions(cfg3, np.full((1, 3, 2), 5.0), passes=1)[0]
    np.testing.assert_allclose(p3[:, 0], expected[:, 0], atol=1e-6)


def max_overlap(p):
    d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p)) * 1e9
    return max(0.0, (2 * R - d).max())


def test_packed_cluster_overlap_shrinks_pass_by_pass():
    n = 10
    rng = np.random.default_rng(5)
    p0 = rng.uniform(5.0, 5.25, (n, 2))
    theta = np.float32(np.pi / 2)
    shift = 0.075 * 0.05 * np.array([np.cos(np.float64(theta)), np.sin(np.float64(theta))])
    overlaps = [max_overlap(p0)]
    for passes in (1, 2, 3, 4):
        cfg = one_pass_cfg(n, passes)
        sim = make(cfg, [p0], [[theta] * n])
        sim.run(steps=1)
        p = sim.get_state()[0][0].astype(np.float64)
        expected = ref.resolve_collisions(cfg, (p0.astype(np.float32) + shift)[None])[0]
        # float32 pushes on ~5 m coordinates: a few ulps per pass
        np.testing.assert_allclose(p, expected, rtol=0, atol=2e-6 * passes)
        overlaps.append(max_overlap(p))
    assert overlaps[0] > 0.08  # really packed
    assert all(b < a for a, b in zip(overlaps, overlaps[1:], strict=False)), overlaps


def test_walls_keep_centres_inside():
    """walls = True clamps every centre into [r, L - r]^2 after each substep."""
    L = 10.0
    pts, heads = [], []
    for k in range(3):  # robots 0.5 m from each wall (and corners), heading out
        s = 2.0 + 3.0 * k
        pts += [[0.5, s], [L - 0.5, s], [s, 0.5], [s, L - 0.5]]
        heads += [np.pi * 0.999, 0.0, -np.pi / 2, np.pi / 2]
    pts += [[0.3, 0.3], [L - 0.3, L - 0.3]]
    heads += [-3 * np.pi / 4, np.pi / 4]
    n = len(pts)
    genome = saturating(1, 0.5)  # full speed ahead: 0.125 m/s, no turn
    walled = ts.SimConfig(n_robots=n, walls=True)
    out = make(walled, [pts], [heads], genome).run(steps=100, record=True)  # 1.25 m of driving
    lo, hi = R, L - R
    eps = 1e-6  # float32 of 9.945 vs its float64 value
    sim = make(walled, [pts], [heads], genome)
    sim.run(steps=100)
    final = sim.get_state()[0]
    for p in (out.positions, final):
        assert p.min() >= lo - eps and p.max() <= hi + eps
    # they did reach the walls (pressed against them at the end) ...
    at_wall = np.isclose(final[0], lo, atol=1e-5) | np.isclose(final[0], hi, atol=1e-5)
    assert at_wall.any(axis=-1).all()
    # ... and without walls they leave the arena
    free = make(walled.replace(walls=False), [pts], [heads], genome)
    free.run(steps=100)
    fp = free.get_state()[0][0]
    assert np.any((fp < 0) | (fp > L), axis=-1).all()
