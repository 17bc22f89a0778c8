"""Spawns and seeds (docs/model.md §6): box placement, spacing, walls, errors, seed derivation."""

from __future__ import annotations

import math

import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm.sim import seeds as seedlib

SEEDS = np.array([0, 1, 42, 2**32 + 7, 2**63 + 5], dtype=np.uint64)


def box_centre(cfg: ts.SimConfig, seed: int) -> np.ndarray:
    """b of docs/model.md §6 step 1, from the first draw of the seed's generator (no walls)."""
    alpha = np.random.default_rng(int(seed)).uniform(0.0, 2 * np.pi)
    L = cfg.arena_size
    return np.array([L / 2, L / 2]) + 0.4 * L * np.array([math.sin(alpha), math.cos(alpha)])


def min_pair_distance(p: np.ndarray) -> float:
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    return float((d + np.eye(len(p)) * 1e9).min())


@pytest.mark.parametrize("L", [10.0, 30.0, 45.0])
@pytest.mark.parametrize("n", [5, 14, 50])
def test_box_at_four_tenths_of_L(L, n):
    cfg = ts.SimConfig(arena_size=L, n_robots=n)
    w = 3.0 * math.sqrt(n / 14)
    assert cfg.spawn_box_side == pytest.approx(w)
    pos, head = seedlib.spawn(cfg, SEEDS)
    assert pos.shape == (len(SEEDS), n, 2) and head.shape == (len(SEEDS), n)
    for s, seed in enumerate(SEEDS):
        b = box_centre(cfg, seed)
        assert np.linalg.norm(b - L / 2) == pytest.approx(0.4 * L)  # 4, 12, 18 m
        assert np.all(np.abs(pos[s] - b) <= w / 2)
        # the robots do fill the box rather than a corner of it
        assert np.all(np.ptp(pos[s], axis=0) > (0.3 if n == 5 else 0.5) * w)
    assert np.all((head >= -np.pi) & (head < np.pi))
    assert np.ptp(head) > np.pi  # headings spread over the circle


@pytest.mark.parametrize("n", [5, 14, 50, 200])
def test_pairwise_spacing(n):
    cfg = ts.SimConfig(arena_size=45.0, n_robots=n)
    pos, _ = seedlib.spawn(cfg, SEEDS[:3])
    for p in pos:
        assert min_pair_distance(p) >= 0.4
    # and the spacing is what limits them: some pair is close to it for the larger swarms
    if n >= 50:
        assert min(min_pair_distance(p) for p in pos) < 0.45


@pytest.mark.parametrize(("L", "n"), [(10.0, 14), (10.0, 50), (30.0, 200)])
def test_walls_shift_box_inside(L, n):
    cfg = ts.SimConfig(arena_size=L, n_robots=n, walls=True)
    r, w = cfg.robot_radius, cfg.spawn_box_side
    sd = list(range(20))
    pos, _ = seedlib.spawn(cfg, sd)
    shifted = 0
    for s, seed in enumerate(sd):
        b = box_centre(cfg, seed)
        bw = np.clip(b, r + w / 2, L - r - w / 2)  # shifted per axis into [r, L - r]
        shifted += not np.allclose(b, bw)
        assert np.all(np.abs(pos[s] - bw) <= w / 2 + 1e-12)
        assert pos[s].min() >= r and pos[s].max() <= L - r
    assert shifted > 0  # the unshifted box would have crossed the walls
    # without walls the same seeds put some robots beyond [r, L - r]
    free, _ = seedlib.spawn(cfg.replace(walls=False), sd)
    assert free.min() < r or free.max() > L - r


def test_box_too_large_for_walls_is_an_error():
    cfg = ts.SimConfig(arena_size=3.0, n_robots=14, walls=True)  # 3 m box, 2.89 m inside
    with pytest.raises(ValueError, match="spawn_box"):
        seedlib.spawn(cfg, [0])


def test_impossible_spawn_is_a_clear_error():
    cfg = ts.SimConfig(n_robots=14, spawn_spacing=5.0, spawn_max_draws=200)
    with pytest.raises(ValueError, match="n_robots") as exc:
        seedlib.spawn(cfg, [3])
    msg = str(exc.value)
    assert "14" in msg and "5.0" in msg and "3.000" in msg  # N, spacing and box side w
    # the simulator reports the same and keeps its state
    sim = ts.Simulator(cfg, 1)
    p0 = np.array([[[1.0 + i, 2.0] for i in range(14)]])
    sim.set_state(p0, np.zeros((1, 14)))
    with pytest.raises(ValueError, match="n_robots"):
        sim.reset([3])
    pos, _ = sim.get_state()
    np.testing.assert_array_equal(pos, p0.astype(np.float32))


def all_pairs_spawn(cfg: ts.SimConfig, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """docs/model.md §6 with the spacing test against every robot placed (the earlier code)."""
    rng = np.random.default_rng(int(seed))
    centre, w = seedlib.spawn_box(cfg, rng)
    placed = np.empty((cfg.n_robots, 2))
    for i in range(cfg.n_robots):
        for _ in range(cfg.spawn_max_draws):
            p = centre + rng.uniform(-w / 2, w / 2, size=2)
            if i == 0 or np.min(np.sum((placed[:i] - p) ** 2, axis=1)) >= cfg.spawn_spacing**2:
                placed[i] = p
                break
    return placed, seedlib.wrap_angles(rng.uniform(0.0, 2 * np.pi, size=cfg.n_robots))


@pytest.mark.parametrize(("n", "spacing", "box", "walls"), [
    (14, 0.4, 3.0, False), (50, 0.4, 3.0, True), (300, 0.4, 3.0, False),
    (80, 0.55, 2.5, False),  # dense: many rejected draws
    (40, 0.0, 3.0, False),  # no spacing at all
])  # fmt: skip
def test_spawn_grid_gives_the_all_pairs_spawn_bit_for_bit(n, spacing, box, walls):
    cfg = ts.SimConfig(arena_size=30.0, n_robots=n, spawn_spacing=spacing, spawn_box=box,
                       walls=walls)  # fmt: skip
    for seed in [*SEEDS.tolist(), *range(100, 110)]:
        got, want = seedlib.spawn_one(cfg, seed), all_pairs_spawn(cfg, seed)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])


def test_spawning_scales_linearly_in_n():
    """The spacing test looks at nearby cells only: 8x the robots cost about 8x, not 64x."""
    import time

    def seconds(n: int) -> float:
        cfg = ts.SimConfig(arena_size=30.0, n_robots=n)
        best = math.inf
        for seed in range(3):
            t = time.perf_counter()
            seedlib.spawn_one(cfg, seed)
            best = min(best, time.perf_counter() - t)
        return best

    small, large = seconds(1000), seconds(8000)
    assert large < 24 * small, (small, large)
    assert large < 2.0  # the all-pairs test took about 2 s here


def test_same_seed_same_spawn_and_independent_of_batch():
    cfg = ts.SimConfig(arena_size=30.0)
    a = seedlib.spawn(cfg, [5, 6, 7])
    b = seedlib.spawn(cfg, [5, 6, 7])
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    c = seedlib.spawn(cfg, [7])  # a swarm's spawn depends on its seed only
    np.testing.assert_array_equal(c[0][0], a[0][2])
    np.testing.assert_array_equal(c[1][0], a[1][2])
    assert not np.allclose(a[0][0], a[0][1])  # different seeds, different spawns
    # the simulator: reset twice gives the same stored state
    sim = ts.Simulator(cfg, 3)
    sim.reset([5, 6, 7])
    s1 = sim.get_state()
    sim.set_state(np.zeros((3, 14, 2)), np.zeros((3, 14)))
    sim.reset(np.array([5, 6, 7], dtype=np.uint64))
    s2 = sim.get_state()
    np.testing.assert_array_equal(s1[0], s2[0])
    np.testing.assert_array_equal(s1[1], s2[1])


def direct_seed(e, q, run, gen, cand, rep) -> int:
    """docs/model.md §6, literally."""
    ss = np.random.SeedSequence(e, spawn_key=(q, run, gen, cand, rep))
    return int(ss.generate_state(1, np.uint64)[0])


def test_spawn_seed_derivation():
    assert seedlib.PURPOSES == {
        "evolution": 0, "crossval": 1, "scalability": 2, "behaviour": 3, "retest": 4,
        "robustness": 6, "ratios": 7, "adaptive": 8,
    }  # fmt: skip
    cases = [(0, (0, 0, 0, 0, 0)), (2022, (0, 3, 17, 24, 1)), (2**40 + 1, (4, 29, 0, 5, 0)),
             (7, (1, 2, 0, 11, 29)), (7, (2, 2, 0, 11, 29)), (7, (3, 0, 0, 2, 0))]  # fmt: skip
    for e, key in cases:
        assert seedlib.spawn_seed(e, *key) == direct_seed(e, *key)
    grid = seedlib.spawn_seeds(2022, 0, [3, 5], 7, 4, 2)
    assert grid.shape == (2, 4, 2) and grid.dtype == np.uint64
    for a, run in enumerate([3, 5]):
        for c in range(4):
            for r in range(2):
                assert int(grid[a, c, r]) == direct_seed(2022, 0, run, 7, c, r)
    assert len(np.unique(grid)) == grid.size
    # purposes give different streams
    assert seedlib.spawn_seed(1, 0, 0, 0, 0, 0) != seedlib.spawn_seed(1, 1, 0, 0, 0, 0)


@pytest.mark.parametrize(("controller", "half", "shape"),
                         [("original", 1.0, (9, 9)), ("paper", 2.0, (2, 9, 9))])  # fmt: skip
def test_reservoir_derivation(controller, half, shape):
    cfg = ts.SimConfig(controller=controller)
    for e, k in [(0, 0), (2022, 3), (2022, 29)]:
        w = seedlib.reservoir(cfg, e, k)
        rng = np.random.default_rng(np.random.SeedSequence(e, spawn_key=(9, k)))
        np.testing.assert_array_equal(w, rng.uniform(-half, half, size=shape))
        assert w.shape == shape and np.abs(w).max() <= half
    assert not np.array_equal(seedlib.reservoir(cfg, 1, 0), seedlib.reservoir(cfg, 1, 1))


# --------------------------------------------------------------------------------------------
# Spawn rules of the follow-ups (docs/followups.md) and the L/10 box
# --------------------------------------------------------------------------------------------


def test_default_spawn_golden_and_explicit_ring():
    """The default spawn is docs/model.md §6's, as before the spawn rules (golden values), and
    spawn_rule = "ring" or "auto" on any of the base study's landscapes is it bit for bit."""
    cfg = ts.SimConfig(arena_size=30.0)
    pos, head = seedlib.spawn(cfg, [0, 2022])
    np.testing.assert_allclose(pos[0, 0], [5.210900378722265, 5.79872540879619], rtol=1e-13)
    np.testing.assert_allclose(pos[1, 13], [27.258958247526458, 13.69562732697955], rtol=1e-13)
    np.testing.assert_allclose(head[[0, 1], [0, 13]], [-1.0515278325346884, -1.912152584244855],
                               rtol=1e-13)  # fmt: skip
    for other in (cfg.replace(spawn_rule="ring"), cfg.replace(landscape="bimodal"),
                  cfg.replace(landscape="linear", spawn_box_rule="scaled")):  # fmt: skip
        got = seedlib.spawn(other, [0, 2022])
        assert np.array_equal(got[0], pos) and np.array_equal(got[1], head)


def centres(cfg, n_seeds=200):
    """The box centres of many seeds (the rule's first draw) and the spawns themselves."""
    sd = np.arange(n_seeds) + 1000
    boxes = np.array([seedlib.spawn_box(cfg, np.random.default_rng(int(s)))[0] for s in sd])
    return boxes, seedlib.spawn(cfg, sd)[0]


@pytest.mark.parametrize("s", [1.0, 0.5, 0.0])
def test_corner_rule_arc_round_the_peak_corner(s):
    cfg = ts.SimConfig(arena_size=30.0, n_robots=20, landscape="circle_corner",
                       spawn_distance=0.4 * s)  # fmt: skip
    assert cfg.spawn_centre_rule == "corner"
    boxes, pos = centres(cfg)
    np.testing.assert_allclose(np.hypot(*boxes.T), 27.0 * s, atol=1e-12)  # 0.9 L s
    if s > 0:  # a ~ U(0, pi/2): both coordinates >= 0, the arc covered
        angle = np.arctan2(boxes[:, 0], boxes[:, 1])
        assert angle.min() >= 0 and angle.max() <= np.pi / 2
        assert angle.min() < 0.1 and angle.max() > np.pi / 2 - 0.1
    w = cfg.spawn_box_side
    assert np.all(np.abs(pos - boxes[:, None]) <= w / 2)


@pytest.mark.parametrize(("landscape", "rule"), [("bimodal_equal", "line_y"),
                         ("linear_falling", "line_x"), ("linear_sym", "line_x")])  # fmt: skip
@pytest.mark.parametrize("s", [1.0, 0.25, 0.0])
def test_line_rules(landscape, rule, s):
    """y = c + 0.4 L, x ~ U(c - 0.4 L s, c + 0.4 L s) (bimodal); axes swapped for the maps that
    vary in x (the reading that matches the map: robots start at the low end of the ramp)."""
    L = 30.0
    cfg = ts.SimConfig(arena_size=L, n_robots=20, landscape=landscape, spawn_distance=0.4 * s)
    assert cfg.spawn_centre_rule == rule
    boxes, pos = centres(cfg)
    fixed, free = (boxes[:, 1], boxes[:, 0]) if rule == "line_y" else (boxes[:, 0], boxes[:, 1])
    np.testing.assert_array_equal(fixed, 27.0)
    half = 12.0 * s
    assert free.min() >= 15 - half and free.max() <= 15 + half
    if s > 0:
        assert free.min() < 15 - 0.9 * half and free.max() > 15 + 0.9 * half
    assert np.all(np.abs(pos - boxes[:, None]) <= cfg.spawn_box_side / 2)


def test_centre_spawn_and_arena_tenth_box():
    """s = 0 on the ring (the ratios re-test) puts every box at the centre; the follow-ups'
    box side is L / 10 (3 m for 20 robots in 30 m); explicit rules override the landscape's."""
    cfg = ts.SimConfig(arena_size=30.0, n_robots=20, spawn_distance=0.0,
                       spawn_box_rule="arena_tenth")  # fmt: skip
    assert cfg.spawn_box_side == 3.0 and cfg.replace(arena_size=10.0).spawn_box_side == 1.0
    assert ts.SimConfig(n_robots=20).spawn_box_side == pytest.approx(3 * math.sqrt(20 / 14))
    boxes, pos = centres(cfg, 50)
    np.testing.assert_array_equal(boxes, 15.0)
    assert np.all(np.abs(pos - 15.0) <= 1.5) and min(min_pair_distance(p) for p in pos) >= 0.4
    ring = cfg.replace(landscape="circle_corner", spawn_rule="ring", spawn_distance=0.4)
    np.testing.assert_allclose(np.hypot(*(centres(ring, 20)[0] - 15.0).T), 12.0, atol=1e-12)
    corner = cfg.replace(spawn_rule="corner", spawn_distance=0.4)  # on the circle landscape
    np.testing.assert_allclose(np.hypot(*centres(corner, 20)[0].T), 27.0, atol=1e-12)


@pytest.mark.parametrize("rule", ["ring", "corner", "line_x", "line_y"])
def test_reference_spawn_follows_the_rules(rule):
    from taichi_swarm.sim import reference as ref

    cfg = ts.SimConfig(arena_size=30.0, n_robots=20, spawn_rule=rule, spawn_distance=0.3,
                       spawn_box_rule="arena_tenth")  # fmt: skip
    got, want = seedlib.spawn(cfg, np.arange(8)), ref.spawn(cfg, np.arange(8))
    np.testing.assert_allclose(got[0], want[0], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(got[1], want[1])
    locus = seedlib.spawn_locus(cfg, 2000)  # every box centre lies on the drawn locus
    boxes = centres(cfg, 30)[0]
    assert np.min(np.linalg.norm(boxes[:, None] - locus[None], axis=-1), axis=1).max() < 0.05
