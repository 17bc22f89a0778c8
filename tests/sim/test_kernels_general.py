"""The Taichi kernels against the independent NumPy float64 reference (taichi_swarm.reference).

The kernels compute in float32, the reference in float64 from the same float32 state, so every
comparison carries a tolerance, stated next to it with the reason. Rough scale: a float32 ulp is
4.8e-7 at 5 m and 2.4e-7 at 3 rad; a model difference (a wrong sign, a missed neighbour, a
swapped quadrant, one substep too many) shows up at 1e-3 or more, far above all of them.

The model has discontinuities (the 0.04 m field cells, the 2 m sensor edge, quadrant edges), so a
free-running 50-period comparison is only meaningful from states where the ~1e-5 m float32 drift
does not carry a robot across one of them: the seeds below were checked to be such states. Should
a legitimate change of rounding make one of them cross an edge, the lock-step test (the reference
re-started from the kernel's own state every period) still pins the dynamics down to ~1e-6.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm.sim import reference as ref
from taichi_swarm.sim import seeds as seedlib
from taichi_swarm.sim.landscapes import field_grid

S = 8  # swarms per batch
N = 14  # robots per swarm
PERIODS = 50


def f32(a) -> np.ndarray:
    """The float32 value the simulator stores, back in float64 for the reference."""
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def random_controllers(cfg: ts.SimConfig, rng: np.random.Generator, n: int = S):
    """Genomes U(-2, 2) and per-swarm reservoirs U(-s, s), rounded to float32 as the kernels see
    them, so that only the arithmetic differs between kernel and reference."""
    s = cfg.reservoir_range
    genomes = f32(rng.uniform(-2.0, 2.0, (n, 18)))
    w = f32(rng.uniform(-s, s, (n, *cfg.reservoir_shape)))
    return genomes, w


def angle_diff(a, b) -> np.ndarray:
    """|a - b| on the circle (headings near +-pi may wrap to opposite ends)."""
    return np.abs(ref.wrap(np.asarray(a, np.float64) - np.asarray(b, np.float64)))


# --------------------------------------------------------------------------------------------
# Spawns
# --------------------------------------------------------------------------------------------


SPAWN_CASES = [
    {},
    {"arena_size": 30.0},
    {"arena_size": 45.0, "n_robots": 50},
    {"arena_size": 10.0, "n_robots": 50, "walls": True},
    {"n_robots": 5, "walls": True},
]
SPAWN_SEEDS = np.array([0, 1, 7, 12345, 2**40 + 3, 2**63 + 11], dtype=np.uint64)


@pytest.mark.parametrize("kw", SPAWN_CASES)
def test_spawn_positions_identical_to_reference(kw):
    """seeds.spawn (used by Simulator.reset) and reference.spawn draw the same float64 spawn
    (docs/model.md §6 fixes the draw order, so any implementation must agree): positions bit for
    bit, headings the same angles (within one float64 ulp; bit-identity is the next test)."""
    cfg = ts.SimConfig(**kw)
    pos, head = seedlib.spawn(cfg, SPAWN_SEEDS)
    rpos, rhead = ref.spawn(cfg, SPAWN_SEEDS)
    np.testing.assert_array_equal(pos, rpos)
    assert np.all((head >= -np.pi) & (head < np.pi))
    np.testing.assert_allclose(head, rhead, rtol=0, atol=np.spacing(np.pi))


@pytest.mark.parametrize("kw", SPAWN_CASES)
def test_spawn_headings_bit_identical_to_reference(kw):
    cfg = ts.SimConfig(**kw)
    _, head = seedlib.spawn(cfg, SPAWN_SEEDS)
    _, rhead = ref.spawn(cfg, SPAWN_SEEDS)
    np.testing.assert_array_equal(head, rhead)


def test_simulator_stores_spawn_as_float32():
    """After reset the simulator's state is the float64 spawn rounded to float32: positions within
    half a float32 ulp of the spawn; headings within one ulp (set_state re-wraps them in float64
    first, which may move the value by a float64 ulp before rounding)."""
    cfg = ts.SimConfig(arena_size=30.0)
    sd = np.arange(100, 100 + S)
    sim = ts.Simulator(cfg, S)
    sim.reset(sd)
    pos, head = sim.get_state()
    assert pos.dtype == np.float32 and head.dtype == np.float32
    rpos, rhead = ref.spawn(cfg, sd)
    np.testing.assert_array_equal(pos, rpos.astype(np.float32))
    half_ulp = np.spacing(np.abs(rpos).astype(np.float32)) / 2
    assert np.all(np.abs(pos.astype(np.float64) - rpos) <= half_ulp)
    ulp = np.spacing(np.abs(rhead).astype(np.float32))
    assert np.all(angle_diff(head, rhead) <= ulp)


# --------------------------------------------------------------------------------------------
# Observations and actions on random states
# --------------------------------------------------------------------------------------------

# Inputs are d - 1 (d <= 2 m, float32 sqrt of a float32 squared distance), h / pi (float32 wrap of
# a difference of float32 headings) and g / 127.5 - 1 (one float32 division): each is a few
# float32 ulps of a number of order 1, observed <= 1.4e-7; 1e-6 leaves a 7x margin.
OBS_ATOL = 1e-6
# Actions go through 9x9 matrix products, softplus and sigmoid in float32: observed <= 2e-7 for
# "original"; the "paper" controller's two U(-2, 2) layers and tanh amplify input rounding up to
# ~1.4e-6, so it gets 5e-6.
ACT_ATOL = {"original": 1e-6, "paper": 5e-6}

LAYOUTS = {
    # spread over and beyond the 10 m arena: robots outside read g = 0, few neighbours in range
    "spread": (N, -1.0, 11.0),
    # 30 robots in a 3 m square: every quadrant of nearly every robot holds a neighbour
    "dense": (30, 4.0, 7.0),
    # 14 robots in 0.6 m: heavily overlapping, all within range of each other
    "packed": (N, 5.0, 5.6),
}


def random_state(rng, n, lo, hi):
    pos = rng.uniform(lo, hi, (S, n, 2)).astype(np.float32)
    head = rng.uniform(-np.pi, np.pi, (S, n)).astype(np.float32)
    return pos, head


@pytest.mark.parametrize("controller", ["original", "paper"])
@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_observe_and_actions_match_reference(layout, controller):
    n, lo, hi = LAYOUTS[layout]
    cfg = ts.SimConfig(n_robots=n, controller=controller)
    rng = np.random.default_rng(len(layout) * 31 + len(controller))
    pos, head = random_state(rng, n, lo, hi)
    genomes, w = random_controllers(cfg, rng)
    sim = ts.Simulator(cfg, S)
    sim.set_state(pos, head)
    sim.set_controllers(genomes, w)
    obs = sim.observe()
    act = sim.actions()
    assert obs.shape == (S, n, 9) and act.shape == (S, n, 2)

    robs, neighbours, g = ref.observe(cfg, field_grid(cfg), f32(pos), f32(head))
    ract = ref.controller(cfg, robs, genomes, w)
    np.testing.assert_allclose(obs, robs, rtol=0, atol=OBS_ATOL)
    np.testing.assert_allclose(act, ract, rtol=0, atol=ACT_ATOL[controller])

    # The layouts exercise what they claim to.
    seen = (neighbours >= 0).sum(axis=-1)
    if layout == "spread":
        outside = np.any((pos < 0) | (pos >= cfg.arena_size), axis=-1)
        assert outside.sum() >= 10
        np.testing.assert_array_equal(obs[outside][:, 8], -1.0)  # g = 0 outside the arena
        assert np.any(seen == 0) and np.any(seen > 0)
    else:
        assert seen.mean() > 2.9
    assert np.ptp(act) > 0.1  # the controllers are not saturated


# --------------------------------------------------------------------------------------------
# One substep with collisions
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("controller", ["original", "paper"])
def test_one_substep_with_collisions(controller):
    """control_period = dt: one period is sense, act, one midpoint substep and 4 Jacobi passes."""
    cfg = ts.SimConfig(controller=controller, control_period=0.05, duration=0.05)
    assert cfg.substeps == 1 and cfg.n_periods == 1
    rng = np.random.default_rng(3 if controller == "original" else 4)
    pos, head = random_state(rng, N, 5.0, 5.6)  # heavy overlaps
    genomes, w = random_controllers(cfg, rng)
    sim = ts.Simulator(cfg, S)
    sim.set_state(pos, head)
    sim.set_controllers(genomes, w)
    out = sim.run(steps=1, traces=True)
    fpos, fhead = sim.get_state()

    r = ref.rollout(cfg, field_grid(cfg), f32(pos), f32(head), genomes, w, steps=1)
    assert np.all(r["collisions"][:, 0] >= 5)  # collisions really happen
    # Collisions: exact integers (the pairs are nowhere near the 0.12 m edge at this precision).
    np.testing.assert_array_equal(out.collisions, r["collisions"])
    # Positions near 5 m after 4 passes of float32 pushes: observed <= 1.3e-6 (3 ulps); 5e-6.
    np.testing.assert_allclose(fpos, r["final_positions"], rtol=0, atol=5e-6)
    # Headings: one float32 add and wrap, observed <= 2.3e-7; 1e-6.
    assert angle_diff(fhead, r["final_headings"]).max() <= 1e-6
    # The robots really moved and were pushed apart: the reference without collision passes
    # ends elsewhere by far more than the tolerance.
    free = ref.rollout(
        cfg.replace(collision_iterations=0), field_grid(cfg), f32(pos), f32(head), genomes, w,
        steps=1,
    )  # fmt: skip
    assert np.abs(free["final_positions"] - r["final_positions"]).max() > 1e-2
    np.testing.assert_allclose(out.mean_field, r["mean_field"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(out.order, r["order"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(out.fitness, r["fitness"], rtol=0, atol=1e-6)


# --------------------------------------------------------------------------------------------
# 50-period rollouts
# --------------------------------------------------------------------------------------------

# (config changes, record_every). walls: a 4 m arena, where the 3 m spawn box and 5 s of driving
# reach the walls for sure.
ROLLOUTS = {
    "original": ({}, 1),
    "paper": ({"controller": "paper"}, 1),
    "walls": ({"walls": True, "arena_size": 4.0}, 1),
    "linear": ({"landscape": "linear"}, 1),
    "bimodal": ({"landscape": "bimodal"}, 1),
    "record_every_3": ({}, 3),
}
SEED0 = 0  # swarm seeds SEED0 .. SEED0 + 7, controllers from default_rng(SEED0); see docstring

# Free-running tolerances over 50 periods (100 substeps):
# positions: float32 rounding of ~5 m coordinates (ulp 4.8e-7) accumulates over 100 substeps and
#   is amplified by collisions and by the controller feedback; observed <= 3.6e-5 m over 100
#   seed sets of these cases that cross no discontinuity. 1e-4 m keeps a 3x margin and is still
#   30x below the 3.75 mm a robot moves in one substep.
POS_ATOL = 1e-4
# headings: observed <= 2e-5 rad for "original" and <= 2e-4 rad for "paper", whose larger gains
#   pass input rounding on to the turn rate; 1e-3 rad (0.06 degrees).
HEAD_ATOL = 1e-3
# f_k: a float32 sum of 14 float32 field values / (14 * 255); observed <= 2e-7; 1e-6. (A robot
#   reading the neighbouring cell would change it by 5.7e-4.)
FIELD_ATOL = 1e-6
# Phi_k: sums of float32 cos/sin of the (slightly drifted) headings; observed <= 7e-6; 5e-5.
ORDER_ATOL = 5e-5
# F: the mean of the f_k, float32 sums per chunk; observed <= 4e-7; 1e-6.
FITNESS_ATOL = 1e-6


def _rollout_pair(name):
    kw, every = ROLLOUTS[name]
    cfg = ts.SimConfig(duration=PERIODS * 0.1, **kw)
    rng = np.random.default_rng(SEED0)
    genomes, w = random_controllers(cfg, rng)
    sim = ts.Simulator(cfg, S)
    sim.reset(np.arange(SEED0, SEED0 + S))
    pos0, head0 = sim.get_state()
    sim.set_controllers(genomes, w)
    out = sim.run(record=True, record_every=every)
    fpos, fhead = sim.get_state()
    r = ref.rollout(
        cfg, field_grid(cfg), f32(pos0), f32(head0), genomes, w, record=True,
        record_every=every,
    )  # fmt: skip
    return cfg, genomes, w, out, (pos0, head0), (fpos, fhead), r


@pytest.mark.parametrize("name", sorted(ROLLOUTS))
def test_rollout_matches_reference(name):
    cfg, _, _, out, (pos0, head0), (fpos, fhead), r = _rollout_pair(name)
    every = ROLLOUTS[name][1]
    T = PERIODS
    Tr = math.ceil(T / every)
    assert out.positions.shape == (S, Tr, N, 2) and out.headings.shape == (S, Tr, N)
    assert out.mean_field.shape == out.order.shape == out.collisions.shape == (S, T)
    assert out.fitness.shape == (S,)

    np.testing.assert_allclose(out.positions, r["positions"], rtol=0, atol=POS_ATOL)
    assert angle_diff(out.headings, r["headings"]).max() <= HEAD_ATOL
    np.testing.assert_allclose(fpos, r["final_positions"], rtol=0, atol=POS_ATOL)
    assert angle_diff(fhead, r["final_headings"]).max() <= HEAD_ATOL
    np.testing.assert_allclose(out.mean_field, r["mean_field"], rtol=0, atol=FIELD_ATOL)
    np.testing.assert_allclose(out.order, r["order"], rtol=0, atol=ORDER_ATOL)
    np.testing.assert_array_equal(out.collisions, r["collisions"])  # exact integers
    np.testing.assert_allclose(out.fitness, r["fitness"], rtol=0, atol=FITNESS_ATOL)

    # The cases exercise what they claim to: robots moved, collided, and (walls) hit the walls.
    moved = np.linalg.norm(r["final_positions"] - r["positions"][:, 0], axis=-1)
    assert np.median(moved) > 0.2
    assert r["collisions"].sum() > 0
    if cfg.walls:
        rp = r["positions"]
        lo, hi = cfg.robot_radius, cfg.arena_size - cfg.robot_radius
        assert np.sum(np.isclose(rp, lo, atol=1e-9) | np.isclose(rp, hi, atol=1e-9)) > 20
    # Row 0 is s_0 itself, bit for bit.
    np.testing.assert_array_equal(out.positions[:, 0], pos0)
    np.testing.assert_array_equal(out.headings[:, 0], head0)


@pytest.mark.parametrize("name", ["original", "paper", "walls", "bimodal"])
def test_rollout_lock_step(name):
    """Every period of the kernel's own trajectory against one reference period from the same
    state: robust to the chaos of free running, so the tolerances are those of one period."""
    cfg, genomes, w, out, _, (fpos, fhead), _ = _rollout_pair(name)
    grid = field_grid(cfg)
    states = [(f32(out.positions[:, k]), f32(out.headings[:, k])) for k in range(PERIODS)]
    states.append((f32(fpos), f32(fhead)))
    worst = 0.0
    for k in range(PERIODS):
        pos_k, head_k = states[k]
        step = ref.rollout(cfg, grid, pos_k, head_k, genomes, w, steps=1)
        # Record terms of s_k: same tolerances as for the random states above.
        np.testing.assert_allclose(out.mean_field[:, k], step["mean_field"][:, 0], atol=1e-6)
        np.testing.assert_allclose(out.order[:, k], step["order"][:, 0], atol=2e-6)
        np.testing.assert_array_equal(out.collisions[:, k], step["collisions"][:, 0])
        # One period (2 substeps with collisions): a few ulps of 5 m; 5e-6 m, 5e-6 rad.
        nxt_pos, nxt_head = states[k + 1]
        err = np.abs(nxt_pos - step["final_positions"]).max()
        worst = max(worst, err)
        assert err <= 5e-6, f"period {k}: position error {err}"
        assert angle_diff(nxt_head, step["final_headings"]).max() <= 5e-6, f"period {k}"
    assert worst > 0.0  # float32 vs float64: the comparison is not vacuous


# --------------------------------------------------------------------------------------------
# Full length: the distribution of fitness
# --------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_full_length_fitness_distribution(best_controllers):
    """600 s of the study's 10 m best controller on 30 spawns, kernels vs reference.

    Over 6000 periods the model is chaotic: float32 and float64 trajectories of one spawn part
    ways, so individual swarms are not comparable, but both are samples of the same fitness
    distribution. The means must agree within two standard errors of their difference.
    """
    genome, w_hidden, _ = best_controllers[10.0]
    cfg = ts.SimConfig(arena_size=10.0)
    n = 30
    sd = seedlib.spawn_seeds(2022, seedlib.PURPOSES["retest"], [0], 0, n, 1)[0]  # (30, 1)
    genomes = np.tile(genome, (n, 1))
    k_fit = ts.evaluate(cfg, genomes, w_hidden, sd)
    r_fit = ref.evaluate(cfg, f32(genomes), f32(w_hidden), sd)
    assert k_fit.shape == r_fit.shape == (n,)
    se = math.sqrt(k_fit.var(ddof=1) / n + r_fit.var(ddof=1) / n)
    diff = abs(k_fit.mean() - r_fit.mean())
    assert diff <= 2 * se, (k_fit.mean(), r_fit.mean(), se)
    assert 0.3 < k_fit.mean() < 0.7  # the controller climbs the gradient in both
    assert se > 0
