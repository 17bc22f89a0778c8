"""Neighbour search for large swarms: a uniform grid and Verlet lists (docs/model.md §2–3).

Per swarm, robots are counting-sorted into the buckets of a hashed uniform grid: cell
(cx, cy) = floor(p / h) goes to bucket (cy mod K) K + (cx mod K) of K x K buckets, so any
position (also far outside the arena) has a bucket and the grid needs no bounding box. With
h > the search radius, every robot within the radius of robot i lies in the 3 x 3 cells around
i's cell; with K >= 4 those are 9 distinct buckets, so each robot is visited at most once.
Buckets also hold robots of far-away cells that alias onto them; the distance test rejects
those. Sensing (`nearest`) reads such a grid directly; collision passes (`collision_pass`) and
the contact test of contact friction (`contact_test`) read per-robot neighbour lists made through
one. All give the all-pairs results bit for bit (see `see`, `pair_term` and `contact_test`;
docs/model.md). Everything runs inside the thread that owns swarm s and
writes only row s of the scratch arrays (batch first): cell_start (S, K^2 + 1), cell_items
(S, N), robot_cell (S, N), near (S, N, MAX_NEAR + 1) i32 and ref (S, N) vec2. After `build`,
bucket b holds the robots cell_items[s, cell_start[s, b] : cell_start[s, b + 1]], ascending.
No `from __future__ import annotations` here: Taichi reads the annotations.
"""

import taichi as ti

MAX_NEAR = 16  # partners per robot in a collision list (more: that robot scans all robots)
SKIN = 0.05  # m: collision lists hold partners closer than 2r + SKIN


def grid_side(n_robots: int, buckets_per_robot: float = 2.0) -> int:
    """K, buckets per side for N robots: the least power of two (so that mod K is a mask) with
    K^2 >= buckets_per_robot * N, and at least 4."""
    k = 4
    while k * k < buckets_per_robot * n_robots:
        k *= 2
    return k


@ti.func
def cell_side(radius):
    """Cell side h [m] for a search radius [m]: a little more than the radius, so that float32
    rounding of floor(p / h) (relative 6e-8 of |p| / h) cannot put two robots within the radius
    two cells apart; the 1e-3 m keeps that exact for positions up to about 9 km."""
    return radius * 1.001 + 1e-3


@ti.func
def buckets_side(cell_start: ti.template()):
    """K from cell_start's shape (S, K^2 + 1), K a power of two (see grid_side)."""
    c = cell_start.shape[1] - 1
    k = 1
    while k * k < c:
        k *= 2
    return k


@ti.func
def cell_of(q, h):
    """Cell (cx, cy) of a position q (vec2, m)."""
    return ti.cast(ti.floor(q.x / h), ti.i32), ti.cast(ti.floor(q.y / h), ti.i32)


@ti.func
def build(s, pos: ti.template(), n, h, cell_start: ti.template(), cell_items: ti.template(),
          robot_cell: ti.template()):  # fmt: skip
    """Counting sort of swarm s's robots into buckets of cells of side h."""
    k = buckets_side(cell_start)
    n_buckets = k * k
    for b in range(n_buckets + 1):
        cell_start[s, b] = 0
    for i in range(n):
        cx, cy = cell_of(pos[s, i], h)
        b = (cy & (k - 1)) * k + (cx & (k - 1))  # mod K, also for negative cells
        robot_cell[s, i] = b
        cell_start[s, b] = cell_start[s, b] + 1  # plain load/store: this thread owns row s
    for b in range(1, n_buckets):
        cell_start[s, b] = cell_start[s, b] + cell_start[s, b - 1]
    cell_start[s, n_buckets] = n
    # cell_start[b] is now the end of bucket b; fill downwards from the top index, so that
    # every bucket lists its robots in ascending order and cell_start[b] ends at its start.
    for t in range(n):
        i = n - 1 - t
        b = robot_cell[s, i]
        e = cell_start[s, b] - 1
        cell_start[s, b] = e
        cell_items[s, e] = i


@ti.func
def span(cx, cy, row, part, k):
    """Buckets [b0, b1) of row `row` (0..2) and part 0/1 of the 3 x 3 cells around (cx, cy).

    The three buckets of a row are consecutive, except where they wrap past K: part 0 is the
    run up to the row's end, part 1 the wrapped remainder (usually empty)."""
    base = ((cy + row - 1) & (k - 1)) * k
    x0 = (cx - 1) & (k - 1)
    x1 = ti.min(x0 + 3, k)
    b0 = base + x0
    b1 = base + x1
    if part == 1:
        b0 = base
        b1 = base + x0 + 3 - x1
    return b0, b1


@ti.func
def quadrant_local(lx, ly):
    """Quadrant of a point (lx, ly) in the robot's frame (x ahead, y to the left): 0 front,
    beta in [-pi/4, pi/4); 1 left, [pi/4, 3pi/4); 2 back; 3 right, [-3pi/4, -pi/4).

    Selects, not branches (a neighbour's quadrant is not predictable, and loops over robot
    lanes must vectorise), over the tests of `quadrant_masks`.
    """
    front, left, _, right = quadrant_masks(lx, ly)
    return ti.select(front, 0, ti.select(left, 1, ti.select(right, 3, 2)))


@ti.func
def quadrant_masks(lx, ly):
    """quadrant_local(lx, ly) == q for q = 0, 1, 2, 3, as four booleans: the same tests without
    the chain of selects, for the lane loops' nearest test. Front, left and right exclude one
    another (negation is exact, so lx < -ly is ly < -lx, which front's -lx <= ly denies);
    back is what none claims."""
    front = (-lx <= ly) & (ly < lx)
    left = (ly >= lx) & (ly > -lx)
    right = (ly < 0.0) & (ly <= lx) & (lx < -ly)
    return front, left, (front | left | right) == 0, right


@ti.func
def see(i, j, d, c, sn, best_d2, best_j, n_close, range2, coll2, traces: ti.template(),
        visible):  # fmt: skip
    """Fold robot j, at offset d (vec2, m) from robot i whose heading has cos c and sin sn,
    into i's nearest robot per quadrant (best_d2, best_j) and its count of robots j > i closer
    than sqrt(coll2); returns the three updated. A robot that is not `visible` (dark) only
    counts as close."""
    d2 = d.dot(d)
    if ti.static(traces):
        if j > i and d2 < coll2:
            n_close += 1
    if d2 > 0.0 and d2 <= range2 and visible:
        lx = d.x * c + d.y * sn
        ly = d.y * c - d.x * sn
        q = quadrant_local(lx, ly)
        # Nearest by the key (d^2, j), ties to the lower index (docs/model.md §3): in ascending
        # j the strict < alone does it, the tie test makes any visiting order agree.
        take = (ti.Vector([0, 1, 2, 3]) == q) & ((d2 < best_d2) | ((d2 == best_d2) & (j < best_j)))
        best_d2 = ti.select(take, d2, best_d2)
        best_j = ti.select(take, j, best_j)
    return best_d2, best_j, n_close


@ti.func
def order_term(acc, d, hj, order_r2):
    """Fold a robot at offset d (vec2, m) with heading hj into acc = (sum cos, sum sin, count)
    of the robots closer than sqrt(order_r2) (docs/model.md §3, order over every such robot)."""
    inside = d.dot(d) < order_r2
    return acc + ti.select(inside, ti.math.vec3(ti.cos(hj), ti.sin(hj), 1.0), ti.math.vec3(0.0))


@ti.func
def nearest(s, i, pos: ti.template(), head: ti.template(), n, c, sn, sensor_range, close,
            order_r2, traces: ti.template(), use_grid: ti.template(), h,
            cell_start: ti.template(), cell_items: ti.template(), dark: ti.template(),
            fail_period: ti.template(), period):  # fmt: skip
    """Robot i's nearest robot per quadrant within sensor_range [m], as (best_d2 (4,) m^2,
    best_j (4,), -1 where none), and with traces its count of robots j > i closer than close
    [m] and the order sums (sum cos, sum sin, count) of the robots closer than sqrt(order_r2).
    use_grid: candidates from the 3 x 3 cells around i of the grid `build` made with cell side
    h (h > every radius); otherwise every robot j in ascending order. dark: robots j with
    fail_period[s, j] <= period are not sensed (they still count as close and in the order)."""
    range2 = sensor_range * sensor_range
    coll2 = close * close
    best_d2 = ti.Vector([range2 + 1.0, range2 + 1.0, range2 + 1.0, range2 + 1.0])
    best_j = ti.Vector([-1, -1, -1, -1])
    n_close = 0
    acc = ti.math.vec3(0.0)
    pi = pos[s, i]
    if ti.static(use_grid):
        k = buckets_side(cell_start)
        cx, cy = cell_of(pi, h)
        for row in range(3):
            for part in range(2):
                b0, b1 = span(cx, cy, row, part, k)
                for t in range(cell_start[s, b0], cell_start[s, b1]):
                    j = cell_items[s, t]
                    if j != i:
                        d = pos[s, j] - pi
                        visible = True
                        if ti.static(dark):
                            visible = fail_period[s, j] > period
                        best_d2, best_j, n_close = see(
                            i, j, d, c, sn, best_d2, best_j, n_close, range2, coll2, traces,
                            visible,
                        )  # fmt: skip
                        if ti.static(traces):
                            acc = order_term(acc, d, head[s, j], order_r2)
    else:
        for j in range(n):
            if j != i:
                d = pos[s, j] - pi
                visible = True
                if ti.static(dark):
                    visible = fail_period[s, j] > period
                best_d2, best_j, n_close = see(
                    i, j, d, c, sn, best_d2, best_j, n_close, range2, coll2, traces, visible
                )
                if ti.static(traces):
                    acc = order_term(acc, d, head[s, j], order_r2)
    return best_d2, best_j, n_close, acc


@ti.func
def pair_push(d, two_r, coincident):
    """The push (vec2, m) on the lower-index robot lo of an overlapping pair (lo, hi) at offset
    d = p_lo - p_hi (docs/model.md §2); hi takes minus it. Coincident centres: lo towards -x."""
    dist = ti.sqrt(d.dot(d))
    push = ti.math.vec2(-(two_r - dist) * 0.5, 0.0)
    if dist >= coincident:
        push = d * ((two_r - dist) * 0.5 / dist)
    return push


@ti.func
def pair_term(acc, i, j, d, two_r, coincident):
    """acc (vec2, m) plus robot i's push from overlapping robot j at offset d = p_i - p_j: the
    pair's `pair_push` from p_lo - p_hi (d or -d, exactly), added to lo, subtracted from hi, as
    the all-pairs pass in kernels_general.substep does. Summed in ascending j, the result is the
    same bit for bit (with fast-math on, LLVM may reorder such a sum)."""
    push = pair_push(ti.select(i < j, d, -d), two_r, coincident)
    out = acc - push
    if i < j:
        out = acc + push
    return out


@ti.func
def invalidate(s, ref: ti.template()):
    """Make the next `collision_pass` of swarm s rebuild its lists (ref far from any robot)."""
    ref[s, 0] = ti.math.vec2(1e18, 1e18)


@ti.func
def near_lists(s, pos: ti.template(), n, radius, cell_start: ti.template(),
               cell_items: ti.template(), robot_cell: ti.template(), near: ti.template(),
               ref: ti.template()):  # fmt: skip
    """near[s, i] = (count, then the robots j != i closer than radius [m], ascending; the first
    MAX_NEAR of them), ref[s, i] = the positions they were found at (Verlet lists)."""
    h = cell_side(radius)
    build(s, pos, n, h, cell_start, cell_items, robot_cell)
    k = buckets_side(cell_start)
    r2 = radius * radius
    for i in range(n):
        pi = pos[s, i]
        ref[s, i] = pi
        cx, cy = cell_of(pi, h)
        m = 0
        for row in range(3):
            for part in range(2):
                b0, b1 = span(cx, cy, row, part, k)
                for t in range(cell_start[s, b0], cell_start[s, b1]):
                    j = cell_items[s, t]
                    d = pi - pos[s, j]
                    if j != i and d.dot(d) < r2:
                        if m < MAX_NEAR:  # insertion into the ascending list
                            u = m
                            while u > 0:
                                if near[s, i, u] < j:
                                    break
                                near[s, i, u + 1] = near[s, i, u]
                                u -= 1
                            near[s, i, u + 1] = j
                        m += 1
        near[s, i, 0] = m


@ti.func
def drifted(s, pos: ti.template(), ref: ti.template(), n, lim):
    """1 when some robot of swarm s has moved more than lim (m) since its Verlet list was made
    (ref), else 0: the lists' staleness test of collision_pass and contact_test."""
    lim2 = lim * lim
    stale = 0
    for i in range(n):
        d = pos[s, i] - ref[s, i]
        if d.dot(d) > lim2:
            stale = 1
    return stale


@ti.func
def collision_pass(s, pos: ti.template(), disp: ti.template(), n, two_r, coincident,
                   cell_start: ti.template(), cell_items: ti.template(),
                   robot_cell: ti.template(), near: ti.template(),
                   ref: ti.template()):  # fmt: skip
    """One Jacobi pass in gather form: disp[s, i] = robot i's summed push (m); returns the
    number of overlapping ordered pairs (0: nothing moves).

    Partners come from Verlet lists of radius 2r + SKIN, remade (via the grid) only when some
    robot has moved more than 0.45 SKIN since they were made: then any pair now closer than
    2r was closer than 2r + 0.9 SKIN there, so it is listed. Lists are ascending, so each
    robot sums its terms in ascending j, as the all-pairs pass does (same bits); a robot with
    more than MAX_NEAR listed partners scans all robots instead."""
    if drifted(s, pos, ref, n, 0.45 * SKIN):
        near_lists(s, pos, n, two_r + SKIN, cell_start, cell_items, robot_cell, near, ref)
    two_r2 = two_r * two_r
    overlaps = 0
    for i in range(n):
        pi = pos[s, i]
        acc = ti.math.vec2(0.0, 0.0)
        m = near[s, i, 0]
        if m <= MAX_NEAR:
            for u in range(m):
                j = near[s, i, u + 1]
                d = pi - pos[s, j]
                if d.dot(d) < two_r2:
                    acc = pair_term(acc, i, j, d, two_r, coincident)
                    overlaps += 1
        else:  # a pile-up (e.g. a state set by hand): every robot in ascending order
            for j in range(n):
                d = pi - pos[s, j]
                if j != i and d.dot(d) < two_r2:
                    acc = pair_term(acc, i, j, d, two_r, coincident)
                    overlaps += 1
        disp[s, i] = acc
    return overlaps


@ti.func
def contact_test(s, pos: ti.template(), disp: ti.template(), n, two_r, reach, reach2, keep_touch,
                 cell_start: ti.template(), cell_items: ti.template(),
                 robot_cell: ti.template(), near: ti.template(),
                 ref: ti.template()):  # fmt: skip
    """Contact friction's test at a substep's start: disp[s, i] = (keep_touch, 0) where some
    robot j != i has |p_j - p_i|^2 < reach2 (reach2 = reach^2 as the caller rounds it, reach =
    2r + collision_margin), else (1, 0); the flags of the all-pairs test in
    kernels_general.substep, which is a boolean "any robot within reach", so only the set of
    candidates matters, not their order, and it must hold every robot within reach.

    Candidates come from `collision_pass`'s Verlet lists (radius R = 2r + SKIN, made at the
    positions ref) where R - reach = SKIN - collision_margin >= SKIN / 2 (the default margin
    leaves 0.8 SKIN): the lists are remade first (as collision_pass would, so it then finds
    them fresh) when some robot has moved more than lim = 0.45 (R - reach) since they were
    made. Then a pair now closer than reach was closer than reach + 2 lim = R - 0.1 (R - reach)
    at ref (triangle inequality), so it is listed; the 0.1 (R - reach) >= 2.5 mm left over
    covers float32 rounding of the offsets and squares (about 1e-7 |p|) for positions up to
    some km, as collision_pass's 0.1 SKIN does. Lists are valid for collision_pass whenever
    they are for this test (lim < 0.45 SKIN), and it checks its own limit anyway. A robot with
    more than MAX_NEAR listed partners (a pile-up) scans all robots, as in collision_pass.
    With a larger margin (lists that would cover reach with too little room, or not at all),
    a grid of cell side cell_side(reach) > reach is built and each robot reads the 3 x 3
    cells around its own, which hold every robot within reach (the module docstring); that
    overwrites the sensing grid, as remaking the lists does, and no one reads it before the
    next period builds it again."""
    radius = two_r + SKIN  # the lists' radius, as collision_pass makes them
    room = radius - reach
    if room >= 0.5 * SKIN:
        if drifted(s, pos, ref, n, 0.45 * room):
            near_lists(s, pos, n, radius, cell_start, cell_items, robot_cell, near, ref)
        for i in range(n):
            pi = pos[s, i]
            keep = 1.0
            m = near[s, i, 0]
            if m <= MAX_NEAR:
                for u in range(m):
                    j = near[s, i, u + 1]  # never i
                    if (pos[s, j] - pi).norm_sqr() < reach2:
                        keep = keep_touch
            else:  # a pile-up: every robot
                for j in range(n):
                    if j != i and (pos[s, j] - pi).norm_sqr() < reach2:
                        keep = keep_touch
            disp[s, i] = ti.math.vec2(keep, 0.0)
    else:
        h = cell_side(reach)
        build(s, pos, n, h, cell_start, cell_items, robot_cell)
        k = buckets_side(cell_start)
        for i in range(n):
            pi = pos[s, i]
            keep = 1.0
            cx, cy = cell_of(pi, h)
            for row in range(3):
                for part in range(2):
                    b0, b1 = span(cx, cy, row, part, k)
                    for t in range(cell_start[s, b0], cell_start[s, b1]):
                        j = cell_items[s, t]
                        if j != i and (pos[s, j] - pi).norm_sqr() < reach2:
                            keep = keep_touch
            disp[s, i] = ti.math.vec2(keep, 0.0)
