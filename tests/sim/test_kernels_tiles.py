"""Tiles of SIMD lanes for large swarms (`kernels_tiles`) against the general kernel's grid.

Both run the same model over the same neighbour grid in float32; the tiles compute sin/cos
with the `fastmath` polynomials, so short rollouts agree to the tolerances of
test_kernels_lanes, the first period's inputs (which read no sin/cos of the motion) agree bit
for bit, nearest-neighbour ties go to the lower index whatever order the cells are visited in,
and the tile width changes no bit.
"""

from __future__ import annotations

import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm.bench.speed import _workload
from taichi_swarm.sim import kernels_tiles

PERIODS = 50
POS_ATOL = 1e-4  # m, as test_kernels_lanes
HEAD_ATOL = 1e-3  # rad
LARGE = {"n_robots": 60, "neighbour_search": "grid"}  # the golden cases' large swarm

# the golden families (tests/golden/cases.py) at N = 60, and two more controllers
FAMILIES = {
    "base": {},
    "paper_controller": {"controller": "paper"},
    "paper_model": {"wheel_efficiency": 0.6, "body_wheel_base": 0.095, "contact_friction": 0.8,
                    "walls": True, "arena_size": 8.0},
    "noise": {"noise": {}, "heading_noise": 0.05},
    "dark": {"failures": {"mode": "dark", "fraction": 0.3, "time": 1.0, "hazard": 0.05}},
    "blind": {"failures": {"mode": "blind", "fraction": 0.3, "time": 1.0}},
    "stop": {"failures": {"mode": "stop", "fraction": 0.3, "time": 1.0}, "heading_noise": 0.05},
    "groups": {"groups": [30, 30]},
    "adaptive": {"groups": [30, 30], "group_policy": "adaptive", "adaptive_table": "robots"},
    "fields": {"landscape": "bimodal_equal", "switch_landscape": "linear", "switch_time": 2.0,
               "field_motion": "circle", "field_speed": 0.05},
    "perceived": {"order_neighbours": "perceived", "order_radius": 1.0},
    "hebbian": {"controller": "hebbian"},
    "mlp": {"controller": "mlp", "controller_options": {"hidden": [6], "activation": "relu"}},
    "task": {"task": {"field": 1.0, "dispersion": -0.05}},
}  # fmt: skip


def _pair(cfg: ts.SimConfig, S: int = 4, steps: int = PERIODS, measures: bool = False):
    """The same swarms on the tiles and the general kernel: (output, pos, head) of each."""
    genomes, w, pos, head = _workload(cfg, S, seed=3)
    outs = []
    for kernel in ("tiles", "general"):
        sim = ts.Simulator(cfg, S, kernel=kernel)
        assert sim.kernel == kernel
        sim.set_state(pos, head, noise_seeds=np.arange(S) + 10)
        sim.set_controllers(genomes, w)
        outs.append((sim.run(steps=steps, traces=True, measures=measures), *sim.get_state()))
    return outs


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_short_rollouts_agree_with_the_general_kernel(family):
    cfg = ts.SimConfig.from_dict({**LARGE, **FAMILIES[family]}, where="test")
    (a, pa, ha), (b, pb, hb) = _pair(cfg, measures=family == "base")
    np.testing.assert_allclose(pa, pb, rtol=0, atol=POS_ATOL)
    np.testing.assert_allclose(ha, hb, rtol=0, atol=HEAD_ATOL)
    np.testing.assert_allclose(a.fitness, b.fitness, rtol=0, atol=1e-5)
    np.testing.assert_allclose(a.mean_field, b.mean_field, rtol=0, atol=1e-6)
    np.testing.assert_allclose(a.order, b.order, rtol=0, atol=5e-5)
    np.testing.assert_array_equal(a.collisions, b.collisions)
    for name, value in (a.measures or {}).items():
        np.testing.assert_allclose(value, b.measures[name], rtol=0, atol=1e-5, err_msg=name)


@pytest.mark.parametrize("n_robots", [60, 400])
def test_first_inputs_are_the_general_kernels_bit_for_bit(n_robots):
    """The inputs of the spawn state read distances (a sqrt of the same d^2), heading
    differences and the field: no polynomial sin/cos, so the two kernels give the same bits."""
    cfg = ts.SimConfig(
        n_robots=n_robots, arena_size=10.0 * np.sqrt(n_robots / 14), neighbour_search="grid"
    )
    assert cfg.uses_grid
    genomes, w, pos, head = _workload(cfg, 3, seed=5)
    obs = []
    for kernel in ("tiles", "general"):
        sim = ts.Simulator(cfg, 3, kernel=kernel)
        sim.set_state(pos, head)
        sim.set_controllers(genomes, w)
        obs.append(sim.observe())
    np.testing.assert_array_equal(obs[0], obs[1])
    assert (obs[0][..., :4] < 1.0).mean() > 0.5  # most quadrants see someone


def test_nearest_ties_go_to_the_lower_index():
    """Robot 0 at (5, 6) facing +x has robots 1 at (6, 6.5) and 2 at (6, 5.5) at the same
    distance in its front quadrant. The tile visits cell row y in [4, 6) (robot 2) before
    row [6, 8) (robot 1); the tie still goes to robot 1, as in the general kernel."""
    cfg = ts.SimConfig(n_robots=3, neighbour_search="grid", arena_size=12.0)
    pos = np.array([[[5.0, 6.0], [6.0, 6.5], [6.0, 5.5]]])
    head = np.array([[0.0, 1.0, -1.0]])
    obs = []
    for kernel in ("tiles", "general"):
        sim = ts.Simulator(cfg, 1, kernel=kernel)
        sim.set_state(pos, head)
        sim.set_controllers(np.zeros((1, 18)), np.zeros((9, 9)))
        obs.append(sim.observe())
    np.testing.assert_array_equal(obs[0], obs[1])
    assert obs[0][0, 0, 4] == pytest.approx(1.0 / np.pi)  # robot 1's heading, not robot 2's


@pytest.mark.parametrize("tile", [4, 16])
def test_results_do_not_depend_on_the_tile_width(tile, monkeypatch):
    """A robot's lane computes the same whichever tile holds it: tiles of 4 or 16 lanes give
    every output of 8's bit for bit, with every mechanism that runs in the tiles on."""
    from golden.cases import digest, rollout

    mixed = {**LARGE, "noise": {}, "heading_noise": 0.05, "groups": [20, 40],
             "failures": {"mode": "stop", "fraction": 0.4, "time": 1.0}}  # fmt: skip
    eight = rollout(mixed, "tiles", measures=True)
    monkeypatch.setattr(kernels_tiles, "TILE", tile)
    other = rollout(mixed, "tiles", measures=True)
    assert digest(eight) == digest(other), [
        k for k in eight if not np.array_equal(eight[k], other[k])
    ]


def test_choice_of_kernel_and_bad_requests():
    assert ts.Simulator(ts.SimConfig(n_robots=65), 2).kernel == "tiles"  # the grid from 65
    grid = ts.Simulator(ts.SimConfig(n_robots=14, neighbour_search="grid"), 2)
    assert grid.kernel == "tiles" and grid.tile == kernels_tiles.TILE
    general = ts.Simulator(ts.SimConfig(n_robots=60), 2, kernel="general")
    assert general.kernel == "general" and general.tile == 0
    with pytest.raises(ValueError, match=r"^kernel: 'tiles' needs the neighbour grid"):
        ts.Simulator(ts.SimConfig(n_robots=14), 2, kernel="tiles")
