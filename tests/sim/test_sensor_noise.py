"""The real Thymios' sensor noise and drive (config.SensorNoise, SimConfig.drive_scale and
turn_gain; docs/model.md "Reality gap", docs/model.md "Reality gap"): the configured statistics,
Taichi against NumPy, both kernels against the reference, zero noise as no noise bit for bit,
the fitness on true positions, and the same noisy run on 1 and 2 threads.
(No `from __future__ import annotations`: Taichi reads the kernel's.)"""

import numpy as np
import pytest
import taichi as ti

import taichi_swarm as ts
from taichi_swarm.config import DROPOUT, FieldError, SensorNoise
from taichi_swarm.sim import kernels_common, noise
from taichi_swarm.sim import reference as ref
from taichi_swarm.sim import seeds as seedlib
from taichi_swarm.sim.landscapes import field_grid
from taichi_swarm.study.experiment import ExperimentConfig


def test_config_round_trip_profiles_and_errors():
    cfg = ts.SimConfig(noise={"profile": "measured", "field_sigma": 3}, drive_scale=0.2,
                       turn_gain=2.75)  # fmt: skip
    assert cfg.noise == SensorNoise(profile="measured", field_sigma=3)
    assert cfg.noise.sigmas == (0.043254122, 0.004624489, 3.0)
    assert SensorNoise().sigmas == (0.004624489, 0.043254122, 12.75)
    assert SensorNoise().dropout == DROPOUT == pytest.approx(0.019417, abs=1e-6)
    back = ts.SimConfig.from_dict(cfg.to_dict())
    assert back == cfg and hash(back) == hash(cfg) and back.to_dict()["noise"]["field_sigma"] == 3
    assert ts.SimConfig().noise is None and ts.SimConfig.from_dict(ts.SimConfig().to_dict()) == (
        ts.SimConfig()
    )
    with pytest.raises(FieldError, match=r"^noise\.sigma: unknown key; accepted: distance_sigma"):
        ts.SimConfig.from_dict({"noise": {"sigma": 1}})
    with pytest.raises(ValueError, match=r"^sim\.noise\.sigma: unknown key"):
        ExperimentConfig.from_dict({"name": "x", "sim": {"noise": {"sigma": 1}}})
    for bad, field in (({"profile": "real"}, "noise.profile"), ({"dropout": 2}, "noise.dropout"),
                       ({"heading_sigma": -1}, "noise.heading_sigma"),
                       ({"quantise": 1}, "noise.quantise")):  # fmt: skip
        with pytest.raises(FieldError, match=rf"^{field}: expected"):
            ts.SimConfig(noise=bad)
    with pytest.raises(FieldError, match="^noise: expected a table"):
        ts.SimConfig(noise=3)
    with pytest.raises(FieldError, match="^drive_scale: expected a positive number"):
        ts.SimConfig(drive_scale=0)
    fast = ts.SimConfig(control_period=0.05, dt=0.025)  # the real robots' 20 Hz
    assert (fast.substeps, fast.n_periods) == (2, 12000)


def readings(cfg, d, h, g, S=40, N=50, T=50):
    """kernels_common.noisy_reading in a Taichi kernel for S swarms x N robots x T periods of
    the same true readings d (4,), h (4,), g -> (S, N, T, 9): d0-d3, h0-h3, g."""
    keys = noise.split_seed(np.arange(S, dtype=np.uint64) * 7919 + 1)
    out = ti.ndarray(ti.f32, (S, N, T, 9))
    k = ti.ndarray(ti.u32, (S, 2))
    k.from_numpy(keys)
    p = kernels_common.make_params(cfg)

    @ti.kernel
    def draw(k: ti.types.ndarray(dtype=ti.u32, ndim=2), out: ti.types.ndarray(dtype=ti.f32,
             ndim=4), p: kernels_common.Params):  # fmt: skip
        for s, i, t in ti.ndrange(S, N, T):
            hk = noise.at_step(noise.stream(k[s, 0], k[s, 1], i), t)
            dn, hn, gn = kernels_common.noisy_reading(
                hk, ti.Vector([d[0], d[1], d[2], d[3]]), ti.Vector([h[0], h[1], h[2], h[3]]),
                g, p
            )  # fmt: skip
            for q in ti.static(range(4)):
                out[s, i, t, q] = dn[q]
                out[s, i, t, 4 + q] = hn[q]
            out[s, i, t, 8] = gn

    draw(k, out, p)
    return out.to_numpy()


@pytest.mark.parametrize("profile", ["simulation", "measured"])
def test_noise_statistics_match_the_configuration(profile):
    d = np.array([0.5, 1.2, 2.0, 0.31])  # 2.0: an empty quadrant, which is noisy too
    h = np.array([0.3, -2.0, 0.0, 3.0])
    g = 180.0
    cfg = ts.SimConfig(noise={"profile": profile, "quantise": False, "dropout": 0.0})
    got = readings(cfg, d, h, g).reshape(-1, 9)  # 1e5 observations of each channel
    sd, sh, sg = cfg.noise.sigmas
    for col, true, sigma in [(q, d[q], sd) for q in range(4)] + [
        (4 + q, h[q], sh) for q in range(4)
    ] + [(8, g, sg)]:  # fmt: skip
        err = got[:, col] - true
        assert abs(err.mean()) < 5 * sigma / np.sqrt(len(err)) + 1e-6 * max(1, abs(true))
        assert err.std() == pytest.approx(sigma, rel=0.01)
        assert np.abs(err).max() <= 2 * np.sqrt(3) * sigma * 1.0001  # Irwin-Hall tails
    # channels are independent draws
    assert abs(np.corrcoef(got[:, 0], got[:, 1])[0, 1]) < 0.02
    assert abs(np.corrcoef(got[:, 0], got[:, 4])[0, 1]) < 0.02


def test_quantisation_steps_and_dropout_rate_and_numpy_agree():
    d = np.array([0.5, 1.2, 2.0, 0.31])
    h = np.array([0.3, -2.0, 0.0, 3.0])
    cfg = ts.SimConfig(noise={})  # the default: noise, 8-bit readings, dropout 26/1339
    S, N, T = 40, 50, 50
    keys = noise.split_seed(np.arange(S, dtype=np.uint64) * 7919 + 1)
    got = readings(cfg, d, h, 97.3, S, N, T)
    for t in (0, 17, 49):  # Taichi (float32) and NumPy (float64) draw the same readings, but
        # for the rare one within float32 rounding of a half step, which rounds the other way
        want = ref.noisy_readings(
            cfg,
            np.broadcast_to(d, (S, N, 4)),
            np.broadcast_to(h, (S, N, 4)),
            np.full((S, N), 97.3),
            keys,
            t,
        )
        for cols, w, step in ((slice(0, 4), want[0], 2 / 255), (slice(4, 8), want[1],
                              2 * np.pi / 255), (8, want[2], 1.0)):  # fmt: skip
            diff = np.abs(got[:, :, t, cols] - w)
            assert (diff > 2e-5).mean() < 0.005 and diff.max() < step * 1.001
    flat = got.reshape(-1, 9).astype(np.float64)
    for cols, step in ((slice(0, 4), 2 / 255), (slice(4, 8), 2 * np.pi / 255), (8, 1.0)):
        units = flat[:, cols] / step
        assert np.abs(units - np.round(units)).max() < 1e-3  # multiples of the 8-bit step
    lost = (flat[:, :4] == np.float32(2.0)) & (flat[:, 4:8] == 0.0)
    # quadrant 2 reads 2.0 m and 0 rad also when not lost: count the other three
    rate = lost[:, [0, 1, 3]].mean()
    assert rate == pytest.approx(DROPOUT, abs=4 * np.sqrt(DROPOUT / lost[:, :3].size))
    # 2 m +- sigma 0.0046 spreads over neighbouring steps of 2/255 m (no clipping)
    assert set(np.round(flat[:, 2] / (2 / 255)).astype(int)) >= {254, 255, 256}
    assert flat[:, 8].min() < 97 - 25 and flat[:, 8].max() > 97 + 25  # g leaves no range


def rollout(cfg, kernel, steps=30, S=3, seed=1):
    rng = np.random.default_rng(seed)
    g, w = rng.uniform(-2, 2, (S, 18)), rng.uniform(-1, 1, (9, 9))
    sim = ts.Simulator(cfg, S, kernel=kernel)
    sim.reset(np.arange(S) + 10)
    sim.set_controllers(g, w)
    out = sim.run(steps=steps, record=True)
    return out, sim.get_state(), (g, w)


def reference(cfg, gw, steps=30, S=3):
    pos, head = seedlib.spawn(cfg, np.arange(S) + 10)
    return ref.rollout(cfg, field_grid(cfg), pos, head, gw[0], np.broadcast_to(gw[1], (S, 9, 9)),
                       steps=steps, noise_seeds=np.arange(S) + 10, record=True)  # fmt: skip


NOISY = {"noise": {}, "drive_scale": 0.25, "turn_gain": 2.0}


@pytest.mark.parametrize("kernel", ["lanes", "general"])
def test_kernels_and_reference_agree_with_noise_and_the_real_drive(kernel):
    cfg = ts.SimConfig(n_robots=14, **NOISY)
    out, (pos, _), gw = rollout(cfg, kernel)
    r = reference(cfg, gw)
    np.testing.assert_allclose(pos, r["final_positions"], atol=1e-4)
    np.testing.assert_allclose(out.fitness, r["fitness"], atol=1e-5)
    np.testing.assert_allclose(out.order, r["order"], atol=1e-4)
    clean = rollout(ts.SimConfig(n_robots=14), kernel)[1][0]
    assert not np.allclose(pos, clean, atol=1e-3)  # the noise and the drive change the run
    # the fitness reads the true positions, not the noisy field readings
    f = ref.sample_field(cfg, field_grid(cfg), out.positions.reshape(-1, 14, 2).astype(float))
    np.testing.assert_allclose(out.mean_field.ravel(), f.mean(axis=1) / 255, atol=1e-6)


@pytest.mark.parametrize("kernel", ["lanes", "general"])
def test_zero_noise_and_unit_drive_are_no_noise(kernel):
    """Zero sigmas, no quantisation, no dropout: the noisy path reads the true inputs (bit for
    bit in the lanes kernel). Noise off compiles none of it (today's kernel, bit for bit)."""
    base = ts.SimConfig(n_robots=14)
    zero = base.replace(noise={"distance_sigma": 0, "heading_sigma": 0, "field_sigma": 0,
                               "quantise": False, "dropout": 0}, drive_scale=1.0,
                        turn_gain=1.0)  # fmt: skip
    (a, sa, _), (b, sb, _) = rollout(base, kernel), rollout(zero, kernel)
    if kernel == "general":  # fast-math may contract the scaling of the readings differently
        np.testing.assert_allclose(sb[0], sa[0], atol=1e-5)
        np.testing.assert_allclose(b.fitness, a.fitness, atol=1e-7)
        return
    assert np.array_equal(sa[0], sb[0]) and np.array_equal(sa[1], sb[1])
    assert np.array_equal(a.order, b.order) and np.array_equal(a.fitness, b.fitness)


def test_real_drive_scales_speed_and_turn():
    """docs/model.md "Reality gap": s (v + 0.025 -+ k omega 0.0425) -> v_b = s (v + 0.025),
    omega = s k w."""
    a = np.array([[[0.5, 0.9]]])
    v, w = ref.body_velocity(ts.SimConfig(), a)
    v2, w2 = ref.body_velocity(ts.SimConfig(drive_scale=0.2, turn_gain=2.75), a)
    assert v2 == pytest.approx(0.2 * v) and w2 == pytest.approx(0.55 * w)
