"""Seeds, spawns, reservoirs, optimiser generators and re-test keys (docs/model.md §6), drawn
on the host from NumPy streams.

Everything random that affects results comes from here, so the same experiment seed gives the
same spawns and reservoirs in any implementation and with any thread count or backend.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import SimConfig

# Spawn-seed purposes (the first key word); 5 is the calibration's (study/calibrate.py).
PURPOSES = {"evolution": 0, "crossval": 1, "scalability": 2, "behaviour": 3, "retest": 4,
            "robustness": 6, "ratios": 7, "adaptive": 8}  # fmt: skip
RESERVOIR_PURPOSE = 9
OPTIMISER_PURPOSE = 10  # the generator of run k's optimiser, shared by run k of every arena
START_WEIGHTS_PURPOSE = 11  # a candidate's fixed array (the Hebbian starting weights)


def spawn_seed(
    experiment_seed: int, purpose: int, run: int, generation: int, candidate: int, repetition: int
) -> int:
    """The spawn seed of one (run, generation, candidate, repetition) for a purpose (0..4)."""
    ss = np.random.SeedSequence(
        int(experiment_seed), spawn_key=(purpose, run, generation, candidate, repetition)
    )
    return int(ss.generate_state(1, np.uint64)[0])


def spawn_seeds(
    experiment_seed: int, purpose: int, runs, generation: int, candidates: int, repetitions: int
) -> np.ndarray:
    """Seeds for whole generations: (len(runs), candidates, repetitions) uint64."""
    runs = list(runs)
    out = np.empty((len(runs), candidates, repetitions), dtype=np.uint64)
    for a, run in enumerate(runs):
        for c in range(candidates):
            for r in range(repetitions):
                out[a, c, r] = spawn_seed(experiment_seed, purpose, run, generation, c, r)
    return out


def reservoir(cfg: SimConfig, experiment_seed: int, run: int) -> np.ndarray:
    """The fixed hidden weights of run k: U(-s, s) of shape cfg.reservoir_shape, float64.

    With groups, one reservoir per group (docs/followups.md), (G, ...): group 0's is the
    homogeneous draw (key (9, k)), group g > 0's comes from its own key (9, k, g), so group 0 of
    a heterogeneous run has the reservoir of the homogeneous run k."""
    one = cfg.reservoir_shape if cfg.groups is None else cfg.reservoir_shape[1:]
    s = cfg.reservoir_range
    draws = []
    for group in range(cfg.n_controllers):
        key = (RESERVOIR_PURPOSE, run) if group == 0 else (RESERVOIR_PURPOSE, run, group)
        rng = np.random.default_rng(np.random.SeedSequence(int(experiment_seed), spawn_key=key))
        draws.append(rng.uniform(-s, s, size=one))
    return draws[0] if cfg.groups is None else np.stack(draws)


def start_weights(cfg: SimConfig, experiment_seed: int, run: int, generation: int,
                  candidate: int) -> np.ndarray:  # fmt: skip
    """The fixed array of one candidate, for a controller whose layout draws it per candidate
    (fixed_per = "candidate": the Hebbian starting weights): N(0, fixed_sd^2) of shape
    cfg.reservoir_shape, float64, from the key (11, run, generation, candidate) (group g > 0:
    (11, run, generation, candidate, g)). Every repetition of the candidate, and every re-test
    of it, starts from these (the key is stored with each best controller)."""
    lay = cfg.layout
    draws = []
    for group in range(cfg.n_controllers):
        key = (START_WEIGHTS_PURPOSE, run, generation, candidate) + ((group,) if group else ())
        rng = np.random.default_rng(np.random.SeedSequence(int(experiment_seed), spawn_key=key))
        draws.append(rng.normal(0.0, lay.fixed_sd, size=lay.fixed_shape))
    return draws[0] if cfg.groups is None else np.stack(draws)


def run_fixed(cfg: SimConfig, experiment_seed: int, run: int) -> np.ndarray:
    """A run's fixed array as its log stores it: the reservoir (fixed_per = "run"), or an
    empty (0,) array where each candidate draws its own (`start_weights`) or there is none."""
    if cfg.layout.fixed_per == "run":
        return reservoir(cfg, experiment_seed, run)
    return np.zeros((0,))


def candidate_fixed(cfg: SimConfig, experiment_seed: int, run: int, generation: int,
                    population: int, run_array: np.ndarray) -> np.ndarray:  # fmt: skip
    """(population,) + cfg.reservoir_shape: each candidate's fixed array in one generation of
    run k: the run's (`run_fixed`) repeated, or each one's `start_weights`."""
    if cfg.layout.fixed_per == "candidate":
        return np.stack([start_weights(cfg, experiment_seed, run, generation, c)
                         for c in range(population)])  # fmt: skip
    return np.broadcast_to(
        run_array.reshape(cfg.reservoir_shape), (population, *cfg.reservoir_shape)
    )


def de_generator(experiment_seed: int, run: int) -> np.random.Generator:
    """The optimiser's generator of run k: default_rng(SeedSequence(seed, spawn_key=(10, k)))."""
    return np.random.default_rng(
        np.random.SeedSequence(int(experiment_seed), spawn_key=(OPTIMISER_PURPOSE, run))
    )


def arena_millimetres(length: float) -> int:
    """An arena size (m) as an integer seed-key component, in millimetres."""
    return int(round(length * 1000))


def retest_seeds(seed: int, purpose: str, arena_mm: int, candidate: int, reps: int) -> np.ndarray:
    """(reps,) uint64 held-out spawn seeds of a re-test (docs/model.md §6, purposes 1-3): key
    (q, 0, 0, arena_mm, r) for crossval (one set per test arena, shared by all controllers),
    (q, 0, arena_mm, candidate, r) for scalability (candidate = N) and behaviour."""
    q = PURPOSES[purpose]
    if purpose == "crossval":
        keys = [(0, 0, arena_mm, r) for r in range(reps)]
    else:
        keys = [(0, arena_mm, candidate, r) for r in range(reps)]
    return np.array([spawn_seed(seed, q, *k) for k in keys], dtype=np.uint64)


def wrap_angles(a) -> np.ndarray:
    """Angles (rad) to [-pi, pi); angles already there are returned unchanged (bit for bit)."""
    a = np.asarray(a, dtype=np.float64)
    out = np.where((a >= -np.pi) & (a < np.pi), a, np.mod(a + np.pi, 2 * np.pi) - np.pi)
    return np.where(out >= np.pi, out - 2 * np.pi, out)


SPAWN_SCALE = 0.4  # spawn_distance at the rules' scale s = 1 (docs/followups.md)


def spawn_box(cfg: SimConfig, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """Step 1 of docs/model.md §6: the box centre (2,) m, drawn from rng, and its side w (m).

    The centre follows cfg.spawn_centre_rule (docs/followups.md), with c = L / 2 and
    s = spawn_distance / 0.4: "ring" c + spawn_distance L (sin a, cos a), a ~ U(0, 2 pi)
    (docs/model.md
    §6); "corner" 0.9 L s (sin a, cos a) from the (0, 0) corner, a ~ U(0, pi / 2);
    "line_y" (u, c + 0.4 L) and "line_x" (c + 0.4 L, u), u ~ U(c - 0.4 L s, c + 0.4 L s).
    Each rule takes one draw from rng."""
    L, w = cfg.arena_size, cfg.spawn_box_side
    rule = cfg.spawn_centre_rule
    if rule == "ring":
        alpha = rng.uniform(0.0, 2 * np.pi)
        centre = np.array([L / 2, L / 2]) + cfg.spawn_distance * L * np.array(
            [math.sin(alpha), math.cos(alpha)]
        )
    elif rule == "corner":
        alpha = rng.uniform(0.0, np.pi / 2)
        reach = 0.9 * L * cfg.spawn_distance / SPAWN_SCALE
        centre = reach * np.array([math.sin(alpha), math.cos(alpha)])
    else:  # "line_x", "line_y"
        c, half = L / 2, cfg.spawn_distance * L  # 0.4 L s
        u = rng.uniform(c - half, c + half)
        edge = c + SPAWN_SCALE * L
        centre = np.array([edge, u] if rule == "line_x" else [u, edge])
    if cfg.walls:
        lo, hi = cfg.robot_radius + w / 2, L - cfg.robot_radius - w / 2
        if lo > hi:
            raise ValueError(
                f"spawn_box: a spawn box of side {w:.3f} m for n_robots = {cfg.n_robots} does "
                f"not fit inside the walls of a {L} m arena"
            )
        centre = np.clip(centre, lo, hi)
    return centre, w


def spawn_locus(cfg: SimConfig, points: int = 200) -> np.ndarray:
    """Where the rule can put a box centre (before any wall shift): a polyline (points, 2) m,
    the ring, the arc or the segment of `spawn_box` (for figures)."""
    L, rule = cfg.arena_size, cfg.spawn_centre_rule
    u = np.linspace(0.0, 1.0, points)
    if rule in ("ring", "corner"):
        a = u * (2 * np.pi if rule == "ring" else np.pi / 2)
        r = cfg.spawn_distance * L * (1.0 if rule == "ring" else 0.9 / SPAWN_SCALE)
        base = L / 2 if rule == "ring" else 0.0
        return np.stack([base + r * np.sin(a), base + r * np.cos(a)], axis=-1)
    c, half, edge = L / 2, cfg.spawn_distance * L, L / 2 + SPAWN_SCALE * L
    v = c - half + 2 * half * u
    along = np.full_like(v, edge)
    return np.stack([along, v] if rule == "line_x" else [v, along], axis=-1)


def spawn_one(cfg: SimConfig, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """One swarm's spawn: positions (N, 2) m and headings (N,) rad in [-pi, pi), float64."""
    rng = np.random.default_rng(int(seed))
    n = cfg.n_robots
    centre, w = spawn_box(cfg, rng)
    placed = np.empty((n, 2))
    near = _SpacingGrid(centre - w / 2, cfg.spawn_spacing)
    for i in range(n):
        for _ in range(cfg.spawn_max_draws):
            p = centre + rng.uniform(-w / 2, w / 2, size=2)
            if near.free(p):
                placed[i] = p
                near.add(p)
                break
        else:
            raise ValueError(
                f"n_robots: cannot place {n} robots at least spawn_spacing = {cfg.spawn_spacing} m "
                f"apart in a {w:.3f} m spawn box (robot {i} failed {cfg.spawn_max_draws} draws)"
            )
    headings = wrap_angles(rng.uniform(0.0, 2 * np.pi, size=n))
    return placed, headings


class _SpacingGrid:
    """The robots placed so far, in square cells a little wider than the spacing, so that the
    spacing test of a draw looks at the 3 x 3 cells around it instead of every robot (linear
    instead of quadratic in N). The test is the all-pairs one, bit for bit: a robot in another
    cell is more than a cell side, hence more than the spacing, away along one axis, and every
    robot it does look at gives the same d^2 = dx^2 + dy^2 in float64 as the all-pairs test."""

    def __init__(self, origin: np.ndarray, spacing: float):
        self.x0, self.y0 = float(origin[0]), float(origin[1])
        self.spacing2 = spacing**2
        self.side = spacing * 1.001 + 1e-9
        self.cells: dict[tuple[int, int], list[tuple[float, float]]] = {}

    def _cell(self, x: float, y: float) -> tuple[int, int]:
        return math.floor((x - self.x0) / self.side), math.floor((y - self.y0) / self.side)

    def free(self, p: np.ndarray) -> bool:
        """Whether p is at least the spacing from every robot placed (d^2 >= spacing^2)."""
        if self.spacing2 == 0.0:
            return True
        x, y = float(p[0]), float(p[1])
        cx, cy = self._cell(x, y)
        for gx in (cx - 1, cx, cx + 1):
            for gy in (cy - 1, cy, cy + 1):
                for qx, qy in self.cells.get((gx, gy), ()):
                    dx, dy = qx - x, qy - y
                    if dx * dx + dy * dy < self.spacing2:
                        return False
        return True

    def add(self, p: np.ndarray) -> None:
        if self.spacing2 > 0.0:
            x, y = float(p[0]), float(p[1])
            self.cells.setdefault(self._cell(x, y), []).append((x, y))


def spawn(cfg: SimConfig, seeds) -> tuple[np.ndarray, np.ndarray]:
    """Spawns for seeds (S,): positions (S, N, 2) and headings (S, N), float64."""
    seeds = check_seeds(seeds, ndim=1)
    pos = np.empty((len(seeds), cfg.n_robots, 2))
    head = np.empty((len(seeds), cfg.n_robots))
    for s, seed in enumerate(seeds):
        pos[s], head[s] = spawn_one(cfg, int(seed))
    return pos, head


def check_seeds(seeds, ndim: int, name: str = "seeds") -> np.ndarray:
    """Seeds as a uint64 array of `ndim` dimensions; non-negative integers only."""
    arr = np.asarray(seeds)
    if arr.ndim != ndim or arr.size == 0:
        want = "(S,)" if ndim == 1 else "(P, R)"
        raise ValueError(
            f"{name}: expected a non-empty integer array of shape {want}, got {arr.shape}"
        )
    if arr.dtype.kind not in "iu":
        raise ValueError(f"{name}: expected integers, got dtype {arr.dtype}")
    if arr.dtype.kind == "i" and np.any(arr < 0):
        raise ValueError(f"{name}: expected non-negative integers")
    return arr.astype(np.uint64)
