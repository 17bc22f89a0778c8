"""`make bench`: the paper's evaluation (N = 14, 600 s) timed on Taichi and on the NumPy reference.

Both run in the same process, side by side, on the same spawns and genomes. The reference is
slow, so it simulates `ref_duration` seconds (5 s by default) and its rate is scaled to a 600 s
evaluation (the cost per period is about constant, so evaluations/s scale with 1 / duration).
Taichi runs `duration` (600 s by default) after one warm-up call that compiles the kernels.
Both sides repeat a case until its runs add up to MIN_SECONDS and keep the fastest run (small
batches take milliseconds). Every rate is in paper evaluations (one swarm for 600 s) per second.

This module also holds what the other benchmark suites share: the workload, the reference's
timing, the run environment (backend, machine, commit) and the number formats of the README's
markdown tables. `bench_growth` times the cost growth over S and N, `memory` the peak memory.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import backend
from ..config import STUDY_DURATION, SimConfig
from ..sim import landscapes, reference
from ..sim.seeds import spawn
from ..sim.simulator import Simulator
from ..study.h5io import short_commit

PAPER_DURATION = STUDY_DURATION
DEFAULT_CASES = ((1, 14), (50, 14), (500, 14), (1500, 14), (500, 5), (500, 50))
SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


@dataclass
class BenchRow:
    n_swarms: int
    n_robots: int
    taichi_seconds: float  # wall time of one full-duration run of all swarms
    taichi_evals_per_s: float
    taichi_robot_substeps_per_s: float
    ref_seconds: float | None = None  # wall time of the reference's shorter run
    ref_evals_per_s: float | None = None
    ratio: float | None = None
    search: str | None = None  # neighbour search that ran, where the config has that field
    model: str = "kinematic"  # the SimConfig: the study's kinematic model, or a preset's [sim]


# Shared pieces ---------------------------------------------------------------------------------
def _workload(cfg: SimConfig, S: int, seed: int = 0):
    """Random genomes (S, 18) U(-2, 2), reservoirs (S, 9, 9) U(-1, 1) and spawns (S, N, 2),
    (S, N) from seeds 1000 * seed + 0 .. S - 1: the same for Taichi and the reference."""
    rng = np.random.default_rng(seed)
    genomes = rng.uniform(-2, 2, (S, cfg.genome_size))
    w = rng.uniform(-1, 1, (S, *cfg.reservoir_shape))
    pos, head = spawn(cfg, np.arange(S) + 1000 * seed)
    return genomes, w, pos, head


def search_used(sim: Simulator) -> str:
    """The neighbour search a Simulator runs: "grid" or "all_pairs" ("auto" resolved)."""
    return "grid" if sim.cfg.uses_grid else "all_pairs"


MIN_SECONDS = 1.0  # a short case is repeated until its runs add up to this
MAX_REPEATS = 20


def fastest(run, prepare=lambda: None) -> tuple[float, int]:
    """(seconds of the fastest call of `run`, calls): repeated, `prepare` untimed before each,
    until the calls add up to MIN_SECONDS (a 600 s run of one swarm takes ~20 ms, where a
    thread's wake-up alone moves the figure by half)."""
    best, total, repeats = float("inf"), 0.0, 0
    while repeats == 0 or (total < MIN_SECONDS and repeats < MAX_REPEATS):
        prepare()
        t = time.perf_counter()
        run()
        secs = time.perf_counter() - t
        best, total, repeats = min(best, secs), total + secs, repeats + 1
    return best, repeats


def fastest_run(sim: Simulator, pos, head, steps: int | None = None,
                keep: dict | None = None) -> tuple[float, int]:  # fmt: skip
    """`fastest` of `sim.run(steps)`, each from (pos, head); where a dict `keep` is given,
    keep["output"] is the last RunOutput and keep["cpu_seconds"] the least CPU time of the
    process (all its threads) over the calls, which a machine shared with other work inflates
    less than the wall time."""

    def run() -> None:
        cpu = time.process_time()
        out = sim.run(steps=steps)
        if keep is not None:
            cpu = time.process_time() - cpu
            keep["output"] = out
            keep["cpu_seconds"] = min(cpu, keep.get("cpu_seconds", cpu))

    return fastest(run, lambda: sim.set_state(pos, head))


def time_reference(cfg: SimConfig, pos, head, genomes, w) -> float:
    """Wall seconds of `reference.rollout` over cfg.duration from (pos, head), float64 NumPy,
    timed as Taichi is (`fastest`)."""
    grid = landscapes.field_grid(cfg)
    return fastest(lambda: reference.rollout(cfg, grid, pos, head, genomes, w))[0]


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo), else platform.processor() or the machine type."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def environment() -> dict:
    """What every benchmark output records: the backend that ran (backend_info), the commit,
    the machine and the versions. Taichi must be initialised."""
    return {
        "backend": backend.backend_info(), "commit": short_commit(), "cpu": cpu_model(),
        "cpu_count": os.cpu_count(), "machine": platform.platform(),
        "python": platform.python_version(), "numpy": np.__version__,
    }  # fmt: skip


def format_environment(env: dict) -> str:
    b = env["backend"]
    width = ""  # a vector width forced where LLVM does not know the CPU (`vector_width`)
    if b.get("vector_width"):
        width = f", LLVM vector width {b['vector_width']} (CPU {b.get('llvm_cpu')!r} to LLVM)"
    return (
        f"backend: {b.get('arch')} on {b.get('device')}, {b.get('cpu_threads')} CPU threads"
        f"{width}, Taichi {b.get('taichi_version')}; CPU {env['cpu']} ({env['cpu_count']} cores); "
        f"Python {env['python']}, NumPy {env['numpy']}; commit {env['commit']}"
    )


def format_sci(x: float | None, digits: int = 2) -> str:
    """x as README writes it: 1.1·10⁷ (digits significant figures), "-" for None."""
    if x is None:
        return "-"
    if x == 0 or 1e-2 <= abs(x) < 1e4:
        return f"{x:.0f}" if abs(x) >= 10**digits else f"{x:.{digits}g}"
    mant, exp = f"{x:.{digits - 1}e}".split("e")
    return f"{mant}·10{str(int(exp)).translate(SUPERSCRIPT)}"


def format_rate(x: float | None) -> str:
    """Evaluations/s: one decimal from 10 up, three significant figures below, "-" for None."""
    if x is None:
        return "-"
    return f"{x:.1f}" if x >= 10 else f"{x:#.3g}"


def format_ratio(x: float | None) -> str:
    """A speed-up: 97×, 4.4×, "-" for None."""
    return "-" if x is None else f"{x:.0f}×" if x >= 10 else f"{x:.2g}×"


# The main table ---------------------------------------------------------------------------------
def bench_case(
    S: int,
    N: int,
    duration: float = PAPER_DURATION,
    ref_duration: float | None = 5.0,
    arena: float = 10.0,
    model: tuple[str, dict] = ("kinematic", {}),
    keep: dict | None = None,
) -> BenchRow:
    """Time one (S, N) case (the fastest of `fastest_run`'s runs) of a model (name, SimConfig
    overrides); ref_duration None skips the reference; keep: as `fastest_run`'s."""
    cfg = SimConfig.from_dict({**model[1], "arena_size": arena, "n_robots": N,
                               "duration": duration}, where=f"{model[0]} [sim]")  # fmt: skip
    genomes, w, pos, head = _workload(cfg, S)
    sim = Simulator(cfg, S)
    sim.set_state(pos, head, noise_seeds=np.arange(S))
    sim.set_controllers(genomes, w)
    sim.run(steps=1)  # compile outside the timing
    secs, _ = fastest_run(sim, pos, head, keep=keep)
    substeps = S * N * cfg.n_periods * cfg.substeps
    # Rates are in paper evaluations (600 s) per second, whatever `duration` was simulated.
    row = BenchRow(S, N, secs, S / secs * duration / PAPER_DURATION, substeps / secs)
    row.search, row.model = search_used(sim), model[0]
    if ref_duration:
        row.ref_seconds = time_reference(cfg.replace(duration=ref_duration), pos, head, genomes, w)
        row.ref_evals_per_s = S / row.ref_seconds * ref_duration / PAPER_DURATION
        row.ratio = row.taichi_evals_per_s / row.ref_evals_per_s
    return row


def format_table(rows: list[BenchRow], env: dict) -> str:
    """The README's markdown table, after a line that names the backend and the commit."""
    search = any(r.search for r in rows)
    models = any(r.model != "kinematic" for r in rows)
    lines = [
        f"Benchmark: paper evaluation (one swarm for 600 s = 6000 periods x 2 substeps); "
        f"{format_environment(env)}",
        "",
        ("| model " if models else "") + "| S swarms | N robots | Taichi evals/s | Taichi "
        "robot-substeps/s | NumPy reference evals/s | ratio |" + (" search |" if search else ""),
        ("|---" if models else "") + "|---:|---:|---:|---:|---:|---:|" + ("---|" if search else ""),
    ]
    for r in rows:
        lines.append(
            (f"| {r.model} " if models else "") + f"| {r.n_swarms} | {r.n_robots} | "
            f"{format_rate(r.taichi_evals_per_s)} | "
            f"{format_sci(r.taichi_robot_substeps_per_s)} | {format_rate(r.ref_evals_per_s)} | "
            f"{format_ratio(r.ratio)} |" + (f" {r.search or '-'} |" if search else "")
        )
    return "\n".join(lines)


PRESET_CASE = (1500, 14)  # where a preset's model is timed beside the kinematic one
NOISY = "+noise"  # suffix of a preset's model with the real sensors' noise ([sim.noise] defaults)


def noise_cost(rows: list[BenchRow], name: str) -> tuple[BenchRow, BenchRow] | None:
    """A preset's (noiseless, noisy) rows of `run_bench`, timed back to back; None if absent."""
    plain = [r for r in rows if r.model == name]
    noisy = [r for r in rows if r.model == name + NOISY]
    return (plain[-1], noisy[-1]) if plain and noisy else None


def run_bench(
    cases=DEFAULT_CASES, duration: float = PAPER_DURATION, ref_duration: float | None = 5.0,
    progress=print, presets: dict[str, dict] | None = None, preset_case=PRESET_CASE,
) -> list[BenchRow]:  # fmt: skip
    """Run every (S, N) case and print the table; then each preset's model (name -> SimConfig
    overrides) at preset_case (S, N) beside the kinematic model there, and the same model with
    the real sensors' noise (name + NOISY: the cost of the noise), timed back to back (no
    reference: it is the kinematic model's). Taichi must be initialised."""
    rows = []
    plan = [(S, N, ("kinematic", {}), ref_duration) for S, N in cases]
    for name, sim in (presets or {}).items():
        plan += [(*preset_case, ("kinematic", {}), None), (*preset_case, (name, sim), None)]
        if "noise" not in sim:  # the preset's model again with the default [sim.noise]
            plan.append((*preset_case, (name + NOISY, {**sim, "noise": {}}), None))
    for S, N, model, ref_d in plan:
        row = bench_case(S, N, duration=duration, ref_duration=ref_d, model=model)
        row.model = model[0]
        ref = ""
        if row.ratio:
            ref = f", reference {row.ref_evals_per_s:.3g} evals/s, {row.ratio:.0f}x"
        progress(f"{model[0]} S={S:5d} N={N:4d}: taichi {row.taichi_evals_per_s:8.1f} "
                 f"evals/s{ref}")  # fmt: skip
        sys.stdout.flush()
        rows.append(row)
    progress(format_table(rows, environment()))
    return rows
