"""Tiles of SIMD lanes for large swarms: the general kernel's sensing, controller and motion
phases with the robots in lanes (docs/model.md §2–4, "Large swarms: tiles of lanes").

`kernels_general.rollout` with `tiles` on calls these in place of its per-robot loops; the
swarm's state stays in its ndarrays (batch first, (S, N)), and everything else (the neighbour
grid, the collision passes, the contact test, walls, measures, records) is the general
kernel's own code. A tile is up to TILE robots loaded into thread-local lane arrays; each
phase is a constant-trip loop over its lanes that reads no ndarray, so LLVM vectorises it as
in `kernels_lanes` (loads into the lanes and stores out of them are loops of their own).

- Sensing and acting (`sense_act`): a tile holds robots of one grid cell (those of a bucket
  that share the cell of its first robot, at most TILE), so that every lane's candidates are
  the same robots: those of the 3 x 3 cells around it, which the loop visits once each as
  scalars while the lanes test them. Nearest neighbours take the lower index on ties whatever
  the visiting order (the tie test of `neighbours.see`), so the inputs are the general
  kernel's up to rounding (sin/cos are `fastmath` polynomials there as in the lanes kernel).
  The controller then acts on the tile's (9, TILE) inputs; per-robot results go to ndarrays,
  and the swarm's sums run in ascending robot order afterwards, as in the general kernel.
- Motion (`integrate`): tiles of consecutive robots.

No `from __future__ import annotations` here: Taichi reads the annotations.
"""

import taichi as ti

from ..config import N_INPUTS
from . import noise
from .fastmath import sincos
from .kernels_common import (
    FAIL_BLIND,
    FAIL_DARK,
    FAIL_STOP,
    PI,
    adaptive_choice,
    drive,
    field_at,
    redraws,
    sense_radius,
    wrap,
)  # fmt: skip
from .kernels_lanes import scaled_readings, splat
from .neighbours import buckets_side, cell_of, cell_side, quadrant_masks, span
from .tasks import RobotView, vec9

TILE = 8  # lanes per tile: a cell of the sensing grid holds about 6 robots at spawn density
# (the kernels take the width as a template argument, Flags.tiles: results do not depend on it)
T_G, T_R, T_PHI, T_CLOSE, T_COS, T_SIN, T_X = range(7)  # the per-robot scratch's columns:
N_TERMS = T_X + N_INPUTS  # ... and from T_X on the 9 inputs


@ti.func
def headings(s, head: ti.template(), terms: ti.template(), n, nt: ti.template()):
    """terms[s, i, T_COS], terms[s, i, T_SIN] = cos, sin of every robot's heading (`fastmath`),
    in tiles of consecutive robots: each tile's own rotation and, with traces, each
    candidate's heading in `sense`."""
    for t in range((n + nt - 1) // nt):
        i0 = t * nt
        th = ti.Vector([0.0] * nt)
        for lane in range(nt):
            th[lane] = head[s, ti.min(i0 + lane, n - 1)]
        c = ti.Vector([0.0] * nt)
        sn = ti.Vector([0.0] * nt)
        for lane in range(nt):
            si, ci = sincos(th[lane])
            c[lane] = ci
            sn[lane] = si
        for lane in range(ti.min(nt, n - i0)):
            terms[s, i0 + lane, T_COS] = c[lane]
            terms[s, i0 + lane, T_SIN] = sn[lane]


@ti.func
def act_tile(xs, cl, idx, m, ws: ti.template(), ctl: ti.template(), arr: ti.template(), s,
             p: ti.template(), n_ctrl: ti.template(), nt: ti.template()):  # fmt: skip
    """The controller of each lane (weights ws[0], or ws[cl[lane]] with groups) and the drive
    model -> (v_b, omega_b) (nt,) each; lane < m are robots idx[lane]. A per-robot controller runs
    over the real lanes only (it indexes ndarrays by robot); a lane-wise one over every lane,
    each group's where some real lane runs it."""
    vb = ti.Vector([0.0] * nt)
    wb = ti.Vector([0.0] * nt)
    if ti.static(ctl.per_robot):
        for lane in range(m):
            cmd = ti.math.vec2(0.0, 0.0)
            if ti.static(n_ctrl == 1):
                cmd = ctl.act(ws[0], xs, lane, s, idx[lane], arr, p)
            else:
                for c in ti.static(range(n_ctrl)):
                    if cl[lane] == c:
                        cmd = ctl.act(ws[c], xs, lane, s, idx[lane], arr, p)
            vw = drive(cmd, p)
            vb[lane] = vw[0]
            wb[lane] = vw[1]
    elif ti.static(n_ctrl == 1):
        for lane in range(nt):
            vw = drive(ctl.act(ws[0], xs, lane, s, idx[lane], arr, p), p)
            vb[lane] = vw[0]
            wb[lane] = vw[1]
    else:
        for c in ti.static(range(n_ctrl)):
            used = 0
            for lane in range(m):
                used |= ti.select(cl[lane] == c, 1, 0)
            if used:
                for lane in range(nt):
                    vw = drive(ctl.act(ws[c], xs, lane, s, idx[lane], arr, p), p)
                    vb[lane] = ti.select(cl[lane] == c, vw[0], vb[lane])
                    wb[lane] = ti.select(cl[lane] == c, vw[1], wb[lane])
    return vb, wb


@ti.func
def sense(s, pos: ti.template(), head: ti.template(), grid: ti.template(),
          terms: ti.template(), p: ti.template(), cell_start: ti.template(),
          cell_items: ti.template(), period, centroid, origin: ti.template(),
          rfield: ti.template(), ctrl: ti.template(), keys: ti.template(),
          fail_period: ti.template(), objective: ti.template(), traces: ti.template(),
          measures: ti.template(), sensor_noise: ti.template(), failures: ti.template(),
          adaptive: ti.template(), nt: ti.template()):  # fmt: skip
    """Every robot's sensing (docs/model.md §3), tile by tile over the grid that
    `neighbours.build` made with cells of side cell_side(sense_radius(p)): terms[s, i, T_X + m]
    = its 9 inputs (sensor noise included), terms[s, i, T_G / T_R / T_PHI / T_CLOSE] = G(p_i),
    the task's robot term, phi_i and the count of robots j > i closer than 2r + margin (the
    last two with traces), which the caller sums in ascending i; terms' T_COS / T_SIN columns
    hold the headings' cos and sin (`headings`). Also, as the general kernel: rfield += G with
    measures, ctrl[s, i] = the adaptive choice at its re-draw periods. `act` follows."""
    range2 = p.sensor_range * p.sensor_range
    coll2 = (2.0 * p.r + p.coll_margin) * (2.0 * p.r + p.coll_margin)
    radius = sense_radius(p)  # the farthest a candidate can matter
    h = cell_side(radius)  # the grid's cells, as the general kernel builds them
    big = range2 + 1.0
    k = buckets_side(cell_start)
    key_lo = keys[s, 0]
    key_hi = keys[s, 1]
    redraw = False
    ridx = 0
    if ti.static(adaptive):
        redraw, ridx = redraws(period, p)
    for b in range(k * k):
        t = cell_start[s, b]
        end = cell_start[s, b + 1]
        while t < end:
            # a tile: the bucket's next robots in the cell of the first (a bucket may also
            # hold robots of far cells that alias onto it), at most nt
            cx, cy = cell_of(pos[s, cell_items[s, t]], h)
            idx = ti.Vector([-1] * nt)  # the lanes' robots; -1: padding
            px = ti.Vector([0.0] * nt)
            py = ti.Vector([0.0] * nt)
            th = ti.Vector([0.0] * nt)
            c = ti.Vector([0.0] * nt)
            sn = ti.Vector([0.0] * nt)
            m = 0
            while m < nt and t < end:
                i = cell_items[s, t]
                q = pos[s, i]
                qx, qy = cell_of(q, h)
                if qx != cx or qy != cy:
                    break
                idx[m] = i
                px[m] = q.x
                py[m] = q.y
                th[m] = head[s, i]
                c[m] = terms[s, i, T_COS]
                sn[m] = terms[s, i, T_SIN]
                m += 1
                t += 1
            # the tile's bounding box: a candidate farther than `radius` from it touches no
            # lane (a third of the 3 x 3 cells' robots at spawn density)
            bx0 = px[0]
            bx1 = px[0]
            by0 = py[0]
            by1 = py[0]
            for lane in range(1, m):
                bx0 = ti.min(bx0, px[lane])
                bx1 = ti.max(bx1, px[lane])
                by0 = ti.min(by0, py[lane])
                by1 = ti.max(by1, py[lane])
            reach2 = (radius * 1.001 + 1e-4) ** 2  # room for the box test's own rounding
            failed = ti.Vector([0] * nt)
            if ti.static(failures == FAIL_BLIND):
                for lane in range(m):
                    failed[lane] = ti.select(fail_period[s, idx[lane]] <= period, 1, 0)
            bd = ti.Matrix([[big] * nt] * 4)  # (quadrant, lane) squared distance of the nearest
            bj = ti.Matrix([[-1] * nt] * 4)  # and its index, -1 for none
            # ... its heading (with traces also its cos and sin), taken with it: gathering
            # them by index afterwards loads every lane's value one by one
            hj = ti.Matrix([[0.0] * nt] * 4)
            hc = ti.Matrix([[0.0] * nt] * (4 if ti.static(traces) else 1))
            hs = ti.Matrix([[0.0] * nt] * (4 if ti.static(traces) else 1))
            close = ti.Vector([0] * nt)
            ox = ti.Vector([0.0] * nt)  # order sums over every robot closer than order_radius
            oy = ti.Vector([0.0] * nt)
            on = ti.Vector([0] * nt)
            for row in range(3):
                for part in range(2):
                    b0, b1 = span(cx, cy, row, part, k)
                    for u in range(cell_start[s, b0], cell_start[s, b1]):
                        j = cell_items[s, u]
                        pj = pos[s, j]
                        xj = pj.x
                        yj = pj.y
                        ex = ti.max(ti.max(bx0 - xj, xj - bx1), 0.0)
                        ey = ti.max(ti.max(by0 - yj, yj - by1), 0.0)
                        if ex * ex + ey * ey > reach2:
                            continue
                        hh = head[s, j]
                        cj = 0.0
                        sj = 0.0
                        if ti.static(traces):
                            cj = terms[s, j, T_COS]
                            sj = terms[s, j, T_SIN]
                        visible = True
                        if ti.static(failures == FAIL_DARK):
                            visible = fail_period[s, j] > period  # a dark robot is not sensed
                        for lane in range(nt):
                            dx = xj - px[lane]
                            dy = yj - py[lane]
                            d2 = dx * dx + dy * dy
                            lx = dx * c[lane] + dy * sn[lane]
                            ly = dy * c[lane] - dx * sn[lane]
                            other = idx[lane] != j
                            ok = other & (d2 > 0.0) & (d2 <= range2)
                            if ti.static(failures == FAIL_DARK):
                                ok = ok & visible
                            # out of range: `big`, which no quadrant takes (bd is big only
                            # while bj is -1, and j > -1)
                            d2k = ti.select(ok, d2, big)
                            qm = quadrant_masks(lx, ly)
                            for qq in ti.static(range(4)):
                                # nearest by (d^2, j): ties to the lower index in any order
                                better = (d2k < bd[qq, lane]) | ((d2k == bd[qq, lane])
                                                                & (j < bj[qq, lane]))  # fmt: skip
                                take = qm[qq] & better
                                bd[qq, lane] = ti.select(take, d2k, bd[qq, lane])
                                bj[qq, lane] = ti.select(take, j, bj[qq, lane])
                                hj[qq, lane] = ti.select(take, hh, hj[qq, lane])
                                if ti.static(traces):
                                    hc[qq, lane] = ti.select(take, cj, hc[qq, lane])
                                    hs[qq, lane] = ti.select(take, sj, hs[qq, lane])
                            if ti.static(traces):
                                close[lane] += ti.select((j > idx[lane]) & (d2 < coll2), 1, 0)
                                inside = other & (d2 < p.order_r2)
                                ox[lane] += ti.select(inside, cj, 0.0)
                                oy[lane] += ti.select(inside, sj, 0.0)
                                on[lane] += ti.select(inside, 1, 0)
            g = ti.Vector([0.0] * nt)
            for lane in range(nt):
                g[lane] = field_at(grid, px[lane], py[lane], p)
            xs = ti.Matrix([[0.0] * nt] * N_INPUTS)  # (input, lane)
            phi = ti.Vector([0.0] * nt)
            for lane in range(nt):
                cxs = c[lane]
                sys_ = sn[lane]
                seen = 0
                for qq in ti.static(range(4)):
                    found = bj[qq, lane] >= 0
                    if ti.static(sensor_noise or failures == FAIL_BLIND):
                        sensed = found
                        if ti.static(failures == FAIL_BLIND):
                            sensed = found & (failed[lane] == 0)  # a blind robot reads empty
                        # raw readings (m, rad) here; `noisy_reading_of` and the scaling follow
                        xs[qq, lane] = ti.select(sensed, ti.sqrt(bd[qq, lane]), p.sensor_range)
                        xs[4 + qq, lane] = ti.select(sensed, wrap(hj[qq, lane] - th[lane]), 0.0)
                    else:
                        xs[qq, lane] = ti.select(
                            found, 2.0 * ti.sqrt(bd[qq, lane]) / p.sensor_range - 1.0, 1.0
                        )
                        xs[4 + qq, lane] = ti.select(found, wrap(hj[qq, lane] - th[lane]) / PI,
                                                     0.0)  # fmt: skip
                    if ti.static(traces):
                        cxs += ti.select(found, hc[qq, lane], 0.0)
                        sys_ += ti.select(found, hs[qq, lane], 0.0)
                        seen += ti.select(found, 1, 0)
                xs[8, lane] = g[lane] / p.field_half - 1.0
                if ti.static(traces):
                    every = p.order_all != 0  # docs/model.md §3: every robot within order_radius
                    cxs = ti.select(every, c[lane] + ox[lane], cxs)
                    sys_ = ti.select(every, sn[lane] + oy[lane], sys_)
                    seen = ti.select(every, on[lane], seen)
                    phi[lane] = ti.select(seen > 0, ti.sqrt(cxs * cxs + sys_ * sys_) / (seen + 1.0),
                                          0.0)  # fmt: skip
            if ti.static(sensor_noise or failures == FAIL_BLIND):
                hk = ti.Vector([ti.u32(0)] * nt)  # the lanes' step keys of the sensor noise
                if ti.static(sensor_noise):
                    for lane in range(nt):
                        hk[lane] = noise.at_step(noise.stream(key_lo, key_hi, idx[lane]), period)
                xs = scaled_readings(xs, g, hk, p, nt, sensor_noise)
            if ti.static(adaptive):
                if redraw:
                    for lane in range(m):
                        i = idx[lane]
                        ctrl[s, i] = adaptive_choice(g[lane], noise.stream(key_lo, key_hi, i),
                                                     ridx, p)  # fmt: skip
            for lane in range(m):  # the lanes' results, robot by robot
                i = idx[lane]
                for mm in ti.static(range(N_INPUTS)):
                    terms[s, i, T_X + mm] = xs[mm, lane]
                rt = 0.0
                if ti.static(objective.has_robot):
                    inputs = vec9(0.0)
                    for mm in ti.static(range(N_INPUTS)):
                        inputs[mm] = xs[mm, lane]
                    rt = objective.robot(RobotView(
                        pos=ti.math.vec2(px[lane], py[lane]), heading=th[lane],
                        field=g[lane] / p.field_max, inputs=inputs, start=origin[s, i],
                        centroid=centroid, n=p.n, arena=p.L))  # fmt: skip
                terms[s, i, T_G] = g[lane]
                terms[s, i, T_R] = rt
                terms[s, i, T_PHI] = phi[lane]
                terms[s, i, T_CLOSE] = ti.cast(close[lane], ti.f32)
                if ti.static(measures):
                    rfield[s, i] += g[lane]


@ti.func
def act(s, terms: ti.template(), cmd: ti.template(), ctrl: ti.template(), ws: ti.template(),
        ctl: ti.template(), arr: ti.template(), p: ti.template(), fail_period: ti.template(),
        period, failures: ti.template(), n_ctrl: ti.template(), nt: ti.template()):  # fmt: skip
    """Every robot's command from the inputs `sense` left in terms: cmd[s, i] = (v_b, omega_b)
    (zero for a stopped robot), the controller ctrl[s, i] with groups. In tiles of consecutive
    robots, every lane filled but the last tile's (a cell's tile fills about 5 of 8)."""
    n = p.n
    for t in range((n + nt - 1) // nt):
        i0 = t * nt
        m = ti.min(nt, n - i0)
        idx = ti.Vector([0] * nt)
        xs = ti.Matrix([[0.0] * nt] * N_INPUTS)  # (input, lane)
        cl = ti.Vector([0] * nt)
        for lane in range(nt):
            i = ti.min(i0 + lane, n - 1)  # padding lanes repeat the last robot's inputs
            idx[lane] = i
            for mm in ti.static(range(N_INPUTS)):
                xs[mm, lane] = terms[s, i, T_X + mm]
            if ti.static(n_ctrl > 1):
                cl[lane] = ctrl[s, i]
        vb, wb = act_tile(xs, cl, idx, m, ws, ctl, arr, s, p, n_ctrl, nt)
        for lane in range(m):
            v = vb[lane]
            om = wb[lane]
            if ti.static(failures == FAIL_STOP):
                if fail_period[s, i0 + lane] <= period:
                    v = 0.0  # motors dead
                    om = 0.0
            cmd[s, i0 + lane] = ti.math.vec2(v, om)


@ti.func
def integrate(s, pos: ti.template(), head: ti.template(), cmd: ti.template(),
              disp: ti.template(), p: ti.template(), heading_noise: ti.template(),
              keys: ti.template(), step, contact: ti.template(), failures: ti.template(),
              fail_period: ti.template(), period, nt: ti.template()):  # fmt: skip
    """The midpoint step of every robot (docs/model.md §2; `kernels_general.substep`'s motion)
    in tiles of consecutive robots: the commands cmd[s, i], with contact the fractions
    disp[s, i][0] of contact friction's test, heading noise keyed as there."""
    n = p.n
    key_lo = keys[s, 0]
    key_hi = keys[s, 1]
    dts = splat(p.dt, nt)  # settings as lane arrays (`kernels_lanes.sense_lanes` says why)
    hsteps = splat(p.heading_step, nt)
    for t in range((n + nt - 1) // nt):
        i0 = t * nt
        px = ti.Vector([0.0] * nt)
        py = ti.Vector([0.0] * nt)
        th = ti.Vector([0.0] * nt)
        vb = ti.Vector([0.0] * nt)
        wb = ti.Vector([0.0] * nt)
        stopped = ti.Vector([0] * nt)
        for lane in range(nt):
            i = ti.min(i0 + lane, n - 1)  # padding lanes repeat the last robot
            q = pos[s, i]
            px[lane] = q.x
            py[lane] = q.y
            th[lane] = head[s, i]
            vb[lane] = cmd[s, i][0]
            if ti.static(contact):
                vb[lane] *= disp[s, i][0]
            wb[lane] = cmd[s, i][1]
            if ti.static(failures == FAIL_STOP):
                stopped[lane] = ti.select(fail_period[s, i] <= period, 1, 0)
        for lane in range(nt):
            sm, cm = sincos(th[lane] + wb[lane] * dts[lane] * 0.5)  # midpoint heading
            px[lane] += vb[lane] * dts[lane] * cm
            py[lane] += vb[lane] * dts[lane] * sm
            th_new = th[lane] + wb[lane] * dts[lane]
            if ti.static(heading_noise):  # integer hashing only: the lanes still vectorise
                rs = noise.stream(key_lo, key_hi, i0 + lane)
                z = noise.normal(rs, step, noise.CHANNEL_HEADING)
                if ti.static(failures == FAIL_STOP):
                    z = ti.select(stopped[lane] != 0, 0.0, z)  # a stopped robot does not slip
                th_new += hsteps[lane] * z
            th[lane] = wrap(th_new)
        for lane in range(ti.min(nt, n - i0)):
            pos[s, i0 + lane] = ti.math.vec2(px[lane], py[lane])
            head[s, i0 + lane] = th[lane]
