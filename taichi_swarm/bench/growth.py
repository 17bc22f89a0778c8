"""Cost growth: Taichi's rate over the batch size S (N = 14) and the swarm size N (fixed S).

Every row reports paper evaluations per second (one swarm for 600 s), robot-substeps per second
and the wall-clock cost of one robot-substep in ns (all threads together), and the NumPy
reference's rate where it fits. Big rows simulate a shortened duration: `plan_periods` gives each
row about the same work, counted as S * N * (N + 16) robot-pair-substeps (the all-pairs sensing
and collision passes make one robot's substep cost about a + b N), so the whole table takes a few
minutes on 2 cores; the rates are scaled to 600 s evaluations regardless, as in `bench`. A row
shorter than bench.MIN_SECONDS is repeated and its fastest run kept.

The arena grows with N as the spawn box does (side 10 m * sqrt(N / 14), at least 10 m), so every
swarm starts at the paper's density and layout. The model's settings are SimConfig's defaults;
where SimConfig has a `neighbour_search` field, the search that ran is recorded per row.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

from ..config import SimConfig
from ..sim.simulator import Simulator
from .speed import (
    PAPER_DURATION,
    _workload,
    fastest_run,
    format_rate,
    format_ratio,
    format_sci,
    search_used,
    time_reference,
)  # fmt: skip

S_SERIES = (1, 10, 100, 1000, 10000)  # batch sizes at N = 14
N_SERIES = (5, 14, 50, 200, 1000)  # swarm sizes at S = N_SERIES_SWARMS
N_SERIES_SWARMS = 100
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


def growth_case(S: int, N: int, work: float = WORK, reference: bool = True) -> GrowthRow:
    """Time one (S, N) row: compile, then the fastest of repeated runs; the reference if it fits."""
    cfg0 = SimConfig(arena_size=growth_arena(N), n_robots=N)
    periods = plan_periods(S, N, work, cfg0.substeps)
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
        search=search_used(sim),
    )  # fmt: skip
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
    reference: bool = True, progress=print,
) -> list[GrowthRow]:  # fmt: skip
    """Both series (the shared (n_swarms, 14) row runs once), then print their tables."""
    cases = [(S, 14) for S in s_series] + [(n_swarms, N) for N in n_series]
    rows = []
    for S, N in dict.fromkeys(cases):
        row = growth_case(S, N, work=work, reference=reference)
        ref = f", reference {row.ref_evals_per_s:.3g} evals/s" if row.ref_evals_per_s else ""
        progress(f"growth S={S:5d} N={N:4d}: {row.periods} periods x {row.repeats}, "
                 f"{row.evals_per_s:.3g} evals/s, {row.ns_per_robot_substep:.0f} ns per "
                 f"robot-substep{ref}")  # fmt: skip
        sys.stdout.flush()
        rows.append(row)
    progress(format_growth(rows, s_series, n_series, n_swarms))
    return rows


def format_growth(rows: list[GrowthRow], s_series=S_SERIES, n_series=N_SERIES,
                  n_swarms: int = N_SERIES_SWARMS) -> str:  # fmt: skip
    """Two markdown tables, over S at N = 14 and over N at S = n_swarms."""
    by_case = {(r.n_swarms, r.n_robots): r for r in rows}
    search = any(r.search for r in rows)
    head = (
        "| S swarms | N robots | arena | simulated | Taichi evals/s | robot-substeps/s | "
        "ns per robot-substep | NumPy reference evals/s | ratio |" + (" search |" if search else "")
    )
    rule = "|---:|---:|---:|---:|---:|---:|---:|---:|---:|" + ("---|" if search else "")
    out = []
    for title, cases in (
        ("Cost growth over S (N = 14)", [(S, 14) for S in s_series]),
        (f"Cost growth over N (S = {n_swarms}; arena 10 m * sqrt(N / 14), at least 10 m)",
         [(n_swarms, N) for N in n_series]),
    ):  # fmt: skip
        out += [f"**{title}**", "", head, rule]
        for r in (by_case[c] for c in cases if c in by_case):
            out.append(
                f"| {r.n_swarms} | {r.n_robots} | {r.arena_size:g} m | {r.duration:g} s | "
                f"{format_rate(r.evals_per_s)} | {format_sci(r.robot_substeps_per_s)} | "
                f"{r.ns_per_robot_substep:.3g} | {format_rate(r.ref_evals_per_s)} | "
                f"{format_ratio(r.ratio)} |" + (f" {r.search or '-'} |" if search else "")
            )
        out.append("")
    skipped = [r for r in rows if r.ref_note and r.ref_note != "not asked"]
    if skipped:
        notes = [f"S = {r.n_swarms}, N = {r.n_robots}: {r.ref_note}" for r in skipped]
        out.append("Reference skipped (-): " + "; ".join(notes) + ".")
    return "\n".join(out).rstrip()
