"""The drive mechanisms (SimConfig.wheel_efficiency, body_wheel_base, heading_noise; docs/model.md
"Mechanisms") and the order over every robot within order_radius (docs/model.md §3): off is the
kinematic model bit for bit, on agrees across kernels and with the NumPy reference, the noise is
reproducible, chunk- and thread-independent, and has the configured statistics."""

from __future__ import annotations

import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm.sim import reference as ref
from taichi_swarm.sim import seeds as seedlib
from taichi_swarm.sim.landscapes import field_grid

MECH = {"wheel_efficiency": 0.6, "body_wheel_base": 0.095, "heading_noise": 0.4}


def rollout(cfg, kernel="auto", steps=40, S=4, seed=1, traces=True):
    rng = np.random.default_rng(seed)
    g, w = rng.uniform(-2, 2, (S, 18)), rng.uniform(-1, 1, (9, 9))
    sim = ts.Simulator(cfg, S, kernel=kernel)
    sim.reset(np.arange(S) + 10)
    sim.set_controllers(g, w)
    out = sim.run(steps=steps, traces=traces)
    return out, sim.get_state(), (g, w)


def test_mechanisms_off_are_the_kinematic_model_bit_for_bit():
    base = ts.SimConfig(n_robots=10)
    same = base.replace(wheel_efficiency=1.0, body_wheel_base=base.wheel_base, heading_noise=0.0)
    for kernel in ("lanes", "general"):
        (a, sa, _), (b, sb, _) = rollout(base, kernel), rollout(same, kernel)
        assert np.array_equal(sa[0], sb[0]) and np.array_equal(a.order, b.order)


@pytest.mark.parametrize("extra", [MECH, {"heading_noise": 0.8}, {"wheel_efficiency": 0.3}])
def test_kernels_and_reference_agree_with_mechanisms_on(extra):
    cfg = ts.SimConfig(n_robots=14, **extra)
    (lanes, (pl, hl), (g, w)) = rollout(cfg, "lanes")
    (general, (pg, hg), _) = rollout(cfg, "general")
    pos, head = seedlib.spawn(cfg, np.arange(4) + 10)
    r = ref.rollout(cfg, field_grid(cfg), pos, head, g, np.broadcast_to(w, (4, 9, 9)), steps=40,
                    noise_seeds=np.arange(4) + 10)  # fmt: skip
    np.testing.assert_allclose(pl, pg, atol=1e-5)
    np.testing.assert_allclose(pg, r["final_positions"], atol=1e-4)
    np.testing.assert_allclose(general.order, r["order"], atol=1e-4)
    np.testing.assert_allclose(general.fitness, r["fitness"], atol=1e-5)
    assert not np.allclose(pg, rollout(ts.SimConfig(n_robots=14), "general")[1][0], atol=1e-3)


def test_heading_noise_is_reproducible_and_chunk_independent():
    cfg = ts.SimConfig(n_robots=14, **MECH)
    a = rollout(cfg, steps=30)[1]
    b = rollout(cfg, steps=30)[1]
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    rng = np.random.default_rng(1)
    sim = ts.Simulator(cfg, 4)
    sim.reset(np.arange(4) + 10)
    sim.set_controllers(rng.uniform(-2, 2, (4, 18)), rng.uniform(-1, 1, (9, 9)))
    sim.run(steps=10)
    sim.run(steps=20)  # the stream goes on: 10 + 20 periods are the 30
    assert np.array_equal(sim.get_state()[0], a[0])
    sim.set_state(*sim.get_state(), noise_seeds=np.arange(4) + 99)  # a new key restarts it
    with pytest.raises(ValueError, match="noise_seeds"):
        sim.set_state(*sim.get_state(), noise_seeds=np.arange(3))


def test_heading_noise_statistics():
    """Zero output weights: a = (0.5, 0.5), omega = 0, so a heading moves by the noise alone;
    after T periods its change has sd heading_noise sqrt(T control_period)."""
    sigma, T, S = 0.3, 50, 40
    cfg = ts.SimConfig(n_robots=14, heading_noise=sigma, arena_size=30.0)
    sim = ts.Simulator(cfg, S)
    sim.reset(np.arange(S))
    h0 = sim.get_state()[1].astype(np.float64)
    sim.set_controllers(np.zeros((S, 18)), np.zeros((9, 9)))
    sim.run(steps=T)
    dh = np.angle(np.exp(1j * (sim.get_state()[1] - h0)))
    want = sigma * np.sqrt(T * cfg.control_period)
    assert abs(dh.std() / want - 1) < 0.08 and abs(dh.mean()) < 0.1 * want


def test_wheel_efficiency_scales_the_distance():
    """One robot, zero weights: v_b = efficiency (0.1 a0 + 0.025), a0 = 0.5, straight ahead."""
    dist = {}
    for eff in (1.0, 0.5):
        cfg = ts.SimConfig(n_robots=1, wheel_efficiency=eff, duration=10.0)
        sim = ts.Simulator(cfg, 1)
        sim.set_state(np.array([[[5.0, 5.0]]]), np.zeros((1, 1)))
        sim.set_controllers(np.zeros((1, 18)), np.zeros((9, 9)))
        sim.run()
        dist[eff] = float(sim.get_state()[0][0, 0, 0] - 5.0)
    assert dist[1.0] == pytest.approx(0.075 * 10.0, rel=1e-4)
    assert dist[0.5] == pytest.approx(0.5 * dist[1.0], rel=1e-4)


def test_body_wheel_base_slows_the_turn():
    a = np.array([[[0.5, 0.9]]])  # a turn command without clipping
    v, w = ref.body_velocity(ts.SimConfig(), a)
    v2, w2 = ref.body_velocity(ts.SimConfig(body_wheel_base=0.095), a)
    assert v2 == pytest.approx(v) and w2 == pytest.approx(w * 0.085 / 0.095)


def order_case():
    """Robot 0 at the centre heading 0; five robots 1 m ahead heading pi, spread +-0.1 m; one
    robot 2.5 m behind (outside 2 m): robot 0 perceives one front robot, but five are close."""
    pos = np.array([[[5.0, 5.0], [6.0, 5.0], [6.0, 5.1], [6.0, 4.9], [6.0, 5.2], [6.0, 4.8],
                     [2.5, 5.0]]])  # fmt: skip
    head = np.array([[0.0, np.pi - 0.01, np.pi - 0.01, np.pi - 0.01, np.pi - 0.01, np.pi - 0.01,
                      1.0]])  # fmt: skip
    return pos, head


@pytest.mark.parametrize("mode", ["all", "perceived"])
@pytest.mark.parametrize("kernel", ["lanes", "general"])
def test_order_over_every_robot_within_the_radius(mode, kernel):
    pos, head = order_case()
    cfg = ts.SimConfig(n_robots=7, order_neighbours=mode)
    sim = ts.Simulator(cfg, 1, kernel=kernel)
    sim.set_state(pos, head)
    sim.set_controllers(np.zeros((1, 18)), np.zeros((9, 9)))
    got = sim.run(steps=1, traces=True).order[0, 0]
    want = ref.metrics(cfg, field_grid(cfg), pos, head)[1][0]
    assert got == pytest.approx(want, abs=1e-6)
    # robot 0 by hand: every robot within 2 m, or only its nearest in each quadrant
    e = np.exp(1j * head[0])
    phi0 = abs(e[0] + e[1:6].sum()) / 6 if mode == "all" else abs(e[0] + e[1]) / 2
    perceived = ref.observe(cfg, field_grid(cfg), pos, head)[1][0, 0]
    assert perceived.tolist() == [1, -1, -1, -1]  # the nearest ahead; the one behind is too far
    if mode == "all":
        assert phi0 == pytest.approx(4 / 6, abs=0.01)
    else:
        assert phi0 == pytest.approx(0.0, abs=0.01)


@pytest.mark.parametrize("kernel", ["lanes", "general"])
def test_contact_friction_slows_touching_robots_only(kernel):
    """Zero weights: every robot drives straight at 0.075 m/s. Robots 0 and 1 start side by side
    0.11 m apart (touching: < 2r + margin = 0.12 m), robot 2 alone: after one period the pair
    has moved (1 - mu) as far as the lone robot, and the reference agrees."""
    mu = 0.75
    pos = np.array([[[2.0, 2.0], [2.0, 2.11], [6.0, 6.0]]])
    head = np.zeros((1, 3))
    moved = {}
    for friction in (0.0, mu):
        cfg = ts.SimConfig(n_robots=3, contact_friction=friction)
        sim = ts.Simulator(cfg, 1, kernel=kernel)
        sim.set_state(pos, head)
        sim.set_controllers(np.zeros((1, 18)), np.zeros((9, 9)))
        sim.run(steps=1)
        moved[friction] = sim.get_state()[0][0, :, 0] - pos[0, :, 0]
        want = ref.rollout(cfg, field_grid(cfg), pos, head, np.zeros((1, 18)), np.zeros((1, 9, 9)),
                           steps=1)["final_positions"][0, :, 0] - pos[0, :, 0]  # fmt: skip
        np.testing.assert_allclose(moved[friction], want, atol=1e-6)
    lone = 0.075 * 0.1
    assert moved[0.0] == pytest.approx([lone] * 3, rel=1e-4)
    assert moved[mu] == pytest.approx([(1 - mu) * lone] * 2 + [lone], rel=1e-4)
