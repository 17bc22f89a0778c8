"""The golden cases (tests/golden/README.md): short seeded rollouts of every kernel and
mechanism family, and tiny evolutions of every optimiser, each reduced to one SHA-256.

`make golden` writes their hashes to hashes.json with the versions they depend on;
tests/test_golden.py recomputes them on every run. Both read the cases from here, so the test
and the file can never disagree on what a case is.
"""

from __future__ import annotations

import hashlib
import platform
import tempfile
from pathlib import Path

import numpy as np

import taichi_swarm as ts
from taichi_swarm.study import runlog
from taichi_swarm.study.evolve import run_evolution
from taichi_swarm.study.experiment import ExperimentConfig

PERIODS = 50  # a rollout: 5 s, long enough for collisions, noise draws and a field switch
SWARMS = 4
GENERAL = ("taichi", "numpy", "libc")  # what every case depends on (libm: the general kernel)

# family -> SimConfig overrides; each runs on both kernels at N = 14
FAMILIES = {
    "base": {},
    "paper_controller": {"controller": "paper"},
    "paper_model": {
        "wheel_efficiency": 0.6,
        "body_wheel_base": 0.095,
        "contact_friction": 0.8,
        "walls": True,
        "arena_size": 4.0,
    },  # fmt: skip
    "noise": {"noise": {}, "heading_noise": 0.05},
    "failures": {"failures": {"mode": "dark", "fraction": 0.3, "time": 1.0, "hazard": 0.05}},
    "groups": {"groups": [7, 7]},
    "adaptive": {"groups": [7, 7], "group_policy": "adaptive", "adaptive_table": "robots"},
    "fields": {
        "landscape": "bimodal_equal",
        "switch_landscape": "linear",
        "switch_time": 2.0,
        "field_motion": "circle",
        "field_speed": 0.05,
    },  # fmt: skip
    "measures": {},  # the base model with the behaviour measures on
}
# larger swarms: the general kernel's all-pairs and grid searches (and the lanes kernel's
# all pairs at N = 40, with the measures: their graph takes 64-bit words above 32 robots)
LARGE = {
    "large_all_pairs": {"n_robots": 40},
    "large_grid": {"n_robots": 60, "neighbour_search": "grid"},
}
# the tiles (kernels_tiles) on the large grid, and with every mechanism that runs in them
TILES_MIXED = {**LARGE["large_grid"], "noise": {}, "heading_noise": 0.05, "groups": [20, 40],
               "group_policy": "adaptive", "adaptive_table": "robots",
               "failures": {"mode": "stop", "fraction": 0.3, "time": 1.0},
               "contact_friction": 0.8, "walls": True, "arena_size": 8.0}  # fmt: skip

EVOLUTIONS = {
    "de": ({"de": {"population": 6, "generations": 3}}, ()),
    "cmaes": (
        {
            "aggregate": "median",
            "repetitions": 3,
            "optimiser": {"name": "cmaes", "population": 6, "generations": 3},
        },
        ("cma", "blas"),
    ),  # fmt: skip
    "map_elites": (
        {
            "aggregate": "median",
            "repetitions": 3,
            "sim": {"groups": [7, 7]},
            "optimiser": {
                "name": "map_elites",
                "population": 6,
                "generations": 3,
                "emitters": 2,
                "cells": [4, 4, 4],
            },
        },
        # pyribs' CMA-ES takes np.log of an array for its weights: NumPy's AVX-512 loop rounds
        # otherwise than its AVX2 one, so the hash depends on the dispatch level (numpy_simd)
        ("ribs", "numba", "blas", "numpy_simd"),
    ),  # fmt: skip
}


def versions() -> dict[str, str]:
    """The versions a golden hash can depend on, as they are in this process."""
    import cma
    import numba
    import ribs
    import scipy.linalg  # noqa: F401  (its BLAS too, whichever the optimisers load first)
    import taichi
    import threadpoolctl

    blas = sorted(
        {
            f"{i.get('internal_api')} {i.get('version')} {i.get('architecture')}"
            for i in threadpoolctl.threadpool_info()
            if i.get("user_api") == "blas"
        }
    )
    libc = " ".join(platform.libc_ver()) or "unknown"
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    # the SIMD targets NumPy dispatches its loops to here (NPY_DISABLE_CPU_FEATURES lowers them)
    simd = " ".join(t for t in __cpu_dispatch__ if __cpu_features__.get(t)) or "baseline"
    return {
        "taichi": ".".join(map(str, taichi.__version__)), "numpy": np.__version__,
        "libc": libc, "cma": cma.__version__.split()[0], "ribs": ribs.__version__,
        "numba": numba.__version__, "blas": "; ".join(blas) or "none", "numpy_simd": simd,
    }  # fmt: skip


def digest(arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 over the arrays' names, dtypes, shapes and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}:{a.dtype.str}:{a.shape};".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def rollout(overrides: dict, kernel: str, measures: bool = False,
            lane: int | None = None) -> dict[str, np.ndarray]:  # fmt: skip
    """SWARMS swarms from spawn seeds 100.., random genomes U(-2, 2) and reservoirs, PERIODS
    periods with traces and recording (and the behaviour measures if asked): every array the
    run returns, and the final state. lane: the lanes kernel's padding multiple
    (kernels_lanes.LANE) for this call."""
    from taichi_swarm.sim import kernels_lanes

    cfg = ts.SimConfig.from_dict(overrides, where="golden")
    rng = np.random.default_rng(7)
    genomes = rng.uniform(-2, 2, (SWARMS, cfg.genome_size))
    w = rng.uniform(-1, 1, (SWARMS, *cfg.reservoir_shape))
    saved = kernels_lanes.LANE
    kernels_lanes.LANE = lane or saved
    try:
        sim = ts.Simulator(cfg, SWARMS, kernel=kernel)
    finally:
        kernels_lanes.LANE = saved
    sim.reset(np.arange(SWARMS) + 100)
    sim.set_controllers(genomes, w)
    out = sim.run(steps=PERIODS, record=True, measures=measures)
    pos, head = sim.get_state()
    arrays = {"fitness": out.fitness, "mean_field": out.mean_field, "order": out.order,
              "collisions": out.collisions, "positions": out.positions,
              "headings": out.headings, "final_positions": pos, "final_headings": head}  # fmt: skip
    for name, value in (out.measures or {}).items():
        arrays[f"measure_{name}"] = value
    for name, value in (out.measure_traces or {}).items():
        arrays[f"measure_trace_{name}"] = value
    return arrays


def evolution(table: dict) -> dict[str, np.ndarray]:
    """A tiny experiment (2 runs, 10 m, 3 s evaluations) of `table`'s optimiser: every run's
    candidates, their fitness per repetition and the best so far."""
    base = {"name": "golden", "seed": 5, "arenas": [10.0], "runs": 2}
    sim = {"duration": 3.0, **table.get("sim", {})}
    exp = ExperimentConfig.from_dict({**base, **table, "sim": sim}, where="golden")
    arrays = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = run_evolution(exp, Path(tmp) / "golden", show_progress=False)
        for k in range(exp.runs):
            d = runlog.read_run(out / "arena10" / f"run{k}.h5")
            for name in ("candidates", "candidate_fitness", "best_fitness"):
                arrays[f"run{k}_{name}"] = d[name]
    return arrays


def cases() -> dict[str, tuple]:
    """name -> (function, arguments, what it depends on beyond GENERAL)."""
    out = {}
    for family, overrides in FAMILIES.items():
        for kernel in ("lanes", "general"):
            args = (overrides, kernel, family == "measures")
            out[f"rollout_{family}_{kernel}"] = (rollout, args, ())
    for name, overrides in LARGE.items():
        out[f"rollout_{name}_general"] = (rollout, (overrides, "general"), ())
    out["rollout_large_all_pairs_lanes"] = (rollout, (LARGE["large_all_pairs"], "lanes", True), ())
    out["rollout_large_grid_tiles"] = (rollout, (LARGE["large_grid"], "tiles"), ())
    out["rollout_large_mixed_tiles"] = (rollout, (TILES_MIXED, "tiles", True), ())
    for name, (table, depends) in EVOLUTIONS.items():
        out[f"evolution_{name}"] = (evolution, (table,), depends)
    return out


def compute(name: str) -> str:
    fn, args, _ = cases()[name]
    return digest(fn(*args))


def depends(name: str) -> tuple[str, ...]:
    return (*GENERAL, *cases()[name][2])
