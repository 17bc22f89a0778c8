"""Taichi kernels of one controller period: sense, record, act, move (SPEC.md sections 2-4).

One thread per swarm: the outermost loop runs in parallel over tasks that each own a range of
swarms, and a task steps each of its swarms through a whole chunk of periods, so a chunk is one
kernel launch and every write goes to the task's own swarms (no atomics, results independent of
the thread count). No `from __future__ import annotations` here: Taichi reads the annotations.

All arrays are Taichi ndarrays, batch dimension first: positions (S, N) of vec2 [m], headings
(S, N) [rad], W_out (S, 2, 9), reservoir (S, 2, 9, 9) (layer 1 unused by "original"), field grid
(n, n) [j, i]. Model constants arrive in a `Params` struct, so kernels compile once per
process and flag combination, not once per configuration. With `use_grid`, sensing and the
collision passes find partners through `neighbours` (a uniform grid) instead of all pairs, with
the same results.
"""

import math

import taichi as ti

from . import neighbours as nb
from .config import N_HIDDEN, N_INPUTS, SimConfig
from .fastmath import sigmoid, softplus

PI = math.pi
TWO_PI = 2.0 * math.pi
TASKS = 4096  # outer-loop iterations of `rollout` on the CPU, see `task_swarms`
COINCIDENT = 1e-9  # m: centres closer than this are pushed apart along +-x (SPEC section 2)

Params = ti.types.struct(
    n=ti.i32,  # robots per swarm
    substeps=ti.i32,
    iterations=ti.i32,  # collision passes per substep
    L=ti.f32,
    r=ti.f32,
    dt=ti.f32,
    max_speed=ti.f32,
    max_turn=ti.f32,
    offset=ti.f32,
    wheel_base=ti.f32,
    max_wheel=ti.f32,
    sensor_range=ti.f32,
    coll_margin=ti.f32,
    cell=ti.f32,
    n_cells=ti.i32,
    field_half=ti.f32,  # field_max / 2: g / 127.5 - 1 at the default
    field_max=ti.f32,
)


def make_params(cfg: SimConfig):
    return Params(
        n=cfg.n_robots, substeps=cfg.substeps, iterations=cfg.collision_iterations,
        L=cfg.arena_size, r=cfg.robot_radius, dt=cfg.dt, max_speed=cfg.max_speed,
        max_turn=cfg.max_turn_rate, offset=cfg.speed_offset, wheel_base=cfg.wheel_base,
        max_wheel=cfg.max_wheel_speed, sensor_range=cfg.sensor_range,
        coll_margin=cfg.collision_margin, cell=cfg.cell_size, n_cells=cfg.n_cells,
        field_half=cfg.field_max / 2, field_max=cfg.field_max,
    )  # fmt: skip


vec2 = ti.math.vec2
vec9 = ti.types.vector(N_INPUTS, ti.f32)
mat9 = ti.types.matrix(N_HIDDEN, N_INPUTS, ti.f32)
mat29 = ti.types.matrix(2, N_HIDDEN, ti.f32)
NdVec2 = ti.types.ndarray(dtype=vec2, ndim=2)
NdVec2x3 = ti.types.ndarray(dtype=vec2, ndim=3)
Nd1 = ti.types.ndarray(dtype=ti.f32, ndim=1)
Nd2 = ti.types.ndarray(dtype=ti.f32, ndim=2)
Nd3 = ti.types.ndarray(dtype=ti.f32, ndim=3)
Nd4 = ti.types.ndarray(dtype=ti.f32, ndim=4)
NdI2 = ti.types.ndarray(dtype=ti.i32, ndim=2)
NdI3 = ti.types.ndarray(dtype=ti.i32, ndim=3)


@ti.func
def wrap(a):
    """Angle to [-pi, pi)."""
    b = a - TWO_PI * ti.floor((a + PI) / TWO_PI)
    if b >= PI:
        b -= TWO_PI
    if b < -PI:
        b += TWO_PI
    return b


@ti.func
def field_at(grid: ti.template(), x, y, p: ti.template()):
    """G of the cell holding (x, y); 0 outside [0, L)^2."""
    g = 0.0
    if x >= 0.0 and x < p.L and y >= 0.0 and y < p.L:
        i = ti.min(ti.cast(ti.floor(x / p.cell), ti.i32), p.n_cells - 1)
        j = ti.min(ti.cast(ti.floor(y / p.cell), ti.i32), p.n_cells - 1)
        g = grid[j, i]
    return g


@ti.func
def sense_radius(p: ti.template()):
    """Search radius [m] of sensing: the sensor range, and the close-pair distance of traces."""
    return ti.max(p.sensor_range, 2.0 * p.r + p.coll_margin)


@ti.func
def sense(s, i, pos: ti.template(), head: ti.template(), grid: ti.template(), p: ti.template(),
          traces: ti.template(), use_grid: ti.template(), cells: ti.template()):  # fmt: skip
    """Robot i's inputs and record terms from the current state.

    Returns a 12-vector: the 9 inputs s of SPEC section 3, then G(p_i), phi_i and the number of
    robots j > i closer than 2r + margin (so summing over i counts each pair once); the last two
    only with traces. Quadrants are tested in the robot's frame, (lx, ly) = R(-theta) d, which
    is the bearing test of SPEC section 3 without an atan2 per pair: beta in [-pi/4, pi/4) is
    -lx <= ly < lx, and so on round the circle, each edge going to the quadrant it opens
    (`nb.see`). use_grid: candidates from the grid `nb.build` made in cells = (cell_start,
    cell_items, ...) with cells of side nb.cell_side(sense_radius(p)); otherwise all robots.
    """
    pi = pos[s, i]
    th = head[s, i]
    c = ti.cos(th)
    sn = ti.sin(th)
    best_d2, best_j, n_close = nb.nearest(
        s, i, pos, p.n, c, sn, p.sensor_range, 2.0 * p.r + p.coll_margin, traces, use_grid,
        nb.cell_side(sense_radius(p)), cells[0], cells[1],
    )  # fmt: skip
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
        out[qq] = 2.0 * dq / p.sensor_range - 1.0  # d - 1 at the default 2 m range
        out[4 + qq] = hq / PI
    out[8] = g / p.field_half - 1.0
    out[9] = g
    if ti.static(traces) and seen > 0:
        out[10] = ti.sqrt(cx * cx + sy * sy) / (seen + 1.0)
    out[11] = ti.cast(n_close, ti.f32)
    return out


@ti.func
def controller(x, w1, w2, wo, paper: ti.template()):
    """Inputs (9,) -> a in (0, 1)^2 (SPEC section 4)."""
    h = w1 @ x
    for k in ti.static(range(N_HIDDEN)):
        h[k] = softplus(h[k])
    a = ti.math.vec2(0.0, 0.0)
    if ti.static(paper):
        h2 = w2 @ h
        for k in ti.static(range(N_HIDDEN)):
            h2[k] = softplus(h2[k])
        o = wo @ h2
        a = ti.math.vec2((ti.tanh(o[0]) + 1.0) * 0.5, (ti.tanh(o[1]) + 1.0) * 0.5)
    else:
        o = wo @ h
        a = ti.math.vec2(sigmoid(o[0]), sigmoid(o[1]))
    return a


@ti.func
def body_velocity(a, p: ti.template()):
    """a -> (v_b m/s, omega_b rad/s) through the clipped wheel speeds (SPEC section 2)."""
    v = p.max_speed * a[0]
    w = p.max_turn * (2.0 * a[1] - 1.0)
    vl = ti.math.clamp(v + p.offset - w * p.wheel_base * 0.5, -p.max_wheel, p.max_wheel)
    vr = ti.math.clamp(v + p.offset + w * p.wheel_base * 0.5, -p.max_wheel, p.max_wheel)
    return ti.math.vec2((vl + vr) * 0.5, (vr - vl) / p.wheel_base)


@ti.func
def load_weights(s, wres: ti.template(), wout: ti.template()):
    w1 = mat9(0.0)
    w2 = mat9(0.0)
    wo = mat29(0.0)
    for k, m in ti.static(ti.ndrange(N_HIDDEN, N_INPUTS)):
        w1[k, m] = wres[s, 0, k, m]
        w2[k, m] = wres[s, 1, k, m]
    for o, k in ti.static(ti.ndrange(2, N_HIDDEN)):
        wo[o, k] = wout[s, o, k]
    return w1, w2, wo


@ti.func
def substep(s, pos: ti.template(), head: ti.template(), cmd: ti.template(),
            disp: ti.template(), p: ti.template(), walls: ti.template(),
            use_grid: ti.template(), cells: ti.template()):  # fmt: skip
    """Midpoint integration, Jacobi collision passes, then walls (SPEC section 2).

    use_grid: each pass is `nb.collision_pass`, over neighbour lists kept in cells = (cell_start,
    cell_items, robot_cell, near, ref); it gives the same sums bit for bit."""
    for i in range(p.n):
        vb = cmd[s, i][0]
        wb = cmd[s, i][1]
        th = head[s, i]
        mid = th + wb * p.dt * 0.5
        pos[s, i] += vb * p.dt * ti.math.vec2(ti.cos(mid), ti.sin(mid))
        head[s, i] = wrap(th + wb * p.dt)
    two_r = 2.0 * p.r
    for _ in range(p.iterations):
        overlaps = 0
        if ti.static(use_grid):
            overlaps = nb.collision_pass(s, pos, disp, p.n, two_r, COINCIDENT, *cells)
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
                        dist = ti.sqrt(d2)
                        push = ti.math.vec2(-(two_r - dist) * 0.5, 0.0)  # lower index to -x
                        if dist >= COINCIDENT:
                            push = d * ((two_r - dist) * 0.5 / dist)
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
def rollout_swarm(
    s, pos: ti.template(), head: ti.template(), wout: ti.template(), wres: ti.template(),
    grid: ti.template(), cmd: ti.template(), disp: ti.template(), fit: ti.template(),
    mean_field: ti.template(), order: ti.template(), collisions: ti.template(),
    rec_pos: ti.template(), rec_head: ti.template(), p: ti.template(), n_periods, t0,
    record_every, paper: ti.template(), walls: ti.template(), traces: ti.template(),
    record: ti.template(), use_grid: ti.template(), cells: ti.template(),
):  # fmt: skip
    """One swarm through n_periods periods (the body of `rollout`)."""
    w1, w2, wo = load_weights(s, wres, wout)
    if ti.static(use_grid):
        nb.invalidate(s, cells[4])  # positions may have been set since the last launch
    f_sum = 0.0
    for k in range(n_periods):
        g_sum = 0.0
        phi_sum = 0.0
        n_coll = 0.0
        if ti.static(use_grid):
            nb.build(s, pos, p.n, nb.cell_side(sense_radius(p)), cells[0], cells[1], cells[2])
        for i in range(p.n):
            o = sense(s, i, pos, head, grid, p, traces, use_grid, cells)
            x = vec9(0.0)
            for m in ti.static(range(N_INPUTS)):
                x[m] = o[m]
            cmd[s, i] = body_velocity(controller(x, w1, w2, wo, paper), p)
            g_sum += o[9]
            phi_sum += o[10]
            n_coll += o[11]
        f_k = g_sum / (p.n * p.field_max)
        f_sum += f_k
        if ti.static(traces):
            mean_field[s, k] = f_k
            order[s, k] = phi_sum / p.n
            collisions[s, k] = ti.cast(n_coll, ti.i32)
        if ti.static(record):
            if (t0 + k) % record_every == 0:
                r = k // record_every
                for i in range(p.n):
                    rec_pos[s, r, i] = pos[s, i]
                    rec_head[s, r, i] = head[s, i]
        for _ in range(p.substeps):
            substep(s, pos, head, cmd, disp, p, walls, use_grid, cells)
    fit[s] = f_sum


@ti.func
def task_swarms(task, n_swarms, tasks):
    """Swarms [first, last) of outer-loop task `task` (0 .. tasks - 1).

    Task t steps swarms [t S / tasks, (t + 1) S / tasks). On the CPU tasks = TASKS: Taichi's
    scheduler splits an outer loop into blocks of >= 512 iterations, so a loop over a few
    hundred swarms would run on one thread; spreading them over TASKS keeps every core busy.
    On a GPU tasks = S, a thread per swarm, in blocks of 32 threads (`ti.loop_config` at the
    loops) so that a few thousand swarms reach every multiprocessor."""
    first = ti.cast(ti.cast(task, ti.i64) * n_swarms // tasks, ti.i32)
    last = ti.cast(ti.cast(task + 1, ti.i64) * n_swarms // tasks, ti.i32)
    return first, last


@ti.kernel
def rollout(
    pos: NdVec2, head: Nd2, wout: Nd3, wres: Nd4, grid: Nd2, cmd: NdVec2, disp: NdVec2,
    fit: Nd1, mean_field: Nd2, order: Nd2, collisions: NdI2, rec_pos: NdVec2x3, rec_head: Nd3,
    p: Params, n_periods: ti.i32, t0: ti.i32, record_every: ti.i32, tasks: ti.i32,
    paper: ti.template(), walls: ti.template(), traces: ti.template(), record: ti.template(),
    cell_start: NdI2, cell_items: NdI2, robot_cell: NdI2, near: NdI3, ref: NdVec2,
    use_grid: ti.template(),
):  # fmt: skip
    """Advance every swarm by n_periods controller periods starting at global period t0.

    fit (S,) receives sum_k f_k over the chunk. With traces, mean_field/order/collisions (S, C)
    get row k of the chunk; with record, rec_pos (S, C', N) / rec_head (S, C', N) get s_k for
    every period with (t0 + k) % record_every == 0 (t0 is a multiple of record_every).
    use_grid: sensing and collisions through the uniform grid of `neighbours` (the same
    results as all pairs), with its scratch arrays cell_start (S, K^2 + 1), cell_items (S, N),
    robot_cell (S, N), near (S, N, MAX_NEAR + 1) i32 and ref (S, N) vec2; any shape when off.
    """
    n_swarms = pos.shape[0]
    ti.loop_config(block_dim=32)
    for task in range(tasks):
        first, last = task_swarms(task, n_swarms, tasks)
        for s in range(first, last):
            rollout_swarm(s, pos, head, wout, wres, grid, cmd, disp, fit, mean_field, order,
                          collisions, rec_pos, rec_head, p, n_periods, t0, record_every,
                          paper, walls, traces, record, use_grid,
                          (cell_start, cell_items, robot_cell, near, ref))  # fmt: skip


@ti.kernel
def observe(pos: NdVec2, head: Nd2, wout: Nd3, wres: Nd4, grid: Nd2, obs: Nd3, act: Nd3,
            p: Params, tasks: ti.i32, paper: ti.template(), cell_start: NdI2,
            cell_items: NdI2, robot_cell: NdI2, use_grid: ti.template()):  # fmt: skip
    """obs (S, N, 9): inputs s of the current state; act (S, N, 2): the controller's a.

    use_grid and the scratch arrays as in `rollout`; the observations are the same either way.
    """
    ti.loop_config(block_dim=32)
    for task in range(tasks):
        first, last = task_swarms(task, pos.shape[0], tasks)
        for s in range(first, last):
            if ti.static(use_grid):
                nb.build(s, pos, p.n, nb.cell_side(sense_radius(p)), cell_start, cell_items,
                         robot_cell)  # fmt: skip
            w1, w2, wo = load_weights(s, wres, wout)
            for i in range(p.n):
                o = sense(s, i, pos, head, grid, p, False, use_grid, (cell_start, cell_items))
                x = vec9(0.0)
                for m in ti.static(range(N_INPUTS)):
                    x[m] = o[m]
                    obs[s, i, m] = o[m]
                a = controller(x, w1, w2, wo, paper)
                act[s, i, 0] = a[0]
                act[s, i, 1] = a[1]
