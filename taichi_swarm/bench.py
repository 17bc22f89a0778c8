"""`make bench`: the paper's evaluation (N = 14, 600 s) timed on Taichi and on the NumPy reference.

Both run in the same process, side by side, on the same spawns and genomes. The reference is
slow, so it simulates `ref_duration` seconds (5 s by default) and its rate is scaled to a 600 s
evaluation (the cost per period is about constant, so evaluations/s scale with 1 / duration).
Taichi runs `duration` (600 s by default) after one warm-up call that compiles the kernels.
Every rate is in paper evaluations (one swarm for 600 s) per second.
"""

from __future__ import annotations

import json
import platform
import time
from dataclasses import dataclass

import numpy as np

from . import backend, landscapes, reference
from .config import GENOME_SIZE, SimConfig
from .seeds import spawn
from .simulator import Simulator

PAPER_DURATION = 600.0
DEFAULT_CASES = ((1, 14), (50, 14), (500, 14), (1500, 14), (500, 5), (500, 50))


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


def _workload(cfg: SimConfig, S: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    genomes = rng.uniform(-2, 2, (S, GENOME_SIZE))
    w = rng.uniform(-1, 1, (S, *cfg.reservoir_shape))
    pos, head = spawn(cfg, np.arange(S) + 1000 * seed)
    return genomes, w, pos, head


def bench_case(
    S: int, N: int, duration: float = 600.0, ref_duration: float | None = 5.0, arena: float = 10.0
) -> BenchRow:
    """Time one (S, N) case. ref_duration None skips the reference."""
    cfg = SimConfig(arena_size=arena, n_robots=N, duration=duration)
    genomes, w, pos, head = _workload(cfg, S)
    sim = Simulator(cfg, S)
    sim.set_state(pos, head)
    sim.set_controllers(genomes, w)
    sim.run(steps=1)  # compile outside the timing
    sim.set_state(pos, head)
    t = time.perf_counter()
    sim.run()
    secs = time.perf_counter() - t
    substeps = S * N * cfg.n_periods * cfg.substeps
    # Rates are in paper evaluations (600 s) per second, whatever `duration` was simulated.
    row = BenchRow(S, N, secs, S / secs * duration / PAPER_DURATION, substeps / secs)
    if ref_duration:
        rcfg = cfg.replace(duration=ref_duration)
        grid = landscapes.field_grid(rcfg)
        t = time.perf_counter()
        reference.rollout(rcfg, grid, pos, head, genomes, w)
        row.ref_seconds = time.perf_counter() - t
        row.ref_evals_per_s = S / row.ref_seconds * ref_duration / PAPER_DURATION
        row.ratio = row.taichi_evals_per_s / row.ref_evals_per_s
    return row


def format_table(rows: list[BenchRow], info: dict) -> str:
    head = (
        f"Benchmark: paper evaluation ({rows[0].n_robots if rows else 14} robots default, "
        f"600 s = 6000 periods x 2 substeps); backend {info.get('arch')} on "
        f"{info.get('device')}, {info.get('cpu_threads')} threads\n"
    )
    lines = [
        "| S | N | Taichi evals/s | Taichi robot-substeps/s | NumPy ref evals/s | ratio |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        ref = f"{r.ref_evals_per_s:.3g}" if r.ref_evals_per_s else "-"
        ratio = f"{r.ratio:.0f}x" if r.ratio else "-"
        lines.append(
            f"| {r.n_swarms} | {r.n_robots} | {r.taichi_evals_per_s:.1f} | "
            f"{r.taichi_robot_substeps_per_s:.3g} | {ref} | {ratio} |"
        )
    return head + "\n".join(lines)


def run_bench(
    cases=DEFAULT_CASES, duration: float = 600.0, ref_duration: float | None = 5.0,
    out: str | None = None, progress=print,
) -> list[BenchRow]:  # fmt: skip
    """Run every (S, N) case, print the table, optionally write JSON to `out`."""
    backend.ensure_init()
    info = backend.backend_info()
    rows = []
    for S, N in cases:
        row = bench_case(S, N, duration=duration, ref_duration=ref_duration)
        progress(
            f"S={S:5d} N={N:3d}: taichi {row.taichi_evals_per_s:8.1f} evals/s"
            + (
                f", reference {row.ref_evals_per_s:.3g} evals/s, {row.ratio:.0f}x"
                if row.ratio
                else ""
            )
        )
        rows.append(row)
    progress(format_table(rows, info))
    if out:
        payload = {
            "backend": info, "machine": platform.platform(), "duration_seconds": duration,
            "ref_duration_seconds": ref_duration, "rows": [r.__dict__ for r in rows],
        }  # fmt: skip
        with open(out, "w") as fh:
            json.dump(payload, fh, indent=1)
    return rows
