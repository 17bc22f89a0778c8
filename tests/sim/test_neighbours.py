"""The uniform-grid neighbour search (neighbours.py, SimConfig.neighbour_search) against all pairs.

The grid only changes which robots a robot looks at: nearest neighbours are chosen by the key
(d^2, j) whatever the visiting order, and collision terms are summed in ascending j from
sorted neighbour lists, so on the CPU observations, traces and states agree with the all-pairs
path bit for bit. (A GPU compiler may contract the two paths' float arithmetic differently;
there they must agree to float32 tolerance.)
"""

from __future__ import annotations

import os

import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm.bench.models import CALIBRATED
from taichi_swarm.config import GRID_THRESHOLD
from taichi_swarm.sim import seeds

CPU = os.environ.get("TAICHI_SWARM_TEST_ARCH", "cpu") == "cpu"
S = 3


def assert_same(a, b, atol: float) -> None:
    """Bit for bit on the CPU; within atol on a GPU backend (see the module docstring)."""
    if CPU:
        np.testing.assert_array_equal(a, b)
    else:
        np.testing.assert_allclose(a, b, rtol=0, atol=atol)


def pair(cfg: ts.SimConfig, n_swarms: int = S) -> dict[str, ts.Simulator]:
    """The same configuration once with each neighbour search, on the general kernel (the
    tiles, which read the same grid, are checked against it in test_kernels_tiles)."""
    sims = {
        m: ts.Simulator(cfg.replace(neighbour_search=m), n_swarms, kernel="general")
        for m in ("all_pairs", "grid")
    }
    assert not sims["all_pairs"].cfg.uses_grid and sims["grid"].cfg.uses_grid
    return sims


# --------------------------------------------------------------------------------------------
# The config field
# --------------------------------------------------------------------------------------------


def test_neighbour_search_field():
    with pytest.raises(ValueError, match="neighbour_search: expected one of auto, all_pairs, grid"):
        ts.SimConfig(neighbour_search="octree")
    assert not ts.SimConfig(n_robots=GRID_THRESHOLD).uses_grid
    assert ts.SimConfig(n_robots=GRID_THRESHOLD + 1).uses_grid
    assert ts.SimConfig(n_robots=5, neighbour_search="grid").uses_grid
    assert not ts.SimConfig(n_robots=1000, neighbour_search="all_pairs").uses_grid
    cfg = ts.SimConfig(neighbour_search="grid")
    assert cfg.to_dict()["neighbour_search"] == "grid"  # so every HDF5 log records it
    assert ts.SimConfig.from_dict(cfg.to_dict()) == cfg


# --------------------------------------------------------------------------------------------
# Observations
# --------------------------------------------------------------------------------------------


def edge_cases(rng, n: int, L: float) -> tuple[np.ndarray, np.ndarray]:
    """One swarm of n robots (n >= 150) with the grid's hard cases, the rest random in the arena.

    Coordinates are multiples of 1/8 m, so offsets and squared distances are exact. Robots
    3m, 3m + 1, 3m + 2 (m < 20), far left of the arena and 3.125 m apart: a robot heading 0
    and two at (1, +-0.5) from it, the same d^2 in its front quadrant, the lower index
    above; some pairs straddle a row of cells, so the grid visits the higher index first.
    Robots 60-74, far right: a robot heading 0 with one robot exactly 2 m ahead and one 2 m to
    its left (both seen: d <= range). Then coincident pairs, and robots far outside the arena
    on every side, each with a neighbour."""
    pos = rng.uniform(0.0, L, (n, 2))
    head = rng.uniform(-np.pi, np.pi, n)
    k = 0
    for m in range(20):
        x, y = -50.0, -60.0 + 3.125 * m
        pos[k : k + 3] = [(x, y), (x + 1.0, y + 0.5), (x + 1.0, y - 0.5)]
        head[k : k + 3] = [0.0, 1.0, -1.0]
        k += 3
    for m in range(5):
        x, y = L + 50.0, 5.0 * m
        pos[k : k + 3] = [(x, y), (x + 2.0, y), (x, y + 2.0)]
        head[k : k + 3] = [0.0, 1.0, -1.0]
        k += 3
    pos[k : k + 4] = pos[k + 4 : k + 8]  # coincident pairs
    k += 8
    far = [(-0.5, 3.0), (-120.0, -40.0), (L + 0.25, L + 0.25), (3.0, L + 500.0), (-1e3, 2e3)]
    for q in far:
        pos[k : k + 2] = [q, (q[0] + 0.75, q[1] - 0.5)]
        k += 2
    assert k <= n
    return pos, head


LAYOUTS = ["spawn", "spread", "edges"]


@pytest.mark.parametrize("n", [150, 400])
@pytest.mark.parametrize("layout", LAYOUTS)
def test_observations_identical_to_all_pairs(layout, n):
    """Dense spawns, robots spread over and beyond a 30 m arena, and the edge cases above."""
    L = 30.0
    cfg = ts.SimConfig(n_robots=n, arena_size=L)
    sims = pair(cfg)
    rng = np.random.default_rng(n + len(layout))
    if layout == "spawn":
        pos, head = seeds.spawn(cfg, np.arange(S) + n)
    elif layout == "spread":
        pos = rng.uniform(-0.5 * L, 1.5 * L, (S, n, 2))
        head = rng.uniform(-np.pi, np.pi, (S, n))
    else:
        cases = [edge_cases(rng, n, L) for _ in range(S)]
        pos, head = np.stack([c[0] for c in cases]), np.stack([c[1] for c in cases])
    obs = {}
    for m, sim in sims.items():
        sim.set_state(pos, head)
        obs[m] = sim.observe()
    assert_same(obs["grid"], obs["all_pairs"], atol=1e-6)
    o = obs["all_pairs"]
    seen = (o[..., 4:8] != 0).sum(-1)  # quadrants with a neighbour (relative heading != 0)
    if layout == "spawn":
        assert seen.mean() > 3.0  # dense: nearly every quadrant holds a neighbour
    else:
        assert seen.min() == 0 and seen.max() >= 2  # sparse, yet some see several
        outside = np.any((pos < 0) | (pos >= L), axis=-1)
        assert outside.sum() >= 10 and np.all(o[outside][:, 8] == -1.0)  # g = 0 outside
    if layout == "edges":
        for s in range(S):
            # the ties go to the lower index: its relative heading 1 rad, not the other's -1
            np.testing.assert_allclose(o[s, 0:60:3, 4], 1.0 / np.pi, rtol=0, atol=1e-6)
            # at exactly the range: d = 2 m (input 1), yet seen (heading input != 0)
            np.testing.assert_array_equal(o[s, 60:75:3, 0:2], 1.0)
            want = np.tile([1 / np.pi, -1 / np.pi], (5, 1))
            np.testing.assert_allclose(o[s, 60:75:3, 4:6], want, rtol=0, atol=1e-6)


# --------------------------------------------------------------------------------------------
# Rollouts
# --------------------------------------------------------------------------------------------


def run_pair(sims, pos, head, steps: int, rng) -> dict:
    genomes = rng.uniform(-2.0, 2.0, (S, 18))
    w = rng.uniform(-1.0, 1.0, (S, 9, 9))
    out = {}
    for m, sim in sims.items():
        sim.set_state(pos, head)
        sim.set_controllers(genomes, w)
        out[m] = (sim.run(steps=steps, traces=True), *sim.get_state())
    return out


def assert_runs_same(out) -> None:
    (a, pa, ha), (g, pg, hg) = out["all_pairs"], out["grid"]
    # tolerances for a GPU backend: 50 periods of float32 drift near 10-40 m
    assert_same(pg, pa, atol=1e-4)
    assert_same(hg, ha, atol=1e-4)
    assert_same(g.fitness, a.fitness, atol=1e-5)
    assert_same(g.mean_field, a.mean_field, atol=1e-5)
    # Phi sums every robot within 2 m (docs/model.md §3) in the order the search visits them,
    # cells or ascending j: float32 rounding apart, even on the CPU (it moves no robot)
    np.testing.assert_allclose(g.order, a.order, rtol=0, atol=1e-5 if CPU else 1e-4)
    if CPU:
        np.testing.assert_array_equal(g.collisions, a.collisions)
    else:  # a pair at the 2r + margin edge may count on one side only
        assert np.abs(g.collisions - a.collisions).sum() <= 0.01 * a.collisions.sum() + 2


@pytest.mark.parametrize(("n", "L", "walls"), [(150, 10.0, False), (300, 30.0, True)])
def test_rollouts_identical_to_all_pairs(n, L, walls):
    """50 periods from spawns (dense, so robots meet and collide), traces on."""
    cfg = ts.SimConfig(n_robots=n, arena_size=L, walls=walls)
    sims = pair(cfg)
    pos, head = seeds.spawn(cfg, np.arange(S) + 7)
    out = run_pair(sims, pos, head, 50, np.random.default_rng(n))
    assert out["all_pairs"][0].collisions.sum() > 20  # collisions really happen
    assert_runs_same(out)


def test_pile_up_and_a_new_state_between_runs():
    """Fresh simulators starting with 150 robots inside 2 cm at the origin: every robot has more
    partners than a collision list holds (it scans all robots), the first pushes move robots
    far beyond the lists' skin (lists are remade), and the scratch memory of a new simulator
    (zeros: lists "made" at the origin, all empty) must not be trusted. Then a second run from
    a dense state elsewhere."""
    n = 150
    cfg = ts.SimConfig(n_robots=n)
    sims = pair(cfg)
    rng = np.random.default_rng(5)
    pos = rng.uniform(-0.01, 0.01, (S, n, 2))
    pos[:, 1] = pos[:, 0]  # and a coincident pair
    head = rng.uniform(-np.pi, np.pi, (S, n))
    out = run_pair(sims, pos, head, 10, rng)
    assert np.all(out["all_pairs"][0].collisions[:, 0] == n * (n - 1) // 2)  # all overlap
    assert_runs_same(out)
    pos2 = rng.uniform(4.0, 6.0, (S, n, 2))
    assert_runs_same(run_pair(sims, pos2, head, 10, rng))


@pytest.mark.parametrize("margin", [0.01, 0.04])
def test_contact_friction_rollouts_identical_to_all_pairs(margin):
    """The paper preset's drive (contact friction 0.8): 400 robots in a 6 m walled arena, 100 of
    them piled up inside 2 cm, for 150 periods (300 substeps), so that robots touch in every
    substep. Its contact test (`neighbours.contact_test`) reads the Verlet lists at the default
    margin, the grid at 0.04 m (2r + SKIN leaves too little room beyond the reach)."""
    n = 400
    cfg = ts.SimConfig(n_robots=n, arena_size=6.0, walls=True, collision_margin=margin,
                       **CALIBRATED)  # fmt: skip
    sims = pair(cfg)
    rng = np.random.default_rng(int(margin * 100))
    pos = rng.uniform(0.2, 5.8, (S, n, 2))
    pos[:, :100] = 3.0 + rng.uniform(-0.01, 0.01, (S, 100, 2))
    head = rng.uniform(-np.pi, np.pi, (S, n))
    out = run_pair(sims, pos, head, 150, rng)
    # pairs closer than 2r + margin at each period's start: the contacts of the test
    assert out["all_pairs"][0].collisions[:, 1:].min() > 50
    assert_runs_same(out)


def test_quadrant_masks_are_quadrant_local():
    """The lane loops' four quadrant masks (neighbours.quadrant_masks) are exactly
    quadrant_local == q: one mask true per point, on the quadrants' edges (both diagonals),
    at +-0 and tiny or large offsets as well as at random points, where float32 rounding of
    the negations would show first."""
    import taichi as ti

    from taichi_swarm.sim.neighbours import quadrant_local, quadrant_masks

    edge = np.array([0.0, -0.0, 1.0, -1.0, 0.5, -0.5, 1e-30, -1e-30, 3e-8, -3e-8, 7e3, -7e3])
    grid = np.array(np.meshgrid(edge, edge)).reshape(2, -1).T
    r = np.random.default_rng(7).normal(size=(20_000, 2))
    diag = np.stack([r[:, 0], r[:, 0]], 1)  # on ly = lx and on ly = -lx
    xy = np.concatenate([grid, r, diag, diag * [1, -1]]).astype(np.float32)
    pts = ti.ndarray(ti.f32, shape=xy.shape)
    pts.from_numpy(xy)
    out = ti.ndarray(ti.i32, shape=(len(xy), 5))

    def classify(pts, out):
        for n in range(pts.shape[0]):
            out[n, 0] = quadrant_local(pts[n, 0], pts[n, 1])
            m = quadrant_masks(pts[n, 0], pts[n, 1])
            for q in ti.static(range(4)):
                out[n, 1 + q] = ti.select(m[q], 1, 0)

    # this module's annotations are strings (`from __future__`), Taichi reads objects
    classify.__annotations__ = {"pts": ti.types.ndarray(), "out": ti.types.ndarray()}
    ti.kernel(classify)(pts, out)
    o = out.to_numpy()
    np.testing.assert_array_equal(o[:, 1:], np.eye(4, dtype=np.int32)[o[:, 0]])
    # the NumPy reading of the four tests (docs/model.md §3), with the edges where they open
    lx, ly = xy[:, 0], xy[:, 1]
    expect = np.where((-lx <= ly) & (ly < lx), 0,
                      np.where((ly >= lx) & (ly > -lx), 1,
                               np.where((ly < 0) & (ly <= lx) & (lx < -ly), 3, 2)))  # fmt: skip
    np.testing.assert_array_equal(o[:, 0], expect)
