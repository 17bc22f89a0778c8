"""What both rollout kernels share (docs/model.md §2–4): the `Params` struct of model
constants, the ndarray types, angle wrapping, the field lookup, the controller, the body velocity
and the split of swarms over threads.

`Params` carries every number of `SimConfig` that a kernel reads, so kernels compile once per
process and flag combination, not once per configuration. No `from __future__ import
annotations` here: Taichi reads the annotations.
"""

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import taichi as ti

from ..config import MAX_BANDS, N_INPUTS, SimConfig
from . import measures as msr
from . import noise

PI = math.pi
TWO_PI = 2.0 * math.pi
TASKS = 4096  # outer-loop iterations of a rollout kernel on the CPU, see `task_swarms`
COINCIDENT = 1e-9  # m: centres closer than this are pushed apart along +-x (docs/model.md §2)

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
    order_r2=ti.f32,  # order_radius^2
    order_all=ti.i32,  # 1: Phi over every robot closer than order_radius; 0: the perceived
    efficiency=ti.f32,  # wheel_efficiency
    body_wheel_base=ti.f32,  # the wheel base that turns the body
    heading_step=ti.f32,  # heading_noise * sqrt(dt): sd of one substep's heading change, rad
    contact_keep=ti.f32,  # 1 - contact_friction
    switch_period=ti.i32,  # the first period (since the reset) that senses the switched field
    measures_original=ti.i32,  # 1: the original cohesion and separation (`measures`)
    drive_scale=ti.f32,  # the real robots' drive (docs/model.md "Reality gap"): wheel speed scale s
    turn_gain=ti.f32,  # and the gain k on the turn term of the wheel speeds
    noise_d=ti.f32,  # sensor noise sigmas: distance m, heading rad, field (0 if noise is off)
    noise_h=ti.f32,
    noise_g=ti.f32,
    quantise=ti.i32,  # 1: 8-bit readings
    dropout=ti.i32,  # a quadrant's reading is lost when its 16-bit uniform is below this
    count_failed=ti.i32,  # 1: failed robots count in the fitness; 0: the working ones only
    # The adaptive controller (docs/model.md "Heterogeneous swarms"): bands k < n_bands with
    # field thresholds band_t[k] (descending) and band_p[k] = round(P_k 2^24), controller 0 when
    # a 24-bit uniform integer is below it; re-draws where floor(t redraw_den / redraw_num)
    # changes, t the periods since reset.
    n_bands=ti.i32,
    band_t=ti.types.vector(MAX_BANDS, ti.f32),
    band_p=ti.types.vector(MAX_BANDS, ti.i32),
    redraw_num=ti.i32,
    redraw_den=ti.i32,
)

P_ONE = 1 << 24  # P_k = 1 as a threshold of the 24-bit uniform (`noise.bits24`)


def band_table(cfg: SimConfig) -> tuple[np.ndarray, np.ndarray]:
    """The adaptive bands, padded to MAX_BANDS: thresholds (float32, +inf past n_bands, so no
    padded band is ever taken) and P_k as integer thresholds round(P_k 2^24) (int32)."""
    t = np.full(MAX_BANDS, np.inf, np.float32)
    p = np.zeros(MAX_BANDS, np.int32)
    if cfg.group_policy == "adaptive":
        n = len(cfg.adaptive_thresholds)
        t[:n] = cfg.adaptive_thresholds
        p[:n] = np.round(np.asarray(cfg.adaptive_p) * P_ONE).astype(np.int32)
    return t, p


def make_params(cfg: SimConfig, substeps: int | None = None):
    """The Params of cfg; substeps overrides its substeps (0: sense and act, never move, as
    `Simulator.observe` does)."""
    sig = cfg.noise.sigmas if cfg.noise is not None else (0.0, 0.0, 0.0)
    band_t, band_p = band_table(cfg)
    num, den = cfg.adaptive_ratio
    return Params(
        n=cfg.n_robots, substeps=cfg.substeps if substeps is None else substeps,
        iterations=cfg.collision_iterations,
        L=cfg.arena_size, r=cfg.robot_radius, dt=cfg.dt, max_speed=cfg.max_speed,
        max_turn=cfg.max_turn_rate, offset=cfg.speed_offset, wheel_base=cfg.wheel_base,
        max_wheel=cfg.max_wheel_speed, sensor_range=cfg.sensor_range,
        coll_margin=cfg.collision_margin, cell=cfg.cell_size, n_cells=cfg.n_cells,
        field_half=cfg.field_max / 2, field_max=cfg.field_max, order_r2=cfg.order_radius**2,
        order_all=int(cfg.order_neighbours == "all"), efficiency=cfg.wheel_efficiency,
        body_wheel_base=cfg.turning_wheel_base,
        heading_step=cfg.heading_noise * math.sqrt(cfg.dt), contact_keep=1 - cfg.contact_friction,
        switch_period=min(cfg.switch_period, 2**31 - 1),
        measures_original=int(cfg.measure_definitions == "original"),
        drive_scale=cfg.drive_scale, turn_gain=cfg.turn_gain, noise_d=sig[0], noise_h=sig[1],
        noise_g=sig[2], quantise=int(cfg.noise is not None and cfg.noise.quantise),
        dropout=noise.threshold(cfg.noise.dropout) if cfg.noise is not None else 0,
        count_failed=int(cfg.failures is None or cfg.failures.count_failed),
        n_bands=len(cfg.adaptive_thresholds) if cfg.group_policy == "adaptive" else 0,
        band_t=ti.Vector(band_t.tolist(), ti.f32), band_p=ti.Vector(band_p.tolist(), ti.i32),
        redraw_num=num, redraw_den=den,
    )  # fmt: skip


@dataclass(frozen=True)
class SwarmArrays:
    """The device arrays of S swarms that a rollout reads and advances: positions (S, N) vec2
    [m], headings (S, N) [rad], the controllers' params (S, G, P), per-robot state (S, N, K)
    and external buffer (S, N, D) f32 (`controllers.base`; placeholders (1, 1, 1) where the
    controller has none), field grid (n, n) [j, i]; grid2 the switched field's grid (n, n), or
    a placeholder (1, 1) without a switch. G = cfg.n_controllers; ctrl (S, N) i32 is each
    robot's controller (its group, or the adaptive choice in use), (1, 1) when G = 1."""

    pos: Any
    head: Any
    params: Any
    state: Any
    io: Any
    grid: Any
    grid2: Any = None
    ctrl: Any = None


@dataclass(frozen=True)
class Launch:
    """One launch: n_periods periods from global period t0, over `tasks` outer-loop tasks, and
    its outputs: fit (S,) receives sum_k f_k; with traces mean_field, order (S, C) f32 and
    collisions (S, C) i32; with record rec_pos (S, C', N) vec2 and rec_head (S, C', N) every
    record_every-th period (placeholders of any shape when off)."""

    fit: Any
    mean_field: Any
    order: Any
    collisions: Any
    rec_pos: Any
    rec_head: Any
    n_periods: int
    t0: int
    record_every: int
    tasks: int
    noise_keys: Any = None  # (S, 2) u32: the words of each swarm's spawn seed (`noise`)
    clock: int = 0  # periods since the swarms' reset, at the launch's first period
    field_shift: Any = None  # (C, 2) f32 m: the moving map's offset in each period of the launch
    # With Flags.measures (`measures`): measure_sums (S, measures.SUMS) f32 receives the
    # launch's sums of the swarm measures and their last values, robot_field (S, N) f32 each
    # robot's sum of G; with traces measure_traces (S, 5, C) f32 the per-period values; origin
    # (S, N) vec2 holds p_i(0); measure_scratch (S, N, 3) i32 is the general kernel's
    # (union-find parents, then the x and y zero counts of the original cohesion).
    measure_sums: Any = None
    measure_traces: Any = None
    robot_field: Any = None
    origin: Any = None
    measure_scratch: Any = None
    fail_period: Any = None  # (S, N) i32: each robot's first failed period (`noise`)


@dataclass(frozen=True)
class Flags:
    """Compile-time switches of a rollout kernel (each combination compiles once)."""

    controller: Any  # the `controllers.Controller` instance (a template: one kernel each)
    task: Any  # the `tasks.Task` instance (the fitness's terms; a template too)
    walls: bool
    traces: bool
    record: bool
    use_grid: bool = False  # the general kernel only
    heading_noise: bool = False  # heading_noise > 0: off compiles no hashing at all
    contact_friction: bool = False  # contact_friction > 0: off compiles no contact test
    field_switch: bool = False  # switch_landscape set: off compiles the one-grid lookup
    field_motion: bool = False  # field_motion != "none": off compiles no translation
    measures: bool = False  # behaviour measures (`measures`): off compiles none of them
    sensor_noise: bool = False  # cfg.noise set: the readings pass through `noisy_reading`
    failures: int = 0  # FAIL_OFF, or FAIL_STOP / FAIL_DARK / FAIL_BLIND: cfg.failures.mode
    n_controllers: int = 1  # G: 1 compiles the homogeneous code, with no per-robot selection
    adaptive: bool = False  # group_policy = "adaptive": re-draws from the noise stream
    tiles: int = 0  # > 0: the general kernel's robots in tiles of this many lanes (`kernels_tiles`)


FAIL_OFF, FAIL_STOP, FAIL_DARK, FAIL_BLIND = range(4)  # Flags.failures


def failure_flag(cfg: SimConfig) -> int:
    """Flags.failures of a config."""
    if cfg.failures is None:
        return FAIL_OFF
    return {"stop": FAIL_STOP, "dark": FAIL_DARK, "blind": FAIL_BLIND}[cfg.failures.mode]


class GridScratch(NamedTuple):
    """Per-swarm scratch of the neighbour grid (`neighbours`), i32 unless said: cell_start
    (S, K^2 + 1), cell_items (S, N), robot_cell (S, N), near (S, N, MAX_NEAR + 1) and ref (S, N)
    vec2; placeholders of shape (1, ...) when the grid is off. A tuple, so kernels take it as a
    template and index it at compile time by the field positions below."""

    cell_start: Any
    cell_items: Any
    robot_cell: Any
    near: Any
    ref: Any


CELL_START, CELL_ITEMS, ROBOT_CELL, NEAR, REF = range(5)  # positions in a GridScratch

vec2 = ti.math.vec2
vec9 = ti.types.vector(N_INPUTS, ti.f32)
col9 = ti.types.matrix(N_INPUTS, 1, ti.f32)  # one robot's inputs as `Controller.act` reads them
Vec2Array2D = ti.types.ndarray(dtype=vec2, ndim=2)
Vec2Array3D = ti.types.ndarray(dtype=vec2, ndim=3)
F32Array1D = ti.types.ndarray(dtype=ti.f32, ndim=1)
F32Array2D = ti.types.ndarray(dtype=ti.f32, ndim=2)
F32Array3D = ti.types.ndarray(dtype=ti.f32, ndim=3)
F32Array4D = ti.types.ndarray(dtype=ti.f32, ndim=4)
I32Array2D = ti.types.ndarray(dtype=ti.i32, ndim=2)
I32Array3D = ti.types.ndarray(dtype=ti.i32, ndim=3)
U32Array2D = ti.types.ndarray(dtype=ti.u32, ndim=2)


@ti.func
def sense_radius(p: ti.template()):
    """Search radius [m] of sensing: the sensor range, and the close-pair distance and order
    radius of traces."""
    return ti.max(ti.max(p.sensor_range, 2.0 * p.r + p.coll_margin), ti.sqrt(p.order_r2))


@ti.func
def wrap(a):
    """Angle to [-pi, pi)."""
    b = a - TWO_PI * ti.floor((a + PI) / TWO_PI)
    if b >= PI:
        b -= TWO_PI
    if b < -PI:
        b += TWO_PI
    return b


class FieldNow(NamedTuple):
    """A changing field as one period senses it (docs/model.md "Changing fields"): the first
    and the switched grid, the map's offset (dx, dy) m and whether the switched grid is in
    force (i32), with the compile-time switches. Passed to `field_at` in place of a grid."""

    grid: Any
    grid2: Any
    dx: Any
    dy: Any
    second: Any
    switch: bool
    motion: bool


def field_view(grid, grid2, dx, dy, second, switch: bool, motion: bool):
    """What the sensing of one period reads: the grid itself for a static field (the lookup
    of a static field compiles exactly as it did before changing fields), else a FieldNow.
    Called inside ti.static(...) in the kernels, so it runs at compile time."""
    if not (switch or motion):
        return grid
    return FieldNow(grid, grid2, dx, dy, second, switch, motion)


@ti.func
def field_state(shift: ti.template(), k, period, p: ti.template(), switch: ti.template(),
                motion: ti.template()):  # fmt: skip
    """The changing field of row k of a launch, `period` periods after the reset: the map's
    offset (dx, dy) from shift (C, 2) and whether the switched grid is in force (1) or not."""
    dx = 0.0
    dy = 0.0
    second = 0
    if ti.static(motion):
        dx = shift[k, 0]
        dy = shift[k, 1]
    if ti.static(switch):
        second = ti.select(period >= p.switch_period, 1, 0)
    return dx, dy, second


@ti.func
def field_at(grid: ti.template(), x, y, p: ti.template()):
    """G of the cell holding (x, y); 0 outside [0, L)^2. grid: the field's grid, or a
    `FieldNow`: then the grid in force, read at (x - dx, y - dy) (the map moved by (dx, dy))."""
    g = 0.0
    if ti.static(isinstance(grid, FieldNow)):
        xm = x
        ym = y
        if ti.static(grid.motion):
            xm = x - grid.dx
            ym = y - grid.dy
        if xm >= 0.0 and xm < p.L and ym >= 0.0 and ym < p.L:
            i = ti.min(ti.cast(ti.floor(xm / p.cell), ti.i32), p.n_cells - 1)
            j = ti.min(ti.cast(ti.floor(ym / p.cell), ti.i32), p.n_cells - 1)
            if ti.static(grid.switch):
                g = grid.grid2[j, i] if grid.second else grid.grid[j, i]
            else:
                g = grid.grid[j, i]
    else:
        if x >= 0.0 and x < p.L and y >= 0.0 and y < p.L:
            i = ti.min(ti.cast(ti.floor(x / p.cell), ti.i32), p.n_cells - 1)
            j = ti.min(ti.cast(ti.floor(y / p.cell), ti.i32), p.n_cells - 1)
            g = grid[j, i]
    return g


@ti.func
def tally(g_sum, r_sum, n_work, g, rt, failed, p: ti.template(), failures: ti.template()):
    """The period's sums over robots (`period_fitness`'s g_sum, r_sum, n_work) with one more
    robot: its field value g, its task term rt, and whether it has failed (read only with
    failures, where a failed robot counts only with count_failed). Every kernel adds its
    robots through this, in ascending i."""
    if ti.static(failures != FAIL_OFF):
        if p.count_failed != 0 or not failed:
            g_sum += g
            r_sum += rt
            n_work += 1
    else:
        g_sum += g
        r_sum += rt
    return g_sum, r_sum, n_work


@ti.func
def period_fitness(g_sum, r_sum, n_work, mv, p: ti.template(), failures: ti.template(),
                   objective: ti.template()):  # fmt: skip
    """f_k of one period (`tasks`), for both kernels: from the sums over the robots that count
    of G (g_sum) and of the task's per-robot terms (r_sum), n_work the robots counted (with
    failures), mv the swarm measures (vec5, computed when the task has measure terms). The
    field alone is the study's expression, untouched (the golden hashes)."""
    f_k = 0.0
    if ti.static(objective.field_only):
        if ti.static(failures != FAIL_OFF):  # the mean over the robots that count
            f_k = g_sum / (ti.max(n_work, 1) * p.field_max)
        else:
            f_k = g_sum / (p.n * p.field_max)
    else:
        n_count = ti.cast(p.n, ti.f32)
        if ti.static(failures != FAIL_OFF):
            n_count = ti.cast(ti.max(n_work, 1), ti.f32)
        f_k = objective.period(g_sum / (n_count * p.field_max), r_sum / n_count, mv)
    return f_k


@ti.func
def record_period(s, k, f_k, phi_sum, n_close, mv, m_acc, mean_field: ti.template(),
                  order: ti.template(), collisions: ti.template(), mtrace: ti.template(),
                  p: ti.template(), traces: ti.template(), measures: ti.template()):  # fmt: skip
    """Period k's record, for both kernels: with traces, row k of mean_field (f_k), order (the
    mean of phi_sum) and collisions (n_close pairs), and of the measures' traces mtrace; with
    measures, their launch sums m_acc (the five sums, then n_groups and movement at this
    period), returned."""
    if ti.static(traces):
        mean_field[s, k] = f_k
        order[s, k] = phi_sum / p.n
        collisions[s, k] = ti.cast(n_close, ti.i32)
    if ti.static(measures):
        for q in ti.static(range(msr.N_SWARM)):
            m_acc[q] += mv[q]
            if ti.static(traces):
                mtrace[s, q, k] = mv[q]
        m_acc[msr.N_SWARM] = mv[3]
        m_acc[msr.N_SWARM + 1] = mv[4]
    return m_acc


@ti.func
def drive(cmd, p: ti.template()):
    """A controller's command (v m/s, omega rad/s) -> the body's (v_b m/s, omega_b rad/s)
    through the clipped wheel speeds (docs/model.md "Robot"), of which the ground realises the
    fraction `efficiency`; the body turns on `body_wheel_base`. The same for every controller.
    (At the defaults, 1 and wheel_base, both are exact no-ops: the kinematic model bit for bit.)"""
    v = cmd[0]
    w = cmd[1]
    w_k = w * p.turn_gain  # the real robots' drive: s (v + offset -+ k w b / 2); 1, 1 exact
    vl = ti.math.clamp(p.drive_scale * (v + p.offset - w_k * p.wheel_base * 0.5), -p.max_wheel,
                       p.max_wheel)  # fmt: skip
    vr = ti.math.clamp(p.drive_scale * (v + p.offset + w_k * p.wheel_base * 0.5), -p.max_wheel,
                       p.max_wheel)  # fmt: skip
    vl *= p.efficiency
    vr *= p.efficiency
    return ti.math.vec2((vl + vr) * 0.5, (vr - vl) / p.body_wheel_base)


@ti.func
def redraws(t, p: ti.template()):
    """Whether the adaptive controller re-draws at period t (since reset), and the re-draw's
    index floor(t redraw_den / redraw_num), the `period` of its noise key."""
    t64 = ti.cast(t, ti.i64)
    idx = t64 * p.redraw_den // p.redraw_num
    before = (t64 - 1) * p.redraw_den // p.redraw_num
    return (t64 == 0) | (idx != before), ti.cast(idx, ti.i32)


@ti.func
def adaptive_choice(g, robot_stream, idx, p: ti.template()):
    """The adaptive controller's choice (0 or 1) for field reading g at re-draw idx: controller 0
    when the 24-bit uniform of (stream, idx, adaptive channel) is below the P_k of the first
    band k with T_k <= g (band 0 when none is). Integer compare: exact on every backend."""
    thr = p.band_p[0]
    for b in ti.static(range(MAX_BANDS - 1, -1, -1)):  # last to first: the first match wins
        thr = ti.select(p.band_t[b] <= g, p.band_p[b], thr)
    u = ti.cast(noise.bits24(robot_stream, idx, noise.CHANNEL_ADAPTIVE), ti.i32)
    return ti.select(u < thr, 0, 1)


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


@ti.func
def quantised(v, r, on):
    """v rounded to a multiple of r / 255 (the 8-bit readings over a range r) where on; no
    clipping. A multiplication by 255 / r, not a division (the same in float64, NumPy)."""
    return ti.select(on != 0, ti.floor(v * (255.0 / r) + 0.5) * (r / 255.0), v)


@ti.func
def noisy_reading(h, d, hq, g, p: ti.template()):
    """The real sensors' readings (docs/model.md "Reality gap") of one robot in one period: true
    distances d (4,) m, relative headings hq (4,) rad and field g -> the same three, noisy. h is the
    robot's step key (`noise.at_step` of its stream at the period): Gaussian noise, 8-bit
    quantisation over the ranges (sensor_range, 2 pi, field_max), then per-quadrant dropout
    (sensor_range and 0 rad). Selects and integer hashing only: the lanes still vectorise."""
    return noisy_reading_of(h, d, hq, g, p.noise_d, p.noise_h, p.noise_g, p.sensor_range,
                            p.field_max, p.quantise, p.dropout)  # fmt: skip


@ti.func
def noisy_reading_of(h, d, hq, g, sigma_d, sigma_h, sigma_g, range_d, range_g, on, dropout):
    """`noisy_reading` with the settings of `Params` as values (noise_d, noise_h, noise_g,
    sensor_range, field_max, quantise, dropout): the lanes kernel passes copies of them that
    live in thread-local arrays (`kernels_lanes.sense_lanes` says why)."""
    for q in ti.static(range(4)):
        dn = noisy_value(d[q], h, noise.CHANNEL_DISTANCE + q, sigma_d, range_d, on)
        hn = noisy_value(hq[q], h, noise.CHANNEL_BEARING + q, sigma_h, TWO_PI, on)
        gone = lost(h, q, dropout)
        d[q] = ti.select(gone, range_d, dn)
        hq[q] = ti.select(gone, 0.0, hn)
    return d, hq, noisy_value(g, h, noise.CHANNEL_FIELD, sigma_g, range_g, on)


@ti.func
def noisy_value(v, h, channel: ti.template(), sigma, r, on):
    """One reading v with Gaussian noise sigma from `channel` of the step key h, then (where
    on != 0) on the 8-bit grid of range r. Scalars, not Params: loads from the struct inside a
    lane loop keep LLVM from vectorising it."""
    return quantised(v + sigma * noise.normal8_at(h, channel), r, on)


@ti.func
def lost(h, q: ti.template(), threshold):
    """Whether quadrant q's reading is lost (dropout below threshold) at the step key h."""
    return noise.uniform_at(h, noise.CHANNEL_DROPOUT + q // 2, q % 2) < threshold
