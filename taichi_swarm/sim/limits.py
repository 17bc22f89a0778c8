"""Memory checked before a simulation allocates anything (docs/model.md, "Limits").

An arena's field grid is n_cells x n_cells float32 (n_cells = L / cell_size), kept on the host
and copied to the device, and building it takes float64 temporaries: a 500 m arena in 0.04 m
cells is 1.6·10⁸ cells, about 7 GiB while it is built. `check_fits` adds up what the simulators
of a run will hold, compares it with the memory this machine has available, and raises a
one-line `FieldError` naming the arena, the cell size and the GiB, before any file is written
or any array allocated. No Taichi here: the command line checks its input with it first.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..config import N_HIDDEN, N_INPUTS, FieldError, SimConfig

GiB = 2**30
# Bytes per grid cell: the peak while `landscapes.field_grid` builds it (float64 coordinate and
# distance temporaries; measured with tracemalloc: 40 for "circle", 48 for "bimodal"), and what
# a Simulator keeps (the float32 grid on the host and its device copy).
GRID_BUILD_BYTES = 48
GRID_KEEP_BYTES = 8
NEAR_LIST = 17  # neighbours.MAX_NEAR + 1 entries per robot in the collision lists
TILE_TERMS = 15  # kernels_tiles.N_TERMS (tests/sim/test_limits.py checks the two agree)


def grid_cells(cfg: SimConfig) -> int:
    return cfg.n_cells**2


def swarm_bytes(cfg: SimConfig) -> int:
    """Bytes per swarm of a Simulator's arrays and of its spawn on the host (float64 drawn,
    float32 copied), plus the neighbour-grid scratch when the grid is used."""
    n = cfg.n_robots
    state = n * (8 + 4 + 8 + 8)  # positions, headings, commands, displacements (float32)
    controller = 4 * (2 * N_HIDDEN + 2 * N_HIDDEN * N_INPUTS) + 4
    spawn = n * (24 + 12)
    grid = 0
    if cfg.uses_grid:  # cell_start (<= 8N + 17 buckets), cell_items, robot_cell, near, ref,
        # and the tiles' per-robot terms (kernels_tiles.N_TERMS float32)
        grid = 4 * (8 * n + 17) + 4 * n + 4 * n + 4 * NEAR_LIST * n + 8 * n + 4 * TILE_TERMS * n
    return state + controller + spawn + grid


def simulator_bytes(cfg: SimConfig, n_swarms: int) -> int:
    """What a Simulator of n_swarms swarms holds once built (no traces or recordings); a field
    switch keeps a second grid."""
    grids = 1 if cfg.switch_landscape is None else 2
    return grids * GRID_KEEP_BYTES * grid_cells(cfg) + int(n_swarms) * swarm_bytes(cfg)


def available_bytes() -> int | None:
    """Memory this process may still use: the least of the system's available memory
    (/proc/meminfo MemAvailable) and the room left under a cgroup limit; the physical memory
    where neither is known; None where nothing is."""
    found = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                found.append(int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    for limit, usage in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                         ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                          "/sys/fs/cgroup/memory/memory.usage_in_bytes")):  # fmt: skip
        try:
            cap = Path(limit).read_text().strip()
            if cap != "max" and int(cap) < 2**60:
                found.append(int(cap) - int(Path(usage).read_text().strip()))
        except (OSError, ValueError):
            pass
    if found:
        return max(0, min(found))
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_fits(needs: list[tuple[SimConfig, int]], available: int | None = None,
               extra: list[tuple[str, int, str, str]] = ()) -> None:  # fmt: skip
    """FieldError unless the simulators `needs` = [(config, swarms), ...] fit into memory at
    once (each holds its grid and swarms; the largest grid is built last, at its peak), with the
    arrays `extra` = [(field, bytes, what they are, what to do), ...] held beside them (an
    optimiser's, such as MAP-Elites' archives): the error names the field of the largest part."""
    if not needs and not extra:
        return
    available = available_bytes() if available is None else available
    if available is None:
        return
    kept = sum(simulator_bytes(cfg, s) for cfg, s in needs)
    build = max((GRID_BUILD_BYTES * grid_cells(cfg) for cfg, _ in needs), default=0)
    others = sum(e[1] for e in extra)
    total = kept + build + others
    if total <= available:
        return
    have = f"this machine has {available / GiB:.1f} GiB available"
    if others >= total / 2:  # the optimiser's arrays are what does not fit
        field, size, what, advice = max(extra, key=lambda e: e[1])
        raise FieldError(field, f"{what} need about {size / GiB:.3g} GiB, and {have}; {advice}")
    grids = build + sum(GRID_KEEP_BYTES * grid_cells(cfg) for cfg, _ in needs)
    if grids >= total / 2:  # the field grids are what does not fit: name the largest
        cfg = max((cfg for cfg, _ in needs), key=grid_cells)
        n = format(cfg.n_cells, "g")
        raise FieldError(
            "arena_size", f"a {cfg.arena_size:g} m arena in cells of cell_size = "
            f"{cfg.cell_size:g} m is a {n} x {n} field grid: about {total / GiB:.3g} GiB to build "
            f"and hold, and {have}; use a larger cell_size or a smaller arena",
        )  # fmt: skip
    cfg, swarms = max(needs, key=lambda cs: cs[1] * swarm_bytes(cs[0]))
    raise FieldError(
        "n_robots", f"{swarms} swarms of {cfg.n_robots} robots need about {total / GiB:.3g} GiB "
        f"of arrays, and {have}; use fewer swarms (runs, population, repetitions) or robots",
    )  # fmt: skip
