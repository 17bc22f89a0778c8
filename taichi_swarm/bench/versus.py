"""`taichi-swarm bench --suite versus --baseline DIR`: this checkout's kernels against another
checkout's (an earlier commit kept runnable, e.g. `git worktree add ../old <commit>`), side by
side in one run.

Each timing runs in a fresh process (`python -c`, the checkout first on `sys.path`) that times
every case: S swarms of N robots for `duration` seconds from the same spawns and random
controllers, the fastest of repeated runs after a warm-up that compiles. The processes of the
two checkouts alternate, `rounds` of each, the order swapping from round to round so that a
drift of the machine's speed falls on both. Only the API both sides have is used
(`Simulator.reset`, `set_controllers`, `run`), so any commit since the batched simulator can be
the baseline. Reported per case: the median rate each way and their ratio (this / baseline).

`--suite width` times this checkout alone the same way, with the vector width that `init`
forces on this CPU against Taichi's own (`taichi_swarm.vector_width`).

`side_by_side` (`--versus-side-by-side`) instead runs the two sides at the same time, each a
process of one Taichi thread on a core of its own, in lockstep: both build and compile a case,
then both time it together, case after case; the cores swap from round to round. Rates are
then per core. On a shared host whose speed comes in phases (docs/results/performance, issue
24's tenth step: a large swarm's cost moved 1.6x from minute to minute), both sides then run
through the same phase, which rounds minutes apart cannot promise.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .controllers import CONTROLLERS
from .models import CALIBRATED

CHILD = r"""
import json, os, sys, time
sys.path.insert(0, sys.argv[1])
cpu = int(sys.argv[3]) if len(sys.argv) > 3 else None  # side by side: this core, one thread
if cpu is not None:
    os.sched_setaffinity(0, {cpu})
import numpy as np
import taichi_swarm as ts
info = ts.init("cpu", fast_math=False, **({} if cpu is None else {"cpu_threads": 1}))
print("BACKEND:" + json.dumps(info), flush=True)
out = []
for case in json.loads(sys.argv[2]):
    cfg = ts.SimConfig(**case["model"], n_robots=case["n"], duration=case["duration"])
    S = case["s"]
    rng = np.random.default_rng(0)
    sim = ts.Simulator(cfg, S)
    sim.reset(np.arange(S) + 1000)
    sim.set_controllers(rng.uniform(-2, 2, (S, cfg.genome_size)),
                        rng.uniform(-1, 1, (S, *cfg.reservoir_shape)))
    pos, head = sim.get_state()
    sim.run(steps=1)
    if cpu is not None:  # compiled: wait until the other side is too
        print("READY", flush=True)
        sys.stdin.readline()
    best, total = float("inf"), 0.0
    while total < case["min_seconds"] or best == float("inf"):
        sim.set_state(pos, head)
        t = time.perf_counter()
        sim.run()
        secs = time.perf_counter() - t
        best, total = min(best, secs), total + secs
    out.append(S * case["duration"] / 600.0 / best)
    if cpu is not None:
        print("RATE:" + json.dumps(out[-1]), flush=True)
print("RATES:" + json.dumps(out), flush=True)
"""

CASES = (  # (label, S, N, model)
    ("kinematic", 1, 14, {}), ("kinematic", 50, 14, {}), ("kinematic", 500, 14, {}),
    ("kinematic", 1500, 14, {}), ("kinematic", 500, 5, {}), ("kinematic", 500, 50, {}),
    ("paper preset", 1500, 14, CALIBRATED),
    ("paper controller", 500, 14, {"controller": "paper"}),
    # the open model's other controllers, as `--suite controllers` defines them (the Hebbian
    # network updates 180 weights per robot and period: a tenth of the swarms)
    ("mlp controller", 500, 14, CONTROLLERS["mlp"]),
    ("hebbian controller", 50, 14, CONTROLLERS["hebbian"]),
    ("homo preset", 500, 20, {**CALIBRATED, "arena_size": 30.0, "walls": False,
                              "spawn_box_rule": "arena_tenth"}),
    # large swarms, at the growth suite's density (arena 10 m * sqrt(N / 14)): the grid
    ("kinematic", 20, 200, {"arena_size": 37.8}), ("paper preset", 20, 200,
                                                   {**CALIBRATED, "arena_size": 37.8}),
    ("kinematic", 4, 1000, {"arena_size": 84.5}),
)  # fmt: skip


@dataclass
class VersusRow:
    label: str
    n_swarms: int
    n_robots: int
    this: list[float] = field(default_factory=list)  # evals/s per timing, this checkout
    baseline: list[float] = field(default_factory=list)

    @property
    def ratio(self) -> float:
        return float(np.median(self.this) / np.median(self.baseline))


def _child(checkout: Path, cases: list[dict], env: dict | None, *cpu: int) -> dict:
    """subprocess arguments of a `CHILD` process of `checkout` (with a cpu: side by side),
    `env` over this process's environment."""
    return {"args": [sys.executable, "-c", CHILD, str(checkout), json.dumps(cases),
                     *map(str, cpu)],
            "env": None if env is None else {**os.environ, **env}, "text": True}  # fmt: skip


def _failed(checkout: Path, stderr: str) -> RuntimeError:
    """The one error of a timing process that failed, with its last line of stderr."""
    tail = (stderr.strip().splitlines() or ["?"])[-1]
    return RuntimeError(f"baseline: the timing process of {checkout} failed ({tail})")


def _order(r: int) -> tuple[str, str]:
    """The sides in round r (from 0): "this" first in even rounds, the baseline in odd ones."""
    return ("this", "baseline") if r % 2 == 0 else ("baseline", "this")


def _timed(checkout: Path, cases: list[dict], env: dict | None = None) -> tuple[list, dict]:
    """(evals/s per case, the backend `init` reported) from one fresh process of `checkout`,
    with `env` over this process's environment."""
    out = subprocess.run(**_child(checkout, cases, env), capture_output=True)
    if out.returncode:
        raise _failed(checkout, out.stderr)
    lines = out.stdout.splitlines()
    line = next(x for x in lines if x.startswith("RATES:"))
    info = next((x for x in lines if x.startswith("BACKEND:")), "BACKEND:{}")
    return json.loads(line[len("RATES:") :]), json.loads(info[len("BACKEND:") :])


def _cases(duration: float, min_seconds: float) -> tuple[list[dict], list[VersusRow]]:
    cases = [{"s": s, "n": n, "model": m, "duration": duration, "min_seconds": min_seconds}
             for _, s, n, m in CASES]  # fmt: skip
    return cases, [VersusRow(label, s, n) for label, s, n, _ in CASES]


def _alternate(rows: list[VersusRow], cases: list[dict], sides: dict, rounds: int, suite: str,
               progress) -> dict:  # fmt: skip
    """`rounds` fresh processes per side, "this" and "baseline" alternating and the order
    swapping each round; sides: {side: (checkout, env, name in the progress lines)}. Each rate
    goes to its row's list of that side. Returns the backend each side's last process reported."""
    info = {}
    for r in range(rounds):
        for which in _order(r):
            checkout, env, name = sides[which]
            rates, info[which] = _timed(checkout, cases, env)
            for row, rate in zip(rows, rates, strict=True):
                getattr(row, which).append(rate)
            progress(f"{suite} round {r + 1} {name}: done")
    return info


def two_cpus() -> tuple[int, int]:
    """The first two CPUs this process may run on, for `side_by_side`; a ValueError naming the
    option where it may use fewer."""
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if len(cpus) < 2:
        raise ValueError(f"--versus-side-by-side: needs 2 CPUs, one per side; this process "
                         f"may use {len(cpus) or 'an unknown number'}")  # fmt: skip
    return cpus[0], cpus[1]


class _Side:
    """One side's lockstep process (`CHILD` with a core): lines from its stdout, its stderr in
    a temporary file, for the error line."""

    def __init__(self, checkout: Path, cases: list[dict], env: dict | None, cpu: int):
        self.checkout = checkout
        self.err = tempfile.TemporaryFile(mode="w+")
        self.info: dict = {}
        self.proc = subprocess.Popen(**_child(checkout, cases, env, cpu), stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=self.err)  # fmt: skip

    def expect(self, prefix: str) -> str:
        """The rest of its next line that starts with `prefix` (BACKEND lines kept on the way)."""
        for line in self.proc.stdout:
            if line.startswith("BACKEND:"):
                self.info = json.loads(line[len("BACKEND:") :])
            elif line.startswith(prefix):
                return line[len(prefix) :].strip()
        self.proc.wait()
        self.err.seek(0)
        raise _failed(self.checkout, self.err.read())

    def go(self) -> None:
        self.proc.stdin.write("go\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout, self.err):
            f.close()


def _side_by_side(rows: list[VersusRow], cases: list[dict], sides: dict, rounds: int,
                  suite: str, progress) -> dict:  # fmt: skip
    """`rounds` pairs of lockstep processes (module docstring), "this" on the first core in
    odd rounds and on the second in even ones; each rate goes to its row's list of that side.
    Returns the backend each side's last process reported."""
    cpus = two_cpus()
    info = {}
    for r in range(rounds):
        procs = {}
        try:
            for which, cpu in zip(_order(r), cpus, strict=True):
                checkout, env, _ = sides[which]
                procs[which] = _Side(checkout, cases, env, cpu)
            for row in rows:
                for side in procs.values():
                    side.expect("READY")
                for side in procs.values():
                    side.go()
                for which, side in procs.items():
                    getattr(row, which).append(float(side.expect("RATE:")))
            for which, side in procs.items():
                side.expect("RATES:")
                info[which] = side.info
        finally:
            for side in procs.values():
                side.close()
        progress(f"{suite} round {r + 1} side by side: done")
    return info


def run_versus(baseline: str | Path, rounds: int = 2, duration: float = 600.0,
               min_seconds: float = 1.0, progress=print,
               side_by_side: bool = False) -> list[VersusRow]:  # fmt: skip
    """Every case of CASES on this checkout and on `baseline`, alternating, or with
    side_by_side at the same time on a core each (module docstring)."""
    here = Path(__file__).resolve().parents[2]
    base = Path(baseline).resolve()
    if not (base / "taichi_swarm" / "__init__.py").is_file():
        raise ValueError(f"baseline: {str(base)!r} is not a taichi_swarm checkout")
    cases, rows = _cases(duration, min_seconds)
    sides = {"this": (here, None, "this"), "baseline": (base, None, "baseline")}
    (_side_by_side if side_by_side else _alternate)(rows, cases, sides, rounds, "versus",
                                                    progress)  # fmt: skip
    return rows


def run_width(rounds: int = 2, duration: float = 600.0, min_seconds: float = 1.0,
              progress=print,
              side_by_side: bool = False) -> tuple[dict, list[VersusRow]]:  # fmt: skip
    """Every case of CASES on this checkout with the vector width `init` chooses here ("this":
    TAICHI_SWARM_VECTOR_WIDTH=auto, `taichi_swarm.vector_width`) and with Taichi's own
    ("baseline": off), alternating or side by side as `run_versus`. Returns (the backend of
    an "auto" process, the rows)."""
    here = Path(__file__).resolve().parents[2]
    cases, rows = _cases(duration, min_seconds)
    sides = {which: (here, {"TAICHI_SWARM_VECTOR_WIDTH": width}, width)
             for which, width in (("this", "auto"), ("baseline", "off"))}  # fmt: skip
    info = (_side_by_side if side_by_side else _alternate)(rows, cases, sides, rounds, "width",
                                                           progress)  # fmt: skip
    return info.get("this", {}), rows


def format_versus(rows: list[VersusRow], baseline: str, this: str = "this") -> str:
    lines = [f"| model | S | N | {this} (evals/s) | {baseline} (evals/s) | ratio |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        lines.append(f"| {r.label} | {r.n_swarms} | {r.n_robots} | {np.median(r.this):.1f} | "
                     f"{np.median(r.baseline):.1f} | {r.ratio:.2f} |")  # fmt: skip
    return "\n".join(lines)
