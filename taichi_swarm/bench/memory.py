"""Peak memory of a paper-scale generation and of recorded rollouts, each in a fresh process.

Each measurement runs in its own `spawn` subprocess (Taichi's state is per process, and a fresh
process has a fresh high-water mark): Taichi starts, the kernels compile on a one-swarm warm-up
with the same flags, then the workload runs. Reported per measurement, in bytes:

- `rss_init`: the peak resident set (`max_rss`) once Taichi has started,
- `rss_ready`: the same after the warm-up compiled (or loaded from the cache) the kernels,
- `rss_peak`: the same after the workload; `rss_peak - rss_init` is what the workload and its
  kernels add to a process that runs Taichi,
- `device_bytes`: the Taichi arrays of the workload's Simulator, computed from their shapes
  (state, controllers, field grid, neighbour-search scratch and the chunk-sized trace and record
  buffers). On the CPU backend they are part of the resident set; on a GPU they live in device
  memory instead (plus Taichi's own device pool),
- `host_output_bytes`: the NumPy arrays the caller holds at the end (or per chunk, streamed).

Device buffers are bounded by one chunk (simulator.CHUNK_PERIODS, and simulator.RECORD_BUDGET for
recordings) whatever the duration, so a shortened duration measures the same peak.
"""

from __future__ import annotations

import math
import re
import resource
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import backend
from ..config import STUDY_DURATION

CASES = {
    "generation": "one generation of a paper-scale arena (750 candidates x 2 spawns), no traces",
    "recorded_rollout": "one swarm for 600 s recorded every period, held in memory (run(record))",
    "recording_chunk": "swarms recorded every period, streamed per chunk as behaviour.py does",
}
MiB = 2**20
PAPER_DURATION = STUDY_DURATION


@dataclass
class MemoryRow:
    case: str
    n_swarms: int
    n_robots: int
    periods: int  # controller periods simulated
    simulated: float  # s, periods x control period
    seconds: float  # wall time of the workload
    rss_init: int  # bytes, peak resident set after ti.init
    rss_ready: int  # bytes, after the warm-up compile
    rss_peak: int  # bytes, after the workload
    device_bytes: int  # Taichi arrays of the workload's Simulator
    host_output_bytes: int  # NumPy results held by the caller (per chunk when streamed)
    arch: str = ""

    @property
    def peak_above_init(self) -> int:
        return self.rss_peak - self.rss_init


def max_rss() -> int:
    """This process's peak resident set in bytes.

    On Linux, VmHWM of /proc/self/status: ru_maxrss would do in a fresh process, but Linux keeps
    the larger of it and the forking parent's resident set across fork + exec, so a subprocess
    of a big parent would report the parent's size. Elsewhere ru_maxrss (bytes on macOS)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(rss if sys.platform == "darwin" else rss * 1024)


def ndarray_bytes(arr) -> int:
    """Bytes of one Taichi ndarray: shape x element shape x dtype size (f32 -> 4)."""
    bits = re.search(r"\d+", str(arr.dtype))
    size = int(bits.group()) // 8 if bits else 4
    return math.prod(arr.shape) * math.prod(getattr(arr, "element_shape", ()) or ()) * size


FIELD_GRIDS = ("_grid", "_grid2")  # the Simulator attributes that hold field grids
NEIGHBOUR_GRID = "_cells"  # and the neighbour grid's scratch (kernels_common.GridScratch)


def device_split(sim) -> dict[str, int]:
    """Bytes of every Taichi ndarray a Simulator holds (attributes, and inside dicts/tuples),
    split three ways: "field grid" (the field's n_cells x n_cells float32 grids, a function of
    the arena alone), "neighbour grid" (its scratch; (1, ...) placeholders when off) and
    "swarms" (everything else: the robots' and swarms' arrays, trace and record buffers)."""
    parts = {"field grid": {}, "neighbour grid": {}, "swarms": {}}

    def walk(value, seen: dict):
        if isinstance(value, dict):
            value = list(value.values())
        if isinstance(value, (list, tuple)):
            for v in value:
                walk(v, seen)
        elif hasattr(value, "to_numpy") and hasattr(value, "shape") and hasattr(value, "dtype"):
            seen[id(value)] = ndarray_bytes(value)

    for name, value in vars(sim).items():
        part = ("field grid" if name in FIELD_GRIDS
                else "neighbour grid" if name == NEIGHBOUR_GRID else "swarms")  # fmt: skip
        walk(value, parts[part])
    counted: set[int] = set()  # an array under two names counts once, in the first part
    out = {}
    for part, arrays in parts.items():
        out[part] = sum(b for i, b in arrays.items() if i not in counted)
        counted |= set(arrays)
    return out


def device_bytes(sim) -> int:
    """Bytes of every Taichi ndarray a Simulator holds (the sum of `device_split`)."""
    return sum(device_split(sim).values())


def _measure(case: str, arch: str, cpu_threads: int | None, n_swarms: int, n_robots: int,
             duration: float) -> MemoryRow:  # fmt: skip
    """The body of one measurement subprocess (see the module docstring)."""
    from ..config import SimConfig
    from ..sim.evaluate import evaluate, simulator_for
    from ..sim.simulator import Simulator

    info = backend.init(arch, cpu_threads=cpu_threads)
    rss_init = max_rss()
    # "recorded_rollout" is the paper's whole 600 s evaluation whatever `duration` says: it
    # holds every period's record on the host, so its peak grows with the duration.
    full = case == "recorded_rollout"
    cfg = SimConfig(n_robots=n_robots, duration=PAPER_DURATION if full else duration)
    rng = np.random.default_rng(0)
    w = rng.uniform(-1, 1, cfg.reservoir_shape)
    record = case != "generation"
    warm = Simulator(cfg, 1)
    warm.reset(np.array([0]))
    warm.set_controllers(rng.uniform(-2, 2, (1, 18)), w)
    warm.run(steps=1, record=record)
    del warm
    rss_ready = max_rss()
    S = 1 if case == "recorded_rollout" else n_swarms
    t = time.perf_counter()
    if case == "generation":
        P = S // 2
        sim = simulator_for(cfg, 2 * P)  # the Simulator that evaluate uses
        evaluate(cfg, rng.uniform(-2, 2, (P, 18)), w, np.arange(2 * P).reshape(P, 2))
        periods, host = cfg.n_periods, 8 * P
    else:
        sim = Simulator(cfg, S)
        sim.reset(np.arange(S))
        sim.set_controllers(rng.uniform(-2, 2, (S, 18)), w)
        if case == "recorded_rollout":
            out = sim.run(record=True)
            periods = cfg.n_periods
            arrays = (out.positions, out.headings, out.mean_field, out.order, out.collisions)
            host = sum(a.nbytes for a in arrays)
        else:
            periods, host = min(cfg.n_periods, 2 * sim.chunk_length(True, 1)), 0
            for ch in sim.run_chunks(steps=periods, record=True):
                arrays = (ch.positions, ch.headings, ch.mean_field, ch.order, ch.collisions)
                host = max(host, sum(a.nbytes for a in arrays))  # streamed out, then dropped
    seconds = time.perf_counter() - t
    return MemoryRow(
        case, 2 * (S // 2) if case == "generation" else S, n_robots, periods,
        periods * cfg.control_period, seconds, rss_init, rss_ready, max_rss(), device_bytes(sim),
        host, arch=info["arch"],
    )  # fmt: skip


def measure(
    case: str, arch: str = "cpu", cpu_threads: int | None = None, n_swarms: int = 1500,
    n_robots: int = 14, duration: float = PAPER_DURATION, timeout: float = 1800,
) -> MemoryRow:  # fmt: skip
    """One measurement in a fresh `spawn` subprocess; RuntimeError if it fails or dies."""
    if case not in CASES:
        raise ValueError(f"memory case: expected one of {', '.join(CASES)}, got {case!r}")
    return backend.in_fresh_process(
        _measure, case, arch, cpu_threads, n_swarms, n_robots, duration, timeout=timeout,
        died=f"memory: the {case!r} subprocess died (out of memory?)",
    )  # fmt: skip


def run_memory(arch: str = "cpu", cpu_threads: int | None = None, n_swarms: int = 1500,
               duration: float = PAPER_DURATION, progress=print) -> list[MemoryRow]:  # fmt: skip
    """The three measurements of CASES (N = 14), then their table."""
    rows = []
    for case in CASES:
        row = measure(case, arch, cpu_threads, n_swarms=n_swarms, duration=duration)
        progress(f"memory {case}: peak {row.rss_peak / MiB:.0f} MiB, "
                 f"{row.peak_above_init / MiB:.0f} MiB above init, device buffers "
                 f"{row.device_bytes / MiB:.1f} MiB")  # fmt: skip
        sys.stdout.flush()
        rows.append(row)
    progress(format_memory(rows))
    return rows


def format_memory(rows: list[MemoryRow]) -> str:
    """A markdown table in MiB, one row per measurement."""
    lines = [
        "| measurement | S x N | simulated | peak RSS | after Taichi init | kernels' compile | "
        "peak above init | device buffers | results on host |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r.case} | {r.n_swarms} x {r.n_robots} | {r.simulated:g} s | "
            f"{r.rss_peak / MiB:.0f} MiB | {r.rss_init / MiB:.0f} MiB | "
            f"{(r.rss_ready - r.rss_init) / MiB:.0f} MiB | {r.peak_above_init / MiB:.0f} MiB | "
            f"{r.device_bytes / MiB:.1f} MiB | {r.host_output_bytes / MiB:.2f} MiB |"
        )
    return "\n".join(lines)
