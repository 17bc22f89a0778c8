"""The general rollout kernel, any swarm size, all pairs or the neighbour grid: one controller
period is sense, record, act, move (docs/model.md §2–4).

One thread per swarm: the outermost loop runs in parallel over tasks that each own a range of
swarms, and a task steps each of its swarms through a whole chunk of periods, so a chunk is one
kernel launch and every write goes to the task's own swarms (no atomics, results independent of
the thread count). No `from __future__ import annotations` here: Taichi reads the annotations.

All arrays are Taichi ndarrays, batch dimension first: positions (S, N) of vec2 [m], headings
(S, N) [rad], the controllers' arrays (`kernels_common.SwarmArrays`; the controller itself is a
template argument, `controllers.base`), field grid (n, n) [j, i]. Model constants arrive in
a `kernels_common.Params` struct. With `use_grid`,
sensing, the collision passes and contact friction's test find partners through `neighbours`
(a uniform grid) instead of all pairs, with the same results.
"""

import taichi as ti

from ..config import N_INPUTS
from . import kernels_tiles, neighbours, noise
from . import measures as msr
from .kernels_common import (
    CELL_ITEMS,
    CELL_START,
    COINCIDENT,
    FAIL_BLIND,
    FAIL_DARK,
    FAIL_OFF,
    FAIL_STOP,
    PI,
    REF,
    ROBOT_CELL,
    F32Array1D,
    F32Array2D,
    F32Array3D,
    Flags,
    GridScratch,
    I32Array2D,
    I32Array3D,
    Launch,
    Params,
    SwarmArrays,
    U32Array2D,
    Vec2Array2D,
    Vec2Array3D,
    adaptive_choice,
    col9,
    drive,
    field_at,
    field_state,
    field_view,
    noisy_reading,
    period_fitness,
    record_period,
    redraws,
    sense_radius,
    tally,
    task_swarms,
    wrap,
)
from .tasks import RobotView, vec9


@ti.func
def sense(s, i, pos: ti.template(), head: ti.template(), grid: ti.template(), p: ti.template(),
          traces: ti.template(), use_grid: ti.template(), cells: ti.template(),
          sensor_noise: ti.template(), failures: ti.template(), keys: ti.template(),
          fail_period: ti.template(), period):  # fmt: skip
    """Robot i's inputs and record terms from the current state.

    Returns a 12-vector: the 9 inputs s of docs/model.md §3, then G(p_i), phi_i and the number of
    robots j > i closer than 2r + margin (so summing over i counts each pair once); the last two
    only with traces. Quadrants are tested in the robot's frame, (lx, ly) = R(-theta) d, which
    is the bearing test of docs/model.md §3 without an atan2 per pair: beta in [-pi/4, pi/4) is
    -lx <= ly < lx, and so on round the circle, each edge going to the quadrant it opens
    (`neighbours.see`). use_grid: candidates from the grid `neighbours.build` made in
    cells = (cell_start, cell_items, ...) with cells of side
    neighbours.cell_side(sense_radius(p)); otherwise all robots. sensor_noise: the inputs
    are the readings of `noisy_reading` at (keys[s], robot i, period) (G stays true);
    failures: robots with fail_period[s, j] <= period have failed, and are not seen (dark) or
    see nothing (blind).
    """
    pi = pos[s, i]
    th = head[s, i]
    c = ti.cos(th)
    sn = ti.sin(th)
    best_d2, best_j, n_close, acc = neighbours.nearest(
        s, i, pos, head, p.n, c, sn, p.sensor_range, 2.0 * p.r + p.coll_margin, p.order_r2,
        traces, use_grid, neighbours.cell_side(sense_radius(p)), cells[CELL_START],
        cells[CELL_ITEMS], ti.static(failures == FAIL_DARK), fail_period, period,
    )  # fmt: skip
    dv = ti.Vector([0.0, 0.0, 0.0, 0.0])  # raw readings (m, rad) for the sensor noise
    hv = ti.Vector([0.0, 0.0, 0.0, 0.0])
    out = ti.Vector.zero(ti.f32, 12)
    g = field_at(grid, pi.x, pi.y, p)
    cx = c
    sy = sn
    seen = 0
    for qq in ti.static(range(4)):
        dq = p.sensor_range
        hq = 0.0
        if best_j[qq] >= 0:
            dq = ti.sqrt(best_d2[qq])
            thj = head[s, best_j[qq]]
            hq = wrap(thj - th)
            if ti.static(traces):
                cx += ti.cos(thj)
                sy += ti.sin(thj)
            seen += 1
        if ti.static(failures == FAIL_BLIND):
            if fail_period[s, i] <= period:  # a blind robot's quadrants read empty
                dq = p.sensor_range
                hq = 0.0
        out[qq] = 2.0 * dq / p.sensor_range - 1.0  # d - 1 at the default 2 m range
        out[4 + qq] = hq / PI
        dv[qq] = dq
        hv[qq] = hq
    out[8] = g / p.field_half - 1.0
    if ti.static(sensor_noise):
        hk = noise.at_step(noise.stream(keys[s, 0], keys[s, 1], i), period)
        dn, hn, gn = noisy_reading(hk, dv, hv, g, p)
        for qq in ti.static(range(4)):
            out[qq] = 2.0 * dn[qq] / p.sensor_range - 1.0
            out[4 + qq] = hn[qq] / PI
        out[8] = gn / p.field_half - 1.0
    out[9] = g
    if ti.static(traces):
        if p.order_all:  # every robot closer than order_radius (docs/model.md §3)
            cx = c + acc[0]
            sy = sn + acc[1]
            seen = ti.cast(acc[2], ti.i32)
        if seen > 0:
            out[10] = ti.sqrt(cx * cx + sy * sy) / (seen + 1.0)
    out[11] = ti.cast(n_close, ti.f32)
    return out


@ti.func
def substep(s, pos: ti.template(), head: ti.template(), cmd: ti.template(),
            disp: ti.template(), p: ti.template(), walls: ti.template(),
            use_grid: ti.template(), cells: ti.template(), heading_noise: ti.template(),
            keys: ti.template(), step, contact: ti.template(), failures: ti.template(),
            fail_period: ti.template(), period, tiles: ti.template()):  # fmt: skip
    """Midpoint integration, Jacobi collision passes, then walls (docs/model.md §2).

    use_grid: each pass is `neighbours.collision_pass`, over neighbour lists kept in
    cells = (cell_start, cell_items, robot_cell, near, ref); it gives the same sums bit for bit.
    heading_noise: each heading also takes a step heading_step * z, z the deviate of
    (keys[s], robot, step = substeps since reset, heading channel) (`noise`). contact: a robot
    touching another at the substep's start (centres < 2r + collision_margin) realises
    contact_keep of its forward motion; the fractions go through disp, free here. The test
    runs over all pairs, or with use_grid over the collision passes' neighbour lists or the
    grid (`neighbours.contact_test`: the same flags, it never misses a pair within reach).
    A stopped robot (failures = FAIL_STOP, fail_period[s, i] <= period) takes no heading step
    either (its command is already zero). tiles > 0: the motion in tiles of that many SIMD
    lanes (`kernels_tiles.integrate`)."""
    if ti.static(contact):
        reach2 = (2.0 * p.r + p.coll_margin) ** 2
        if ti.static(use_grid):
            neighbours.contact_test(s, pos, disp, p.n, 2.0 * p.r, 2.0 * p.r + p.coll_margin,
                                    reach2, p.contact_keep, *cells)  # fmt: skip
        else:
            for i in range(p.n):
                pi = pos[s, i]
                keep = 1.0
                for j in range(p.n):
                    if j != i and (pos[s, j] - pi).norm_sqr() < reach2:
                        keep = p.contact_keep
                disp[s, i] = ti.math.vec2(keep, 0.0)
    if ti.static(tiles):
        kernels_tiles.integrate(s, pos, head, cmd, disp, p, heading_noise, keys, step, contact,
                                failures, fail_period, period, tiles)  # fmt: skip
    else:
        for i in range(p.n):
            vb = cmd[s, i][0]
            if ti.static(contact):
                vb *= disp[s, i][0]
            wb = cmd[s, i][1]
            th = head[s, i]
            mid = th + wb * p.dt * 0.5
            pos[s, i] += vb * p.dt * ti.math.vec2(ti.cos(mid), ti.sin(mid))
            th_new = th + wb * p.dt
            if ti.static(heading_noise):
                rs = noise.stream(keys[s, 0], keys[s, 1], i)
                z = noise.normal(rs, step, noise.CHANNEL_HEADING)
                if ti.static(failures == FAIL_STOP):
                    if fail_period[s, i] <= period:
                        z = 0.0  # a stopped robot does not slip
                th_new += p.heading_step * z
            head[s, i] = wrap(th_new)
    two_r = 2.0 * p.r
    for _ in range(p.iterations):
        overlaps = 0
        if ti.static(use_grid):
            overlaps = neighbours.collision_pass(s, pos, disp, p.n, two_r, COINCIDENT, *cells)
        else:
            for i in range(p.n):
                disp[s, i] = ti.math.vec2(0.0, 0.0)
            # Each unordered pair once, lower index outer: robot i then receives its terms in
            # ascending j, the same sum as gathering over j per robot (negation is exact).
            for i in range(p.n):
                pi = pos[s, i]
                for j in range(i + 1, p.n):
                    d = pi - pos[s, j]
                    d2 = d.dot(d)
                    if d2 < two_r * two_r:
                        overlaps += 1
                        push = neighbours.pair_push(d, two_r, COINCIDENT)
                        disp[s, i] += push
                        disp[s, j] -= push
        if overlaps == 0:
            break  # nothing moves, so the remaining passes would change nothing either
        for i in range(p.n):
            pos[s, i] += disp[s, i]
    if ti.static(walls):
        for i in range(p.n):
            pos[s, i] = ti.math.clamp(pos[s, i], p.r, p.L - p.r)


@ti.func
def measure_term(i, j, d, uj, oj, kj, acc_a, acc_m, acc_u, ns):
    """Fold robot j, at offset d = p_j - p_i (vec2, m), with unit heading uj, offset oj = p_j -
    mean p and original-cohesion weights kj = N - (zero counts of j), into robot i's measure
    sums (`measure_swarm`); returns them and whether (i, j) is an edge of the n_groups graph."""
    r2 = msr.NEIGHBOUR_RADIUS * msr.NEIGHBOUR_RADIUS
    d2 = d.dot(d)
    if j != i and d2 < r2:
        acc_a += ti.math.vec3(uj.x, uj.y, 1.0)
    if d2 > 0.0 and d2 <= r2:
        acc_m += ti.math.vec3(d.x, d.y, 1.0)
        acc_u += ti.math.vec4(oj.x, oj.y, kj.x, kj.y)
    if d2 > 0.0 and d2 <= msr.COLLISION_DISTANCE * msr.COLLISION_DISTANCE:
        ns += 1
    return acc_a, acc_m, acc_u, ns, d2 > 0.0 and d2 < r2


@ti.func
def group_root(s, scratch: ti.template(), i):
    """Root of robot i's set in the union-find parents scratch[s, :, 0] (path halving)."""
    r = i
    while scratch[s, r, 0] != r:
        up = scratch[s, scratch[s, r, 0], 0]
        scratch[s, r, 0] = up
        r = up
    return r


@ti.func
def measure_pair(s, i, j, pos: ti.template(), unit: ti.template(), scratch: ti.template(),
                 mean, nf, acc_a, acc_m, acc_u, ns):  # fmt: skip
    """`measure_term` for robots i and j of swarm s; an edge with j > i joins their sets."""
    kj = nf - ti.math.vec2(ti.cast(scratch[s, j, 1], ti.f32), ti.cast(scratch[s, j, 2], ti.f32))
    pj = pos[s, j]
    acc_a, acc_m, acc_u, ns, edge = measure_term(i, j, pj - pos[s, i], unit[s, j], pj - mean, kj,
                                                 acc_a, acc_m, acc_u, ns)  # fmt: skip
    if edge and j > i:
        a = group_root(s, scratch, i)
        b = group_root(s, scratch, j)
        if a != b:
            scratch[s, ti.max(a, b), 0] = ti.min(a, b)
    return acc_a, acc_m, acc_u, ns


@ti.func
def measure_swarm(s, pos: ti.template(), head: ti.template(), origin: ti.template(),
                  unit: ti.template(), scratch: ti.template(), p: ti.template(),
                  use_grid: ti.template(), cells: ti.template()):  # fmt: skip
    """This period's swarm measures (`measures`; docs/model.md "Behaviour measures"): vec5
    (alignment,
    cohesion, separation, n_groups, movement). unit (S, N) vec2 is scratch for the unit headings
    (disp, free between substeps), scratch (S, N, 3) i32 for the union-find parents and the
    original cohesion's zero counts. Partners in ascending j, or with the grid (when its cells
    cover the 2 m radius) cell by cell; the zero counts always over all pairs."""
    n = p.n
    nf = ti.cast(n, ti.f32)
    original = p.measures_original != 0
    mean = ti.math.vec2(0.0, 0.0)
    for i in range(n):
        th = head[s, i]
        unit[s, i] = ti.math.vec2(ti.cos(th), ti.sin(th))
        mean += pos[s, i]
        scratch[s, i, 0] = i
        scratch[s, i, 1] = 0
        scratch[s, i, 2] = 0
    mean /= nf
    if original:  # robots k with x_k == x_i (and y): the zero entries the original drops
        for i in range(n):
            pi = pos[s, i]
            zx = 0
            zy = 0
            for k in range(n):
                pk = pos[s, k]
                zx += ti.select(pk.x == pi.x, 1, 0)
                zy += ti.select(pk.y == pi.y, 1, 0)
            scratch[s, i, 1] = zx
            scratch[s, i, 2] = zy
    out = ti.Vector.zero(ti.f32, msr.N_SWARM)
    for i in range(n):
        pi = pos[s, i]
        ui = unit[s, i]
        acc_a = ti.math.vec3(ui.x, ui.y, 0.0)
        acc_m = ti.math.vec3(0.0)
        acc_u = ti.math.vec4(0.0)
        ns = 0
        scan = True
        if ti.static(use_grid):
            if sense_radius(p) >= msr.NEIGHBOUR_RADIUS:  # the sensing grid's 3 x 3 cells
                scan = False
                k = neighbours.buckets_side(cells[CELL_START])
                cx, cy = neighbours.cell_of(pi, neighbours.cell_side(sense_radius(p)))
                for row in range(3):
                    for part in range(2):
                        b0, b1 = neighbours.span(cx, cy, row, part, k)
                        for t in range(cells[CELL_START][s, b0], cells[CELL_START][s, b1]):
                            j = cells[CELL_ITEMS][s, t]
                            acc_a, acc_m, acc_u, ns = measure_pair(
                                s, i, j, pos, unit, scratch, mean, nf, acc_a, acc_m, acc_u, ns
                            )
        if scan:
            for j in range(n):
                acc_a, acc_m, acc_u, ns = measure_pair(s, i, j, pos, unit, scratch, mean, nf,
                                                       acc_a, acc_m, acc_u, ns)  # fmt: skip
        if acc_a[2] > 0.0:
            out[0] += ti.sqrt(acc_a.x * acc_a.x + acc_a.y * acc_a.y) / (acc_a[2] + 1.0)
        if acc_m[2] > 0.0:
            if original:
                qx = 0.0
                qy = 0.0
                if acc_u[2] > 0.0:
                    qx = nf * acc_u[0] / acc_u[2]
                if acc_u[3] > 0.0:
                    qy = nf * acc_u[1] / acc_u[3]
                out[1] += 1.0 - 0.5 * ti.sqrt(qx * qx + qy * qy)
            else:
                e = ti.math.vec2(acc_m.x, acc_m.y) / acc_m[2]
                out[1] += 1.0 - 0.5 * ti.sqrt(e.dot(e))
        if original:
            out[2] += ti.cast(ns, ti.f32)
        elif ns > 0:
            out[2] += 1.0
        dp = pi - origin[s, i]
        out[4] += ti.min(1.0, ti.sqrt(dp.dot(dp)) / msr.MOVEMENT_SCALE)
    groups = 0
    for i in range(n):
        if scratch[s, i, 0] == i:
            groups += 1
    out[0] /= nf
    out[1] /= nf
    out[2] /= nf
    out[3] = ti.cast(groups, ti.f32)
    out[4] /= nf
    return out


@ti.func
def rollout_swarm(
    s, pos: ti.template(), head: ti.template(), arr: ti.template(),
    grid: ti.template(), cmd: ti.template(), disp: ti.template(), fit: ti.template(),
    mean_field: ti.template(), order: ti.template(), collisions: ti.template(),
    rec_pos: ti.template(), rec_head: ti.template(), p: ti.template(), n_periods, t0,
    record_every, ctl: ti.template(), objective: ti.template(), walls: ti.template(),
    traces: ti.template(),
    record: ti.template(), use_grid: ti.template(), cells: ti.template(),
    heading_noise: ti.template(), keys: ti.template(), clock, contact: ti.template(),
    grid2: ti.template(), shift: ti.template(), switch: ti.template(), motion: ti.template(),
    measures: ti.template(), msum: ti.template(), mtrace: ti.template(), rfield: ti.template(),
    origin: ti.template(), mscratch: ti.template(),
    sensor_noise: ti.template(), failures: ti.template(), fail_period: ti.template(),
    ctrl: ti.template(), n_ctrl: ti.template(), adaptive: ti.template(), tiles: ti.template(),
    terms: ti.template(),
):  # fmt: skip
    """One swarm through n_periods periods (the body of `rollout`)."""
    # each controller's weights (ws[0] alone when homogeneous), thread-local for the launch
    ws = [ctl.load(s, c, arr) for c in ti.static(range(n_ctrl))]
    if ti.static(use_grid):
        neighbours.invalidate(s, cells[REF])  # positions may have been set since the last launch
    m_acc = ti.Vector.zero(ti.f32, msr.SUMS)
    if ti.static(measures):
        for i in range(p.n):
            rfield[s, i] = 0.0
    f_sum = 0.0
    for k in range(n_periods):
        g_sum = 0.0
        phi_sum = 0.0
        n_coll = 0.0
        if ti.static(use_grid):
            h = neighbours.cell_side(sense_radius(p))
            neighbours.build(
                s, pos, p.n, h, cells[CELL_START], cells[CELL_ITEMS], cells[ROBOT_CELL]
            )
        sx, sy, second = field_state(shift, k, clock + k, p, switch, motion)
        period = clock + k
        n_work = 0
        r_sum = 0.0  # the task's per-robot terms (`tasks`), summed as g_sum
        centroid = ti.math.vec2(0.0, 0.0)
        if ti.static(objective.has_robot):
            for i in range(p.n):
                centroid += pos[s, i]
            centroid /= p.n
        if ti.static(tiles):  # sensing and acting in SIMD lanes, then the sums as below
            kernels_tiles.headings(s, head, terms, p.n, tiles)
            kernels_tiles.sense(
                s, pos, head, ti.static(field_view(grid, grid2, sx, sy, second, switch, motion)),
                terms, p, cells[CELL_START], cells[CELL_ITEMS], period, centroid, origin,
                rfield, ctrl, keys, fail_period, objective, traces, measures, sensor_noise,
                failures, adaptive, tiles,
            )  # fmt: skip
            kernels_tiles.act(s, terms, cmd, ctrl, ws, ctl, arr, p, fail_period, period,
                              failures, n_ctrl, tiles)  # fmt: skip
            for i in range(p.n):
                failed = False
                if ti.static(failures != FAIL_OFF):  # else fail_period is a placeholder
                    failed = fail_period[s, i] <= period
                g_sum, r_sum, n_work = tally(g_sum, r_sum, n_work, terms[s, i, kernels_tiles.T_G],
                                             terms[s, i, kernels_tiles.T_R], failed, p,
                                             failures)  # fmt: skip
                phi_sum += terms[s, i, kernels_tiles.T_PHI]
                n_coll += terms[s, i, kernels_tiles.T_CLOSE]
        else:
            for i in range(p.n):
                o = sense(s, i, pos, head,
                          ti.static(field_view(grid, grid2, sx, sy, second, switch, motion)), p,
                          traces, use_grid, cells, sensor_noise, failures, keys, fail_period,
                          period)  # fmt: skip
                x = col9(0.0)  # the inputs as column 0 of a (9, 1) matrix (`Controller.act`)
                for m in ti.static(range(N_INPUTS)):
                    x[m, 0] = o[m]
                if ti.static(n_ctrl > 1):
                    c = ctrl[s, i]
                    if ti.static(adaptive):
                        redraw, idx = redraws(clock + k, p)
                        if redraw:
                            rs = noise.stream(keys[s, 0], keys[s, 1], i)
                            c = adaptive_choice(o[9], rs, idx, p)
                            ctrl[s, i] = c
                    command = ti.math.vec2(0.0, 0.0)
                    for cc in ti.static(range(n_ctrl)):
                        if c == cc:
                            command = ctl.act(ws[cc], x, 0, s, i, arr, p)
                    cmd[s, i] = drive(command, p)
                else:
                    cmd[s, i] = drive(ctl.act(ws[0], x, 0, s, i, arr, p), p)
                if ti.static(measures):
                    rfield[s, i] += o[9]
                rt = 0.0
                if ti.static(objective.has_robot):
                    inputs = vec9(0.0)
                    for m in ti.static(range(N_INPUTS)):
                        inputs[m] = o[m]
                    rt = objective.robot(RobotView(
                        pos=pos[s, i], heading=head[s, i], field=o[9] / p.field_max, inputs=inputs,
                        start=origin[s, i], centroid=centroid, n=p.n, arena=p.L))  # fmt: skip
                failed = False
                if ti.static(failures != FAIL_OFF):
                    failed = fail_period[s, i] <= period
                    if ti.static(failures == FAIL_STOP):
                        if failed:
                            cmd[s, i] = ti.math.vec2(0.0, 0.0)  # motors dead
                g_sum, r_sum, n_work = tally(g_sum, r_sum, n_work, o[9], rt, failed, p, failures)
                phi_sum += o[10]
                n_coll += o[11]
        mv = ti.Vector.zero(ti.f32, msr.N_SWARM)
        if ti.static(measures):
            mv = measure_swarm(s, pos, head, origin, disp, mscratch, p, use_grid, cells)
        f_k = period_fitness(g_sum, r_sum, n_work, mv, p, failures, objective)
        f_sum += f_k
        m_acc = record_period(s, k, f_k, phi_sum, n_coll, mv, m_acc, mean_field, order,
                              collisions, mtrace, p, traces, measures)  # fmt: skip
        if ti.static(record):
            if (t0 + k) % record_every == 0:
                r = k // record_every
                for i in range(p.n):
                    rec_pos[s, r, i] = pos[s, i]
                    rec_head[s, r, i] = head[s, i]
        for sub in range(p.substeps):
            step = (clock + k) * p.substeps + sub
            substep(s, pos, head, cmd, disp, p, walls, use_grid, cells, heading_noise, keys,
                    step, contact, failures, fail_period, period, tiles)  # fmt: skip
    fit[s] = f_sum
    if ti.static(measures):
        for q in ti.static(range(msr.SUMS)):
            msum[s, q] = m_acc[q]


@ti.kernel
def rollout(
    pos: Vec2Array2D,
    head: F32Array2D,
    cparams: F32Array3D,
    cstate: F32Array3D,
    cio: F32Array3D,
    grid: F32Array2D,
    cmd: Vec2Array2D,
    disp: Vec2Array2D,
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
    ctl: ti.template(),
    objective: ti.template(),
    walls: ti.template(),
    traces: ti.template(),
    record: ti.template(),
    cell_start: I32Array2D,
    cell_items: I32Array2D,
    robot_cell: I32Array2D,
    near: I32Array3D,
    ref: Vec2Array2D,
    use_grid: ti.template(),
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
    mscratch: I32Array3D,
    sensor_noise: ti.template(),
    failures: ti.template(),
    fail_period: I32Array2D,
    ctrl: I32Array2D,
    n_ctrl: ti.template(),
    adaptive: ti.template(),
    tiles: ti.template(),
    terms: F32Array3D,
):
    """Advance every swarm by n_periods controller periods starting at global period t0.

    fit (S,) receives sum_k f_k over the launch. With traces, mean_field/order/collisions (S, C)
    get row k of the chunk; with record, rec_pos (S, C', N) / rec_head (S, C', N) get s_k for
    every period with (t0 + k) % record_every == 0 (t0 is a multiple of record_every).
    use_grid: sensing and collisions through the uniform grid of `neighbours` (the same
    results as all pairs), with its scratch arrays cell_start (S, K^2 + 1), cell_items (S, N),
    robot_cell (S, N), near (S, N, MAX_NEAR + 1) i32 and ref (S, N) vec2; any shape when off.
    heading_noise: keys (S, 2) u32 are the swarms' stream keys and clock the periods since
    their reset at this launch's first period (`noise`). switch: from period p.switch_period
    after the reset robots sense grid2 (n, n); motion: in row k of the launch they sense the
    map moved by shift[k] (C, 2) m (`kernels_common.field_at`); placeholders when off.
    measures: the behaviour measures into msum, mtrace (with traces) and rfield, from origin,
    with the scratch mscratch (`kernels_common.Launch`); any shape when off. sensor_noise: the
    readings pass through `kernels_common.noisy_reading`; failures (a FAIL_* mode):
    fail_period (S, N) i32 is each robot's first failed period since the reset.
    objective: the task (`tasks.Task`), the fitness's terms. ctl: the controller
    (`controllers.base`), its arrays cparams (S, G, P), cstate (S, N, K),
    cio (S, N, D). n_ctrl > 1 (groups): robot i runs controller ctrl[s, i]; adaptive: robots
    re-draw ctrl[s, i] from their field reading at the re-draw periods
    (`kernels_common.adaptive_choice`), keyed like heading noise. tiles > 0 (with use_grid):
    the robots sense, act and move in tiles of that many SIMD lanes (`kernels_tiles`), with
    terms (S, N, kernels_tiles.N_TERMS) f32 as their scratch; any shape when off (tiles = 0).
    """
    n_swarms = pos.shape[0]
    ti.loop_config(block_dim=32)
    for task in range(tasks):
        first, last = task_swarms(task, n_swarms, tasks)
        for s in range(first, last):
            rollout_swarm(s, pos, head, (cparams, cstate, cio), grid, cmd, disp, fit,
                          mean_field, order, collisions, rec_pos, rec_head, p, n_periods, t0,
                          record_every, ctl, objective, walls, traces, record, use_grid,
                          (cell_start, cell_items, robot_cell, near, ref), heading_noise, keys,
                          clock, contact, grid2, shift, switch, motion, measures, msum,
                          mtrace, rfield, origin, mscratch, sensor_noise, failures,
                          fail_period, ctrl, n_ctrl, adaptive, tiles, terms)  # fmt: skip


def run(
    arrays: SwarmArrays, cmd, disp, scratch: GridScratch, p, launch: Launch, flags: Flags, terms
) -> None:
    """`rollout` with its arguments grouped: the swarms' arrays, the per-robot scratch cmd and
    disp (S, N) vec2, the grid scratch (cell_start, cell_items, robot_cell, near, ref), the
    model constants, the launch (its periods and outputs), the compile-time flags and the tiles'
    scratch terms."""
    rollout(
        arrays.pos, arrays.head, arrays.params, arrays.state, arrays.io, arrays.grid, cmd, disp,
        launch.fit, launch.mean_field, launch.order, launch.collisions, launch.rec_pos,
        launch.rec_head, p, launch.n_periods, launch.t0, launch.record_every, launch.tasks,
        flags.controller, flags.task, flags.walls,
        flags.traces, flags.record, *scratch, flags.use_grid, flags.heading_noise,
        launch.noise_keys, launch.clock, flags.contact_friction, arrays.grid2, launch.field_shift,
        flags.field_switch, flags.field_motion, flags.measures, launch.measure_sums,
        launch.measure_traces, launch.robot_field, launch.origin, launch.measure_scratch,
        flags.sensor_noise, flags.failures, launch.fail_period,
        arrays.ctrl, flags.n_controllers, flags.adaptive, flags.tiles, terms,
    )  # fmt: skip
