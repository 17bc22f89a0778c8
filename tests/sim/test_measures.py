"""The behaviour measures (`sim.measures`, docs/model.md "Behaviour measures"): both kernels
against the
NumPy reference on short rollouts, hand-made states with known values, the original against
the corrected definitions, measures off leaving the model untouched, any thread count."""

from __future__ import annotations

import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm.config import FieldError
from taichi_swarm.sim import measures as msr
from taichi_swarm.sim import reference as ref
from taichi_swarm.sim import seeds as seedlib
from taichi_swarm.sim.landscapes import field_grid

# a wide spawn with little spacing: close pairs, several groups, robots leaving the 2 m radius
BASE = ts.SimConfig(n_robots=14, spawn_box=6.0, spawn_spacing=0.12, duration=3.0)
S = 4


def problem(seed=1):
    rng = np.random.default_rng(seed)
    return rng.uniform(-2, 2, (S, 18)), rng.uniform(-1, 1, (9, 9))


def run(cfg, kernel, measures=True, traces=True, steps=None):
    """A rollout of S swarms; kernel "grid" is the general kernel with the neighbour grid."""
    if kernel == "grid":
        cfg, kernel = cfg.replace(neighbour_search="grid"), "general"
    g, w = problem()
    sim = ts.Simulator(cfg, S, kernel=kernel)
    sim.reset(np.arange(S) + 10)
    sim.set_controllers(g, w)
    return sim.run(steps=steps, traces=traces, measures=measures), sim


@pytest.fixture(scope="module")
def references():
    out = {}
    g, w = problem()
    for defs in msr.MEASURE_DEFINITIONS:
        cfg = BASE.replace(measure_definitions=defs)
        pos, head = seedlib.spawn(cfg, np.arange(S) + 10)
        out[defs] = ref.rollout(cfg, field_grid(cfg), pos, head, g, np.broadcast_to(w, (S, 9, 9)),
                                measures=True)  # fmt: skip
    return out


@pytest.mark.parametrize("defs", msr.MEASURE_DEFINITIONS)
@pytest.mark.parametrize("kernel", ["lanes", "general", "grid"])
def test_kernels_agree_with_the_reference(kernel, defs, references):
    r = references[defs]
    out, _ = run(BASE.replace(measure_definitions=defs), kernel)
    assert set(out.measures) == set(msr.MEASURES) - {"group_field"}
    for name in msr.SWARM:
        np.testing.assert_allclose(out.measure_traces[name], r["measure_traces"][name], atol=2e-5,
                                   err_msg=name)  # fmt: skip
    for name, value in r["measures"].items():
        assert out.measures[name].shape == value.shape
        np.testing.assert_allclose(out.measures[name], value, atol=2e-5, err_msg=name)
    # the case is not trivial: collisions, several groups, robots with and without neighbours
    tr = r["measure_traces"]
    assert tr["separation"].max() > 0 and tr["n_groups"].max() >= 2 and tr["n_groups"].min() < 3
    assert 0 < tr["alignment"].min() and tr["alignment"].max() < 1


def test_original_and_corrected_differ_in_cohesion_and_separation(references):
    a, b = references["original"]["measures"], references["corrected"]["measures"]
    for name in ("alignment", "n_groups", "movement", "robot_field"):
        np.testing.assert_array_equal(a[name], b[name])
    assert np.all(a["separation"] >= b["separation"])  # equal unless a robot has 2 collisions
    assert np.abs(a["cohesion"] - b["cohesion"]).min() > 1e-3


def state(positions, headings):
    """One swarm set to a hand-made state; zero weights, so the robots drive straight ahead."""
    positions = np.asarray(positions, dtype=np.float64)[None]
    return positions, np.asarray(headings, dtype=np.float64)[None]


def first_period(positions, headings, kernel, steps=1, **cfg):
    """The measure traces and results of a run from the given state, and the reference's."""
    pos, head = state(positions, headings)
    config = ts.SimConfig(n_robots=pos.shape[1], **cfg)
    sim = ts.Simulator(config, 1, kernel=kernel)
    sim.set_state(pos, head)
    sim.set_controllers(np.zeros((1, 18)), np.zeros((9, 9)))
    out = sim.run(steps=steps, traces=True, measures=True)
    r = ref.state_measures(config, pos, head, pos)
    for name in msr.SWARM:
        assert out.measure_traces[name][0, 0] == pytest.approx(r[name][0], abs=1e-6), name
    return {name: float(out.measure_traces[name][0, 0]) for name in msr.SWARM}, out


@pytest.mark.parametrize("kernel", ["lanes", "general"])
def test_hand_made_states(kernel):
    # three robots aligned within 2 m of each other, two more 5 m away, heading the other way
    pos = [[2.0, 2.0], [3.0, 2.0], [2.0, 3.5], [7.0, 2.0], [7.0, 3.0]]
    head = [0.3, 0.3, 0.3, -2.0, -2.0]
    m, _ = first_period(pos, head, kernel)
    assert m["alignment"] == pytest.approx(1.0, abs=1e-6)
    assert m["n_groups"] == 2 and m["separation"] == 0 and m["movement"] == 0
    # corrected cohesion by hand: robot 0 sees 1 and 2 (offsets (1, 0), (0, 1.5)), robot 1
    # sees 0 ((-1, 0)) and 2 ((-1, 1.5): 1.80 m), robot 2 sees 0 and 1; 3 and 4 see each other
    c0 = 1 - np.hypot(0.5, 0.75) / 2
    c1 = 1 - np.hypot(-1.0, 0.75) / 2
    c2 = 1 - np.hypot(0.5, -1.5) / 2
    c34 = 1 - 1.0 / 2
    assert m["cohesion"] == pytest.approx((c0 + c1 + c2 + 2 * c34) / 5, abs=1e-6)
    # a lone robot has no neighbours: alignment, cohesion 0 for it; three robots in a 0.2 m pile
    pos = [[5.0, 5.0], [5.15, 5.0], [5.0, 5.12], [1.0, 1.0]]
    corrected, _ = first_period(pos, [0.0, 1.0, 2.0, 3.0], kernel)
    original, _ = first_period(pos, [0.0, 1.0, 2.0, 3.0], kernel, measure_definitions="original")
    assert corrected["separation"] == pytest.approx(3 / 4)  # robots 0, 1, 2 collide
    assert original["separation"] == pytest.approx(6 / 4)  # 2 collisions each
    assert corrected["n_groups"] == original["n_groups"] == 2
    assert corrected["cohesion"] != pytest.approx(original["cohesion"], abs=1e-3)


@pytest.mark.parametrize("kernel", ["lanes", "general"])
def test_groups_of_a_large_swarm(kernel):
    """64 robots (the lanes kernel's largest, whose graph takes 64-bit words) in 7 chains 3.5 m
    apart, robot i in chain i % 7, so that robots i and i + 32 are in different chains: 7
    groups; then robot 63 (the top of chain 0) moved between chains 5 and 6 joins them: 6."""
    pos = [[3.0 + 3.5 * (i % 7), 3.0 + 1.5 * (i // 7)] for i in range(64)]  # steps of 1.5 m
    m, _ = first_period(pos, [0.0] * 64, kernel, arena_size=30.0,
                        neighbour_search="all_pairs")  # fmt: skip
    assert m["n_groups"] == 7
    pos[63] = [3.0 + 3.5 * 5.5, 3.0]  # 1.75 m from the bottom robots of chains 5 and 6
    m, _ = first_period(pos, [0.0] * 64, kernel, arena_size=30.0,
                        neighbour_search="all_pairs")  # fmt: skip
    assert m["n_groups"] == 6


@pytest.mark.parametrize("kernel", ["lanes", "general"])
def test_movement_of_a_robot_driving_straight(kernel):
    """Zero weights: v_b = 0.1 * 0.5 + 0.025 = 0.075 m/s straight ahead; a second robot 5 m
    away does the same. movement at period k = 0.075 k 0.1 / 10, saturating at 1."""
    pos = [[1.0, 1.0], [1.0, 6.0]]
    steps = 40
    _, out = first_period(pos, [0.0, 0.0], kernel, steps=steps, arena_size=20.0)
    k = np.arange(steps)
    want = 0.075 * k * 0.1 / 10
    np.testing.assert_allclose(out.measure_traces["movement"][0], want, atol=1e-6)
    assert out.measures["movement_final"][0] == pytest.approx(want[-1], abs=1e-6)
    assert out.measures["movement"][0] == pytest.approx(want.mean(), abs=1e-6)
    assert out.measures["n_groups_final"][0] == 2 and out.measures["n_groups"][0] == 2


@pytest.mark.parametrize("kernel", ["lanes", "general"])
def test_measures_off_leave_the_model_bit_for_bit(kernel):
    on, sim_on = run(BASE, kernel, measures=True)
    off, sim_off = run(BASE, kernel, measures=False)
    assert off.measures is None and off.measure_traces is None
    assert np.array_equal(on.fitness, off.fitness)
    for name in ("mean_field", "order", "collisions"):
        assert np.array_equal(getattr(on, name), getattr(off, name))
    for a, b in zip(sim_on.get_state(), sim_off.get_state(), strict=True):
        assert np.array_equal(a, b)
    # without traces: the same time averages and no trace buffers
    quiet, _ = run(BASE, kernel, traces=False)
    assert quiet.measure_traces is None and quiet.mean_field is None
    for name, value in on.measures.items():
        np.testing.assert_array_equal(quiet.measures[name], value)


def test_chunks_and_evaluate():
    g, w = problem()
    cfg = BASE.replace(duration=2.0)
    sim = ts.Simulator(cfg, S)
    sim.reset(np.arange(S) + 10)
    sim.set_controllers(g, w)
    whole = sim.run(traces=True, measures=True)
    sim.reset(np.arange(S) + 10)
    sim.chunk_length = lambda record, every: 7  # several chunks, the last one short
    chunks = list(sim.run_chunks(traces=True, measures=True))
    assert len(chunks) == 3 and all(set(c.measures) == set(whole.measures) for c in chunks)
    T = cfg.n_periods
    for name in msr.SWARM:
        joined = np.concatenate([c.measure_traces[name] for c in chunks], axis=1)
        np.testing.assert_array_equal(joined, whole.measure_traces[name])
        mean = sum(c.measures[name] * c.n for c in chunks) / T
        np.testing.assert_allclose(mean, whole.measures[name], rtol=1e-6)
    assert np.array_equal(chunks[-1].measures["movement_final"], whole.measures["movement_final"])
    seeds = np.arange(S).reshape(2, 2) + 10
    fit, values = ts.evaluate(cfg, g[::2], w, seeds, reduce=None,
                              measures=["alignment", "robot_field"])  # fmt: skip
    assert fit.shape == (2, 2) and values["alignment"].shape == (2, 2)
    assert values["robot_field"].shape == (2, 2, cfg.n_robots)
    assert np.array_equal(ts.evaluate(cfg, g[::2], w, seeds, reduce=None), fit)
    fmin, _ = ts.evaluate(cfg, g[::2], w, seeds, measures=("cohesion",))
    assert np.array_equal(fmin, fit.min(axis=1))
    for bad in (["speed"], "alignment", ["cohesion", "cohesion"], ["group_field"]):
        with pytest.raises(FieldError, match="^measures: "):
            ts.evaluate(cfg, g[::2], w, seeds, measures=bad)
    with pytest.raises(FieldError, match="measure_definitions"):
        ts.SimConfig(measure_definitions="new")


def test_group_field():
    rf = np.array([[0.1, 0.3, 0.5, 0.7, 0.9]])
    np.testing.assert_allclose(msr.group_field(rf, (2, 3)), [[0.2, 0.7]])
    np.testing.assert_allclose(msr.group_field(rf, (0, 5)), [[0.0, 0.5]])  # empty group: 0
    with pytest.raises(ValueError, match="groups"):
        msr.group_field(rf, (2, 2))


def test_grid_narrower_than_the_measures_radius_scans_all_pairs():
    """With sensing and order radii of 1 m the grid's cells are too small for the 2 m measures;
    the general kernel then scans all pairs and still agrees with the lanes kernel."""
    cfg = BASE.replace(sensor_range=1.0, order_radius=1.0)
    lanes, _ = run(cfg, "lanes")
    grid, _ = run(cfg, "grid")
    for name in msr.SWARM:
        np.testing.assert_allclose(grid.measure_traces[name], lanes.measure_traces[name],
                                   atol=2e-5, err_msg=name)  # fmt: skip
