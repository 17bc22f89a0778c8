"""What a Dask cluster costs and what one core does (docs/cluster.md, "Measured"):

    python -m taichi_swarm.bench.cluster [--workers 2] [--out cluster.json]

1. A tiny experiment in one process (`run_evolution`) against the same on `local:N`
   (`study.cluster.evolve`): the LocalCluster's start-up, the wall time of each, a no-op task's
   round trip, each unit's time inside its worker, and each worker's resident memory.
2. The per-core rate: evaluations per second of the study's model (runs/paper.toml, 600 s) on
   one CPU thread, for one run's generation (25 x 2 = 50 swarms, a cluster's smallest unit) and
   for twenty runs' (1000 swarms), each in a fresh process (one Taichi thread).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from ..backend import in_fresh_process

TINY = dict(arenas=(10.0, 30.0), runs=4, population=8, duration=20.0, generations=6, seed=5)


def _rss_mib() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2**20


def _tiny_local(out: str) -> dict:
    from .. import backend
    from ..study.evolve import run_evolution
    from ..study.experiment import ExperimentConfig

    t = time.perf_counter()
    backend.init("cpu")
    exp = ExperimentConfig().with_overrides(**TINY)
    t_init = time.perf_counter() - t
    _warm()
    t = time.perf_counter()
    run_evolution(exp, out, show_progress=False)
    wall = time.perf_counter() - t
    return {"init_s": t_init, "evolve_s": wall, "evaluate_s": _evaluate_seconds(out, exp),
            "rss_mib": _rss_mib()}  # fmt: skip


def _evaluate_seconds(out, exp, units=None) -> list[float]:
    """Per unit (default: per arena, all runs), the evaluation seconds its run files log."""
    import h5py

    from ..study.rundir import run_paths

    out = Path(out)
    units = units or [(L, 0, exp.runs) for L in exp.arenas]
    secs = []
    for L, a, _ in units:
        with h5py.File(run_paths(out, exp, L)[a], "r") as f:
            secs.append(float(f["evolution/evaluation_seconds"][()].sum()))
    return secs


def _noop() -> int:
    return os.getpid()


def tiny_cluster(workers: int, out: str) -> dict:
    """Start-up, wall time, overheads and memory of the tiny experiment on local:workers."""
    from ..study import cluster
    from ..study.experiment import ExperimentConfig

    exp = ExperimentConfig().with_overrides(**TINY)
    spec = cluster.ClusterSpec(local=workers)
    t0 = time.perf_counter()
    with cluster.Units(spec, "cpu") as units:
        t_start = time.perf_counter() - t0
        c = units.client
        t = time.perf_counter()
        [_, info] = c.submit(cluster._in_worker, _noop, "cpu", units.cpu_threads,
                             units.fast_math, pure=False).result()  # fmt: skip
        first = time.perf_counter() - t  # Taichi's start in a worker (imports, ti.init)
        c.run(lambda: None)
        trips = []
        for _ in range(20):
            t = time.perf_counter()
            c.submit(_noop, pure=False).result()
            trips.append(time.perf_counter() - t)
        for addr in c.scheduler_info()["workers"]:  # Taichi started, kernels loaded in each
            c.submit(cluster._in_worker, _warm, "cpu", units.cpu_threads, units.fast_math,
                     workers=[addr], pure=False).result()  # fmt: skip
        statuses: list = []
        t = time.perf_counter()
        units_ = cluster.split(exp, units.workers)
        _run_and_keep(cluster, exp, out, units, statuses)
        wall = time.perf_counter() - t
        rss = c.run(_rss_mib)
    del info
    return {"workers": workers, "units": len(units_), "startup_s": t_start,
            "first_task_with_taichi_s": first, "noop_round_trip_ms": 1e3 * float(np.median(trips)),
            "evolve_s": wall, "unit_s": [s["seconds"] for s in statuses],
            "unit_evaluate_s": _evaluate_seconds(out, exp, units_),
            "worker_rss_mib": sorted(rss.values()), "driver_rss_mib": _rss_mib()}  # fmt: skip


def _warm() -> None:
    from ..config import SimConfig
    from ..sim.evaluate import evaluate

    cfg = SimConfig(duration=1.0)
    evaluate(cfg, np.zeros((2, 18)), np.zeros((2, *cfg.reservoir_shape)),
             np.arange(4, dtype=np.uint64).reshape(2, 2), reduce=None)  # fmt: skip


def _run_and_keep(cluster, exp, out, units, statuses: list) -> None:
    """`cluster.evolve`'s unit submission and wait, keeping each unit's status (no summary)."""
    from ..study.evolve import prepare_directory
    from ..study.lock import experiment_lock, held_token

    with experiment_lock(out, "evolve"):
        prepare_directory(exp, out)
        token = held_token(out)
        futures = [units.submit(cluster.evolve_unit, exp, str(out), L, a, b, token,
                                key=f"bench-{L:g}-{a}-{token[:6]}")
                   for L, a, b in cluster.split(exp, units.workers)]  # fmt: skip
        statuses += [r for r, _ in cluster.wait_all(units, futures, lambda: None)]


def per_core_rate(swarms: int, duration: float = 600.0) -> dict:
    """Evaluations per second on one CPU thread of the study's model (runs/paper.toml)."""
    from .. import backend
    from ..sim.evaluate import evaluate
    from ..study.experiment import ExperimentConfig

    backend.init("cpu", cpu_threads=1)
    toml = Path(__file__).resolve().parents[2] / "runs" / "paper.toml"
    exp = ExperimentConfig.from_toml(toml)
    cfg = exp.sim_config(30.0).replace(duration=duration)
    rng = np.random.default_rng(1)
    g = rng.uniform(-2, 2, (swarms, 18))
    res = np.repeat(rng.uniform(-1, 1, (1, *cfg.reservoir_shape)), swarms, axis=0)
    seeds = np.arange(swarms, dtype=np.uint64)[:, None]
    evaluate(cfg.replace(duration=2.0), g, res, seeds, reduce=None)  # compile, warm
    t, cpu = time.perf_counter(), time.process_time()
    evaluate(cfg, g, res, seeds, reduce=None)
    s, cpu = time.perf_counter() - t, time.process_time() - cpu
    return {"swarms": swarms, "duration_s": duration, "seconds": s, "cpu_seconds": cpu,
            "evals_per_s": swarms / s, "evals_per_cpu_s": swarms / cpu}  # fmt: skip


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m taichi_swarm.bench.cluster")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", help="write the numbers as JSON here")
    args = p.parse_args(argv)
    result = {"load_average_before": os.getloadavg()}
    with tempfile.TemporaryDirectory() as tmp:
        result["one_process"] = in_fresh_process(_tiny_local, str(Path(tmp) / "local"))
        result["cluster"] = tiny_cluster(args.workers, str(Path(tmp) / "cluster"))
    result["per_core"] = [in_fresh_process(per_core_rate, s) for s in (50, 1000)]
    result["load_average_after"] = os.getloadavg()
    result["tiny"] = {k: list(v) if isinstance(v, tuple) else v for k, v in TINY.items()}
    print(json.dumps(result, indent=1))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
