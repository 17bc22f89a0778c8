"""Robot failures (config.RobotFailures, noise.failure_periods; docs/model.md "Reality gap"):
who fails and when, nothing changes before a failure, a stopped robot stands but is still hit
and seen, a dark robot is not seen, a blind one sees nothing, the fitness over the working
robots, and both kernels against the NumPy reference."""

from __future__ import annotations

import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm.config import FieldError, RobotFailures
from taichi_swarm.sim import noise
from taichi_swarm.sim import reference as ref
from taichi_swarm.sim import seeds as seedlib
from taichi_swarm.sim.landscapes import field_grid
from taichi_swarm.study.experiment import ExperimentConfig

KERNELS = ["lanes", "general"]


def test_config_round_trip_and_errors():
    cfg = ts.SimConfig(failures={"mode": "dark", "fraction": 0.3, "time": 2})
    assert cfg.failures == RobotFailures(mode="dark", fraction=0.3, time=2.0)
    assert ts.SimConfig.from_dict(cfg.to_dict()) == cfg and hash(cfg) == hash(cfg.replace())
    with pytest.raises(ValueError, match=r"^sim\.failures\.rate: unknown key"):
        ExperimentConfig.from_dict({"name": "x", "sim": {"failures": {"rate": 1}}})
    cases = [
        ({"mode": "broken", "fraction": 0.1}, "failures.mode"),
        ({"fraction": 1.5}, "failures.fraction"),
        ({"hazard": -1.0}, "failures.hazard"),
        ({}, "failures.fraction"),
        ({"hazard": 0.1, "count_failed": 1}, "failures.count_failed"),
    ]
    for bad, field in cases:
        with pytest.raises(FieldError, match=rf"^{field}: expected"):
            ts.SimConfig(failures=bad)


def test_failure_periods_fraction_and_hazard():
    keys = noise.split_seed(np.arange(400, dtype=np.uint64))
    fixed = noise.failure_periods(RobotFailures(fraction=0.3, time=1.0), 0.1, keys, 10)
    assert fixed.dtype == np.int32 and set(np.unique(fixed)) == {10, noise.NEVER}
    assert ((fixed == 10).sum(axis=1) == 3).all()  # exactly round(0.3 N) robots per swarm
    assert 0.25 < (fixed[:, 0] == 10).mean() < 0.35  # and which ones is drawn
    again = noise.failure_periods(RobotFailures(fraction=0.3, time=1.0), 0.1, keys, 10)
    assert np.array_equal(fixed, again)
    hazard = 0.05  # 1/s: mean failure time 20 s = 200 periods
    per = noise.failure_periods(RobotFailures(hazard=hazard), 0.1, keys, 10).astype(float)
    assert per.mean() * 0.1 == pytest.approx(1 / hazard, rel=0.05)
    assert (per == 0).mean() < 0.01 and per.std() * 0.1 == pytest.approx(1 / hazard, rel=0.07)
    both = noise.failure_periods(RobotFailures(fraction=0.3, time=1.0, hazard=hazard), 0.1,
                                 keys, 10)  # fmt: skip
    assert np.array_equal(both, np.minimum(fixed, per.astype(np.int32)))
    assert (noise.failure_periods(None, 0.1, keys, 10) == noise.NEVER).all()


def rollout(cfg, kernel, steps=30, S=3, seed=1, state=None, gw=None):
    rng = np.random.default_rng(seed)
    g, w = gw if gw is not None else (rng.uniform(-2, 2, (S, 18)), rng.uniform(-1, 1, (9, 9)))
    sim = ts.Simulator(cfg, S, kernel=kernel)
    if state is None:
        sim.reset(np.arange(S) + 10)
    else:
        sim.set_state(*state, noise_seeds=np.arange(S) + 10)
    sim.set_controllers(g, w)
    out = sim.run(steps=steps, record=True)
    return out, sim.get_state(), (g, w)


FAIL_AT = 1.0  # s: period 10


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("mode", ["stop", "dark", "blind"])
def test_kernels_and_reference_agree_and_nothing_changes_before_the_failure(mode, kernel):
    cfg = ts.SimConfig(n_robots=14, failures={"mode": mode, "fraction": 0.5, "time": FAIL_AT})
    out, (pos, _), gw = rollout(cfg, kernel)
    base = rollout(ts.SimConfig(n_robots=14), kernel)[0]
    k = round(FAIL_AT / cfg.control_period)
    assert np.array_equal(out.positions[:, : k + 1], base.positions[:, : k + 1])
    assert np.array_equal(out.headings[:, : k + 1], base.headings[:, : k + 1])
    assert np.array_equal(out.mean_field[:, :k], base.mean_field[:, :k])
    assert not np.allclose(out.positions[:, -1], base.positions[:, -1], atol=1e-3)
    p0, h0 = seedlib.spawn(cfg, np.arange(3) + 10)
    r = ref.rollout(cfg, field_grid(cfg), p0, h0, gw[0], np.broadcast_to(gw[1], (3, 9, 9)),
                    steps=30, noise_seeds=np.arange(3) + 10)  # fmt: skip
    np.testing.assert_allclose(pos, r["final_positions"], atol=1e-4)
    np.testing.assert_allclose(out.fitness, r["fitness"], atol=1e-5)
    np.testing.assert_allclose(out.order, r["order"], atol=1e-4)


# Twelve robots parked over 2 m from each other and from the pair (lanes as for N = 14)
PARKED = [(x, y) for y in (0.5, 9.5) for x in (0.5, 2.6, 4.7, 6.8, 8.9)] + [(9.0, 3.0), (9.0, 7.0)]


def pair_case(mode, kernel, apart=1.0, steps=1, failures=True):
    """Robots F (the one that fails at t = 0) at (5, 5) heading pi and O at (5 - apart, 5)
    heading 0, facing each other, and twelve parked far away. The controller drives straight at
    a speed set by the front reading: a0 = sigmoid(2 softplus(4 s_d0)); a1 = 1/2 (no turn).
    Returns F's and O's displacements along x after `steps` periods, and their final x."""
    cfg = ts.SimConfig(n_robots=14, failures={"mode": mode, "fraction": 1 / 14, "time": 0.0})
    f = int(np.argmin(noise.failure_periods(cfg.failures, 0.1, noise.split_seed([10]), 14)[0]))
    o = (f + 1) % 14
    pos = np.zeros((1, 14, 2))
    head = np.zeros((1, 14))
    pos[0, [i for i in range(14) if i not in (f, o)]] = PARKED
    pos[0, f], head[0, f] = (5.0, 5.0), np.pi
    pos[0, o] = (5.0 - apart, 5.0)
    w = np.zeros((9, 9))
    w[0, 0] = 4.0
    g = np.zeros((1, 18))
    g[0, 0] = 2.0
    if not failures:
        cfg = cfg.replace(failures=None)
    out, (end, _), _ = rollout(cfg, kernel, steps=steps, S=1, state=(pos, head), gw=(g, w))
    moved = np.abs(end[0, :, 0] - pos[0, :, 0])
    return moved[[f, o]], end[0, [f, o], 0], out


@pytest.mark.parametrize("kernel", KERNELS)
def test_a_stopped_robot_stands_but_is_seen_and_hit(kernel):
    moved, _, _ = pair_case("stop", kernel)
    working, _, _ = pair_case("stop", kernel, failures=False)
    assert moved[0] == 0.0 and working[0] > 0.005  # F stands
    assert moved[1] == pytest.approx(working[1], rel=1e-6)  # O still sees F ahead
    alone, _, _ = pair_case("stop", kernel, apart=3.0)
    assert alone[1] > moved[1] * 1.1  # (an empty front reading drives faster)
    # O drives into F: F is an obstacle, pushed only by the contact
    _, x, _ = pair_case("stop", kernel, apart=0.3, steps=60)
    assert x[0] - x[1] >= 2 * 0.055 - 1e-3 and x[0] > 5.0


@pytest.mark.parametrize("kernel", KERNELS)
def test_a_dark_robot_is_not_seen_and_a_blind_one_sees_nothing(kernel):
    dark, _, _ = pair_case("dark", kernel)
    alone, _, _ = pair_case("dark", kernel, apart=3.0)
    seen, _, _ = pair_case("dark", kernel, failures=False)
    assert dark[1] == pytest.approx(alone[1], rel=1e-6) and seen[1] < alone[1] / 1.1
    assert dark[0] == pytest.approx(seen[0], rel=1e-6)  # F itself still sees and moves
    blind, _, _ = pair_case("blind", kernel)
    assert blind[0] == pytest.approx(alone[0], rel=1e-6)  # F reads empty quadrants
    assert blind[1] == pytest.approx(seen[1], rel=1e-6)  # and is still seen


@pytest.mark.parametrize("kernel", KERNELS)
def test_fitness_over_the_working_robots(kernel):
    cfg = ts.SimConfig(n_robots=14, failures={"mode": "stop", "hazard": 0.2,
                                              "count_failed": False})  # fmt: skip
    out = rollout(cfg, kernel)[0]
    per = noise.failure_periods(cfg.failures, 0.1, noise.split_seed(np.arange(3) + 10), 14)
    g = ref.sample_field(cfg, field_grid(cfg), out.positions.astype(float))  # (S, T, N)
    work = per[:, None, :] > np.arange(30)[None, :, None]
    want = (g * work).sum(-1) / (np.maximum(work.sum(-1), 1) * 255)
    np.testing.assert_allclose(out.mean_field, want, atol=1e-6)
    assert work[:, -1].sum() < work[:, 0].sum()  # some robots failed on the way
    counted = rollout(cfg.replace(failures=cfg.failures.__class__(
        mode="stop", hazard=0.2)), kernel)[0]  # fmt: skip
    np.testing.assert_allclose(counted.mean_field, g.mean(-1) / 255, atol=1e-6)
