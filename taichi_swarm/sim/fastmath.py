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
def exp_nonpositive_many(y, n: ti.template()):
    """exp(y) of each of the n elements of the vector y, each <= 0: 2^m p(r) with
    m = round(y / ln 2), |r| <= ln 2 / 2 (Cephes expf).

    Step by step over all n elements: each step of the polynomial for every element before the
    next, so that the CPU finds n independent chains side by side. Written element by element
    in the order of the steps, the reservoir's nine softplus were nine chains one after the
    other, and the controller waited on their latency (docs/results/performance, issue 24's
    eleventh step). Per element these are the operations of the scalar form, so the same bits.
    Branch-free (selects, not ifs) so that the calls vectorise over lanes."""
    z = ti.Vector([0.0] * n)
    m = ti.Vector([0.0] * n)
    r = ti.Vector([0.0] * n)
    p = ti.Vector([0.0] * n)
    e = ti.Vector([0.0] * n)
    # Taichi 1.7 fails to compile whole-vector arithmetic here (an LLVM store assertion), so
    # each step is a static loop over the elements
    for q in ti.static(range(n)):
        z[q] = ti.max(y[q], EXP_UNDERFLOW)
    for q in ti.static(range(n)):
        m[q] = ti.round(z[q] * 1.4426950408889634)
    for q in ti.static(range(n)):
        r[q] = z[q] - m[q] * LN2_HI - m[q] * LN2_LO
    for q in ti.static(range(n)):
        p[q] = 1.9875691500e-4 * r[q] + 1.3981999507e-3
    for c in ti.static((8.3334519073e-3, 4.1665795894e-2, 1.6666665459e-1, 5.0000001201e-1)):
        for q in ti.static(range(n)):
            p[q] = p[q] * r[q] + c
    for q in ti.static(range(n)):
        two_m = ti.bit_cast((ti.cast(m[q], ti.i32) + 127) << 23, ti.f32)
        e[q] = (p[q] * r[q] * r[q] + r[q] + 1.0) * two_m
    for q in ti.static(range(n)):
        e[q] = ti.select(y[q] >= EXP_UNDERFLOW, e[q], 0.0)
    return e


@ti.func
def log1p_unit_many(u, n: ti.template()):
    """log(1 + u) of each of the n elements of u, each in [0, 1], as 2 atanh(u / (2 + u)) by its
    odd series (|s| <= 1/3); step by step over all, as `exp_nonpositive_many`."""
    s = ti.Vector([0.0] * n)
    s2 = ti.Vector([0.0] * n)
    g = ti.Vector([1.0 / 13.0] * n)
    out = ti.Vector([0.0] * n)
    for q in ti.static(range(n)):
        s[q] = u[q] / (2.0 + u[q])
    for q in ti.static(range(n)):
        s2[q] = s[q] * s[q]
    for c in ti.static((1.0 / 11.0, 1.0 / 9.0, 1.0 / 7.0, 1.0 / 5.0, 1.0 / 3.0, 1.0)):
        for q in ti.static(range(n)):
            g[q] = g[q] * s2[q] + c
    for q in ti.static(range(n)):
        out[q] = 2.0 * s[q] * g[q]
    return out


@ti.func
def exp_neg_abs_many(x, n: ti.template()):
    """e^-|x| of each of the n elements of x (`exp_nonpositive_many`): softplus and sigmoid
    start from it, so that nothing overflows."""
    a = ti.Vector([0.0] * n)
    for q in ti.static(range(n)):
        a[q] = -ti.abs(x[q])
    return exp_nonpositive_many(a, n)


@ti.func
def softplus_many(x, n: ti.template()):
    """log(1 + e^x) = max(x, 0) + log(1 + e^-|x|) of each of the n elements of x, step by step
    over all (`exp_nonpositive_many`)."""
    lg = log1p_unit_many(exp_neg_abs_many(x, n), n)
    out = ti.Vector([0.0] * n)
    for q in ti.static(range(n)):
        out[q] = ti.max(x[q], 0.0) + lg[q]
    return out


@ti.func
def sigmoid_many(x, n: ti.template()):
    """1 / (1 + e^-x) of each of the n elements of x, from e^-|x| so that nothing overflows
    (exactly 0 or 1 far out); step by step over all (`exp_nonpositive_many`)."""
    e = exp_neg_abs_many(x, n)
    out = ti.Vector([0.0] * n)
    for q in ti.static(range(n)):
        out[q] = ti.select(x[q] < 0.0, e[q], 1.0) / (1.0 + e[q])
    return out


@ti.func
def tanh_many(x, n: ti.template()):
    """tanh of each of the n elements of x as 2 sigmoid(2 x) - 1 (no libm call), step by step
    over all (`sigmoid_many`)."""
    two = ti.Vector([0.0] * n)
    for q in ti.static(range(n)):
        two[q] = 2.0 * x[q]
    sg = sigmoid_many(two, n)
    out = ti.Vector([0.0] * n)
    for q in ti.static(range(n)):
        out[q] = 2.0 * sg[q] - 1.0
    return out


@ti.func
def exp_nonpositive(y):
    """exp(y) for y <= 0 (`exp_nonpositive_many` of one value)."""
    return exp_nonpositive_many(ti.Vector([y]), 1)[0]


@ti.func
def softplus(x):
    """log(1 + e^x), keeping its relative accuracy for very negative x (`softplus_many` of one
    value)."""
    return softplus_many(ti.Vector([x]), 1)[0]


@ti.func
def sigmoid(x):
    """1 / (1 + e^-x) (`sigmoid_many` of one value)."""
    return sigmoid_many(ti.Vector([x]), 1)[0]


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
