"""Cost growth: Taichi's rate over the batch size S (N = 14), the swarm size N (fixed S) and a
few large swarms (LARGE: N = 10 000), each row for two models side by side (MODELS).

Every row records paper evaluations per second (one swarm for 600 s), robot-substeps per second
and the wall-clock cost of one robot-substep in ns (all threads together), and the NumPy
reference's rate where it fits; the tables show the first and the last, each model's side by
side, and the cost of a model against the first (the first's rate over its).

Big rows simulate a shortened duration: `plan_periods` gives each row about the same work,
counted as S * N * (N + 16) robot-pair-substeps (the all-pairs sensing and collision passes make
one robot's substep cost about a + b N; on the neighbour grid, N > 64, the cost per robot stays
about flat, so those rows get less than `work`, down to MIN_PERIODS), so the whole suite takes a
few minutes on 2 cores; the rates are scaled to 600 s evaluations regardless, as in `bench`. A
row shorter than bench.MIN_SECONDS is repeated and its fastest run kept.

The arena grows with N as the spawn box does (side 10 m * sqrt(N / 14), at least 10 m), so every
swarm starts at the paper's density and layout. Each (S, N) is timed for every model of MODELS
back to back: "kinematic" (SimConfig's defaults, the study's ideal drive) and "paper" (the paper
preset, runs/paper.toml's calibrated drive: models.CALIBRATED); the reference runs the first
model only. Where SimConfig has a `neighbour_search` field, the search that ran is recorded.

The rows over N stop after about `work`: a second (MIN_PERIODS) at N = 1000, from the spawn,
where robots are still spread out. The whole-evaluation rows (FULL) run the paper's 600 s at a
smaller S instead, for the cost of an evaluation in which swarms aggregate and collide (at N =
1000 1.2-1.4x the first second's, docs/results/performance/README.md), against the series'
N = 14 row, whose work fills 600 s as well.

Every row also records the Simulator's Taichi arrays (memory.device_split, from their shapes):
the field grid, (L / cell_size)^2 float32 cells whatever N is (at N = 10 000 the arena is
267 m, 6683^2 cells, 170 MiB), apart from the bytes per robot of everything else (positions,
headings, commands, controller state and params, the neighbour grid's scratch, ...).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

from ..config import FieldError, SimConfig
from ..sim import limits
from ..sim.simulator import Simulator
from .memory import device_split
from .models import GROWTH_FULL as FULL
from .models import GROWTH_LARGE as LARGE
from .models import GROWTH_MODELS as MODELS
from .speed import (
    PAPER_DURATION,
    _workload,
    fastest_run,
    format_rate,
    format_ratio,
    search_used,
    time_reference,
)  # fmt: skip

S_SERIES = (1, 10, 100, 1000, 10000)  # batch sizes at N = 14
N_SERIES = (5, 14, 50, 200, 1000)  # swarm sizes at S = N_SERIES_SWARMS
N_SERIES_SWARMS = 100
LABELS = {"paper": "paper preset"}  # a model's name in the tables, where not its key
WORK = 1.5e9  # robot-pair-substeps per row, ~4 s on the project's 2-core machine
MIN_PERIODS = 10  # at least 1 s simulated
# The reference holds ~115 B per (swarm, i, j) pair at its peak (reference._observe's float64
# offsets, distances, bearings and (S, N, N, 4) quadrant masks; measured with tracemalloc) and
# costs ~0.6 us per pair and period plus ~0.5 ms of NumPy overhead per period (2-core machine).
REF_BYTES_PER_PAIR = 128
REF_MEMORY_LIMIT = 2 * 2**30  # skip the reference above this estimate
REF_SECONDS_PER_PAIR = 6e-7
REF_SECONDS_PER_PERIOD = 5e-4
REF_TARGET_SECONDS = 5.0  # the reference simulates 10-50 periods, about this long
REF_PERIODS = (10, 50)
REF_MAX_SECONDS = 30.0  # skip the reference when even 10 periods would take longer


@dataclass
class GrowthRow:
    n_swarms: int
    n_robots: int
    arena_size: float  # m
    periods: int  # controller periods simulated per timed run (600 s = 6000)
    duration: float  # s simulated per timed run
    repeats: int  # timed runs; the fastest is reported
    taichi_seconds: float  # wall time of the fastest run
    evals_per_s: float  # paper evaluations (600 s) per second
    robot_substeps_per_s: float
    ns_per_robot_substep: float  # wall-clock, all threads together
    search: str | None = None
    ref_periods: int | None = None
    ref_seconds: float | None = None
    ref_evals_per_s: float | None = None
    ratio: float | None = None
    ref_note: str = ""  # why the reference was skipped
    model: str = "kinematic"  # a key of MODELS
    # The Simulator's Taichi arrays in bytes (memory.device_split): the field grid (its host copy,
    # Simulator.grid, is as large again), the neighbour grid's scratch and the rest; per robot:
    # all but the field grid over S * N.
    field_cells: int = 0  # field grid cells per side (n_cells)
    field_grid_bytes: int = 0
    neighbour_grid_bytes: int = 0
    swarm_bytes: int = 0
    bytes_per_robot: float = 0.0
    full: bool = False  # a whole evaluation (FULL), not a row of the series


def growth_arena(N: int) -> float:
    """Arena side in m: 10 m scaled like the spawn box, sqrt(N / 14), and at least 10 m."""
    return round(10.0 * max(1.0, math.sqrt(N / 14.0)), 1)


def plan_periods(S: int, N: int, work: float = WORK, substeps: int = 2) -> int:
    """Periods for about `work` robot-pair-substeps, within [MIN_PERIODS, 6000]."""
    n = round(work / (S * N * (N + 16) * substeps))
    return int(min(max(n, MIN_PERIODS), round(PAPER_DURATION / 0.1)))


def reference_plan(S: int, N: int) -> tuple[int | None, str]:
    """(periods, "") for the reference, or (None, reason) when it would not fit: its estimated
    peak memory above REF_MEMORY_LIMIT, or REF_PERIODS[0] periods above REF_MAX_SECONDS."""
    pairs = S * N * N
    memory = REF_BYTES_PER_PAIR * pairs
    if memory > REF_MEMORY_LIMIT:
        return None, f"needs ~{memory / 2**30:.0f} GiB"
    per_period = REF_SECONDS_PER_PERIOD + REF_SECONDS_PER_PAIR * pairs
    if per_period * REF_PERIODS[0] > REF_MAX_SECONDS:
        return None, f"~{per_period * REF_PERIODS[0]:.0f} s for {REF_PERIODS[0]} periods"
    n = round(REF_TARGET_SECONDS / per_period)
    return int(min(max(n, REF_PERIODS[0]), REF_PERIODS[1])), ""


def growth_case(S: int, N: int, work: float = WORK, reference: bool = True,
                model: tuple[str, dict] = ("kinematic", {}),
                full: bool = False) -> GrowthRow:  # fmt: skip
    """Time one (S, N) row of a model (name, SimConfig overrides): compile, then the fastest of
    repeated runs (full: of the paper's 600 s, whatever `work`); the reference if it fits; the
    arrays' bytes."""
    cfg0 = SimConfig.from_dict({**model[1], "arena_size": growth_arena(N), "n_robots": N},
                               where=f"{model[0]} [sim]")  # fmt: skip
    periods = plan_periods(S, N, work, cfg0.substeps)
    if full:
        periods = round(PAPER_DURATION / cfg0.control_period)
    cfg = cfg0.replace(duration=periods * cfg0.control_period)
    genomes, w, pos, head = _workload(cfg, S)
    sim = Simulator(cfg, S)
    sim.set_state(pos, head)
    sim.set_controllers(genomes, w)
    sim.run(steps=1)  # compile outside the timing
    best, repeats = fastest_run(sim, pos, head, periods)
    robot_substeps = S * N * periods * cfg.substeps / best
    row = GrowthRow(
        S, N, cfg.arena_size, periods, cfg.duration, repeats, best,
        evals_per_s=S / best * cfg.duration / PAPER_DURATION,
        robot_substeps_per_s=robot_substeps, ns_per_robot_substep=1e9 / robot_substeps,
        search=search_used(sim), model=model[0], full=full,
    )  # fmt: skip
    split = device_split(sim)
    row.field_cells, row.field_grid_bytes = cfg.n_cells, split["field grid"]
    row.neighbour_grid_bytes, row.swarm_bytes = split["neighbour grid"], split["swarms"]
    row.bytes_per_robot = (row.neighbour_grid_bytes + row.swarm_bytes) / (S * N)
    ref_periods, row.ref_note = reference_plan(S, N) if reference else (None, "not asked")
    if ref_periods:
        rcfg = cfg.replace(duration=ref_periods * cfg.control_period)
        row.ref_periods = ref_periods
        row.ref_seconds = time_reference(rcfg, pos, head, genomes, w)
        row.ref_evals_per_s = S / row.ref_seconds * rcfg.duration / PAPER_DURATION
        row.ratio = row.evals_per_s / row.ref_evals_per_s
    return row


def run_growth(
    s_series=S_SERIES, n_series=N_SERIES, n_swarms: int = N_SERIES_SWARMS, work: float = WORK,
    reference: bool = True, progress=print, models=tuple(MODELS), large=LARGE, full=FULL,
) -> list[GrowthRow]:  # fmt: skip
    """Both series and the `large` (S, N) cases (a case in two of them runs once), then the
    `full` (S, N) cases over whole 600 s evaluations, each timed for every model of `models`
    (keys of MODELS) back to back, the reference on the first of the series; then print the
    tables. A case whose Simulator would not fit into memory (limits.check_fits) is left out
    with its reason. Taichi must be initialised."""
    unknown = [m for m in models if m not in MODELS]
    if unknown or not models:
        raise ValueError(f"models: expected some of {', '.join(MODELS)}, got {list(models)}")
    cases = [(S, 14) for S in s_series] + [(n_swarms, N) for N in n_series] + list(large)
    cases = [(S, N, False) for S, N in dict.fromkeys(cases)]
    cases += [(S, N, True) for S, N in dict.fromkeys(full)]
    rows, skipped = [], []
    for S, N, whole in cases:
        for i, name in enumerate(dict.fromkeys(models)):
            try:
                row = growth_case(S, N, work=work, reference=reference and i == 0 and not whole,
                                  model=(name, MODELS[name]), full=whole)  # fmt: skip
            except FieldError as e:  # the field grid or the arrays do not fit: the whole case
                progress(f"growth S={S:5d} N={N:5d}: skipped ({e})")
                skipped.append(f"S = {S}, N = {N}: {e}")
                break
            if i and not whole:
                row.ref_note = f"the reference runs the {models[0]} model"
            ref = f", reference {row.ref_evals_per_s:.3g} evals/s" if row.ref_evals_per_s else ""
            progress(f"growth {name} S={S:5d} N={N:5d}{' (600 s)' if whole else ''}: "
                     f"{row.periods} periods x {row.repeats}, "
                     f"{row.evals_per_s:.3g} evals/s, {row.ns_per_robot_substep:.0f} ns per "
                     f"robot-substep{ref}")  # fmt: skip
            sys.stdout.flush()
            rows.append(row)
    progress(format_growth(rows, s_series, n_series, n_swarms, large, skipped))
    return rows


def label(model: str) -> str:
    return LABELS.get(model, model)


def format_ns(x: float | None) -> str:
    """ns per robot-substep: three significant figures, whole ns from 1000 up, "-" for None."""
    return "-" if x is None else f"{x:.0f}" if x >= 1000 else f"{x:.3g}"


def format_cost(x: float | None) -> str:
    """A model's cost against the first's (their rate over its): 1.18×, "-" for None."""
    return "-" if x is None else f"{x:.2f}×"


def format_bytes(b: float) -> str:
    """Bytes in B, KiB, MiB or GiB, three significant figures: 170 MiB, 244 KiB, 2.14 GiB."""
    for unit, size in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if b >= size:
            return f"{b / size:.3g} {unit}"
    return f"{b:.0f} B"


def format_growth(rows: list[GrowthRow], s_series=S_SERIES, n_series=N_SERIES,
                  n_swarms: int = N_SERIES_SWARMS, large=LARGE, skipped=()) -> str:  # fmt: skip
    """Markdown tables, over S at N = 14, over N at S = n_swarms and of the `large` cases, each
    row with every model's rate side by side and the cost of each model against the first
    (its rate over theirs); then the whole evaluations' table (`format_full`, rows with full)
    and the memory of the series over N and the large cases."""
    whole = [r for r in rows if r.full]
    rows = [r for r in rows if not r.full]
    models = list(dict.fromkeys(r.model for r in rows + whole))
    by_case = {(r.n_swarms, r.n_robots, r.model): r for r in rows}
    search = any(r.search for r in rows)
    first = models[0] if models else "kinematic"
    head = (
        "| S swarms | N robots | arena | simulated |"
        + "".join(f" {label(m)} evals/s |" for m in models)
        + "".join(f" {label(m)} ns per robot-substep |" for m in models)
        + "".join(f" cost {label(m)} / {label(first)} |" for m in models[1:])
        + " NumPy reference evals/s | ratio |" + (" search |" if search else "")
    )  # fmt: skip
    rule = "|---:|---:|---:|---:|" + "---:|" * (3 * len(models) + 1) + ("---|" if search else "")
    out = []
    tables = [
        ("Cost growth over S (N = 14)", [(S, 14) for S in s_series]),
        (f"Cost growth over N (S = {n_swarms}; arena 10 m * sqrt(N / 14), at least 10 m)",
         [(n_swarms, N) for N in n_series]),
    ]  # fmt: skip
    if large:
        tables.append(("Large swarms (arena 10 m * sqrt(N / 14))", list(large)))
    for title, cases in tables:
        cases = [c for c in cases if (*c, first) in by_case]
        if cases:
            out += [f"**{title}**", "", head, rule]
        for S, N in cases:
            r = by_case[(S, N, first)]
            each = [by_case.get((S, N, m)) for m in models]
            out.append(
                f"| {r.n_swarms} | {r.n_robots} | {r.arena_size:g} m | {r.duration:g} s | "
                + "".join(f"{format_rate(e and e.evals_per_s)} | " for e in each)
                + "".join(f"{format_ns(e and e.ns_per_robot_substep)} | " for e in each)
                + "".join(f"{format_cost(e and r.evals_per_s / e.evals_per_s)} | "
                          for e in each[1:])
                + f"{format_rate(r.ref_evals_per_s)} | {format_ratio(r.ratio)} |"
                + (f" {r.search or '-'} |" if search else "")
            )  # fmt: skip
        if cases:
            out.append("")
    series = {(n_swarms, N) for N in n_series}
    out += format_full(whole, models, {(r.n_robots, r.model): r for r in rows
                                       if (r.n_swarms, r.n_robots) in series})  # fmt: skip
    out += format_robot_memory([by_case[(S, N, first)]
                                for S, N in dict.fromkeys([(n_swarms, N) for N in n_series]
                                                          + list(large))
                                if (S, N, first) in by_case])  # fmt: skip
    notes = [f"S = {r.n_swarms}, N = {r.n_robots}: {r.ref_note}" for r in rows
             if r.model == first and r.ref_note and r.ref_note != "not asked"]  # fmt: skip
    if notes:
        out.append("Reference skipped (-): " + "; ".join(notes) + ".")
    if skipped:
        out.append("Not run (no room in memory): " + "; ".join(skipped) + ".")
    return "\n".join(out).rstrip()


def format_full(rows: list[GrowthRow], models: list[str], short: dict) -> list[str]:
    """Lines of the whole-evaluation table: per case every model's ns per robot-substep over
    600 s, against the series over N's row of N = 14 (a whole evaluation as well: its work
    fills 600 s) and of the same N (`short`, (N, model) -> row; its S and duration differ)."""
    if not rows:
        return []
    by_case = {(r.n_swarms, r.n_robots, r.model): r for r in rows}
    cases = list(dict.fromkeys((r.n_swarms, r.n_robots) for r in rows))
    first = {m: short.get((14, m)) for m in models}
    out = [
        "**Whole evaluations (600 s each, from the spawn)**", "",
        "| S swarms | N robots | arena | simulated |"
        + "".join(f" {label(m)} ns per robot-substep |" for m in models)
        + "".join(f" {label(m)} / N = 14 |" for m in models)
        + "".join(f" {label(m)} / the series' row |" for m in models),
        "|---:|---:|---:|---:|" + "---:|" * (3 * len(models)),
    ]  # fmt: skip
    for S, N in cases:
        each = [by_case.get((S, N, m)) for m in models]
        r = next(e for e in each if e)
        ns = [e and e.ns_per_robot_substep for e in each]
        f0 = [first[m] and first[m].ns_per_robot_substep for m in models]
        sh = [short.get((N, m)) for m in models]
        line = (
            f"| {S} | {N} | {r.arena_size:g} m | {r.duration:g} s | "
            + "".join(f"{format_ns(x)} | " for x in ns)
            + "".join(f"{format_cost(x and f and x / f)} | " for x, f in zip(ns, f0, strict=True))
            + "".join(f"{format_cost(x and s and x / s.ns_per_robot_substep)} | "
                      for x, s in zip(ns, sh, strict=True))
        )  # fmt: skip
        out.append(line.rstrip())
    return out + [""]


def format_robot_memory(rows: list[GrowthRow]) -> list[str]:
    """Lines of the memory table of `rows` (one per case: the models hold the same arrays): per
    robot, the Simulator's Taichi arrays but the field grid (and the neighbour grid's share of
    them, per-swarm arrays spread over the swarm's robots); the field grid apart; then a line on
    the field grid's host copy and its peak while built, for the largest arena."""
    if not rows:
        return []
    out = [
        "**Memory: the Simulator's arrays per robot, the field grid apart**", "",
        "| S swarms | N robots | arena | arrays per robot | of which neighbour grid | "
        "arrays but the field grid | field grid | field grid cells |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]  # fmt: skip
    for r in rows:
        robots = r.n_swarms * r.n_robots
        out.append(
            f"| {r.n_swarms} | {r.n_robots} | {r.arena_size:g} m | {r.bytes_per_robot:.0f} B | "
            f"{r.neighbour_grid_bytes / robots:.0f} B | "
            f"{format_bytes(r.swarm_bytes + r.neighbour_grid_bytes)} | "
            f"{format_bytes(r.field_grid_bytes)} | {r.field_cells}² |"
        )
    big = max(rows, key=lambda r: r.field_cells)
    cells = big.field_cells**2
    out += ["", (
        f"The field grid is float32 cells of the arena alone, whatever S and N; the Simulator "
        f"keeps a host copy as large, and building it peaks at about {limits.GRID_BUILD_BYTES} "
        f"B per cell (limits.GRID_BUILD_BYTES): {format_bytes(limits.GRID_BUILD_BYTES * cells)} "
        f"for the {big.arena_size:g} m arena."
    ), ""]  # fmt: skip
    return out
