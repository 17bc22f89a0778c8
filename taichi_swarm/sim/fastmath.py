"""Float32 exp, softplus, sigmoid (docs/model.md §4) and sincos (§2) as inline Taichi
functions: branch-free polynomials that the compiler inlines and vectorises, in place of libm
calls (about 10-15 % of a rollout's time on the CPU for the controller alone, and the
condition for `kernels_lanes`' loops over robots to become SIMD code).

Accuracy (tests/test_fastmath.py): for |x| <= 20, where the controller's arguments live, about
two float32 ulps (error below 2.5e-7 max(1, value)); with Taichi's fast-math on (no longer the
default) relative errors grow to ~4e-6 at |x| = 87, because it folds the two-constant range
reduction, on values below 1e-8.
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


PIO2_HI = 1.5703125  # Cody-Waite split of pi / 2 (Cephes sinf): j * PIO2_HI is exact
PIO2_MID = 4.837512969970703125e-4
PIO2_LO = 7.54978995489188216e-8


@ti.func
def sincos(x):
    """(sin x, cos x): x = j pi/2 + r, |r| <= pi/4, minimax polynomials on r (Cephes sinf /
    cosf), the quadrant j applied by selects so that loops over robots vectorise (a libm call
    per lane does not). Error <= 1.2e-7 for the |x| <= 4 of headings; with fast-math on, the
    reduction's constants are folded, so it grows with |x| (1.4e-6 at |x| = 30)."""
    j = ti.round(x * 0.6366197723675814)
    r = ((x - j * PIO2_HI) - j * PIO2_MID) - j * PIO2_LO
    z = r * r
    s = ((-1.9515295891e-4 * z + 8.3321608736e-3) * z - 1.6666654611e-1) * z * r + r
    c = ((2.443315711809948e-5 * z - 1.388731625493765e-3) * z + 4.166664568298827e-2) * z * z
    c = c - 0.5 * z + 1.0
    q = ti.cast(j, ti.i32) & 3
    sn = ti.select(q == 0, s, ti.select(q == 1, c, ti.select(q == 2, -s, -c)))
    cs = ti.select(q == 0, c, ti.select(q == 1, -s, ti.select(q == 2, -c, s)))
    return sn, cs
