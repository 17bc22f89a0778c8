"""The controller's float32 exp, softplus, sigmoid and tanh against float64 NumPy.

(No `from __future__ import annotations`: Taichi reads the kernel's annotations.)
"""

import numpy as np
import pytest
import taichi as ti

from taichi_swarm.sim import fastmath


@ti.kernel
def _apply(x: ti.types.ndarray(), e: ti.types.ndarray(), sp: ti.types.ndarray(),
           sg: ti.types.ndarray()):  # fmt: skip
    for i in range(x.shape[0]):
        e[i] = fastmath.exp_nonpositive(-ti.abs(x[i]))
        sp[i] = fastmath.softplus(x[i])
        sg[i] = fastmath.sigmoid(x[i])


@pytest.fixture(scope="module")
def values():
    x = np.concatenate([np.linspace(-100, 100, 200_001), [0.0, -0.0, 1e-30, -1e-30, 87.0, -87.0]])
    x = x.astype(np.float32)
    outs = [np.empty_like(x) for _ in range(3)]
    _apply(x, *outs)
    return x.astype(np.float64), outs


def test_exp_relative_error(values):
    x, (e, _, _) = values
    want = np.exp(-np.abs(x))
    live = np.abs(x) <= 87.0  # beyond the cut-off (exp < 1.7e-38) it returns exactly 0
    rel = np.abs(e - want) / np.where(live, want, 1.0)
    near = np.abs(x) <= 20  # where the controller's arguments live
    assert rel[near].max() < 1.5e-6
    assert np.abs(e - want)[near].max() < 2e-7  # a float32 ulp of 1
    # fast_math folds the two-constant range reduction, so the error grows with |x| (to
    # ~4e-6 at 87, where exp(x) < 1e-8 is far below anything the controller resolves)
    assert rel[live].max() < 6e-6
    assert np.all(e[~live] == 0.0)


def test_softplus_relative_error_everywhere(values):
    # float32 log(1 + exp(x)) loses all relative accuracy for x < -17; this one does not.
    x, (_, sp, _) = values
    want = np.logaddexp(0.0, x)
    live = want > 1e-37
    rel = np.abs(sp - want) / np.where(live, want, 1.0)
    near = np.abs(x) <= 20
    assert (np.abs(sp - want) / np.maximum(want, 1.0))[near].max() < 2.5e-7  # ~2 float32 ulps
    assert rel[live].max() < 6e-6
    assert np.all(sp >= 0.0)


def test_sigmoid_error_and_saturation(values):
    x, (_, _, sg) = values
    want = 1.0 / (1.0 + np.exp(-x))
    assert np.abs(sg - want).max() < 2e-7
    assert np.all((sg >= 0.0) & (sg <= 1.0))
    assert sg[x >= 20].min() == 1.0 and sg[x <= -90].max() == 0.0
    assert sg[x == 0.0][0] == 0.5


@ti.kernel
def _apply_many(x: ti.types.ndarray(), e: ti.types.ndarray(), sp: ti.types.ndarray(),
                sg: ti.types.ndarray()):  # fmt: skip
    for b in range(x.shape[0] // 9):  # nine values at a time, as the reservoir's units
        v = ti.Vector([x[b * 9 + q] for q in ti.static(range(9))])
        a = ti.Vector([-ti.abs(v[q]) for q in ti.static(range(9))])
        ev = fastmath.exp_nonpositive_many(a, 9)
        spv = fastmath.softplus_many(v, 9)
        sgv = fastmath.sigmoid_many(v, 9)
        for q in ti.static(range(9)):
            e[b * 9 + q] = ev[q]
            sp[b * 9 + q] = spv[q]
            sg[b * 9 + q] = sgv[q]


def test_the_many_forms_give_each_value_the_bits_of_one(values):
    """Nine values step by step side by side (`*_many`) give each the bits that one value
    alone gets: the elements never mix."""
    x, ones = values
    order = np.random.default_rng(0).permutation(len(x) // 9 * 9)  # unlike values side by side
    x32 = x[order].astype(np.float32)
    outs = [np.empty_like(x32) for _ in range(3)]
    _apply_many(x32, *outs)
    for got, want in zip(outs, ones, strict=True):
        assert np.array_equal(got.view(np.uint32), want[order].view(np.uint32))


@ti.kernel
def _sincos(x: ti.types.ndarray(), s: ti.types.ndarray(), c: ti.types.ndarray()):
    for i in range(x.shape[0]):
        s[i], c[i] = fastmath.sincos(x[i])


def test_sincos_error():
    # Headings live in [-pi, pi) and midpoint headings just beyond.
    x = np.concatenate([np.linspace(-30, 30, 400_001), np.linspace(-4, 4, 100_001)])
    x = np.concatenate([x, [0.0, np.pi / 4, np.pi / 2, np.pi, -np.pi]]).astype(np.float32)
    s, c = np.empty_like(x), np.empty_like(x)
    _sincos(x, s, c)
    x64 = x.astype(np.float64)
    near = np.abs(x64) <= 4
    for got, want in ((s, np.sin(x64)), (c, np.cos(x64))):
        err = np.abs(got - want)
        assert err[near].max() < 1.5e-7  # about one float32 ulp of 1
        # fast_math folds the three-part reduction, so the error grows with |x|, as for exp
        assert err.max() < 3e-6
    assert np.all(np.abs(s) <= 1.0) and np.all(np.abs(c) <= 1.0)


@ti.kernel
def _tanh(x: ti.types.ndarray(), many: ti.types.ndarray(), one: ti.types.ndarray()):
    for b in range(x.shape[0] // 9):
        v = ti.Vector([x[b * 9 + q] for q in ti.static(range(9))])
        tv = fastmath.tanh_many(v, 9)
        for q in ti.static(range(9)):
            many[b * 9 + q] = tv[q]
            one[b * 9 + q] = 2.0 * fastmath.sigmoid(2.0 * v[q]) - 1.0  # the form before it


def test_tanh_many_error_and_the_bits_of_the_scalar_form(values):
    """tanh_many of nine shuffled values side by side: each the bits of 2 sigmoid(2 x) - 1 of
    that value alone, within 5e-7 of tanh, -1 and 1 far out."""
    x, _ = values
    order = np.random.default_rng(1).permutation(len(x) // 9 * 9)
    x32 = x[order].astype(np.float32)
    many, one = np.empty_like(x32), np.empty_like(x32)
    _tanh(x32, many, one)
    assert np.array_equal(many.view(np.uint32), one.view(np.uint32))
    assert np.abs(many - np.tanh(x32.astype(np.float64))).max() < 5e-7
    assert many[x32 >= 10].min() == 1.0 and many[x32 <= -10].max() == -1.0
