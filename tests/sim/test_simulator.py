"""The Simulator of docs/model.md §10: input validation, state round trips, chunked runs and
fresh accumulators."""

from __future__ import annotations

import math

import numpy as np
import pytest

import taichi_swarm as ts

S = 3
N = 5


# --------------------------------------------------------------------------------------------
# Simulator inputs: rejected with the field named, state unchanged
# --------------------------------------------------------------------------------------------


GOOD_G = np.random.default_rng(0).uniform(-2, 2, (S, 18))  # what the fixture sets
GOOD_W = np.zeros((9, 9))
NAN_G = np.where(np.arange(18) == 4, np.nan, 0.0) * np.ones((S, 1))
# The reservoir cases pass the genomes the simulator already holds, so they test the message and
# the reservoir; test_rejected_reservoir_keeps_old_genomes covers new genomes with a bad reservoir.


@pytest.fixture
def sim():
    cfg = ts.SimConfig(n_robots=N, duration=1.0)
    sim = ts.Simulator(cfg, S)
    sim.reset(np.arange(S))
    sim.set_controllers(GOOD_G, np.random.default_rng(1).uniform(-1, 1, (9, 9)))
    return sim


def snapshot(sim):
    pos, head = sim.get_state()
    return pos.copy(), head.copy(), sim.actions().copy()


def assert_unchanged(sim, before):
    for a, b in zip(before, snapshot(sim), strict=True):
        np.testing.assert_array_equal(a, b)


BAD_CALLS = {
    "genomes_short": ("genomes", lambda s: s.set_controllers(np.zeros((S, 17)), GOOD_W)),
    "genomes_batch": ("genomes", lambda s: s.set_controllers(np.zeros((S + 1, 18)), GOOD_W)),
    "genomes_1d": ("genomes", lambda s: s.set_controllers(np.zeros(18), GOOD_W)),
    "genomes_nan": ("genomes", lambda s: s.set_controllers(NAN_G, GOOD_W)),
    "genomes_inf": ("genomes", lambda s: s.set_controllers(np.full((S, 18), np.inf), GOOD_W)),
    "genomes_text": ("genomes", lambda s: s.set_controllers([["x"] * 18] * S, GOOD_W)),
    "reservoir_shape": ("w_hidden", lambda s: s.set_controllers(GOOD_G, np.zeros((9, 8)))),
    "reservoir_batch": ("w_hidden", lambda s: s.set_controllers(GOOD_G, np.zeros((S + 1, 9, 9)))),
    "reservoir_paper_shape": ("w_hidden", lambda s: s.set_controllers(GOOD_G, np.zeros((2, 9, 9)))),
    "reservoir_nan": ("w_hidden", lambda s: s.set_controllers(GOOD_G, np.full((9, 9), np.nan))),
    "reservoir_none": ("w_hidden", lambda s: s.set_controllers(GOOD_G, None)),
    "seeds_length": ("seeds", lambda s: s.reset(np.arange(S + 1))),
    "seeds_2d": ("seeds", lambda s: s.reset(np.arange(S)[:, None])),
    "seeds_negative": ("seeds", lambda s: s.reset(np.array([1, -2, 3]))),
    "seeds_float": ("seeds", lambda s: s.reset(np.array([1.0, 2.0, 3.0]))),
    "seeds_empty": ("seeds", lambda s: s.reset(np.array([], dtype=np.int64))),
    "positions_shape": ("positions", lambda s: s.set_state(np.zeros((S, N, 3)), np.zeros((S, N)))),
    "positions_robots": (
        "positions", lambda s: s.set_state(np.zeros((S, N + 1, 2)), np.zeros((S, N)))
    ),
    "positions_nan": (
        "positions", lambda s: s.set_state(np.full((S, N, 2), np.nan), np.zeros((S, N)))
    ),
    "headings_shape": ("headings", lambda s: s.set_state(np.ones((S, N, 2)), np.zeros((S, N, 1)))),
    "headings_inf": (
        "headings", lambda s: s.set_state(np.ones((S, N, 2)), np.full((S, N), np.inf))
    ),
    "steps_zero": ("steps", lambda s: s.run(steps=0)),
    "steps_negative": ("steps", lambda s: s.run(steps=-5, traces=True)),
    "steps_float": ("steps", lambda s: s.run(steps=2.5)),
    "steps_bool": ("steps", lambda s: s.run(steps=True)),
    "record_every_zero": ("record_every", lambda s: s.run(steps=5, record=True, record_every=0)),
    "chunks_steps_zero": ("steps", lambda s: next(s.run_chunks(steps=0))),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(BAD_CALLS))
def test_bad_input_is_named_and_changes_nothing(sim, case):
    field, call = BAD_CALLS[case]
    before = snapshot(sim)
    with pytest.raises(ValueError, match=field) as exc:
        call(sim)
    assert "expected" in str(exc.value)
    assert_unchanged(sim, before)


def test_rejected_reservoir_keeps_old_genomes(sim):
    before = snapshot(sim)
    new = np.full((S, 18), 3.0)
    with pytest.raises(ValueError, match="w_hidden"):
        sim.set_controllers(new, np.zeros((9, 8)))
    assert_unchanged(sim, before)


def test_paper_controller_reservoir_shapes():
    cfg = ts.SimConfig(n_robots=N, controller="paper")
    sim = ts.Simulator(cfg, S)
    sim.reset(np.arange(S))
    with pytest.raises(ValueError, match=r"w_hidden.*\(2, 9, 9\)"):
        sim.set_controllers(GOOD_G, np.zeros((9, 9)))
    sim.set_controllers(GOOD_G, np.zeros((2, 9, 9)))
    sim.set_controllers(GOOD_G, np.zeros((S, 2, 9, 9)))
    assert sim.actions().shape == (S, N, 2)


def test_simulator_arguments():
    cfg = ts.SimConfig(n_robots=N)
    for bad in (0, -1, 2.0, True):
        with pytest.raises(ValueError, match="n_swarms"):
            ts.Simulator(cfg, bad)
    with pytest.raises(ValueError, match="cfg"):
        ts.Simulator({"arena_size": 10.0}, 2)


# --------------------------------------------------------------------------------------------
# State round trips, chunked runs, fresh accumulators
# --------------------------------------------------------------------------------------------


def test_get_state_round_trip_wraps_headings():
    cfg = ts.SimConfig(n_robots=N)
    sim = ts.Simulator(cfg, 2)
    rng = np.random.default_rng(8)
    pos = rng.uniform(-3.0, 13.0, (2, N, 2))
    head = np.array([[0.5, 4.0, -4.0, 7 * np.pi + 0.2, -np.pi], [100.0, -2.0, 3.0, -7.5, 0.0]])
    sim.set_state(pos, head)
    p, h = sim.get_state()
    assert p.shape == (2, N, 2) and h.shape == (2, N)
    np.testing.assert_array_equal(p, pos.astype(np.float32))
    wrapped = (head + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(h, wrapped, rtol=0, atol=1e-6)
    assert np.all(h >= np.float32(-np.pi)) and np.all(h < np.float32(np.pi))
    np.testing.assert_allclose(np.cos(h), np.cos(head), atol=1e-6)
    np.testing.assert_allclose(np.sin(h), np.sin(head), atol=1e-6)
    # a second round trip gives the same positions and the same angles (an input of -pi is kept
    # as float32(-pi) = -3.1415927 < -pi, which the float64 wrap then sends to +3.1415925)
    sim.set_state(p, h)
    p2, h2 = sim.get_state()
    np.testing.assert_array_equal(p2, p)
    dh = (h2.astype(np.float64) - h + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(dh).max() <= 2.5e-7


def test_heading_just_below_pi_stays_in_range():
    sim = ts.Simulator(ts.SimConfig(n_robots=1), 1)
    sim.set_state(np.array([[[5.0, 5.0]]]), np.array([[np.pi - 1e-9]]))
    _, h = sim.get_state()
    assert h[0, 0] < np.float32(np.pi)


def chunk_sim(steps_cfg=2.0):
    cfg = ts.SimConfig(n_robots=N, duration=steps_cfg)
    sim = ts.Simulator(cfg, 2)
    sim.reset([11, 12])
    rng = np.random.default_rng(4)
    sim.set_controllers(rng.uniform(-2, 2, (2, 18)), rng.uniform(-1, 1, (9, 9)))
    return sim


@pytest.mark.parametrize("record_every", [1, 3])
def test_run_chunks_concatenate_to_run(record_every):
    T = 1100  # more than two chunks of 500 periods (498 with record_every = 3)
    sim = chunk_sim()
    start = sim.get_state()
    out = sim.run(steps=T, record=True, record_every=record_every)
    end = sim.get_state()
    sim.set_state(*start)
    chunks = list(sim.run_chunks(steps=T, record=True, record_every=record_every))
    assert len(chunks) >= 3
    assert [c.t0 for c in chunks] == list(np.cumsum([0] + [c.n for c in chunks[:-1]]))
    assert sum(c.n for c in chunks) == T
    for name in ("mean_field", "order", "collisions", "positions", "headings"):
        cat = np.concatenate([getattr(c, name) for c in chunks], axis=1)
        np.testing.assert_array_equal(cat, getattr(out, name), err_msg=name)
    assert out.positions.shape[1] == math.ceil(T / record_every)
    total = sum(c.fitness_sum for c in chunks)
    np.testing.assert_allclose(total / T, out.fitness, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.fitness, out.mean_field.mean(axis=1), rtol=0, atol=1e-6)
    for a, b in zip(end, sim.get_state(), strict=True):
        np.testing.assert_array_equal(a, b)


def test_run_twice_from_same_state_identical_and_fresh_accumulators():
    sim = chunk_sim()
    start = sim.get_state()
    a = sim.run(steps=50)
    sim.set_state(*start)
    b = sim.run(steps=50, traces=True)
    np.testing.assert_array_equal(a.fitness, b.fitness)
    c = sim.run(steps=50, traces=True)  # continues from the end of b, fresh sums
    np.testing.assert_allclose(c.fitness, c.mean_field.mean(axis=1), rtol=0, atol=1e-6)
    # an accumulator carried over from b would give the mean over all 100 periods instead
    carried = (b.mean_field.sum(axis=1) + c.mean_field.sum(axis=1)) / 100
    assert np.abs(c.fitness - carried).max() > 1e-4


def test_run_defaults_to_duration_and_optional_outputs():
    sim = chunk_sim(steps_cfg=2.0)  # T = 20
    out = sim.run()
    assert out.fitness.shape == (2,) and out.mean_field is None and out.positions is None
    out = sim.run(traces=True)
    assert out.mean_field.shape == out.order.shape == out.collisions.shape == (2, 20)
    assert out.positions is None
    out = sim.run(record=True, record_every=6)
    assert out.positions.shape == (2, 4, N, 2) and out.headings.shape == (2, 4, N)
    assert out.collisions.dtype.kind == "i"
