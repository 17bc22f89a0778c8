"""`make bench` (--suite fastmath): what Taichi's fast-math costs, timed alternately.

Fast-math is a setting of the whole process (`backend.init`), so each timing runs in a fresh
`spawn` process: the same workload (the paper's evaluation, S swarms of 14 robots for 600 s,
of the preset's model) with fast-math on and off in turn, `rounds` times each, the order
alternating from round to round so that a drift of the machine's speed falls on both. Reported:
every timing, the median rate each way and their ratio (off / on), and how far the fitness of
the two settings lies apart on the same swarms (the bits differ; docs/portability.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import backend
from .speed import PAPER_DURATION, bench_case


@dataclass
class FastMathResult:
    n_swarms: int
    n_robots: int
    model: str
    on: list[float] = field(default_factory=list)  # evals/s per timing (wall), fast-math on
    off: list[float] = field(default_factory=list)  # and off
    on_cpu: list[float] = field(default_factory=list)  # evals per CPU-second of the process
    off_cpu: list[float] = field(default_factory=list)
    max_fitness_difference: float = 0.0  # over the swarms, on against off

    @property
    def ratio(self) -> float:
        """Median rate with fast-math off over the median with it on (1 = no cost)."""
        return float(np.median(self.off) / np.median(self.on))

    @property
    def cpu_ratio(self) -> float:
        """The same in evaluations per CPU-second (less sensitive to other work)."""
        return float(np.median(self.off_cpu) / np.median(self.on_cpu))


def _time_one(fast_math: bool, S: int, N: int, model: tuple[str, dict], cpu_threads,
              duration: float) -> tuple[float, float, list[float]]:  # fmt: skip
    backend.init("cpu", cpu_threads=cpu_threads, fast_math=fast_math)
    keep: dict = {}
    row = bench_case(S, N, duration=duration, ref_duration=None, model=model, keep=keep)
    per_cpu = S * duration / PAPER_DURATION / keep["cpu_seconds"]
    return row.taichi_evals_per_s, per_cpu, keep["output"].fitness.tolist()


def run_fastmath(rounds: int = 3, S: int = 1500, N: int = 14, model=("kinematic", {}),
                 cpu_threads: int | None = None, duration: float = PAPER_DURATION,
                 progress=print) -> FastMathResult:  # fmt: skip
    """`rounds` timings each way, alternating (on, off), (off, on), ..."""
    result = FastMathResult(S, N, model[0])
    fitness = {}
    for r in range(rounds):
        for fm in (True, False) if r % 2 == 0 else (False, True):
            rate, per_cpu, fit = backend.in_fresh_process(_time_one, fm, S, N, model,
                                                          cpu_threads, duration)  # fmt: skip
            (result.on if fm else result.off).append(rate)
            (result.on_cpu if fm else result.off_cpu).append(per_cpu)
            fitness[fm] = np.asarray(fit)
            progress(f"fast-math {'on ' if fm else 'off'} round {r + 1}: {rate:8.1f} evals/s, "
                     f"{per_cpu:8.1f} per CPU-second")  # fmt: skip
    result.max_fitness_difference = float(np.max(np.abs(fitness[True] - fitness[False])))
    progress(
        f"fast-math ({model[0]}, S = {S}, N = {N}): median {np.median(result.on):.1f} evals/s "
        f"on, {np.median(result.off):.1f} off: off runs at {result.ratio:.1%} of on's speed "
        f"(a cost of {1 - result.ratio:.1%}); per CPU-second {result.cpu_ratio:.1%}; fitness "
        f"on against off differs by at most {result.max_fitness_difference:.2g}"
    )
    return result
