"""`taichi-swarm bench --suite controllers`: each built-in controller's compile time and cost
per evaluation, side by side in one process (docs/controllers.md).

Every controller runs the same workload, the follow-ups' homogeneous problem (runs/homo.toml's
model: 20 robots, 30 m, the calibrated drive) for `duration` seconds per swarm, S swarms in one
launch: the reservoir ("original", the study's), "paper", an "mlp" of one hidden layer of 9 and
the Hebbian network; and the reservoir with two tasks other than the field alone (the cost of
a task's terms, docs/controllers.md "Adding a task"). Compile time is measured in a fresh
process with Taichi's offline cache off (so that it is a compile, not a cache read): the first
1-period call's wall time less a warm call's; the rate (600 s evaluations per second) is timed in
the same process, so each row compiles once.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass

from ..config import SimConfig
from .models import CALIBRATED

MODEL = {**CALIBRATED, "n_robots": 20, "arena_size": 30.0, "walls": False,
         "spawn_box_rule": "arena_tenth"}  # fmt: skip
CONTROLLERS = {
    "original": {},
    "paper": {"controller": "paper"},
    "mlp": {"controller": "mlp", "controller_options": {"hidden": [9]}},
    "hebbian": {"controller": "hebbian"},
    # the reservoir with tasks other than the field alone (`sim.tasks`): a per-robot term, and
    # a measure term (the kernel then computes the swarm measures every period)
    "original, field + dispersion": {"task": {"field": 1.0, "dispersion": -0.1}},
    "original, field + cohesion": {"task": {"field": 1.0, "cohesion": 0.5}},
}


@dataclass
class ControllerRow:
    controller: str
    genes: int
    n_swarms: int
    n_robots: int
    kernel: str
    first_call_seconds: float  # the first (compiling) call of a 1-period run, fresh process
    warm_call_seconds: float  # the same call once compiled
    compile_seconds: float  # the difference: the rollout kernel's compile (and first launch)
    seconds: float  # the fastest full-duration run of all swarms
    evals_per_s: float  # 600 s evaluations per second
    relative_cost: float = 1.0  # cost per evaluation / the reservoir's ("original") in this run


COMPILE = """
import json, sys, time
import numpy as np
import taichi_swarm as ts
from taichi_swarm.bench.controllers import simulator
from taichi_swarm.bench.speed import fastest_run
ts.init("cpu", offline_cache=False)
name, n_swarms, duration = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
sim = simulator(name, 4, 600.0)
pos, head = sim.get_state()
t = time.perf_counter(); sim.run(steps=1); first = time.perf_counter() - t
sim.set_state(pos, head)
t = time.perf_counter(); sim.run(steps=1); warm = time.perf_counter() - t
sim = simulator(name, n_swarms, duration)  # the same kernel, compiled above
pos, head = sim.get_state()
secs, _ = fastest_run(sim, pos, head)
print("ROW:" + json.dumps([first, warm, secs, sim.kernel]), flush=True)
"""


def simulator(name: str, n_swarms: int, duration: float):
    """A Simulator of controller `name` on the workload, reset and with random controllers."""
    import numpy as np  # here, so that the command line reads CONTROLLERS without Taichi

    from ..sim.simulator import Simulator

    cfg = SimConfig(**MODEL, **CONTROLLERS[name], duration=duration)
    rng = np.random.default_rng(1)
    sim = Simulator(cfg, n_swarms)
    sim.reset(np.arange(n_swarms) + 1000)
    sim.set_controllers(rng.uniform(-1, 1, (n_swarms, cfg.genome_size)),
                        rng.uniform(-1, 1, (n_swarms, *cfg.reservoir_shape)))  # fmt: skip
    return sim


def measure(name: str, n_swarms: int, duration: float) -> tuple[float, float, float, str]:
    """In a fresh process without the offline cache: (the first 1-period call's seconds, a
    warm call's, the fastest full-duration run's of n_swarms swarms, the kernel), so that each
    controller compiles once."""
    out = subprocess.run([sys.executable, "-c", COMPILE, name, str(n_swarms), str(duration)],
                         capture_output=True, text=True, check=True).stdout  # fmt: skip
    line = next(x for x in out.splitlines() if x.startswith("ROW:"))
    first, warm, secs, kernel = json.loads(line[len("ROW:") :])
    return first, warm, secs, kernel


def run_controllers(n_swarms: int = 500, duration: float = 600.0,
                    names=tuple(CONTROLLERS)) -> list[ControllerRow]:  # fmt: skip
    """One row per controller (see the module docstring)."""
    rows = []
    for name in names:
        first, warm, secs, kernel = measure(name, n_swarms, duration)
        cfg = SimConfig(**MODEL, **CONTROLLERS[name], duration=duration)
        rows.append(ControllerRow(name, cfg.genome_size, n_swarms, cfg.n_robots, kernel,
                                  first, warm, first - warm, secs,
                                  n_swarms * (duration / 600.0) / secs))  # fmt: skip
    base = next((r for r in rows if r.controller == "original"), rows[0])
    for r in rows:
        r.relative_cost = base.evals_per_s / r.evals_per_s
    return rows


def format_controllers(rows: list[ControllerRow]) -> str:
    lines = ["| controller | genes | kernel | compile (s) | evals/s (S = "
             f"{rows[0].n_swarms}, N = {rows[0].n_robots}) | cost / reservoir's |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        lines.append(f"| {r.controller} | {r.genes} | {r.kernel} | {r.compile_seconds:.1f} | "
                     f"{r.evals_per_s:.1f} | {r.relative_cost:.2f}× |")  # fmt: skip
    return "\n".join(lines)
