"""The lanes rollout kernel for small swarms (N <= MAX_SMALL = 64): a swarm's state in local
arrays, robots in SIMD lanes (docs/model.md §2–4, the same model as
`kernels_general.rollout`).

One thread still owns one swarm for a whole chunk (no atomics, thread-count independent), but
inside it every phase of a period is a loop over robot lanes of a compile-time width `nc`
(N rounded up to a multiple of 8, or of 16 where the kernel compiles 16 floats wide:
`lanes`) over thread-local arrays. Such loops have a constant trip
count, touch no Taichi ndarray (whose base pointers LLVM must reload after every store, because
they may alias), and call no libm function (sin/cos/exp come from `fastmath`), so LLVM turns
them into AVX/AVX-512 vector code. Pair loops put the partner j outside and the lanes i inside:
robot i still meets its partners in ascending j, so nearest-neighbour ties and the order of
collision terms are those of the all-pairs kernel. Lanes >= N are padding: they compute
harmless values that no real robot ever reads (partners j only run over real robots).

No `from __future__ import annotations` here: Taichi reads the annotations.
"""

import taichi as ti

from .. import vector_width
from ..config import N_INPUTS
from . import measures as msr
from . import noise
from .fastmath import sincos
from .kernels_common import (
    COINCIDENT,
    FAIL_BLIND,
    FAIL_DARK,
    FAIL_OFF,
    FAIL_STOP,
    PI,
    F32Array1D,
    F32Array2D,
    F32Array3D,
    Flags,
    I32Array2D,
    Launch,
    Params,
    SwarmArrays,
    U32Array2D,
    Vec2Array2D,
    Vec2Array3D,
    adaptive_choice,
    drive,
    field_at,
    field_state,
    field_view,
    noisy_reading_of,
    period_fitness,
    record_period,
    redraws,
    tally,
    task_swarms,
    wrap,
)  # fmt: skip
from .neighbours import quadrant_masks
from .noise import NEVER
from .tasks import RobotView, vec9

# Lanes are padded to a multiple of this: None takes `vector_width.lane_multiple()`, 8 floats
# (one AVX2 vector), or 16 where the lanes kernel compiles 16 floats wide (AVX-512, a forced
# width). Any multiple gives the same bits (docs/portability.md: lane padding cannot matter).
LANE: int | None = None
MAX_SMALL = 64  # larger swarms run the tiles (`kernels_tiles`) or the general kernel
# From this many lanes on, a collision pass after the first tests only the pairs with a robot
# that moved (`redetect_lanes`). Callgrind, 20 swarms, 300 periods from the spawn: N = 50 18 %
# fewer instructions; N = 14 (16 lanes) 18 % more, paper preset, so small swarms keep the full test
REDETECT_LANES = 32


def lanes(n_robots: int) -> int:
    """Lane width for a swarm of n_robots: the next multiple of LANE (`vector_width`'s)."""
    multiple = LANE or vector_width.lane_multiple()
    return -(-n_robots // multiple) * multiple


@ti.func
def splat(x, nc: ti.template()):
    """x in every lane (nc,): a lane loop that reads it loads thread-local memory only."""
    return ti.Vector([x] * nc)


@ti.func
def sense_lanes(px, py, th, c, sn, grid: ti.template(), p: ti.template(), nc: ti.template(),
                traces: ti.template(), hk, failed, sensor_noise: ti.template(),
                failures: ti.template(), contact: ti.template()):  # fmt: skip
    """Every lane's inputs xs (9, nc), field value G (nc,), order term Phi (nc,), count of
    robots j > i closer than 2r + margin (nc,) and, with contact, the first substep's
    `keep_lanes` (nc,) from the same distances (the positions are those the first substep
    starts from); Phi and the count only with traces. sensor_noise:
    the readings pass through `noisy_reading_of` with the lanes' step keys hk (nc,) u32 (G stays
    true); failures: failed (nc,) i32 marks the failed lanes, unseen (dark) or seeing nothing
    (blind)."""
    range2 = p.sensor_range * p.sensor_range
    coll2 = (2.0 * p.r + p.coll_margin) * (2.0 * p.r + p.coll_margin)
    big = range2 + 1.0
    bd = ti.Matrix([[big] * nc] * 4)  # (quadrant, lane) squared distance of the nearest
    # ... and its heading (with traces also its cos and sin), taken with it: a lane gathering
    # them by index afterwards loads every lane's value one by one
    bh = ti.Matrix([[0.0] * nc] * 4)
    bc = ti.Matrix([[0.0] * nc] * (4 if ti.static(traces) else 1))
    bs = ti.Matrix([[0.0] * nc] * (4 if ti.static(traces) else 1))
    close = ti.Vector([0] * nc)
    ox = ti.Vector([0.0] * nc)  # order sums over every robot closer than order_radius
    oy = ti.Vector([0.0] * nc)
    on = ti.Vector([0] * nc)
    reach = 2.0 * p.r + p.coll_margin
    keep = ti.Vector([1.0] * nc)
    ck = splat(p.contact_keep, nc)  # a lane array: see the noise settings below
    for j in range(p.n):
        xj = px[j]
        yj = py[j]
        hj = th[j]
        cj = c[j]
        sj = sn[j]
        visible = True
        if ti.static(failures == FAIL_DARK):
            visible = failed[j] == 0  # a dark robot is not sensed by the others
        for i in range(nc):
            dx = xj - px[i]
            dy = yj - py[i]
            d2 = dx * dx + dy * dy
            lx = dx * c[i] + dy * sn[i]
            ly = dy * c[i] - dx * sn[i]
            ok = (i != j) & (d2 > 0.0) & (d2 <= range2)
            if ti.static(failures == FAIL_DARK):
                ok = ok & visible
            if ti.static(contact):  # `keep_lanes`' very test: the same d2, dark robots too
                touch = (i != j) & (d2 < reach * reach)
                keep[i] = ti.select(touch, ck[i], keep[i])
            d2k = ti.select(ok, d2, big)  # out of range: `big`, which no quadrant takes
            qm = quadrant_masks(lx, ly)
            for qq in ti.static(range(4)):
                # strict < and ascending j keep the lower index on ties (docs/model.md §3)
                take = qm[qq] & (d2k < bd[qq, i])
                bd[qq, i] = ti.select(take, d2k, bd[qq, i])
                bh[qq, i] = ti.select(take, hj, bh[qq, i])
                if ti.static(traces):
                    bc[qq, i] = ti.select(take, cj, bc[qq, i])
                    bs[qq, i] = ti.select(take, sj, bs[qq, i])
            if ti.static(traces):
                close[i] += ti.select((j > i) & (d2 < coll2), 1, 0)
                inside = (i != j) & (d2 < p.order_r2)
                ox[i] += ti.select(inside, cj, 0.0)
                oy[i] += ti.select(inside, sj, 0.0)
                on[i] += ti.select(inside, 1, 0)
    xs = ti.Matrix([[0.0] * nc] * N_INPUTS)  # (input, lane)
    g = ti.Vector([0.0] * nc)
    phi = ti.Vector([0.0] * nc)
    for i in range(nc):
        cx = c[i]
        sy = sn[i]
        seen = 0
        for qq in ti.static(range(4)):
            found = bd[qq, i] < big  # taken at least once: a taken d^2 is at most range2
            if ti.static(sensor_noise or failures == FAIL_BLIND):
                sensed = found
                if ti.static(failures == FAIL_BLIND):
                    sensed = found & (failed[i] == 0)  # a blind robot's quadrants read empty
                # raw readings (m, rad) here; `noisy_reading_of` and the scaling follow
                xs[qq, i] = ti.select(sensed, ti.sqrt(bd[qq, i]), p.sensor_range)
                xs[4 + qq, i] = ti.select(sensed, wrap(bh[qq, i] - th[i]), 0.0)
            else:
                xs[qq, i] = ti.select(found, 2.0 * ti.sqrt(bd[qq, i]) / p.sensor_range - 1.0,
                                      1.0)  # fmt: skip
                xs[4 + qq, i] = ti.select(found, wrap(bh[qq, i] - th[i]) / PI, 0.0)
            if ti.static(traces):
                cx += ti.select(found, bc[qq, i], 0.0)
                sy += ti.select(found, bs[qq, i], 0.0)
                seen += ti.select(found, 1, 0)
        if ti.static(traces):
            every = p.order_all != 0  # docs/model.md §3: every robot closer than order_radius
            cx = ti.select(every, c[i] + ox[i], cx)
            sy = ti.select(every, sn[i] + oy[i], sy)
            seen = ti.select(every, on[i], seen)
            phi[i] = ti.select(seen > 0, ti.sqrt(cx * cx + sy * sy) / (seen + 1.0), 0.0)
    for i in range(nc):
        g[i] = field_at(grid, px[i], py[i], p)
        xs[8, i] = g[i] / p.field_half - 1.0
    if ti.static(sensor_noise or failures == FAIL_BLIND):
        xs = scaled_readings(xs, g, hk, p, nc, sensor_noise)
    return xs, g, phi, close, keep


@ti.func
def scaled_readings(xs, g, hk, p: ti.template(), nc: ti.template(), sensor_noise: ti.template()):
    """The inputs (9, nc) from the raw readings in xs (distances m in rows 0-3, relative headings
    rad in rows 4-7) and the true field values g (nc,): with sensor_noise through
    `noisy_reading_of` at the lanes' step keys hk (nc,) u32, then scaled to [-1, 1]
    (docs/model.md §3). Shared by `sense_lanes` and `kernels_tiles.sense`."""
    # The settings as lane arrays (issue 15): Taichi loads a setting of p from its global
    # temporaries (written by the kernel's serial part) right at every use, and in this
    # loop LLVM does not prove that the stores to xs leave those loads unchanged, so it
    # neither hoists them nor vectorises the loop ("cannot identify array bounds"): the
    # dozen hashes per lane ran scalar. Reading thread-local arrays only, it vectorises.
    sd = splat(p.noise_d, nc)
    sh = splat(p.noise_h, nc)
    sg = splat(p.noise_g, nc)
    rd = splat(p.sensor_range, nc)
    rg = splat(p.field_max, nc)
    half = splat(p.field_half, nc)
    on = splat(p.quantise, nc)
    drop = splat(p.dropout, nc)
    for i in range(nc):  # a lane loop of its own, without the field's ndarray loads
        d = ti.Vector([xs[0, i], xs[1, i], xs[2, i], xs[3, i]])
        hq = ti.Vector([xs[4, i], xs[5, i], xs[6, i], xs[7, i]])
        gi = g[i]
        if ti.static(sensor_noise):
            d, hq, gi = noisy_reading_of(hk[i], d, hq, gi, sd[i], sh[i], sg[i], rd[i],
                                         rg[i], on[i], drop[i])  # fmt: skip
        for qq in ti.static(range(4)):
            xs[qq, i] = 2.0 * d[qq] / rd[i] - 1.0
            xs[4 + qq, i] = hq[qq] / PI
        xs[8, i] = gi / half[i] - 1.0
    return xs


@ti.func
def act_lanes(xs, w: ti.template(), ctl: ti.template(), arr: ti.template(), s, p: ti.template(),
              nc: ti.template()):  # fmt: skip
    """The controller `ctl` (weights w, `controllers.base`) and the drive model per lane ->
    (v_b, omega_b) (nc,) each. A per-robot controller runs over the real robots only."""
    vb = ti.Vector([0.0] * nc)
    wb = ti.Vector([0.0] * nc)
    if ti.static(ctl.per_robot):
        for i in range(p.n):
            vw = drive(ctl.act(w, xs, i, s, i, arr, p), p)
            vb[i] = vw[0]
            wb[i] = vw[1]
    else:
        # in chunks of 16 (or 8) lanes copied out of xs: over all 56 or 64 lanes LLVM 15 left
        # this loop scalar (docs/results/performance/README.md, the 48 -> 56-lane cliff); per
        # lane the same arithmetic, so the same bits
        chunk = ti.static(16 if nc % 16 == 0 else 8)
        for b in range(nc // chunk):
            i0 = b * chunk
            xc = ti.Matrix([[0.0] * chunk] * N_INPUTS)  # (input, lane of the chunk)
            for m in ti.static(range(N_INPUTS)):
                for lane in ti.static(range(chunk)):
                    xc[m, lane] = xs[m, i0 + lane]
            vc = ti.Vector([0.0] * chunk)
            wc = ti.Vector([0.0] * chunk)
            for lane in range(chunk):
                vw = drive(ctl.act(w, xc, lane, s, i0 + lane, arr, p), p)
                vc[lane] = vw[0]
                wc[lane] = vw[1]
            for lane in ti.static(range(chunk)):
                vb[i0 + lane] = vc[lane]
                wb[i0 + lane] = wc[lane]
    return vb, wb


@ti.func
def act_lanes_groups(xs, cl, ws: ti.template(), ctl: ti.template(), arr: ti.template(), s,
                     p: ti.template(), nc: ti.template(), n_ctrl: ti.template()):  # fmt: skip
    """`act_lanes` where lane i runs controller cl[i] (weights ws[c]). A lane-wise controller:
    each controller that some robot runs is computed for every lane (the very code of
    `act_lanes`, so equal weights give the homogeneous result bit for bit), then selected per
    lane; a per-robot one (its state changes as it acts) runs each robot's own only."""
    vb = ti.Vector([0.0] * nc)
    wb = ti.Vector([0.0] * nc)
    if ti.static(ctl.per_robot):
        for i in range(p.n):
            cmd = ti.math.vec2(0.0, 0.0)
            for c in ti.static(range(n_ctrl)):
                if cl[i] == c:
                    cmd = ctl.act(ws[c], xs, i, s, i, arr, p)
            vw = drive(cmd, p)
            vb[i] = vw[0]
            wb[i] = vw[1]
    else:
        for c in ti.static(range(n_ctrl)):
            used = 0
            for i in range(p.n):
                used |= ti.select(cl[i] == c, 1, 0)
            if used:  # an empty group, or an adaptive choice nobody made, costs nothing
                vc, wc = act_lanes(xs, ws[c], ctl, arr, s, p, nc)
                for i in range(nc):
                    vb[i] = ti.select(cl[i] == c, vc[i], vb[i])
                    wb[i] = ti.select(cl[i] == c, wc[i], wb[i])
    return vb, wb


@ti.func
def collide_lanes(px, py, hits, p: ti.template(), nc: ti.template()):
    """One Jacobi pass (docs/model.md §2) in gather form: robot i sums its terms over j
    ascending, as `kernels_general.substep`, over the partners j that overlap some robot
    (hits (nc,) from `detect_lanes`, > 0): any other j adds only zeros to every real robot
    (a -0.0 that px + d would not see either). Returns the displacements (dx, dy)."""
    two_r = 2.0 * p.r
    dispx = ti.Vector([0.0] * nc)
    dispy = ti.Vector([0.0] * nc)
    for j in range(p.n):
        if hits[j] != 0:
            xj = px[j]
            yj = py[j]
            for i in range(nc):
                # the pair test as in `detect_lanes`, written out: shared as a ti.func returning
                # four values, it stopped LLVM vectorising both loops (2.7x slower)
                dx = px[i] - xj
                dy = py[i] - yj
                d2 = dx * dx + dy * dy
                hit = (i != j) & (d2 < two_r * two_r)
                dist = ti.sqrt(d2)
                gap = (two_r - dist) * 0.5
                scale = gap / ti.max(dist, COINCIDENT)
                # coincident centres: the lower index goes towards -x, the higher towards +x
                far = dist >= COINCIDENT
                ex = ti.select(far, dx * scale, ti.select(i < j, -gap, gap))
                ey = ti.select(far, dy * scale, 0.0)
                dispx[i] += ti.select(hit, ex, 0.0)
                dispy[i] += ti.select(hit, ey, 0.0)
    return dispx, dispy


@ti.func
def real_lanes(p: ti.template(), nc: ti.template()):
    """(nc,) int: 1 in the lanes of real robots (i < N), 0 in the padding."""
    real = ti.Vector([0] * nc)
    for i in range(p.n):
        real[i] = 1
    return real


@ti.func
def detect_lanes(px, py, p: ti.template(), nc: ti.template(), contact: ti.template()):
    """The overlap test of `collide_lanes` without its displacements (no sqrt, no division)
    and, with contact, `keep_lanes` of the same positions: the same d2 (dx of the opposite
    sign squares to the same value), hence the same flags. Returns (overlaps among real
    robots, keep (nc,), hits (nc,): each real robot's number of overlapping real partners,
    0 in the padding lanes)."""
    two_r = 2.0 * p.r
    reach = 2.0 * p.r + p.coll_margin
    hits = ti.Vector([0] * nc)
    keep = ti.Vector([1.0] * nc)
    ck = splat(p.contact_keep, nc)  # lane arrays, as in `sense_lanes`
    real = real_lanes(p, nc)
    for j in range(p.n):
        xj = px[j]
        yj = py[j]
        for i in range(nc):
            dx = px[i] - xj
            dy = py[i] - yj
            d2 = dx * dx + dy * dy
            hit = (i != j) & (d2 < two_r * two_r)
            hits[i] += ti.select(hit, real[i], 0)
            if ti.static(contact):
                touch = (i != j) & (d2 < reach * reach)
                keep[i] = ti.select(touch, ck[i], keep[i])
    n_hits = 0
    for i in range(nc):
        n_hits += hits[i]
    return n_hits, keep, hits


@ti.func
def first_test(px, py, fresh, keep, p: ti.template(), nc: ti.template(), contact: ti.template()):
    """A substep's full overlap test (`detect_lanes`): (overlaps, hits, fresh, keep), where a
    test that finds none also gives the next substep's contact flags (keep, fresh = 1): the
    positions no longer move, walls aside."""
    n_hits, touch, hits = detect_lanes(px, py, p, nc, contact)
    if n_hits == 0:
        fresh = 1
        keep = touch
    return n_hits, hits, fresh, keep


@ti.func
def redetect_lanes(px, py, hits, p: ti.template(), nc: ti.template()):
    """`detect_lanes`' overlaps and hits after a pass of `collide_lanes` that used `hits`: only
    the robots with hits > 0 (M) moved, and a pair of two robots outside M overlapped before
    the pass (else both would be in M) and still does not, so each real robot's count is the
    count over partners in M, plus, for a robot in M, over its partners outside M (the pair
    test is symmetric: the same d2). The same integers, from |M| partners instead of N."""
    two_r = 2.0 * p.r
    new = ti.Vector([0] * nc)
    real = real_lanes(p, nc)
    outside = ti.Vector([0] * nc)  # real robots outside M
    for i in range(nc):
        outside[i] = ti.select(hits[i] == 0, real[i], 0)
    for j in range(p.n):
        if hits[j] != 0:
            xj = px[j]
            yj = py[j]
            from_outside = 0
            for i in range(nc):
                dx = px[i] - xj
                dy = py[i] - yj
                d2 = dx * dx + dy * dy
                hit = ti.select((i != j) & (d2 < two_r * two_r), 1, 0)
                new[i] += hit * real[i]
                from_outside += hit * outside[i]
            new[j] += from_outside
    n_hits = 0
    for i in range(nc):
        n_hits += new[i]
    return n_hits, new


@ti.func
def keep_lanes(px, py, p: ti.template(), nc: ti.template()):
    """Per lane, the fraction of its forward motion a robot realises this substep: contact_keep
    when another robot's centre is closer than 2r + collision_margin, else 1 (contact friction)."""
    reach = 2.0 * p.r + p.coll_margin
    keep = ti.Vector([1.0] * nc)
    for j in range(p.n):
        xj = px[j]
        yj = py[j]
        for i in range(nc):
            dx = xj - px[i]
            dy = yj - py[i]
            touch = (i != j) & (dx * dx + dy * dy < reach * reach)
            keep[i] = ti.select(touch, p.contact_keep, keep[i])
    return keep


@ti.func
def measure_lanes(px, py, c, sn, x0, y0, p: ti.template(), nc: ti.template()):
    """This period's swarm measures (`measures`; docs/model.md "Behaviour measures") from the
    lanes' state,
    (alignment, cohesion, separation, n_groups, movement); sums over robots run in ascending i,
    pairs in ascending j per robot, as `kernels_general.measure_swarm` does."""
    r2 = msr.NEIGHBOUR_RADIUS * msr.NEIGHBOUR_RADIUS
    sep2 = msr.COLLISION_DISTANCE * msr.COLLISION_DISTANCE
    original = p.measures_original != 0
    nf = ti.cast(p.n, ti.f32)
    xbar = 0.0
    ybar = 0.0
    for i in range(p.n):
        xbar += px[i]
        ybar += py[i]
    xbar /= nf
    ybar /= nf
    zx = ti.Vector([0] * nc)  # original cohesion: robots k with x_k == x_i (i included)
    zy = ti.Vector([0] * nc)
    if original:
        for j in range(p.n):
            xj = px[j]
            yj = py[j]
            for i in range(nc):
                zx[i] += ti.select(px[i] == xj, 1, 0)
                zy[i] += ti.select(py[i] == yj, 1, 0)
    ax = c * 1.0  # alignment: own heading plus those of A_i (a copy)
    ay = sn * 1.0
    na = ti.Vector([0] * nc)
    mx = ti.Vector([0.0] * nc)  # corrected cohesion: sum over M_i of p_j - p_i
    my = ti.Vector([0.0] * nc)
    nm = ti.Vector([0] * nc)
    ux = ti.Vector([0.0] * nc)  # original: sums over M_i of x_j - xbar and of N - zx_j
    uy = ti.Vector([0.0] * nc)
    wx = ti.Vector([0.0] * nc)
    wy = ti.Vector([0.0] * nc)
    ns = ti.Vector([0] * nc)  # collisions
    bits = ti.u32 if ti.static(nc <= 32) else ti.u64  # one bit per robot (N <= MAX_SMALL = 64)
    adj = ti.Vector([bits(0)] * nc)  # bit j: an edge of the n_groups graph
    for j in range(p.n):
        xj = px[j]
        yj = py[j]
        cj = c[j]
        sj = sn[j]
        oxj = xj - xbar
        oyj = yj - ybar
        kx = nf - ti.cast(zx[j], ti.f32)
        ky = nf - ti.cast(zy[j], ti.f32)
        bit = bits(1) << ti.cast(j, bits)
        for i in range(nc):
            dx = xj - px[i]
            dy = yj - py[i]
            d2 = dx * dx + dy * dy
            near = (i != j) & (d2 < r2)
            ax[i] += ti.select(near, cj, 0.0)
            ay[i] += ti.select(near, sj, 0.0)
            na[i] += ti.select(near, 1, 0)
            inm = (d2 > 0.0) & (d2 <= r2)
            mx[i] += ti.select(inm, dx, 0.0)
            my[i] += ti.select(inm, dy, 0.0)
            nm[i] += ti.select(inm, 1, 0)
            ux[i] += ti.select(inm, oxj, 0.0)
            uy[i] += ti.select(inm, oyj, 0.0)
            wx[i] += ti.select(inm, kx, 0.0)
            wy[i] += ti.select(inm, ky, 0.0)
            ns[i] += ti.select((d2 > 0.0) & (d2 <= sep2), 1, 0)
            adj[i] |= ti.select((d2 > 0.0) & (d2 < r2), bit, bits(0))
    al = ti.Vector([0.0] * nc)
    co = ti.Vector([0.0] * nc)
    se = ti.Vector([0.0] * nc)
    mo = ti.Vector([0.0] * nc)
    for i in range(nc):
        al[i] = ti.select(na[i] > 0, ti.sqrt(ax[i] * ax[i] + ay[i] * ay[i]) / (na[i] + 1.0), 0.0)
        inv = 1.0 / ti.cast(ti.max(nm[i], 1), ti.f32)
        ex = mx[i] * inv
        ey = my[i] * inv
        cb = 1.0 - 0.5 * ti.sqrt(ex * ex + ey * ey)
        qx = ti.select(wx[i] > 0.0, nf * ux[i] / ti.max(wx[i], 1.0), 0.0)
        qy = ti.select(wy[i] > 0.0, nf * uy[i] / ti.max(wy[i], 1.0), 0.0)
        ca = 1.0 - 0.5 * ti.sqrt(qx * qx + qy * qy)
        co[i] = ti.select(nm[i] > 0, ti.select(original, ca, cb), 0.0)
        se[i] = ti.select(original, ti.cast(ns[i], ti.f32), ti.select(ns[i] > 0, 1.0, 0.0))
        ddx = px[i] - x0[i]
        ddy = py[i] - y0[i]
        mo[i] = ti.min(1.0, ti.sqrt(ddx * ddx + ddy * ddy) / msr.MOVEMENT_SCALE)
    out = ti.Vector([0.0] * msr.N_SWARM)
    for i in range(p.n):
        out[0] += al[i]
        out[1] += co[i]
        out[2] += se[i]
        out[4] += mo[i]
    # n_groups: grow the component of the lowest unvisited robot until it is closed
    rem = ((bits(1) << ti.cast(p.n - 1, bits)) << bits(1)) - bits(1)  # N bits, N <= 64
    groups = 0
    while rem != bits(0):
        groups += 1
        comp = rem & (~rem + bits(1))
        grown = 1
        while grown:
            new = comp
            for j in range(p.n):
                member = ((comp >> ti.cast(j, bits)) & bits(1)) != bits(0)
                new |= ti.select(member, adj[j], bits(0))
            grown = new != comp
            comp = new
        rem &= ~comp
    out[0] /= nf
    out[1] /= nf
    out[2] /= nf
    out[3] = ti.cast(groups, ti.f32)
    out[4] /= nf
    return out


@ti.func
def rollout_swarm_small(
    s, pos: ti.template(), head: ti.template(), arr: ti.template(),
    grid: ti.template(), fit: ti.template(), mean_field: ti.template(), order: ti.template(),
    collisions: ti.template(), rec_pos: ti.template(), rec_head: ti.template(),
    p: ti.template(), n_periods, t0, record_every, nc: ti.template(), ctl: ti.template(),
    objective: ti.template(), walls: ti.template(), traces: ti.template(), record: ti.template(),
    heading_noise: ti.template(), keys: ti.template(), clock, contact: ti.template(),
    grid2: ti.template(), shift: ti.template(), switch: ti.template(), motion: ti.template(),
    measures: ti.template(), msum: ti.template(), mtrace: ti.template(), rfield: ti.template(),
    origin: ti.template(),
    sensor_noise: ti.template(), failures: ti.template(), fail_period: ti.template(),
    ctrl: ti.template(), n_ctrl: ti.template(), adaptive: ti.template(),
):  # fmt: skip
    # each controller's weights (ws[0] alone when homogeneous), thread-local for the launch
    ws = [ctl.load(s, c, arr) for c in ti.static(range(n_ctrl))]
    cl = ti.Vector([0] * nc)  # each robot's controller (group or adaptive choice)
    if ti.static(n_ctrl > 1):
        for i in range(p.n):
            cl[i] = ctrl[s, i]
    streams = ti.Vector([ti.u32(0)] * nc)  # each robot's noise stream: lane loops touch no ndarray
    fp = ti.Vector([NEVER] * nc)  # each robot's first failed period (padding lanes never fail)
    if ti.static(failures != FAIL_OFF):
        for i in range(p.n):
            fp[i] = fail_period[s, i]
    if ti.static(heading_noise or sensor_noise or adaptive):
        key_lo = keys[s, 0]
        key_hi = keys[s, 1]
        for i in range(nc):
            streams[i] = noise.stream(key_lo, key_hi, i)
    px = ti.Vector([0.0] * nc)
    py = ti.Vector([0.0] * nc)
    th = ti.Vector([0.0] * nc)
    for i in range(p.n):
        px[i] = pos[s, i][0]
        py[i] = pos[s, i][1]
        th[i] = head[s, i]
    x0 = ti.Vector([0.0] * nc)  # measures: p_i(0), each robot's field sum, the launch's sums
    y0 = ti.Vector([0.0] * nc)
    g_acc = ti.Vector([0.0] * nc)
    m_acc = ti.Vector([0.0] * msr.SUMS)
    if ti.static(measures or objective.has_robot):
        for i in range(p.n):
            x0[i] = origin[s, i][0]
            y0[i] = origin[s, i][1]
    f_sum = 0.0
    for k in range(n_periods):
        c = ti.Vector([0.0] * nc)
        sn = ti.Vector([0.0] * nc)
        for i in range(nc):
            si, ci = sincos(th[i])
            sn[i] = si
            c[i] = ci
        hk = ti.Vector([ti.u32(0)] * nc)  # the lanes' step keys of this period's sensor noise
        if ti.static(sensor_noise):
            for i in range(nc):
                hk[i] = noise.at_step(streams[i], clock + k)
        failed = ti.Vector([0] * nc)
        if ti.static(failures != FAIL_OFF):
            for i in range(nc):
                failed[i] = ti.select(clock + k >= fp[i], 1, 0)
        sx, sy, second = field_state(shift, k, clock + k, p, switch, motion)
        xs, g, phi, close, keep = sense_lanes(
            px, py, th, c, sn, ti.static(field_view(grid, grid2, sx, sy, second, switch, motion)),
            p, nc, traces, hk, failed, sensor_noise, failures, contact,
        )  # fmt: skip
        if ti.static(adaptive):
            redraw, idx = redraws(clock + k, p)
            if redraw:
                for i in range(nc):
                    cl[i] = adaptive_choice(g[i], streams[i], idx, p)
        vb = ti.Vector([0.0] * nc)
        wb = ti.Vector([0.0] * nc)
        if ti.static(n_ctrl == 1):
            vb, wb = act_lanes(xs, ws[0], ctl, arr, s, p, nc)
        else:
            vb, wb = act_lanes_groups(xs, cl, ws, ctl, arr, s, p, nc, n_ctrl)
        if ti.static(failures == FAIL_STOP):
            for i in range(nc):  # motors dead: it stands, an obstacle still seen
                vb[i] = ti.select(failed[i] != 0, 0.0, vb[i])
                wb[i] = ti.select(failed[i] != 0, 0.0, wb[i])
        g_sum = 0.0  # ascending i, as kernels_general.rollout
        phi_sum = 0.0
        n_close = 0
        n_work = 0
        r_sum = 0.0  # the task's per-robot terms (`tasks`), summed as g_sum
        centroid = ti.math.vec2(0.0, 0.0)
        if ti.static(objective.has_robot):
            for i in range(p.n):
                centroid += ti.math.vec2(px[i], py[i])
            centroid /= p.n
        for i in range(p.n):
            rt = 0.0
            if ti.static(objective.has_robot):
                inputs = vec9(0.0)
                for m in ti.static(range(N_INPUTS)):
                    inputs[m] = xs[m, i]
                rt = objective.robot(RobotView(
                    pos=ti.math.vec2(px[i], py[i]), heading=th[i], field=g[i] / p.field_max,
                    inputs=inputs, start=ti.math.vec2(x0[i], y0[i]), centroid=centroid, n=p.n,
                    arena=p.L))  # fmt: skip
            g_sum, r_sum, n_work = tally(g_sum, r_sum, n_work, g[i], rt, failed[i] != 0, p,
                                         failures)  # fmt: skip
            if ti.static(traces):
                phi_sum += phi[i]
                n_close += close[i]
        mv = ti.Vector([0.0] * msr.N_SWARM)
        if ti.static(measures):
            mv = measure_lanes(px, py, c, sn, x0, y0, p, nc)
        f_k = period_fitness(g_sum, r_sum, n_work, mv, p, failures, objective)
        f_sum += f_k
        m_acc = record_period(s, k, f_k, phi_sum, n_close, mv, m_acc, mean_field, order,
                              collisions, mtrace, p, traces, measures)  # fmt: skip
        if ti.static(measures):
            for i in range(nc):
                g_acc[i] += g[i]
        if ti.static(record):
            if (t0 + k) % record_every == 0:
                r = k // record_every
                for i in range(p.n):
                    rec_pos[s, r, i] = ti.math.vec2(px[i], py[i])
                    rec_head[s, r, i] = th[i]
        fresh = 1  # keep holds `keep_lanes` of the positions this substep starts from
        for sub in range(p.substeps):
            step = ti.cast((clock + k) * p.substeps + sub, ti.u32)
            if ti.static(contact):
                if fresh == 0:
                    keep = keep_lanes(px, py, p, nc)
            dts = splat(p.dt, nc)  # settings as lane arrays (`sense_lanes` says why)
            hs = splat(p.heading_step, nc)
            for i in range(nc):
                sm, cm = sincos(th[i] + wb[i] * dts[i] * 0.5)  # midpoint heading
                v = vb[i]
                if ti.static(contact):
                    v *= keep[i]
                px[i] += v * dts[i] * cm
                py[i] += v * dts[i] * sm
                th_new = th[i] + wb[i] * dts[i]
                if ti.static(heading_noise):  # integer hashing only: the lanes still vectorise
                    z = noise.normal(streams[i], step, noise.CHANNEL_HEADING)
                    if ti.static(failures == FAIL_STOP):
                        z = ti.select(failed[i] != 0, 0.0, z)  # a stopped robot does not slip
                    th_new += hs[i] * z
                th[i] = wrap(th_new)
            fresh = 0
            hits = ti.Vector([0] * nc)
            for _pass in range(p.iterations):
                # the overlap test first: most passes find none, and then the displacements'
                # sqrt and division are not needed, and the first test's contact flags are
                # those of the next substep (positions no longer move, walls aside); from
                # REDETECT_LANES lanes, a later pass tests again only the pairs with a robot
                # that moved (then the next substep's contact test runs on its own)
                n_hits = 0
                if ti.static(nc >= REDETECT_LANES):
                    if _pass == 0:
                        n_hits, hits, fresh, keep = first_test(px, py, fresh, keep, p, nc,
                                                               contact)  # fmt: skip
                    else:
                        n_hits, hits = redetect_lanes(px, py, hits, p, nc)
                else:  # small swarms: every pass tests every pair (fewer pairs to save)
                    n_hits, hits, fresh, keep = first_test(px, py, fresh, keep, p, nc, contact)
                if n_hits == 0:
                    break  # nothing moves, so the remaining passes would change nothing
                dx, dy = collide_lanes(px, py, hits, p, nc)
                for i in range(nc):
                    px[i] += dx[i]
                    py[i] += dy[i]
            if ti.static(walls):
                moved = 0  # whether the walls moved a robot: only contact's flags care
                for i in range(nc):
                    cx = ti.math.clamp(px[i], p.r, p.L - p.r)
                    cy = ti.math.clamp(py[i], p.r, p.L - p.r)
                    if ti.static(contact):
                        moved |= ti.select((i < p.n) & ((cx != px[i]) | (cy != py[i])), 1, 0)
                    px[i] = cx
                    py[i] = cy
                if moved != 0:
                    fresh = 0
    for i in range(p.n):
        pos[s, i] = ti.math.vec2(px[i], py[i])
        head[s, i] = th[i]
        if ti.static(adaptive):
            ctrl[s, i] = cl[i]
    fit[s] = f_sum
    if ti.static(measures):
        for q in ti.static(range(msr.SUMS)):
            msum[s, q] = m_acc[q]
        for i in range(p.n):
            rfield[s, i] = g_acc[i]


@ti.kernel
def rollout_small(
    pos: Vec2Array2D,
    head: F32Array2D,
    cparams: F32Array3D,
    cstate: F32Array3D,
    cio: F32Array3D,
    grid: F32Array2D,
    fit: F32Array1D,
    mean_field: F32Array2D,
    order: F32Array2D,
    collisions: I32Array2D,
    rec_pos: Vec2Array3D,
    rec_head: F32Array3D,
    p: Params,
    n_periods: ti.i32,
    t0: ti.i32,
    record_every: ti.i32,
    tasks: ti.i32,
    nc: ti.template(),
    ctl: ti.template(),
    objective: ti.template(),
    walls: ti.template(),
    traces: ti.template(),
    record: ti.template(),
    heading_noise: ti.template(),
    keys: U32Array2D,
    clock: ti.i32,
    contact: ti.template(),
    grid2: F32Array2D,
    shift: F32Array2D,
    switch: ti.template(),
    motion: ti.template(),
    measures: ti.template(),
    msum: F32Array2D,
    mtrace: F32Array3D,
    rfield: F32Array2D,
    origin: Vec2Array2D,
    sensor_noise: ti.template(),
    failures: ti.template(),
    fail_period: I32Array2D,
    ctrl: I32Array2D,
    n_ctrl: ti.template(),
    adaptive: ti.template(),
):
    """`kernels_general.rollout` for N <= nc <= MAX_SMALL (same arguments, less the scratch arrays);
    tasks as there (`kernels_common.task_swarms`)."""
    ti.loop_config(block_dim=32)
    for task in range(tasks):
        first, last = task_swarms(task, pos.shape[0], tasks)
        for s in range(first, last):
            rollout_swarm_small(s, pos, head, (cparams, cstate, cio), grid, fit, mean_field,
                                order, collisions, rec_pos, rec_head, p, n_periods, t0,
                                record_every, nc, ctl, objective, walls, traces, record,
                                heading_noise, keys,
                                clock, contact, grid2, shift, switch, motion, measures,
                                msum, mtrace, rfield, origin, sensor_noise, failures,
                                fail_period, ctrl, n_ctrl, adaptive)  # fmt: skip


def run(arrays: SwarmArrays, lane_width: int, p, launch: Launch, flags: Flags) -> None:
    """`rollout_small` with its arguments grouped (as `kernels_general.run`)."""
    rollout_small(
        arrays.pos, arrays.head, arrays.params, arrays.state, arrays.io, arrays.grid, launch.fit,
        launch.mean_field, launch.order, launch.collisions, launch.rec_pos, launch.rec_head, p,
        launch.n_periods, launch.t0, launch.record_every, launch.tasks, lane_width,
        flags.controller, flags.task,
        flags.walls, flags.traces, flags.record, flags.heading_noise, launch.noise_keys,
        launch.clock, flags.contact_friction, arrays.grid2, launch.field_shift, flags.field_switch,
        flags.field_motion, flags.measures, launch.measure_sums, launch.measure_traces,
        launch.robot_field, launch.origin, flags.sensor_noise, flags.failures, launch.fail_period,
        arrays.ctrl, flags.n_controllers, flags.adaptive,
    )  # fmt: skip
