"""The batched simulator: S swarms of N robots held in Taichi arrays (docs/model.md §3 and
docs/api.md).

`Simulator.run` advances every swarm through T controller periods in chunks, one kernel launch
per chunk: `kernels_lanes` for swarms of up to 64 robots searched over all pairs (the default
search does so up to 50), `kernels_general` for larger ones and the neighbour grid.
Traces and recordings stream into chunk-sized device buffers that exist only when asked for,
so a run without them allocates nothing per period and memory stays bounded.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from .. import backend, vector_width
from ..config import GRID_THRESHOLD, N_INPUTS, FieldError, SimConfig, check_int, fail, is_int
from . import (
    controllers,
    kernels_common,
    kernels_general,
    kernels_lanes,
    kernels_tiles,
    landscapes,
    limits,
    measures,
    neighbours,
    noise,
    plugins,
    seeds,
    tasks,
)

CHUNK_PERIODS = 500  # periods per launch; f32 chunk sums of f_k stay accurate to ~1e-6
RECORD_BUDGET = 256 * 2**20  # bytes of device buffers for recording positions and headings
# auto: lanes for N <= kernels_lanes.MAX_SMALL over all pairs, tiles with the neighbour grid
KERNELS = ("auto", "lanes", "tiles", "general")


@dataclass
class RunOutput:
    """What `Simulator.run` returns. Arrays are None unless traces/record asked for them."""

    fitness: np.ndarray  # (S,) F = mean f_k over the run's periods
    mean_field: np.ndarray | None = None  # (S, T) f_k
    order: np.ndarray | None = None  # (S, T) Phi_k
    collisions: np.ndarray | None = None  # (S, T) int32 pairs closer than 2r + margin
    positions: np.ndarray | None = None  # (S, T', N, 2) float32 m, T' = ceil(T / record_every)
    headings: np.ndarray | None = None  # (S, T', N) float32 rad
    # With measures=True (`measures`): {name: (S,) float64} time averages of measures.SWARM,
    # the last period's values of measures.FINAL, "robot_field" (S, N) and, with cfg.groups,
    # "group_field" (S, G); with traces also {name: (S, T) float32} per period of SWARM.
    measures: dict[str, np.ndarray] | None = None
    measure_traces: dict[str, np.ndarray] | None = None


@dataclass
class Chunk:
    """One chunk of a run: periods [t0, t0 + n) of the call; arrays as in RunOutput."""

    t0: int
    n: int
    fitness_sum: np.ndarray  # (S,) float64 sum of f_k over the chunk
    mean_field: np.ndarray | None = None
    order: np.ndarray | None = None
    collisions: np.ndarray | None = None
    positions: np.ndarray | None = None
    headings: np.ndarray | None = None
    measures: dict[str, np.ndarray] | None = None  # as RunOutput, over the chunk's periods
    measure_traces: dict[str, np.ndarray] | None = None


def check_array(name: str, value, shape: tuple, finite: bool = True) -> np.ndarray:
    """float64 array of exactly `shape` (None = any size there), finite, else ValueError."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a numeric array of shape {shape}") from None
    pairs = zip(arr.shape, shape, strict=False)
    if arr.ndim != len(shape) or any(w is not None and a != w for a, w in pairs):
        want = "(" + ", ".join("any" if w is None else str(w) for w in shape) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values (no NaN or inf)")
    return arr


def reservoir_batch(cfg: SimConfig, w_hidden, n: int, name: str = "w_hidden") -> np.ndarray:
    """Reservoir as (n,) + cfg.reservoir_shape: accepts cfg.reservoir_shape or (n,) + it."""
    base = cfg.reservoir_shape
    arr = np.asarray(w_hidden, dtype=np.float64) if w_hidden is not None else None
    if arr is None or arr.shape not in (base, (n, *base)):
        got = None if arr is None else arr.shape
        what = f"controller = {cfg.controller!r}"
        if cfg.groups is not None:
            what += f" and {len(cfg.groups)} groups"
        raise ValueError(f"{name}: expected shape {base} or {(n, *base)} for {what}, got {got}")
    arr = check_array(name, arr, arr.shape)
    return np.broadcast_to(arr, (n, *base))


def group_of(cfg: SimConfig) -> np.ndarray:
    """(N,) int: each robot's group, by index (robots 0 .. groups[0] - 1 are group 0, ...)."""
    if cfg.groups is None:
        return np.zeros(cfg.n_robots, np.int64)
    return np.repeat(np.arange(len(cfg.groups)), cfg.groups)


class Simulator:
    """S swarms of cfg.n_robots robots, all with their own controller (docs/api.md).

    kernel: "lanes" runs `kernels_lanes` (robots in SIMD lanes, N <= 64, all pairs), "tiles"
    `kernels_general` with the neighbour grid and the robots in tiles of SIMD lanes
    (`kernels_tiles`; any N, neighbour_search "grid" or "auto" above 64 robots),
    "general" runs `kernels_general` (any N, all pairs or the neighbour grid), "auto" the first
    where it applies (so neighbour_search = "grid" always gets the grid). The two agree to
    float32 rounding, not bit for bit (docs/model.md).
    """

    def __init__(self, cfg: SimConfig, n_swarms: int, kernel: str = "auto"):
        if not isinstance(cfg, SimConfig):
            raise ValueError(f"cfg: expected a SimConfig, got {type(cfg).__name__}")
        check_int("n_swarms", n_swarms)
        backend.ensure_init()
        import taichi as ti

        self.cfg = cfg
        self.n_swarms = S = int(n_swarms)
        N = cfg.n_robots
        limits.check_fits([(cfg, S)])  # the field grid and arrays, before allocating any
        self.grid = landscapes.field_grid(cfg)
        self._constants = kernels_common.make_params(cfg)
        if kernel not in KERNELS:
            raise ValueError(f"kernel: expected one of {', '.join(KERNELS)}, got {kernel!r}")
        if kernel == "lanes" and N > kernels_lanes.MAX_SMALL:
            raise ValueError(
                f"kernel: 'lanes' takes at most {kernels_lanes.MAX_SMALL} robots, got {N}"
            )
        if kernel == "lanes" and cfg.uses_grid:
            raise ValueError("kernel: 'lanes' searches all pairs; neighbour_search = 'grid' "
                             "needs kernel 'tiles', 'general' or 'auto'")  # fmt: skip
        if kernel == "tiles" and not cfg.uses_grid:
            raise ValueError("kernel: 'tiles' needs the neighbour grid; neighbour_search = "
                             f"{cfg.neighbour_search!r} searches all pairs for {N} robots "
                             "(give 'grid', or 'auto' above "
                             f"{GRID_THRESHOLD} robots)")  # fmt: skip
        if kernel == "auto":
            small = N <= kernels_lanes.MAX_SMALL and not cfg.uses_grid
            kernel = "lanes" if small else "tiles" if cfg.uses_grid else "general"
        self.kernel = kernel  # the rollout kernel that runs: "lanes", "tiles" or "general"
        self.lanes = kernels_lanes.lanes(N) if kernel == "lanes" else 0  # SIMD lane width
        self.tile = kernels_tiles.TILE if kernel == "tiles" else 0  # lanes per tile
        # threads that share the swarms out: a few per core on the CPU, one per swarm on a GPU
        self._tasks = kernels_common.TASKS if backend.arch() in ("x64", "arm64") else S
        self._pos = ti.ndarray(ti.math.vec2, (S, N))
        self._head = ti.ndarray(ti.f32, (S, N))
        G = cfg.n_controllers
        # The controller (controllers.base): each swarm's and group's params, each robot's
        # state, and the buffer of step's commands and observe's readings (made on first use).
        self.controller = ctl = controllers.controller_for(cfg)
        self.task = tasks.task_for(cfg)  # the fitness's terms (sim.tasks), a template too
        self._params = ti.ndarray(ti.f32, (S, G, max(ctl.n_params, 1)))
        self._params_host: np.ndarray | None = None  # what set_controllers loaded, float32
        self._state = ti.ndarray(ti.f32, (S, N, ctl.n_state) if ctl.n_state else (1, 1, 1))
        self._io = self._io_none = ti.ndarray(ti.f32, (1, 1, 1))
        # Each robot's controller: its group ("index"; the adaptive choice overwrites it).
        self._ctrl = ti.ndarray(ti.i32, (S, N) if G > 1 else (1, 1))
        self._ctrl.from_numpy(np.broadcast_to(group_of(cfg), (S, N)).astype(np.int32)
                              if G > 1 else np.zeros((1, 1), np.int32))  # fmt: skip
        self._grid = ti.ndarray(ti.f32, self.grid.shape)
        self._grid.from_numpy(self.grid)
        # Changing fields (docs/model.md): the switched field's grid, and the moving map's
        # offsets per period of a launch (filled at each launch); placeholders when off.
        self.grid2 = None if cfg.switch_landscape is None else landscapes.switch_grid(cfg)
        self._grid2 = ti.ndarray(ti.f32, (1, 1) if self.grid2 is None else self.grid2.shape)
        self._grid2.from_numpy(np.zeros((1, 1), np.float32) if self.grid2 is None else self.grid2)
        self._moving = cfg.field_motion != "none"
        self._shift = ti.ndarray(ti.f32, (CHUNK_PERIODS if self._moving else 1, 2))
        self._cmd = ti.ndarray(ti.math.vec2, (S, N))
        self._disp = ti.ndarray(ti.math.vec2, (S, N))
        self._fit = ti.ndarray(ti.f32, (S,))
        # The noise stream's keys (each swarm's spawn seed as two u32 words) and clock (periods
        # since reset): noise is a function of (seed, robot, substep), whatever the chunking.
        self._noise_keys = ti.ndarray(ti.u32, (S, 2))
        self._noise_keys.from_numpy(np.zeros((S, 2), np.uint32))
        self._clock = 0
        # Each robot's first failed period since the reset (noise.failure_periods), drawn on the
        # host from the same stream; a placeholder without failures.
        f = cfg.failures is not None
        self._fail_period = ti.ndarray(ti.i32, (S, N) if f else (1, 1))
        self._fail_period.from_numpy(np.full((S, N) if f else (1, 1), noise.NEVER, np.int32))
        # Scratch of the neighbour grid (neighbours.py), per swarm; placeholders without it.
        g = cfg.uses_grid
        K2 = neighbours.grid_side(N) ** 2
        self._cells = kernels_common.GridScratch(
            cell_start=ti.ndarray(ti.i32, (S, K2 + 1) if g else (1, 1)),
            cell_items=ti.ndarray(ti.i32, (S, N) if g else (1, 1)),
            robot_cell=ti.ndarray(ti.i32, (S, N) if g else (1, 1)),
            near=ti.ndarray(ti.i32, (S, N, neighbours.MAX_NEAR + 1) if g else (1, 1, 1)),
            ref=ti.ndarray(ti.math.vec2, (S, N) if g else (1, 1)),
        )
        # The tiles' per-robot scratch (kernels_tiles: sensing's results, heading cos / sin).
        tiled = self.kernel == "tiles"
        self._terms = ti.ndarray(ti.f32, (S, N, kernels_tiles.N_TERMS) if tiled else (1, 1, 1))
        self._buffers: dict = {}  # trace and record buffers, made on first use
        self._origin: np.ndarray | None = None  # p_i(0) of the measures: set_state's positions
        self._measures_off = {  # the measures' kernel arguments when they are off (placeholders)
            "measure_sums": ti.ndarray(ti.f32, (1, 1)),
            "measure_traces": ti.ndarray(ti.f32, (1, 1, 1)),
            "robot_field": ti.ndarray(ti.f32, (1, 1)),
            "origin": ti.ndarray(ti.math.vec2, (1, 1)),
            "measure_scratch": ti.ndarray(ti.i32, (1, 1, 1)),
        }
        self._has_state = self._has_controllers = False

    # State ------------------------------------------------------------------------------
    def reset(self, seeds_) -> None:
        """Spawn every swarm from its integer seed (S,), exactly as docs/model.md §6."""
        arr = seeds.check_seeds(seeds_, ndim=1)
        if arr.shape != (self.n_swarms,):
            raise ValueError(f"seeds: expected shape ({self.n_swarms},), got {arr.shape}")
        self.set_state(*seeds.spawn(self.cfg, arr), noise_seeds=arr)

    def set_state(self, positions, headings, noise_seeds=None, controller_state=None) -> None:
        """positions (S, N, 2) m, headings (S, N) rad (wrapped; overlaps left as they are).

        noise_seeds (S,) integers, if given, key the model's noise stream (`reset` passes the
        spawn seeds), restart its clock, draw the robots' failure times (cfg.failures) and
        start each robot's controller state afresh; otherwise the stream goes on where it was.
        controller_state (S, N, K) float32, if given, is each robot's controller state (the
        Hebbian plastic weights: `get_state(controller_state=True)`'s third array)."""
        if controller_state is not None:  # validated before anything changes
            self._check_controller_state(controller_state)
        if noise_seeds is not None:
            keys = seeds.check_seeds(noise_seeds, ndim=1)
            if keys.shape != (self.n_swarms,):
                raise ValueError(
                    f"noise_seeds: expected shape ({self.n_swarms},), got {keys.shape}"
                )
        S, N = self.n_swarms, self.cfg.n_robots
        p = check_array("positions", positions, (S, N, 2))
        h = seeds.wrap_angles(check_array("headings", headings, (S, N))).astype(np.float32)
        # Rounding to float32 can land on float32(pi), outside the kernels' [-pi, pi).
        h[h >= np.float32(np.pi)] -= np.float32(2 * np.pi)
        self._pos.from_numpy(p.astype(np.float32))
        self._head.from_numpy(h)
        self._origin = p.astype(np.float32)
        if noise_seeds is not None:
            self._noise_keys.from_numpy(noise.split_seed(keys))
            self._clock = 0
            self._reset_controller_state()
            if self.cfg.failures is not None:
                self._fail_period.from_numpy(
                    noise.failure_periods(
                        self.cfg.failures, self.cfg.control_period, noise.split_seed(keys), N
                    )
                )
        self._has_state = True
        if controller_state is not None:
            self.set_controller_state(controller_state)

    def get_state(self, controller_state: bool = False) -> tuple:
        """Current positions (S, N, 2) m and headings (S, N) rad, float32 copies; with
        controller_state, also each robot's controller state (S, N, K) float32 (None for a
        controller without state), which `set_state` takes back."""
        self._require(state=True)
        out = (self._pos.to_numpy(), self._head.to_numpy())
        return (*out, self.controller_state()) if controller_state else out

    def set_controllers(self, genomes, w_hidden) -> None:
        """genomes (S, cfg.genome_size): one controller's genes (cfg.layout; W_out's 18 for the
        reservoirs) per group, group 0's first; w_hidden, the fixed array: cfg.reservoir_shape
        or (S,) + it (the reservoir, the Hebbian starting weights; with groups (G, ...): one
        each). Each robot's controller state (cfg.layout) starts afresh from them."""
        S, G = self.n_swarms, self.cfg.n_controllers
        g = check_array("genomes", genomes, (S, self.cfg.genome_size))
        w = reservoir_batch(self.cfg, w_hidden, S)  # validate both before touching the device
        params = self.controller.pack(g.reshape(S, G, -1), w.reshape(S, G, -1))
        if params.shape[-1] == 0:  # a controller without parameters: the (S, G, 1) placeholder
            params = np.zeros((S, G, 1), np.float32)
        self._params.from_numpy(params)
        self._params_host = params
        self._has_controllers = True
        self._reset_controller_state()

    def _reset_controller_state(self) -> None:
        """Each robot's controller state as at a reset (`Controller.initial_state`)."""
        if self.controller.n_state and self._params_host is not None:
            S, N = self.n_swarms, self.cfg.n_robots
            ctrl = np.broadcast_to(group_of(self.cfg), (S, N))
            self._state.from_numpy(self.controller.initial_state(self._params_host, ctrl))

    def controller_state(self) -> np.ndarray | None:
        """Each robot's controller state (S, N, K) float32 (the Hebbian plastic weights, K =
        180), or None for a controller without state."""
        if not self.controller.n_state:
            return None
        self._require(controllers=True)
        return self._state.to_numpy()

    def set_controller_state(self, state) -> None:
        """Set each robot's controller state (S, N, K), e.g. one saved by `controller_state`
        together with `get_state` (a run resumed in the middle)."""
        self._require(controllers=True)
        self._state.from_numpy(self._check_controller_state(state))

    def _check_controller_state(self, state) -> np.ndarray:
        if not self.controller.n_state:
            raise ValueError(f"controller_state: controller = {self.cfg.controller!r} has no "
                             "state")  # fmt: skip
        shape = (self.n_swarms, self.cfg.n_robots, self.controller.n_state)
        return check_array("controller_state", state, shape).astype(np.float32)

    def controller_index(self) -> np.ndarray:
        """(S, N) int32: the controller each robot runs: its group, or with group_policy =
        "adaptive" the choice it used in the last period run (0 before any). Zeros when
        homogeneous."""
        S, N = self.n_swarms, self.cfg.n_robots
        if self.cfg.n_controllers == 1:
            return np.zeros((S, N), np.int32)
        return self._ctrl.to_numpy()

    def failed(self) -> np.ndarray:
        """(S, N) bool: the robots that have failed by the next period to run ([sim.failures]:
        a failed robot stops and still collides); all False without failures."""
        S, N = self.n_swarms, self.cfg.n_robots
        if self.cfg.failures is None:
            return np.zeros((S, N), bool)
        return self._fail_period.to_numpy() <= self._clock

    def _require(self, state: bool = False, controllers: bool = False) -> None:
        if state and not self._has_state:
            raise RuntimeError("Simulator: no state yet; call reset(seeds) or set_state first")
        if controllers and not self._has_controllers:
            raise RuntimeError("Simulator: no controllers yet; call set_controllers first")

    # Sensing and external actions -------------------------------------------------------
    def _io_buffer(self, width: int):
        import taichi as ti

        S, N = self.n_swarms, self.cfg.n_robots
        return self._buffer(f"io{width}", ti.f32, (S, N, width))

    def _sense(self, learn: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Inputs (S, N, 9) and commands (S, N, 2) of the current state, from the kernel that
        `run` uses: one period with the controller wrapped in a `controllers.Probe`, with no
        substep (nothing moves); its state (unless `learn`) and any adaptive re-draw put back."""
        probe = controllers.probe(self.controller)
        io = self._io_buffer(probe.io_width)
        keep_state = self._state.to_numpy() if self.controller.n_state and not learn else None
        keep_ctrl = self._ctrl.to_numpy() if self.cfg.group_policy == "adaptive" else None
        self._launch(*self._trace_placeholders(), 1, 0, 1, False, False, False,
                     self._measures_off, controller=probe, io=io,
                     constants=kernels_common.make_params(self.cfg, substeps=0),
                     task=tasks.FIELD)  # fmt: skip
        if keep_state is not None:
            self._state.from_numpy(keep_state)
        if keep_ctrl is not None:
            self._ctrl.from_numpy(keep_ctrl)
        out = io.to_numpy()
        return out[..., :N_INPUTS], out[..., N_INPUTS:]

    def observe(self) -> np.ndarray:
        """(S, N, 9) float32: each robot's inputs for the current state (docs/model.md
        "Sensing"), as the controller reads them in the next period (sensor noise included)."""
        self._require(state=True)
        if not self._has_controllers:  # inputs do not depend on the controller
            self.set_controllers(np.zeros((self.n_swarms, self.cfg.genome_size)),
                                 np.zeros(self.cfg.reservoir_shape))  # fmt: skip
            self._has_controllers = False
        return self._sense()[0]

    def actions(self, learn: bool = False) -> np.ndarray:
        """(S, N, 2) float32: the commands (v m/s, omega rad/s) that the controllers give for
        the current state, before the drive model. A stateful controller (the Hebbian one)
        keeps its state unchanged by this query unless `learn`: then it makes the period's
        update, so that `step(sim.actions(learn=True))` is a period of `run`, bit for bit."""
        self._require(state=True, controllers=True)
        return self._sense(learn)[1]

    def step(self, actions, traces: bool = False, record: bool = False,
             measures: bool = False) -> RunOutput:  # fmt: skip
        """One control period driven from outside: actions (S, N, 2) are each robot's command
        (v m/s, omega rad/s), which the drive model (wheel clip, the preset's mechanisms)
        turns into motion as it does a controller's; failures, noise and collisions as in
        `run`. Returns the period's RunOutput (fitness: its f_k; traces, recording and measures
        as `run(1, ...)`); the clock advances by one period. Runs on the kernel that `run` uses
        for this swarm size, so `step(actions())` repeated reproduces `run`'s positions,
        headings and traces bit for bit (not its fitness's last bits: `run` sums f_k in
        float32 per chunk)."""
        self._require(state=True)
        S, N = self.n_swarms, self.cfg.n_robots
        a = check_array("actions", actions, (S, N, 2))
        ext = controllers.external()
        io = self._io_buffer(ext.io_width)
        io.from_numpy(a.astype(np.float32))
        return self.run(1, traces, record, 1, measures, _controller=(ext, io))

    def _trace_placeholders(self):
        import taichi as ti

        one = self._buffer("none2", ti.f32, (1, 1))
        return (one, one, self._buffer("none2i", ti.i32, (1, 1)),
                self._buffer("none3v", ti.math.vec2, (1, 1, 1)),
                self._buffer("none3", ti.f32, (1, 1, 1)))  # fmt: skip

    # Rollouts ---------------------------------------------------------------------------
    def _buffer(self, name: str, dtype, shape: tuple):
        import taichi as ti

        buf = self._buffers.get(name)
        if buf is None or tuple(buf.shape) != tuple(shape):
            buf = self._buffers[name] = ti.ndarray(dtype, shape)
        return buf

    def chunk_length(self, record: bool, record_every: int) -> int:
        """Periods per launch: CHUNK_PERIODS, fewer when recording would pass RECORD_BUDGET."""
        n = CHUNK_PERIODS
        if record:
            per_row = self.n_swarms * self.cfg.n_robots * 12  # vec2 + heading, float32
            rows = max(1, RECORD_BUDGET // per_row)
            n = min(n, rows * record_every)
        return max(record_every, (n // record_every) * record_every)

    def _periods(self, steps, record_every) -> int:
        """T for a run call, with one-line errors for bad arguments."""
        T = self.cfg.n_periods if steps is None else steps
        if not (is_int(T) and T >= 1):
            fail("steps", "a positive integer or None", steps)
        if not (is_int(record_every) and record_every >= 1):
            fail("record_every", "a positive integer", record_every)
        return int(T)

    def _fill_shift(self, n: int) -> None:
        """The moving map's offsets for the n periods from the clock on (rows 0 .. n - 1)."""
        if self._moving:
            if self._shift.shape[0] < n:  # a chunk longer than CHUNK_PERIODS (record_every)
                import taichi as ti

                self._shift = ti.ndarray(ti.f32, (n, 2))
            rows = np.zeros((self._shift.shape[0], 2), np.float32)
            rows[:n] = landscapes.period_offsets(self.cfg, self._clock, n)
            self._shift.from_numpy(rows)

    def _measure_buffers(self, on: bool, traces: bool, C: int) -> dict:
        """The Launch fields of the measures: device buffers when on, placeholders when off."""
        import taichi as ti

        off = self._measures_off
        if not on:
            return off
        S, N = self.n_swarms, self.cfg.n_robots
        out = {
            "measure_sums": self._buffer("m_sums", ti.f32, (S, measures.SUMS)),
            "measure_traces": (self._buffer("m_traces", ti.f32, (S, len(measures.SWARM), C))
                               if traces else off["measure_traces"]),
            "robot_field": self._buffer("m_field", ti.f32, (S, N)),
            "origin": self._buffer("m_origin", ti.math.vec2, (S, N)),
            "measure_scratch": (self._buffer("m_scratch", ti.i32, (S, N, 3))
                                if not self.lanes else off["measure_scratch"]),
        }  # fmt: skip
        out["origin"].from_numpy(self._origin)  # every run: S N vec2 is nothing beside a rollout
        return out

    def _launch(self, mf, order, coll, rpos, rhead, n, t0, record_every, traces, record,
                measure, mbufs, controller=None, io=None, constants=None,
                task=None):  # fmt: skip
        """One chunk of n periods on the kernel for this swarm size (see module docstring);
        controller, io, constants and task replace the configuration's (`observe`, `step`)."""
        self._fill_shift(n)
        launch = kernels_common.Launch(self._fit, mf, order, coll, rpos, rhead, n, t0,
                                       record_every, self._tasks, self._noise_keys,
                                       self._clock, self._shift,
                                       fail_period=self._fail_period, **mbufs)  # fmt: skip
        cfg = self.cfg
        flags = kernels_common.Flags(controller or self.controller, task or self.task,
                                     cfg.walls, traces, record,
                                     cfg.uses_grid, cfg.heading_noise > 0,
                                     cfg.contact_friction > 0, self.grid2 is not None,
                                     self._moving, measure, cfg.noise is not None,
                                     kernels_common.failure_flag(cfg), cfg.n_controllers,
                                     cfg.group_policy == "adaptive",
                                     tiles=self.tile)  # fmt: skip
        arrays = kernels_common.SwarmArrays(self._pos, self._head, self._params, self._state,
                                            self._io_none if io is None else io, self._grid,
                                            self._grid2, self._ctrl)  # fmt: skip
        p = self._constants if constants is None else constants
        try:
            if self.lanes:
                with vector_width.for_lanes(self.lanes):  # the compile's vector width
                    kernels_lanes.run(arrays, self.lanes, p, launch, flags)
            else:
                kernels_general.run(arrays, self._cmd, self._disp, self._cells, p, launch, flags,
                                    self._terms)  # fmt: skip
        except Exception as exc:  # a plug-in's Taichi code that does not compile: one line
            parts = plugins.plugin_record(cfg)
            if not parts or not type(exc).__module__.startswith("taichi"):
                raise
            field = "controller" if "controller" in parts else "task"
            spec = cfg.controller if "controller" in parts else parts["task"][0]["spec"]
            if "controller" in parts and "task" in parts:
                spec = ", ".join([cfg.controller] + [t["spec"] for t in parts["task"]])
            lines = [x.strip() for x in str(exc).splitlines() if x.strip()]
            raise FieldError(field, f"plug-in {spec!r} failed to compile "
                             f"({type(exc).__name__}: {lines[-1] if lines else ''})"
                             ) from None  # fmt: skip

    def run_chunks(
        self, steps: int | None = None, traces: bool = False, record: bool = False,
        record_every: int = 1, measures: bool = False,
    ) -> Iterator[Chunk]:  # fmt: skip
        """Like `run`, but yields each chunk as it finishes (for streaming to disk).

        Arguments are checked at the call, before the first chunk is asked for."""
        self._require(state=True, controllers=True)
        T = self._periods(steps, record_every)
        if not isinstance(measures, bool):
            fail("measures", "true or false", measures)
        return self._chunks(T, bool(traces or record), bool(record), int(record_every), measures)

    def _chunks(self, T: int, traces: bool, record: bool, record_every: int,
                measure: bool = False, override=None) -> Iterator[Chunk]:  # fmt: skip
        import taichi as ti

        S, N = self.n_swarms, self.cfg.n_robots
        C = self.chunk_length(record, record_every)
        Cr = C // record_every
        mf = self._buffer("mean_field", ti.f32, (S, C) if traces else (1, 1))
        order = self._buffer("order", ti.f32, (S, C) if traces else (1, 1))
        coll = self._buffer("collisions", ti.i32, (S, C) if traces else (1, 1))
        rpos = self._buffer("rec_pos", ti.math.vec2, (S, Cr, N) if record else (1, 1, 1))
        rhead = self._buffer("rec_head", ti.f32, (S, Cr, N) if record else (1, 1, 1))
        # A task with measure terms has the kernel compute the measures (reported only when
        # asked); one with per-robot terms reads p_i(0), the measures' origin, too.
        computed = measure or self.task.needs_measures
        mbufs = self._measure_buffers(computed or self.task.has_robot, traces, C)
        for t0 in range(0, T, C):
            n = min(C, T - t0)
            ctl, io = override or (None, None)
            self._launch(mf, order, coll, rpos, rhead, n, t0, record_every, traces, record,
                         computed, mbufs, ctl, io)  # fmt: skip
            self._clock += n
            chunk = Chunk(t0=t0, n=n, fitness_sum=self._fit.to_numpy().astype(np.float64))
            if traces:
                chunk.mean_field = mf.to_numpy()[:, :n]
                chunk.order = order.to_numpy()[:, :n]
                chunk.collisions = coll.to_numpy()[:, :n]
            if record:
                nr = math.ceil(n / record_every)
                chunk.positions = rpos.to_numpy()[:, :nr]
                chunk.headings = rhead.to_numpy()[:, :nr]
            if measure:
                chunk.measures = measures.from_sums(
                    mbufs["measure_sums"].to_numpy(), mbufs["robot_field"].to_numpy(), n,
                    self.cfg.field_max, self.cfg.groups,
                )  # fmt: skip
                if traces:
                    tr = mbufs["measure_traces"].to_numpy()
                    chunk.measure_traces = {name: tr[:, q, :n].copy()
                                            for q, name in enumerate(measures.SWARM)}  # fmt: skip
            yield chunk

    def run(
        self, steps: int | None = None, traces: bool = False, record: bool = False,
        record_every: int = 1, measures: bool = False, _controller=None,
    ) -> RunOutput:  # fmt: skip
        """T periods from the current state (None: the whole duration); docs/model.md §3 and
        docs/api.md.

        Fitness uses fresh accumulators each call. `record` implies traces. measures: also the
        behaviour measures (`sim.measures`), time averages over this call's periods, with
        movement measured from the positions of the last reset / set_state.
        """
        if _controller is None:
            chunks = self.run_chunks(steps, traces, record, record_every, measures)
        else:  # `step`: one period of an external controller (no params needed)
            if not isinstance(measures, bool):
                fail("measures", "true or false", measures)
            chunks = self._chunks(1, bool(traces or record), bool(record), 1, measures,
                                  _controller)  # fmt: skip
        T = self._periods(steps, record_every)
        S, N = self.n_swarms, self.cfg.n_robots
        out = RunOutput(fitness=np.zeros(S))
        want_traces = traces or record
        if want_traces:
            out.mean_field = np.empty((S, T), np.float32)
            out.order = np.empty((S, T), np.float32)
            out.collisions = np.empty((S, T), np.int32)
        if record:
            Tr = math.ceil(T / record_every)
            out.positions = np.empty((S, Tr, N, 2), np.float32)
            out.headings = np.empty((S, Tr, N), np.float32)
        if measures and want_traces:
            out.measure_traces = {name: np.empty((S, T), np.float32) for name in _SWARM}
        total = np.zeros(S)
        for ch in chunks:
            total += ch.fitness_sum
            if want_traces:
                sl = slice(ch.t0, ch.t0 + ch.n)
                out.mean_field[:, sl] = ch.mean_field
                out.order[:, sl] = ch.order
                out.collisions[:, sl] = ch.collisions
            if record:
                r0 = ch.t0 // record_every
                out.positions[:, r0 : r0 + ch.positions.shape[1]] = ch.positions
                out.headings[:, r0 : r0 + ch.headings.shape[1]] = ch.headings
            if measures:
                out.measures = _combine(out.measures, ch.measures, ch.t0, ch.n)
                if want_traces:
                    for name, trace in ch.measure_traces.items():
                        out.measure_traces[name][:, ch.t0 : ch.t0 + ch.n] = trace
        out.fitness = total / T
        return out


_SWARM = measures.SWARM  # `run`'s argument `measures` hides the module there


def _combine(so_far: dict | None, chunk: dict, t0: int, n: int) -> dict:
    """The measures of periods [0, t0 + n) from those of [0, t0) and of the chunk [t0, t0 + n):
    averages weighted by their periods, the chunk's final values."""
    if so_far is None:
        return chunk
    out = dict(chunk)
    for name, value in chunk.items():
        if name not in measures.FINAL:
            out[name] = (so_far[name] * t0 + value * n) / (t0 + n)
    return out
