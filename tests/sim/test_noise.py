"""noise: the counter-based stream (docs/model.md §6: no ti.random), its statistics, and Taichi
against NumPy. (No `from __future__ import annotations`: Taichi reads the kernel's.)"""

import numpy as np
import pytest
import taichi as ti

from taichi_swarm.sim import noise


def test_split_seed():
    keys = noise.split_seed(np.array([0, 1, 2**32 + 5, 2**64 - 1], dtype=np.uint64))
    assert keys.dtype == np.uint32
    assert keys.tolist() == [[0, 0], [1, 0], [5, 1], [2**32 - 1, 2**32 - 1]]


def test_unit_normal_statistics():
    keys = noise.split_seed(np.arange(8, dtype=np.uint64) * 7919 + 3)
    z = np.stack([noise.normal_np(keys, np.arange(50), s, 0) for s in range(250)])  # 1e5
    assert abs(z.mean()) < 0.015 and abs(z.std() - 1) < 0.01
    assert np.abs(z).max() <= 2 * np.sqrt(3)  # Irwin-Hall of four uniforms
    assert abs(np.mean(z**4) - 2.8) < 0.1  # kurtosis of the 4-uniform sum: 3 - 6/(5*4) = 2.7
    # neither steps, robots, channels nor swarms correlate
    flat = z.reshape(250, -1)
    assert abs(np.corrcoef(flat[:-1].ravel(), flat[1:].ravel())[0, 1]) < 0.01
    other = np.stack([noise.normal_np(keys, np.arange(50), s, 1) for s in range(250)])
    assert abs(np.corrcoef(z.ravel(), other.ravel())[0, 1]) < 0.01
    assert abs(np.corrcoef(z[:, :, :-1].ravel(), z[:, :, 1:].ravel())[0, 1]) < 0.01


def test_keys_matter():
    keys = noise.split_seed(np.array([11, 12], dtype=np.uint64))
    z = noise.normal_np(keys, np.arange(4), 3, 0)
    assert not np.allclose(z[0], z[1])
    assert np.array_equal(z, noise.normal_np(keys, np.arange(4), 3, 0))  # a pure function


def test_taichi_and_numpy_give_the_same_deviates():
    keys = noise.split_seed(np.array([5, 2**40 + 17, 123456789], dtype=np.uint64))
    S, N, T = 3, 6, 40
    out = ti.ndarray(ti.f32, (S, N, T))
    k = ti.ndarray(ti.u32, (S, 2))
    k.from_numpy(keys)

    @ti.kernel
    def draw(k: ti.types.ndarray(dtype=ti.u32, ndim=2), out: ti.types.ndarray(dtype=ti.f32,
                                                                            ndim=3)):  # fmt: skip
        for s, i, t in ti.ndrange(S, N, T):
            out[s, i, t] = noise.normal(noise.stream(k[s, 0], k[s, 1], i), t, 0)

    draw(k, out)
    want = np.stack([noise.normal_np(keys, np.arange(N), t, 0) for t in range(T)], axis=-1)
    np.testing.assert_allclose(out.to_numpy(), want, atol=2e-6)


@pytest.mark.parametrize("channel", [0, 3])
def test_channels_are_separate_streams(channel):
    keys = noise.split_seed(np.array([9], dtype=np.uint64))
    a = noise.normal_np(keys, np.arange(100), 1, channel)
    b = noise.normal_np(keys, np.arange(100), 1, channel + 1)
    assert not np.allclose(a, b)


def test_bits24_in_taichi_and_numpy_are_the_same_uniform_integers():
    keys = noise.split_seed(np.array([5, 2**40 + 17], dtype=np.uint64))
    out = ti.ndarray(ti.u32, (2, 6, 30))
    k = ti.ndarray(ti.u32, (2, 2))
    k.from_numpy(keys)

    @ti.kernel
    def draw(k: ti.types.ndarray(dtype=ti.u32, ndim=2), out: ti.types.ndarray(dtype=ti.u32,
                                                                            ndim=3)):  # fmt: skip
        for s, i, t in ti.ndrange(2, 6, 30):
            out[s, i, t] = noise.bits24(noise.stream(k[s, 0], k[s, 1], i), t,
                                        noise.CHANNEL_ADAPTIVE)  # fmt: skip

    draw(k, out)
    want = np.stack([noise.bits24_np(keys, np.arange(6), t, noise.CHANNEL_ADAPTIVE)
                     for t in range(30)], axis=-1)  # fmt: skip
    assert np.array_equal(out.to_numpy(), want)
    u = np.stack([noise.bits24_np(keys, np.arange(50), t, 8) for t in range(200)]) / 2**24
    assert u.max() < 1 and abs(u.mean() - 0.5) < 0.01 and abs(u.var() - 1 / 12) < 0.005
