"""Float32 exp, softplus and sigmoid for the controller (SPEC.md section 4), as inline Taichi
functions: branch-free polynomials that the compiler inlines into the unrolled reservoir, in
place of libm calls (about 10-15 % of a rollout's time on the CPU).

Accuracy (tests/test_fastmath.py): for |x| <= 20, where the controller's arguments live, about
two float32 ulps (error below 2.5e-7 max(1, value)); relative errors grow to ~4e-6 at |x| = 87
because Taichi's fast_math folds the two-constant range reduction, on values below 1e-8.
Unlike log(1 + exp(-|x|)) in float32, `softplus` keeps its relative accuracy for very
negative x.
"""

import taichi as ti

LN2_HI = 0.693359375  # Cody-Waite split of ln 2: n * LN2_HI is exact in float32
LN2_LO = -2.12194440e-4
EXP_UNDERFLOW = -87.0  # below this exp(y) < 1.7e-38 is returned as 0


@ti.func
def exp_nonpositive(y):
    """exp(y) for y <= 0: 2^n p(r) with n = round(y / ln 2), |r| <= ln 2 / 2 (Cephes expf).

    Branch-free (a select, not an if) so that unrolled calls vectorise."""
    z = ti.max(y, EXP_UNDERFLOW)
    n = ti.round(z * 1.4426950408889634)
    r = z - n * LN2_HI - n * LN2_LO
    p = 1.9875691500e-4
    p = p * r + 1.3981999507e-3
    p = p * r + 8.3334519073e-3
    p = p * r + 4.1665795894e-2
    p = p * r + 1.6666665459e-1
    p = p * r + 5.0000001201e-1
    e = (p * r * r + r + 1.0) * ti.bit_cast((ti.cast(n, ti.i32) + 127) << 23, ti.f32)
    return ti.select(y >= EXP_UNDERFLOW, e, 0.0)


@ti.func
def log1p_unit(u):
    """log(1 + u) for u in [0, 1], as 2 atanh(u / (2 + u)) by its odd series (|s| <= 1/3)."""
    s = u / (2.0 + u)
    s2 = s * s
    q = 1.0 / 13.0
    q = q * s2 + 1.0 / 11.0
    q = q * s2 + 1.0 / 9.0
    q = q * s2 + 1.0 / 7.0
    q = q * s2 + 1.0 / 5.0
    q = q * s2 + 1.0 / 3.0
    q = q * s2 + 1.0
    return 2.0 * s * q


@ti.func
def softplus(x):
    """log(1 + e^x) = max(x, 0) + log(1 + e^-|x|)."""
    return ti.max(x, 0.0) + log1p_unit(exp_nonpositive(-ti.abs(x)))


@ti.func
def sigmoid(x):
    """1 / (1 + e^-x), from e^-|x| so that nothing overflows; exactly 0 or 1 far out."""
    e = exp_nonpositive(-ti.abs(x))
    return ti.select(x < 0.0, e, 1.0) / (1.0 + e)
