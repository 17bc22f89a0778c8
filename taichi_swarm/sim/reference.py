"""Plain NumPy float64 reference of the swarm model: the test oracle and the benchmark baseline.

Written from docs/model.md alone, independently of the Taichi kernels:
§1 (world: field sampling, walls), §2 (robot: wheels, midpoint substep, Jacobi
collision passes), §3 (one period: sense, record, act, move; fitness and traces),
§4 (the controllers: each one's NumPy `reference`, `sim.controllers`, since a
controller is written once per language), §5 (repetitions, minimum over R) and
§6 (spawn from seeds, exactly); docs/followups.md (heterogeneous swarms and the
adaptive controller). Every number comes from `SimConfig`.

Arrays are batched over S swarms and N robots. Pairwise arrays are (S, N, N) with [s, i, j] =
"robot j as seen from robot i". Lengths in m, times in s, angles in rad, field values in 0..G_max.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import SimConfig
from . import measures as msr
from . import noise, tasks
from .controllers import controller_for, unit_command_np
from .landscapes import field_grid, switch_grid

TWO_PI = 2.0 * np.pi
COINCIDENT = 1e-9  # m: centres closer than this are pushed apart along +-x (docs/model.md §2)


def wrap(angle):
    """Angles (any shape, rad) to [-pi, pi). Values already in [-pi, pi) are returned unchanged."""
    a = np.asarray(angle, dtype=np.float64)
    w = np.where((a >= -np.pi) & (a < np.pi), a, np.mod(a + np.pi, TWO_PI) - np.pi)
    return np.where(w >= np.pi, w - TWO_PI, w)[()]  # the guard catches mod rounding up to 2 pi


def spawn(cfg: SimConfig, seeds) -> tuple[np.ndarray, np.ndarray]:
    """docs/model.md §6: seeds int (S,) -> positions (S, N, 2) m, headings (S, N) rad in [-pi, pi).

    Per swarm, one `default_rng(seed)` draws in this order: the box angle, then robot by robot
    positions (rejection until `spawn_spacing` from every robot already placed), then headings.
    """
    L, r, n = cfg.arena_size, cfg.robot_radius, cfg.n_robots
    w, spacing = cfg.spawn_box_side, cfg.spawn_spacing
    seeds = np.asarray(seeds).reshape(-1)
    centre = np.array([L / 2, L / 2])
    positions = np.empty((len(seeds), n, 2))
    headings = np.empty((len(seeds), n))
    for s, seed in enumerate(seeds):
        rng = np.random.default_rng(int(seed))
        b = _box_centre(cfg, rng, centre)
        if cfg.walls:  # shift per axis so that [b - w/2, b + w/2] lies in [r, L - r]
            lo, hi = r + w / 2, L - r - w / 2
            if lo > hi:
                raise ValueError(f"spawn_box: a {w:.4g} m box does not fit inside the walls")
            b = np.clip(b, lo, hi)
        placed = positions[s]
        for i in range(n):
            for _ in range(cfg.spawn_max_draws):
                p = b + rng.uniform(-w / 2, w / 2, size=2)
                if i == 0 or np.hypot(*(placed[:i] - p).T).min() >= spacing:
                    break
            else:
                raise ValueError(
                    f"spawn: cannot place robot {i} of n_robots={n} at least spawn_spacing="
                    f"{spacing} m from the others in a box of side w={w:.4g} m after "
                    f"spawn_max_draws={cfg.spawn_max_draws} draws (seed {int(seed)})"
                )
            placed[i] = p
        headings[s] = wrap(rng.uniform(0.0, TWO_PI, size=n))
    return positions, headings


def _box_centre(cfg: SimConfig, rng, centre: np.ndarray) -> np.ndarray:
    """docs/model.md §6 step 1, or a follow-up's rule (docs/followups.md), with the rule's
    scale s = spawn_distance / 0.4 and one draw from rng."""
    L, d = cfg.arena_size, cfg.spawn_distance
    rule = cfg.spawn_centre_rule
    if rule == "ring":
        alpha = rng.uniform(0.0, TWO_PI)
        return centre + d * L * np.array([np.sin(alpha), np.cos(alpha)])
    s = d / 0.4
    if rule == "corner":  # 27 s m from the peak corner in the 30 m arena
        alpha = rng.uniform(0.0, np.pi / 2)
        return 0.9 * L * s * np.array([np.sin(alpha), np.cos(alpha)])
    u = rng.uniform(L / 2 - 0.4 * L * s, L / 2 + 0.4 * L * s)
    far = L / 2 + 0.4 * L
    return np.array([far, u]) if rule == "line_x" else np.array([u, far])


def sample_field(cfg: SimConfig, grid: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """G at robot centres (docs/model.md §1): positions (S, N, 2) m -> (S, N), 0 outside [0, L)^2.

    grid is `field_grid(cfg)`, [j, i] = (y cell, x cell); cell i = floor(x / cell_size).
    """
    x, y = positions[..., 0], positions[..., 1]
    L = cfg.arena_size
    inside = (x >= 0) & (x < L) & (y >= 0) & (y < L)
    # The clip only matters for x just below L, where x / cell_size may round up to n_cells.
    i = np.clip(
        np.floor(np.where(inside, x, 0.0) / cfg.cell_size).astype(np.int64), 0, grid.shape[1] - 1
    )
    j = np.clip(
        np.floor(np.where(inside, y, 0.0) / cfg.cell_size).astype(np.int64), 0, grid.shape[0] - 1
    )
    return np.where(inside, grid[j, i].astype(np.float64), 0.0)


def _pairs(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Offsets p_j - p_i (S, N, N, 2) m and distances ||p_j - p_i|| (S, N, N) m."""
    delta = positions[:, None, :, :] - positions[:, :, None, :]
    return delta, np.hypot(delta[..., 0], delta[..., 1])


def _quadrant(bearing: np.ndarray) -> np.ndarray:
    """Quadrant of bearings in [-pi, pi), half-open as in docs/model.md §3: 0 front, 1 left, 2 back,
    3 right."""
    q = np.full(bearing.shape, 2, dtype=np.int64)  # back: [3 pi/4, pi) U [-pi, -3 pi/4)
    q[(bearing >= -np.pi / 4) & (bearing < np.pi / 4)] = 0
    q[(bearing >= np.pi / 4) & (bearing < 3 * np.pi / 4)] = 1
    q[(bearing >= -3 * np.pi / 4) & (bearing < -np.pi / 4)] = 3
    return q


def map_offset(cfg: SimConfig, t: float) -> np.ndarray:
    """docs/model.md "Changing fields": how far the moving map has travelled at t s, (2,) m.
    "line": v t along the heading h; "circle": along h at first, turning left on a circle of
    radius R, so after an arc v t the offset is the chord R (sin(h + a) - sin h, cos h -
    cos(h + a)), a = v t / R."""
    v, h = cfg.field_speed, cfg.field_heading
    if cfg.field_motion == "line":
        return v * t * np.array([np.cos(h), np.sin(h)])
    if cfg.field_motion == "circle":
        r = cfg.field_orbit
        a = v * t / r
        return r * np.array([np.sin(h + a) - np.sin(h), np.cos(h) - np.cos(h + a)])
    return np.zeros(2)


def quantise(v, r):
    """The 8-bit readings over a range r: v rounded to a multiple of r / 255 (half up), no
    clipping."""
    return np.floor(v * (255 / r) + 0.5) * (r / 255)


def noisy_readings(cfg: SimConfig, dist, h, g, keys, step: int):
    """The real sensors (docs/model.md "Reality gap"): true distances
    dist (S, N, 4) m, relative headings h (S, N, 4) rad and field g (S, N) -> the readings,
    from the stream at (keys (S, 2), robot, step = period since the spawn): Gaussian noise,
    8-bit quantisation over (sensor_range, 2 pi, field_max), then per-quadrant dropout."""
    sd, sh, sg = cfg.noise.sigmas
    robots = np.arange(g.shape[1])
    z = [noise.normal8_np(keys, robots, step, c) for c in range(noise.CHANNEL_DISTANCE, 10)]
    dist = dist + sd * np.stack(z[0:4], axis=-1)
    h = h + sh * np.stack(z[4:8], axis=-1)
    g = g + sg * z[8]
    if cfg.noise.quantise:
        dist = quantise(dist, cfg.sensor_range)
        h = quantise(h, TWO_PI)
        g = quantise(g, cfg.field_max)
    u = np.stack([noise.uniform_np(keys, robots, step, noise.CHANNEL_DROPOUT + q // 2, q % 2)
                  for q in range(4)], axis=-1)  # fmt: skip
    lost = u < noise.threshold(cfg.noise.dropout)
    return np.where(lost, cfg.sensor_range, dist), np.where(lost, 0.0, h), g


def _observe(cfg, grid, positions, headings, shift=None, failed=None, keys=None, step: int = 0):
    """`observe`, plus the pairwise distances (S, N, N) for the collision count. shift (2,) m:
    the field's map has moved by it (a robot at p reads the map at p - shift). failed (S, N)
    bool: the failed robots (cfg.failures: dark ones are not seen, blind ones see nothing);
    keys (S, 2) uint32 and step (period since the spawn): the sensor noise's draw."""
    delta, d = _pairs(positions)
    bearing = wrap(np.arctan2(delta[..., 1], delta[..., 0]) - headings[:, :, None])
    seen = (d > 0) & (d <= cfg.sensor_range)
    mode = None if failed is None or cfg.failures is None else cfg.failures.mode
    if mode == "dark":
        seen = seen & ~failed[:, None, :]
    in_q = seen[..., None] & (_quadrant(bearing)[..., None] == np.arange(4))  # (S, N, N, 4)
    masked = np.where(in_q, d[..., None], np.inf)
    nearest = np.argmin(masked, axis=2)  # (S, N, 4); argmin takes the first: ties -> lower index
    dist = np.take_along_axis(masked, nearest[:, :, None, :], axis=2)[:, :, 0, :]
    empty = np.isinf(dist)
    rel = wrap(headings[:, None, :] - headings[:, :, None])  # [s, i, j] = wrap(theta_j - theta_i)
    h = np.where(empty, 0.0, np.take_along_axis(rel, nearest, axis=2))
    dist = np.where(empty, cfg.sensor_range, dist)
    g = sample_field(cfg, grid, positions if shift is None else positions - shift)
    gs = g  # the field as sensed; g stays true for the fitness
    if mode == "blind":  # every quadrant reads empty; the field reading stays
        dist = np.where(failed[..., None], cfg.sensor_range, dist)
        h = np.where(failed[..., None], 0.0, h)
    if cfg.noise is not None and keys is not None:
        dist, h, gs = noisy_readings(cfg, dist, h, g, keys, step)
    # docs/model.md writes d_q - 1 and g / 127.5 - 1: these equal 2 d_q / sensor_range - 1 and
    # g / (field_max/2) - 1 at the defaults (2 m, 255), the forms used here (inputs in [-1, 1]).
    obs = np.concatenate(
        [2 * dist / cfg.sensor_range - 1.0, h / np.pi, (gs / (cfg.field_max / 2) - 1.0)[..., None]],
        axis=-1,
    )
    return obs, np.where(empty, -1, nearest), g, d


def observe(cfg: SimConfig, grid: np.ndarray, positions: np.ndarray, headings: np.ndarray):
    """docs/model.md §3 "Sense": positions (S, N, 2), headings (S, N) ->
    obs (S, N, 9) = [d0..d3 - 1, h0..h3 / pi, g / 127.5 - 1], neighbours (S, N, 4) int
    (index of the robot perceived in quadrant q, -1 if empty) and g (S, N) in 0..field_max."""
    obs, neighbours, g, _ = _observe(cfg, grid, positions, headings)
    return obs, neighbours, g


def groups_of(cfg: SimConfig) -> np.ndarray:
    """docs/followups.md: (N,) int, robot i's group by index (0 when homogeneous)."""
    if cfg.groups is None:
        return np.zeros(cfg.n_robots, dtype=np.int64)
    return np.concatenate([np.full(size, k, dtype=np.int64) for k, size in enumerate(cfg.groups)])


def controller_params(cfg: SimConfig, genomes, w_hidden, S: int) -> np.ndarray:
    """genomes (S, cfg.genome_size) and the fixed arrays (S,) + cfg.reservoir_shape (an
    unbatched one is broadcast) -> each swarm's and group's parameters (S, G, n_params) float64,
    laid out as the kernels' (`controllers.Controller.pack`)."""
    G = cfg.n_controllers
    g = np.asarray(genomes, dtype=np.float64).reshape(S, G, -1)
    w = np.broadcast_to(np.asarray(w_hidden, dtype=np.float64), (S, *cfg.reservoir_shape))
    return np.concatenate([g, w.reshape(S, G, -1)], axis=-1)


def initial_state(cfg: SimConfig, params: np.ndarray):
    """Each robot's controller state at a reset (S, N, K) float64, or None (docs/controllers.md)."""
    S = params.shape[0]
    ctrl = np.broadcast_to(groups_of(cfg), (S, cfg.n_robots))
    st = controller_for(cfg).initial_state(params, ctrl)
    return None if st is None else st.astype(np.float64)


def commands(cfg: SimConfig, obs: np.ndarray, params: np.ndarray, state=None, ctrl=None):
    """The controllers' period (docs/controllers.md): obs (S, N, 9), params (S, G, n_params)
    (`controller_params`), state (S, N, K) or None -> (commands (S, N, 2) (v m/s, omega rad/s),
    the state after the period). With groups, robot i runs controller ctrl[s, i] (S, N)
    (default its group; docs/followups.md). Each controller's NumPy oracle is its
    `reference` (`controllers`)."""
    ctl = controller_for(cfg)
    if cfg.groups is None:
        return ctl.reference(params[:, 0], state, obs, cfg)
    ctrl = np.broadcast_to(groups_of(cfg), obs.shape[:2]) if ctrl is None else ctrl
    cmd = np.zeros((*obs.shape[:2], 2))
    new = None if state is None else np.array(state)
    for c in range(cfg.n_controllers):
        cmd_c, st_c = ctl.reference(params[:, c], state, obs, cfg)
        mine = (ctrl == c)[..., None]
        cmd = np.where(mine, cmd_c, cmd)
        if new is not None:
            new = np.where(mine, st_c, new)
    return cmd, new


def controller(cfg: SimConfig, obs: np.ndarray, genomes, w_hidden, ctrl=None) -> np.ndarray:
    """The commands (S, N, 2) (v m/s, omega rad/s) of a stateless controller: obs (S, N, 9),
    genomes (S, cfg.genome_size), w_hidden (S,) + cfg.reservoir_shape or unbatched; groups as
    in `commands`. (A stateful controller's state starts afresh: use `commands`.)"""
    params = controller_params(cfg, genomes, w_hidden, obs.shape[0])
    return commands(cfg, obs, params, initial_state(cfg, params), ctrl)[0]


def adaptive_redraws(cfg: SimConfig, t: int) -> tuple[bool, int]:
    """Whether the adaptive controller re-draws at period t, and the re-draw's index
    floor(t / interval periods) (the step of its noise key)."""
    num, den = cfg.adaptive_ratio
    idx = t * den // num
    return t == 0 or idx != (t - 1) * den // num, idx


def adaptive_choice(cfg: SimConfig, g: np.ndarray, keys: np.ndarray, idx: int) -> np.ndarray:
    """docs/followups.md: readings g (S, N) -> controller (S, N): 0 with probability P_k
    of the first band k with T_k <= g (band 0 when none is), else 1. The draw is the 24-bit
    uniform of (keys, robot, idx, adaptive channel) below round(P_k 2^24); thresholds compare
    as float32, the kernels' precision."""
    T = np.asarray(cfg.adaptive_thresholds, dtype=np.float32).astype(np.float64)
    P = np.round(np.asarray(cfg.adaptive_p) * 2**24)
    match = g[..., None] >= T
    band = np.where(match.any(axis=-1), match.argmax(axis=-1), 0)
    u = noise.bits24_np(keys, np.arange(g.shape[1]), idx, noise.CHANNEL_ADAPTIVE)
    return np.where(u < P[band], 0, 1)


def drive(cfg: SimConfig, cmd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """docs/model.md "Robot": commands (S, N, 2) (v m/s, omega rad/s) -> v_b (S, N) m/s,
    omega_b (S, N) rad/s, via clipped wheels; the same for every controller."""
    v, omega = cmd[..., 0], cmd[..., 1]
    half = cfg.turn_gain * omega * cfg.wheel_base / 2
    s = cfg.drive_scale  # the real robots' drive: s (v + offset -+ k omega b / 2)
    v_l = np.clip(s * (v + cfg.speed_offset - half), -cfg.max_wheel_speed, cfg.max_wheel_speed)
    v_r = np.clip(s * (v + cfg.speed_offset + half), -cfg.max_wheel_speed, cfg.max_wheel_speed)
    v_l, v_r = cfg.wheel_efficiency * v_l, cfg.wheel_efficiency * v_r  # what the ground realises
    return (v_l + v_r) / 2, (v_r - v_l) / cfg.turning_wheel_base


def body_velocity(cfg: SimConfig, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The study's mapping of a (S, N, 2) in [0, 1] to the command (`controllers.unit_command_np`),
    then `drive`: v_b (S, N) m/s, omega_b (S, N) rad/s."""
    return drive(cfg, unit_command_np(cfg, a))


def resolve_collisions(cfg: SimConfig, positions: np.ndarray, passes: int | None = None):
    """docs/model.md §2: `collision_iterations` Jacobi passes, positions (S, N, 2) m -> new array.

    Each pass moves robot i by sum_j (p_i - p_j)/d * (2r - d)/2 over j with d < 2r, all from the
    positions at the start of the pass; coincident pairs push along +-x, lower index towards -x.
    """
    passes = cfg.collision_iterations if passes is None else passes
    p = np.array(positions, dtype=np.float64)
    n = p.shape[1]
    two_r = 2 * cfg.robot_radius
    other = ~np.eye(n, dtype=bool)
    x_sign = np.where(np.arange(n)[:, None] < np.arange(n)[None, :], -1.0, 1.0)  # [i, j]
    for _ in range(passes):
        delta, d = _pairs(p)  # delta = p_j - p_i
        coincident = d < COINCIDENT
        safe = np.where(coincident, 1.0, d)
        ux = np.where(coincident, x_sign, -delta[..., 0] / safe)
        uy = np.where(coincident, 0.0, -delta[..., 1] / safe)
        push = np.where((d < two_r) & other, (two_r - d) / 2, 0.0)
        p = p + np.stack([(ux * push).sum(axis=2), (uy * push).sum(axis=2)], axis=-1)
    return p


def substep(
    cfg: SimConfig, positions, headings, v_b, w_b, noise_keys=None, step: int = 0, still=None
) -> tuple[np.ndarray, np.ndarray]:
    """docs/model.md §2, one dt: midpoint integration, wrap, collision passes, then walls if on.
    positions (S, N, 2) m, headings (S, N) rad, v_b (S, N) m/s, w_b (S, N) rad/s. With
    heading_noise, each heading also steps by heading_noise sqrt(dt) z, z the deviate of
    (noise_keys (S, 2) uint32, robot, step = substeps since the spawn, heading channel), except
    for the robots `still` (S, N) bool (stopped by a failure)."""
    if cfg.contact_friction > 0:  # touching at the substep's start: forward motion (1 - mu)
        _, d = _pairs(positions)
        reach = 2 * cfg.robot_radius + cfg.collision_margin
        touch = ((d < reach) & ~np.eye(d.shape[1], dtype=bool)).any(axis=2)
        v_b = np.where(touch, (1 - cfg.contact_friction) * v_b, v_b)
    mid = headings + w_b * cfg.dt / 2
    p = positions + (v_b * cfg.dt)[..., None] * np.stack([np.cos(mid), np.sin(mid)], axis=-1)
    turn = w_b * cfg.dt
    if cfg.heading_noise > 0:
        z = noise.normal_np(noise_keys, np.arange(headings.shape[1]), step, noise.CHANNEL_HEADING)
        if still is not None:
            z = np.where(still, 0.0, z)
        turn = turn + cfg.heading_noise * math.sqrt(cfg.dt) * z
    theta = wrap(headings + turn)
    p = resolve_collisions(cfg, p)
    if cfg.walls:
        p = np.clip(p, cfg.robot_radius, cfg.arena_size - cfg.robot_radius)
    return p, theta


def _record(cfg, g, neighbours, headings, d, failed=None):
    """docs/model.md §3 "Record" from sensed quantities -> f (S,), order (S,), collisions (S,).
    Order: over every other robot closer than order_radius, or ("perceived") the <= 4 sensed.
    With failures and count_failed = False, f is the mean over the working robots (0 if none)."""
    f = g.mean(axis=1) / cfg.field_max
    if failed is not None and cfg.failures is not None and not cfg.failures.count_failed:
        work = ~failed
        f = (g * work).sum(axis=1) / (np.maximum(work.sum(axis=1), 1) * cfg.field_max)
    unit = np.exp(1j * headings)  # e^{i theta}, (S, N)
    if cfg.order_neighbours == "all":
        close = (d < cfg.order_radius) & ~np.eye(d.shape[1], dtype=bool)
        count = close.sum(axis=-1)
        total = unit + (close * unit[:, None, :]).sum(axis=-1)
    else:
        valid = neighbours >= 0
        nb_unit = unit[np.arange(unit.shape[0])[:, None, None], np.maximum(neighbours, 0)]
        count = valid.sum(axis=-1)
        total = unit + np.where(valid, nb_unit, 0.0).sum(axis=-1)
    phi = np.where(count > 0, np.abs(total) / (count + 1), 0.0)
    upper = np.triu(np.ones(d.shape[1:], dtype=bool), k=1)  # unordered pairs i < j
    close = (d < 2 * cfg.robot_radius + cfg.collision_margin) & upper
    return f, phi.mean(axis=1), close.sum(axis=(1, 2)).astype(np.int64)


def _task_period(cfg, field_mean, positions, headings, g, obs, origin, failed):
    """f_k (S,) of cfg.task (`tasks.reference_period`) from the state and its readings."""
    counted = np.ones(g.shape, dtype=bool)
    if failed is not None and cfg.failures is not None and not cfg.failures.count_failed:
        counted = ~failed
    view = tasks.ReferenceView(pos=positions, heading=headings, field=g / cfg.field_max,
                               inputs=obs, start=origin, centroid=positions.mean(axis=1),
                               n=positions.shape[1], arena=cfg.arena_size)  # fmt: skip
    swarm = None
    if tasks.task_for(cfg).needs_measures:
        swarm = state_measures(cfg, positions, headings, origin)
    return tasks.reference_period(cfg, field_mean, view, swarm, counted)


def metrics(cfg: SimConfig, grid, positions, headings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """docs/model.md §3 "Record" for the state (positions (S, N, 2), headings (S, N)) ->
    f (S,) in [0, 1], order Phi (S,) in [0, 1], collisions (S,) int (pairs < 2r + margin apart)."""
    _, neighbours, g, d = _observe(cfg, grid, positions, headings)
    return _record(cfg, g, neighbours, headings, d)


def _components(edges: np.ndarray) -> int:
    """Connected components of the graph with adjacency edges (N, N) bool, by depth-first search."""
    seen = np.zeros(len(edges), dtype=bool)
    count = 0
    for start in range(len(edges)):
        if seen[start]:
            continue
        count += 1
        stack = [start]
        seen[start] = True
        while stack:
            for j in np.flatnonzero(edges[stack.pop()] & ~seen):
                seen[j] = True
                stack.append(j)
    return count


def _mean_nonzero(values: np.ndarray) -> float:
    """Mean of the non-zero entries, 0 when there are none (the original cohesion's m)."""
    nz = values[values != 0]
    return float(nz.mean()) if nz.size else 0.0


def state_measures(cfg: SimConfig, positions, headings, origin) -> dict[str, np.ndarray]:
    """The behaviour measures of one state (docs/model.md "Behaviour measures"; definitions in
    `sim.measures`), brute force: positions (S, N, 2) m, headings (S, N) rad, origin (S, N, 2)
    the positions p_i(0) -> {name: (S,)} for the names of measures.SWARM, with cohesion and
    separation as cfg.measure_definitions says."""
    original = cfg.measure_definitions == "original"
    p = np.asarray(positions, dtype=np.float64)
    S, N = p.shape[:2]
    delta, d = _pairs(p)  # [s, i, j]: p_j - p_i
    unit = np.exp(1j * np.asarray(headings, dtype=np.float64))
    other = ~np.eye(N, dtype=bool)
    radius = msr.NEIGHBOUR_RADIUS
    out = {name: np.zeros(S) for name in msr.SWARM}
    for s in range(S):
        for i in range(N):
            near = other[i] & (d[s, i] < radius)
            if near.any():
                total = unit[s, i] + unit[s, near].sum()
                out["alignment"][s] += abs(total) / (near.sum() + 1) / N
            m = (d[s, i] > 0) & (d[s, i] <= radius)
            if m.any():
                if original:  # every entry p_j - p_k, j in M_i, k any robot; zeros dropped
                    rel = p[s, m][:, None, :] - p[s][None, :, :]
                    mean = np.array([_mean_nonzero(rel[..., 0]), _mean_nonzero(rel[..., 1])])
                else:
                    mean = delta[s, i, m].mean(axis=0)
                out["cohesion"][s] += (1 - np.hypot(*mean) / 2) / N
            hits = ((d[s, i] > 0) & (d[s, i] <= msr.COLLISION_DISTANCE)).sum()
            out["separation"][s] += (hits if original else float(hits > 0)) / N
            moved = np.hypot(*(p[s, i] - np.asarray(origin, dtype=np.float64)[s, i]))
            out["movement"][s] += min(1.0, moved / msr.MOVEMENT_SCALE) / N
        out["n_groups"][s] = _components((d[s] > 0) & (d[s] < radius))
    return out


def rollout(
    cfg: SimConfig, grid, positions, headings, genomes, w_hidden, steps=None, record=False,
    record_every=1, noise_seeds=None, clock=0, grid2=None, measures=False, controller_state=None,
) -> dict:  # fmt: skip
    """docs/model.md §3: `steps` periods (None: cfg.n_periods) from s_0 = (positions (S, N, 2),
    headings (S, N)). Each period senses and records s_k, acts, then runs cfg.substeps substeps.
    noise_seeds (S,): the spawn seeds that key the noise stream (needed with heading_noise,
    noise, failures and the adaptive controller). clock: periods since the spawn at s_0 (the
    noise steps, failure times, adaptive re-draws and a changing field count from the spawn).
    Changing fields (docs/model.md): from period cfg.switch_period on the robots sense grid2
    (None: built from cfg.switch_landscape), and in period m the map moved by
    `map_offset(cfg, m control_period)`; fitness and traces read the field they sense. Groups
    (docs/followups.md): genomes (S, cfg.genome_size), w_hidden (S,) +
    cfg.reservoir_shape; each robot runs its group's controller or, with group_policy =
    "adaptive", the one drawn at its latest re-draw. controller_state (S, N, K): each robot's
    controller state at s_0 (None: as at a reset, `initial_state`).

    Returns "fitness" (S,) = mean_k f_k; "mean_field" (f_k), "order", "collisions" (S, steps);
    "final_positions" (S, N, 2), "final_headings" (S, N) = s_T; with record also "positions"
    (S, T', N, 2) and "headings" (S, T', N) of s_k for k % record_every == 0, T' = ceil(T / every);
    with groups "controllers" (S, steps, N), the controller each robot ran in each period.
    With measures: "measures", as `Simulator.run`'s (p_i(0) = the given positions), and
    "measure_traces" {name: (S, steps)} of measures.SWARM.
    """
    steps = cfg.n_periods if steps is None else int(steps)
    if steps < 1 or record_every < 1:
        raise ValueError(
            f"rollout: steps and record_every must be >= 1, got {steps}, {record_every}"
        )
    p = np.array(positions, dtype=np.float64)
    theta = wrap(np.array(headings, dtype=np.float64))
    S, N = theta.shape
    keys = None
    adaptive = cfg.group_policy == "adaptive"
    if cfg.heading_noise > 0 or cfg.noise is not None or cfg.failures is not None or adaptive:
        if noise_seeds is None:
            raise ValueError("noise_seeds: heading_noise, noise, failures and the adaptive "
                             "controller need the spawn seeds (S,)")  # fmt: skip
        keys = noise.split_seed(np.asarray(noise_seeds, dtype=np.uint64).reshape(S))
    fail_period = None
    if cfg.failures is not None:
        fail_period = noise.failure_periods(cfg.failures, cfg.control_period, keys, N)
    ctrl = np.broadcast_to(groups_of(cfg), (S, N)).copy()
    used = np.zeros((S, steps, N), dtype=np.int64)
    f, order = np.zeros((S, steps)), np.zeros((S, steps))
    collisions = np.zeros((S, steps), dtype=np.int64)
    n_rec = math.ceil(steps / record_every)
    if record:
        rec_p, rec_h = np.empty((S, n_rec, N, 2)), np.empty((S, n_rec, N))
    if cfg.switch_landscape is not None and grid2 is None:
        grid2 = switch_grid(cfg)
    origin = p.copy()
    params = controller_params(cfg, genomes, w_hidden, S)
    cstate = initial_state(cfg, params) if controller_state is None else controller_state
    traces = {name: np.zeros((S, steps)) for name in msr.SWARM}
    field = np.zeros((S, N))
    for k in range(steps):
        m = clock + k  # periods since the spawn
        now = grid2 if cfg.switch_landscape is not None and m >= cfg.switch_period else grid
        shift = None if cfg.field_motion == "none" else map_offset(cfg, m * cfg.control_period)
        failed = None if fail_period is None else fail_period <= m
        obs, neighbours, g, d = _observe(cfg, now, p, theta, shift, failed, keys, m)
        f[:, k], order[:, k], collisions[:, k] = _record(cfg, g, neighbours, theta, d, failed)
        if cfg.task:  # a task other than the field alone (`tasks`)
            f[:, k] = _task_period(cfg, f[:, k], p, theta, g, obs, origin, failed)
        if measures:
            for name, value in state_measures(cfg, p, theta, origin).items():
                traces[name][:, k] = value
            field += g / cfg.field_max
        if record and k % record_every == 0:
            rec_p[:, k // record_every], rec_h[:, k // record_every] = p, theta
        if adaptive:
            redraw, idx = adaptive_redraws(cfg, m)
            if redraw:
                ctrl = adaptive_choice(cfg, g, keys, idx)
        used[:, k] = ctrl
        cmd, cstate = commands(cfg, obs, params, cstate, ctrl)
        v_b, w_b = drive(cfg, cmd)
        still = None
        if failed is not None and cfg.failures.mode == "stop":  # motors dead
            still = failed
            v_b, w_b = np.where(still, 0.0, v_b), np.where(still, 0.0, w_b)
        for sub in range(cfg.substeps):
            p, theta = substep(cfg, p, theta, v_b, w_b, keys, m * cfg.substeps + sub, still)
    out = {"fitness": f.mean(axis=1), "mean_field": f, "order": order, "collisions": collisions,
           "final_positions": p, "final_headings": theta}  # fmt: skip
    if cstate is not None:
        out["controller_state"] = cstate
    if record:
        out["positions"], out["headings"] = rec_p, rec_h
    if measures:
        out["measure_traces"] = traces
        out["measures"] = {name: traces[name].mean(axis=1) for name in msr.SWARM}
        out["measures"].update({f"{name}_final": traces[name][:, -1]
                                for name in ("n_groups", "movement")})  # fmt: skip
        out["measures"]["robot_field"] = field / steps
        if cfg.groups is not None:
            out["measures"]["group_field"] = msr.group_field(field / steps, cfg.groups)
    if cfg.groups is not None:
        out["controllers"] = used
    return out


def evaluate(cfg: SimConfig, genomes, w_hidden, seeds, reduce: str | None = "min") -> np.ndarray:
    """docs/model.md §5: genomes (P, cfg.genome_size), w_hidden cfg.reservoir_shape or per
    candidate (P, ...), seeds (P, R) -> fitness (P,) = min over R, or (P, R) with reduce=None.

    Swarm p * R + r is candidate p spawned from seeds[p, r], the whole duration each."""
    genomes = np.asarray(genomes, dtype=np.float64).reshape(-1, cfg.genome_size)
    P = genomes.shape[0]
    seeds = np.asarray(seeds).reshape(P, -1)
    R = seeds.shape[1]
    w = np.asarray(w_hidden, dtype=np.float64)
    if w.shape == (P, *cfg.reservoir_shape):
        w = np.repeat(w, R, axis=0)
    elif w.shape != cfg.reservoir_shape:
        raise ValueError(f"w_hidden: expected {cfg.reservoir_shape} or (P, ...), got {w.shape}")
    positions, headings = spawn(cfg, seeds.reshape(-1))
    out = rollout(cfg, field_grid(cfg), positions, headings, np.repeat(genomes, R, axis=0), w,
                  noise_seeds=seeds.reshape(-1))  # fmt: skip
    fitness = out["fitness"].reshape(P, R)
    if reduce is None:
        return fitness
    if reduce == "min":
        return fitness.min(axis=1)
    raise ValueError(f"reduce: expected 'min' or None, got {reduce!r}")


__all__ = [
    "wrap", "spawn", "sample_field", "map_offset", "observe", "controller", "drive",
    "body_velocity", "noisy_readings", "resolve_collisions", "substep", "metrics",
    "state_measures", "rollout", "evaluate", "groups_of", "adaptive_redraws", "adaptive_choice",
    "commands", "controller_params", "initial_state",
]  # fmt: skip
