"""Changing fields (docs/model.md "Changing fields"; issue 15 item 4): a second landscape that
replaces the first at switch_time, and a map that moves along a line or a circle. Both kernels
and the NumPy reference; the feature's code paths at neutral settings are the static field bit
for bit; fitness and traces read the field the robots sense."""

from __future__ import annotations

import math

import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm.sim import landscapes
from taichi_swarm.sim import reference as ref
from taichi_swarm.sim import seeds as seedlib
from taichi_swarm.sim.landscapes import field_grid

S, STEPS = 3, 40
BASE = ts.SimConfig(n_robots=10, duration=4.0)


def controllers(seed=1):
    rng = np.random.default_rng(seed)
    return rng.uniform(-2, 2, (S, 18)), rng.uniform(-1, 1, (9, 9))


def run(cfg, kernel, steps=STEPS, record=False, state=None):
    """A rollout of S swarms from the spawns of seeds 10.. (or from `state`), traces on."""
    sim = ts.Simulator(cfg, S, kernel=kernel)
    if state is None:
        sim.reset(np.arange(S) + 10)
    else:
        sim.set_state(*state)
    sim.set_controllers(*controllers())
    out = sim.run(steps=steps, traces=True, record=record)
    return out, sim.get_state()


# --------------------------------------------------------------------------------------------
# Paths of the moving map (host side, no kernels)
# --------------------------------------------------------------------------------------------


def test_field_offset_paths():
    line = BASE.replace(field_motion="line", field_speed=0.2, field_heading=math.pi / 3)
    t = np.array([0.0, 1.0, 7.5])
    want = 0.2 * t[:, None] * [[0.5, math.sqrt(3) / 2]]
    np.testing.assert_allclose(landscapes.field_offset(line, t), want, atol=1e-15)
    circle = BASE.replace(field_motion="circle", field_speed=0.5, field_orbit=2.0,
                          field_heading=0.25)  # fmt: skip
    lap = 2 * math.pi * 2.0 / 0.5  # one turn of the orbit
    ts_ = np.linspace(0.0, lap, 401)
    d = landscapes.field_offset(circle, ts_)
    assert np.abs(d[0]).max() == 0 and np.abs(d[-1]).max() < 1e-12  # back where it started
    # on a circle of radius 2 through the start, at speed 0.5, setting off along the heading
    # and turning left (counter-clockwise)
    centre = 2.0 * np.array([-math.sin(0.25), math.cos(0.25)])
    np.testing.assert_allclose(np.linalg.norm(d - centre, axis=1), 2.0, atol=1e-12)
    speed = np.linalg.norm(np.diff(d, axis=0), axis=1) / np.diff(ts_)
    np.testing.assert_allclose(speed, 0.5, rtol=1e-4)
    first, turn = d[1] / np.linalg.norm(d[1]), d[2] - d[1]
    assert first @ [math.cos(0.25), math.sin(0.25)] > 0.999
    assert d[1, 0] * turn[1] - d[1, 1] * turn[0] > 0  # turning left
    for cfg in (line, circle, BASE):  # the reference's independent formulas
        for tt in (0.0, 3.3, 20.0):
            np.testing.assert_allclose(landscapes.field_offset(cfg, tt), ref.map_offset(cfg, tt),
                                       atol=1e-12)  # fmt: skip
    rows = landscapes.period_offsets(circle, 7, 3)  # periods 7, 8, 9 since the reset
    np.testing.assert_allclose(rows, landscapes.field_offset(circle, [0.7, 0.8, 0.9]), atol=1e-15)


def test_sample_at_reads_the_current_field():
    cfg = BASE.replace(switch_landscape="linear_falling", switch_time=1.0, field_motion="line",
                       field_speed=1.0, field_heading=0.0)  # fmt: skip
    g1, g2 = field_grid(cfg), landscapes.switch_grid(cfg)
    pts = np.array([[5.01, 5.01], [2.01, 7.01], [0.51, 0.51]])
    # period 5 (0.5 s): the first map moved 0.5 m along +x
    np.testing.assert_array_equal(landscapes.sample_at(cfg, pts, 5),
                                  landscapes.sample(cfg, g1, pts - [0.5, 0.0]))  # fmt: skip
    # period 10 = switch_period: the second map, moved 1 m; (0.51, 0.51) reads outside it: 0
    got = landscapes.sample_at(cfg, pts, 10, (g1, g2))
    np.testing.assert_array_equal(got, landscapes.sample(cfg, g2, pts - [1.0, 0.0]))
    assert got[2] == 0.0 and cfg.switch_period == 10
    assert BASE.replace(switch_time=0.95).switch_period == 10  # the first period at or after


# --------------------------------------------------------------------------------------------
# Kernels
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kernel", ["lanes", "general"])
def test_switched_field_equals_the_second_fields_run(kernel):
    """Run A switches circle -> circle_corner at 2 s (period 20). Before it A is the static
    circle run; from it on A is run B: the state of A at 2 s, on circle_corner, bit for bit."""
    k = 20
    a_cfg = BASE.replace(switch_landscape="circle_corner", switch_time=2.0)
    a, a_end = run(a_cfg, kernel, record=True)
    static, _ = run(BASE, kernel, steps=k)
    np.testing.assert_array_equal(a.mean_field[:, :k], static.mean_field)
    np.testing.assert_array_equal(a.order[:, :k], static.order)
    state = (a.positions[:, k].astype(np.float64), a.headings[:, k].astype(np.float64))
    b, b_end = run(BASE.replace(landscape="circle_corner"), kernel, steps=STEPS - k, state=state)
    np.testing.assert_array_equal(a.mean_field[:, k:], b.mean_field)
    np.testing.assert_array_equal(a.order[:, k:], b.order)
    np.testing.assert_array_equal(a.collisions[:, k:], b.collisions)
    np.testing.assert_array_equal(a_end[0], b_end[0])
    np.testing.assert_array_equal(a_end[1], b_end[1])
    # the fitness is the mean of the traces: the first field's part, then the second's
    want = (static.fitness * k + b.fitness * (STEPS - k)) / STEPS
    np.testing.assert_allclose(a.fitness, want, rtol=1e-5)
    assert np.abs(a.mean_field[:, k] - a.mean_field[:, k - 1]).max() > 0.05  # it did switch
    # and the reference does the same switch
    pos, head = seedlib.spawn(a_cfg, np.arange(S) + 10)
    g, w = controllers()
    r = ref.rollout(a_cfg, field_grid(a_cfg), pos, head, g, np.broadcast_to(w, (S, 9, 9)),
                    steps=STEPS)  # fmt: skip
    np.testing.assert_allclose(a.mean_field, r["mean_field"], atol=2e-4)


@pytest.mark.parametrize("kernel", ["lanes", "general"])
def test_moving_field_kernels_match_reference_and_speed_zero_is_static(kernel):
    still, still_end = run(BASE, kernel)
    zero, zero_end = run(BASE.replace(field_motion="circle", field_speed=0.0), kernel)
    for x, y in ((still.mean_field, zero.mean_field), (still.order, zero.order),
                 (still_end[0], zero_end[0]), (still_end[1], zero_end[1])):  # fmt: skip
        np.testing.assert_array_equal(x, y)  # the motion's code path, moved by 0: bit for bit
    for motion in ("circle", "line"):
        cfg = BASE.replace(field_motion=motion, field_speed=0.4, field_heading=2.0,
                           field_orbit=1.5)  # fmt: skip
        out, (pos_end, _) = run(cfg, kernel)
        pos, head = seedlib.spawn(cfg, np.arange(S) + 10)
        g, w = controllers()
        r = ref.rollout(cfg, field_grid(cfg), pos, head, g, np.broadcast_to(w, (S, 9, 9)),
                        steps=STEPS)  # fmt: skip
        np.testing.assert_allclose(out.mean_field, r["mean_field"], atol=2e-4)
        np.testing.assert_allclose(out.fitness, r["fitness"], atol=5e-5)
        np.testing.assert_allclose(pos_end, r["final_positions"], atol=2e-4)
        assert np.abs(out.mean_field - still.mean_field).max() > 0.02  # the field did move


def test_observe_reads_the_field_of_the_current_period():
    """Simulator.observe (the general kernel's observe) at the clock's period: after 12
    periods the field input is the switched, moved map at the robots' positions."""
    cfg = BASE.replace(n_robots=4, switch_landscape="linear_sym", switch_time=1.0,
                       field_motion="line", field_speed=0.3, field_heading=-1.0)  # fmt: skip
    sim = ts.Simulator(cfg, 1)
    pts = np.array([[[3.01, 5.01], [5.51, 2.01], [7.01, 8.01], [0.2, 0.2]]])
    sim.set_state(pts, np.zeros((1, 4)))
    g0 = (sim.observe()[0, :, 8].astype(np.float64) + 1) * 127.5
    np.testing.assert_allclose(g0, landscapes.sample(cfg, field_grid(cfg), pts[0]), atol=2e-4)
    sim.set_controllers(np.zeros((1, 18)), np.zeros((9, 9)))
    sim.run(steps=12)
    pos = sim.get_state()[0].astype(np.float64)
    g = (sim.observe()[0, :, 8].astype(np.float64) + 1) * 127.5
    want = landscapes.sample_at(cfg, pos[0], 12)
    np.testing.assert_allclose(g, want, atol=2e-4)
    assert not np.allclose(want, landscapes.sample(cfg, field_grid(cfg), pos[0]), atol=1)
